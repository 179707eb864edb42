"""The compiled per-frame step of a layer (numba, no Python objects inside the loops).

`scan` is one pass over the slots that builds the query [x ; C(t)], computes every node's energy
T_j = d_j / (2 sigma_i^2) + (1 - K_j(t-1)) / sigma^2, writes K_j(t) = exp(-T_j) back, and keeps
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

import numpy as np
from numba import njit

# Reassociation lets LLVM vectorize the sums; inf and NaN keep their IEEE meaning.
_FASTMATH = {"reassoc", "contract"}


@njit(cache=True, fastmath=_FASTMATH)
def _dots(low, qlow, n, zero, out):
    """out[j] = low[j] . qlow for j < n, four rows at a time (each query load serves four rows)."""
    m = low.shape[1]
    j = 0
    while j + 4 <= n:
        s0 = zero
        s1 = zero
        s2 = zero
        s3 = zero
        for i in range(m):
            v = qlow[i]
            s0 += low[j, i] * v
            s1 += low[j + 1, i] * v
            s2 += low[j + 2, i] * v
            s3 += low[j + 3, i] * v
        out[j] = s0
        out[j + 1] = s1
        out[j + 2] = s2
        out[j + 3] = s3
        j += 4
    while j < n:
        s = zero
        for i in range(m):
            s += low[j, i] * qlow[i]
        out[j] = s
        j += 1


@njit(cache=True, fastmath=_FASTMATH)
def scan(x, prev, beta, dim, nctx, alpha, low_cols, hi_cols, state, low, lown, hi, alive, kernel, n, q, qlow,
         zero, c_in, c_rec, scratch):
    """One step's pass over slots [0, n). Writes q = [x ; C(t)] and K(t) into `kernel`.
    Returns (best, second, T_best); second is -1 when fewer than two slots are alive.
    `hi` holds the high columns of the state, compact; `scratch` at least n floats."""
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
    _dots(low, qlow, n, zero, scratch)
    h = hi_cols.size
    best = -1
    second = -1
    t_best = np.inf
    t_second = np.inf
    for j in range(n):
        if not alive[j]:
            kernel[j] = 0.0
            continue
        d = lown[j] - 2.0 * scratch[j] + qn
        if d < 0.0:  # rounding
            d = 0.0
        for i in range(h):
            k = hi_cols[i]
            e = hi[j, i] - q[k]
            d += alpha[k] * e * e
        t = d * c_in + c_rec - c_rec * kernel[j]
        kernel[j] = np.exp(-t)
        if t < t_best:
            second = best
            t_second = t_best
            best = j
            t_best = t
        elif t < t_second:
            second = j
            t_second = t
    return best, second, t_best


@njit(cache=True)
def refresh(state, slots, alpha, low_cols, hi_cols, sqnorm, mirror, low, lown, hi):
    """Cached norms of the given slots (and, with `mirror`, their float32 low columns and a compact
    float64 copy of their high columns)."""
    width = state.shape[1]
    for i in range(slots.size):
        j = slots[i]
        s = 0.0
        for k in range(width):
            s += alpha[k] * state[j, k] * state[j, k]
        sqnorm[j] = s
        if mirror:
            s = 0.0
            for c in range(low_cols.size):
                v = state[j, low_cols[c]]
                low[j, c] = v
                s += alpha[low_cols[c]] * v * v
            lown[j] = s
            for c in range(hi_cols.size):
                hi[j, c] = state[j, hi_cols[c]]


@njit(cache=True)
def adapt(state, regularity, slots, q, gamma_b, gamma_n, factor, tau_b, tau_n, lam, alpha, low_cols, hi_cols,
          sqnorm, mirror, low, lown, hi):
    """Eq. 9 (w, c += rate * r * ([x ; C] - [w ; c])) and Eq. 10 habituation; slots[0] is the winner."""
    width = state.shape[1]
    for i in range(slots.size):
        j = slots[i]
        r = regularity[j]
        rate = (gamma_b if i == 0 else gamma_n) * r * factor
        for k in range(width):
            state[j, k] += rate * (q[k] - state[j, k])
        tau = tau_b if i == 0 else tau_n
        regularity[j] = r + tau * (lam * (1.0 - r) - 1.0)
    refresh(state, slots, alpha, low_cols, hi_cols, sqnorm, mirror, low, lown, hi)


@njit(cache=True)
def count_label(labels, slot, label, phi_plus, phi_minus):
    """Eq. 19-21 on one row of V: reward the label, penalise the others, clamp at 0."""
    for k in range(labels.shape[1]):
        v = labels[slot, k] - phi_minus
        if k == label:
            v += phi_minus + phi_plus
        labels[slot, k] = v if v > 0.0 else 0.0


@njit(cache=True)
def label_of(labels, slot):
    """argmax_l V[slot, l] (first on ties), or -1 for a row of zeros."""
    best = -1
    v = 0.0
    for k in range(labels.shape[1]):
        if labels[slot, k] > v:
            v = labels[slot, k]
            best = k
    return best
