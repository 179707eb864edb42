"""A campus-sized map: observe, localize, save and load at 2,000 to 100,000 places (issue 30).

Run: python benchmarks/scale.py --places N [--frames F] [--json] [--keep FILE]
     (one size per process, so that each row's memory figures are its own; 100,000 places take
     minutes and several GB while building: run it under `flock /tmp/topomem-heavy.lock`)

The map: a lawnmower sweep (benchmarks/step.py: 6 cm steps, rows 0.5 m apart, 12 m wide), frames
labelled by 4 m x 2 m rooms, default parameters, built until it holds N places. Then, on that map:

- observe_default_x_ref / observe_off_x_ref: the median Memory.observe of frames that revisit the
  sweep at random points (step.py's "jump" revisits), with the default replay and then with replay
  switched off on the same map, each as a ratio to the reference pass: one squared-distance pass of
  a query against a fixed 2,000-row array (step.py's `Floor`, the best of float64/float32 and one/all
  BLAS threads), timed after every block of frames so that both meet the same moments of the
  machine's speed. The ratio at N places over the ratio at 2,000 is how the step grows.
- localize_ms: the median Memory.localize from odometry (the particle belief) along 1,000 frames
  of the sweep, from the map's true start.
- save_s, save_peak_x: Memory.save's wall time, and the process's peak resident memory during the
  save (VmHWM, reset just before) over its resident memory before it; file_mb: the map file's size.
- load_s: Memory.load's wall time; resident_mb: the process's resident memory before the save
  (the memory, Python and the compiled kernels).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from step import D, Floor, _headings, features_at, room, sweep, timeit  # noqa: E402

from topomem import Memory, MemoryParams  # noqa: E402

REF_ROWS = 2000


def _status(key: str) -> float:
    """A line of /proc/self/status in MB (VmRSS, VmHWM)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def _reset_peak() -> bool:
    """Reset VmHWM to the current resident size (Linux: clear_refs 5)."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def build(places: int, proj: np.ndarray) -> tuple[Memory, np.ndarray]:
    mem = Memory(MemoryParams())
    path = sweep(places * 6)
    i = 0
    while mem.n_frames_ == 0 or mem.episodic.n_nodes < places:
        if i >= len(path):
            raise RuntimeError(f"the sweep ended at {mem.episodic.n_nodes} places")
        mem.observe(features_at(path[i], proj), path[i], label=room(path[i]))
        i += 1
    return mem, path[:i]


def _warm(proj: np.ndarray) -> None:
    """A small map saved and loaded once, so that no timing below includes compiling or loading
    the compiled kernels."""
    mem, _ = build(50, proj)
    with tempfile.TemporaryDirectory() as tmp:
        mem.save(Path(tmp) / "warm.db")
        Memory.load(Path(tmp) / "warm.db")


def observe_ratio(mem: Memory, path: np.ndarray, proj: np.ndarray, floor: Floor, rng, n_frames: int) -> float:
    """Median observe over the reference pass's median, sampled block by block."""
    n = n_frames - n_frames % mem.params.batch_size
    at = rng.integers(0, len(path), n)
    revisit = path[at] + rng.normal(0, 0.02, (n, 2))
    frames = [features_at(p, proj) for p in revisit]
    labels = [room(p) for p in revisit]
    block = 10 * mem.params.batch_size
    ts = np.empty(n)
    floor.times = {}
    for k0 in range(0, n, block):
        k1 = min(k0 + block, n)
        ts[k0:k1] = timeit(lambda k: mem.observe(frames[k0 + k], revisit[k0 + k], label=labels[k0 + k]), k1 - k0)
        floor.sample(False, 100)
    return float(np.median(ts)) / floor.result(False)[0], float(np.median(ts))


def run(places: int, n_frames: int, seed: int = 0, keep: str | None = None) -> dict:
    rng = np.random.default_rng(seed)
    proj = rng.normal(0, 1.5, (D, 2))
    _warm(proj)
    t0 = time.perf_counter()
    mem, path = build(places, proj)
    build_s = time.perf_counter() - t0
    ep = mem.episodic
    # the fixed reference: 2,000 rows of encoded frames along a 2,000-place sweep's ground
    ref_path = sweep(REF_ROWS)
    W = np.stack([ep.encode(features_at(p, proj) / np.linalg.norm(features_at(p, proj)), p) for p in ref_path])
    qs = [ep.encode(features_at(p, proj) / np.linalg.norm(features_at(p, proj)), p) for p in ref_path[::10]]
    floor = Floor(W, qs)
    default_x, default_us = observe_ratio(mem, path, proj, floor, rng, n_frames)
    params = mem.params
    mem.params = dataclasses.replace(params, replay="off")
    off_x, off_us = observe_ratio(mem, path, proj, floor, rng, n_frames)
    mem.params = params
    # localize from odometry along the sweep (a stretch of it), from the true start
    start = int(rng.integers(0, max(1, len(path) - 1000)))
    run_ = path[start:start + 1000]
    heading = _headings(path)[start:start + 1000]
    feats = [features_at(p, proj) for p in run_]
    mem.reset_context()
    mem.relocalize((float(run_[0, 0]), float(run_[0, 1]), float(heading[0])))
    loc = timeit(lambda k: mem.localize(feats[k], run_[k], heading[k], odometry=True), len(run_))
    mem.reset_context()
    resident = _status("VmRSS")
    with tempfile.TemporaryDirectory(dir=os.environ.get("TMPDIR")) as tmp:
        target = Path(keep) if keep else Path(tmp) / "map.db"
        peak_ok = _reset_peak()
        t0 = time.perf_counter()
        mem.save(target)
        save_s = time.perf_counter() - t0
        peak = _status("VmHWM") if peak_ok else float("nan")
        file_mb = target.stat().st_size / 1e6
        regions, nodes, frames = mem.semantic.n_nodes, ep.n_nodes, mem.n_frames_
        labels = len(mem.labels_)
        del mem
        t0 = time.perf_counter()
        back = Memory.load(target)
        load_s = time.perf_counter() - t0
        assert back.episodic.n_nodes == nodes
        del back
    return {
        "places": nodes, "regions": regions, "labels": labels, "frames_built": frames, "build_s": round(build_s, 1),
        "observe_default_x_ref": round(default_x, 2), "observe_off_x_ref": round(off_x, 2),
        "observe_default_us": round(default_us, 1), "observe_off_us": round(off_us, 1),
        "ref_us": round(floor.result(False)[0], 1),
        "localize_ms": round(float(np.median(loc)) / 1e3, 3),
        "save_s": round(save_s, 2), "save_peak_x": round(peak / resident, 2), "save_peak_mb": round(peak, 1),
        "file_mb": round(file_mb, 1), "load_s": round(load_s, 2), "resident_mb": round(resident, 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--places", type=int, default=2000, help="places the map is built to")
    ap.add_argument("--frames", type=int, default=1000, help="timed observe frames per replay setting")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="one JSON row on stdout")
    ap.add_argument("--keep", default=None, help="save the map here (default: a temporary file)")
    a = ap.parse_args()
    r = run(a.places, a.frames, a.seed, a.keep)
    if a.json:
        print(json.dumps(r), flush=True)
        return
    print("| places | regions | observe, default replay (x ref) | observe, replay off (x ref) | localize from odometry "
          "| save | save peak RSS / resident | file | load | resident |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    print(f"| {r['places']:,} | {r['regions']:,} | {r['observe_default_x_ref']:.1f} | {r['observe_off_x_ref']:.1f} | "
          f"{r['localize_ms']:.2f} ms | {r['save_s']:.2f} s | {r['save_peak_x']:.2f} x | {r['file_mb']:.1f} MB | "
          f"{r['load_s']:.2f} s | {r['resident_mb']:.0f} MB |")


if __name__ == "__main__":
    main()
