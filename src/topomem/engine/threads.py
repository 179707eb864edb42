"""How many BLAS threads the memory may use, so that it never oversubscribes a shared computer.

The compiled step (engines numba and numba32) runs on the calling thread and calls no BLAS. What
still calls BLAS (the NumPy reference engine, and `Memory.regions()` behind `to_networkx` and
`save`) runs inside `limit(n)`, with n from `MemoryParams.threads`, else the TOPOMEM_THREADS
environment variable, else 1.
"""

from __future__ import annotations

import os

_controller = None


def resolve(threads: int = 0) -> int:
    """The thread count to use: `threads` if > 0, else TOPOMEM_THREADS, else 1."""
    if threads > 0:
        return int(threads)
    raw = os.environ.get("TOPOMEM_THREADS", "").strip()
    if not raw:
        return 1
    try:
        n = int(raw)
    except ValueError:
        n = 0
    if n < 1:
        raise ValueError(f"TOPOMEM_THREADS must be an integer >= 1, got {raw!r}")
    return n


def limit(n: int):
    """A context manager that holds the BLAS libraries to n threads and restores them after."""
    global _controller
    if _controller is None:
        from threadpoolctl import ThreadpoolController

        _controller = ThreadpoolController()
    return _controller.limit(limits=int(n), user_api="blas")


def blas_threads() -> int:
    """The thread count of the first BLAS library loaded (for tests and reports); 0 if none."""
    global _controller
    if _controller is None:
        from threadpoolctl import ThreadpoolController

        _controller = ThreadpoolController()
    libs = _controller.select(user_api="blas").lib_controllers
    return libs[0].num_threads if libs else 0
