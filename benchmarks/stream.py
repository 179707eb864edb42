"""The cost of replay on a real stream: Freiburg seq1-3 (COLD, cloudy) fed as one stream through
Memory.observe, with the default replay, with replay all at once (topomem 0.1) and with replay off.

Run: python benchmarks/stream.py [--data ../shared/data] [--runs freiburg/seq1_cloudy1,...] [--json]
     [--schedules "default (spread),off"] [--repeat N]
  --schedules  only these (names as printed; the last one is the ratios' baseline)
  --repeat N   N rounds, each running every schedule in turn; per schedule the run of least CPU
               time is kept (on a noisy machine the minimum is the figure that repeats), and
               `cpu_vs_off_paired` is the median over the rounds of the CPU-time ratio to the
               baseline run of the same round (two source trees are compared by running this
               under each one's PYTHONPATH, alternately)
Features are computed first (simulated camera, random-weight CNN, as `topomem map` does); only
Memory.observe is timed, plus the replay still owed when the stream stops. On a shared machine the
wall-clock mean carries other processes' preemptions; the CPU time of this process per frame
(`cpu_ms`, time.process_time over the whole stream) is the cost that ratios should be taken on.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from topomem import Memory, MemoryParams
from topomem.io.datasets import open_source
from topomem.eval.metrics import Featurizer

RUNS = "freiburg/seq1_cloudy1,freiburg/seq2_cloudy1,freiburg/seq3_cloudy1"
SCHEDULES = {  # name: (parameters, engine); the last is the baseline of the ratios
    "0.1: numpy, all at once": (dict(replay_budget=-1), "numpy"),
    "0.1: numpy, off": (dict(replay="off"), "numpy"),
    "default (spread)": (dict(), "numba32"),
    "all at once": (dict(replay_budget=-1), "numba32"),
    "off": (dict(replay="off"), "numba32"),
}


def load(data: Path, runs: list[str]):
    feats, poses, labels = [], [], []
    featurizer = Featurizer("auto", seed=0)
    for r in runs:
        src = open_source(str(data / "cold" / r))
        chunk = []
        for fr in src.frames():
            chunk.append(fr)
            if len(chunk) == 64:
                feats += list(featurizer.batch(chunk))
                poses += [c.pose for c in chunk]
                labels += [c.label for c in chunk]
                chunk = []
        if chunk:
            feats += list(featurizer.batch(chunk))
            poses += [c.pose for c in chunk]
            labels += [c.label for c in chunk]
    return feats, poses, labels


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[1].parent / "shared" / "data"))
    ap.add_argument("--runs", default=RUNS)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--schedules", default=",".join(SCHEDULES))
    ap.add_argument("--repeat", type=int, default=1)
    a = ap.parse_args()
    chosen = [name.strip() for name in a.schedules.split(",")]
    unknown = [name for name in chosen if name not in SCHEDULES]
    if unknown or a.repeat < 1:
        raise SystemExit(f"unknown schedule(s) {unknown} (choose from {list(SCHEDULES)})" if unknown
                         else "--repeat must be at least 1")
    feats, poses, labels = load(Path(a.data), a.runs.split(","))
    for engine in dict.fromkeys(SCHEDULES[name][1] for name in chosen):  # load the compiled kernels untimed
        os.environ["TOPOMEM_ENGINE"] = engine  # read when the layers are built, at the first frame
        warm = Memory()
        for f, p, z in zip(feats[:30], poses, labels):
            warm.observe(f, p[:2], label=z)
    # the schedules in turn, round after round, so that each round's ratios meet one moment of the
    # machine's speed; per schedule the run of least CPU time is kept
    best: dict = {}
    cpus: dict = {name: [] for name in chosen}
    for _ in range(a.repeat):
        for name in chosen:
            kw, engine = SCHEDULES[name]
            os.environ["TOPOMEM_ENGINE"] = engine
            mem = Memory(MemoryParams(**kw))
            ts = np.empty(len(feats))
            cpu0 = time.process_time()
            for k, (f, p, z) in enumerate(zip(feats, poses, labels)):
                t0 = time.perf_counter_ns()
                mem.observe(f, p[:2], heading=float(p[2]), label=z)
                ts[k] = time.perf_counter_ns() - t0
            t0 = time.perf_counter_ns()
            mem.replay()
            flush = (time.perf_counter_ns() - t0) / 1e6
            cpu = (time.process_time() - cpu0) * 1e3 / len(feats)
            cpus[name].append(cpu)
            if name not in best or cpu < best[name][0]:
                # what the row reports of the memory, not the memory: kept alive, the runs' memories
                # would lengthen the garbage collector's full passes in the runs after them
                shares = {"places": mem.episodic.n_nodes, "regions": mem.semantic.n_nodes}
                for layer_name, layer in (("epmn", mem.episodic), ("smn", mem.semantic)):
                    # share of the slots the compiled passes computed (the position bound skips the rest)
                    share = layer.scan_rows_ / np.maximum(layer.scan_slots_, 1)
                    shares[f"{layer_name}_computed_live"] = round(float(share[0]), 3) if layer.compiled else None
                    shares[f"{layer_name}_computed_replay"] = round(float(share[1]), 3) if layer.compiled else None
                best[name] = (cpu, ts, flush, shares)
            mem = None
    rows = []
    for name in chosen:
        cpu, ts, flush, shares = best[name]
        ms = ts / 1e6
        paired = np.median(np.array(cpus[name]) / np.array(cpus[chosen[-1]]))
        rows.append({"schedule": name, "frames": len(feats), "places": shares.pop("places"),
                     "regions": shares.pop("regions"), "cpu_ms": round(cpu, 3), "mean_ms": round(float(ms.mean()), 3),
                     "median_ms": round(float(np.median(ms)), 3), "p99_ms": round(float(np.percentile(ms, 99)), 3),
                     "max_ms": round(float(ms.max()), 3), "flush_ms": round(flush, 2), **shares,
                     "rounds": a.repeat, "cpu_vs_off_paired": round(float(paired), 2)})
    off, off_cpu = rows[-1]["mean_ms"], rows[-1]["cpu_ms"]
    for r in rows:
        r["mean_vs_off"] = round(r["mean_ms"] / off, 2)
        r["cpu_vs_off"] = round(r["cpu_ms"] / off_cpu, 2)
        print(json.dumps(r) if a.json else
              f"{r['schedule']:>24}: {r['frames']} frames, {r['places']} places, {r['regions']} regions; per frame "
              f"CPU {r['cpu_ms']:.3f} ms ({r['cpu_vs_off']:.2f}x off; {r['cpu_vs_off_paired']:.2f}x paired by round), wall mean {r['mean_ms']:.3f} ms ({r['mean_vs_off']:.2f}x off), median {r['median_ms']:.3f}, "
              f"p99 {r['p99_ms']:.3f}, max {r['max_ms']:.1f}; final replay {r['flush_ms']:.1f} ms"
              + (f"; slots computed: EPMN {r['epmn_computed_live']:.0%} live, {r['epmn_computed_replay']:.0%} replayed"
                 if r["epmn_computed_live"] is not None else ""))


if __name__ == "__main__":
    main()
