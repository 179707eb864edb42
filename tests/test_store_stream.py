"""A save that streams its arrays: it fits under an address-space cap that a save copying its
largest array (as the save before did: a copy of each array, then its bytes) would exceed."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np

import topomem

CHILD = textwrap.dedent("""
    import json, resource, sys
    import numpy as np
    from pathlib import Path
    from topomem import Memory

    out = Path(sys.argv[1])
    rng = np.random.default_rng(5)
    D = 4096
    proj = rng.normal(0, 1.5, (D, 2))
    mem = Memory(seed=5)
    i = 0
    while mem.episodic is None or mem.episodic.n_nodes < 800:
        p = np.array([0.06 * (i % 200), 0.5 * (i // 200)])
        # a label per 4 m of every row: a campus of many rooms
        mem.observe(np.cos(proj @ p + np.arange(D)), p, label=f"room-{int(p[0] // 4)}-{i // 200}")
        i += 1
    # warm: the first save compiles and imports what a save needs
    mem.save(out.with_suffix(".warm.db"))
    ep = mem.episodic
    n = ep.high_
    largest = ep.state_[:n].nbytes
    dense_labels = n * len(mem.labels_) * 8
    def vm():
        for line in open("/proc/self/status"):
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    cap = vm() + largest // 2
    resource.setrlimit(resource.RLIMIT_AS, (cap, resource.RLIM_INFINITY))
    mem.save(out)
    saved = True
    try:  # what the copying save did first: a copy of the largest array, then its bytes
        copy = ep.state_[:n].copy()
        blob = copy.tobytes()
        copied = True
    except MemoryError:
        copied = False
    print(json.dumps({"saved": saved, "copied": copied, "largest": largest, "dense_labels": dense_labels,
                      "labels": len(mem.labels_), "places": ep.n_nodes}))
""")


def test_a_save_fits_under_a_memory_cap_that_a_copying_save_exceeds(tmp_path):
    src = str(Path(topomem.__file__).resolve().parents[1])
    env = {**os.environ, "PYTHONPATH": src + os.pathsep + os.environ.get("PYTHONPATH", "")}
    r = subprocess.run([sys.executable, "-c", CHILD, str(tmp_path / "map.db")], capture_output=True, text=True,
                       env=env, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got["saved"] and not got["copied"], got
    # the file written under the cap is a whole map: it loads and holds what the memory held
    back = topomem.Memory.load(tmp_path / "map.db")
    warm = topomem.Memory.load(tmp_path / "map.warm.db")
    assert back.episodic.n_nodes == got["places"] == warm.episodic.n_nodes
    assert len(back.labels_) == got["labels"]
    assert np.array_equal(back.episodic.state_[: back.episodic.high_], warm.episodic.state_[: warm.episodic.high_])
    assert np.array_equal(np.asarray(back.episodic.labels_)[: back.episodic.high_],
                          np.asarray(warm.episodic.labels_)[: warm.episodic.high_])
