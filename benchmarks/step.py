"""Microseconds per Memory.observe against maps of about 500-4000 episodic nodes.

Run: python benchmarks/step.py [--quick] [--busy] [--json] [--frames N] [--localizer] [--revisit jump|drive]
  --quick  the 2,000-place cases only (under a minute)
  --revisit  how the timed frames revisit the sweep: "jump" (the default, as in every table so far:
             each frame at a random point of the sweep, so that every frame starts a new driven
             link and meets a cold neighbourhood) or "drive" (the sweep driven again from a random
             point, 6 cm a frame, as a robot revisits: rows carry "revisit": "drive")
  --busy   time every case's frames alternately idle and beside one competing CPU-bound process
           (blocks of ten mini-batches; the process is stopped between them); the busy frames
           make a second row per case, with "busy": true
  --json   one JSON row per case on stdout instead of the table
  --localizer  instead: what the localizer adds to Memory.localize per frame (odometry input
               against recorded pose, the same frames and map; rows carry "case": "localizer"),
               without and with a laser scan per frame (a walled hall with pillars around the sweep:
               the map's laser hits weigh the belief; rows carry "laser": true)

Features: 256 values + 2 position values; frames labelled by 4 m x 2 m rooms (and once unlabelled,
where the SMN grows as large as the EPMN, as SPEC 3 says it must). Maps are built by a lawnmower
sweep that never revisits; the timed frames then revisit the sweep (so the node count stays near
its size). The floor is the fastest single squared-distance pass of one query against the same node
array that this machine does: |w|^2 - 2 W x + |x|^2 with cached norms, in float64 and float32, with
one BLAS thread and with all of them; the best median of the four is the floor, sampled after every
block of timed frames so that it meets the same moments of the machine's speed as they do.
Rows also carry this thread's CPU time per observe (cpu_*_us): on a shared machine the wall-clock
p99 is mostly other processes' preemptions, the CPU time is the work the memory did.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
from threadpoolctl import threadpool_limits

from topomem import Memory, MemoryParams

D = 256
SIZES = (500, 1000, 2000, 4000)
CASES = (("off", True), ("recent", True), ("off", False))  # (replay, labelled)


def features_at(p: np.ndarray, proj: np.ndarray) -> np.ndarray:
    return np.cos(proj @ p + np.arange(D))


def sweep(n_frames: int, step: float = 0.06, width: float = 12.0):
    """Positions of a boustrophedon sweep with rows 0.5 m apart."""
    per_row = int(width / step)
    out = []
    for i in range(n_frames):
        row, k = divmod(i, per_row)
        x = k * step if row % 2 == 0 else width - k * step
        out.append((x, 0.5 * row))
    return np.array(out)


def room(p) -> str:
    """Labelled 4 m x 2 m rooms, as a COLD run has; unlabelled, the SMN would grow like the EPMN."""
    return f"room-{int(p[0] // 4)}-{int(p[1] // 2)}"


def hall(path: np.ndarray):
    """A walled hall 1 m around the sweep with 0.3 m pillars every 2.5 m, for the laser."""
    from topomem.sim import World
    res = 0.05
    lo = path.min(0) - 1.0
    hi = path.max(0) + 1.0
    w, h = (np.ceil((hi - lo) / res).astype(int) + 1)
    occ = np.zeros((h, w), dtype=bool)
    occ[[0, -1], :] = True
    occ[:, [0, -1]] = True
    for px in np.arange(lo[0] + 2.0, hi[0] - 1.0, 2.5):
        for py in np.arange(lo[1] + 1.75, hi[1] - 1.0, 2.5):
            i, j = h - 1 - int((py - lo[1]) / res), int((px - lo[0]) / res)  # row 0 is the top
            occ[i - 3:i + 3, j - 3:j + 3] = True
    return World(occ, res, lo)


def build(target_nodes: int, replay: str, proj: np.ndarray, labelled: bool, world=None, path=None):
    """A map of target_nodes places along the sweep; with `world`, the frames carry laser scans."""
    mem = Memory(MemoryParams(replay=replay))
    path = sweep(target_nodes * 4) if path is None else path
    laser = scans(world, path) if world is not None else None
    i = 0
    while mem.n_frames_ == 0 or mem.episodic.n_nodes < target_nodes:
        mem.observe(features_at(path[i], proj), path[i], heading=_headings(path)[i] if world is not None else None,
                    label=room(path[i]) if labelled else None, laser=None if laser is None else laser(i))
        i += 1
    return mem, path[:i]


def _headings(path: np.ndarray) -> np.ndarray:
    d = np.diff(path, axis=0, prepend=path[:1] - (path[1:2] - path[:1]))
    return np.arctan2(d[:, 1], d[:, 0])


def scans(world, path: np.ndarray):
    """Frame i's laser scan along the sweep (the simulator's scanner), computed when asked."""
    from topomem.sim import Laser
    las, hd = Laser(), _headings(path)
    return lambda i: las.scan(world, np.array([path[i, 0], path[i, 1], hd[i]]), np.random.default_rng(i))


def timeit(fn, n, cpu=None):
    """Wall microseconds per call; with `cpu` (an array of n), also this thread's CPU microseconds."""
    ts = np.empty(n)
    for k in range(n):
        c0 = time.thread_time_ns() if cpu is not None else 0
        t0 = time.perf_counter_ns()
        fn(k)
        ts[k] = time.perf_counter_ns() - t0
        if cpu is not None:
            cpu[k] = (time.thread_time_ns() - c0) / 1e3
    return ts / 1e3


class Floor:
    """The floor: one distance pass of a query against the node array, |w|^2 - 2 W x + |x|^2 with
    cached norms, in float64 and float32, with one BLAS thread and with all of them. `sample`
    times `n` passes of each way under a condition (idle or busy); `result` gives the best median
    over the ways, how, and the best median with one thread (what a memory that takes one core can
    hope for). A case samples it after every block of timed frames, so that the floor and the
    frames it is the measure of meet the same moments of this machine's speed."""

    def __init__(self, W: np.ndarray, xs: list[np.ndarray]):
        self.ways = []
        for dtype in (np.float64, np.float32):
            Wd = np.ascontiguousarray(W, dtype=dtype)
            for threads in (1, os.cpu_count() or 1):
                self.ways.append((dtype, threads, Wd, (Wd * Wd).sum(1), [x.astype(dtype) for x in xs]))
        self.times = {}  # (condition, way) -> list of arrays of microseconds

    def sample(self, condition, n: int) -> None:
        for w, (_, threads, Wd, sq, qs) in enumerate(self.ways):
            with threadpool_limits(threads, user_api="blas"):
                t = timeit(lambda k: sq - 2.0 * (Wd @ qs[k % len(qs)]) + qs[k % len(qs)] @ qs[k % len(qs)], n)
            self.times.setdefault((condition, w), []).append(t)

    def result(self, condition) -> tuple[float, str, float]:
        best, how, one = np.inf, "", np.inf
        for w, (dtype, threads, *_) in enumerate(self.ways):
            t = float(np.median(np.concatenate(self.times[(condition, w)])))
            if t < best:
                best, how = t, f"{np.dtype(dtype).name}, {threads} thread{'s' if threads > 1 else ''}"
            if threads == 1:
                one = min(one, t)
        return best, how, one


def run_case(target: int, replay: str, labelled: bool, n_frames: int, hog=None, seed: int = 0,
             revisit_by: str = "jump") -> list[dict]:
    """One case: a map of `target` places, then `n_frames` timed frames. With `hog` (a stopped
    CPU-bound process), the frames alternate in blocks of ten mini-batches between the hog stopped
    and running, and two rows come back (idle, then busy): both conditions meet the same map at the
    same point of the run and the same moments of this machine's speed, so their ratio is not
    the machine's drift between two runs. The floor is sampled after each block, under its
    condition (`Floor`)."""
    rng = np.random.default_rng(seed)
    proj = rng.normal(0, 1.5, (D, 2))
    mem, path = build(target, replay, proj, labelled)
    ep = mem.episodic
    if revisit_by == "drive":  # the sweep again, from a random point on (wrapping to its start)
        at = (int(rng.integers(0, len(path))) + np.arange(n_frames)) % len(path)
    else:
        at = rng.integers(0, len(path), n_frames)
    revisit = path[at] + rng.normal(0, 0.02, (n_frames, 2))
    frames = [features_at(p, proj) for p in revisit]
    labels = [room(p) if labelled else None for p in revisit]
    # whole mini-batches, so that every frame's share of replay is in the mean
    n = n_frames - n_frames % mem.params.batch_size
    block = 10 * mem.params.batch_size
    floor = Floor(ep.weights_[: ep.high_], [ep.encode(f / np.linalg.norm(f), p) for f, p in zip(frames[:200], revisit[:200])])
    conditions = (False,) if hog is None else (False, True)
    ts, cpu = np.empty(n), np.empty(n)
    busy_frame = np.zeros(n, dtype=bool)
    rows0, slots0 = ep.scan_rows_.copy(), ep.scan_slots_.copy()
    for b0 in range(0, n, block):
        k0, k1 = b0, min(b0 + block, n)
        busy = hog is not None and (b0 // block) % 2 == 1
        if hog is not None:
            hog.send_signal(signal.SIGCONT if busy else signal.SIGSTOP)
        busy_frame[k0:k1] = busy
        ts[k0:k1] = timeit(lambda k: mem.observe(frames[k0 + k], revisit[k0 + k], label=labels[k0 + k]), k1 - k0,
                           cpu[k0:k1])
        floor.sample(busy, 100)
    # share of the EPMN slots the timed frames' passes computed (the position bound skips the rest)
    computed = (ep.scan_rows_ - rows0) / np.maximum(ep.scan_slots_ - slots0, 1)
    out = []
    for busy in conditions:
        low, how, floor1 = floor.result(busy)
        t, c = ts[busy_frame == busy], cpu[busy_frame == busy]
        out.append({
            "nodes": ep.n_nodes, "regions": mem.semantic.n_nodes, "labelled": labelled, "replay": replay,
            "revisit": revisit_by, "busy": busy, "engine": ep.engine, "frames": int(t.size),
            "median_us": round(float(np.median(t)), 1), "p99_us": round(float(np.percentile(t, 99)), 1),
            "mean_us": round(float(t.mean()), 1), "max_us": round(float(t.max()), 1),
            "cpu_median_us": round(float(np.median(c)), 1), "cpu_p99_us": round(float(np.percentile(c, 99)), 1),
            "cpu_mean_us": round(float(c.mean()), 1), "floor_us": round(low, 1), "floor": how,
            "floor_1thread_us": round(floor1, 1),
            "epmn_computed_live": round(float(computed[0]), 3), "epmn_computed_replay": round(float(computed[1]), 3),
        })
    if hog is not None:
        hog.send_signal(signal.SIGSTOP)
    return out


def run_localizer_case(target: int, n_frames: int, seed: int = 0, laser: bool = False) -> dict:
    """Memory.localize along the sweep, once from the recorded pose and once as odometry (the
    particle belief on top): the difference is the localizer's cost per frame. With `laser`, the
    map learned the hall's scans and the tracked frames bring theirs."""
    rng = np.random.default_rng(seed)
    proj = rng.normal(0, 1.5, (D, 2))
    path = sweep(target * 4)
    world = hall(path) if laser else None
    mem, path = build(target, "off", proj, True, world, path)
    start = int(rng.integers(0, max(1, len(path) - n_frames)))
    run = path[start:start + n_frames]
    heading = _headings(path)[start:start + n_frames]
    frames = [features_at(p, proj) for p in run]
    scan = scans(world, path) if laser else None
    lasers = [scan(start + k) for k in range(len(run))] if laser else [None] * len(run)
    n = len(run)
    mem.reset_context()
    plain = timeit(lambda k: mem.localize(frames[k], run[k], heading[k]), n)
    mem.reset_context()
    tracked = timeit(lambda k: mem.localize(frames[k], run[k], heading[k], odometry=True, laser=lasers[k]), n)
    return {
        "case": "localizer", "laser": laser, "nodes": mem.episodic.n_nodes, "frames": n,
        "particles": mem.params.localizer.n_particles,
        "pose_median_us": round(float(np.median(plain)), 1), "pose_p99_us": round(float(np.percentile(plain, 99)), 1),
        "odometry_median_us": round(float(np.median(tracked)), 1),
        "odometry_p99_us": round(float(np.percentile(tracked, 99)), 1),
        "localizer_median_us": round(float(np.median(tracked) - np.median(plain)), 1),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the 2,000-place cases only")
    ap.add_argument("--busy", action="store_true", help="repeat the cases beside one CPU-bound process")
    ap.add_argument("--json", action="store_true", help="one JSON row per case")
    ap.add_argument("--frames", type=int, default=2000, help="timed frames per case")
    ap.add_argument("--localizer", action="store_true", help="time what the localizer adds per frame")
    ap.add_argument("--revisit", choices=("jump", "drive"), default="jump",
                    help="timed frames at random points of the sweep (jump) or along it (drive)")
    a = ap.parse_args()
    sizes = (2000,) if a.quick else SIZES
    if a.localizer:
        for target in sizes:
            for laser in (False, True):
                r = run_localizer_case(target, min(a.frames, 1500), laser=laser)
                print(json.dumps(r) if a.json else
                      f"{r['nodes']:>6} places{' + laser' if laser else ''}: localize {r['pose_median_us']:.0f} us "
                      f"(p99 {r['pose_p99_us']:.0f}), with the localizer {r['odometry_median_us']:.0f} us "
                      f"(p99 {r['odometry_p99_us']:.0f}): +{r['localizer_median_us']:.0f} us per frame", flush=True)
        return
    rows = []
    if not a.json:
        print(f"{'nodes':>6} {'regions':>7} {'replay':>7} {'busy':>5} {'median us':>10} {'p99 us':>9} {'mean us':>8} "
              f"{'cpu med':>8} {'cpu p99':>8} {'floor us':>9} {'ratio':>6} {'1-thread floor':>14}  floor")
    hog = None
    if a.busy:  # one competing CPU-bound process, running only while a case's busy blocks are timed
        hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        hog.send_signal(signal.SIGSTOP)
    try:
        for target in sizes:
            for replay, labelled in CASES:
                for r in run_case(target, replay, labelled, a.frames, hog, revisit_by=a.revisit):
                    rows.append(r)
                    if a.json:
                        print(json.dumps(r), flush=True)
                    else:
                        reg = f"{r['regions']}" + ("" if labelled else "*")
                        print(f"{r['nodes']:>6} {reg:>7} {replay:>7} {str(r['busy']):>5} {r['median_us']:>10.0f} "
                              f"{r['p99_us']:>9.0f} {r['mean_us']:>8.0f} {r['cpu_median_us']:>8.0f} {r['cpu_p99_us']:>8.0f} "
                              f"{r['floor_us']:>9.0f} "
                              f"{r['median_us'] / r['floor_us']:>6.2f} {r['floor_1thread_us']:>14.0f}  {r['floor']}", flush=True)
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()
    if not a.json:
        print("* unlabelled: the SMN drops its label test and grows like the EPMN")


if __name__ == "__main__":
    main()
