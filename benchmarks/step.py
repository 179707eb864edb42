"""Microseconds per Memory.observe against maps of about 500-4000 episodic nodes.

Run: python benchmarks/step.py
Features: 256 values + 2 position values; frames labelled by 4 m x 2 m rooms (and once unlabelled,
where the SMN grows as large as the EPMN, as SPEC 3 says it must). Maps are built by a lawnmower sweep that never revisits;
the timed frames then revisit the sweep (so the node count stays near its size). The floor is one
squared-distance pass of a query against the same node array: |w|^2 - 2 W x + |x|^2 with cached
norms (the best single pass), and the naive ((W - x)^2).sum(1) beside it.
"""

from __future__ import annotations

import time

import numpy as np

from topomem import Memory, MemoryParams

D = 256


def features_at(p: np.ndarray, proj: np.ndarray) -> np.ndarray:
    return np.cos(proj @ p + np.arange(D))


def sweep(n_frames: int, step: float = 0.06, width: float = 12.0):
    """Positions of a boustrophedon sweep with rows 0.5 m apart."""
    per_row = int(width / step)
    out = []
    for i in range(n_frames):
        row, k = divmod(i, per_row)
        x = k * step if row % 2 == 0 else width - k * step
        out.append((x, 0.5 * row))
    return np.array(out)


def room(p) -> str:
    """Labelled 4 m x 2 m rooms, as a COLD run has; unlabelled, the SMN would grow like the EPMN."""
    return f"room-{int(p[0] // 4)}-{int(p[1] // 2)}"


def build(target_nodes: int, replay: str, proj: np.ndarray, labelled: bool):
    mem = Memory(MemoryParams(replay=replay))
    path = sweep(target_nodes * 4)
    i = 0
    while mem.n_frames_ == 0 or mem.episodic.n_nodes < target_nodes:
        mem.observe(features_at(path[i], proj), path[i], label=room(path[i]) if labelled else None)
        i += 1
    return mem, path[:i]


def timeit(fn, n):
    ts = np.empty(n)
    for k in range(n):
        t0 = time.perf_counter_ns()
        fn(k)
        ts[k] = time.perf_counter_ns() - t0
    return np.median(ts) / 1e3, np.percentile(ts, 99) / 1e3


def main() -> None:
    rng = np.random.default_rng(0)
    proj = rng.normal(0, 1.5, (D, 2))
    print(f"{'nodes':>6} {'regions':>7} {'replay':>7} {'median us':>10} {'p99 us':>9} {'floor us':>9} "
          f"{'naive us':>9} {'ratio':>6}")
    for target in (500, 1000, 2000, 4000):
        for replay, labelled in (("off", True), ("recent", True), ("off", False)):
            mem, path = build(target, replay, proj, labelled)
            ep = mem.episodic
            revisit = path[rng.integers(0, len(path), 2000)] + rng.normal(0, 0.02, (2000, 2))
            frames = [features_at(p, proj) for p in revisit]
            labels = [room(p) if labelled else None for p in revisit]
            t_obs = timeit(lambda k: mem.observe(frames[k], revisit[k], label=labels[k]), 2000)
            n = ep.high_
            W = np.ascontiguousarray(ep.weights_[:n])
            sq = (W * W).sum(1)
            xs = [ep.encode(f / np.linalg.norm(f), p) for f, p in zip(frames, revisit)]
            t_floor = timeit(lambda k: sq - 2.0 * (W @ xs[k]) + xs[k] @ xs[k], 2000)
            t_naive = timeit(lambda k: ((W - xs[k]) ** 2).sum(1), 500)
            print(f"{ep.n_nodes:>6} {mem.semantic.n_nodes:>7} {replay:>7} {t_obs[0]:>10.0f} {t_obs[1]:>9.0f} {t_floor[0]:>9.0f} "
                  f"{t_naive[0]:>9.0f} {t_obs[0] / t_floor[0]:>6.2f}")


if __name__ == "__main__":
    main()
