"""The compiled per-frame step of a layer (numba, no Python objects inside the loops).

`scan` is one pass over the slots that builds the query [x ; C(t)], computes every node's energy
T_j = d_j / (2 sigma_i^2) + (1 - K_j(t-1)) / sigma^2, writes K_j(t) = exp(-T_j) back (0 where T_j >= BOUND_T), and keeps
the winner and the second on the way: no temporaries, no BLAS, one thread. `adapt` is Eq. 9 and
Eq. 10 for the winner and its neighbours, with their cached norms. `irkm.IRKM` keeps the NumPy
code of the same equations as the reference that the tests compare these against.

The distance splits the columns in two. "Low" columns (features, whose values are at most 1 in
magnitude) use the expansion |w|^2 - 2 w.q + |q|^2 over `low`, which is either the float64 state
itself or a float32 copy of those columns (half the memory traffic); "high" columns (positions /
l_p, which reach hundreds) are summed as (w - q)^2 in float64 from the state, so that the
expansion never cancels large numbers in single precision.
"""

from __future__ import annotations

from math import exp as _exp

import numpy as np
from numba import njit, types
from numba.experimental import structref
from numba.extending import intrinsic

from topomem.engine import edges as _edges
from topomem.engine import rows as _rows
from topomem.engine import vcounts as _vcounts
from topomem.engine.schedule import replay_quota
from topomem.engine import BOX_GROUP

# Reassociation lets LLVM vectorize the sums; inf and NaN keep their IEEE meaning.
_FASTMATH = {"reassoc", "contract"}

# A K below 2^-57 changes no later energy: in T = d c_in + c_rec - c_rec K the last term is under
# a quarter of an ulp of c_rec <= the sum, in any order of the sums (fastmath may reassociate), so it
# rounds away. exp(-40) < 4.3e-18 < 2^-57: the pass writes K = 0 for every node with T >= 40, and
# skips the blocks of four slots that the position bound puts there. Every energy, decision and
# weight is then bit for bit the pass that writes exp(-T) everywhere; only those stored K differ, by
# less than 4.3e-18 (the NumPy reference writes exp(-T)).
BOUND_T = 40.0

# The pass tests the box of a group of GROUP blocks before the blocks' own (irkm.box_rows).
GROUP = BOX_GROUP


@njit(cache=True, fastmath=_FASTMATH, inline="always")
def _dot4_rows(low, qlow, j0, j1, j2, j3, zero):
    """low[j] . qlow for the four rows j0..j3, anywhere, in one pass (each query load serves four
    rows). Each row's sum is the same in whichever of the four places it is (tests/test_engines.py
    checks), so a row gathered with any three others sums as in its own block (`_dot4`)."""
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


@njit(cache=True, fastmath=_FASTMATH)
def _dot4(low, qlow, j, zero):
    """low[j + r] . qlow for r < 4: the block of four rows from j (`_dot4_rows`)."""
    return _dot4_rows(low, qlow, j, j + 1, j + 2, j + 3, zero)


@njit(cache=True, fastmath=_FASTMATH)
def _dot1(low, qlow, j, zero):
    s = zero
    for i in range(low.shape[1]):
        s += low[j, i] * qlow[i]
    return s


@njit(cache=True, fastmath=_FASTMATH, inline="always")
def _dot_block(low, qlow, b, n, zero, out):
    """out[j] = low[j] . qlow for the rows of block b (rows 4b..4b+3 below n). A block of four whole
    rows takes the four-row pass, the tail rows of [0, n) one at a time, so that a row's sum is
    the same whether its block is computed alone or in the pass over all of them (`_dots`)."""
    j = 4 * b
    if j + 4 <= n:
        s0, s1, s2, s3 = _dot4(low, qlow, j, zero)
        out[j] = s0
        out[j + 1] = s1
        out[j + 2] = s2
        out[j + 3] = s3
    else:
        while j < n:
            out[j] = _dot1(low, qlow, j, zero)
            j += 1


@njit(cache=True, fastmath=_FASTMATH)
def _dots(low, qlow, n, zero, out):
    """out[j] = low[j] . qlow for j < n, block by block."""
    for b in range((n + 3) // 4):
        _dot_block(low, qlow, b, n, zero, out)


@njit(cache=True, fastmath=_FASTMATH)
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
def _block_bound(box, b, q, hi_cols, alpha, c_in):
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
def _block_bound2(box, b, v0, v1, a0, a1, c_in):
    """`_block_bound` where there are two high columns (the positions), the query's values v0, v1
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
def _rank(j, t, best, second, t_best, t_second):
    """Row j of energy t into the best two so far (strict <: the lowest slot on ties)."""
    if t < t_best:
        return j, best, t, t_best
    if t < t_second:
        return best, j, t_best, t
    return best, second, t_best, t_second


@njit(cache=True)
def _rank_any(j, t, best, second, t_best, t_second):
    """`_rank` for rows met in any order: by T, then by slot (what `_rank` gives rows met in
    ascending order: the lowest slot on ties), so the best two do not depend on the order."""
    if t < t_best or (t == t_best and j < best):
        return j, best, t, t_best
    if t < t_second or (t == t_second and j < second):
        return best, j, t_best, t
    return best, second, t_best, t_second


@njit(cache=True)
def _select(n, alive, tarr, skip):
    """Winner and second by T over rows [0, n) in ascending order (strict <: the lowest slot on
    ties), rows of skipped blocks left out."""
    best = -1
    second = -1
    t_best = np.inf
    t_second = np.inf
    for j in range(n):
        if not alive[j] or skip[j >> 2]:
            continue
        best, second, t_best, t_second = _rank(j, tarr[j], best, second, t_best, t_second)
    return best, second, t_best, t_second


@njit(cache=True, fastmath=_FASTMATH, inline="always")
def _energy_k(j, dot, qn, lown, hi, q, hi_cols, alpha, c_in, c_rec, kernel, zero_t):
    """T_j (`_energy`), and K_j(t) written over K_j(t-1), which no other row reads: exp(-T_j), or
    0.0 from `zero_t` on."""
    t = _energy(j, dot, qn, lown, hi, q, hi_cols, alpha, c_in, c_rec, kernel)
    kernel[j] = _exp(-t) if t < zero_t else 0.0
    return t


@njit(cache=True, fastmath=_FASTMATH)
def _settle(low, qlow, n, zero, scratch, qn, lown, hi, q, hi_cols, alpha, c_in, c_rec, kernel, zero_t, alive, tarr,
            skip, gskip, box, nb, best, second, t_best, t_second):
    """The bounded pass's fallback when the nodes below the bound do not settle the best two:
    the skipped blocks in ascending order of their bound, computed (T into `tarr`, K written as
    `_energy_k` does, their `skip` and their group's `gskip` cleared) until the next block's bound
    exceeds the second T so far. A block left has every T above the second's, so no node of it can
    be winner or second, ties included. Returns the rows computed."""
    lbs = np.empty(nb)
    order = np.empty(nb, dtype=np.int64)
    cnt = 0
    for b in range(nb):
        if skip[b]:
            lbs[cnt] = _block_bound(box, b, q, hi_cols, alpha, c_in)
            order[cnt] = b
            cnt += 1
    rank = np.argsort(lbs[:cnt])
    rows = 0
    for r in range(cnt):
        lb = lbs[rank[r]]
        if lb == np.inf or (second >= 0 and lb > t_second):
            break
        b = order[rank[r]]
        _dot_block(low, qlow, b, n, zero, scratch)
        end = min(4 * b + 4, n)
        for j in range(4 * b, end):
            if alive[j]:
                t = _energy_k(j, scratch[j], qn, lown, hi, q, hi_cols, alpha, c_in, c_rec, kernel, zero_t)
                tarr[j] = t
                best, second, t_best, t_second = _rank(j, t, best, second, t_best, t_second)
            else:
                kernel[j] = 0.0
        rows += end - 4 * b
        skip[b] = False
        gskip[b // GROUP] = False
    return rows


@njit(cache=True, fastmath=_FASTMATH)
def _high_sum(j, hi, q, hi_cols, alpha):
    """The high columns' part of row j's distance, sum of alpha (w - q)^2, in `_energy`'s order."""
    s = 0.0
    for i in range(hi_cols.size):
        k = hi_cols[i]
        e = hi[j, i] - q[k]
        s += alpha[k] * e * e
    return s


@njit(cache=True, fastmath=_FASTMATH)
def _gathered(low, qlow, rows, m, zero, qn, lown, hi, q, hi_cols, alpha, c_in, c_rec, kernel, zero_t, tarr, best,
              second, t_best, t_second, rank):
    """T (into `tarr`) and K(t) of the m <= 4 live rows listed in `rows`, their dot products in one
    `_dot4_rows` pass (a short list padded with its first row), ranked (`_rank_any`) with `rank`."""
    j0 = rows[0]
    j1 = rows[1] if m > 1 else j0
    j2 = rows[2] if m > 2 else j0
    j3 = rows[3] if m > 3 else j0
    d0, d1, d2, d3 = _dot4_rows(low, qlow, j0, j1, j2, j3, zero)
    for r in range(m):
        j = rows[r]
        dot = d0 if r == 0 else (d1 if r == 1 else (d2 if r == 2 else d3))
        t = _energy_k(j, dot, qn, lown, hi, q, hi_cols, alpha, c_in, c_rec, kernel, zero_t)
        tarr[j] = t
        if rank:
            best, second, t_best, t_second = _rank_any(j, t, best, second, t_best, t_second)
    return best, second, t_best, t_second


# The row test's margin: a row's T is at least its high columns' sum times c_in (the low columns'
# part and the recursion are >= 0); both are computed in floating point, so a row is passed over
# only where that lower bound, shrunk by a relative 1e-9 (far above their rounding), reaches the bound.
_LB_SHRINK = 1.0 - 1e-9


@njit(cache=True, fastmath=_FASTMATH)
def scan(x, prev, beta, dim, nctx, alpha, low_cols, hi_cols, state, low, lown, hi, alive, kernel, n, q, qlow,
         zero, c_in, c_rec, scratch, box, zero_t, use_bound, tarr, skip, row_test):
    """One step's pass over slots [0, n). Writes q = [x ; C(t)] and K(t) into `kernel`, K(t) = 0.0
    where T >= `zero_t` (BOUND_T: no later energy can tell) except for the winner, whose K is its
    activity. Returns (best, second, T_best, rows computed); second is -1 when fewer than two
    slots are alive. `hi` holds the high columns of
    the state, compact; `scratch` and `tarr` at least n floats, `skip` at least n / 4 flags.

    With `use_bound`, a block of four slots whose box of high columns (`box`, see `box_block`)
    puts every node's T at or above `zero_t` is not computed: its K(t) is written as 0.0, as the
    full pass would, and it cannot be winner or second unless fewer than two computed nodes lie
    below the bound (then the skipped blocks are computed nearest bound first until the rest
    cannot hold the best two, `_settle`): bit for bit the pass without the bound.

    With `row_test` (live inputs of a layer whose slots are reused in any order, so that a block's
    box may span rows far apart: `IRKM.row_test`), each live row of a block its box does not skip
    has its T bounded by its own high columns too, and a row whose bound reaches `zero_t` is
    passed over. Its K(t) is 0.0 and it cannot be winner or second, unless the
    rows computed do not settle the best two; then the rows passed over are computed nearest bound
    first until the rest lie beyond the second's T. The other rows of a block with rows passed
    over take their dot products four at a time with those of other such blocks (`_dot4_rows`:
    `_dot4`'s sums); a block without, or the last one if [0, n) cuts it short, is computed whole.
    Rows are then ranked by T and then slot (`_rank_any`), which is the full pass's order
    whatever the order they are met in."""
    for k in range(dim):
        q[k] = x[k]
    for k in range(nctx):
        if prev < 0:
            q[dim + k] = 0.0
        else:
            q[dim + k] = beta * state[prev, k] + (1.0 - beta) * state[prev, dim + k]
    qn = 0.0
    for i in range(low_cols.size):
        k = low_cols[i]
        v = alpha[k] * q[k]
        qlow[i] = v
        qn += v * q[k]
    if not use_bound:
        _dots(low, qlow, n, zero, scratch)
        best = -1
        second = -1
        t_best = np.inf
        t_second = np.inf
        for j in range(n):
            if not alive[j]:
                kernel[j] = 0.0
                continue
            t = _energy_k(j, scratch[j], qn, lown, hi, q, hi_cols, alpha, c_in, c_rec, kernel, zero_t)
            best, second, t_best, t_second = _rank(j, t, best, second, t_best, t_second)
        if best >= 0:  # the winner's K is its activity: exact, however small
            kernel[best] = _exp(-t_best)
        return best, second, t_best, n
    nb = (n + 3) // 4
    nblk = alive.size // 4
    ng = (nb + GROUP - 1) // GROUP
    gskip = np.empty(ng, dtype=np.bool_)
    min_skip = np.inf
    rows = 0
    best = -1
    second = -1
    t_best = np.inf
    t_second = np.inf
    buf = np.empty(4 if row_test else 0, dtype=np.int64)  # (row_test) rows waiting for their dot products
    nbuf = 0
    passed = np.empty(4 * nb if row_test else 0, dtype=np.int64)  # live rows passed over by their own bound
    npassed = 0
    min_row = np.inf  # their least bound
    two = hi_cols.size == 2  # (the positions: `_block_bound2`)
    k0 = hi_cols[0] if two else 0
    k1 = hi_cols[1] if two else 0
    v0, v1, a0, a1 = q[k0], q[k1], alpha[k0], alpha[k1]
    for g in range(ng):
        b0 = g * GROUP
        b1 = min(b0 + GROUP, nb)
        if two:
            lb = _block_bound2(box, nblk + g, v0, v1, a0, a1, c_in)
        else:
            lb = _block_bound(box, nblk + g, q, hi_cols, alpha, c_in)
        gskip[g] = lb >= zero_t
        if gskip[g]:  # every block of the group lies at or beyond the bound (each block's >= the group's)
            for b in range(b0, b1):
                skip[b] = True
            if lb < min_skip:
                min_skip = lb
            continue
        for b in range(b0, b1):
            # (with the row test, each row of a block its box keeps is tested too: a box may span
            # rows far apart there, or be as tight as the rows, where the regions follow the path)
            if two:
                lb = _block_bound2(box, b, v0, v1, a0, a1, c_in)
            else:
                lb = _block_bound(box, b, q, hi_cols, alpha, c_in)
            skip[b] = lb >= zero_t
            if skip[b]:
                if lb < min_skip:
                    min_skip = lb
                continue
            end = min(4 * b + 4, n)
            out = 0  # live rows whose own bound puts them at or beyond it (their bound kept in tarr)
            for j in range(4 * b, end if row_test else 4 * b):
                if alive[j]:
                    lbj = _high_sum(j, hi, q, hi_cols, alpha) * c_in
                    tarr[j] = lbj
                    if lbj * _LB_SHRINK >= zero_t:
                        out += 1
            if out == 0 or end < 4 * b + 4:  # the whole block, as the pass without the row test
                _dot_block(low, qlow, b, n, zero, scratch)
                rows += end - 4 * b
                for j in range(4 * b, end):
                    if not alive[j]:
                        kernel[j] = 0.0
                    else:
                        t = _energy_k(j, scratch[j], qn, lown, hi, q, hi_cols, alpha, c_in, c_rec, kernel, zero_t)
                        tarr[j] = t
                        best, second, t_best, t_second = _rank_any(j, t, best, second, t_best, t_second)
                continue
            for j in range(4 * b, end):
                if not alive[j]:
                    kernel[j] = 0.0
                elif tarr[j] * _LB_SHRINK >= zero_t:
                    passed[npassed] = j
                    npassed += 1
                    if tarr[j] < min_row:
                        min_row = tarr[j]
                else:
                    buf[nbuf] = j
                    nbuf += 1
                    rows += 1
                    if nbuf == 4:
                        best, second, t_best, t_second = _gathered(low, qlow, buf, 4, zero, qn, lown, hi, q, hi_cols,
                                                                   alpha, c_in, c_rec, kernel, zero_t, tarr, best,
                                                                   second, t_best, t_second, True)
                        nbuf = 0
    if nbuf > 0:
        best, second, t_best, t_second = _gathered(low, qlow, buf, nbuf, zero, qn, lown, hi, q, hi_cols, alpha, c_in,
                                                   c_rec, kernel, zero_t, tarr, best, second, t_best, t_second, True)
    if npassed > 0:
        if second < 0 or t_second >= min(min_row, min_skip):
            # the rows computed do not settle the best two: the rows passed over are computed too,
            # nearest bound first, four at a time (their K(t-1) is still in `kernel`), until the
            # next one's bound exceeds the second's T (the rest lie beyond it, ties included)
            lbs = np.empty(npassed)
            for i in range(npassed):
                lbs[i] = tarr[passed[i]]
            order = np.argsort(lbs)
            i = 0
            while i < npassed and (second < 0 or lbs[order[i]] <= t_second):
                m = min(4, npassed - i)
                for r in range(m):
                    buf[r] = passed[order[i + r]]
                best, second, t_best, t_second = _gathered(low, qlow, buf, m, zero, qn, lown, hi, q, hi_cols, alpha,
                                                           c_in, c_rec, kernel, zero_t, tarr, best, second, t_best,
                                                           t_second, True)
                rows += m
                i += m
            for r in range(i, npassed):  # (T >= their bound >= zero_t: K(t) = 0)
                kernel[passed[order[r]]] = 0.0
                tarr[passed[order[r]]] = np.inf
        else:
            for i in range(npassed):
                kernel[passed[i]] = 0.0
                tarr[passed[i]] = np.inf
    if min_skip < np.inf and (second < 0 or t_second >= min_skip):
        # the nodes below the bound do not settle the best two: compute skipped blocks nearest
        # bound first, until every block left has a bound above the second's T (none of its nodes
        # can be winner or second, ties included), then rank all computed rows in slot order
        rows += _settle(low, qlow, n, zero, scratch, qn, lown, hi, q, hi_cols, alpha, c_in, c_rec, kernel, zero_t,
                        alive, tarr, skip, gskip, box, nb, best, second, t_best, t_second)
        best, second, t_best, t_second = _select(n, alive, tarr, skip)
    # K = 0 on the skipped blocks, one slice per run of them (slices: a third of the time of the
    # same stores one by one, and a run of skipped blocks or groups is one slice)
    run = -1  # the first block of the current run of skipped blocks
    for g in range(ng):
        b0 = g * GROUP
        b1 = min(b0 + GROUP, nb)
        if gskip[g]:
            if run < 0:
                run = b0
            continue
        for b in range(b0, b1):
            if skip[b]:
                if run < 0:
                    run = b
            elif run >= 0:
                kernel[4 * run:4 * b] = 0.0
                run = -1
    if run >= 0:
        kernel[4 * run:n] = 0.0
    if best >= 0:
        kernel[best] = _exp(-t_best)
    return best, second, t_best, rows


@njit(cache=True)
def boxes(hi, alive, n, box):
    """`box_block` for every block of slots [0, n), live slots only."""
    for b in range((n + 3) // 4):
        box_block(hi, alive, b, -1, box)


@njit(cache=True)
def box_block(hi, alive, b, extra, box):
    """Box (per high column: min in box[b, :h], max in box[b, h:]) of the live slots of block b
    (slots 4b..4b+3), and of slot `extra` (>= 0) whether live or not (a node being made).
    An empty block gets min > max. Then the box of its group of `GROUP` blocks (the row
    `group_row(box, b)`), the union of theirs, which the pass tests before the blocks."""
    h = hi.shape[1]
    for i in range(h):
        box[b, i] = np.inf
        box[b, h + i] = -np.inf
    for j in range(4 * b, min(4 * b + 4, alive.size)):
        if alive[j] or j == extra:
            for i in range(h):
                v = hi[j, i]
                if v < box[b, i]:
                    box[b, i] = v
                if v > box[b, h + i]:
                    box[b, h + i] = v
    nblk = alive.size // 4
    g = nblk + (b // GROUP)
    b0 = (b // GROUP) * GROUP
    b1 = min(b0 + GROUP, nblk)
    for i in range(h):
        lo = np.inf
        up = -np.inf
        for c in range(b0, b1):
            if box[c, i] < lo:
                lo = box[c, i]
            if box[c, h + i] > up:
                up = box[c, h + i]
        box[g, i] = lo
        box[g, h + i] = up


@njit(cache=True)
def refresh(state, slots, alpha, low_cols, hi_cols, sqnorm, mirror, low, lown, hi, alive, box):
    """Cached norms of the given slots (and, with `mirror`, their float32 low columns, a compact
    float64 copy of their high columns and the boxes of their blocks)."""
    width = state.shape[1]
    for i in range(slots.size):
        j = slots[i]
        s = 0.0
        for k in range(width):
            s += alpha[k] * state[j, k] * state[j, k]
        sqnorm[j] = s
    if mirror:
        _mirror_rows(state, slots, alpha, low_cols, hi_cols, low, lown, hi, alive, box)


@njit(cache=True)
def _mirror_rows(state, slots, alpha, low_cols, hi_cols, low, lown, hi, alive, box):
    """The float32 low columns and their norm, the compact high columns and the block boxes of
    the given slots (`refresh` with `mirror`)."""
    for i in range(slots.size):
        j = slots[i]
        s = 0.0
        for c in range(low_cols.size):
            v = state[j, low_cols[c]]
            low[j, c] = v
            s += alpha[low_cols[c]] * v * v
        lown[j] = s
        for c in range(hi_cols.size):
            hi[j, c] = state[j, hi_cols[c]]
        if hi_cols.size:
            box_block(hi, alive, j >> 2, j, box)


@njit(cache=True)
def adapt(state, regularity, slots, q, gamma_b, gamma_n, factor, tau_b, tau_n, lam, alpha, low_cols, hi_cols,
          sqnorm, mirror, low, lown, hi, alive, box):
    """Eq. 9 (w, c += rate * r * ([x ; C] - [w ; c])) and Eq. 10 habituation; slots[0] is the winner.
    Each row's cached norms are summed as it is written (`refresh`'s sums, in its order: the same
    values); a block's box is recomputed with each of its rows, so the last one leaves it exact.

    With the float32 mirror of a prefix of low columns (the numba32 layout without context
    columns), `_adapt_rows`: the rows written one after another, each row's terms of its norms
    kept, then the norms of up to eight rows summed side by side; then the boxes. Each sum keeps
    its own order, so every value is the one the row alone gives."""
    width = state.shape[1]
    m = slots.size
    rates = np.empty(m)  # (each row's rate from its own regularity before its update: rows are distinct)
    for i in range(m):
        rates[i] = (gamma_b if i == 0 else gamma_n) * regularity[slots[i]] * factor
    nl = low_cols.size
    fused = mirror and nl > 0 and low_cols[nl - 1] == nl - 1 and hi_cols.size == width - nl
    if fused:
        _adapt_rows(state, slots, rates, q, alpha, nl, sqnorm, low, lown, hi)
        for i in range(m):  # the boxes of the rows' blocks, from their final columns
            box_block(hi, alive, slots[i] >> 2, slots[i], box)
    else:
        one = np.empty(1, dtype=np.int64)
        for i in range(m):
            j = slots[i]
            rate = rates[i]
            s = 0.0
            for k in range(width):
                v = state[j, k] + rate * (q[k] - state[j, k])
                state[j, k] = v
                s += alpha[k] * v * v
            sqnorm[j] = s
            if mirror:
                one[0] = j
                _mirror_rows(state, one, alpha, low_cols, hi_cols, low, lown, hi, alive, box)
    for i in range(m):
        j = slots[i]
        r = regularity[j]
        tau = tau_b if i == 0 else tau_n
        regularity[j] = r + tau * (lam * (1.0 - r) - 1.0)


@njit(cache=True)
def _adapt_rows(state, slots, rates, q, alpha, nl, sqnorm, low, lown, hi):
    """Eq. 9 on the rows `slots` (rates `rates`): the low columns (a prefix of nl) also into the
    float32 mirror, the rest into the compact high columns; each row's norm (sqnorm) and its
    mirror's (lown, the same first nl terms) summed in column order, as `refresh` and
    `_mirror_rows` sum them.

    A row's new values and its terms alpha * v * v are written in one pass over its columns,
    which has no chain of dependent adds (the compiler may take several columns at once); the
    sums, which are such chains, then run eight rows side by side (`_norms8`; a group of fewer
    rows repeats its last one): a group takes the time of one chain."""
    m = slots.size
    width = state.shape[1]
    terms = np.empty((m, width))
    for i in range(m):
        j = slots[i]
        r = rates[i]
        row = state[j]
        term = terms[i]
        for k in range(width):
            v = row[k] + r * (q[k] - row[k])
            row[k] = v
            term[k] = alpha[k] * v * v
        mirror = low[j]
        for k in range(nl):
            mirror[k] = row[k]
        high = hi[j]
        for k in range(nl, width):
            high[k - nl] = row[k]
    for i in range(0, m, 8):
        _norms8(terms, slots, i, min(i + 8, m), nl, sqnorm, lown)


@njit(cache=True)
def _norms8(terms, slots, i0, i1, nl, sqnorm, lown):
    """The norms of rows i0 .. i1-1 of `terms` (at most eight; a missing one repeats the last):
    each row's sum of its first nl terms into lown and of all of them into sqnorm, in column
    order, the eight chains side by side."""
    last = i1 - 1
    a0, a1, a2, a3 = i0, min(i0 + 1, last), min(i0 + 2, last), min(i0 + 3, last)
    a4, a5, a6, a7 = min(i0 + 4, last), min(i0 + 5, last), min(i0 + 6, last), min(i0 + 7, last)
    s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = 0.0
    for k in range(nl):
        s0 += terms[a0, k]
        s1 += terms[a1, k]
        s2 += terms[a2, k]
        s3 += terms[a3, k]
        s4 += terms[a4, k]
        s5 += terms[a5, k]
        s6 += terms[a6, k]
        s7 += terms[a7, k]
    lown[slots[a7]] = s7  # (a repeated row writes its value again: the last write is the same)
    lown[slots[a6]] = s6
    lown[slots[a5]] = s5
    lown[slots[a4]] = s4
    lown[slots[a3]] = s3
    lown[slots[a2]] = s2
    lown[slots[a1]] = s1
    lown[slots[a0]] = s0
    for k in range(nl, terms.shape[1]):
        s0 += terms[a0, k]
        s1 += terms[a1, k]
        s2 += terms[a2, k]
        s3 += terms[a3, k]
        s4 += terms[a4, k]
        s5 += terms[a5, k]
        s6 += terms[a6, k]
        s7 += terms[a7, k]
    sqnorm[slots[a7]] = s7
    sqnorm[slots[a6]] = s6
    sqnorm[slots[a5]] = s5
    sqnorm[slots[a4]] = s4
    sqnorm[slots[a3]] = s3
    sqnorm[slots[a2]] = s2
    sqnorm[slots[a1]] = s1
    sqnorm[slots[a0]] = s0


# V's operations on the sparse label counts (`_vcounts`, compiled there): the same functions
# the NumPy engine calls
count_label = _vcounts.count
label_of = _vcounts.label_of
agreed_label = _vcounts.agreed_label


@njit(cache=True)
def prune_scan(alive, deg, pending, n):
    """One pass of `IRKM.prune` over the slots below n: whether a live one has no edge (Eq. 11
    then needs the regularity statistics), and the live ones judged glitches (pending -2),
    ascending."""
    lone = False
    k = 0
    for j in range(n):
        if alive[j]:
            if deg[j] == 0:
                lone = True
            if pending[j] == -2:
                k += 1
    out = np.empty(k, np.int64)
    k = 0
    for j in range(n):
        if alive[j] and pending[j] == -2:
            out[k] = j
            k += 1
    return lone, out


@njit(cache=True)
def peak_abs(f):
    """max |f_i| of a 1-D float64 array, NaN if one is NaN (`np.abs(f).max()` in one pass, no
    temporary): `Memory._fast_frame`'s test that features are neither huge nor tiny."""
    m = 0.0
    for i in range(f.size):
        a = abs(f[i])
        if not a <= m:  # a larger value, or NaN
            if a != a:
                return a
            m = a
    return m


# ----------------------------------------------------------------- the whole step of a layer
# Positions in the float parameter array of `learn_step` (IRKM._step_params writes it).
(P_BETA, P_C_IN, P_C_REC, P_ZERO_T, P_RHO_A, P_RHO_R, P_GAMMA_B, P_GAMMA_N, P_TAU_B, P_TAU_N, P_LAM, P_PSI,
 P_PHI_PLUS, P_PHI_MINUS, P_GLITCH, P_A_MAX, P_RHO_LABEL, P_ROW_TEST) = range(18)
N_PARAMS = 18


@njit(cache=True)
def _judge_glitch(prev, best, second, pending, nbr, deg):
    """IRKM._judge_glitch: the input after a node inserted for an unlike input settles it."""
    if prev < 0 or pending[prev] < 0:
        return
    anchor = pending[prev]
    back = best == anchor or _edges.has(nbr, deg, anchor, best)
    pending[prev] = -2 if back and best != prev and second != prev else -1


@njit(cache=True)
def learn_step(x, label, learn, insert, temporal, semantic, new_slot, prev, n, pf, dim, nctx, alpha, low_cols,
               hi_cols, state, low, lown, hi, alive, kernel, regularity, sqnorm, labels, pending, nbr, age, deg, box,
               q, qlow, scratch, tarr, skip, counts, zero, mirror, use_bound):
    """One input through a layer, every array operation of `IRKM._step` in one call: the pass
    (`scan`), then with `learn` the glitch test, edge ageing, the insertion test (with `semantic`,
    the SMN's label test, Eq. 16's psi when the label is right; with pf[P_RHO_LABEL] > 0 the
    EPMN's label test), the new node at `new_slot` or
    Eq. 9-10 and the label counts, and the removal of edges older than a_max. The caller keeps the
    Python-side indexes (ids, free slots, temporal counts) and guarantees a free entry in every
    edge row and room for `new_slot`.

    Counts into `counts` (`IRKM._counts`): the input learned [0], the rows the pass computed
    [1] (live: `temporal`) or [2] (replayed), the slots it covered [3] or [4].

    Returns (winner, best, second, activity, inserted, rows computed, full); `full` says a row of
    the edge arrays or of the label counts (`_vcounts`) has no free entry left (the caller widens
    them: `IRKM._widen`)."""
    # the row test: pf[P_ROW_TEST] 1 for live inputs, 2 for replayed ones too (IRKM.replay_row_test)
    row_test = pf[P_ROW_TEST] >= (1.0 if temporal else 2.0)
    best, second, t_best, rows = scan(x, prev, pf[P_BETA], dim, nctx, alpha, low_cols, hi_cols, state, low, lown,
                                      hi, alive, kernel, n, q, qlow, zero, pf[P_C_IN], pf[P_C_REC], scratch, box,
                                      pf[P_ZERO_T], use_bound, tarr, skip, row_test)
    replayed = 0 if temporal else 1
    counts[1 + replayed] += rows
    counts[3 + replayed] += n
    activity = kernel[best]
    if not learn:
        return best, best, second, activity, False, rows, False
    counts[0] += 1
    if temporal:
        _judge_glitch(prev, best, second, pending, nbr, deg)
    a_max = pf[P_A_MAX]
    stale = _edges.age_row(nbr, age, deg, best, a_max)
    gwr = second >= 0 and activity < pf[P_RHO_A] and regularity[best] < pf[P_RHO_R]
    right = semantic and label >= 0 and label_of(labels, best) == label
    if gwr and semantic and label >= 0:
        gwr = not right
    # the episodic layer's label test (LayerParams.rho_label; 0 here for every other layer): a
    # labelled input whose winner names another label makes a node too
    rho = pf[P_RHO_LABEL]
    contradicted = False
    if second >= 0 and label >= 0 and rho > 0.0 and (activity < rho or rho >= 1.0):
        own = label_of(labels, best)
        contradicted = own >= 0 and own != label
    inserted = insert and (gwr or contradicted)
    width = state.shape[1]
    if inserted:
        w = new_slot
        for k in range(dim):
            state[w, k] = 0.5 * (x[k] + state[best, k])
        for k in range(dim, width):
            state[w, k] = 0.5 * (q[k] + state[best, k])
        one = np.empty(1, dtype=np.int64)
        one[0] = w
        refresh(state, one, alpha, low_cols, hi_cols, sqnorm, mirror, low, lown, hi, alive, box)
        kernel[w] = activity
        regularity[w] = 1.0
        alive[w] = True
        _vcounts.clear(labels, w)
        glitch = temporal and activity < pf[P_GLITCH] and prev >= 0
        pending[w] = prev if glitch else -1
        deg[w] = 0
        _edges.connect(nbr, age, deg, w, best)
        _edges.connect(nbr, age, deg, w, second)
        _edges.disconnect(nbr, age, deg, best, second)
        if label >= 0:
            _vcounts.set_one(labels, w, label)
        winner = w
    else:
        winner = best
        if second >= 0:
            _edges.connect(nbr, age, deg, best, second)
        d = deg[best]
        slots = np.empty(d + 1, dtype=np.int64)
        slots[0] = best
        for i in range(d):
            slots[i + 1] = nbr[best, i]
        factor = pf[P_PSI] if right else 1.0
        adapt(state, regularity, slots, q, pf[P_GAMMA_B], pf[P_GAMMA_N], factor, pf[P_TAU_B], pf[P_TAU_N], pf[P_LAM],
              alpha, low_cols, hi_cols, sqnorm, mirror, low, lown, hi, alive, box)
        if label >= 0:
            count_label(labels, best, label, pf[P_PHI_PLUS], pf[P_PHI_MINUS])
    if stale:
        _edges.drop_old(nbr, age, deg, best, a_max)
    room = nbr.shape[1]
    full = deg[best] >= room or deg[winner] >= room or (second >= 0 and deg[second] >= room) \
        or _vcounts.full(labels, winner)
    return winner, best, second, activity, inserted, rows, full


# ----------------------------------------------------------------- a layer's arguments in one object
# `learn_step` takes a layer's parameters and arrays as 26 arguments. numba unboxes every array
# argument of a call from Python on its own (about 0.1 us each): a frame's call with both layers'
# cost 7 us before any work. A `LayerRef` holds the same 26 (the same arrays, not copies), built
# once per `IRKM.kernel_args` tuple, so that a call passes each layer as one argument.
LAYER_FIELDS = ("pf", "dim", "nctx", "alpha", "low_cols", "hi_cols", "state", "low", "lown", "hi", "alive", "kernel",
                "reg", "sqnorm", "labels", "pending", "nbr", "age", "deg", "box", "q", "qlow", "scratch", "tarr", "skip",
                "counts")


class _StructType(types.StructRef):
    """A structref type whose fields take their values' non-literal types (a field set from a
    constant is typed as the constant's type, not as that value)."""

    def preprocess_fields(self, fields):
        return tuple((name, types.unliteral(typ)) for name, typ in fields)


@structref.register
class LayerRefType(_StructType):
    pass


class LayerRef(structref.StructRefProxy):
    """A layer's `IRKM.kernel_args` (in `LAYER_FIELDS` order) as one object of compiled code."""


structref.define_proxy(LayerRef, LayerRefType, list(LAYER_FIELDS))


@njit(cache=True)
def layer_ref(pf, dim, nctx, alpha, low_cols, hi_cols, state, low, lown, hi, alive, kernel, reg, sqnorm, labels,
              pending, nbr, age, deg, box, q, qlow, scratch, tarr, skip, counts):
    """The `LayerRef` of these kernel arguments."""
    return LayerRef(pf, dim, nctx, alpha, low_cols, hi_cols, state, low, lown, hi, alive, kernel, reg, sqnorm, labels,
                    pending, nbr, age, deg, box, q, qlow, scratch, tarr, skip, counts)


@njit(cache=True)
def fields(L):
    """A `LayerRef`'s 26 fields as a tuple, in `LAYER_FIELDS` order, for `learn_step(..., *fields, ...)`.
    The kernels read it once per call: every read of an array field counts a reference up and down
    again (measured: 4.7 % of a default frame when each step read them). From Python, the arrays
    come back as the layer's own objects (`IRKM.check_consistency` compares them)."""
    return (L.pf, L.dim, L.nctx, L.alpha, L.low_cols, L.hi_cols, L.state, L.low, L.lown, L.hi, L.alive, L.kernel, L.reg,
            L.sqnorm, L.labels, L.pending, L.nbr, L.age, L.deg, L.box, L.q, L.qlow, L.scratch, L.tarr, L.skip, L.counts)


@intrinsic
def _borrow(typingctx, arr):
    """The same array with no reference count of its own (a null meminfo): what a kernel hands
    its callees of a layer's arrays while the LayerRef that holds them is its argument. numba
    counts a reference up and down (an atomic add each) wherever an array is passed or kept; on a
    null meminfo that is a test and a return."""
    if not isinstance(arr, types.Array):
        return None

    def codegen(context, builder, signature, args):
        aryty = signature.args[0]
        src = context.make_array(aryty)(context, builder, value=args[0])
        dst = context.make_array(aryty)(context, builder)
        for name in ("nitems", "itemsize", "data", "shape", "strides"):
            setattr(dst, name, getattr(src, name))
        dst.meminfo = context.get_constant_null(types.MemInfoPointer(types.voidptr))
        dst.parent = context.get_constant_null(types.pyobject)
        return dst._getvalue()

    return arr(arr), codegen


@njit(cache=True)
def borrowed(L):
    """`fields(L)` with every array borrowed (`_borrow`), for the kernels' own calls: valid while
    L is held, and never handed back to Python."""
    return (_borrow(L.pf), L.dim, L.nctx, _borrow(L.alpha), _borrow(L.low_cols), _borrow(L.hi_cols), _borrow(L.state),
            _borrow(L.low), _borrow(L.lown), _borrow(L.hi), _borrow(L.alive), _borrow(L.kernel), _borrow(L.reg),
            _borrow(L.sqnorm), _borrow(L.labels), _borrow(L.pending), _borrow(L.nbr), _borrow(L.age), _borrow(L.deg),
            _borrow(L.box), _borrow(L.q), _borrow(L.qlow), _borrow(L.scratch), _borrow(L.tarr), _borrow(L.skip),
            _borrow(L.counts))


# A layer's directed pairs (`_rows.Pairs`: the temporal counts, the driven links) in one object, as
# the LayerRef holds its step's arrays.
PAIRS_FIELDS = ("out", "vals", "deg", "src", "sdeg", "best", "inc")


@structref.register
class PairsRefType(_StructType):
    pass


class PairsRef(structref.StructRefProxy):
    """A `_rows.Pairs`' arrays (in `PAIRS_FIELDS` order) as one object of compiled code."""


structref.define_proxy(PairsRef, PairsRefType, list(PAIRS_FIELDS))


@njit(cache=True)
def pairs_ref(out, vals, deg, src, sdeg, best, inc):
    """The `PairsRef` of these arrays."""
    return PairsRef(out, vals, deg, src, sdeg, best, inc)


@njit(cache=True)
def pairs_fields(R):
    """A `PairsRef`'s arrays, borrowed (`_borrow`), in `PAIRS_FIELDS` order: the arguments of
    `_rows.count` before (prev, cur)."""
    return (_borrow(R.out), _borrow(R.vals), _borrow(R.deg), _borrow(R.src), _borrow(R.sdeg), _borrow(R.best),
            _borrow(R.inc))


@njit(cache=True)
def step(x, label, learn, insert, temporal, semantic, new_slot, prev, n, L, zero, mirror, use_bound):
    """`learn_step` on the layer that `L` (a `LayerRef`) holds."""
    return learn_step(x, label, learn, insert, temporal, semantic, new_slot, prev, n, *borrowed(L), zero, mirror,
                      use_bound)


@njit(cache=True)
def _fresh(kernel, alive, n):
    """A fresh recurrent state's K: 1 on live slots, 0 elsewhere (IRKM.reset_context)."""
    for j in range(n):
        kernel[j] = 1.0 if alive[j] else 0.0


@njit(cache=True)
def owed_live(ids, slots, j, e_ids, e_alive, e_n):
    """Whether owed input j still names a live place: the slot it was queued at holds that id."""
    u = slots[j]
    return u >= 0 and u < e_n and e_alive[u] and e_ids[u] == ids[j]


@njit(cache=True)
def owed_end(ids, slots, first, i, budget, e_ids, e_alive, e_n):
    """The end of the owed inputs a replay from i feeds, as `Memory._replay_some` takes them:
    whole sequences (`first` marks their starts), oldest first, while the live inputs taken stay
    within `budget` (< 0: all), and at least one sequence. Returns (end, live inputs taken)."""
    n = ids.size
    fed = 0
    pos = i
    while pos < n:
        q = pos + 1
        while q < n and not first[q]:
            q += 1
        if budget >= 0 and fed > 0 and fed + (q - pos) > budget:
            break
        for j in range(pos, q):
            if owed_live(ids, slots, j, e_ids, e_alive, e_n):
                fed += 1
        pos = q
    return pos, fed


@njit(cache=True)
def replay(ids, slots, first, through, start, i, end, save, saved_e, saved_s, n_e0, n_s0, e_ids, insert, new_slots,
           used, e_prev, s_prev, e_n, s_n, E, S, zero, mirror, e_bound, s_bound):
    """Owed replay inputs i .. end-1 through both layers (E and S: their `LayerRef`s), as
    `Memory._feed` feeds them one by one.
    Input j is EPMN node `ids[j]`, queued at slot `slots[j]`; it is skipped where that slot no
    longer holds it (pruned since). Where `first[j]` a sequence starts (both contexts reset); each
    input is the node's weight, learned by the EPMN without insertion where `through[j]`, and its
    winner's weight (elsewhere the node's own) goes to the SMN with the node's label (insertion as
    `insert`; a new region takes `new_slots[used]`, the next free slot).

    The live recurrence is kept across the replay of inputs start .. end-1: with `save` (the first
    call of a replay, i == start) both layers' K of their first n_e0 and n_s0 slots go into
    `saved_e` and `saved_s`, and once i reaches `end` they are put back (nodes added since keep
    theirs); the EPMN's only where one of those inputs goes through it (else no step writes its K);
    the caller keeps the previous winners.

    Stops after the input that leaves an edge row full, and before an input when every slot of
    `new_slots` has been taken (the caller reserves more, and calls again from the returned i).
    Returns (next i, EPMN previous winner, SMN previous winner, new regions so far, full); the
    steps count themselves (`learn_step`'s `counts`)."""
    Ef, Sf = borrowed(E), borrowed(S)
    e_kernel, e_alive, e_state, e_labels, e_dim = Ef[11], Ef[10], Ef[6], Ef[14], Ef[1]
    s_kernel, s_alive = Sf[11], Sf[10]
    e_touched = False
    for j in range(start, end):
        if through[j]:
            e_touched = True
            break
    if save:
        if e_touched:
            for j in range(n_e0):
                saved_e[j] = e_kernel[j]
        for j in range(n_s0):
            saved_s[j] = s_kernel[j]
    full = False
    while i < end and not full and used < new_slots.size:
        if first[i]:
            if through[i]:  # (a sequence to the SMN alone never reads the EPMN's K: left as it is)
                _fresh(e_kernel, e_alive, e_n)
            _fresh(s_kernel, s_alive, s_n)
            e_prev = -1
            s_prev = -1
        live = owed_live(ids, slots, i, e_ids, e_alive, e_n)
        u = slots[i]
        i += 1
        if not live:
            continue
        z = label_of(e_labels, u)
        w = u
        f1 = False
        if through[i - 1]:
            w, _, _, _, _, _, f1 = learn_step(e_state[u, :e_dim], -1, True, False, False, False, -1, e_prev, e_n,
                                              *Ef, zero, mirror, e_bound)
            e_prev = w
        slot = new_slots[used]
        r, _, _, _, ins, _, f2 = learn_step(e_state[w, :e_dim], z, True, insert, False, True, slot, s_prev, s_n,
                                            *Sf, zero, mirror, s_bound)
        if ins:
            used += 1
            if slot >= s_n:
                s_n = slot + 1
        s_prev = r
        full = f1 or f2
    if i >= end:
        if e_touched:
            for j in range(n_e0):
                e_kernel[j] = saved_e[j]
        for j in range(n_s0):
            s_kernel[j] = saved_s[j]
    return i, e_prev, s_prev, used, full


@njit(cache=True)
def queue_owed(recent, alive, succ, ids, depth, drawn, drawn_depth, drawn_alone, old_ids, old_slots, old_first,
               old_through, head):
    """`Memory._queue_replay` on the recent schedule, in one call: the sequences a mini-batch owes,
    after the owed inputs from `head` on. The starts are the batch's winners (`recent`: the live
    ones, each once, in the order of their first win), then the drawn starts `drawn`; each start
    is followed by up to `depth` (drawn: `drawn_depth`) kept successors (`succ`: Eq. 13's argmax
    by slot, -1 for none), as `EpisodicLayer.replay_sequences` walks them. A drawn sequence feeds
    the SMN alone where `drawn_alone`. Returns the owed (ids, slots, first, through) and the
    inputs queued (0: the owed arrays are left as they were)."""
    nr = recent.size
    starts = np.empty(nr + drawn.size, dtype=np.int64)
    ns = 0
    for i in range(nr):
        u = recent[i]
        if not alive[u]:
            continue
        seen = False
        for j in range(ns):
            if starts[j] == u:
                seen = True
                break
        if not seen:
            starts[ns] = u
            ns += 1
    n_recent = ns
    for i in range(drawn.size):
        starts[ns] = drawn[i]
        ns += 1
    keep = max(old_ids.size - head, 0)
    cap = keep + ns * (max(depth, drawn_depth) + 1)
    o_ids = np.empty(cap, dtype=np.int64)
    o_slots = np.empty(cap, dtype=np.int64)
    o_first = np.zeros(cap, dtype=np.bool_)
    o_through = np.empty(cap, dtype=np.bool_)
    for j in range(keep):
        o_ids[j] = old_ids[head + j]
        o_slots[j] = old_slots[head + j]
        o_first[j] = old_first[head + j]
        o_through[j] = old_through[head + j]
    m = keep
    for i in range(ns):
        u = starts[i]
        d = depth if i < n_recent else drawn_depth
        through = i < n_recent or not drawn_alone
        o_first[m] = True
        for step in range(d + 1):
            if step > 0:
                u = succ[u]
                if u < 0:
                    break
            o_slots[m] = u
            o_ids[m] = ids[u]
            o_through[m] = through
            m += 1
    return o_ids[:m].copy(), o_slots[:m].copy(), o_first[:m].copy(), o_through[:m].copy(), m - keep


# What a live frame's call takes of both layers that only an array's replacement changes, in one
# object (`FrameRef`): their `LayerRef`s (E, S), the temporal counts' and the driven links' `PairsRef`s
# (ET, ST, ED), the EPMN's input buffer, viewing directions (views) and motion anchor. A call from Python
# unboxes each object argument on its own (about 0.2 us a structure): one instead of eight.
FRAME_FIELDS = ("E", "S", "ET", "ST", "ED", "x", "views", "anchor")


@structref.register
class FrameRefType(_StructType):
    pass


class FrameRef(structref.StructRefProxy):
    """A memory's frame arguments (in `FRAME_FIELDS` order) as one object of compiled code."""


structref.define_proxy(FrameRef, FrameRefType, list(FRAME_FIELDS))


@njit(cache=True)
def frame_ref(E, S, ET, ST, ED, x, views, anchor):
    """The `FrameRef` of these objects and arrays."""
    return FrameRef(E, S, ET, ST, ED, x, views, anchor)


@njit(cache=True)
def pairs_arrays(R):
    """A `PairsRef`'s arrays in `PAIRS_FIELDS` order, for Python (the pairs' own objects)."""
    return R.out, R.vals, R.deg, R.src, R.sdeg, R.best, R.inc


@njit(cache=True)
def frame_arrays(F):
    """What a `FrameRef` holds, for Python: both layers' `fields`, the three pairs' `pairs_arrays`,
    then x, views and anchor (`Memory.check_consistency` compares them with the memory's)."""
    return (fields(F.E), fields(F.S), pairs_arrays(F.ET), pairs_arrays(F.ST), pairs_arrays(F.ED), F.x, F.views,
            F.anchor)


@njit(cache=True)
def frame(F, f, norm, px, py, scale, label, margin, e_new, e_prev, e_n, s_new, s_prev, s_n, zero, mirror, e_bound,
          s_bound, heading, mx, my, mh, t, odometer):
    """`_frame` on the layers and arrays that F (a `FrameRef`) holds."""
    return _frame(f, norm, px, py, scale, label, margin, _borrow(F.x), e_new, e_prev, e_n, F.E, s_new, s_prev, s_n,
                  F.S, zero, mirror, e_bound, s_bound, _borrow(F.views), heading, F.ET, F.ST, F.ED, _borrow(F.anchor),
                  mx, my, mh, t, odometer)


@njit(cache=True)
def _frame(f, norm, px, py, scale, label, margin, x, e_new, e_prev, e_n, E, s_new, s_prev, s_n, S, zero, mirror,
           e_bound, s_bound, view, heading, ET, ST, ED, anchor, mx, my, mh, t, odometer):
    """A live frame through both layers (E and S: their `LayerRef`s) in one call, as
    `Memory.observe` steps them one after the
    other when nothing moves a place in between (recorded pose, or no loop closure): the EPMN input
    x = [f / norm ; (px, py) / scale] (`EpisodicLayer.encode` of the unit features f / norm, written
    into `x`: the same IEEE division as NumPy's `f / norm`), its step
    (`learn_step`, label, insertion and temporal test on), then the SMN's step on the EPMN winner's
    weight with the same label, then the SMN winner's label (`label_of`) and the EPMN winner's
    agreed label (`agreed_label` with `margin`), which the estimate names; the EPMN winner's
    viewing direction seen at `heading` (`EpisodicLayer.see`'s running mean in `view`, its
    operations; the caller writes a new place's birth); both layers' temporal counts (Eq. 12, in
    ET and ST: their `trans_` as `PairsRef`s, `_rows.count`); and the EPMN's driven link (ED, its
    `drives_`, and `anchor`: `_rows.drive` at the odometry pose (mx, my, mh), time t and the
    odometer reading after this frame). The caller keeps the Python-side indexes of both layers,
    as after each `learn_step` (the temporal count done), and widens the pairs' rows where one
    filled.

    Returns the EPMN step's 7 values, the SMN step's 7, the region's label and the place's, the
    EPMN winner's two stored position columns (for the estimate's position), and whether a row of
    pairs filled."""
    nf = f.size
    for k in range(nf):
        x[k] = f[k] / norm
    x[nf] = px / scale
    x[nf + 1] = py / scale
    Ef, Sf = borrowed(E), borrowed(S)
    state, dim = Ef[6], Ef[1]
    ew, eb, es, ea, ei, er, efull = learn_step(x, label, True, True, True, False, e_new, e_prev, e_n, *Ef, zero, mirror,
                                               e_bound)
    sw, sb, ss, sa, si, sr, sfull = learn_step(state[ew, :dim], label, True, True, True, True, s_new, s_prev, s_n, *Sf,
                                               zero, mirror, s_bound)
    region = label_of(Sf[14], sw)
    own = agreed_label(Ef[14], ew, margin)
    c = np.cos(heading)
    s = np.sin(heading)
    if ei:
        view[ew, 0] = c
        view[ew, 1] = s
    else:
        g = Ef[0][P_GAMMA_B]
        vx = view[ew, 0]
        vy = view[ew, 1]
        view[ew, 0] = vx + g * (c - vx)
        view[ew, 1] = vy + g * (s - vy)
    filled = _rows.count(*pairs_fields(ET), e_prev, ew)
    filled |= _rows.count(*pairs_fields(ST), s_prev, sw)
    D = pairs_fields(ED)
    filled |= _rows.drive(D[0], D[1], D[2], D[3], D[4], D[6], anchor, e_prev, ew, mx, my, mh, t, odometer)
    return (ew, eb, es, ea, ei, er, efull, sw, sb, ss, sa, si, sr, sfull, region, own, state[ew, dim - 2],
            state[ew, dim - 1], filled)


@njit(cache=True)
def frame_replay(F, f, norm, px, py, scale, label, margin, e_new, e_prev, e_n, s_new, s_prev, s_n, zero, mirror,
                 e_bound, s_bound, heading, mx, my, mh, t, odometer, ids, slots, first, through, head, frames, batch,
                 cap, saved_e, saved_s, e_ids, insert, new_slots):
    """`frame`, then this frame's share of the owed replay in the same call, as `Memory.observe`
    feeds it after the frame (`owed_end` from `head` within this frame's quota, `_schedule.replay_quota` of
    `frames` (this one counted), the mini-batch size `batch` and `cap`, MemoryParams.replay_budget;
    then `replay` with `save`),
    so that a frame that replays pays one call. `new_slots[0]` is `s_new`: the regions the replay
    makes take the slots after it when the live step made one there. The replay is left to the
    caller (none done: the returned end is `head`) when the live step filled an edge row, which
    must widen first. The EPMN winner's stored position (its two position columns) is read before
    the replay, which may move it, for the frame's estimate.

    Returns `frame`'s 19 values (the winner's position columns: read before the replay),
    `replay`'s 5 values (from `head` when none was done), the replay's end, the slots of
    `new_slots` the live step used (0 or 1), and whether the replay is done with nothing left to
    the caller (it fed every input to the end, made no region and filled no edge row)."""
    out = frame(F, f, norm, px, py, scale, label, margin, e_new, e_prev, e_n, s_new, s_prev, s_n, zero, mirror, e_bound,
                s_bound, heading, mx, my, mh, t, odometer)
    E, S = F.E, F.S
    ew = out[0]
    # the used ranges after the live step (a node made at the next unused slot extends them)
    if out[4] and e_new >= e_n:
        e_n = e_new + 1
    if out[11] and s_new >= s_n:
        s_n = s_new + 1
    used0 = 1 if out[11] else 0
    if out[6] or out[13]:
        return out + (head, ew, out[7], used0, False) + (head, used0, False)
    end, _ = owed_end(ids, slots, first, head, replay_quota(frames, batch, ids.size - head, cap), e_ids, E.alive,
                        e_n)
    r = replay(ids, slots, first, through, head, head, end, True, saved_e, saved_s, e_n, s_n, e_ids, insert, new_slots,
               used0, ew, out[7], e_n, s_n, E, S, zero, mirror, e_bound, s_bound)
    return out + r + (end, used0, r[0] == end and r[3] == used0 and not r[4])


def direct(dispatcher, args: tuple):
    """The machine code that `dispatcher` runs for exactly the types of `args` (its compiled
    entry point), to call in its place where a call site's argument types cannot change from one
    call to the next; the dispatcher itself where it has none compiled for exactly them.

    A dispatcher types every argument on each call before it picks the machine code: for `frame`'s
    19 arguments, two of them `LayerRef`s (typed in Python), that was 3.5 us a call against 1.2 us
    for the entry point with the same arguments. The entry point
    unboxes its arguments as the types it was compiled for and checks none of them: a caller must
    pass the same types each time (`Memory` keeps its arrays' dtypes and layouts, and gives the
    frame kernels a C-contiguous writeable float64 feature vector; `tests/test_realtime.py` checks
    every call of a stream against the kept types)."""
    if not hasattr(dispatcher, "typeof_pyval"):  # (a wrapper put in its place: a benchmark's timer)
        return dispatcher
    sig = tuple(dispatcher.typeof_pyval(a) for a in args)
    compiled = dispatcher.overloads.get(sig)
    return dispatcher if compiled is None else compiled.entry_point
