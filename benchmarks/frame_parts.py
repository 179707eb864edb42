"""Where a frame's time goes: the Freiburg seq1-3 stream of `stream.py` fed through Memory.observe
with the default replay and with replay off, each of the functions below timed as it runs.

Run: python benchmarks/frame_parts.py [--data ../shared/data] [--runs freiburg/seq1_cloudy1,...] [--json]
                                      [--no-fold]

Each part is wrapped in a timer (about 0.2 us a call, counted in the part), after a warm-up stream
that loads the compiled kernels. Figures are microseconds per frame over the whole stream, CPU time
for the total. The parts nest: `_replay_some` holds `_feed_compiled`, which holds the compiled
`replay` (which also saves and restores the live recurrence) and `owed_end`; so "replay's Python"
(`replay_python_us`) is `_replay_some` less the compiled `replay`, plus `_queue_replay` and
`_replay_quota`. A frame that replays feeds its share in its own compiled call
(`frame_replay`, Memory.fold_replay), where the frame's and the replay's parts are not told apart;
`--no-fold` feeds it after the frame, in the calls above, to time them apart. Also printed: the
owed inputs a frame, and how many of them went through both
layers (the rest fed the SMN alone), counted in a second, untimed stream.
"""

from __future__ import annotations

import argparse
import functools
import gc
import json
import time
from pathlib import Path

from stream import RUNS, load
from topomem import Memory, MemoryParams, irkm
from topomem import memory as memory_module

PARTS = ("_replay_some", "_feed_compiled", "_replay_quota", "_queue_replay",
         "prune", "_forget_step", "_estimate")
KERNELS = ("frame", "frame_replay", "replay", "owed_end")


def _timed(fn, name: str, acc: dict):
    @functools.wraps(fn)
    def run(*args, **kwargs):
        t0 = time.perf_counter_ns()
        try:
            return fn(*args, **kwargs)
        finally:
            acc[name] = acc.get(name, 0) + time.perf_counter_ns() - t0
    return run


def _count_inputs(fn, acc: dict):
    """`_kernels.replay`, counting the owed inputs each replay takes (on its first call; any pruned
    since they were queued, which it skips, count too) and those that go through both layers."""
    @functools.wraps(fn)
    def run(ids, slots, first, through, i, end, save, *rest):
        if save:
            acc["inputs"] = acc.get("inputs", 0) + end - i
            acc["through"] = acc.get("through", 0) + int(through[i:end].sum())
        return fn(ids, slots, first, through, i, end, save, *rest)
    return run


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[1].parent / "shared" / "data"))
    ap.add_argument("--runs", default=RUNS)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--no-fold", action="store_true", help="feed a frame's replay after it (Memory.fold_replay off)")
    a = ap.parse_args()
    Memory.fold_replay = not a.no_fold
    feats, poses, labels = load(Path(a.data), a.runs.split(","))
    schedules = {"default": MemoryParams(), "off": MemoryParams(replay="off")}
    for params in schedules.values():  # load the compiled kernels outside the timed streams
        warm = Memory(params)
        for f, p, z in zip(feats[:400], poses, labels):
            warm.observe(f, p[:2], heading=float(p[2]), label=z)
    kernels = irkm._kernels
    acc: dict = {}
    saved = {name: getattr(memory_module.Memory, name) for name in PARTS}
    saved_k = {name: getattr(kernels, name) for name in KERNELS}
    try:
        for name in PARTS:
            setattr(memory_module.Memory, name, _timed(saved[name], name, acc))
        for name in KERNELS:
            setattr(kernels, name, _timed(saved_k[name], "compiled " + name, acc))
        rows = []
        for name, params in schedules.items():
            acc.clear()
            # the last schedule's memories go first: the garbage collector's full passes walk every
            # live object, and with them alive they landed in this schedule's parts (off's pruning
            # read 18-21 us a frame instead of 4-5)
            mem = again = None
            gc.collect()
            t0 = time.process_time()
            mem = Memory(params)
            for f, p, z in zip(feats, poses, labels):
                mem.observe(f, p[:2], heading=float(p[2]), label=z)
            n = len(feats)
            total = (time.process_time() - t0) / n * 1e6
            timed = dict(acc)
            # the inputs counted in a second, untimed stream (counting costs numpy calls)
            kernels.replay = _count_inputs(saved_k["replay"], acc)
            fold, Memory.fold_replay = Memory.fold_replay, False  # (the same replay, in calls of its own)
            again = Memory(params)
            for f, p, z in zip(feats, poses, labels):
                again.observe(f, p[:2], heading=float(p[2]), label=z)
            Memory.fold_replay = fold
            kernels.replay = _timed(saved_k["replay"], "compiled replay", acc)
            row = {"schedule": name, "frames": n, "places": mem.episodic.n_nodes, "regions": mem.semantic.n_nodes,
                   "total_us": round(total, 1)}
            row.update({k: round(v / n / 1e3, 1) for k, v in timed.items()})
            row["replay_python_us"] = round((timed.get("_replay_some", 0) - timed.get("compiled replay", 0)
                                             + timed.get("_queue_replay", 0) + timed.get("_replay_quota", 0)) / n / 1e3, 1)
            row["inputs_per_frame"] = round(acc.get("inputs", 0) / n, 2)
            row["through_both_per_frame"] = round(acc.get("through", 0) / n, 2)
            rows.append(row)
    finally:
        for name, fn in saved.items():
            setattr(memory_module.Memory, name, fn)
        for name, fn in saved_k.items():
            setattr(kernels, name, fn)
    for r in rows:
        if a.json:
            print(json.dumps(r))
        else:
            parts = ", ".join(f"{k} {v}" for k, v in r.items() if k not in ("schedule", "frames", "places", "regions"))
            print(f"{r['schedule']:>8}: {r['frames']} frames, {r['places']} places, {r['regions']} regions; us a frame: {parts}")


if __name__ == "__main__":
    main()
