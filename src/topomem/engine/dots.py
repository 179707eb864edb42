"""The compiled pass's arithmetic: dot products of the low columns (four rows side by side), a
row's energy T and its K, the box bounds of blocks of slots, the ranking of the best two, and the
bounded pass's fallbacks (`settle`, `gathered`). Used by `engine.scan`.

The distance splits the columns in two. "Low" columns (features, whose values are at most 1 in
magnitude) use the expansion |w|^2 - 2 w.q + |q|^2 over `low`, which is either the float64 state
itself or a float32 copy of those columns (half the memory traffic); "high" columns (positions /
l_p, which reach hundreds) are summed as (w - q)^2 in float64 from the state, so that the
expansion never cancels large numbers in single precision.
"""

from __future__ import annotations

from math import exp as _exp

import numpy as np
from numba import njit

from topomem.engine import BOX_GROUP

# Reassociation lets LLVM vectorize the sums; inf and NaN keep their IEEE meaning.
FASTMATH = {"reassoc", "contract"}

# A K below 2^-57 changes no later energy: in T = d c_in + c_rec - c_rec K the last term is under
# a quarter of an ulp of c_rec <= the sum, in any order of the sums (fastmath may reassociate), so it
# rounds away. exp(-40) < 4.3e-18 < 2^-57: the pass writes K = 0 for every node with T >= 40, and
# skips the blocks of four slots that the position bound puts there. Every energy, decision and
# weight is then bit for bit the pass that writes exp(-T) everywhere; only those stored K differ, by
# less than 4.3e-18 (the NumPy reference writes exp(-T)).
BOUND_T = 40.0

# The pass tests the box of a group of GROUP blocks before the blocks' own (irkm.box_rows).
GROUP = BOX_GROUP


@njit(cache=True, fastmath=FASTMATH, inline="always")
def dot4_rows(low, qlow, j0, j1, j2, j3, zero):
    """low[j] . qlow for the four rows j0..j3, anywhere, in one pass (each query load serves four
    rows). Each row's sum is the same in whichever of the four places it is (tests/test_engines.py
    checks), so a row gathered with any three others sums as in its own block (`dot4`)."""
    s0 = zero
    s1 = zero
    s2 = zero
    s3 = zero
    for i in range(low.shape[1]):
        v = qlow[i]
        s0 += low[j0, i] * v
        s1 += low[j1, i] * v
        s2 += low[j2, i] * v
        s3 += low[j3, i] * v
    return s0, s1, s2, s3


@njit(cache=True, fastmath=FASTMATH)
def dot4(low, qlow, j, zero):
    """low[j + r] . qlow for r < 4: the block of four rows from j (`dot4_rows`)."""
    return dot4_rows(low, qlow, j, j + 1, j + 2, j + 3, zero)


@njit(cache=True, fastmath=FASTMATH)
def _dot1(low, qlow, j, zero):
    s = zero
    for i in range(low.shape[1]):
        s += low[j, i] * qlow[i]
    return s


@njit(cache=True, fastmath=FASTMATH, inline="always")
def dot_block(low, qlow, b, n, zero, out):
    """out[j] = low[j] . qlow for the rows of block b (rows 4b..4b+3 below n). A block of four whole
    rows takes the four-row pass, the tail rows of [0, n) one at a time, so that a row's sum is
    the same whether its block is computed alone or in the pass over all of them (`dots`)."""
    j = 4 * b
    if j + 4 <= n:
        s0, s1, s2, s3 = dot4(low, qlow, j, zero)
        out[j] = s0
        out[j + 1] = s1
        out[j + 2] = s2
        out[j + 3] = s3
    else:
        while j < n:
            out[j] = _dot1(low, qlow, j, zero)
            j += 1


@njit(cache=True, fastmath=FASTMATH)
def dots(low, qlow, n, zero, out):
    """out[j] = low[j] . qlow for j < n, block by block."""
    for b in range((n + 3) // 4):
        dot_block(low, qlow, b, n, zero, out)


@njit(cache=True, fastmath=FASTMATH)
def _energy(j, dot, qn, lown, hi, q, hi_cols, alpha, c_in, c_rec, kernel):
    """T_j from the row's low-column dot product and its high columns summed as differences."""
    d = lown[j] - 2.0 * dot + qn
    if d < 0.0:  # rounding
        d = 0.0
    for i in range(hi_cols.size):
        k = hi_cols[i]
        e = hi[j, i] - q[k]
        d += alpha[k] * e * e
    return d * c_in + c_rec - c_rec * kernel[j]


@njit(cache=True)
def block_bound(box, b, q, hi_cols, alpha, c_in):
    """A lower bound on T_j over the nodes of block b from its box of high columns alone: the
    low-column distance and the recursion term are >= 0. inf for a block with no node."""
    h = hi_cols.size
    s = 0.0
    for i in range(h):
        lo = box[b, i]
        up = box[b, h + i]
        if lo > up:
            return np.inf
        k = hi_cols[i]
        v = q[k]
        g = 0.0
        if v < lo:
            g = lo - v
        elif v > up:
            g = v - up
        s += alpha[k] * g * g
    return s * c_in


@njit(cache=True)
def block_bound2(box, b, v0, v1, a0, a1, c_in):
    """`block_bound` where there are two high columns (the positions), the query's values v0, v1
    and their weights a0, a1 given: the same operations in the same order, so the same value, with
    no index loads and no branches on where the query lies (0.5 us of a 2,000-place pass)."""
    lo0 = box[b, 0]
    lo1 = box[b, 1]
    up0 = box[b, 2]
    up1 = box[b, 3]
    if lo0 > up0 or lo1 > up1:
        return np.inf
    g0 = max(lo0 - v0, v0 - up0, 0.0)  # (lo - v, v - up or 0: at most one of them is positive)
    g1 = max(lo1 - v1, v1 - up1, 0.0)
    s = 0.0
    s += a0 * g0 * g0
    s += a1 * g1 * g1
    return s * c_in


@njit(cache=True)
def rank_two(j, t, best, second, t_best, t_second):
    """Row j of energy t into the best two so far (strict <: the lowest slot on ties)."""
    if t < t_best:
        return j, best, t, t_best
    if t < t_second:
        return best, j, t_best, t
    return best, second, t_best, t_second


@njit(cache=True)
def rank_any(j, t, best, second, t_best, t_second):
    """`rank_two` for rows met in any order: by T, then by slot (what `rank_two` gives rows met in
    ascending order: the lowest slot on ties), so the best two do not depend on the order."""
    if t < t_best or (t == t_best and j < best):
        return j, best, t, t_best
    if t < t_second or (t == t_second and j < second):
        return best, j, t_best, t
    return best, second, t_best, t_second


@njit(cache=True)
def select(n, alive, tarr, skip, gskip):
    """Winner and second by T over rows [0, n) in ascending order (strict <: the lowest slot on
    ties), rows of skipped blocks left out (a group skipped whole, `gskip`, at one test)."""
    best = -1
    second = -1
    t_best = np.inf
    t_second = np.inf
    nb = (n + 3) // 4
    for g in range(gskip.size):
        if gskip[g]:
            continue
        for b in range(g * GROUP, min(g * GROUP + GROUP, nb)):
            if skip[b]:
                continue
            for j in range(4 * b, min(4 * b + 4, n)):
                if alive[j]:
                    best, second, t_best, t_second = rank_two(j, tarr[j], best, second, t_best, t_second)
    return best, second, t_best, t_second


@njit(cache=True, fastmath=FASTMATH, inline="always")
def energy_k(j, dot, qn, lown, hi, q, hi_cols, alpha, c_in, c_rec, kernel, zero_t):
    """T_j (`_energy`), and K_j(t) written over K_j(t-1), which no other row reads: exp(-T_j), or
    0.0 from `zero_t` on."""
    t = _energy(j, dot, qn, lown, hi, q, hi_cols, alpha, c_in, c_rec, kernel)
    kernel[j] = _exp(-t) if t < zero_t else 0.0
    return t


@njit(cache=True, fastmath=FASTMATH)
def settle(low, qlow, n, zero, scratch, en, alive, tarr, skip, gskip, glb, box, nb, ranked, fresh):
    """The bounded pass's fallback when the nodes below the bound do not settle the best two:
    the skipped blocks in ascending order of their bound, computed (T into `tarr`, K written as
    `energy_k` does, their `skip` and their group's `gskip` cleared) until the next block's bound
    exceeds the second T so far. A block left has every T above the second's, so no node of it can
    be winner or second, ties included. A block whose bound, or whose group's (`glb`), already
    exceeds the second T at the start is never computed: it is not even ranked. With `fresh`, a row's K(t-1) is 1 (written just before its
    energy is: `scan`'s fresh recurrence). Returns the rows computed."""
    qn, lown, hi, q, hi_cols, alpha, c_in, c_rec, kernel, zero_t = en
    best, second, t_best, t_second = ranked
    lbs = np.empty(nb)
    order = np.empty(nb, dtype=np.int64)
    cnt = 0
    for g in range(gskip.size):
        if gskip[g] and second >= 0 and glb[g] > t_second:
            continue  # (each block's bound >= its group's)
        for b in range(g * GROUP, min(g * GROUP + GROUP, nb)):
            if skip[b]:
                lb = block_bound(box, b, q, hi_cols, alpha, c_in)
                if second >= 0 and lb > t_second:
                    continue
                lbs[cnt] = lb
                order[cnt] = b
                cnt += 1
    rank = np.argsort(lbs[:cnt])
    rows = 0
    for r in range(cnt):
        lb = lbs[rank[r]]
        if lb == np.inf or (second >= 0 and lb > t_second):
            break
        b = order[rank[r]]
        dot_block(low, qlow, b, n, zero, scratch)
        end = min(4 * b + 4, n)
        for j in range(4 * b, end):
            if alive[j]:
                if fresh:
                    kernel[j] = 1.0
                t = energy_k(j, scratch[j], qn, lown, hi, q, hi_cols, alpha, c_in, c_rec, kernel, zero_t)
                tarr[j] = t
                best, second, t_best, t_second = rank_two(j, t, best, second, t_best, t_second)
            else:
                kernel[j] = 0.0
        rows += end - 4 * b
        skip[b] = False
        gskip[b // GROUP] = False
    return rows


@njit(cache=True, fastmath=FASTMATH)
def high_sum(j, hi, q, hi_cols, alpha):
    """The high columns' part of row j's distance, sum of alpha (w - q)^2, in `_energy`'s order."""
    s = 0.0
    for i in range(hi_cols.size):
        k = hi_cols[i]
        e = hi[j, i] - q[k]
        s += alpha[k] * e * e
    return s


@njit(cache=True, fastmath=FASTMATH)
def gathered(low, qlow, rows, m, zero, en, tarr, ranked, rank, fresh):
    """T (into `tarr`) and K(t) of the m <= 4 live rows listed in `rows`, their dot products in one
    `dot4_rows` pass (a short list padded with its first row), ranked (`rank_any`) with `rank`;
    with `fresh`, each row's K(t-1) is 1 (`settle`)."""
    qn, lown, hi, q, hi_cols, alpha, c_in, c_rec, kernel, zero_t = en
    best, second, t_best, t_second = ranked
    j0 = rows[0]
    j1 = rows[1] if m > 1 else j0
    j2 = rows[2] if m > 2 else j0
    j3 = rows[3] if m > 3 else j0
    d0, d1, d2, d3 = dot4_rows(low, qlow, j0, j1, j2, j3, zero)
    for r in range(m):
        j = rows[r]
        dot = d0 if r == 0 else (d1 if r == 1 else (d2 if r == 2 else d3))
        if fresh:
            kernel[j] = 1.0
        t = energy_k(j, dot, qn, lown, hi, q, hi_cols, alpha, c_in, c_rec, kernel, zero_t)
        tarr[j] = t
        if rank:
            best, second, t_best, t_second = rank_any(j, t, best, second, t_best, t_second)
    return best, second, t_best, t_second


# The row test's margin: a row's T is at least its high columns' sum times c_in (the low columns'
# part and the recursion are >= 0); both are computed in floating point, so a row is passed over
# only where that lower bound, shrunk by a relative 1e-9 (far above their rounding), reaches the bound.
LB_SHRINK = 1.0 - 1e-9
