"""A long lifelong run: the built-in office toured lap after lap with forgetting on, up to a
million frames, features cheap (`topomem.eval.lifelong.cheap_features`: no camera rendering), the
light cycling. Reports the resident memory (RSS, from /proc/self/statm) and the time per frame of
Memory.observe at checkpoints (default 10k, 100k and 1M frames), plus the map's size there.

Run: python benchmarks/lifelong.py [--frames 1000000] [--checkpoints 10000,100000,1000000]
     [--odometry-noise 0] [--seed 0] [--json]

Time per frame is the wall-clock median and mean over the 10k frames before each checkpoint
(the run's own per-lap timing array is dropped each lap, so the benchmark keeps a 10k window);
the CPU time of the whole process per frame (`cpu_ms_per_frame`) is the figure to compare on a
shared machine. Nothing is written per frame: the run streams nothing to disk here.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time

import numpy as np

from topomem.eval.lifelong import Lifelong

WINDOW = 10_000


def rss_mb() -> float:
    with open("/proc/self/statm") as fh:
        pages = int(fh.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2**20


class Done(Exception):
    pass


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--checkpoints", default="10000,100000,1000000")
    ap.add_argument("--odometry-noise", type=float, default=0.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    checks = sorted(c for c in (int(x) for x in a.checkpoints.split(",")) if c <= a.frames)
    if not checks or checks[-1] != a.frames:
        checks.append(a.frames)
    run = Lifelong("sim:office", laps=10_000, odometry_noise=a.odometry_noise, seed=a.seed, features="cheap")
    window = np.zeros(WINDOW)  # observe + scoring time of the last WINDOW frames, a ring
    last = [time.perf_counter()]
    out = []
    cpu0, wall0 = time.process_time(), time.perf_counter()

    def on_frame(done: int) -> None:
        now = time.perf_counter()
        window[done % WINDOW] = 1e3 * (now - last[0])
        last[0] = now
        if done == checks[len(out)]:
            mem = run.memory_
            w = window if done >= WINDOW else window[1 : done + 1]
            row = {"frames": done, "rss_mb": round(rss_mb(), 1), "episodic_nodes": mem.episodic.n_nodes,
                   "semantic_nodes": mem.semantic.n_nodes, "places_forgotten": mem.forgetting.n_forgotten_,
                   "ms_per_frame_median": round(float(np.median(w)), 3), "ms_per_frame_mean": round(float(w.mean()), 3),
                   "cpu_ms_per_frame": round(1e3 * (time.process_time() - cpu0) / done, 3),
                   "wall_s": round(time.perf_counter() - wall0, 1)}
            out.append(row)
            if not a.json:
                print(json.dumps(row), flush=True)
            if len(out) == len(checks):
                raise Done
        last[0] = time.perf_counter()

    try:
        run.run(None, on_frame=on_frame)
    except Done:
        pass
    base = next((r for r in out if r["frames"] == 100_000), None)
    summary = {"checkpoints": out,
               "rss_ratio_last_to_100k": None if base is None else round(out[-1]["rss_mb"] / base["rss_mb"], 3)}
    if a.json:
        print(json.dumps(summary, indent=1))
    elif base is not None:
        print(f"RSS at {out[-1]['frames']} frames / RSS at 100k: {summary['rss_ratio_last_to_100k']}")


if __name__ == "__main__":
    main()
