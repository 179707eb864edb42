"""The localization targets, measured: docs/results.md's localization tables.

    python benchmarks/localization.py [--runs freiburg/seq1_cloudy1,...] [--json out.json] [--skip-office]

Per shared COLD run: a map from the recorded pose (the paper protocol), then the same run
(sensor seed 1) localized against it from drifting odometry (noise 1 and 3, known start), at night
and in sun (noise 1), from 20 seeded unknown starts (noise 1, 100 frames each), and the run mapped
from drifting odometry (noise 1). Cross-run pairs: Freiburg seq2 on seq1's map, Saarbruecken seq1
on seq2's (noise 1, unknown start). The office: 10 laps mapped from odometry noise 1.
Ground truth is used for scoring only.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from topomem import Memory, MemoryParams
from topomem.datasets import open_source
from topomem.datasets.sources import Source
from topomem.metrics import (Featurizer, inference_pass, learn_pass, map_ate, node_truth,
                             relocalized_after)
from topomem.sim import Odometry

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "cold"
RUNS = ["freiburg/seq1_cloudy1", "freiburg/seq2_cloudy1", "freiburg/seq3_cloudy1",
        "saarbruecken/seq1_cloudy1", "saarbruecken/seq2_cloudy1"]
CROSS = [("freiburg/seq2_cloudy1", "freiburg/seq1_cloudy1"), ("saarbruecken/seq1_cloudy1", "saarbruecken/seq2_cloudy1")]


def records(spec: str, condition: str, seed: int, featurizer: Featurizer) -> list:
    """The run's frames with features and without images (sensor noise seeded by `seed`)."""
    src = open_source(spec, condition=condition, seed=seed)
    out = []
    frames = list(src.frames())
    feats = featurizer.batch(frames)
    for fr, fv in zip(frames, feats):
        out.append(dataclasses.replace(fr, image=None, laser=None, features=fv))
    return out


def with_odometry(recs: list, level: float, seed: int) -> list:
    """The same frames with odometry of drift `level`, as the sources make it."""
    poses = np.array([r.pose for r in recs])
    odo = Odometry.level(level).run(poses, np.random.Generator(np.random.PCG64([seed, 7])))
    return [dataclasses.replace(r, odometry=odo[i].copy()) for i, r in enumerate(recs)]


def as_source(recs: list, name: str) -> Source:
    return Source(name, "cold", len(recs), lambda: iter(recs))


def localize(mem: Memory, recs: list, start: str = "known", seed: int = 1) -> dict:
    metrics, _ = inference_pass(mem, as_source(recs, "run"), None, Featurizer(), use_odometry=True,
                                start=start, seed=seed)
    loc = metrics["localization"]
    loc["label_accuracy"] = metrics["smn"]["label_accuracy"]
    loc["ms_per_frame_median"] = metrics["timing"]["ms_per_frame_median"]
    return loc


def trials(mem: Memory, recs: list, n: int = 20, frames: int = 100, seed: int = 0) -> dict:
    """n seeded unknown starts at random frames: relocalized within 30 frames in how many."""
    rng = np.random.default_rng(seed)
    after = []
    for k in range(n):
        first = int(rng.integers(0, max(1, len(recs) - frames)))
        part = [dataclasses.replace(r, index=i) for i, r in enumerate(recs[first:first + frames])]
        metrics, rows = inference_pass(mem, as_source(part, "slice"), None, Featurizer(), use_odometry=True,
                                       start="unknown", seed=1000 + k)
        after.append(metrics["localization"]["relocalized_after_frames"])
    ok = [a is not None and a <= 30 for a in after]
    return {"starts": n, "relocalized_within_30": float(np.mean(ok)), "after": after}


def run_cold(spec: str, out: dict) -> Memory:
    path = str(DATA / spec)
    fz = Featurizer(seed=0)
    mem = Memory(MemoryParams(), seed=0)
    src = open_source(path, seed=0)
    learned = learn_pass(mem, src, fz, use_odometry=False)
    row = {"places": mem.episodic.n_nodes}
    cloudy = records(path, "cloudy", 1, fz)
    for level in (1, 3):
        row[f"noise{level}"] = localize(mem, with_odometry(cloudy, level, 1))
    for cond in ("night", "sunny"):
        row[cond] = localize(mem, with_odometry(records(path, cond, 1, fz), 1, 1))
    row["unknown_start"] = trials(mem, with_odometry(cloudy, 1, 1))
    # mapping from drifting odometry
    m2 = Memory(MemoryParams(), seed=0)
    src1 = open_source(path, seed=0, odometry_noise=1)
    l2 = learn_pass(m2, src1, fz, use_odometry=True)
    truth = node_truth(l2)
    metrics, _ = inference_pass(m2, src1, l2, fz, use_odometry=True, truth=truth)
    row["mapping_noise1"] = {"places": m2.episodic.n_nodes, "accuracy_0.25m": metrics["epmn"]["accuracy_0.25m"],
                             "map_ate_m": map_ate(m2, truth), "closures": m2.n_closures_,
                             "localization": metrics["localization"]}
    out[spec] = row
    print(spec, json.dumps(row), flush=True)
    del learned
    return mem


def run_office(out: dict, laps: int = 10) -> None:
    fz = Featurizer(seed=0)
    mem = Memory(MemoryParams(), seed=0)
    src = open_source(f"sim:office:laps={laps}", seed=0, odometry_noise=1)
    t = time.perf_counter()
    learned = learn_pass(mem, src, fz, use_odometry=True)
    secs = time.perf_counter() - t
    one = open_source("sim:office:laps=1", seed=0).n_frames
    counts = np.array(learned.nodes_over_time)
    truth = node_truth(learned)
    metrics, _ = inference_pass(mem, src, learned, fz, use_odometry=True, truth=truth)
    row = {"frames": len(counts), "frames_per_lap": one,
           "places_after_lap": [int(counts[min(len(counts), one * k) - 1, 0]) for k in range(1, laps + 1)],
           "map_ate_m": map_ate(mem, truth), "closures": mem.n_closures_,
           "accuracy_0.25m": metrics["epmn"]["accuracy_0.25m"], "localization": metrics["localization"],
           "seconds": secs}
    row["ratio_last_to_lap2"] = row["places_after_lap"][-1] / row["places_after_lap"][1]
    out[f"sim:office:laps={laps}"] = row
    print("office", json.dumps(row), flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--runs", default=",".join(RUNS))
    ap.add_argument("--json", default=None)
    ap.add_argument("--skip-office", action="store_true")
    ap.add_argument("--skip-cold", action="store_true")
    ap.add_argument("--laps", type=int, default=10)
    a = ap.parse_args(argv)
    out: dict = {}
    maps = {}
    if not a.skip_cold:
        for spec in a.runs.split(","):
            maps[spec] = run_cold(spec, out)
        fz = Featurizer(seed=0)
        for run, on in CROSS:
            if on in maps:
                recs = with_odometry(records(str(DATA / run), "cloudy", 1, fz), 1, 1)
                out[f"{run} on {on}"] = localize(maps[on], recs, start="unknown", seed=1)
                print(run, "on", on, json.dumps(out[f"{run} on {on}"]), flush=True)
    if not a.skip_office:
        run_office(out, a.laps)
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
