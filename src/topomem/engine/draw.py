"""The replay's random extra starts: k live slots drawn without replacement.

Floyd's algorithm over the live slots, compiled: k uniform numbers from the memory's seeded
Generator (`rng.random(k)`, one call) pick the k slots, so the draw costs one pass over the slots
and leaves the Generator's state as a function of the seed and the draws alone.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _floyd(alive, n, u):
    live = np.empty(n, dtype=np.int64)
    m = 0
    for i in range(n):
        if alive[i]:
            live[m] = i
            m += 1
    k = u.size
    taken = np.zeros(m, dtype=np.bool_)
    out = np.empty(k, dtype=np.int64)
    for i in range(k):
        j = m - k + i  # Floyd: a number in [0, j]; where it is taken already, j itself (never taken yet)
        t = min(int(u[i] * (j + 1)), j)
        if taken[t]:
            t = j
        taken[t] = True
        out[i] = live[t]
    return out


def draw_live(rng: np.random.Generator, alive: np.ndarray, n: int, k: int) -> np.ndarray:
    """k distinct slots of `alive[:n]` that are True, uniformly at random (int64)."""
    pop = int(np.count_nonzero(alive[:n]))
    if not 0 <= k <= pop:
        raise ValueError(f"cannot draw {k} of {pop} live slots")
    return _floyd(np.ascontiguousarray(alive[:n]), n, rng.random(k))
