"""Loop closure: the places as a pose graph of driven links, optimized incrementally (GTSAM iSAM2).

Every place learned from odometry becomes a Pose2 variable (its stored position, and the heading
the robot had when it made it). Every link the robot drives for the first time becomes a between
factor: the odometry's motion from the last frame at one place to the first frame at the next, the
thing odometry measures well. A link that contradicts the stored positions by more than
`closure_m` is a loop closure: the images brought the robot back to a known place that the
odometry had drifted away from. Then iSAM2 re-solves the graph and the places since the last
confident match move by what the solution says (as deltas, so that what Eq. 9 learned of each
place on top of the graph is kept).

The iSAM2 object is not saved in the map file: the factors are (`factors_`, in the order they were
added), the variables' initial values (`initial_`, in the order they were added) and the history
of the iSAM2 updates (`batches_`: per `update` call, how many factors and variables had been handed
over after it, how many iterations it ran, and whether the estimate was read after it). A loaded
(copied, unpickled) graph replays exactly those updates in that order, so its iSAM2 holds the same
linearization, ordering and solution as the graph that was saved, and continues bit for bit as it
would have. The history has a row per update that had something new (a link or a place), so it is
bounded by the factors; a rebuild in one batch (forgetting, a refused update) starts it afresh with
one row. Map files without a history (written before it was kept) rebuild in one batch.
"""

from __future__ import annotations

import math

import numpy as np

from topomem.slam.geometry import compose

FACTOR_FIELDS = ("a", "b", "dx", "dy", "dtheta", "distance")
BATCH_FIELDS = ("factors", "values", "iterations", "estimated")  # a row of the update history


class PlaceGraph:
    """A pose graph over place ids. `add_place`, `add_link`, then `closures()` tells what moved.

    factors_ : (F, 6) rows of FACTOR_FIELDS (a = -1: the prior of place b; a = -2: a weak prior)
    initial_ : place id -> (x, y, heading) at insertion
    solved_ : place id -> (x, y, heading) of the last solution read (what deltas are taken against)
    batches_ : the iSAM2 update history, rows of BATCH_FIELDS: after the update, factors_[:factors]
        and the first `values` variables of initial_ had been handed to iSAM2; it ran `iterations`
        update calls; `estimated`: its estimate was read afterwards (that computes iSAM2's delta)
    """

    def __init__(self, params):
        self.params = params
        self.factors_: list[tuple[float, ...]] = []
        self.initial_: dict[int, tuple[float, float, float]] = {}
        self.solved_: dict[int, np.ndarray] = {}
        self.pairs_: set[tuple[int, int]] = set()  # (a, b) that already have a factor
        self.rejected_ = 0  # updates iSAM2 could not solve (their factors were dropped)
        self.batches_: list[list[int]] = []
        self._isam = None
        self._pending = None  # (graph, values) not yet handed to iSAM2

    # ------------------------------------------------------------ building
    def _gtsam(self):
        import gtsam

        if self._isam is None:
            ip = gtsam.ISAM2Params()
            ip.setRelinearizeThreshold(0.01)  # a closure is a large correction: relinearize at once
            ip.relinearizeSkip = 1
            self._isam = gtsam.ISAM2(ip)
        if self._pending is None:
            self._pending = (gtsam.NonlinearFactorGraph(), gtsam.Values())
        return gtsam

    def __contains__(self, place: int) -> bool:
        return place in self.initial_

    def heading(self, place: int) -> float:
        """The place variable's heading in the last solution read (its initial one before any)."""
        return float(self.solved_[place][2])

    def add_place(self, place: int, pose) -> None:
        """A new variable at `pose`; the first place of the graph is held by a prior."""
        gtsam = self._gtsam()
        graph, values = self._pending
        x, y, h = (float(v) for v in pose)
        values.insert(place, gtsam.Pose2(x, y, h))
        self.initial_[place] = (x, y, h)
        self.solved_[place] = np.array([x, y, h])
        if len(self.initial_) == 1:
            graph.add(gtsam.PriorFactorPose2(place, gtsam.Pose2(x, y, h), self._noise(0.0, prior=True)))
            self.factors_.append((-1.0, float(place), x, y, h, 0.0))

    def _noise(self, distance: float, prior: bool = False):
        import gtsam

        pr = self.params
        if prior:
            return gtsam.noiseModel.Diagonal.Sigmas(np.array([1e-3, 1e-3, 1e-3]))
        s_xy = pr.link_sigma_m + pr.link_sigma_per_m * distance
        s_th = pr.link_sigma_rad + pr.link_sigma_rad_per_m * distance
        return gtsam.noiseModel.Diagonal.Sigmas(np.array([s_xy, s_xy, s_th]))

    def add_link(self, a: int, b: int, rel, distance: float) -> None:
        """The robot drove from place a to place b by `rel` (dx, dy, dtheta in a's frame)."""
        gtsam = self._gtsam()
        graph, _ = self._pending
        dx, dy, dth = (float(v) for v in rel)
        graph.add(gtsam.BetweenFactorPose2(a, b, gtsam.Pose2(dx, dy, dth), self._noise(distance)))
        self.factors_.append((float(a), float(b), dx, dy, dth, float(distance)))
        self.pairs_.add((a, b))

    @staticmethod
    def residual(pose_a, xy_b, rel) -> float:
        """How far place b lies from where place a and the driven motion put it (metres)."""
        p = compose(pose_a, rel)
        return math.hypot(p[0] - xy_b[0], p[1] - xy_b[1])

    # ------------------------------------------------------------ solving
    def update(self, solve: bool) -> dict[int, np.ndarray]:
        """Hand the pending variables and factors to iSAM2. With `solve` (a loop closed), read
        the new solution and return place id -> (dx, dy, dtheta) moved since the last solution
        read."""
        if self._pending is None:
            return {}
        n_new = self._pending[0].size()
        try:
            self._flush(self.params.closure_iterations if solve else 1)
        except RuntimeError:
            # iSAM2 can refuse an update as ill-conditioned after a long incremental history:
            # rebuild it from every factor in one batch; if even that fails, drop the new ones
            try:
                self.set_state(self._one_batch(self.get_state()))
            except RuntimeError:
                self.rejected_ += 1
                state = self._one_batch(self.get_state())
                state["factors"] = state["factors"][: len(self.factors_) - n_new]
                self.set_state(state)
                return {}
        if not solve:
            return {}
        import gtsam

        est = self._isam.calculateEstimate()
        self.batches_[-1][3] = 1
        keys = np.array(gtsam.KeyVector(est.keys()), dtype=np.int64)
        poses = gtsam.utilities.extractPose2(est)
        moved = {}
        for k, p in zip(keys.tolist(), poses):
            old = self.solved_.get(k)
            if old is not None:
                d = p - old
                d[2] = math.remainder(d[2], 2.0 * math.pi)
                if d @ d > 1e-8:
                    moved[k] = d
            self.solved_[k] = p.copy()
        return moved

    def _flush(self, iterations: int) -> None:
        graph, values = self._pending
        self._pending = None
        self._isam.update(graph, values)
        for _ in range(iterations - 1):
            self._isam.update()
        self.batches_.append([len(self.factors_), len(self.initial_), int(iterations), 0])

    @staticmethod
    def _one_batch(state: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The state without its update history: set_state rebuilds it in one batch."""
        return {k: v for k, v in state.items() if k != "batches"}

    # ------------------------------------------------------------ forgetting
    def forget(self, places) -> None:
        """Drop the variables of removed places and every factor that names one; each remaining
        place that loses a factor is held instead by a weak prior (row a = -2: a link's base
        noise) at its last solution, so that no part of the graph is left without an anchor.
        Rebuilds the graph in one batch."""
        gone = {int(i) for i in places} & set(self.initial_)
        if not gone:
            return
        keep, lost = [], set()
        for row in self.factors_:
            a, b = int(row[0]), int(row[1])
            if b in gone or (a >= 0 and a in gone):
                if a >= 0:
                    lost |= {a, b}
                continue
            keep.append(row)
        for i in sorted(lost - gone):
            x, y, h = self.solved_[i]
            keep.append((-2.0, float(i), float(x), float(y), float(h), 0.0))
        ids = sorted(set(self.initial_) - gone)
        self.set_state({
            "factors": np.array(keep, dtype=np.float64).reshape(-1, len(FACTOR_FIELDS)),
            "initial": np.array([[i, *self.initial_[i]] for i in ids], dtype=np.float64).reshape(-1, 4),
            "solved": np.array([[i, *self.solved_[i]] for i in ids], dtype=np.float64).reshape(-1, 4),
        })

    # ------------------------------------------------------------ persistence
    def __getstate__(self) -> dict:
        """Copying and pickling take the factors and solutions; the iSAM2 object (which neither
        copies nor pickles) is rebuilt from them in one batch, as loading a map file does."""
        state = {k: v for k, v in self.__dict__.items() if k not in ("_isam", "_pending")}
        state["_arrays"] = self.get_state()
        return state

    def __setstate__(self, state: dict) -> None:
        state = dict(state)
        arrays = state.pop("_arrays")
        self.__dict__.update(state)
        self.set_state(arrays)

    def get_state(self) -> dict[str, np.ndarray]:
        """The factors and the variables in the order they were added, their last solution read,
        and the update history (`batches`, int64 rows of BATCH_FIELDS)."""
        ids = list(self.initial_)
        return {
            "factors": np.array(self.factors_, dtype=np.float64).reshape(-1, len(FACTOR_FIELDS)),
            "initial": np.array([[i, *self.initial_[i]] for i in ids], dtype=np.float64).reshape(-1, 4),
            "solved": np.array([[i, *self.solved_[i]] for i in ids], dtype=np.float64).reshape(-1, 4),
            "batches": np.array(self.batches_, dtype=np.int64).reshape(-1, len(BATCH_FIELDS)),
        }

    def set_state(self, arrays: dict[str, np.ndarray]) -> None:
        """Rebuild the graph from saved factors and initial values: by replaying the update history
        `batches` where there is one (the same iSAM2 state as the graph saved), else in one batch.
        Raises ValueError on arrays that do not fit together (a map file is untrusted input)."""
        self.factors_, self.initial_, self.solved_, self.pairs_ = [], {}, {}, set()
        self.batches_ = []
        self._isam, self._pending = None, None
        init, solved, factors = arrays["initial"], arrays["solved"], arrays["factors"]
        if init.ndim != 2 or init.shape[1] != 4 or solved.shape != (len(init), 4) or factors.ndim != 2 \
                or factors.shape[1] != len(FACTOR_FIELDS):
            raise ValueError("pose graph arrays have the wrong shape")
        batches = arrays.get("batches")
        if batches is not None and len(batches):
            self._replay(init, solved, factors, batches)
            return
        if not len(init):
            return
        gtsam = self._gtsam()
        graph, values = self._pending
        used = {int(b) for b in factors[:, 1]} | {int(a) for a in factors[:, 0] if a >= 0}
        for i, x, y, h in init.tolist():
            if int(i) in used:  # a variable no factor names would leave the system indeterminate
                values.insert(int(i), gtsam.Pose2(x, y, h))
                self.initial_[int(i)] = (x, y, h)
        for row in factors.tolist():
            self._add_row(graph, row)
        self._flush(1)
        self.solved_ = {int(i): np.array([x, y, h]) for i, x, y, h in solved.tolist() if int(i) in self.initial_}

    def _hand_over(self, places: list, rows: list) -> None:
        """Variables (id, x, y, heading) and factor rows into the pending batch."""
        import gtsam

        self._gtsam()
        graph, values = self._pending
        for i, x, y, h in places:
            values.insert(int(i), gtsam.Pose2(x, y, h))
            self.initial_[int(i)] = (x, y, h)
        for row in rows:
            self._add_row(graph, row)

    def _add_row(self, graph, row) -> None:
        """One saved factor row into `graph` (and factors_, pairs_)."""
        import gtsam

        a, b, dx, dy, dth, dist = row
        if a < 0:  # -1: the first place's prior; -2: a weak prior left by forgetting
            if int(b) not in self.initial_:
                raise ValueError(f"pose graph prior names an unknown place {int(b)}")
            graph.add(gtsam.PriorFactorPose2(int(b), gtsam.Pose2(dx, dy, dth), self._noise(0.0, prior=a > -1.5)))
        else:
            if int(a) not in self.initial_ or int(b) not in self.initial_:
                raise ValueError(f"pose graph factor {int(a)}->{int(b)} names an unknown place")
            graph.add(gtsam.BetweenFactorPose2(int(a), int(b), gtsam.Pose2(dx, dy, dth), self._noise(dist)))
            self.pairs_.add((int(a), int(b)))
        self.factors_.append(tuple(row))

    def _replay(self, init: np.ndarray, solved: np.ndarray, factors: np.ndarray, batches: np.ndarray) -> None:
        """Hand iSAM2 the factors and variables in the batches they were handed over in, with the
        same iterations and estimate reads; what came after the last batch stays pending."""
        if batches.dtype != np.int64 or batches.ndim != 2 or batches.shape[1] != len(BATCH_FIELDS):
            raise ValueError("pose graph update history has the wrong shape or type")
        nf, nv, it, est = batches.T
        most = max(1000, int(self.params.closure_iterations))
        grew = np.diff(np.concatenate(([0], nf + nv)))
        if np.any(np.diff(nf) < 0) or np.any(np.diff(nv) < 0) or np.any(grew <= 0) or nf[-1] > len(factors) \
                or nv[-1] > len(init) or np.any(it < 1) or np.any(it > most) or np.any((est != 0) & (est != 1)):
            raise ValueError("pose graph update history is malformed: its counts must grow with every update "
                             f"and stay within the factors and places, 1 <= iterations <= {most}, estimated 0 or 1")
        if len(np.unique(init[:, 0])) != len(init) or np.any(init[:, 0] < 0) or np.any(init[:, 0] != np.round(init[:, 0])):
            raise ValueError("pose graph places are not distinct non-negative ids")
        rows, places = factors.tolist(), init.tolist()
        f0 = v0 = 0
        for f1, v1, n_it, read in batches.tolist():
            self._hand_over(places[v0:v1], rows[f0:f1])
            f0, v0 = f1, v1
            self._flush(int(n_it))
            if read:
                self._isam.calculateEstimate()
                self.batches_[-1][3] = 1
        if f0 < len(rows) or v0 < len(places):  # added after the last update: pending, as when saved
            self._hand_over(places[v0:], rows[f0:])
        self.solved_ = {int(i): np.array([x, y, h]) for i, x, y, h in solved.tolist()}
