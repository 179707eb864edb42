"""Histograms of oriented gradients (Dalal and Triggs 2005) through scikit-image, for camera images.

Each image's HOG (9 orientations, 8 x 8 pixel cells, 2 x 2 cell blocks, L2-Hys block normalisation,
the strongest colour channel's gradient at each pixel) is centred, then a seeded Gaussian
projection takes it to `dim` values, and the result is scaled to unit norm. Block normalisation
cancels the hard camera's exposure drift; the projection keeps the memory's cost per frame the same
as with the random CNN. Needs scikit-image (`pip install 'topomem[vision]'`).
"""

from __future__ import annotations

import numpy as np

from topomem.io.features.batch import image_batch, projected


def _hog():
    try:
        from skimage.feature import hog
    except ImportError:
        raise ValueError("--features hog needs scikit-image: pip install 'topomem[vision]'") from None
    return hog


class HOGFeatures:
    """Images (H x W x 3 uint8, or N x H x W x 3) -> unit-norm vectors of length `dim`."""

    def __init__(self, dim: int = 256, seed: int = 0, image_shape: tuple[int, int] = (48, 64),
                 cell: int = 8, orientations: int = 9):
        if dim < 1:
            raise ValueError(f"dim must be >= 1, got {dim}")
        h, w = image_shape
        if h < 2 * cell or w < 2 * cell:
            raise ValueError(f"images of {h} x {w} are too small for 2 x 2 cells of {cell} pixels")
        self.dim, self.seed, self.image_shape = dim, seed, tuple(image_shape)
        self.cell, self.orientations = cell, orientations
        self._fn = _hog()
        blocks = (h // cell - 1) * (w // cell - 1)
        self.raw_dim = blocks * 4 * orientations
        rng = np.random.Generator(np.random.PCG64([seed, 0x4067]))
        self.projection = rng.standard_normal((self.raw_dim, dim)) / np.sqrt(self.raw_dim)

    def raw(self, image: np.ndarray) -> np.ndarray:
        """One image's HOG vector before centring and projection (length raw_dim)."""
        return self._fn(image, orientations=self.orientations, pixels_per_cell=(self.cell, self.cell),
                        cells_per_block=(2, 2), block_norm="L2-Hys", channel_axis=-1, feature_vector=True)

    def __call__(self, images: np.ndarray) -> np.ndarray:
        x, single = image_batch(images, self.image_shape)
        h = np.stack([self.raw(im.astype(np.float32) / np.float32(255.0)) for im in x])
        return projected(h, self.projection, single)
