"""A layer's label counts V (SPEC 4, Eq. 19-21) stored sparsely: per node only its nonzero counts.

One float64 array `v` of shape (capacity, 1 + 2 K): row s holds in v[s, 0] how many counts it
keeps (n <= K), in v[s, 1 : 1 + n] their label columns (whole numbers) and in v[s, 1 + K : 1 + K + n]
their values, every one > 0; the order within a row means nothing. What a dense row of V would
hold is zero everywhere else. Every operation gives, bit for bit, what the dense operation gives
on the dense row (the same floating-point operations in the same order on each count; a count
that the dense clamp would set to 0 is dropped), and ties are broken by the lowest column, as the
dense argmax breaks them.

As `_edges`, the functions are plain Python over NumPy arrays: the NumPy engine calls them as
they are, `_kernels` compiles the same functions for the compiled step. A step adds at most one
count to one row; the caller keeps a free entry in every row (`IRKM.widen`: `full` says a row
has none left).
"""

from __future__ import annotations

import numpy as np

try:  # compiled when numba is there, so that the compiled step can call them
    from numba import njit as _njit

    _jit = _njit(cache=True)
except ImportError:  # the NumPy engine works without numba
    def _jit(f):
        return f


INITIAL_ENTRIES = 2


def empty(capacity: int, entries: int = INITIAL_ENTRIES) -> np.ndarray:
    return np.zeros((capacity, 1 + 2 * entries))


@_jit
def entries(v):
    """K: the counts a row has room for."""
    return (v.shape[1] - 1) // 2


@_jit
def clear(v, s):
    v[s, 0] = 0.0


@_jit
def set_one(v, s, label):
    """Row s becomes one count of 1 at `label` (a new node's: its row of zeros, then V[s, label] = 1)."""
    k = (v.shape[1] - 1) // 2
    v[s, 0] = 1.0
    v[s, 1] = label
    v[s, 1 + k] = 1.0


@_jit
def full(v, s):
    """Whether row s has no free entry left."""
    return v[s, 0] >= (v.shape[1] - 1) // 2


@_jit
def count(v, s, label, phi_plus, phi_minus):
    """Eq. 19-21 on row s: every count less phi_minus, the label's plus phi_minus + phi_plus, then
    clamped at 0 (a count that reaches 0 is dropped; the label's, if new, is added)."""
    k = (v.shape[1] - 1) // 2
    n = int(v[s, 0])
    m = 0
    found = False
    for i in range(n):
        c = v[s, 1 + i]
        x = v[s, 1 + k + i] - phi_minus
        if c == label:
            x += phi_minus + phi_plus
            found = True
        if x > 0.0:
            v[s, 1 + m] = c
            v[s, 1 + k + m] = x
            m += 1
    if not found:
        x = 0.0 - phi_minus
        x += phi_minus + phi_plus
        if x > 0.0:
            if m >= k:  # (the caller keeps a free entry: IRKM.widen)
                raise IndexError("a label row is full")
            v[s, 1 + m] = label
            v[s, 1 + k + m] = x
            m += 1
    v[s, 0] = m


@_jit
def label_of(v, s):
    """argmax_l V[s, l], the lowest column on ties; -1 for a row with no count."""
    k = (v.shape[1] - 1) // 2
    best = -1
    top = 0.0
    for i in range(int(v[s, 0])):
        x = v[s, 1 + k + i]
        c = int(v[s, 1 + i])
        if x > top or (x == top and c < best):
            top = x
            best = c
    return best


@_jit
def agreed_label(v, s, margin):
    """`label_of`, or -1 unless the top count leads the next largest (0 for a row of one count) by
    at least `margin` times itself."""
    k = (v.shape[1] - 1) // 2
    best = label_of(v, s)
    if best < 0:
        return -1
    top = 0.0
    second = 0.0
    skipped = False
    for i in range(int(v[s, 0])):
        x = v[s, 1 + k + i]
        if not skipped and int(v[s, 1 + i]) == best:
            top = x
            skipped = True
        elif x > second:
            second = x
    return best if top - second >= margin * top else -1


# ----------------------------------------------------------------- Python side (views, files)
def widened(v: np.ndarray, entries_: int) -> np.ndarray:
    """The same counts in rows of room for `entries_` counts."""
    k = (v.shape[1] - 1) // 2
    out = np.zeros((v.shape[0], 1 + 2 * entries_))
    out[:, : 1 + k] = v[:, : 1 + k]
    out[:, 1 + entries_ : 1 + entries_ + k] = v[:, 1 + k :]
    return out


def dense(v: np.ndarray, rows: np.ndarray, columns: int) -> np.ndarray:
    """Rows `rows` of V as a dense (len(rows), columns) array."""
    k = (v.shape[1] - 1) // 2
    sub = v[rows]
    out = np.zeros((sub.shape[0], columns))
    n = sub[:, 0].astype(np.int64)
    mask = np.arange(k)[None, :] < n[:, None]
    r, i = np.nonzero(mask)
    out[r, sub[r, 1 + i].astype(np.int64)] = sub[r, 1 + k + i]
    return out


def triplets(v: np.ndarray, n: int) -> np.ndarray:
    """The counts of slots [0, n) as (slot, column, value) rows, sorted by slot then column."""
    k = (v.shape[1] - 1) // 2
    sub = v[:n]
    cnt = sub[:, 0].astype(np.int64)
    r, i = np.nonzero(np.arange(k)[None, :] < cnt[:, None])
    out = np.empty((r.size, 3))
    out[:, 0] = r
    out[:, 1] = sub[r, 1 + i]
    out[:, 2] = sub[r, 1 + k + i]
    order = np.lexsort((out[:, 1], out[:, 0]))
    return out[order]


def from_triplets(t: np.ndarray, capacity: int, entries_: int = INITIAL_ENTRIES) -> np.ndarray:
    """The array of counts (slot, column, value) rows give (values > 0; one per slot and column),
    with a free entry in every row."""
    slots = t[:, 0].astype(np.int64)
    per = np.bincount(slots, minlength=capacity) if slots.size else np.zeros(capacity, np.int64)
    k = entries_
    while k <= (int(per.max()) if per.size else 0):
        k *= 2
    v = np.zeros((capacity, 1 + 2 * k))
    if slots.size:
        order = np.argsort(slots, kind="stable")
        s = slots[order]
        start = np.concatenate(([0], np.cumsum(per)))[s]
        i = np.arange(s.size) - start
        v[s, 1 + i] = t[order, 1]
        v[s, 1 + k + i] = t[order, 2]
        v[:, 0] = per[:capacity]
    return v


def from_dense(d: np.ndarray, capacity: int) -> np.ndarray:
    """The sparse array of a dense V (maps saved before the counts were sparse), by blocks of rows."""
    parts = []
    for r0 in range(0, d.shape[0], 4096):
        r, c = np.nonzero(d[r0 : r0 + 4096] > 0)
        parts.append(np.column_stack((r + r0, c, d[r0 + r, c])).astype(np.float64))
    t = np.concatenate(parts) if parts else np.zeros((0, 3))
    return from_triplets(t, capacity)


def put_row(v: np.ndarray, s: int, row: np.ndarray) -> np.ndarray:
    """Row s set to the dense `row` (its nonzero entries); returns v, or a wider copy when the row
    needs more room (and one entry to spare)."""
    cols = np.flatnonzero(row)
    k = (v.shape[1] - 1) // 2
    if cols.size >= k:
        new = k
        while new <= cols.size:
            new *= 2
        v = widened(v, new)
        k = new
    v[s, 0] = cols.size
    v[s, 1 : 1 + cols.size] = cols
    v[s, 1 + k : 1 + k + cols.size] = row[cols]
    return v


class DenseView:
    """A layer's sparse label counts read and written as the dense matrix V (capacity x label
    columns): `layer.labels_[slots]`, `layer.labels_[s, col] = x`. Reads build dense copies of the
    rows asked for; for tests and tools, not the per-frame path."""

    __slots__ = ("_layer",)

    def __init__(self, layer):
        self._layer = layer

    @property
    def shape(self) -> tuple[int, int]:
        return (self._layer.vcounts_.shape[0], self._layer.n_label_columns)

    def _rows(self, key):
        rows = key[0] if isinstance(key, tuple) else key
        cols = key[1:] if isinstance(key, tuple) else ()
        idx = np.arange(self.shape[0])[rows]
        return rows, np.atleast_1d(idx), cols

    def __getitem__(self, key):
        rows, idx, cols = self._rows(key)
        d = dense(self._layer.vcounts_, idx, self.shape[1])
        if np.ndim(np.arange(self.shape[0])[rows]) == 0:
            d = d[0]
        return d[cols] if cols else d

    def __setitem__(self, key, value):
        rows, idx, cols = self._rows(key)
        layer = self._layer
        d = dense(layer.vcounts_, idx, self.shape[1])
        d[(slice(None),) + tuple(cols)] = value
        if np.any(d < 0) or not np.all(np.isfinite(d)):
            raise ValueError("label counts must be finite and >= 0")
        v = layer.vcounts_
        for j, s in enumerate(idx.tolist()):
            v = put_row(v, s, d[j])
        layer.replace_vcounts(v)

    def __array__(self, dtype=None, copy=None):
        d = dense(self._layer.vcounts_, np.arange(self.shape[0]), self.shape[1])
        return d if dtype is None else d.astype(dtype)
