"""Where the compiled code's time goes, by function: the Freiburg seq1-3 stream of `stream.py` fed
through Memory.observe under `perf`, with the numba kernels named.

Run (Linux, perf installed):
    NUMBA_CACHE_DIR=$(mktemp -d) python benchmarks/perfmap.py [--schedule default|off] [--rounds N] &
    sleep 1; while [ ! -s /tmp/topomem-perfmap.pid ]; do sleep 0.5; done
    perf record -F 4000 -p $(cat /tmp/topomem-perfmap.pid) -o perf.data
    perf report -i perf.data --no-children --sort sym

perf names JIT code from /tmp/perf-PID.map. This script writes one after a warm-up stream: every
function of every compiled kernel's library (inlined helpers fold into their caller), each up to
the next one's address. The kernels must be compiled in this process, not loaded from numba's
cache (a cached library keeps no module to list), hence the empty NUMBA_CACHE_DIR. The pid file
is written once the map is, and `perf record` stops when the stream ends.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
from numba.core.registry import CPUDispatcher

from stream import RUNS, load
from topomem import Memory, MemoryParams

PID_FILE = Path("/tmp/topomem-perfmap.pid")


def kernel_symbols() -> list[tuple[int, str]]:
    """(address, name) of every function in the loaded topomem kernels' libraries."""
    out = set()
    for mod in list(sys.modules.values()):
        if not getattr(mod, "__name__", "").startswith("topomem"):
            continue
        for name, d in vars(mod).items():
            if not isinstance(d, CPUDispatcher):
                continue
            for cres in d.overloads.values():
                lib = cres.library
                try:
                    functions = list(lib._final_module.functions)
                except Exception:  # loaded from the cache: no module
                    continue
                for fn in functions:
                    if fn.is_declaration:
                        continue
                    try:
                        addr = lib.get_pointer_to_function(fn.name)
                    except Exception:
                        continue
                    if addr:
                        out.add((addr, fn.name.split("topomem")[-1][:80]))
    return sorted(out)


def write_perf_map(path: Path | None = None) -> int:
    """Write /tmp/perf-<pid>.map for the kernels loaded so far. Returns the entries written."""
    syms = kernel_symbols()
    path = path or Path(f"/tmp/perf-{os.getpid()}.map")
    with path.open("w") as fh:
        for i, (addr, name) in enumerate(syms):
            size = min(syms[i + 1][0] - addr if i + 1 < len(syms) else 1 << 16, 1 << 20)
            fh.write(f"{addr:x} {size:x} {name}\n")
    return len(syms)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=str(Path(__file__).resolve().parents[1].parent / "shared" / "data"))
    ap.add_argument("--schedule", choices=("default", "off"), default="default")
    ap.add_argument("--rounds", type=int, default=4, help="streams fed once perf is attached")
    a = ap.parse_args()
    feats, poses, labels = load(Path(a.data), RUNS.split(","))
    params = dict(replay="off") if a.schedule == "off" else {}
    frames = [(f, np.asarray(p[:2], float), float(p[2]), z) for f, p, z in zip(feats, poses, labels)]

    def stream():
        mem = Memory(MemoryParams(**params))
        for f, xy, h, z in frames:
            mem.observe(f, xy, heading=h, label=z)
        mem.replay()

    stream()  # compiles (or loads) every kernel the stream calls
    n = write_perf_map()
    if n == 0:
        print("no kernel symbols: run with an empty NUMBA_CACHE_DIR so that the kernels compile here", file=sys.stderr)
    PID_FILE.write_text(str(os.getpid()))
    print(f"pid {os.getpid()}: {n} kernel functions mapped; attach perf now", flush=True)
    time.sleep(1.0)
    for _ in range(a.rounds):
        stream()
    PID_FILE.unlink(missing_ok=True)


if __name__ == "__main__":
    main()
