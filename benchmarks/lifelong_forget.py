"""Forgetting against the chapter's Eq. 11 on the lifelong office: how many nodes each removes.

Run: python benchmarks/lifelong_forget.py [--laps 10] [--change-laps 6] [--ab-laps 2]

1. Unchanged office, `--laps` laps, cheap features, noise 0: every call of `Memory.prune` is
   counted, with the nodes Eq. 11 selects (no edge, regularity above mean + std) and those the
   glitch rule selects, against the places forgetting removes.
2. The same with the change after lap 2 (`--change-laps` laps).
3. Camera, noise 1, cloudy only, `--ab-laps` laps, forgetting off and on: places and regions per lap
   (does forgetting cause or bound the growth under drift?). Skip with --ab-laps 0.
"""

from __future__ import annotations

import argparse
import json

from topomem.lifelong import Lifelong
from topomem.memory import Memory


def counted(run: Lifelong) -> dict:
    counts = {"prune_calls": 0, "eq11": 0, "glitch": 0}
    orig = Memory.prune

    def prune(self):
        ep = self.episodic
        live = ep.live_slots()
        eq = set()
        if live.size >= 3:
            r = ep.regularity_[live]
            eq = {int(s) for s in live[r > r.mean() + r.std()] if not ep.edges_[int(s)]}
        e, s = orig(self)
        counts["prune_calls"] += 1
        counts["eq11"] += len(eq)
        counts["glitch"] += len(e) - len(eq)
        return e, s

    Memory.prune = prune
    try:
        run.run(None)
    finally:
        Memory.prune = orig
    counts.update(forgotten=run.memory_.n_forgotten_, frames=run.frames_, places=run.memory_.episodic.n_nodes)
    return counts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--laps", type=int, default=10)
    ap.add_argument("--change-laps", type=int, default=6)
    ap.add_argument("--ab-laps", type=int, default=2)
    a = ap.parse_args()
    print(json.dumps({"unchanged": counted(Lifelong("sim:office", laps=a.laps, features="cheap"))}), flush=True)
    print(json.dumps({"changed": counted(Lifelong("sim:office", laps=a.change_laps, change_at=2, features="cheap"))}),
          flush=True)
    for forget in (False, True) if a.ab_laps else ():
        run = Lifelong("sim:office", laps=a.ab_laps, conditions=("cloudy",), odometry_noise=1.0, forget=forget)
        res = run.run(None)
        print(json.dumps({"noise1_forget": forget, "places": [r["episodic_nodes"] for r in res["laps"]],
                          "regions": [r["semantic_nodes"] for r in res["laps"]],
                          "forgotten": run.memory_.n_forgotten_}), flush=True)


if __name__ == "__main__":
    main()
