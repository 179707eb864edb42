"""A GIST-like descriptor (after Oliva and Torralba 2001) in numpy and scipy, for camera images.

The grey image is standardised (zero mean, unit variance), filtered by a bank of Gabor filters
built in the frequency domain (`scales` centre frequencies, an octave apart, times
`orientations` directions), and the magnitude of each response is averaged over a `grid` x `grid`
array of image blocks: the coarse layout of oriented structure at each scale. The vector is
centred, projected by a seeded Gaussian matrix to `dim` values and scaled to unit norm.
numpy and scipy.fft: one batched FFT per call.
"""

from __future__ import annotations

import numpy as np
from scipy import fft as sfft

from topomem.io.features.batch import image_batch, projected


def gabor_bank(shape: tuple[int, int], scales: int = 4, orientations: int = 8) -> np.ndarray:
    """(scales * orientations) x H x W transfer functions: Gaussians on the log of the radial
    frequency (centre 0.25, 0.125, ... cycles per pixel, one octave wide) times Gaussians in angle."""
    h, w = shape
    fy = np.fft.fftfreq(h)[:, None]
    fx = np.fft.fftfreq(w)[None, :]
    rad = np.hypot(fx, fy)
    rad[0, 0] = 1.0  # no response at DC
    theta = np.arctan2(fy, fx)
    bank = []
    for s in range(scales):
        f0 = 0.25 / 2 ** s
        radial = np.exp(-(np.log(rad / f0) ** 2) / (2 * np.log(2.0) ** 2 / 4))
        radial[0, 0] = 0.0
        for o in range(orientations):
            t0 = np.pi * o / orientations
            d = np.angle(np.exp(1j * (theta - t0)))  # wrapped to (-pi, pi]
            sigma = np.pi / orientations
            angular = np.exp(-(d ** 2) / (2 * sigma ** 2))  # one lobe: an odd-symmetric, complex filter
            bank.append(radial * angular)
    return np.stack(bank)


class GistFeatures:
    """Images (H x W x 3 uint8, or N x H x W x 3) -> unit-norm vectors of length `dim`."""

    def __init__(self, dim: int = 256, seed: int = 0, image_shape: tuple[int, int] = (48, 64),
                 scales: int = 4, orientations: int = 8, grid: int = 4):
        if dim < 1:
            raise ValueError(f"dim must be >= 1, got {dim}")
        h, w = image_shape
        if h < grid or w < grid:
            raise ValueError(f"images of {h} x {w} are too small for a {grid} x {grid} grid")
        self.dim, self.seed, self.image_shape, self.grid = dim, seed, tuple(image_shape), grid
        self.bank = gabor_bank(self.image_shape, scales, orientations).astype(np.complex64)
        self.raw_dim = self.bank.shape[0] * grid * grid
        rng = np.random.Generator(np.random.PCG64([seed, 0x6157]))
        self.projection = rng.standard_normal((self.raw_dim, dim)) / np.sqrt(self.raw_dim)
        self._rows = np.linspace(0, h, grid + 1).astype(int)
        self._cols = np.linspace(0, w, grid + 1).astype(int)

    def raw(self, images: np.ndarray) -> np.ndarray:
        """N x raw_dim block means of the filter responses' magnitudes."""
        g = images.astype(np.float32).mean(axis=-1)
        g -= g.mean(axis=(1, 2), keepdims=True)
        g /= g.std(axis=(1, 2), keepdims=True) + 1e-3
        spec = sfft.fft2(g)[:, None] * self.bank[None]
        mag = np.abs(sfft.ifft2(spec, overwrite_x=True))  # N x F x H x W
        rows = np.add.reduceat(mag, self._rows[:-1], axis=2) / np.diff(self._rows)[:, None]
        blocks = np.add.reduceat(rows, self._cols[:-1], axis=3) / np.diff(self._cols)
        return blocks.reshape(len(images), -1).astype(np.float64)

    def __call__(self, images: np.ndarray) -> np.ndarray:
        x, single = image_batch(images, self.image_shape)
        return projected(self.raw(x), self.projection, single)
