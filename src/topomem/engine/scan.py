"""The pass of a layer's step over its slots (`scan`), and the cached norms, float32 mirror and
block boxes it reads (`refresh`, `boxes`, `box_block`)."""

from __future__ import annotations

from math import exp as _exp

import numpy as np
from numba import njit

from topomem.engine.dots import (FASTMATH, GROUP, LB_SHRINK, block_bound, block_bound2, dot_block, dots,
                                 energy_k, gathered, high_sum, rank_any, rank_two, select, settle)



@njit(cache=True, fastmath=FASTMATH)
def scan(x, prev, layer, n, zero, consts, use_bound, row_test, fresh):
    """One step's pass over slots [0, n). Writes q = [x ; C(t)] and K(t) into `kernel`, K(t) = 0.0
    where T >= `zero_t` (BOUND_T: no later energy can tell) except for the winner, whose K is its
    activity. Returns (best, second, T_best, rows computed); second is -1 when fewer than two
    slots are alive. `hi` holds the high columns of
    the state, compact; `scratch` and `tarr` at least n floats, `skip` at least n / 4 flags (all
    of them in `layer`, the layer's kernel arguments in `refs.LAYER_FIELDS` order); `consts` is
    (beta, c_in, c_rec, zero_t).

    With `fresh`, K(t-1) is a fresh recurrence's (1 on every live slot, `IRKM.reset_context`)
    without it written over the layer: each live row's K is written 1 just before its energy is
    computed (the rows not computed are written 0, or are 0 already, as without it).

    With `use_bound`, a block of four slots whose box of high columns (`box`, see `box_block`)
    puts every node's T at or above `zero_t` is not computed: its K(t) is written as 0.0, as the
    full pass would, and it cannot be winner or second unless fewer than two computed nodes lie
    below the bound (then the skipped blocks are computed nearest bound first until the rest
    cannot hold the best two, `settle`): bit for bit the pass without the bound.

    With `row_test` (live inputs of a layer whose slots are reused in any order, so that a block's
    box may span rows far apart: `IRKM.row_test`), each live row of a block its box does not skip
    has its T bounded by its own high columns too, and a row whose bound reaches `zero_t` is
    passed over. Its K(t) is 0.0 and it cannot be winner or second, unless the
    rows computed do not settle the best two; then the rows passed over are computed nearest bound
    first until the rest lie beyond the second's T. The other rows of a block with rows passed
    over take their dot products four at a time with those of other such blocks (`dot4_rows`:
    `_dot4`'s sums); a block without, or the last one if [0, n) cuts it short, is computed whole.
    Rows are then ranked by T and then slot (`rank_any`), which is the full pass's order
    whatever the order they are met in."""
    (_, dim, nctx, alpha, low_cols, hi_cols, state, low, lown, hi, alive, kernel, _, _, _, _, _, _, _, box, q, qlow,
     scratch, tarr, skip, _, kdirty) = layer
    beta, c_in, c_rec, zero_t = consts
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
        dots(low, qlow, n, zero, scratch)
        best = -1
        second = -1
        t_best = np.inf
        t_second = np.inf
        for j in range(n):
            if not alive[j]:
                kernel[j] = 0.0
                continue
            if fresh:
                kernel[j] = 1.0
            t = energy_k(j, scratch[j], qn, lown, hi, q, hi_cols, alpha, c_in, c_rec, kernel, zero_t)
            best, second, t_best, t_second = rank_two(j, t, best, second, t_best, t_second)
        if best >= 0:  # the winner's K is its activity: exact, however small
            kernel[best] = _exp(-t_best)
        for g in range((n + 63) >> 6):  # (K written everywhere: any group may hold a K != 0)
            kdirty[g] = True
        return best, second, t_best, n
    en = (qn, lown, hi, q, hi_cols, alpha, c_in, c_rec, kernel, zero_t)  # (energy_k's terms)
    nb = (n + 3) // 4
    nblk = alive.size // 4
    ng = (nb + GROUP - 1) // GROUP
    gskip = np.empty(ng, dtype=np.bool_)
    glb = np.empty(ng)  # the groups' bounds (`settle`)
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
    two = hi_cols.size == 2  # (the positions: `block_bound2`)
    k0 = hi_cols[0] if two else 0
    k1 = hi_cols[1] if two else 0
    v0, v1, a0, a1 = q[k0], q[k1], alpha[k0], alpha[k1]
    for g in range(ng):
        b0 = g * GROUP
        b1 = min(b0 + GROUP, nb)
        if two:
            lb = block_bound2(box, nblk + g, v0, v1, a0, a1, c_in)
        else:
            lb = block_bound(box, nblk + g, q, hi_cols, alpha, c_in)
        glb[g] = lb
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
                lb = block_bound2(box, b, v0, v1, a0, a1, c_in)
            else:
                lb = block_bound(box, b, q, hi_cols, alpha, c_in)
            skip[b] = lb >= zero_t
            if skip[b]:
                if lb < min_skip:
                    min_skip = lb
                continue
            end = min(4 * b + 4, n)
            out = 0  # live rows whose own bound puts them at or beyond it (their bound kept in tarr)
            for j in range(4 * b, end if row_test else 4 * b):
                if alive[j]:
                    lbj = high_sum(j, hi, q, hi_cols, alpha) * c_in
                    tarr[j] = lbj
                    if lbj * LB_SHRINK >= zero_t:
                        out += 1
            if out == 0 or end < 4 * b + 4:  # the whole block, as the pass without the row test
                dot_block(low, qlow, b, n, zero, scratch)
                rows += end - 4 * b
                for j in range(4 * b, end):
                    if not alive[j]:
                        kernel[j] = 0.0
                    else:
                        if fresh:
                            kernel[j] = 1.0
                        t = energy_k(j, scratch[j], qn, lown, hi, q, hi_cols, alpha, c_in, c_rec, kernel, zero_t)
                        tarr[j] = t
                        best, second, t_best, t_second = rank_any(j, t, best, second, t_best, t_second)
                continue
            for j in range(4 * b, end):
                if not alive[j]:
                    kernel[j] = 0.0
                elif tarr[j] * LB_SHRINK >= zero_t:
                    passed[npassed] = j
                    npassed += 1
                    if tarr[j] < min_row:
                        min_row = tarr[j]
                else:
                    buf[nbuf] = j
                    nbuf += 1
                    rows += 1
                    if nbuf == 4:
                        best, second, t_best, t_second = gathered(low, qlow, buf, 4, zero, en, tarr,
                                                                   (best, second, t_best, t_second), True, fresh)
                        nbuf = 0
    if nbuf > 0:
        best, second, t_best, t_second = gathered(low, qlow, buf, nbuf, zero, en, tarr,
                                                   (best, second, t_best, t_second), True, fresh)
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
                best, second, t_best, t_second = gathered(low, qlow, buf, m, zero, en, tarr,
                                                           (best, second, t_best, t_second), True, fresh)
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
        rows += settle(low, qlow, n, zero, scratch, en, alive, tarr, skip, gskip, glb, box, nb,
                        (best, second, t_best, t_second), fresh)
        best, second, t_best, t_second = select(n, alive, tarr, skip, gskip)
    # K = 0 on the skipped blocks, one slice per run of them (slices: a third of the time of the
    # same stores one by one, and a run of skipped blocks or groups is one slice). A skipped group
    # whose K are all 0 already (`kdirty` False: nothing wrote a K != 0 there since it was last
    # written 0) is not written again: the map's far places cost a flag a group, not a store a slot
    run = -1  # the first block of the current run of skipped blocks
    for g in range(ng):
        b0 = g * GROUP
        b1 = min(b0 + GROUP, nb)
        if gskip[g]:
            if kdirty[g]:
                kdirty[g] = False
                if run < 0:
                    run = b0
            elif run >= 0:
                kernel[4 * run:4 * b0] = 0.0
                run = -1
            continue
        kdirty[g] = True  # (rows computed: K != 0 may be there)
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
        mirror_rows(state, slots, alpha, low_cols, hi_cols, low, lown, hi, alive, box)


@njit(cache=True)
def mirror_rows(state, slots, alpha, low_cols, hi_cols, low, lown, hi, alive, box):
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
