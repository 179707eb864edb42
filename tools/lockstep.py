"""Two source trees of topomem timed against each other in one process, frame by frame: the
Freiburg seq1-3 stream of `stream.py` fed to a memory of each tree in lockstep.

Run: python tools/lockstep.py A_SRC B_SRC [--chunk N] [--data ../shared/data] [--cache FILE]
     python tools/lockstep.py A_SRC B_SRC --step jump|drive [--frames N] [--unlabelled]
  A_SRC, B_SRC  the `src` folders of two checkouts (e.g. a `git worktree` of the baseline, and src)
  --chunk N     frames per chunk (default 200): the ratio is the median over chunks of B's time
                over A's
  --cache FILE  keep the computed features in FILE (a pickle this script writes and reads back;
                only a file this script wrote: pickle runs code)
  --step R      instead: `step.py`'s labelled 2,000-place case with replay off, its timed frames
                revisiting the sweep as R says (jump or drive); prints both trees' median and the
                median over frames of B's time over A's (wall clock, as step.py times);
                with --unlabelled, the unlabelled case (its SMN as large as the EPMN)

On this machine the speed drifts by up to 1.8x within minutes, so two trees timed one after the
other differ by more than most changes do. Here each frame goes to both memories, alternately
first, and each `observe` is timed with this thread's CPU clock; the two see the same moments of
the machine. The trees are imported as two packages (copies under /tmp named tma and tmb) and
may learn different maps (the output says whether they did, and the place counts: a change that
moves the map also moves the work, so read the ratio beside them). Both memories share
the caches, so the absolute figures are above a lone run's; the ratio is what to read. The same
tree against itself gave 1.014 and 1.013 (default, off): differences within about 2 % are noise.
"""

from __future__ import annotations

import argparse
import importlib
import json
import pickle
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from stream import RUNS, load  # noqa: E402


def import_tree(src: Path, name: str, into: Path):
    """The package topomem of `src` imported as `name` (its imports are relative)."""
    if not (src / "topomem" / "__init__.py").is_file():
        raise SystemExit(f"{src} holds no topomem package")
    shutil.copytree(src / "topomem", into / name, ignore=shutil.ignore_patterns("__pycache__"))
    return importlib.import_module(name)


def step_case(trees, revisit: str, n_frames: int, labelled: bool = True) -> dict:
    """`step.run_case(2000, "off", labelled, ...)` for two trees in lockstep: the same map built in
    each, then every timed frame to both, alternately first."""
    import step
    rng = np.random.default_rng(0)
    proj = rng.normal(0, 1.5, (step.D, 2))
    path = step.sweep(8000)
    mems = []
    for t in trees:
        m, i = t.Memory(t.MemoryParams(replay="off")), 0
        while m.n_frames_ == 0 or m.episodic.n_nodes < 2000:
            m.observe(step.features_at(path[i], proj), path[i], label=step.room(path[i]) if labelled else None)
            i += 1
        mems.append(m)
    path = path[:i]
    if revisit == "drive":
        at = (int(rng.integers(0, len(path))) + np.arange(n_frames)) % len(path)
    else:
        at = rng.integers(0, len(path), n_frames)
    revisits = path[at] + rng.normal(0, 0.02, (n_frames, 2))
    feats = [step.features_at(p, proj) for p in revisits]
    labels = [step.room(p) if labelled else None for p in revisits]
    times = np.zeros((2, n_frames))
    for k in range(n_frames):
        for i in ((0, 1) if k % 2 == 0 else (1, 0)):
            t0 = time.perf_counter_ns()
            mems[i].observe(feats[k], revisits[k], label=labels[k])
            times[i, k] = time.perf_counter_ns() - t0
    same = bool(np.array_equal(mems[0].episodic.weights_[: mems[0].episodic.high_],
                               mems[1].episodic.weights_[: mems[1].episodic.high_]))
    return {"revisit": revisit, "labelled": labelled, "same_map": same, "nodes": mems[0].episodic.n_nodes,
            "nodes_b": mems[1].episodic.n_nodes, "a_median_us": round(float(np.median(times[0])) / 1e3, 1),
            "b_median_us": round(float(np.median(times[1])) / 1e3, 1),
            "b_over_a": round(float(np.median(times[1] / times[0])), 4)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    ap.add_argument("--chunk", type=int, default=200)
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[1].parent / "shared" / "data"))
    ap.add_argument("--cache", type=Path)
    ap.add_argument("--step", choices=("jump", "drive"))
    ap.add_argument("--frames", type=int, default=4000, help="timed frames of --step")
    ap.add_argument("--unlabelled", action="store_true", help="--step on the unlabelled case")
    a = ap.parse_args()
    if a.chunk < 1 or a.frames < 1:
        raise SystemExit("--chunk and --frames must be at least 1")
    if a.step:
        tmp = Path(tempfile.mkdtemp(prefix="topomem-lockstep-"))
        sys.path.insert(0, str(tmp))
        trees = import_tree(a.a.resolve(), "tma", tmp), import_tree(a.b.resolve(), "tmb", tmp)
        print(json.dumps(step_case(trees, a.step, a.frames, not a.unlabelled)))
        shutil.rmtree(tmp, ignore_errors=True)
        return
    if a.cache is not None and a.cache.is_file():
        feats, poses, labels = pickle.loads(a.cache.read_bytes())
    else:
        feats, poses, labels = load(Path(a.data), RUNS.split(","))
        if a.cache is not None:
            a.cache.write_bytes(pickle.dumps((feats, poses, labels)))
    frames = [(f, np.asarray(p[:2], float), float(p[2]), z) for f, p, z in zip(feats, poses, labels)]
    tmp = Path(tempfile.mkdtemp(prefix="topomem-lockstep-"))
    sys.path.insert(0, str(tmp))
    trees = import_tree(a.a.resolve(), "tma", tmp), import_tree(a.b.resolve(), "tmb", tmp)
    out = {}
    for sched, kw in (("default", {}), ("off", dict(replay="off"))):
        mems = [t.Memory(t.MemoryParams(**kw)) for t in trees]
        times = np.zeros((2, len(frames)))
        for k, (f, xy, h, z) in enumerate(frames):
            for i in ((0, 1) if k % 2 == 0 else (1, 0)):
                t0 = time.thread_time_ns()
                mems[i].observe(f, xy, heading=h, label=z)
                times[i, k] = time.thread_time_ns() - t0
        ea, eb = mems[0].episodic, mems[1].episodic
        same = ea.n_nodes == eb.n_nodes and np.array_equal(ea.weights_[: ea.high_], eb.weights_[: eb.high_])
        n = (len(frames) - 1) // a.chunk * a.chunk  # (frame 0 loads the kernels)
        per = times[:, 1:1 + n].reshape(2, -1, a.chunk).sum(2)
        out[sched] = {"same_map": bool(same), "nodes": (ea.n_nodes, eb.n_nodes),
                      "a_us": round(times[0, 1:].mean() / 1e3, 2), "b_us": round(times[1, 1:].mean() / 1e3, 2),
                      "b_over_a": round(float(np.median(per[1] / per[0])), 4)}
    for t in ("a", "b"):
        out[f"default_over_off_{t}"] = round(out["default"][f"{t}_us"] / out["off"][f"{t}_us"], 3)
    print(json.dumps(out))
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
