"""Where a lifelong lap adds places, and why: continue a saved `topomem lifelong` run for a lap (in a
copy of its folder) and trace every frame: inserted a place?, the pose pinned to a recognized place
this frame, scan-odometry revisits, and the pose error *against the map* (the estimate minus the
true pose, minus the map's own offset there: the stored position of the place nearest the true
position minus the mean true position of the frames it won). Insertion follows the error against
the map, not against the world: a map drifted as a whole is no cause of new places.

    topomem lifelong sim:office --laps 13 --odometry-noise 1 --out runs/l13
    python benchmarks/lifelong_trace.py runs/l13 runs/l14-trace [--laps 1] [--every 50]

Writes trace.csv (one row a frame) into the copy and prints a summary per `--every` frames.
Ground truth is read here for the diagnosis only (as the lifelong scoring does).
"""

from __future__ import annotations

import argparse
import csv
import math
import shutil
from pathlib import Path

import numpy as np

from topomem.lifelong import Lifelong

COLUMNS = ["lap", "frame", "true_x", "true_y", "inserted", "pinned", "revisits", "map_err_x", "map_err_y",
           "map_err_m", "place"]


def trace(src: Path, dst: Path, laps: int = 1) -> list[dict]:
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(src, dst)
    run = Lifelong.load(dst)
    run.extend(run.lap_ + laps)
    mem = run.memory_
    # the map's offset per place before the laps (scoring data of the run: truth sums per place)
    ids = np.array(sorted(run.truth_))
    true_xy = np.array([[run.truth_[i][0] / run.truth_[i][2], run.truth_[i][1] / run.truth_[i][2]] for i in ids])
    offset = mem.place_positions(ids) - true_xy
    per_frame: list[dict] = []
    observe = mem.observe
    lp = mem.params.localizer

    def traced(*a, **k):
        before = mem.scan_.revisits_ if mem.scan_ is not None else 0
        est = observe(*a, **k)
        per_frame.append({"inserted": int(est.inserted), "place": est.episodic_node, "pose": est.pose[:2].copy(),
                          "pinned": int(mem.since_match_m_ == 0.0 and mem.streak_ >= lp.closure_frames),
                          "revisits": (mem.scan_.revisits_ - before) if mem.scan_ is not None else 0})
        return est

    mem.observe = traced
    run.run(dst)
    with open(dst / "frames.csv", newline="") as fh:
        frames = [r for r in csv.DictReader(fh) if int(r["lap"]) > run.lap_ - laps]
    rows = []
    for fr, pf in zip(frames, per_frame):
        t = np.array([float(fr["true_x"]), float(fr["true_y"])])
        j = int(np.argmin(((true_xy - t) ** 2).sum(1)))
        e = pf["pose"] - t - offset[j]
        rows.append({"lap": int(fr["lap"]), "frame": int(fr["frame"]), "true_x": t[0], "true_y": t[1],
                     "inserted": pf["inserted"], "pinned": pf["pinned"], "revisits": pf["revisits"],
                     "map_err_x": float(e[0]), "map_err_y": float(e[1]), "map_err_m": float(math.hypot(*e)),
                     "place": pf["place"]})
    with open(dst / "trace.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(rows)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("src", type=Path, help="a saved lifelong run's folder (left as it is)")
    ap.add_argument("dst", type=Path, help="the copy to continue and trace")
    ap.add_argument("--laps", type=int, default=1)
    ap.add_argument("--every", type=int, default=50)
    a = ap.parse_args(argv)
    rows = trace(a.src, a.dst, a.laps)
    ins = np.array([r["inserted"] for r in rows], bool)
    err = np.array([r["map_err_m"] for r in rows])
    print(f"{len(rows)} frames, {ins.sum()} places inserted, {sum(r['pinned'] for r in rows)} pins, "
          f"{sum(r['revisits'] for r in rows)} revisits; error against the map: median {np.median(err):.3f} m, "
          f"at the insertions {np.median(err[ins]) if ins.any() else float('nan'):.3f} m")
    print("frames    x      y    inserted pins revisits  map error x, y (m)")
    for k in range(0, len(rows), a.every):
        part = rows[k : k + a.every]
        print(f"{k:5d} {np.mean([r['true_x'] for r in part]):6.2f} {np.mean([r['true_y'] for r in part]):6.2f} "
              f"{sum(r['inserted'] for r in part):6d} {sum(r['pinned'] for r in part):5d} "
              f"{sum(r['revisits'] for r in part):6d}   {np.mean([r['map_err_x'] for r in part]):+.3f} "
              f"{np.mean([r['map_err_y'] for r in part]):+.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
