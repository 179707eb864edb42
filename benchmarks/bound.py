"""How much the position bound of the compiled pass prunes on real runs (issue 9).

Run: python benchmarks/bound.py [--data ../shared/data] [--runs ...] [--json]

Each run is learned once with the default parameters (engine numba32, the bound on), as
`topomem map` learns it (simulated camera and CNN features, recorded poses). Reported per layer:
the share of slot computations the passes did (`scan_rows_ / scan_slots_`), over the live frames
and over the replayed inputs apart, the places/regions at the end and the extent of the path.
A share of 1.0 means nothing was pruned. The radius: a node is skipped only where its position
term alone makes T >= _kernels.BOUND_T (40, live and replayed alike), i.e. further than
l_p * sqrt(T * 2 sigma_i^2 / alpha1) from the input: 2.0 m under the defaults (l_p 0.15 m,
sigma_i^2 1.1, alpha1 0.5).
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from topomem import Memory, MemoryParams
from topomem._kernels import BOUND_T
from topomem.datasets import open_source
from topomem.metrics import Featurizer, learn_pass

RUNS = ("cold/freiburg/seq1_cloudy1,cold/freiburg/seq2_cloudy1,cold/freiburg/seq3_cloudy1,"
        "cold/saarbruecken/seq1_cloudy1,cold/saarbruecken/seq2_cloudy1,sim:office")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[1].parent / "shared" / "data"))
    ap.add_argument("--runs", default=RUNS)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    p = MemoryParams()
    radius = p.position_scale_m * math.sqrt(BOUND_T * 2 * p.episodic.sigma_i2 / p.episodic.alpha1)
    replay_radius = radius  # one threshold for both since session 4
    if not a.json:
        print(f"bound radius under the defaults: {radius:.2f} m live, {replay_radius:.2f} m replayed")
    for run in a.runs.split(","):
        spec = run if run.startswith("sim:") else str(Path(a.data) / run)
        src = open_source(spec)
        mem = Memory(p, seed=0)
        t0 = time.perf_counter()
        learned = learn_pass(mem, src, Featurizer("auto", seed=0))
        xy = np.array([r.pose[:2] for r in learned.records])
        ep, sm = mem.episodic, mem.semantic
        row = {"run": run, "frames": len(xy), "extent_m": [round(float(v), 1) for v in xy.max(0) - xy.min(0)],
               "places": ep.n_nodes, "regions": sm.n_nodes, "bound_radius_m": round(radius, 2), "replay_radius_m": round(replay_radius, 2),
               "seconds": round(time.perf_counter() - t0, 1)}
        for name, layer in (("epmn", ep), ("smn", sm)):
            share = layer.scan_rows_ / np.maximum(layer.scan_slots_, 1)
            row[f"{name}_computed_live"] = round(float(share[0]), 3)
            row[f"{name}_computed_replay"] = round(float(share[1]), 3)
        print(json.dumps(row) if a.json else
              f"{run}: {row['frames']} frames, extent {row['extent_m'][0]} x {row['extent_m'][1]} m, "
              f"{row['places']} places, {row['regions']} regions; slots computed, live frames: "
              f"EPMN {row['epmn_computed_live']:.1%}, SMN {row['smn_computed_live']:.1%}; replayed inputs: "
              f"EPMN {row['epmn_computed_replay']:.1%}, SMN {row['smn_computed_replay']:.1%}", flush=True)


if __name__ == "__main__":
    main()
