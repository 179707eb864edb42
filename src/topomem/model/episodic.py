"""EPMN: the episodic-procedural layer, a map of places (SPEC section 2).

The I-RKM core does the clustering and temporal counts; this layer adds the encoding of a frame
(features, then position / l_p), the procedural links (what the robot did to get from place m to
place n, enough to drive it again) and the replay sequences of Eq. 17-18.
"""

from __future__ import annotations

import math

import numpy as np

from topomem.engine import rows as _rows
from topomem.engine import threads
from topomem.model.irkm import IRKM, kernels
from topomem.engine import BOX_GROUP
from topomem.params import LayerParams

# Running sums kept per directed link m -> n.
LINK_FIELDS = ("count", "duration_s", "distance_m", "dx_m", "dy_m", "sin_turn", "cos_turn")
_COUNT, _DUR, _DIST, _DX, _DY, _SIN, _COS = range(len(LINK_FIELDS))


class EpisodicLayer(IRKM):
    """Places. Input x = [f ; p / l_p] with f the unit-norm features and p the (x, y) metres."""

    _label_test = True  # the compiled step applies LayerParams.rho_label as label_inserts does

    def __init__(self, params: LayerParams, n_features: int, position_scale_m: float, n_labels: int = 0,
                 engine: str | None = None, bounds: tuple[bool, bool] = (True, True)):
        dim = n_features + 2
        context_dims = {"all": dim, "features": n_features, "none": 0}[params.context]
        super().__init__(params, dim, context_dims, n_labels, low_dims=n_features, engine=engine, bounds=bounds)
        self.n_features = int(n_features)
        self.position_scale_m = float(position_scale_m)
        self._input = np.zeros(dim)  # a live frame's encoded input, written by kernels.frame
        # the driven links m -> n, each with the running sums of LINK_FIELDS, as arrays (`_rows`;
        # `links_` reads them as {(m, n): sums}, `links_from_` and `links_to_` as slot sets)
        self.drives_ = _rows.Pairs(self.state_.shape[0], len(LINK_FIELDS))
        # per slot: the mean viewing direction (cos, sin) of the frames the place won, and the
        # frame count at which it was made (the localizer does not take the newest as evidence)
        self.view_ = np.zeros((self.state_.shape[0], 2))
        self.born_ = np.zeros(self.state_.shape[0], dtype=np.int64)
        self.born_m_ = np.zeros(self.state_.shape[0])  # the odometer (m) when the place was made
        # forgetting (MemoryParams.forget): passages in a row on which the place was expected and
        # did not win (see `Memory._forget_step`)
        self.misses_ = np.zeros(self.state_.shape[0], dtype=np.int64)
        # The frame that entered the current place (`anchor_`): x, y, heading (rad), time (s),
        # odometer (m), in an array that the compiled frame writes (`_rows.ANCHOR_FIELDS`, the last
        # 1.0 where there is one); and the last frame's x, y, heading, time (a tuple of floats: a
        # frame replaces it whole).
        self.anchor = np.zeros(len(_rows.ANCHOR_FIELDS))
        self.odometer_m_ = 0.0
        self.last_pose_: tuple[float, ...] | None = None

    @property
    def input_buffer(self) -> np.ndarray:
        """The buffer the compiled frame writes a live frame's encoded input into."""
        return self._input

    @property
    def links_(self) -> _rows.PairView:
        """The driven links as {(m, n): the running sums of LINK_FIELDS} (read-only)."""
        return _rows.PairView(self.drives_)

    @property
    def links_from_(self) -> _rows.SlotSets:
        """{m: the slots n of the links m -> n} (read-only)."""
        return _rows.SlotSets(self.drives_, incoming=False)

    @property
    def links_to_(self) -> _rows.SlotSets:
        """{n: the slots m of the links m -> n} (read-only)."""
        return _rows.SlotSets(self.drives_, incoming=True)

    def drives_ref(self):
        """The driven links' arrays (`drives_`) as one `_kernels.PairsRef`, for the compiled frame."""
        return self.drives_.ref(kernels().pairs_ref)

    @property
    def anchor_(self) -> tuple[float, ...] | None:
        """The frame that entered the current place (x, y, heading, time, odometer), or None."""
        a = self.anchor.tolist()
        return tuple(a[:-1]) if a[-1] else None

    def label_inserts(self, best: int, label: int, activity: float) -> bool:
        """`LayerParams.rho_label`: a labelled input whose winner names another label makes a place
        of its own (halfway, as Eq. 8: where a door line runs through the winner, the two places
        then end near it), when its activity is below rho_label (rho_label 1: whatever it is).
        Unlike the activity test this one asks no regularity: a place made at a door line is
        fresh, and it is just those that win the frames of the other side."""
        rho = self.params.rho_label
        if label < 0 or rho <= 0 or not (activity < rho or rho >= 1):
            return False
        own = self.label_of(best)
        return own >= 0 and own != label

    def encode(self, features: np.ndarray, position: np.ndarray) -> np.ndarray:
        return np.concatenate((features, np.asarray(position, float) / self.position_scale_m))

    def positions(self, slots) -> np.ndarray:
        """Stored (x, y) in metres of the given slots."""
        return self.state_[slots, self.n_features : self.dim] * self.position_scale_m

    def move_places(self, slots: np.ndarray, xy: np.ndarray) -> None:
        """Set the stored positions (metres) of the given slots, e.g. after a loop closure."""
        self.state_[slots, self.n_features : self.dim] = np.asarray(xy, float) / self.position_scale_m
        self.refresh_norm(slots)

    def appearance(self, features: np.ndarray) -> np.ndarray:
        """Cosine between unit-norm `features` and each slot's stored features, slots [0, high_)
        (-inf for free slots). One product over the map: on the compiled engine's float32 copy of
        the feature columns when it keeps one, else over whole contiguous rows (a product over the
        strided feature columns alone would copy the map first)."""
        n, nf = self.high_, self.n_features
        dots = np.empty(n)
        if self._mirror and self.low_.shape[1] == nf and self.context_dims == 0:
            # the compiled pass over the float32 feature copy: no BLAS, no thread fights
            kernels().dots(self.low_, features.astype(np.float32), n, np.float32(0.0), dots)
            sq = self.lown_[:n] / self.params.alpha1
        else:
            q = np.zeros(self.state_.shape[1])
            q[:nf] = features
            if self._compiled:
                kernels().dots(self.state_, q, n, 0.0, dots)
            else:
                with threads.limit(self.threads):
                    dots = self.state_[:n] @ q
            if self.context_dims == 0:
                pos = self.state_[:n, nf : self.dim]
                sq = self.sqnorm_[:n] / self.params.alpha1 - (pos * pos).sum(1)
            else:
                feats = self.state_[:n, :nf]
                sq = np.einsum("ij,ij->i", feats, feats)
        with np.errstate(invalid="ignore", divide="ignore"):
            cos = dots / np.sqrt(np.maximum(sq, 1e-12))
        cos[~self.alive_[:n]] = -np.inf
        return cos

    def see(self, slot: int, heading: float, frame: int, inserted: bool) -> None:
        """Record that `slot` won a frame seen at `heading` (rad): a running mean of the viewing
        direction (rate gamma_b; a new place takes the frame's), and its birth frame. (The compiled
        frame, `_kernels.frame`, writes the direction itself; then only `born` is left.)"""
        c, s = math.cos(heading), math.sin(heading)
        view = self.view_
        if inserted:
            view[slot, 0], view[slot, 1] = c, s
            self.born(slot, frame)
        else:  # the same IEEE operations as on the 2-vector, element by element
            g = self.params.gamma_b
            vx, vy = float(view[slot, 0]), float(view[slot, 1])
            view[slot, 0], view[slot, 1] = vx + g * (c - vx), vy + g * (s - vy)

    def born(self, slot: int, frame: int) -> None:
        """A new place at `slot`: the frame and the odometer reading it was made at."""
        self.born_[slot] = frame
        self.born_m_[slot] = self.odometer_m_

    def ensure_capacity(self, n: int) -> None:
        cap = self.state_.shape[0]
        super().ensure_capacity(n)
        new = self.state_.shape[0]
        if new > cap and hasattr(self, "view_"):
            view = np.zeros((new, 2))
            view[:cap] = self.view_
            born = np.zeros(new, dtype=np.int64)
            born[:cap] = self.born_
            born_m = np.zeros(new)
            born_m[:cap] = self.born_m_
            misses = np.zeros(new, dtype=np.int64)
            misses[:cap] = self.misses_
            self.view_, self.born_, self.born_m_, self.misses_ = view, born, born_m, misses
            self.drives_.grow(new)

    # ------------------------------------------------------------ procedural links
    def record_motion(self, prev: int, winner: int, x: float, y: float, heading: float, time: float) -> None:
        """Accumulate the action of a transition prev -> winner, measured from the frame that
        entered prev (the first frame at prev since the robot came there) to this frame, the first
        at winner (`_rows.drive`, which the compiled frame calls itself: `odometer_after`, then
        `moved` around it)."""
        odometer = self.odometer_after(x, y)
        if _rows.drive(self.drives_.fields()[:5], self.drives_.inc, self.anchor, prev, winner,
                       (x, y, heading, time, odometer)):
            self.drives_.keep_room()
        self.moved(x, y, heading, time, odometer)

    def odometer_after(self, x: float, y: float) -> float:
        """The odometer (m) once the robot is at (x, y): the straight line from the last frame's
        position added (math.hypot: the compiled kernels' hypot may differ in the last bit)."""
        last = self.last_pose_
        return self.odometer_m_ if last is None else self.odometer_m_ + math.hypot(x - last[0], y - last[1])

    def moved(self, x: float, y: float, heading: float, time: float, odometer: float) -> None:
        """This frame's pose is the last one, and the odometer reads `odometer`."""
        self.odometer_m_ = odometer
        self.last_pose_ = (x, y, heading, time)

    def break_motion(self) -> None:
        """Forget the anchor so that the next transition is not taken as a drivable action."""
        self.anchor[:] = 0.0
        self.last_pose_ = None

    def link_action(self, m: int, n: int) -> dict[str, float] | None:
        """Mean action of link m -> n (slots): turn (rad), distance (m), duration (s), speed (m/s),
        dx, dy (m, in the robot frame on entering m), count; None if the robot never went m -> n."""
        stats = self.drives_.get(m, n)
        if stats is None:
            return None
        k = stats[_COUNT]
        dur = stats[_DUR] / k
        dist = stats[_DIST] / k
        return {
            "count": float(k),
            "turn_rad": math.atan2(stats[_SIN], stats[_COS]),
            "distance_m": dist,
            "duration_s": dur,
            "speed_mps": dist / dur if dur > 0 else 0.0,
            "dx_m": stats[_DX] / k,
            "dy_m": stats[_DY] / k,
        }

    def take_links(self, old: int, new: int, skip=()) -> None:
        """Move the driven links and temporal counts of slot `old` to slot `new`
        (`Memory._hand_over`: `new` takes the part of `old`, which is then removed): m -> old
        becomes m -> new and old -> n becomes new -> n, their running sums added to a link `new`
        has already; a link between the two goes, and so do the links to the slots in `skip`.
        Every driven link keeps its temporal count (`Memory.to_networkx` reads them together).
        O(links of old)."""
        self.take_transitions(old, new, skip)
        skip = set(skip) | {old, new}
        d = self.drives_
        for n in d.targets(old):
            stats = d.pop(old, n)
            if n not in skip:
                d.add(new, n, stats)
        for m in d.sources(old):
            stats = d.pop(m, old)
            if m not in skip:
                d.add(m, new, stats)

    def on_remove(self, slot: int) -> None:
        self.view_[slot] = 0.0
        self.born_[slot] = 0
        self.born_m_[slot] = 0.0
        self.misses_[slot] = 0
        d = self.drives_
        for n in d.targets(slot):
            d.pop(slot, n)
        for m in d.sources(slot):
            d.pop(m, slot)

    # ------------------------------------------------------------ forgetting
    def slots_within(self, lo, hi) -> np.ndarray:
        """The live slots whose stored position lies in the rectangle [lo, hi] (metres, inclusive),
        ascending. On the numba32 engine a spatial index: the position bound's boxes (`box_`, kept
        exact by every step) of groups of 64 slots, then of blocks of four, then the rows; else
        one pass over the positions."""
        n, s = self.high_, self.position_scale_m
        if n == 0:
            return np.zeros(0, dtype=np.int64)
        qlo = np.asarray(lo, dtype=float) / s
        qhi = np.asarray(hi, dtype=float) / s
        if self._bound and self._hi_cols.size == 2 and self._hi_cols[0] == self.n_features:
            box, nblk = self.box_, self.state_.shape[0] // 4
            nb = (n + 3) // 4
            ng = (nb + BOX_GROUP - 1) // BOX_GROUP

            def meets(rows):
                return (rows[:, 0] <= qhi[0]) & (rows[:, 2] >= qlo[0]) & (rows[:, 1] <= qhi[1]) & (rows[:, 3] >= qlo[1])

            groups = np.flatnonzero(meets(box[nblk: nblk + ng]))
            blocks = (groups[:, None] * BOX_GROUP + np.arange(BOX_GROUP)).ravel()
            blocks = blocks[blocks < nb]
            blocks = blocks[meets(box[blocks])]
            slots = (blocks[:, None] * 4 + np.arange(4)).ravel()
            slots = slots[slots < n]
            pos = self.hi_[slots]
        else:
            slots = np.arange(n)
            pos = self.state_[:n, self.n_features: self.dim]
        keep = self.alive_[slots] & (pos[:, 0] >= qlo[0]) & (pos[:, 0] <= qhi[0]) & (pos[:, 1] >= qlo[1]) \
            & (pos[:, 1] <= qhi[1])
        return slots[keep]

    def appearance_of(self, features: np.ndarray, slots: np.ndarray) -> np.ndarray:
        """`appearance` of the given live slots only (the same cosine, over their rows)."""
        nf = self.n_features
        w = self.state_[slots, :nf]
        with np.errstate(invalid="ignore", divide="ignore"):
            return (w @ features) / np.sqrt(np.maximum(np.einsum("ij,ij->i", w, w), 1e-12))

    def sq_distances_of(self, xy, slots: np.ndarray) -> np.ndarray:
        """`sq_distances` of the given slots only."""
        s = self.position_scale_m
        dx = self.state_[slots, self.n_features] * s - float(xy[0])
        dy = self.state_[slots, self.n_features + 1] * s - float(xy[1])
        return dx * dx + dy * dy

    def sq_distances(self, xy) -> np.ndarray:
        """Squared distance (m^2) from `xy` (metres) to the stored position of every slot
        [0, high_), free slots included (a new array). Column by column: the same values as
        ((positions - xy) ** 2).sum(1), without its temporaries and its reduction over pairs."""
        n, nf, s = self.high_, self.n_features, self.position_scale_m
        dx = self.state_[:n, nf] * s - float(xy[0])
        dy = self.state_[:n, nf + 1] * s - float(xy[1])
        dx *= dx
        dy *= dy
        dx += dy
        return dx

    def nearest_slot(self, xy, radius_m: float) -> int:
        """The live slot whose stored position is nearest `xy` (metres), -1 when none lies within
        `radius_m`. One vectorised pass over the map."""
        n = self.high_
        if n == 0:
            return -1
        d2 = self.sq_distances(xy)
        d2[~self.alive_[:n]] = np.inf
        j = int(np.argmin(d2))
        return j if d2[j] <= radius_m * radius_m else -1

    def segment_pairs(self) -> np.ndarray:
        """Every pair of slots joined by a GWR edge or a driven link, once (a < b), as P x 2."""
        pairs = {(a, b) for a, row in self.edges_.items() for b in row if a < b}
        pairs |= {(min(m, n), max(m, n)) for m, n in self.links_ if m != n}
        return np.array(sorted(pairs), dtype=np.int64).reshape(-1, 2)

    # ------------------------------------------------------------ replay
    def replay_sequence(self, start: int, depth: int) -> list[int]:
        """Eq. 17-18: u(0) = start, u(i) = argmax_n P[u(i-1), n], at most depth steps."""
        flat, _ = self.replay_sequences([start], depth)
        return flat

    def replay_sequences(self, starts: list[int], depth: int, flat: list[int] | None = None,
                         lengths: list[int] | None = None) -> tuple[list[int], list[int]]:
        """`replay_sequence` from each start, appended end to end to `flat` (new if None), with
        each one's length appended to `lengths`. Returns (flat, lengths)."""
        flat = [] if flat is None else flat
        lengths = [] if lengths is None else lengths
        succ = self.succ_slots_
        for u in starts:
            n0 = len(flat)
            flat.append(u)
            for _ in range(depth):
                u = int(succ[u])
                if u < 0:
                    break
                flat.append(u)
            lengths.append(len(flat) - n0)
        return flat, lengths

    def check_consistency(self) -> None:
        super().check_consistency()
        d = self.drives_
        joined, same = d.consistent(self.alive_[: self.high_])
        assert joined, "procedural link to a dead node"
        assert same, "link index inconsistent"
        assert len(d) == int(d.sdeg.sum()), "link index lists another number of links"

    def get_state(self, copy: bool = True):
        arrays, meta = super().get_state(copy)
        arrays["links"] = self.drives_.table(self.high_).reshape(-1, 2 + len(LINK_FIELDS))
        arrays["motion"] = np.array(
            [self.odometer_m_]
            + (list(self.anchor_) if self.anchor_ is not None else [np.nan] * 5)
            + (list(self.last_pose_) if self.last_pose_ is not None else [np.nan] * 4)
        )
        take = (lambda a: a[: self.high_].copy()) if copy else (lambda a: a[: self.high_])
        arrays["view"] = take(self.view_)
        arrays["born"] = take(self.born_)
        arrays["born_m"] = take(self.born_m_)
        if self.misses_[: self.high_].any():  # maps that never forgot keep the layout they had
            arrays["misses"] = self.misses_[: self.high_].copy()
        meta.update(n_features=self.n_features, position_scale_m=self.position_scale_m)
        return arrays, meta

    def set_state(self, arrays, meta):
        super().set_state(arrays, meta)
        links = arrays["links"]
        self.drives_.load(links[:, 0], links[:, 1], links[:, 2:])
        n = self.high_
        if "view" in arrays:  # maps written before the localizer have no viewing directions
            if arrays["view"].shape != (n, 2) or arrays["born"].shape != (n,):
                raise ValueError("episodic view/born arrays do not match the layer's size")
            self.view_[:n] = arrays["view"]
            self.born_[:n] = arrays["born"]
            if "born_m" in arrays:
                if arrays["born_m"].shape != (n,):
                    raise ValueError("episodic born_m array does not match the layer's size")
                self.born_m_[:n] = arrays["born_m"]
        self.misses_[:n] = 0
        if "misses" in arrays:
            if arrays["misses"].shape != (n,):
                raise ValueError("episodic misses array does not match the layer's size")
            self.misses_[:n] = arrays["misses"]
        motion = arrays["motion"]
        self.odometer_m_ = float(motion[0])
        self.anchor[:] = 0.0
        if not np.isnan(motion[1]):
            self.anchor[:5] = motion[1:6]
            self.anchor[5] = 1.0
        self.last_pose_ = None if np.isnan(motion[6]) else tuple(motion[6:10].tolist())
