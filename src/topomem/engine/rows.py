"""Directed pairs of a layer's slots as arrays, each pair with a few running sums: the temporal
counts P[m, n] of Eq. 12 (one sum, the count) and the EPMN's driven links (seven sums, the
`episodic.LINK_FIELDS`).

Row m of `out` holds the slots n of the pairs m -> n in its first `deg[m]` entries, and
`vals[m, i]` the sums of the pair in entry i; row n of `src` holds the slots m of the pairs
m -> n in its first `sdeg[n]` entries (the index that removal reads). The order within a row means
nothing (removal moves the row's last entry into the gap). `best[m]` is the kept argmax of row m's
first sum (Eq. 13's successor, the lowest slot on ties; -1 for an empty row), kept by `count` and
by `Pairs` where it takes a count away; the links keep none.

The functions are plain Python over NumPy arrays, compiled by numba where it imports (as
`_edges`): the NumPy engine calls them as they are, and the compiled frame (`_kernels.frame`)
calls the very same functions, so there is one definition of each operation. A row has room for
`out.shape[1]` entries (`src.shape[1]` in `src`); the caller keeps at least one free entry in
every row a step may add to (`Pairs.keep_room`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

try:  # compiled when numba is there, so that the compiled frame can call them
    from numba import njit as _njit

    _jit = _njit(cache=True)
except ImportError:  # the NumPy engine works without numba
    def _jit(f):
        return f

from topomem.engine.edges import find  # (index of n in row m, or -1: the same search as an edge row's)
from topomem.slam.geometry import relative_xyt

_INITIAL_WIDTH = 4  # entries per row; doubles when a row fills

# The anchor of the driven links (`drive`): the frame that entered the current place.
ANCHOR_FIELDS = ("x", "y", "heading", "time", "odometer_m", "set")
_AX, _AY, _AH, _AT, _AODO, _ASET = range(len(ANCHOR_FIELDS))


@_jit
def add(out, vals, deg, src, sdeg, m, n, inc):
    """Add `inc` (one value per sum) to the sums of the pair m -> n, which starts at zeros where it
    is new. Returns the pair's entry in row m."""
    i = find(out, deg, m, n)
    if i < 0:
        i = deg[m]
        j = sdeg[n]
        if i >= out.shape[1] or j >= src.shape[1]:  # the caller widens the arrays first (Pairs.keep_room)
            raise IndexError("a row of pairs is full")
        out[m, i] = n
        deg[m] = i + 1
        for k in range(vals.shape[2]):
            vals[m, i, k] = 0.0
        src[n, j] = m
        sdeg[n] = j + 1
    for k in range(vals.shape[2]):
        vals[m, i, k] += inc[k]  # (0.0 + v for a new pair: a -0.0 becomes 0.0)
    return i


@_jit
def drop(out, vals, deg, src, sdeg, m, n):
    """Remove the pair m -> n if there is one (its sums go with it)."""
    i = find(out, deg, m, n)
    if i < 0:
        return
    last = deg[m] - 1
    out[m, i] = out[m, last]
    for k in range(vals.shape[2]):
        vals[m, i, k] = vals[m, last, k]
        vals[m, last, k] = 0.0
    out[m, last] = -1
    deg[m] = last
    j = find(src, sdeg, n, m)
    last = sdeg[n] - 1
    src[n, j] = src[n, last]
    src[n, last] = -1
    sdeg[n] = last


@_jit
def full(out, deg, src, sdeg, m, n):
    """Whether row m of `out` or row n of `src` has no free entry left."""
    return deg[m] >= out.shape[1] or sdeg[n] >= src.shape[1]


@_jit
def count(out, vals, deg, src, sdeg, best, inc, prev, cur):
    """Eq. 12: one more transition prev -> cur (`inc` holds 1.0), none from no slot (-1) or to
    itself; and row prev's kept argmax (Eq. 13): counts only grow here, so it moves to cur once
    cur's count passes it, or ties it from a lower slot. Returns whether a row it added to is now
    full (the caller widens before the next count)."""
    if prev < 0 or prev == cur:
        return False
    i = add(out, vals, deg, src, sdeg, prev, cur, inc)
    v = vals[prev, i, 0]
    s = best[prev]
    if s < 0 or s == cur:
        best[prev] = cur
    else:
        w = vals[prev, find(out, deg, prev, s), 0]
        if v > w or (v == w and cur < s):
            best[prev] = cur
    return full(out, deg, src, sdeg, prev, cur)


@_jit
def drive(pairs, inc, anchor, prev, winner, motion):
    """The driven action of a transition prev -> winner (the EPMN's procedural link, SPEC 2),
    measured from the anchor (the frame that entered prev: the first frame at prev since
    the robot came there) to this frame (x, y, heading, time, the odometer reading `odometer`, m),
    the first at winner: the link's sums take (1, duration, distance, dx, dy in the anchor's frame,
    sin and cos of the turn), and this frame becomes the anchor. At the same place the anchor
    stays; without one (the first frame, or after `EpisodicLayer.break_motion`) this frame becomes
    it and no link is taken. `pairs` is the links' (out, vals, deg, src, sdeg), `motion` the frame's
    (x, y, heading, time, odometer); `inc` is scratch for the seven sums. Returns whether a row it
    added to is now full."""
    out, vals, deg, src, sdeg = pairs
    x, y, heading, time, odometer = motion
    if prev == winner and anchor[_ASET] != 0.0:
        return False  # still at the same place: the anchor stays
    grew = False
    if prev >= 0 and prev != winner and anchor[_ASET] != 0.0:
        rx, ry, turn = relative_xyt(anchor[_AX], anchor[_AY], anchor[_AH], x, y, heading)
        inc[0] = 1.0
        inc[1] = time - anchor[_AT]
        inc[2] = odometer - anchor[_AODO]
        inc[3] = rx
        inc[4] = ry
        inc[5] = math.sin(turn)
        inc[6] = math.cos(turn)
        add(out, vals, deg, src, sdeg, prev, winner, inc)
        grew = full(out, deg, src, sdeg, prev, winner)
    # the anchor is the frame that entered the current place: a link then holds the whole motion
    # from entering m to entering n, and the links along a route compose to its drive (anchored at
    # the last frame at m, a link missed the motion inside m: docs/navigation.md)
    anchor[_AX] = x
    anchor[_AY] = y
    anchor[_AH] = heading
    anchor[_AT] = time
    anchor[_AODO] = odometer
    anchor[_ASET] = 1.0
    return grew


class Pairs:
    """One layer's directed pairs with `n_sums` running sums each (see the module), in arrays
    that grow with the layer: `grow` for more slots, `keep_room` for wider rows. Any method that
    replaces an array drops the kept compiled object (`ref`)."""

    def __init__(self, capacity: int, n_sums: int, best: bool = False):
        w = _INITIAL_WIDTH
        self.out = np.full((capacity, w), -1, dtype=np.int64)
        self.vals = np.zeros((capacity, w, n_sums))
        self.deg = np.zeros(capacity, dtype=np.int64)
        self.src = np.full((capacity, w), -1, dtype=np.int64)
        self.sdeg = np.zeros(capacity, dtype=np.int64)
        self.best = np.full(capacity, -1, dtype=np.int64)
        self.keeps_best = bool(best)
        self.inc = np.ones(n_sums)  # the increment `count` adds (1.0), or `drive`'s scratch
        self._ref = None

    def __getstate__(self):  # (copy, pickle) the compiled object is this process's; a copy builds its own
        state = self.__dict__.copy()
        state["_ref"] = None
        return state

    @property
    def n_sums(self) -> int:
        return self.vals.shape[2]

    def table(self, n: int) -> np.ndarray:
        """The pairs of rows [0, n) as float64 rows (m, n, sums...), sorted by m then n: whole-array
        operations, no Python object per pair (what a map file stores)."""
        deg = self.deg[:n]
        m, i = np.nonzero(np.arange(self.out.shape[1])[None, :] < deg[:, None])
        out = np.empty((m.size, 2 + self.n_sums))
        out[:, 0] = m
        out[:, 1] = self.out[m, i]
        out[:, 2:] = self.vals[m, i]
        return out[np.lexsort((out[:, 1], out[:, 0]))]

    def fields(self) -> tuple:
        """The arrays in the order the functions above take them (out, vals, deg, src, sdeg,
        best, inc)."""
        return self.out, self.vals, self.deg, self.src, self.sdeg, self.best, self.inc

    @property
    def kept_ref(self):
        """The compiled object `ref` keeps (None until built, and after an array is replaced)."""
        return self._ref

    def ref(self, make):
        """The compiled object of `fields` (`make` builds it: `_kernels.pairs_ref`), kept until an
        array is replaced."""
        if self._ref is None:
            self._ref = make(*self.fields())
        return self._ref

    # ------------------------------------------------------------ growth
    def grow(self, capacity: int) -> None:
        """Room for `capacity` slots (rows)."""
        cap = self.deg.shape[0]
        if capacity <= cap:
            return

        def grown(a, fill):
            b = np.full((capacity,) + a.shape[1:], fill, dtype=a.dtype)
            b[:cap] = a
            return b

        self.out, self.vals, self.deg = grown(self.out, -1), grown(self.vals, 0.0), grown(self.deg, 0)
        self.src, self.sdeg, self.best = grown(self.src, -1), grown(self.sdeg, 0), grown(self.best, -1)
        self._ref = None

    def keep_room(self) -> None:
        """One free entry in every row of both indexes (doubling the width where a row is full)."""
        if self.deg.size and int(self.deg.max()) >= self.out.shape[1]:
            w = self.out.shape[1]
            out = np.full((self.out.shape[0], 2 * w), -1, dtype=np.int64)
            out[:, :w] = self.out
            vals = np.zeros((self.vals.shape[0], 2 * w, self.n_sums))
            vals[:, :w] = self.vals
            self.out, self.vals, self._ref = out, vals, None
        if self.sdeg.size and int(self.sdeg.max()) >= self.src.shape[1]:
            w = self.src.shape[1]
            src = np.full((self.src.shape[0], 2 * w), -1, dtype=np.int64)
            src[:, :w] = self.src
            self.src, self._ref = src, None

    # ------------------------------------------------------------ edits (rare: removal, hand-over, loading)
    def add(self, m: int, n: int, sums) -> None:
        """Add `sums` to the pair m -> n (made where new); where the rows keep an argmax, it is
        taken again for row m."""
        add(self.out, self.vals, self.deg, self.src, self.sdeg, m, n, np.asarray(sums, dtype=np.float64))
        if full(self.out, self.deg, self.src, self.sdeg, m, n):
            self.keep_room()
        if self.keeps_best:
            self.best[m] = self._argmax(m)

    def load(self, ms: np.ndarray, ns: np.ndarray, sums: np.ndarray) -> None:
        """Exactly the pairs ms[k] -> ns[k] with sums[k] (a pair listed twice: the last), the rows
        as wide as they must be. O(pairs)."""
        ms, ns = np.asarray(ms, dtype=np.int64), np.asarray(ns, dtype=np.int64)
        sums = np.asarray(sums, dtype=np.float64).reshape(ms.size, self.n_sums)
        cap = self.deg.shape[0]
        if ms.size:  # the last of each pair, in the order listed
            _, first_rev = np.unique((ms * cap + ns)[::-1], return_index=True)
            keep = np.sort(ms.size - 1 - first_rev)
            ms, ns, sums = ms[keep], ns[keep], sums[keep]
        deg = np.bincount(ms, minlength=cap)
        sdeg = np.bincount(ns, minlength=cap)
        w, sw = _INITIAL_WIDTH, _INITIAL_WIDTH
        while deg.size and deg.max() >= w:
            w *= 2
        while sdeg.size and sdeg.max() >= sw:
            sw *= 2
        self.out = np.full((cap, w), -1, dtype=np.int64)
        self.vals = np.zeros((cap, w, self.n_sums))
        self.src = np.full((cap, sw), -1, dtype=np.int64)
        self.deg, self.sdeg = deg.astype(np.int64), sdeg.astype(np.int64)
        self.best = np.full(cap, -1, dtype=np.int64)
        self._ref = None
        for rows, cols, idx in ((ms, ns, True), (ns, ms, False)):
            order = np.argsort(rows, kind="stable")
            r = rows[order]
            starts = np.searchsorted(r, r)  # each entry's place in its row: its rank among the row's
            pos = np.arange(r.size) - starts
            if idx:
                self.out[r, pos] = cols[order]
                self.vals[r, pos] = sums[order]
            else:
                self.src[r, pos] = cols[order]
        if self.keeps_best:
            self.best = self.argmax_all()

    def pop(self, m: int, n: int) -> np.ndarray | None:
        """Remove the pair m -> n; its sums (a new array), or None if there was none. Where the
        rows keep an argmax, it is taken again for row m."""
        i = find(self.out, self.deg, m, n)
        if i < 0:
            return None
        sums = self.vals[m, i].copy()
        drop(self.out, self.vals, self.deg, self.src, self.sdeg, m, n)
        if self.keeps_best:
            self.best[m] = self._argmax(m)
        return sums

    def argmax_all(self) -> np.ndarray:
        """`_argmax` of every row at once (whole-array operations)."""
        held = np.arange(self.out.shape[1])[None, :] < self.deg[:, None]
        v = np.where(held, self.vals[:, :, 0], -np.inf)
        top = v.max(axis=1) if v.shape[1] else np.full(v.shape[0], -np.inf)
        slots = np.where(held & (v == top[:, None]), self.out, np.iinfo(np.int64).max)
        best = slots.min(axis=1) if slots.shape[1] else np.zeros(v.shape[0], dtype=np.int64)
        best[self.deg == 0] = -1
        return best.astype(np.int64)

    def pair_arrays(self, incoming: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Every pair m -> n as two arrays (m, n): read from the rows of `out`, or (incoming) from
        those of `src`."""
        table, deg = (self.src, self.sdeg) if incoming else (self.out, self.deg)
        r, i = np.nonzero(np.arange(table.shape[1])[None, :] < deg[:, None])
        c = table[r, i]
        return (c, r) if incoming else (r, c)

    def consistent(self, alive: np.ndarray) -> tuple[bool, bool]:
        """Whether every pair joins live slots of `alive`, and whether `out` and `src` list the
        same pairs (whole-array operations)."""
        n = alive.size
        m, t = self.pair_arrays()
        ok = bool(np.all((m < n) & (t >= 0) & (t < n)))
        ok = ok and bool(alive[m].all() and alive[t].all())
        sm, st = self.pair_arrays(incoming=True)
        same = ok and m.size == sm.size and bool(np.all((sm >= 0) & (sm < n) & (st < n)))
        if same:
            same = bool(np.array_equal(np.sort(m * n + t), np.sort(sm * n + st)))
        return ok, same

    def _argmax(self, m: int) -> int:
        """The slot of row m's largest first sum, the lowest slot on ties; -1 for an empty row."""
        d = int(self.deg[m])
        if d == 0:
            return -1
        ns, vs = self.out[m, :d].tolist(), self.vals[m, :d, 0].tolist()
        return max(zip(ns, vs), key=lambda nv: (nv[1], -nv[0]))[0]

    # ------------------------------------------------------------ reading
    def get(self, m: int, n: int) -> np.ndarray | None:
        """The sums of the pair m -> n (a view), or None."""
        if not (0 <= m < self.deg.shape[0]):
            return None
        i = find(self.out, self.deg, m, n)
        return None if i < 0 else self.vals[m, i]

    def targets(self, m: int) -> list[int]:
        """The slots n of the pairs m -> n."""
        return self.out[m, : self.deg[m]].tolist() if 0 <= m < self.deg.shape[0] else []

    def sources(self, n: int) -> list[int]:
        """The slots m of the pairs m -> n."""
        return self.src[n, : self.sdeg[n]].tolist() if 0 <= n < self.sdeg.shape[0] else []

    def rows(self) -> np.ndarray:
        """The slots with at least one pair m -> n, ascending."""
        return np.flatnonzero(self.deg)

    def pairs(self) -> list[tuple[int, int]]:
        """Every pair (m, n), by m then by entry."""
        return [(m, n) for m in self.rows().tolist() for n in self.targets(m)]

    def __len__(self) -> int:
        return int(self.deg.sum())


class RowView(Mapping):
    """`Pairs` read as {m: {n: first sum}} (the temporal counts, `IRKM.next_`): the rows with a
    pair, each a fresh dict. Read-only."""

    __slots__ = ("_pairs",)

    def __init__(self, pairs: Pairs):
        self._pairs = pairs

    def __getitem__(self, m) -> dict[int, float]:
        p = self._pairs
        try:
            a = int(m)
        except (TypeError, ValueError):
            raise KeyError(m) from None
        if not (0 <= a < p.deg.shape[0]) or p.deg[a] == 0:
            raise KeyError(m)
        d = int(p.deg[a])
        return dict(zip(p.out[a, :d].tolist(), p.vals[a, :d, 0].tolist()))

    def __iter__(self):
        return iter(self._pairs.rows().tolist())

    def __len__(self) -> int:
        return int(np.count_nonzero(self._pairs.deg))


class PairView(Mapping):
    """`Pairs` read as {(m, n): sums} (the driven links, `EpisodicLayer.links_`): each value a view
    of the pair's sums. Read-only."""

    __slots__ = ("_pairs",)

    def __init__(self, pairs: Pairs):
        self._pairs = pairs

    def __getitem__(self, key) -> np.ndarray:
        try:
            m, n = (int(v) for v in key)
        except (TypeError, ValueError):
            raise KeyError(key) from None
        sums = self._pairs.get(m, n)
        if sums is None:
            raise KeyError(key)
        return sums

    def __iter__(self):
        return iter(self._pairs.pairs())

    def __len__(self) -> int:
        return len(self._pairs)


class SlotSets(Mapping):
    """`Pairs` read as {m: {n, ...}} (`out`, the slots each row points to) or {n: {m, ...}}
    (`src`, the slots pointing to each): the slots with at least one, each a fresh set. Read-only."""

    __slots__ = ("_pairs", "_incoming")

    def __init__(self, pairs: Pairs, incoming: bool):
        self._pairs, self._incoming = pairs, incoming

    def __getitem__(self, slot) -> set[int]:
        p = self._pairs
        try:
            a = int(slot)
        except (TypeError, ValueError):
            raise KeyError(slot) from None
        got = p.sources(a) if self._incoming else p.targets(a)
        if not got:
            raise KeyError(slot)
        return set(got)

    def __iter__(self):
        p = self._pairs
        return iter(np.flatnonzero(p.sdeg if self._incoming else p.deg).tolist())

    def __len__(self) -> int:
        p = self._pairs
        return int(np.count_nonzero(p.sdeg if self._incoming else p.deg))
