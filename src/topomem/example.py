"""A short example stream: ten laps of a closed path with two labelled halves."""

from __future__ import annotations

import math
import time

import numpy as np

from .memory import Memory


def loop_stream(laps: int = 10, frames_per_lap: int = 400, radius_m: float = 4.0):
    """(features, position, heading, label) on a circle; features vary smoothly with position."""
    k = np.arange(1, 17)
    for lap in range(laps):
        for i in range(frames_per_lap):
            a = 2 * math.pi * (i + 0.31 * lap) / frames_per_lap
            p = np.array([radius_m * math.cos(a), radius_m * math.sin(a)])
            f = np.concatenate([np.sin(p[0] * k), np.cos(p[1] * k)])
            yield f, p, a + math.pi / 2, ("north" if p[1] > 0 else "south")


def main() -> None:
    mem = Memory(seed=0)
    t0 = time.perf_counter()
    n = 0
    hits = 0
    for f, p, h, z in loop_stream():
        est = mem.observe(f, p, heading=h, label=z)
        hits += est.label == z
        n += 1
    dt = time.perf_counter() - t0
    print(f"frames {n}  episodic nodes {mem.episodic.n_nodes}  edges {mem.episodic.n_edges}  "
          f"semantic nodes {mem.semantic.n_nodes}  online label accuracy {hits / n:.3f}  "
          f"{1e3 * dt / n:.2f} ms/frame")


if __name__ == "__main__":
    main()
