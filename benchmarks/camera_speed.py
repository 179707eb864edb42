"""Milliseconds per rendered frame for each camera mode, along the sim:office tour.

    python benchmarks/camera_speed.py [--modes easy hard blind] [--rounds 3]

Renders every fourth pose of one lap, best of --rounds rounds per mode (a shared machine's load
only slows a round down). A checkout from before `mode` existed renders with --modes old.
"""

from __future__ import annotations

import argparse
import time

from topomem.sim import Camera, build_office, tour
from topomem.sim.sensors import frame_rng


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--modes", nargs="+", default=["easy", "hard", "blind"])
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    w = build_office(0)
    t, poses = tour(w, laps=1, seed=0)
    idx = range(0, len(poses), 4)
    cams = {m: Camera() if m == "old" else Camera(mode=m) for m in a.modes}

    def kw(m, i):
        return {} if m == "old" else {"time_s": float(t[i]), "run": 0}

    for m, c in cams.items():  # compile and warm up
        c.render(w, poses[0], "cloudy", frame_rng(0, 0, "camera"), **kw(m, 0))
    best = {m: float("inf") for m in cams}
    for _ in range(a.rounds):
        for m, c in cams.items():
            t0 = time.perf_counter()
            for i in idx:
                c.render(w, poses[i], "cloudy", frame_rng(0, i, "camera"), **kw(m, i))
            best[m] = min(best[m], 1e3 * (time.perf_counter() - t0) / len(idx))
    for m, v in best.items():
        print(f"{m:6s} {v:.3f} ms per frame")


if __name__ == "__main__":
    main()
