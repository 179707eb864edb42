"""What the image descriptors share: a batch of camera images checked, and raw descriptors made
unit-norm vectors of the memory's length by a fixed random projection."""

from __future__ import annotations

import numpy as np


def image_batch(images, shape: tuple[int, int]) -> tuple[np.ndarray, bool]:
    """(N x H x W x 3 array, whether one image was given); ValueError for any other shape."""
    x = np.asarray(images)
    single = x.ndim == 3
    if single:
        x = x[None]
    if x.ndim != 4 or x.shape[-1] != 3 or x.shape[1:3] != tuple(shape):
        raise ValueError(f"images must be {shape[0]} x {shape[1]} x 3, got shape {np.asarray(images).shape}")
    return x, single


def projected(raw: np.ndarray, projection: np.ndarray, single: bool) -> np.ndarray:
    """Raw descriptors (N x raw_dim), centred per image, projected and scaled to unit norm."""
    raw = raw - raw.mean(axis=1, keepdims=True)
    f = raw @ projection
    f /= np.linalg.norm(f, axis=1, keepdims=True) + 1e-12
    return f[0] if single else f
