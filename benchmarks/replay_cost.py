"""What one replayed input costs, piece by piece, on a real map: Freiburg seq1-3 (COLD, cloudy) fed
as one stream through Memory.observe up to frame F, then the replay that the mini-batch ending
there owes, timed as `Memory._feed_compiled` runs it (as owed: the drawn sequences to the SMN alone,
`replay_random_layers`; and every sequence through both layers, or to the SMN alone) and as its parts: each layer's pass
(`_kernels.scan`) and each layer's whole step (`_kernels.learn_step`, without and with learning; insertion off).
The parts are timed call by call, so each includes numba's dispatch of its arguments (about
1.5 us for the pass, 2.5 us for the step, measured on an empty call); the feed pays it once.

Run: python benchmarks/replay_cost.py [--data ../shared/data] [--frame 4000] [--repeat 7] [--json]
Each figure is the least over `--repeat` runs of the same inputs (the minimum is the figure that
repeats on a shared machine). The feed's runs learn, so they run on one copy in turn.
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from pathlib import Path

import numpy as np

from stream import RUNS, load
from topomem import Memory, MemoryParams, irkm


def _least(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter_ns()
        fn()
        best = min(best, time.perf_counter_ns() - t0)
    return best / 1e3


def _scan_args(layer, x):
    k = irkm._kernels
    low, lown = (layer.low_, layer.lown_) if layer._mirror else (layer.state_, layer.sqnorm_)
    pf = layer._step_params()
    return (x, -1, pf[k.P_BETA], layer.dim, layer.context_dims, layer._norm_weights, layer._low_cols,
            layer._hi_cols, layer.state_, low, lown, layer.hi_, layer.alive_, layer.kernel_, layer.high_, layer._q,
            layer._qlow, layer._zero, pf[k.P_C_IN], pf[k.P_C_REC], layer._scratch, layer.box_, pf[k.P_ZERO_T],
            layer._bound, layer._tarr, layer._skip)


def _step_args(layer, x, label, learn, semantic):
    return (x, label, learn, False, False, semantic, -1, -1, layer.high_, *layer.kernel_args(), layer._zero,
            layer._mirror, layer._bound)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[1].parent / "shared" / "data"))
    ap.add_argument("--frame", type=int, default=4000, help="frames fed before the replay is timed")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    feats, poses, labels = load(Path(a.data), RUNS.split(","))
    if not 10 <= a.frame <= len(feats) or a.repeat < 1:
        raise SystemExit(f"--frame must be in [10, {len(feats)}] and --repeat at least 1")
    mem = Memory(MemoryParams())
    for f, p, z in zip(feats[: a.frame], poses, labels):
        mem.observe(f, p[:2], heading=float(p[2]), label=z)
    ep, sm = mem.episodic, mem.semantic
    mem._queue_replay()
    owed = [list(seq) for seq in mem.pending_]
    alone = list(mem.pending_semantic_)
    slots = [[ep.id_to_slot_.get(i) for i in seq] for seq in owed]
    inputs = [u for seq in slots for u in seq if u is not None]
    n = len(inputs)

    fed = copy.deepcopy(mem)

    def feed(marks):
        def run():  # (the compiled feed keeps the live recurrence itself)
            fed.set_pending(owed, marks)
            fed._feed_compiled(-1)
        return run

    row = {"frame": a.frame, "places": ep.n_nodes, "regions": sm.n_nodes, "sequences": len(owed), "inputs": n,
           "drawn_alone": sum(len(seq) for seq, x in zip(slots, alone) if x),
           "feed_us": round(_least(feed(alone), a.repeat) / n, 2),
           "feed_both_us": round(_least(feed([False] * len(owed)), a.repeat) / n, 2),
           "feed_smn_alone_us": round(_least(feed([True] * len(owed)), a.repeat) / n, 2)}
    k = irkm._kernels
    for name in ("epmn", "smn"):
        m = copy.deepcopy(mem)
        layer = m.episodic if name == "epmn" else m.semantic
        xs = [m.episodic.state_[u, : m.episodic.dim].copy() for u in inputs]
        zs = [m.episodic.label_of(u) for u in inputs]
        scans = [_scan_args(layer, x) for x in xs]
        row[f"{name}_scan_us"] = round(_least(lambda: [k.scan(*s) for s in scans], a.repeat) / n, 2)
        row[f"{name}_rows"] = round(float(np.mean([k.scan(*s)[3] for s in scans])), 1)
        row[f"{name}_slots"] = layer.high_
        semantic = name == "smn"
        for learn in (False, True):
            steps = [_step_args(layer, x, z if semantic else -1, learn, semantic) for x, z in zip(xs, zs)]
            key = f"{name}_step{'_learn' if learn else ''}_us"
            row[key] = round(_least(lambda: [k.learn_step(*s) for s in steps], a.repeat) / n, 2)
    if a.json:
        print(json.dumps(row))
        return
    print(f"frame {row['frame']}: {row['places']} places, {row['regions']} regions; {row['sequences']} sequences, "
          f"{n} inputs owed")
    print(f"  the feed as owed ({row['drawn_alone']} drawn inputs to the SMN alone, one compiled call): "
          f"{row['feed_us']} us an input; every input through both layers {row['feed_both_us']} us, "
          f"every input to the SMN alone {row['feed_smn_alone_us']} us")
    for name in ("epmn", "smn"):
        print(f"  {name.upper()}: pass {row[f'{name}_scan_us']} us ({row[f'{name}_rows']} of {row[f'{name}_slots']} "
              f"slots computed), step {row[f'{name}_step_us']} us, step with learning {row[f'{name}_step_learn_us']} us")


if __name__ == "__main__":
    main()
