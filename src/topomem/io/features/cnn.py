"""A fixed random-weight CNN in numpy (SPEC 6; after Jarrett et al. 2009 and Saxe et al. 2011).

Three stages of 3x3 convolution, ReLU and 2x2 max pooling with seeded Gaussian weights, then a
seeded Gaussian projection to `dim` values and L2 normalisation. Each image is standardised first
(zero mean, unit variance per image) so that a change of illumination moves the features less.
No weights are learned or downloaded; the same seed gives the same network on any machine.
"""

from __future__ import annotations

import numpy as np


def _conv3x3_relu_pool(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    """x: N x H x W x C, w: 9C x K -> N x H/2 x W/2 x K (same padding, ReLU, 2x2 max pool)."""
    n, h, wd, c = x.shape
    p = np.pad(x, ((0, 0), (1, 1), (1, 1), (0, 0)))
    cols = np.concatenate([p[:, i : i + h, j : j + wd, :] for i in range(3) for j in range(3)], axis=-1)
    y = cols.reshape(-1, 9 * c) @ w
    np.maximum(y, 0.0, out=y)
    y = y.reshape(n, h, wd, -1)
    h2, w2 = h // 2, wd // 2
    y = y[:, : 2 * h2, : 2 * w2].reshape(n, h2, 2, w2, 2, -1)
    return y.max(axis=(2, 4))


class RandomCNN:
    """Images (H x W x 3 uint8, or N x H x W x 3) -> unit-norm feature vectors of length `dim`."""

    def __init__(self, dim: int = 256, channels: tuple[int, ...] = (8, 16, 32), seed: int = 0,
                 image_shape: tuple[int, int] = (48, 64)):
        if dim < 1:
            raise ValueError(f"dim must be >= 1, got {dim}")
        self.dim = dim
        self.seed = seed
        self.image_shape = tuple(image_shape)
        rng = np.random.Generator(np.random.PCG64(seed))
        self.weights = []
        c_in = 3
        for c_out in channels:
            w = rng.standard_normal((9 * c_in, c_out)) / np.sqrt(9 * c_in)
            w -= w.mean(axis=0, keepdims=True)  # zero-mean filters respond to structure, not level
            self.weights.append(w.astype(np.float32))  # float32: 6x faster, ample for features
            c_in = c_out
        h, w_ = self.image_shape
        for _ in channels:
            h, w_ = h // 2, w_ // 2
        self.flat = h * w_ * c_in
        self.projection = (rng.standard_normal((self.flat, dim)) / np.sqrt(self.flat)).astype(np.float32)

    def __call__(self, images: np.ndarray) -> np.ndarray:
        x = np.asarray(images)
        single = x.ndim == 3
        if single:
            x = x[None]
        if x.ndim != 4 or x.shape[-1] != 3 or x.shape[1:3] != self.image_shape:
            raise ValueError(f"images must be {self.image_shape[0]} x {self.image_shape[1]} x 3, got shape {np.asarray(images).shape}")
        x = x.astype(np.float32) / np.float32(255.0)
        mu = x.mean(axis=(1, 2, 3), keepdims=True)
        sd = x.std(axis=(1, 2, 3), keepdims=True) + 1e-3
        x = (x - mu) / sd
        for w in self.weights:
            x = _conv3x3_relu_pool(x, w)
        f = (x.reshape(x.shape[0], -1) @ self.projection).astype(np.float64)
        f /= np.linalg.norm(f, axis=1, keepdims=True) + 1e-12
        return f[0] if single else f
