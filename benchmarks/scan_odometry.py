"""Scan odometry against the wheels: docs/localization.md's table.

    python benchmarks/scan_odometry.py [--noise 1] [--runs freiburg/seq1_cloudy1,...] [--office-laps 3]

Per run: the wheel odometry of drift level `--noise` (the sources' own, seed 0) and the same
odometry corrected by `topomem.scanmatch.ScanOdometry` from the run's simulated laser scans, each
scored against the true pose over the whole run (no alignment, no map, no loop closure: both start
at the true first pose). Also the matcher's cost per frame.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from topomem import MemoryParams
from topomem.datasets import open_source
from topomem.geometry import wrap_angle
from topomem.scanmatch import scan_odometry

from localization import DATA, RUNS  # noqa: E402 (same folder)


def measure(spec: str, noise: float) -> dict:
    src = open_source(spec, odometry_noise=noise, seed=0)
    so = scan_odometry(MemoryParams().localizer)
    true, wheel, scan, ms = [], [], [], []
    for fr in src.frames():
        t = time.perf_counter()
        p = so.update(fr.odometry, fr.laser)
        ms.append(1e3 * (time.perf_counter() - t))
        true.append(fr.pose)
        wheel.append(fr.odometry)
        scan.append(p)
    true, wheel, scan = np.array(true), np.array(wheel), np.array(scan)

    def err(e):
        d = np.hypot(*(e[:, :2] - true[:, :2]).T)
        return {"median_m": float(np.median(d)), "max_m": float(d.max()), "within_0.25m": float(np.mean(d < 0.25)),
                "final_heading_rad": float(abs(wrap_angle(e[-1, 2] - true[-1, 2])))}

    path_m = float(np.hypot(*np.diff(true[:, :2], axis=0).T).sum())
    return {"frames": len(true), "path_m": path_m, "wheels": err(wheel), "scan": err(scan),
            "fallbacks": so.fallbacks_, "ms_median": float(np.median(ms[1:])), "ms_p99": float(np.percentile(ms[1:], 99))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--noise", type=float, default=1.0)
    ap.add_argument("--runs", default=",".join(RUNS))
    ap.add_argument("--office-laps", type=int, default=3)
    a = ap.parse_args(argv)
    specs = [(r, str(DATA / r)) for r in a.runs.split(",") if r]
    if a.office_laps:
        specs.append((f"sim:office:laps={a.office_laps}",) * 2)
    print(f"odometry noise {a.noise:g}\n")
    print("| run | frames | path m | wheels: median m | max m | within 0.25 m % | final heading rad | "
          "scan: median m | max m | within 0.25 m % | final heading rad | fallbacks | ms/frame median | p99 |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, spec in specs:
        r = measure(spec, a.noise)
        w, s = r["wheels"], r["scan"]
        print(f"| {name} | {r['frames']} | {r['path_m']:.0f} | {w['median_m']:.2f} | {w['max_m']:.2f} | "
              f"{100 * w['within_0.25m']:.1f} | {w['final_heading_rad']:.3f} | {s['median_m']:.3f} | {s['max_m']:.3f} | "
              f"{100 * s['within_0.25m']:.1f} | {s['final_heading_rad']:.3f} | {r['fallbacks']} | "
              f"{r['ms_median']:.3f} | {r['ms_p99']:.3f} |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
