"""The whole step of a layer in one compiled call (`learn_step`): the pass, then the glitch
test, edge ageing, insertion, Eq. 9-10 (`adapt`) and the label counts."""

from __future__ import annotations

import numpy as np
from numba import njit

from topomem.engine import edges as _edges
from topomem.engine import vcounts as _vcounts
from topomem.engine.scan import box_block, mirror_rows, refresh, scan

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
                mirror_rows(state, one, alpha, low_cols, hi_cols, low, lown, hi, alive, box)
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
    `mirror_rows` sum them.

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
def learn_step(x, label, mode, new_slot, prev, n, layer, flags):
    """One input through a layer, every array operation of `IRKM._step` in one call: the pass
    (`scan`), then with `learn` the glitch test, edge ageing, the insertion test (with `semantic`,
    the SMN's label test, Eq. 16's psi when the label is right; with pf[P_RHO_LABEL] > 0 the
    EPMN's label test), the new node at `new_slot` or
    Eq. 9-10 and the label counts, and the removal of edges older than a_max. The caller keeps the
    Python-side indexes (ids, free slots, temporal counts) and guarantees a free entry in every
    edge row and room for `new_slot`.

    Counts into `counts` (`IRKM._counts`): the input learned [0], the rows the pass computed
    [1] (live: `temporal`) or [2] (replayed), the slots it covered [3] or [4].

    `mode` is (learn, insert, temporal, semantic, fresh: K(t-1) a fresh recurrence's, `scan`); `layer` the layer's kernel arguments in
    `refs.LAYER_FIELDS` order; `flags` (the float32 or float64 zero, mirror, use_bound).

    Returns (winner, best, second, activity, inserted, rows computed, full); `full` says a row of
    the edge arrays or of the label counts (`_vcounts`) has no free entry left (the caller widens
    them: `IRKM.widen`)."""
    learn, insert, temporal, semantic, fresh = mode
    (pf, dim, nctx, alpha, low_cols, hi_cols, state, low, lown, hi, alive, kernel, regularity, sqnorm, labels, pending,
     nbr, age, deg, box, q, qlow, scratch, tarr, skip, counts, kdirty) = layer
    zero, mirror, use_bound = flags
    # the row test: pf[P_ROW_TEST] 1 for live inputs, 2 for replayed ones too (IRKM.replay_row_test)
    row_test = pf[P_ROW_TEST] >= (1.0 if temporal else 2.0)
    consts = (pf[P_BETA], pf[P_C_IN], pf[P_C_REC], pf[P_ZERO_T])
    best, second, t_best, rows = scan(x, prev, layer, n, zero, consts, use_bound, row_test, fresh)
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
        kdirty[w >> 6] = True  # (its group may hold a K != 0 now: `scan`)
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
