"""Where the robot is on the learned map: a belief from odometry increments and what it sees.

The belief is a set of weighted pose hypotheses (particles) in the map frame. Each frame:

1. `predict` moves every hypothesis by the odometry *increment* since the last frame (in the robot
   frame), with noise that grows with the motion. The absolute odometry is never used, so a run
   whose odometry lives in a frame unrelated to the map is handled like any other.
2. `correct` weighs the hypotheses by what the camera sees, through the memory: the memory hands
   over the few places whose stored features look most like the frame (their position, heading and
   appearance score), and a hypothesis is as likely as the appearance of the places around it.
   Aliased places (corridors look alike) simply leave several clusters alive; the odometry between
   frames moves them apart until the sequence decides.
   With a scan and a map that kept the laser's hits (`topomem.slam.scanfield.HitGrid`), each
   hypothesis is also weighed by how near the map's hits it puts the scan's returns (a likelihood
   field): the camera may be fooled by an aliased corridor, the walls seldom are.
3. A share of the hypotheses is re-drawn at the best-looking places when the evidence says the
   belief has lost the robot (the short-term mean likelihood falls below the long-term one, as in
   augmented MCL), plus a small constant share: this is what relocalizes a kidnapped robot. With
   a scan, the re-drawn poses are weighed by the laser's fit (headings tried at each place).

`estimate` returns the pose of the strongest cluster and its confidence: the share of belief within
`cluster_m` of it. The estimate is `localized` only when that share is high, the belief has
seen enough frames since its start, and (with a scan) the scan fits the map's hits there; a belief
whose scan stops fitting is lost again. Without a scan (the camera alone) it must also look
distinctive: the places around the estimate must look more like the images than the best place
elsewhere (an aliased view, or a blind camera, says nothing of where the robot is), and those
tests must have held for `hold_frames` frames in a row at an estimate that moved as the odometry did.

The filter's state is a few explicit arrays (`particles_`, `weights_`, the two likelihood averages
and its RNG), saved with the map. Nothing here reads ground truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from topomem.slam.camcheck import CameraCheck
from topomem.slam.geometry import compose, compose_increment, wrap_angle


@dataclass(frozen=True)
class Candidates:
    """The places the memory offers for one frame: what the robot might be looking at."""

    xy: np.ndarray  # (K, 2) stored positions, metres, map frame
    heading: np.ndarray  # (K, 2) mean viewing direction as a vector (cos, sin), length <= 1
    score: np.ndarray  # (K,) appearance likelihood in (0, 1]: 1 is a perfect match

    @cached_property
    def strength(self) -> np.ndarray:
        """(K,) the length of each viewing-direction vector (how one-way the place was seen)."""
        return np.linalg.norm(self.heading, axis=1)


def _sq_dist(pts: np.ndarray, xy) -> np.ndarray:
    """Squared distance of each row's (x, y) (the first two columns) from xy, column by column:
    the values of ((pts[:, :2] - xy) ** 2).sum(1) without its temporaries."""
    dx = pts[:, 0] - xy[0]
    dy = pts[:, 1] - xy[1]
    dx *= dx
    dy *= dy
    dx += dy
    return dx


def _cell_index(key: np.ndarray) -> np.ndarray:
    """np.unique(key, return_inverse=True)[1], the index of each key among the sorted distinct
    keys, in a few operations (np.unique's own overhead is most of its cost on a belief)."""
    order = np.argsort(key, kind="stable")
    ranked = key[order]
    step = np.empty(key.size, dtype=np.int64)
    step[0] = 0
    np.not_equal(ranked[1:], ranked[:-1], out=step[1:], casting="unsafe")
    inv = np.empty(key.size, dtype=np.int64)
    inv[order] = np.cumsum(step)
    return inv


def _heaviest_cell(cell: np.ndarray, inv: np.ndarray, w: np.ndarray, among: np.ndarray | None = None) -> np.ndarray:
    """A cluster: the hypotheses in the heaviest cell of belief, and in its 8 neighbours, of those
    `among` (None: all)."""
    if among is None:
        hit = inv == int(np.argmax(np.bincount(inv, weights=w)))
    else:
        hit = among & (inv == int(np.argmax(np.bincount(inv[among], weights=w[among]))))
    idx = np.flatnonzero(hit)
    bx, by = cell[int(idx[0]) if idx.size else int(np.flatnonzero(among)[0])]
    near = (np.abs(cell[:, 0] - bx) <= 1) & (np.abs(cell[:, 1] - by) <= 1)
    return near if among is None else near & among


def _rival(cell: np.ndarray, inv: np.ndarray, w: np.ndarray, out: np.ndarray) -> float:
    """The belief of the strongest cluster among the hypotheses `out` of the estimate's, found
    as the estimate's own cluster is."""
    return float(w[_heaviest_cell(cell, inv, w, out)].sum()) if out.any() else 0.0


def laser_fit(laser, pose, share: float) -> float:
    """The laser's fit at `pose` (x, y, heading): the RMS distance from the map's hits of the
    best `share` of the scan end points seen from there; laser = (scan end points in the robot
    frame, the map's HitGrid), or None (nan: no scan)."""
    if laser is None:
        return math.nan
    scan, field = laser
    c, s_ = math.cos(pose[2]), math.sin(pose[2])
    d = field.distance(np.column_stack((pose[0] + c * scan[:, 0] - s_ * scan[:, 1],
                                        pose[1] + s_ * scan[:, 0] + c * scan[:, 1])))
    # the best share of the beams: a door shut since, or a person, is not the map
    k = max(1, int(round(share * d.size)))
    return math.sqrt(float(np.mean(np.partition(d, k - 1)[:k] ** 2)))


class Localizer:
    """A particle belief over the robot's pose in the map frame.

    Parameters are stored as given (see `topomem.params.LocalizerParams`); learned state carries a
    trailing underscore:

    particles_ : (P, 3) float64, x m, y m, heading rad
    weights_ : (P,) float64, normalized
    w_slow_, w_fast_ : long- and short-term mean likelihood (augmented MCL)
    frames_ : corrections applied since the one at the belief's (re)start (each after enough motion)
    moved_ : distance (m) and turn (rad) driven since the last correction
    track_, track_fit_, jump_, jump_frames_, jump_contra_ : the `track` guard (`_guard`)
    camera_ : the camera-only tests (`topomem.slam.camcheck.CameraCheck`)
    """

    def __init__(self, params, seed: int = 0):
        self.params = params
        self.rng_ = np.random.Generator(np.random.PCG64([int(seed), 0x10CA1]))
        p = params.n_particles
        self.particles_ = np.zeros((p, 3))
        self.weights_ = np.full(p, 1.0 / p)
        self.w_slow_ = 0.0
        self.w_fast_ = 0.0
        self.frames_ = 0
        self.moved_ = np.zeros(2)  # distance, turn since the last correction
        self.lost_ = True  # no start pose yet
        self.pose_ = np.zeros(3)  # the last estimate
        self.support_ = 1.0  # running appearance support of the estimate
        self.cand_: Candidates | None = None  # the last frame's candidates (not saved: one frame)
        self.laser_ = None  # the last frame's scan end points and the map's field (not saved: one frame)
        self.fit_est_ = math.nan  # the laser's fit at the last estimate: RMS distance of its best end points to the hits (nan: no scan)
        self.fit_run_ = math.nan  # its running mean (nan: no scan yet)
        # `track`: the last plausible estimate moved by the odometry, the laser's fit there (running
        # mean of the RMS distance, nan: none yet), and a jump away from it being tried (pose,
        # localized frames it has held, of which the track was contradicted on how many)
        self.track_: np.ndarray | None = None
        self.track_fit_ = math.nan
        self.jump_: np.ndarray | None = None
        self.jump_frames_ = 0
        self.jump_contra_ = 0
        self.camera_ = CameraCheck(params)  # camera only: is the view distinctive, has it held
        self.held_off_ = False  # the last answer was the track, the belief being elsewhere (one frame: not saved)

    # ------------------------------------------------------------ starting
    def start_at(self, pose) -> None:
        """A known start: every hypothesis at `pose` (x, y, heading), with a little spread."""
        pr = self.params
        n = pr.n_particles
        self.particles_[:, 0] = pose[0] + pr.start_sigma_m * self.rng_.standard_normal(n)
        self.particles_[:, 1] = pose[1] + pr.start_sigma_m * self.rng_.standard_normal(n)
        self.particles_[:, 2] = wrap_angle(pose[2] + pr.start_sigma_rad * self.rng_.standard_normal(n))
        self.weights_.fill(1.0 / n)
        self.w_slow_ = self.w_fast_ = 0.0
        self.frames_ = self.params.settle_frames  # a known start counts as settled
        self.fit_run_ = math.nan
        self.moved_ = np.full(2, np.inf)  # the first frame is evidence
        self.support_ = 1.0
        self.lost_ = False
        self.pose_ = np.asarray(pose, dtype=np.float64).copy()
        self._clear_track()
        # a known start is a plausible estimate: the track guard holds it against a jump from the
        # first frame (not only after a first lock held for track_first_frames)
        self.track_ = self.pose_.copy()

    def start_unknown(self, places_xy: np.ndarray) -> None:
        """A kidnapped start: hypotheses spread over the whole map (around random places, any
        heading). With no place at all the belief stays lost until there is one."""
        pr = self.params
        n = pr.n_particles
        self.weights_.fill(1.0 / n)
        self.w_slow_ = self.w_fast_ = 0.0
        self.frames_ = 0
        self.moved_ = np.full(2, np.inf)
        self.fit_run_ = math.nan
        self.lost_ = True
        self.support_ = 0.0
        self._clear_track()
        if len(places_xy) == 0:
            self.particles_[:] = 0.0
            return
        pick = self.rng_.integers(0, len(places_xy), n)
        self.particles_[:, :2] = places_xy[pick] + pr.inject_sigma_m * self.rng_.standard_normal((n, 2))
        self.particles_[:, 2] = self.rng_.uniform(-math.pi, math.pi, n)

    def _clear_track(self) -> None:
        self.track_, self.track_fit_ = None, math.nan
        self.jump_, self.jump_frames_, self.jump_contra_ = None, 0, 0
        self.camera_.reset()

    # ------------------------------------------------------------ the filter
    def predict(self, delta, scanned: bool = False) -> None:
        """Move every hypothesis by the odometry increment (dx, dy in the robot frame, dtheta);
        `scanned`: the increment is scan-matched, and its noise `scan_motion_scale` times the wheels'."""
        pr = self.params
        dx, dy, dth = float(delta[0]), float(delta[1]), float(delta[2])
        n = pr.n_particles
        dist = math.hypot(dx, dy)
        k = pr.scan_motion_scale if scanned else 1.0
        s_t = k * pr.trans_noise * dist + pr.trans_floor_m
        s_r = k * (pr.rot_noise * abs(dth) + pr.rot_per_m * dist) + pr.rot_floor_rad
        noise = self.rng_.standard_normal((n, 3))
        compose_increment(self.particles_, dx + s_t * noise[:, 0], dy + s_t * noise[:, 1], dth + s_r * noise[:, 2])
        self.moved_ += (dist, abs(dth))
        if self.track_ is not None:
            self.track_ = compose(self.track_, (dx, dy, dth))
        if self.jump_ is not None:
            self.jump_ = compose(self.jump_, (dx, dy, dth))
        self.camera_.moved((dx, dy, dth))

    def correct(self, cand: Candidates | None, scan: np.ndarray | None = None, field=None) -> None:
        """Weigh the hypotheses by the appearance of the places near them and, with `scan` (the
        frame's laser returns, (B, 2) in the robot frame) and `field` (the map's `HitGrid`), by how
        near the map's obstacles each hypothesis puts those returns; resample, inject."""
        pr = self.params
        self.cand_ = cand
        self.laser_ = (scan, field) if scan is not None and field is not None and pr.field_weight > 0 else None
        if cand is None or len(cand.score) == 0:
            return
        # A robot that has not moved sees the same view again: evidence already applied, not new
        # evidence (AMCL's update_min_d / update_min_a). Applying it every frame would let a
        # stationary robot converge on whichever aliased place looks best.
        if self.moved_[0] < pr.update_min_m and self.moved_[1] < pr.update_min_rad:
            return
        if np.isfinite(self.moved_[0]):  # not the first frame since the start
            self.frames_ += 1
        self.moved_[:] = 0.0
        pts = self.particles_
        dx = pts[:, 0, None] - cand.xy[None, :, 0]  # (P, K), column by column: as the sum of
        dy = pts[:, 1, None] - cand.xy[None, :, 1]  # the squares over the last axis, less work
        d2 = dx * dx + dy * dy
        u = np.stack((np.cos(pts[:, 2]), np.sin(pts[:, 2])), 1)
        hv = cand.heading
        # a place seen facing one way says little about a robot facing the other way
        facing = u @ hv.T - cand.strength[None, :]  # <= 0
        k = np.exp(-d2 * (0.5 / pr.place_sigma_m**2) + pr.heading_kappa * facing) * cand.score[None, :]
        like = pr.floor + k.max(axis=1)
        if scan is not None and field is not None and pr.field_weight > 0:
            like *= self._laser_likelihood(scan, field)
        mean_like = float(self.weights_ @ like)
        if self.w_slow_ == 0.0:
            self.w_slow_ = self.w_fast_ = mean_like
        else:
            self.w_slow_ += pr.alpha_slow * (mean_like - self.w_slow_)
            self.w_fast_ += pr.alpha_fast * (mean_like - self.w_fast_)
        w = self.weights_ * like
        w /= w.sum()
        self.weights_ = w
        ess = 1.0 / float(w @ w)
        if ess < pr.resample_ess * pr.n_particles:
            self._resample()
        share = pr.inject_floor + max(0.0, 1.0 - self.w_fast_ / self.w_slow_) if self.w_slow_ > 0 else 1.0
        if self.lost_ and self.frames_ <= 1:
            share = max(share, pr.inject_lost)
        m = int(round(min(share, pr.inject_max) * pr.n_particles))
        if m:
            if scan is not None and field is not None and pr.field_weight > 0:
                self._inject_by_laser(cand, m, scan, field)
            else:
                self._inject(cand, m)
        if scan is None and pr.camera_checks and pr.track_keep > 0 and self.held_off_ and self.track_ is not None:
            self._keep_track(int(round(pr.track_keep * pr.n_particles)))

    def _laser_likelihood(self, scan: np.ndarray, field, poses: np.ndarray | None = None) -> np.ndarray:
        """exp(field_weight * the mean over the beams of log p(beam)), p the likelihood field's
        (HitGrid.fit): the beams of one scan are far from independent, so their mean, not their
        sum, times a weight of a few beams. Over the particles, or over `poses`."""
        pr = self.params
        ll, _ = field.fit(self.particles_ if poses is None else poses, scan, pr.field_sigma_m, pr.field_rand)
        return np.exp(pr.field_weight * ll)

    def _resample(self) -> None:
        """Systematic resampling: one uniform draw, P evenly spaced pointers."""
        n = self.params.n_particles
        c = np.cumsum(self.weights_)
        c[-1] = 1.0
        idx = np.searchsorted(c, (self.rng_.random() + np.arange(n)) / n)
        self.particles_ = self.particles_[idx]
        self.weights_ = np.full(n, 1.0 / n)

    def _inject(self, cand: Candidates, m: int) -> None:
        """Replace the m weakest hypotheses by poses drawn at the best-looking places."""
        pr = self.params
        p = cand.score / cand.score.sum()
        pick = self.rng_.choice(len(cand.score), size=m, p=p)
        slots = np.argpartition(self.weights_, m - 1)[:m] if m < pr.n_particles else np.arange(m)
        hv = cand.heading[pick]
        strength = np.linalg.norm(hv, axis=1)
        known = strength > 0.5
        heading = np.where(known, np.arctan2(hv[:, 1], hv[:, 0]) + pr.inject_sigma_rad * self.rng_.standard_normal(m),
                           self.rng_.uniform(-math.pi, math.pi, m))
        self.particles_[slots, :2] = cand.xy[pick] + pr.inject_sigma_m * self.rng_.standard_normal((m, 2))
        self.particles_[slots, 2] = wrap_angle(heading)
        # an injected hypothesis starts below the mean weight, far below it while the belief
        # tracks the robot: only a sequence of frames can make it win
        iw = pr.inject_weight if self.lost_ else pr.inject_weight_tracking
        self.weights_[slots] = iw / pr.n_particles
        self.weights_ /= self.weights_.sum()

    def _keep_track(self, m: int) -> None:
        """Replace the m weakest hypotheses by poses around the track, at the mean weight."""
        if m < 1:
            return
        pr = self.params
        n = pr.n_particles
        slots = np.argpartition(self.weights_, m - 1)[:m] if m < n else np.arange(n)
        self.particles_[slots, :2] = self.track_[:2] + pr.inject_sigma_m * self.rng_.standard_normal((slots.size, 2))
        self.particles_[slots, 2] = wrap_angle(self.track_[2] + pr.inject_sigma_rad * self.rng_.standard_normal(slots.size))
        self.weights_[slots] = 1.0 / n
        self.weights_ /= self.weights_.sum()

    def _inject_by_laser(self, cand: Candidates, m: int, scan: np.ndarray, field) -> None:
        """Replace the m weakest hypotheses by poses drawn from the sensors themselves (the dual
        proposal of Mixture MCL): at every candidate place, `field_headings` headings (a grid
        turned by a random offset each frame) at a jittered position, each as likely as the place
        looks times the agreement of the heading with the place's view times the laser's fit there
        (while the belief tracks, `field_tracking_poses` of them drawn at random).
        The camera says where, the laser says which way and exactly where."""
        pr = self.params
        k, h = len(cand.score), pr.field_headings
        # the whole grid while lost; while tracking (a few hypotheses a frame, kept for a recovery)
        # a random share of it
        idx = np.arange(k * h) if self.lost_ else self.rng_.integers(0, k * h, min(k * h, pr.field_tracking_poses))
        place, j = idx // h, idx % h
        th = self.rng_.uniform(0.0, 2 * math.pi / h) + (2 * math.pi / h) * j
        xy = cand.xy[place] + pr.inject_sigma_m * self.rng_.standard_normal((idx.size, 2))
        poses = np.column_stack((xy, th))
        hv = cand.heading[place]
        facing = np.cos(th) * hv[:, 0] + np.sin(th) * hv[:, 1] - cand.strength[place]
        like = cand.score[place] * np.exp(pr.heading_kappa * facing) * self._laser_likelihood(scan, field, poses)
        pick = self.rng_.choice(like.size, size=m, p=like / like.sum())
        slots = np.argpartition(self.weights_, m - 1)[:m] if m < pr.n_particles else np.arange(m)
        self.particles_[slots, :2] = poses[pick, :2] + pr.field_jitter_m * self.rng_.standard_normal((m, 2))
        self.particles_[slots, 2] = wrap_angle(poses[pick, 2] + pr.field_jitter_rad * self.rng_.standard_normal(m))
        iw = pr.inject_weight if self.lost_ else pr.inject_weight_tracking
        self.weights_[slots] = iw / pr.n_particles
        self.weights_ /= self.weights_.sum()

    # ------------------------------------------------------------ the answer
    def estimate(self, place_near=None) -> tuple[np.ndarray, float, bool]:
        """(pose x, y, heading; confidence in [0, 1]; localized). The pose is the weighted mean of
        the strongest cluster: the belief is binned into cells of `cluster_m`, the heaviest cell
        (with its 8 neighbours) is taken, and the share of belief within `cluster_m` of its mean is
        the confidence. `place_near(xy, r)`: whether the map has a place within r of xy (the
        `track` guard asks it of the track; None: as if it had)."""
        pr = self.params
        pts, w = self.particles_, self.weights_
        cell = np.floor(pts[:, :2] / pr.cluster_m).astype(np.int64)
        key = cell[:, 0] * 1_000_003 + cell[:, 1]
        inv = _cell_index(key)
        near = _heaviest_cell(cell, inv, w)
        wn = w[near]
        xy = (pts[near, :2] * wn[:, None]).sum(0) / wn.sum()
        inside = _sq_dist(pts, xy) <= pr.cluster_m**2
        wi = w[inside] if inside.any() else wn
        src = pts[inside] if inside.any() else pts[near]
        xy = (src[:, :2] * wi[:, None]).sum(0) / wi.sum()
        heading = math.atan2(float(wi @ np.sin(src[:, 2])), float(wi @ np.cos(src[:, 2])))
        within = _sq_dist(pts, xy) <= pr.cluster_m**2
        confidence = float(w[within].sum())
        rival = _rival(cell, inv, w, ~within)
        # does the map around the estimate look like what the robot sees, as well as the best
        # place anywhere does? (a running mean of that ratio): a tight belief in a place that does
        # not look like the images is not localized
        cand = self.cand_
        support = 0.0
        if cand is not None and len(cand.score):
            near = _sq_dist(cand.xy, xy) <= pr.cluster_m**2
            # relative to the best-looking place anywhere: light and season dim every score alike
            support = float(cand.score[near].max() / cand.score.max()) if near.any() else 0.0
        self.support_ += pr.support_rate * (support - self.support_)
        # does the laser, seen from the estimate, fall on the map's hits? (RMS distance, running
        # mean): the camera may be fooled by an aliased corridor, the walls seldom are
        self.fit_est_ = laser_fit(self.laser_, (xy[0], xy[1], heading), pr.field_fit_share)
        if self.laser_ is not None:
            self.fit_run_ = (self.fit_est_ if not math.isfinite(self.fit_run_)
                             else self.fit_run_ + pr.support_rate * (self.fit_est_ - self.fit_run_))
        fits = not (self.laser_ is not None and self.fit_run_ > pr.field_fit_m)
        localized = (confidence >= pr.confident and rival < pr.rival_share * confidence
                     and self.frames_ >= pr.settle_frames and self.support_ >= pr.support_min and fits)
        if localized:
            self.lost_ = False
        elif self.laser_ is not None and self.fit_run_ > pr.field_lost_m:
            # the walls are not where the belief says: it has lost the robot (a kidnapped robot,
            # or a wrong lock), so the next frames redraw hypotheses as after an unknown start
            self.lost_ = True
        self.pose_ = np.array([xy[0], xy[1], heading])
        if self.laser_ is None and self.params.camera_checks:  # the camera alone
            localized = self.camera_.check(self.cand_, self.pose_, localized)
        out = self.pose_
        self.held_off_ = False
        if pr.track:
            out, localized = self._guard(self.pose_, localized, place_near)
            self.held_off_ = out is self.track_
        return out.copy(), confidence, bool(localized)

    def _guard(self, pose: np.ndarray, localized: bool, place_near=None) -> tuple[np.ndarray, bool]:
        """`track`: the belief may not jump from the track (the last plausible estimate moved by
        the odometry) by more than track_m (or turn by more than track_rad) until the jump has held
        for track_frames frames that would count as localized, each near the jump moved by the
        odometry; meanwhile the track is the answer and the robot is not localized. The first track
        is made the same way (a lock held for track_first_frames), so a brief wrong lock makes none.

        A jump is taken sooner, after track_contra_frames such frames, when on each of them the
        sensors contradicted the track: the laser's fit there (a running mean, as the belief's)
        worse than track_contra_m, where the map has a place within track_m (so it knows what the
        track should see). A robot carried off sees walls that do not fit its old track; a wrong
        lock leaves a track that still fits, and a track through ground the map never saw is not
        contradicted by it."""
        pr = self.params

        def near(a, b):
            return math.dist(a[:2], b[:2]) <= pr.track_m and abs(wrap_angle(float(a[2] - b[2]))) <= pr.track_rad

        if self.track_ is not None and near(pose, self.track_):
            # the track is the estimate again, and the laser's fit there the estimate's
            self.track_, self.track_fit_ = pose.copy(), self.fit_run_
            self.jump_, self.jump_frames_, self.jump_contra_ = None, 0, 0
            return pose, localized
        if self.track_ is not None and self.laser_ is not None:  # held off the estimate: its own fit
            f = laser_fit(self.laser_, self.track_, pr.field_fit_share)
            self.track_fit_ = f if not math.isfinite(self.track_fit_) else self.track_fit_ + pr.support_rate * (f - self.track_fit_)
        contra = (localized and self.track_ is not None and self.track_fit_ > pr.track_contra_m
                  and (place_near is None or place_near(self.track_[:2], pr.track_m)))
        # only frames that would count as localized there make the jump
        if self.jump_ is not None and near(pose, self.jump_):
            self.jump_frames_ += int(localized)
            self.jump_contra_ += int(contra)
        else:
            self.jump_frames_, self.jump_contra_ = int(localized), int(contra)
        self.jump_ = pose.copy()
        if (self.jump_frames_ >= (pr.track_frames if self.track_ is not None else pr.track_first_frames)
                or self.jump_contra_ >= pr.track_contra_frames):
            self.track_, self.track_fit_ = pose.copy(), self.fit_run_
            self.jump_, self.jump_frames_, self.jump_contra_ = None, 0, 0
            return pose, localized
        if self.track_ is None:  # no track yet: one is made as a jump is, from nothing
            return pose, localized
        return self.track_, False

    # ------------------------------------------------------------ persistence
    def get_state(self) -> tuple[dict[str, np.ndarray], dict]:
        arrays = {"particles": self.particles_.copy(), "weights": self.weights_.copy(), "pose": self.pose_.copy()}
        meta = {"w_slow": self.w_slow_, "w_fast": self.w_fast_, "frames": self.frames_, "lost": self.lost_,
                "moved": [float(v) if math.isfinite(v) else None for v in self.moved_],
                "support": self.support_, "fit": self.fit_run_ if math.isfinite(self.fit_run_) else None,
                "rng": self.rng_.bit_generator.state,
                "track": {"pose": None if self.track_ is None else [float(v) for v in self.track_],
                          "fit": self.track_fit_ if math.isfinite(self.track_fit_) else None,
                          "jump": None if self.jump_ is None else [float(v) for v in self.jump_],
                          "jump_frames": self.jump_frames_, "jump_contra": self.jump_contra_},
                "camera": self.camera_.get_state()}
        return arrays, meta

    def set_state(self, arrays: dict[str, np.ndarray], meta: dict) -> None:
        n = self.params.n_particles
        if arrays["particles"].shape != (n, 3) or arrays["weights"].shape != (n,):
            raise ValueError(f"localizer state does not hold {n} particles")
        self.particles_ = arrays["particles"].astype(np.float64).copy()
        self.weights_ = arrays["weights"].astype(np.float64).copy()
        self.pose_ = arrays["pose"].astype(np.float64).copy()
        self.w_slow_, self.w_fast_ = float(meta["w_slow"]), float(meta["w_fast"])
        self.frames_, self.lost_ = int(meta["frames"]), bool(meta["lost"])
        self.support_ = float(meta["support"])
        self.fit_run_ = math.nan if meta.get("fit") is None else float(meta["fit"])
        moved = meta.get("moved")  # absent from maps saved before the motion gate: the next frame corrects
        self.moved_ = np.array([np.inf if v is None else float(v) for v in moved]) if moved else np.full(2, np.inf)
        self.rng_.bit_generator.state = meta["rng"]
        self._clear_track()

        def pose3(v):
            if v is None:
                return None
            a = np.asarray(v, dtype=np.float64)
            if a.shape != (3,) or not np.all(np.isfinite(a)):
                raise ValueError(f"localizer track poses must be three finite numbers, got {v!r}")
            return a

        tr = meta.get("track")  # absent from maps saved before the guard's state was: no track yet
        if tr is not None:
            self.track_, self.jump_ = pose3(tr["pose"]), pose3(tr["jump"])
            self.track_fit_ = math.nan if tr["fit"] is None else float(tr["fit"])
            if tr["fit"] is not None and not (math.isfinite(self.track_fit_) and self.track_fit_ >= 0):
                raise ValueError(f"localizer track fit must be a finite distance >= 0, got {tr['fit']!r}")
            counts = (tr["jump_frames"], tr["jump_contra"])
            if any(isinstance(c, bool) or not isinstance(c, int) for c in counts):
                raise ValueError(f"localizer track frame counts must be integers, got {counts!r}")
            self.jump_frames_, self.jump_contra_ = counts
            if self.jump_frames_ < 0 or self.jump_contra_ < 0 or self.jump_contra_ > self.jump_frames_:
                raise ValueError("localizer track frame counts must be >= 0, the contradicted ones at most all")
        # absent from maps saved before the camera-only tests: none held yet
        self.camera_.set_state(meta.get("camera"))
