"""Two source trees of topomem timed against each other in one process, frame by frame: the
Freiburg seq1-3 stream of `stream.py` fed to a memory of each tree in lockstep.

Run: python benchmarks/lockstep.py A_SRC B_SRC [--chunk N] [--data ../shared/data] [--cache FILE]
  A_SRC, B_SRC  the `src` folders of two checkouts (e.g. a `git worktree` of the baseline, and src)
  --chunk N     frames per chunk (default 200): the ratio is the median over chunks of B's time
                over A's
  --cache FILE  keep the computed features in FILE (a pickle this script writes and reads back;
                only a file this script wrote: pickle runs code)

On this machine the speed drifts by up to 1.8x within minutes, so two trees timed one after the
other differ by more than most changes do. Here each frame goes to both memories, alternately
first, and each `observe` is timed with this thread's CPU clock; the two see the same moments of
the machine. The trees are imported as two packages (copies under /tmp named tma and tmb) and
must compute the same map (checked at the end: the same places and weights). Both memories share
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

sys.path.insert(0, str(Path(__file__).resolve().parent))
from stream import RUNS, load  # noqa: E402


def import_tree(src: Path, name: str, into: Path):
    """The package topomem of `src` imported as `name` (its imports are relative)."""
    if not (src / "topomem" / "__init__.py").is_file():
        raise SystemExit(f"{src} holds no topomem package")
    shutil.copytree(src / "topomem", into / name, ignore=shutil.ignore_patterns("__pycache__"))
    return importlib.import_module(name)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path)
    ap.add_argument("b", type=Path)
    ap.add_argument("--chunk", type=int, default=200)
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[1].parent / "shared" / "data"))
    ap.add_argument("--cache", type=Path)
    a = ap.parse_args()
    if a.chunk < 1:
        raise SystemExit("--chunk must be at least 1")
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
        if ea.n_nodes != eb.n_nodes or not np.array_equal(ea.weights_[: ea.high_], eb.weights_[: eb.high_]):
            raise SystemExit(f"the two trees learned different maps ({sched}): lockstep compares exact changes only")
        n = (len(frames) - 1) // a.chunk * a.chunk  # (frame 0 loads the kernels)
        per = times[:, 1:1 + n].reshape(2, -1, a.chunk).sum(2)
        out[sched] = {"a_us": round(times[0, 1:].mean() / 1e3, 2), "b_us": round(times[1, 1:].mean() / 1e3, 2),
                      "b_over_a": round(float(np.median(per[1] / per[0])), 4)}
    for t in ("a", "b"):
        out[f"default_over_off_{t}"] = round(out["default"][f"{t}_us"] / out["off"][f"{t}_us"], 3)
    print(json.dumps(out))
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
