"""What each place looked like from each way it was faced: a view memory beside the place map.

A place of the EPMN is a position with one set of features, learned mostly from the first way the
robot drove past it. A corridor driven back the other way then looks, to the localizer, less like
its own places than like aliased places elsewhere that were learned facing the current way. The
view memory (kept apart from the places, as OpenRatSLAM keeps its view templates apart from its
experience map) holds per place up to `view_bins` views, one per heading sector: the running mean
of the unit features of the frames the place won while the robot faced that sector, and the mean
direction of those frames.

The localizer (camera only) then compares the current frame with the view of a place seen in about
the robot's heading: each stored view is one candidate, at the place's position, with its own
viewing direction. A place never seen in some heading offers no view there: a hypothesis facing
that way is weighed by the place's other views only through the heading term, and the estimate's
checks ask only the views that face about its way.

Storage is by the places' slots; each slot remembers the id of the place its views belong to, so a
slot reused by a new place starts with no views (nothing else needs to tell this module when a
place is removed). Per frame the work is one product of the frame with the stored views (the same
order as the places' own appearance), no Python loop over places.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

MAX_BINS = 16
VIEW_ARRAYS = ("views", "view_keys", "view_headings")  # the arrays `get_state` gives


@njit(cache=True)
def _length(v: np.ndarray) -> float:
    """The length of one stored view (float32), as learning and loading both compute it."""
    s = np.float32(0.0)
    for i in range(v.size):
        s += v[i] * v[i]
    return math.sqrt(s)


@njit(cache=True)
def _learn(index, owner, rows, norm, hd, count, slot, place_id, f, n, heading, rate, bins) -> bool:
    """The view of place `place_id` at `slot` in the sector of `heading` moves toward the unit
    frame f / n, if the slot holds that place and a view in that sector (False: nothing done).
    index .. count: the view memory's arrays (flat: a call types each argument)."""
    if owner[slot] != place_id:
        return False
    w = 2.0 * math.pi / bins
    b = int(math.floor((heading + 0.5 * w) / w)) % bins
    r = index[slot, b]
    if r < 0:
        return False
    c = count[r] + 1
    count[r] = c
    w = max(1.0 / c, rate)
    norm[r] = _blend(rows[r], f, n, w)
    hd[r, 0] += w * (math.cos(heading) - hd[r, 0])
    hd[r, 1] += w * (math.sin(heading) - hd[r, 1])
    return True


@njit(cache=True)
def _blend(v: np.ndarray, f: np.ndarray, n: float, w: float) -> float:
    """v (float32) moves toward the unit frame f / n by the weight w, as float32 arithmetic;
    returns its new length (`_length`)."""
    wf = np.float32(w)
    for i in range(v.size):
        v[i] += wf * (np.float32(f[i] / n) - v[i])
    return _length(v)


class ViewMemory:
    """Per place slot, up to `bins` views keyed by heading sector (sector b covers headings within
    pi / bins of 2 pi b / bins). The views are rows of their own, made as places are first seen
    in a sector (a slot holds rows only for the sectors it was seen in), and reused once freed.

    index_ : (S, bins) int64, the row of each slot's view in each sector (-1: none)
    owner_ : (S,) int64, the id of the place whose views the slot holds (-1: none)
    rows_ : (R, D) float32, running mean of the unit features seen (a view a row)
    norm_ : (R,) float64, the length of each row; heading_ : (R, 2) float64, running mean of the
    viewing direction (cos, sin); count_ : (R,) int64, frames learned into it (0: a free row)
    """

    def __init__(self, bins: int = 4, rate: float = 0.1):
        if isinstance(bins, bool) or not isinstance(bins, int) or not 0 <= bins <= MAX_BINS:
            raise ValueError(f"view bins must be an integer in [0, {MAX_BINS}], got {bins!r}")
        if not (isinstance(rate, (int, float)) and 0 < rate <= 1):
            raise ValueError(f"view rate must be in (0, 1], got {rate!r}")
        self.bins = bins
        self.rate = float(rate)
        self.index_ = np.full((0, max(bins, 1)), -1, dtype=np.int64)
        self.owner_ = np.full(0, -1, dtype=np.int64)
        self.rows_ = np.zeros((0, 0), dtype=np.float32)
        self.norm_ = np.zeros(0)
        self.heading_ = np.zeros((0, 2))
        self.count_ = np.zeros(0, dtype=np.int64)
        self.high_ = 0  # rows [0, high_) have been used
        self.free_: list[int] = []  # rows freed since (a slot taken by a new place)

    @property
    def enabled(self) -> bool:
        return self.bins > 0

    @property
    def n_views(self) -> int:
        return int(np.count_nonzero(self.count_[: self.high_]))

    def sector(self, heading) -> np.ndarray | int:
        """The heading sector(s) of `heading` (radians, any range)."""
        w = 2.0 * math.pi / self.bins
        b = np.floor((np.asarray(heading, dtype=np.float64) + 0.5 * w) / w).astype(np.int64) % self.bins
        return int(b) if b.ndim == 0 else b

    def _grow_slots(self, n_slots: int) -> None:
        cap = self.owner_.size
        if n_slots <= cap:
            return
        pad = max(n_slots, 2 * cap, 64) - cap
        self.index_ = np.concatenate((self.index_, np.full((pad, self.index_.shape[1]), -1, dtype=np.int64)))
        self.owner_ = np.concatenate((self.owner_, np.full(pad, -1, dtype=np.int64)))

    def _new_row(self, dim: int) -> int:
        if self.rows_.shape[1] != dim:
            if self.high_:
                raise ValueError(f"view features have length {dim}, the view memory holds {self.rows_.shape[1]}")
            self.rows_ = np.zeros((self.rows_.shape[0], dim), dtype=np.float32)
        if self.free_:
            return self.free_.pop()
        r = self.high_
        if r >= self.rows_.shape[0]:
            pad = max(2 * r, 64) - r
            self.rows_ = np.concatenate((self.rows_, np.zeros((pad, dim), dtype=np.float32)))
            self.norm_ = np.concatenate((self.norm_, np.zeros(pad)))
            self.heading_ = np.concatenate((self.heading_, np.zeros((pad, 2))))
            self.count_ = np.concatenate((self.count_, np.zeros(pad, dtype=np.int64)))
        self.high_ = r + 1
        return r

    def _free_slot(self, slot: int) -> None:
        rows = self.index_[slot]
        for r in rows[rows >= 0].tolist():
            self.rows_[r] = 0.0
            self.norm_[r], self.heading_[r], self.count_[r] = 0.0, 0.0, 0
            self.free_.append(r)
        self.index_[slot] = -1

    # ------------------------------------------------------------ learning
    def learn_one(self, slot: int, place_id: int, features: np.ndarray, heading: float,
                  norm: float | None = None) -> None:
        """The place `place_id` at `slot` won a frame with `features` (any scale; taken at unit
        norm, `norm` where the caller knows it) seen facing `heading` (rad): its view in that
        sector moves toward the frame (the mean of its first 1 / rate frames, then a running mean
        at `rate`)."""
        if not self.enabled:
            return
        f = features if type(features) is np.ndarray and features.dtype == np.float64 else np.asarray(features, np.float64)
        n = math.sqrt(float(f @ f)) if norm is None else float(norm)
        if not (math.isfinite(n) and n > 0 and math.isfinite(heading)):
            return
        held = (self.index_, self.owner_, self.rows_, self.norm_, self.heading_, self.count_)
        args = (slot, place_id, f, n, float(heading), self.rate, self.bins)
        if slot < self.owner_.size and _learn(*held, *args):
            return  # (the common case: the place's view in this sector exists, compiled in one call)
        self._grow_slots(slot + 1)
        if self.owner_[slot] != place_id:  # a new place in this slot: the old views were another's
            self._free_slot(slot)
            self.owner_[slot] = place_id
        b = self.sector(heading)  # (as `_learn` computes it)
        if self.index_[slot, b] < 0:
            self.index_[slot, b] = self._new_row(f.size)
        _learn(self.index_, self.owner_, self.rows_, self.norm_, self.heading_, self.count_, *args)

    # ------------------------------------------------------------ the localizer's questions
    def appearance(self, features: np.ndarray, ids: np.ndarray, cos: np.ndarray, slots: np.ndarray | None = None):
        """The places at `slots` (None: slots 0 .. len(cos) - 1), whose ids are `ids` and whose
        own appearance (cosine with the unit `features`) is `cos`: (best, rows), best the cosine
        with each place's best view (its own `cos` where it has no view), rows (len(cos), bins)
        the cosine with each view (-inf: no view in that sector). (cos, None) without views."""
        n = cos.size
        if not self.enabled or n == 0 or self.high_ == 0 or features.size != self.rows_.shape[1]:
            return cos, None
        self._grow_slots(n if slots is None else int(slots.max()) + 1)
        idx = self.index_[:n] if slots is None else self.index_[slots]
        own = self.owner_[:n] if slots is None else self.owner_[slots]
        ok = (idx >= 0) & (own == ids)[:, None]
        q = features.astype(np.float32)
        # (einsum: its own loop, no BLAS threads to fight over a busy machine's cores)
        if slots is None:  # every row once: the whole map's views
            d = np.einsum("ij,j->i", self.rows_[: self.high_], q)
            with np.errstate(invalid="ignore", divide="ignore"):
                d /= np.maximum(self.norm_[: self.high_], 1e-12)
            rows = np.where(ok, d[np.maximum(idx, 0)], -np.inf)
        else:  # the rows of these slots only
            r = idx[ok]
            rows = np.full(idx.shape, -np.inf)
            rows[ok] = np.einsum("ij,j->i", self.rows_[r], q) / np.maximum(self.norm_[r], 1e-12)
        best = np.where(ok.any(axis=1) & np.isfinite(cos), rows.max(axis=1), cos)
        return best, rows

    def directions(self, slots: np.ndarray) -> np.ndarray | None:
        """(len(slots), bins, 2) the mean viewing direction of each view of the places at `slots`
        (zeros where none; None where the memory holds none)."""
        if not self.enabled or slots.size == 0 or self.high_ == 0:
            return None
        self._grow_slots(int(slots.max()) + 1)
        idx = self.index_[slots]
        return np.where((idx >= 0)[..., None], self.heading_[np.maximum(idx, 0)], 0.0)

    @staticmethod
    def candidates(rows: np.ndarray | None, xy: np.ndarray, own_heading: np.ndarray, cos: np.ndarray,
                   headings: np.ndarray | None, kappa: float):
        """The candidates of some places (their rows of `appearance`'s `rows`, positions `xy`,
        own viewing directions `own_heading`, `cos` their `appearance` best; `headings` their
        views' directions, (K, bins, 2)): one for each stored view, at the place's position facing
        the view's direction, scored by the frame's likeness to that view; a place without views
        offers its own features and direction. (xy (M, 2), heading (M, 2), score (M,)), the
        appearance likelihood exp(kappa (cos - 1))."""
        if rows is None or headings is None:
            return xy, own_heading, np.exp(kappa * (cos - 1.0))
        ok = np.isfinite(rows)
        place, b = np.nonzero(ok)
        bare = np.flatnonzero(~ok.any(axis=1))
        out_xy = np.concatenate((xy[place], xy[bare]))
        out_h = np.concatenate((headings[place, b], own_heading[bare]))
        out_c = np.concatenate((rows[place, b], cos[bare]))
        return out_xy, out_h, np.exp(kappa * (out_c - 1.0))

    # ------------------------------------------------------------ persistence
    def get_state(self) -> dict[str, np.ndarray]:
        """The stored views only: `views` (M, D) float32, `view_keys` (M, 4) int64 rows of (slot,
        place id, sector, count), `view_headings` (M, 2) float64; by slot, then sector."""
        slot, b = np.nonzero(self.index_ >= 0)
        r = self.index_[slot, b]
        dim = self.rows_.shape[1]
        return {"views": self.rows_[r].reshape(-1, dim),  # (float32, as held: no wider copy)
                "view_keys": np.column_stack((slot, self.owner_[slot], b, self.count_[r])).astype(np.int64).reshape(-1, 4),
                "view_headings": self.heading_[r].reshape(-1, 2).copy()}

    def set_state(self, arrays: dict[str, np.ndarray]) -> None:
        """From `get_state`'s arrays (checked: shapes, finite values, ranges); ValueError if damaged.
        Missing arrays (a map saved before the view memory): it starts empty."""
        self.__init__(self.bins, self.rate)
        if not any(k in arrays for k in VIEW_ARRAYS) or not self.enabled:
            return
        check_view_arrays(arrays, self.bins)
        v, keys, hd = (np.asarray(arrays[k]) for k in VIEW_ARRAYS)
        m = keys.shape[0]
        if m == 0:
            return
        slot, owner, b, count = keys.T
        self._grow_slots(int(slot.max()) + 1)
        self.rows_ = v.astype(np.float32)
        # (row by row as learning computes it, so that a loaded map continues exactly; once a load)
        self.norm_ = np.array([_length(v) for v in self.rows_])
        self.heading_ = hd.astype(np.float64).copy()
        self.count_ = count.copy()
        self.high_ = m
        self.owner_[slot] = owner
        self.index_[slot, b] = np.arange(m)


def check_view_arrays(arrays: dict[str, np.ndarray], bins: int, max_slot: int | None = None) -> None:
    """The view memory's stored arrays: shapes, dtypes, finite values, ranges (ValueError)."""
    missing = [k for k in VIEW_ARRAYS if arrays.get(k) is None]
    if missing:
        raise ValueError(f"the view memory lacks its arrays {missing}")
    v, keys, hd = (arrays[k] for k in VIEW_ARRAYS)
    if v.ndim != 2 or v.dtype != np.float32 or keys.shape != (v.shape[0], 4) or keys.dtype != np.int64 \
            or hd.shape != (v.shape[0], 2) or hd.dtype != np.float64:
        raise ValueError("the view memory's arrays have the wrong shapes or types: views (M, D) float32, "
                         "view_keys (M, 4) int64, view_headings (M, 2) float64")
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(hd))):
        raise ValueError("the view memory holds NaN or inf")
    if v.size and float(np.abs(v).max()) > 1.0 + 1e-6:
        raise ValueError("the view memory holds views longer than unit features can make")
    if hd.size and float(np.hypot(hd[:, 0], hd[:, 1]).max()) > 1.0 + 1e-6:
        raise ValueError("the view memory holds viewing directions longer than 1")
    if keys.shape[0] == 0:
        return
    slot, owner, b, count = keys.T
    top = (1 << 40) if max_slot is None else max_slot
    if slot.min() < 0 or slot.max() >= top or owner.min() < 0 or b.min() < 0 or b.max() >= max(bins, 1) \
            or count.min() < 1:
        raise ValueError("the view memory's keys are out of range (slot, place id >= 0, sector < bins, count >= 1)")
    pair = slot * max(bins, 1) + b
    if np.unique(pair).size != pair.size:
        raise ValueError("the view memory holds one sector of a slot twice")
    order = np.lexsort((owner, slot))  # (sorted: no array as long as the largest slot)
    same = slot[order][1:] == slot[order][:-1]
    if np.any(same & (owner[order][1:] != owner[order][:-1])):
        raise ValueError("the view memory gives one slot two place ids")


class ViewsState:
    """A memory's `ViewMemory` as a part of its map file: arrays "localizer/views",
    "localizer/view_keys" and "localizer/view_headings", absent from maps without a view."""

    def __init__(self, views: ViewMemory):
        self.views = views

    def get_state(self) -> tuple[dict[str, np.ndarray], dict]:
        if not self.views.n_views:
            return {}, {}
        return {f"localizer/{k}": v for k, v in self.views.get_state().items()}, {}

    def set_state(self, arrays: dict[str, np.ndarray], meta: dict) -> None:
        self.views.set_state({k: arrays[f"localizer/{k}"] for k in VIEW_ARRAYS if f"localizer/{k}" in arrays})
