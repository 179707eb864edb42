"""exp(x) in compiled code, inline: the kernels' K = exp(-T) without a call into the C library.

A call to libm's `exp` from a compiled loop costs the call and the registers it makes the loop save
around it: 1.9 us of a 2,000-place pass's 13 (benchmarks and figures: docs/benchmarks.md). `exp`
here is the algorithm of the C library this project runs on (glibc 2.28 and later, and musl,
both from Arm's optimized routines; the figures below are that algorithm's published constants):

    x = k ln2 / N + r,  N = 128, k an integer, |r| <= ln2 / 2N
    exp(x) = 2^(k / N) exp(r) ~= s (1 + t) (1 + r + C2 r^2 + ... + C5 r^5)

with 2^(j / N) ~= s_j (1 + t_j) from a table of s_j (the double nearest 2^(j/N)) and t_j (the
double nearest its relative error), and the sums taken as that library's x86-64 FMA build takes
them, each product fused into the add that follows it. `tests/test_exp.py` checks it against the
library's `exp` value for value (10^6 random arguments in the kernels' range and every edge of the
reduction's rounding): the same bits, so the maps are the same. Arguments of magnitude 512 or more
(and NaN) go to the library (its special cases: overflow, underflow and subnormal results).

The table is computed here at import, in decimal arithmetic, rather than written out.
"""

from __future__ import annotations

from decimal import Decimal, localcontext

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

N = 128
_INVLN2N = float.fromhex("0x1.71547652b82fep0") * N  # N / ln2
_SHIFT = float.fromhex("0x1.8p52")  # adding it rounds to an integer, kept in the low bits
_NEGLN2HIN = float.fromhex("-0x1.62e42fefa0000p-8")  # -ln2 / N, high part (exact times k)
_NEGLN2LON = float.fromhex("-0x1.cf79abc9e3b3ap-47")  # and the rest
_C2 = float.fromhex("0x1.ffffffffffdbdp-2")
_C3 = float.fromhex("0x1.555555555543cp-3")
_C4 = float.fromhex("0x1.55555cf172b91p-5")
_C5 = float.fromhex("0x1.1111167a4d017p-7")
_TINY = 2.0 ** -54  # below it exp(x) is 1 + x
_BIG = 512.0  # from it on, the library's special cases


def _table() -> tuple[np.ndarray, np.ndarray]:
    """(t_j as float64, bits of s_j less j 2^52 / N as uint64) for j < N: 2^(j/N) ~= s_j (1 + t_j),
    s_j the double nearest 2^(j/N), t_j the double nearest (2^(j/N) - s_j) / s_j. The exponent
    k // N is added to the bits of s_j (k 2^52 / N in all: the integer part shifts the exponent)."""
    tails = np.empty(N)
    bits = np.empty(N, dtype=np.uint64)
    with localcontext() as ctx:
        ctx.prec = 50
        ln2 = Decimal(2).ln()
        for j in range(N):
            v = (ln2 * j / N).exp()
            s = float(v)
            tails[j] = float((v - Decimal(s)) / Decimal(s))
            bits[j] = np.uint64(int(np.float64(s).view(np.uint64)) - (j << (52 - 7)))
    return tails, bits


_TAILS, _BITS = _table()


@intrinsic
def fma(typingctx, a, b, c):
    """a * b + c rounded once (LLVM's llvm.fma: the instruction where the CPU has it)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        d = ir.DoubleType()
        fn = builder.module.declare_intrinsic("llvm.fma", [d], ir.FunctionType(d, [d, d, d]))
        return builder.call(fn, args)

    return sig, codegen


@njit(cache=True)
def exp(x):
    """e^x, bit for bit the C library's `exp` (see the module's docstring)."""
    ax = abs(x)
    if ax < _TINY:
        return 1.0 + x
    if not ax < _BIG:  # (also NaN)
        return np.exp(x)
    kd = fma(x, _INVLN2N, _SHIFT)
    ki = np.float64(kd).view(np.uint64)
    kd = kd - _SHIFT
    r = fma(kd, _NEGLN2LON, fma(kd, _NEGLN2HIN, x))
    j = ki % np.uint64(N)
    sbits = _BITS[j] + (ki << np.uint64(52 - 7))
    r2 = r * r
    tmp = fma(r2 * r2, fma(r, _C5, _C4), fma(r2, fma(r, _C3, _C2), _TAILS[j] + r))
    s = np.uint64(sbits).view(np.float64)
    return fma(s, tmp, s)
