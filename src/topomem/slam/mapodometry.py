"""Map odometry: where the robot is while it makes the map from odometry.

`MapOdometry` dead-reckons the map-frame pose from the odometry's increments (the wheels, or the
wheels corrected by scan matching, `scanmatch.scan_odometry`), snaps it to an old place when a run
of frames recognizes old places in the order the map knows them, and corrects it by matching the
scan against laser hits made long ago (the map's own walls, `scanfield.HitGrid`). The snap is what
closes a loop in the pose graph (`loops.LoopCloser`). The particle belief is not used while
mapping: the places around the robot are its own odometry, and aliased views elsewhere would pull
it away.
"""

from __future__ import annotations

import math

import numpy as np

from topomem.slam.geometry import beam_angles, compose, relative_pose
from topomem.slam.scanfield import HitGrid, scan_points
from topomem.slam.scanmatch import scan_odometry


def correction_grid(step_m: float = 0.04, reach_m: float = 0.2, step_rad: float = 0.02,
                    reach_rad: float = 0.08) -> np.ndarray:
    """The small pose corrections (dx, dy, dtheta) a scan is matched over, (N, 3)."""
    xy = np.arange(-reach_m, reach_m + 1e-9, step_m)
    th = np.arange(-reach_rad, reach_rad + 1e-9, step_rad)
    X, Y, T = np.meshgrid(xy, xy, th, indexing="ij")
    return np.column_stack((X.ravel(), Y.ravel(), T.ravel()))


CORRECTIONS = correction_grid()  # the grid `MapOdometry.match_old_hits` scores, made once


def _floats(v, n: int, what: str) -> np.ndarray:
    a = np.array(v, dtype=float).reshape(n)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{what} is not finite")
    return a


class MapOdometry:
    """The mapping pose from odometry, with its scan odometry and its corrections.

    Parameters: `params`, the memory's LocalizerParams; `field`, the laser hits the memory keeps
    (None without a laser field). Learned state: `pose_` (the dead-reckoned map pose), `streak_`
    and `streak_last_` (frames in a row that recognized an old place, and the last: slot, position),
    `since_match_m_`, `pinned_` (id of the place the last snap pinned the pose to), `fix_` (the
    old hits' correction of the odometry, fixed = fix o odometry), `raw_` (the last odometry before
    it), `n_hit_matches_`, `bank_frames_` (per banked scan keyframe, the map pose relative to the
    odometry when it was banked), and the scan odometry `scan_` (None where it is off).
    """

    def __init__(self, params, field: HitGrid | None = None):
        self.params = params
        self.field = field
        self.scan_ = scan_odometry(params)
        self.pose_ = np.zeros(3)
        self.streak_ = 0
        self.streak_last_: tuple[int, np.ndarray] | None = None
        self.since_match_m_ = 0.0
        self.pinned_ = -1
        self.fix_: np.ndarray | None = None
        self.raw_: np.ndarray | None = None
        self.n_hit_matches_ = 0
        self.bank_frames_: dict[int, np.ndarray] = {}
        self.new_banked_: list[int] = []
        self.revisits_seen_ = 0  # the scan odometry's revisit count, and the frame it last grew
        self.revisit_frame_ = -(1 << 30)

    @property
    def scanned(self) -> bool:
        """Whether the odometry is scan-matched (scanned odometry drifts far less)."""
        return self.scan_ is not None and self.scan_.scanned

    def scan_corrected(self, p: np.ndarray, heading: float, scan) -> tuple[np.ndarray, float]:
        """The odometry pose corrected by scan matching (the wheels alone without scans, or with
        `LocalizerParams.scan_odometry` off)."""
        if self.scan_ is None:
            return p, heading
        so = self.scan_
        banked = so.bank_frames.size
        q = so.update((p[0], p[1], float(heading)), scan)
        self.new_banked_ = so.bank_frames[banked:].tolist()
        return q[:2], float(q[2])

    def fixed(self, p: np.ndarray, heading: float) -> tuple[np.ndarray, float]:
        """Mapping: the odometry (scan-corrected) kept as `raw_`, then moved by the old laser hits'
        corrections so far (`match_old_hits`)."""
        self.raw_ = np.array([p[0], p[1], float(heading)])
        if self.fix_ is None:
            return p, heading
        q = compose(self.fix_, (p[0], p[1], float(heading)))
        return q[:2], float(q[2])

    def new_run(self, revisits: bool = True) -> None:
        """A new run's odometry (or a restart of the belief): the old corrections and the map poses
        banked at scan keyframes no longer apply."""
        self.fix_ = None
        self.bank_frames_ = {}
        if self.scan_ is not None:
            self.scan_.reset()
            if revisits:
                self.revisits_seen_ = self.scan_.revisits_

    def moved_places(self) -> None:
        """The places moved (a loop closed): the map poses kept at the banked keyframes are stale."""
        self.bank_frames_ = {}

    def forgot(self, slot: int) -> None:
        """The place at `slot` is gone: a streak on it ends."""
        if self.streak_last_ is not None and self.streak_last_[0] == slot:
            self.streak_, self.streak_last_ = 0, None

    # ------------------------------------------------------------ the mapping pose
    def step(self, ep, f: np.ndarray, odo: np.ndarray, last: np.ndarray | None, start, n_frames: int,
             scan: np.ndarray | None = None) -> tuple[np.ndarray, float, np.ndarray]:
        """One mapping frame: the map-frame pose is the last one moved by the odometry increment
        since `last` (None: the run starts, at `start` or where the odometry says), and snaps to
        an old place of the layer `ep` when `closure_frames` frames in a row recognize old places
        near it (cosine >= closure_cos, within search_m, each the same place as the last, joined
        to it or its temporal successor, spaced as the odometry moved). Returns (the pose, its
        confidence, the odometry as the next frame's `last`: `odo` moved by any correction the old
        laser hits made)."""
        lp = self.params
        inc = None
        if last is None:
            self.pose_ = (odo if isinstance(start, str) else start).copy()
            self.streak_, self.streak_last_ = 0, None
        else:
            inc = relative_pose(last, odo)
            self.pose_ = compose(self.pose_, inc)
            self.since_match_m_ += math.hypot(inc[0], inc[1])
        last = odo
        match, best_cos = self._recognized(ep, f, n_frames)
        if self.scan_ is not None and self.scan_.revisits_ != self.revisits_seen_:
            self.revisits_seen_, self.revisit_frame_ = self.scan_.revisits_, n_frames
            t = self.bank_frames_.get(self.scan_.revisited_) if lp.map_match_rebase else None
            if t is not None:
                # back on a keyframe banked long ago: the robot is where it was then, so the map
                # pose stands to the odometry as it stood then
                self.pose_ = compose(t, self.raw_)
        # the old hits correct where nothing else can: not where the view recognizes an old place
        # (a loop closes there) nor where the scan odometry has lately re-anchored on a banked scan
        recent = n_frames - self.revisit_frame_ < lp.map_match_age
        if lp.map_match_unanchored and self.scan_ is not None and not recent:
            recent = self.scan_.anchored()
        if scan is not None and best_cos < lp.closure_cos and not recent:
            c = self.match_old_hits(scan, n_frames)
            if c is not None:
                # the correction, relative to the pose, applies to the map pose and the odometry alike
                self.pose_ = compose(self.pose_, c)
                last = compose(odo, c)
                self.fix_ = compose(last, relative_pose(self.raw_, (0.0, 0.0, 0.0)))
        if match < 0:
            self.streak_, self.streak_last_ = 0, None
        else:
            self._snap(ep, match, inc)
        if lp.map_match_rebase:
            for frame in self.new_banked_:
                self.bank_frames_[int(frame)] = compose(self.pose_, relative_pose(self.raw_, (0.0, 0.0, 0.0)))
        self.new_banked_ = []
        conf = 1.0 / (1.0 + self.since_match_m_ / 10.0)
        return self.pose_.copy(), conf, last

    def _recognized(self, ep, f: np.ndarray, n_frames: int) -> tuple[int, float]:
        """The old place near the pose that looks most like the frame, if it looks enough like it
        (-1: none), and its cosine."""
        lp = self.params
        if ep is None or not ep.n_nodes or not lp.loop_closure:
            return -1, -np.inf
        cos = ep.appearance(f)
        cos[ep.born_[: ep.high_] > n_frames - lp.young_frames] = -np.inf
        d2 = ep.sq_distances(self.pose_)
        cos[d2 > lp.search_m**2] = -np.inf
        j = int(np.argmax(cos))
        return (j if cos[j] >= lp.closure_cos else -1), float(cos[j])

    def _snap(self, ep, match: int, inc: np.ndarray | None) -> None:
        """A frame that recognized the old place `match`: the streak goes on where the revisit
        follows the places in the order the map knows (the same place, one it is joined to, or its
        temporal successor; aliased views elsewhere seldom do), and the pose snaps to the place
        once the streak is long enough and the jump plausible for the drift since the place was made."""
        lp = self.params
        xy = ep.positions(match)
        consistent = False
        if self.streak_last_ is not None and inc is not None:
            last, last_xy = self.streak_last_
            follows = (match == last or ep.has_edge(last, match) or ep.trans_.get(last, match) is not None
                       or ep.trans_.get(match, last) is not None)
            consistent = follows and abs(math.dist(xy, last_xy) - math.hypot(*inc[:2])) <= lp.closure_spacing_m
        self.streak_ = self.streak_ + 1 if consistent else 1
        self.streak_last_ = (match, xy.copy())
        driven = ep.odometer_m_ - ep.born_m_[match]
        rate = lp.closure_rate_scan if self.scanned else lp.closure_rate
        plausible = math.dist(xy, self.pose_[:2]) <= lp.closure_base_m + rate * driven
        if self.streak_ < lp.closure_frames:
            return
        if not plausible:
            self.streak_, self.streak_last_ = 0, None
            return
        # a place the pose was pinned to on this passage already leaves it to the odometry
        if int(ep.ids_[match]) == self.pinned_ and self.since_match_m_ < lp.repin_m:
            return
        # wheel headings drift too: take the place's viewing direction where it has a clear one
        # (a scan-matched heading is better than any place's view, a running mean of directions)
        v = ep.view_[match]
        h = self.pose_[2]
        if not self.scanned and v @ v > 0.5:
            h = math.atan2(v[1], v[0])
        self.pose_ = np.array([xy[0], xy[1], h])
        self.since_match_m_ = 0.0
        self.pinned_ = int(ep.ids_[match])

    def match_old_hits(self, scan: np.ndarray, n_frames: int) -> np.ndarray | None:
        """Where the scan sees ground that frames long ago hit (hits more than `map_match_age`
        frames old), the correction of the pose (a motion in the robot's frame) that matches the
        scan against them: the mean of a posterior over a grid of small corrections, the scan's
        fit to the old hits (weight `map_match_weight`) times a Gaussian prior around no
        correction, so a direction the walls leave free (along a corridor) stays where the
        odometry put it. None where there is nothing to match."""
        lp, g = self.params, self.field
        before = n_frames - lp.map_match_age
        if g is None or not lp.map_match or before <= 0 or not g.ready:
            return None
        pts = scan_points(scan, beam_angles(scan.size, lp.laser_fov_deg), lp.laser_max_range_m, lp.map_match_beams)
        if pts is None or pts.shape[0] < lp.map_match_beams // 2:
            return None
        grid, base = CORRECTIONS, self.pose_
        # ground driven the same way is the scan odometry's revisits'; the walls of a corridor
        # driven back are seen from the other side of the robot
        sectors = g.facing_away(float(base[2]), lp.map_match_turn_rad) if lp.map_match_turn_rad > 0 else None
        poses = np.column_stack((base[0] + grid[:, 0], base[1] + grid[:, 1], base[2] + grid[:, 2]))
        ll, _ = g.fit(poses, pts, lp.field_sigma_m, lp.map_match_rand, before, sectors)
        best = int(np.argmax(ll))
        if g.distance_share(poses[best], pts, 2.0 * lp.field_sigma_m, before, sectors) < lp.map_match_overlap:
            return None  # (new ground is no evidence)
        logp = (lp.map_match_weight * ll - 0.5 * (grid[:, 0] ** 2 + grid[:, 1] ** 2) / lp.map_match_prior_m**2
                - 0.5 * grid[:, 2] ** 2 / lp.map_match_prior_rad**2)
        w = np.exp(logp - logp.max())
        d = (w / w.sum()) @ grid
        # one frame moves the pose a little at most: drift is slow, a wrong match must not throw it
        d[:2] *= min(1.0, lp.map_match_step_m / max(math.hypot(d[0], d[1]), 1e-12))
        d[2] = max(-lp.map_match_step_rad, min(lp.map_match_step_rad, d[2]))
        self.n_hit_matches_ += 1
        c, s_ = math.cos(base[2]), math.sin(base[2])
        return np.array([c * d[0] + s_ * d[1], -s_ * d[0] + c * d[1], d[2]])

    # ------------------------------------------------------------ state
    def get_state(self) -> tuple[dict[str, np.ndarray], dict]:
        """(arrays, meta) in the map file's layout: meta "mapping" (and "scan", "hit_matches"
        where there is something to keep)."""
        mp = {"pose": self.pose_.tolist(), "streak": self.streak_,
              "streak_last": None if self.streak_last_ is None else [self.streak_last_[0], self.streak_last_[1].tolist()],
              "since_match_m": self.since_match_m_, "pinned": self.pinned_,
              "odometry_fix": None if self.fix_ is None else self.fix_.tolist()}
        if self.bank_frames_:  # absent from maps learned without scan odometry
            mp["bank_frames"] = [[k, *map(float, v)] for k, v in sorted(self.bank_frames_.items())]
        meta = {"mapping": mp}
        if self.scan_ is not None and self.scan_.pose_ is not None:
            meta["scan"] = self.scan_.get_state()  # the scan odometry's keyframe: a run continues exactly
        if self.n_hit_matches_:  # absent from maps that never matched old laser hits
            meta["hit_matches"] = self.n_hit_matches_
        return {}, meta

    def set_state(self, arrays: dict[str, np.ndarray], meta: dict) -> None:
        """What `get_state` gave (maps from before a field was kept start it afresh). ValueError
        for a value that cannot be this part's."""
        mp = meta["mapping"]
        self.pose_ = _floats(mp["pose"], 3, "the mapping pose")
        self.streak_ = int(mp["streak"])
        sl = mp["streak_last"]
        self.streak_last_ = None if sl is None else (int(sl[0]), _floats(sl[1], 2, "the streak's place"))
        self.since_match_m_ = float(mp["since_match_m"])
        self.pinned_ = int(mp.get("pinned", -1))
        fix = mp.get("odometry_fix")
        self.fix_ = None if fix is None else _floats(fix, 3, "the odometry correction")
        self.bank_frames_ = {int(r[0]): _floats(r[1:], 3, "mapping bank_frames") for r in mp.get("bank_frames", [])}
        self.n_hit_matches_ = int(meta.get("hit_matches", 0))
        if "scan" in meta and self.scan_ is not None:
            if not isinstance(meta["scan"], dict):
                raise ValueError("the scan odometry state is not a mapping")
            self.scan_.set_state(meta["scan"])
            self.revisits_seen_ = self.scan_.revisits_
