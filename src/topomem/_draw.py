"""A draw without replacement that gives what NumPy's `Generator.choice` gives, without its cost.

`Generator.choice(live, size=k, replace=False)` takes 10 us a call on a warm cache and 30-70 us in
a running stream (docs/benchmarks.md), mostly its argument handling. For the populations the
replay draws from it runs Floyd's algorithm and then shuffles the k values it drew, each number
from `random_bounded_uint64(bitgen, 0, j)` (Lemire's method over the bit generator's 32-bit
draws). `draw` does the same steps in compiled code, on the same bit generator state (through
its ctypes interface: the state's address and its `next_uint32`), so the numbers drawn, their
order and the generator's state afterwards are NumPy's, bit for bit (tested against
`Generator.choice` over random seeds and sizes). Where NumPy would take its other branch (a tail
shuffle of a population over 10,000 when k exceeds a fiftieth of it), or a population reaches
2^32, it is NumPy's `choice` that is called.
"""

from __future__ import annotations

import ctypes

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

U32 = np.uint64(0xFFFFFFFF)


@intrinsic
def _next_uint32(typingctx, fn, state):
    """The bit generator's next_uint32(state), called through its address (both integers)."""
    sig = types.uint64(types.intp, types.intp)

    def codegen(context, builder, signature, args):
        void_p = ir.IntType(8).as_pointer()
        fnty = ir.FunctionType(ir.IntType(32), [void_p])
        f = builder.inttoptr(args[0], fnty.as_pointer())
        v = builder.call(f, [builder.inttoptr(args[1], void_p)])
        return builder.zext(v, ir.IntType(64))

    return sig, codegen


@njit(cache=True)
def _bounded(fn, state, rng):
    """NumPy's random_bounded_uint64(bitgen, 0, rng, 0, use_masked=0) for rng < 2^32 - 1: a
    uniform integer in [0, rng] by Lemire's method on 32-bit draws."""
    if rng == 0:
        return np.uint64(0)
    excl = np.uint64(rng) + np.uint64(1)
    m = _next_uint32(fn, state) * excl
    left = m & U32
    if left < excl:
        threshold = (U32 - np.uint64(rng)) % excl
        while left < threshold:
            m = _next_uint32(fn, state) * excl
            left = m & U32
    return m >> np.uint64(32)


@njit(cache=True)
def _mask(v):
    """The smallest 2^n - 1 >= v (NumPy's _gen_mask)."""
    v = np.uint64(v)
    for s in (1, 2, 4, 8, 16, 32):
        v |= v >> np.uint64(s)
    return np.int64(v)


@njit(cache=True)
def draw(fn, state, alive, n, k):
    """`Generator.choice(np.flatnonzero(alive[:n]), size=k, replace=False)`, Floyd's branch."""
    live = np.flatnonzero(alive[:n])
    pop = live.size
    idx = np.empty(k, dtype=np.int64)
    mask = _mask(int(1.2 * k))
    seen = np.full(mask + 1, -1, dtype=np.int64)
    for j in range(pop - k, pop):
        val = np.int64(_bounded(fn, state, j))
        loc = val & mask
        while seen[loc] != -1 and seen[loc] != val:
            loc = (loc + 1) & mask
        if seen[loc] == -1:  # val not drawn before
            seen[loc] = val
            idx[j - pop + k] = val
        else:  # take j instead
            loc = j & mask
            while seen[loc] != -1:
                loc = (loc + 1) & mask
            seen[loc] = j
            idx[j - pop + k] = j
    for i in range(k - 1, 0, -1):  # the shuffle of the k drawn
        j = np.int64(_bounded(fn, state, i))
        t = idx[j]
        idx[j] = idx[i]
        idx[i] = t
    out = np.empty(k, dtype=np.int64)
    for i in range(k):
        out[i] = live[idx[i]]
    return out


class Drawer:
    """Draws without replacement from the live slots with one Generator, as its `choice` would.
    Keeps the bit generator it read the addresses of (and with it those addresses valid); a
    Generator that is not this one's, or a bit generator without a ctypes interface, gets NumPy's
    `choice`."""

    def __init__(self):
        self._bg = None
        self._fn = self._state = 0

    def __getstate__(self):  # a copy (pickle, deepcopy) reads its own generator's addresses again
        return {}

    def __setstate__(self, state):
        self.__init__()

    def choice(self, rng: np.random.Generator, alive: np.ndarray, n: int, k: int) -> np.ndarray:
        bg = rng.bit_generator
        if bg is not self._bg:
            self._bg = bg
            try:
                c = bg.ctypes
                self._fn = ctypes.cast(c.next_uint32, ctypes.c_void_p).value or 0
                self._state = int(c.state_address)
            except (AttributeError, TypeError):
                self._fn = self._state = 0
        pop = int(np.count_nonzero(alive[:n]))
        if self._fn == 0 or not 0 <= k <= pop or pop >= 0xFFFFFFFF or (pop > 10000 and k > pop // 50):
            return rng.choice(np.flatnonzero(alive[:n]), size=k, replace=False)  # NumPy's other branches
        return draw(self._fn, self._state, alive, n, k)
