"""Laser-scan features: log ranges averaged into angular bins, centred, unit norm."""

from __future__ import annotations

import numpy as np


def laser_features(ranges: np.ndarray, bins: int = 36, max_range_m: float = 10.0) -> np.ndarray:
    """Ranges (m, evenly spaced over the scan, or N x beams) -> unit-norm vectors of `bins` values.

    Log ranges weigh near structure (door frames, furniture) more than far walls; centring removes
    the overall room size so that the shape of the scan is what is compared."""
    r = np.asarray(ranges, dtype=np.float64)
    single = r.ndim == 1
    if single:
        r = r[None]
    if r.shape[1] < bins:
        raise ValueError(f"a scan needs at least {bins} beams, got {r.shape[1]}")
    if not np.all(np.isfinite(r)):
        r = np.where(np.isfinite(r), r, max_range_m)
    r = np.clip(r, 0.05, max_range_m)
    edges = np.linspace(0, r.shape[1], bins + 1).astype(int)
    logs = np.log(r)
    f = np.add.reduceat(logs, edges[:-1], axis=1) / np.diff(edges)
    f -= f.mean(axis=1, keepdims=True)
    f /= np.linalg.norm(f, axis=1, keepdims=True) + 1e-12
    return f[0] if single else f
