"""Closed-loop navigation targets (docs/navigation.md, "Closed loop: measured").

    python benchmarks/navigation_closed_loop.py [--tasks 40] [--only office|freiburg|saarbruecken|blocked]
        [--figures docs/figures]

Per world (sim:office; the shared COLD Freiburg and Saarbruecken seq1 folders) one map learned
from its exploration run, then the same seeded tasks at odometry noise 0 and 1 (what
`topomem navigate-bench WORLD --tasks N --odometry-noise L --json` prints). Then the blocked
corridor: on the office, the west end of the main corridor is shut while the robot drives from
the west corridor to office-6; it must replan (round through office-2) and arrive.
Prints one markdown row per run.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from topomem.nav.bench import Task, learn_world, navigate_bench, run_task, summarize  # noqa: E402

DATA = ROOT.parent / "shared" / "data" / "cold"
WORLDS = {"office": "sim:office", "freiburg": str(DATA / "freiburg" / "seq1_cloudy1"),
          "saarbruecken": str(DATA / "saarbruecken" / "seq1_cloudy1")}


def row(name, noise, s, extra=""):
    lr = "n/a" if s["length_ratio"] is None else f"{s['length_ratio']:.3f}"
    return (f"| {name} | {noise:g} | {s['tasks']} | {100 * s['success_rate']:.1f} % | {lr} | {s['collisions']} | "
            f"{s['replans']} | {s['ms_per_step']:.2f} | {extra} |")


def blocked_corridor(w, noise: float, seed: int = 1):
    """West corridor -> office-6 on the office of seed 0; the main corridor's west end (x 3.3 to
    5.0 m) is shut at step 10."""
    world = w.world.copy()
    learned = type(w)(w.name, w.memory, world, w.featurizer, w.explored, w.labels)
    shut = (3.3, 6.3, 5.0, 8.7)

    def close(robot, step):
        if step == 10:
            world.block(shut)

    return run_task(learned, Task(np.array([2.0, 4.0, math.pi / 2]), "office-6"), noise, seed=seed, change=close)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--tasks", type=int, default=40)
    ap.add_argument("--only", choices=[*WORLDS, "blocked"], default=None)
    ap.add_argument("--figures", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    print("| world | odometry noise | tasks | success | length ratio | collisions | replans | ms per step | note |")
    print("|---|---|---|---|---|---|---|---|---|")
    results = {}
    for key, spec in WORLDS.items():
        if args.only not in (None, key) and not (args.only == "blocked" and key == "office"):
            continue
        if not spec.startswith("sim:") and not Path(spec).is_dir():
            print(f"| {key} | | | | | | | | skipped: {spec} not found |")
            continue
        t0 = time.perf_counter()
        w = learn_world(spec)
        learn_s = time.perf_counter() - t0
        if args.only != "blocked":
            for noise in (0.0, 1.0):
                s, outs, _ = navigate_bench(spec, args.tasks, seed=0, odometry_noise=noise, world=w)
                fails = "; ".join(f"task {f['task']}: {f['reason']}" for f in s["failures"])
                print(row(w.name, noise, s, f"map learned in {learn_s:.0f} s. {fails}"), flush=True)
                results[f"{key}/{noise:g}"] = s
                if args.figures and noise == 1.0:
                    from topomem.nav.figures import figure_navigation

                    args.figures.mkdir(parents=True, exist_ok=True)
                    figure_navigation(w, outs, args.figures / f"navigation_{key}.png",
                                      title=f"{w.name}: first 12 of {args.tasks} tasks, odometry noise 1")
        if key == "office":
            if args.figures:
                args.figures.mkdir(parents=True, exist_ok=True)
            for noise in (0.0, 1.0):
                o = blocked_corridor(w, noise)
                s = summarize([o])
                note = (f"blocked corridor mid-task: {'arrived' if o.success else 'FAILED: ' + str(o.reason)}; "
                        f"replans: {', '.join(o.replan_reasons) or 'none'}")
                print(row(w.name + " blocked corridor", noise, s, note), flush=True)
                results[f"blocked/{noise:g}"] = s
                if args.figures and noise == 1.0:
                    from topomem.nav.figures import figure_navigation

                    figure_navigation(type(w)(w.name, w.memory, _blocked_copy(w), w.featurizer, w.explored,
                                              w.labels), [o], args.figures / "navigation_blocked.png",
                                      title="sim:office: the main corridor shut at step 10, odometry noise 1")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


def _blocked_copy(w):
    world = w.world.copy()
    world.block((3.3, 6.3, 5.0, 8.7))
    return world


if __name__ == "__main__":
    main()
