"""Which form of localizer: the comparison behind docs/localization.md.

    python benchmarks/localization_variants.py [--run freiburg/seq1_cloudy1]

A map of the run from the recorded pose (paper protocol); the same run (sensor seed 1) localized
against it from odometry noise 1 and 3 (known start) and from 20 unknown starts, for the default
localizer and for variants that each take one mechanism away; beside them two baselines that use
no filter: the raw odometry, and the place that looks most like each frame (feature cosine alone).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import numpy as np

from localization import DATA, records, trials, with_odometry, localize  # noqa: E402 (same folder)
from topomem import Memory, MemoryParams
from topomem.datasets import open_source
from topomem.metrics import Featurizer, learn_pass

VARIANTS = {
    "default": {},
    "no local candidates": {"local_candidates": 0},
    "no viewing direction": {"heading_kappa": 0.0},
    "sharp likelihood (floor 0.05, kappa 20)": {"floor": 0.05, "appearance_kappa": 20.0},
    "injected at the mean weight while tracking": {"inject_weight_tracking": 1.0},
    "no injection": {"inject_floor": 0.0, "inject_max": 0.0, "inject_lost": 0.0},
    "64 particles": {"n_particles": 64},
}


def with_localizer(mem: Memory, **changes) -> Memory:
    """The same map under other localizer parameters (a copy through the map file's state)."""
    p = dataclasses.replace(mem.params, localizer=dataclasses.replace(mem.params.localizer, **changes))
    other = Memory(p, seed=mem.seed)
    other.labels_ = mem.labels_
    other._build(mem.episodic.n_features)
    for a, b in ((mem.episodic, other.episodic), (mem.semantic, other.semantic)):
        arr, meta = a.get_state()
        b.set_state(arr, meta)
    if mem.field_ is not None and other.field_ is not None:
        other.field_.set_state(mem.field_.get_state())
    return other


def appearance_only(mem: Memory, recs: list) -> float:
    """Share of frames whose most similar place by feature cosine lies within 0.25 m."""
    ep = mem.episodic
    ok = []
    for r in recs:
        f = r.features / np.linalg.norm(r.features)
        j = int(np.argmax(ep.appearance(f)))
        ok.append(np.hypot(*(ep.positions(j) - r.pose[:2])) <= 0.25)
    return float(np.mean(ok))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--run", default="freiburg/seq1_cloudy1")
    a = ap.parse_args(argv)
    path = str(DATA / a.run)
    fz = Featurizer(seed=0)
    mem = Memory(MemoryParams(), seed=0)
    learn_pass(mem, open_source(path, seed=0), fz)
    cloudy = records(path, "cloudy", 1, fz)
    n1, n3 = with_odometry(cloudy, 1, 1), with_odometry(cloudy, 3, 1)
    odo = np.array([r.odometry[:2] for r in n1])
    true = np.array([r.pose[:2] for r in n1])
    print(f"| {a.run} | within 0.25 m, noise 1 | median m | noise 3 | unknown start: relocalized <= 30 frames |")
    print("|---|---|---|---|---|")
    print(f"| raw odometry (noise 1) | {np.mean(np.hypot(*(odo - true).T) <= 0.25):.1%} | "
          f"{np.median(np.hypot(*(odo - true).T)):.2f} | | |")
    print(f"| most similar place by appearance alone | {appearance_only(mem, cloudy):.1%} | | | |")
    for name, change in VARIANTS.items():
        m = with_localizer(mem, **change)
        r1, r3 = localize(m, n1), localize(m, n3)
        t = trials(m, n1)
        print(f"| {name} | {r1['accuracy_0.25m']:.1%} | {r1['median_error_m']:.3f} | {r3['accuracy_0.25m']:.1%} | "
              f"{t['relocalized_within_30']:.0%} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
