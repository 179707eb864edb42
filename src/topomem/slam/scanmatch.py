"""Laser odometry: wheel odometry corrected by matching each laser scan against a keyframe scan.

Wheel odometry drifts mostly in heading (a small bias per metre turns into metres of error over a
run); consecutive laser scans of a static building pin the heading and the sideways motion. Each
frame's scan is matched against the scan of the last keyframe (point-to-line ICP, Gauss-Newton),
starting from, and weighted towards, what the wheels say the robot moved since then; the keyframe
moves on after `keyframe_m` metres or `keyframe_rad` of turn. Matching against a keyframe rather
than the previous scan means that the small error of one match is not summed at every frame.

The result is another odometry: poses in the odometry's own frame that drift far less (on the
shared COLD runs at noise level 1, a median error of 0.06-0.23 m over a whole run against 2.2-6.3 m
for the wheels; docs/localization.md). It never reads ground truth and knows nothing of the map:
the memory takes it where it would take the wheel odometry (`Memory.observe(..., odometry=True)`).

Where a scan is missing, too short, or matches too few points, the wheel increment is used for that
frame and the next scan starts a new keyframe.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from topomem.slam.geometry import beam_angles, compose, relative_pose, wrap_angle

# a pose a saved state may hold: metres and radians (inputs are bounded at 1e5 m; a map keeps up to 1e6)
POSE_BOUND = 1e6


@njit(cache=True)
def _scan_points(ranges, angles, max_range, px, py, ok):
    """Beam b's point in the sensor frame, and whether it is a real return."""
    n = 0
    for b in range(ranges.shape[0]):
        r = ranges[b]
        good = r > 0.05 and r < max_range and math.isfinite(r)
        ok[b] = good
        if good:
            px[b] = r * math.cos(angles[b])
            py[b] = r * math.sin(angles[b])
            n += 1
        else:
            px[b] = 0.0
            py[b] = 0.0
    return n


@njit(cache=True)
def _normals(px, py, ok, nx, ny, nok, max_gap):
    """A keyframe point's normal from its two neighbouring beams, where both return close by."""
    m = px.shape[0]
    for b in range(m):
        nok[b] = False
        nx[b] = 0.0
        ny[b] = 0.0
        if b == 0 or b == m - 1 or not (ok[b] and ok[b - 1] and ok[b + 1]):
            continue
        dx = px[b + 1] - px[b - 1]
        dy = py[b + 1] - py[b - 1]
        d = math.sqrt(dx * dx + dy * dy)
        if d > 1e-6 and d < max_gap:
            nx[b] = -dy / d
            ny[b] = dx / d
            nok[b] = True


@njit(cache=True)
def _match(kx, ky, knx, kny, knok, cx, cy, cok, angle0, dangle, guess, prior_w, iters, window,
           max_dist, huber_m, sigma_m, out):
    """Point-to-line ICP of the current scan (cx, cy) onto the keyframe's (kx, ky, normals).

    Finds the motion x = (dx, dy, dtheta) of the current sensor pose in the keyframe's frame that
    minimizes sum_i huber(n_j . (R(x) p_i + t(x) - q_j)) / sigma^2 + (x - guess)' W (x - guess),
    where q_j is the nearest keyframe point among the beams within `window` of p_i's bearing. Writes
    x to out and returns the number of matched points of the last iteration."""
    m = kx.shape[0]
    x0 = guess[0]
    x1 = guess[1]
    x2 = guess[2]
    used = 0
    inv_s2 = 1.0 / (sigma_m * sigma_m)
    max_d2 = max_dist * max_dist
    for _ in range(iters):
        c = math.cos(x2)
        s = math.sin(x2)
        h00 = prior_w[0]
        h11 = prior_w[1]
        h22 = prior_w[2]
        h01 = 0.0
        h02 = 0.0
        h12 = 0.0
        g0 = prior_w[0] * (x0 - guess[0])
        g1 = prior_w[1] * (x1 - guess[1])
        g2 = prior_w[2] * (x2 - guess[2])
        used = 0
        for i in range(cx.shape[0]):
            if not cok[i]:
                continue
            wx = c * cx[i] - s * cy[i] + x0
            wy = s * cx[i] + c * cy[i] + x1
            b0 = int(round((math.atan2(wy, wx) - angle0) / dangle))
            best = -1
            best_d2 = max_d2
            for b in range(max(b0 - window, 0), min(b0 + window + 1, m)):
                if not knok[b]:
                    continue
                ex = wx - kx[b]
                ey = wy - ky[b]
                d2 = ex * ex + ey * ey
                if d2 < best_d2:
                    best_d2 = d2
                    best = b
            if best < 0:
                continue
            n0 = knx[best]
            n1 = kny[best]
            r = n0 * (wx - kx[best]) + n1 * (wy - ky[best])
            # d(R p)/d theta, projected on the normal
            j2 = n0 * (-s * cx[i] - c * cy[i]) + n1 * (c * cx[i] - s * cy[i])
            w = inv_s2
            ar = abs(r)
            if ar > huber_m:
                w = w * huber_m / ar
            h00 += w * n0 * n0
            h01 += w * n0 * n1
            h02 += w * n0 * j2
            h11 += w * n1 * n1
            h12 += w * n1 * j2
            h22 += w * j2 * j2
            g0 += w * n0 * r
            g1 += w * n1 * r
            g2 += w * j2 * r
            used += 1
        # solve the 3 x 3 system H d = -g (H is symmetric positive definite: the prior makes it so)
        a = np.empty((3, 3))
        a[0, 0] = h00
        a[0, 1] = h01
        a[0, 2] = h02
        a[1, 0] = h01
        a[1, 1] = h11
        a[1, 2] = h12
        a[2, 0] = h02
        a[2, 1] = h12
        a[2, 2] = h22
        g = np.empty(3)
        g[0] = -g0
        g[1] = -g1
        g[2] = -g2
        d = np.linalg.solve(a, g)
        x0 += d[0]
        x1 += d[1]
        x2 += d[2]
        if abs(d[0]) < 1e-6 and abs(d[1]) < 1e-6 and abs(d[2]) < 1e-6:
            break
    out[0] = x0
    out[1] = x1
    out[2] = x2
    return used


class _Keyframe(NamedTuple):
    """A keyframe: its corrected pose, its ranges, and its points and normals in its own frame."""

    pose: np.ndarray
    ranges: np.ndarray
    x: np.ndarray
    y: np.ndarray
    nx: np.ndarray
    ny: np.ndarray
    ok: np.ndarray


@dataclass(frozen=True)
class ScanParams:
    """The scan matcher's settings: the scans' geometry (fov_deg, max_range_m), when a new keyframe
    is made (keyframe_m, keyframe_rad), the match (prior_sigma in m, m, rad; min_points,
    iterations, window, max_match_m) and revisits of banked keyframes (revisit, revisit_frames,
    revisit_m, revisit_points, revisit_shift_m)."""

    fov_deg: float = 180.0
    max_range_m: float = 10.0
    keyframe_m: float = 0.4
    keyframe_rad: float = 0.2
    prior_sigma: tuple = (0.05, 0.05, 0.02)
    min_points: int = 40
    iterations: int = 8
    window: int = 4
    max_match_m: float = 0.25
    revisit: bool = True
    revisit_frames: int = 150
    revisit_m: float = 0.6
    revisit_points: int = 100
    revisit_shift_m: float = 0.25

    def validate(self) -> None:
        """ValueError naming the first bad value."""
        if not (0 < self.fov_deg <= 360):
            raise ValueError(f"fov_deg must be in (0, 360], got {self.fov_deg!r}")
        if not (self.max_range_m > 0):
            raise ValueError(f"max_range_m must be > 0, got {self.max_range_m!r}")
        if not (self.keyframe_m > 0 and self.keyframe_rad > 0):
            raise ValueError("keyframe_m and keyframe_rad must be > 0")
        sigma = tuple(float(v) for v in self.prior_sigma)
        if len(sigma) != 3 or not all(v > 0 for v in sigma):
            raise ValueError(f"prior_sigma must be three positive numbers (m, m, rad), got {self.prior_sigma!r}")


class ScanOdometry:
    """Wheel odometry corrected by laser scan matching against keyframes (see the module doc).

    Parameters
    ----------
    fov_deg : the scan's field of view; its beams are evenly spaced from -fov/2, as every
        reader here yields them (the simulator, CARMEN's FLASER, ROS LaserScan resampled).
    max_range_m : returns at or beyond this are no returns.
    keyframe_m, keyframe_rad : how far the robot moves or turns before the keyframe moves on.
    prior_sigma : (m, m, rad) how far the match may pull away from the wheels' increment since the
        keyframe; the scan wins where it sees structure, the wheels where it sees none (a long
        bare corridor leaves the motion along it to the wheels).
    min_points : fewer matched points than this and the frame keeps the wheel increment.

    Attributes
    ----------
    pose_ : the corrected odometry pose of the last frame (None before the first).
    matched_ : matched points of the last frame's scan (0 where the wheels were used).
    fallbacks_ : frames that kept the wheel increment because their scan could not be matched.
    revisits_ : keyframe changes that went back to a banked keyframe.
    """

    @property
    def scanned(self) -> bool:
        """Whether the last frame's increment was scan-matched (not the wheels')."""
        return self.matched_ > 0

    def __init__(self, params: ScanParams | None = None, **settings):
        p = ScanParams(**settings) if params is None else dataclasses.replace(params, **settings)
        p.validate()
        for f in dataclasses.fields(ScanParams):  # (read as attributes, of the defaults' types: self.keyframe_m, ...)
            v = getattr(p, f.name)
            setattr(self, f.name, tuple(float(x) for x in v) if f.name == "prior_sigma" else type(f.default)(v))
        prior_sigma = self.prior_sigma
        self._prior_w = 1.0 / np.square(np.asarray(prior_sigma))
        self._revisit_w = 1.0 / np.square(np.array([0.3, 0.3, 0.1]))
        self.reset()

    def reset(self) -> None:
        """Forget the keyframe and the last pose: the next frame starts afresh where its odometry is."""
        self.pose_: np.ndarray | None = None
        self.matched_ = 0
        self.fallbacks_ = 0
        self._last_odo = None
        self._kf: _Keyframe | None = None
        self._n_beams = -1
        self.frames_ = 0
        self.revisits_ = 0
        self.revisited_ = -1  # the bank frame of the keyframe the last update went back to (-1: none)
        # the keyframe bank (revisit): one keyframe per 0.3 m of ground covered, kept for good
        self._bank_poses = np.empty((0, 3))
        self._bank_frames = np.empty(0, dtype=np.int64)
        self._bank: list[_Keyframe] = []

    def get_state(self) -> dict:
        """What the next frame depends on, as plain numbers (for a map file)."""
        kf = self._kf
        return {"pose": None if self.pose_ is None else self.pose_.tolist(),
                "last_odometry": None if self._last_odo is None else np.asarray(self._last_odo).tolist(),
                "keyframe_pose": None if kf is None else kf.pose.tolist(),
                "keyframe_ranges": None if kf is None else kf.ranges.tolist(),
                "matched": self.matched_, "fallbacks": self.fallbacks_, "frames": self.frames_,
                "revisits": self.revisits_, "bank_poses": self._bank_poses.tolist(),
                "bank_frames": self._bank_frames.tolist(), "bank_ranges": [k.ranges.tolist() for k in self._bank]}

    def set_state(self, state: dict) -> None:
        """Restore `get_state()`; a ValueError names what is wrong (nothing changes then)."""
        def pose(v, name):
            if v is None:
                return None
            a = np.array(v, dtype=float)
            if a.shape != (3,) or not np.all(np.isfinite(a)) or not np.all(np.abs(a) <= POSE_BOUND):
                raise ValueError(f"scan odometry {name} must be three finite numbers within {POSE_BOUND:g}")
            return a
        try:
            p, last, kp = pose(state["pose"], "pose"), pose(state["last_odometry"], "last_odometry"), \
                pose(state["keyframe_pose"], "keyframe_pose")
            kr = state["keyframe_ranges"]
            if kr is not None:
                kr = np.array(kr, dtype=float)
                if kr.ndim != 1 or not 3 <= kr.size <= 100_000:
                    raise ValueError("scan odometry keyframe_ranges must be a list of 3 to 100000 ranges")
            matched, fallbacks = int(state["matched"]), int(state["fallbacks"])
            frames, revisits = int(state.get("frames", 0)), int(state.get("revisits", 0))
            bp = np.array(state.get("bank_poses", []), dtype=float).reshape(-1, 3)
            bf = np.array(state.get("bank_frames", []), dtype=np.int64).reshape(-1)
            br = [np.array(r, dtype=float).reshape(-1) for r in state.get("bank_ranges", [])]
        except (KeyError, TypeError) as e:
            raise ValueError(f"scan odometry state is damaged: {e}") from None
        if (kp is None) != (kr is None) or (p is None) != (last is None) or min(matched, fallbacks, frames, revisits) < 0:
            raise ValueError("scan odometry state is inconsistent")
        if not (len(bp) == len(bf) == len(br)) or not np.all(np.abs(bp) <= POSE_BOUND) or any(r.size < 3 for r in br):
            raise ValueError("scan odometry bank is inconsistent (poses, frames and scans must match)")
        self.reset()
        self.pose_, self._last_odo, self.matched_, self.fallbacks_ = p, last, matched, fallbacks
        self.frames_, self.revisits_ = frames, revisits
        for pose_b, frame_b, ranges_b in zip(bp, bf, br):
            if self._keyframe(ranges_b, pose_b):
                self._bank_add(int(frame_b))
        if kr is not None:
            self._keyframe(kr, kp)

    def _keyframe(self, ranges: np.ndarray, pose: np.ndarray) -> bool:
        n = ranges.shape[0]
        if n != self._n_beams:
            self._n_beams = n
            self._ang = beam_angles(n, self.fov_deg)
            self._cx, self._cy, self._cok = np.empty(n), np.empty(n), np.empty(n, np.bool_)
            # banked scans of another beam count cannot be matched against these
            self._bank_poses, self._bank_frames, self._bank = np.empty((0, 3)), np.empty(0, dtype=np.int64), []
        kx, ky, kok = np.empty(n), np.empty(n), np.empty(n, np.bool_)
        got = _scan_points(ranges, self._ang, self.max_range_m, kx, ky, kok)
        if got < self.min_points:
            self._kf = None
            return False
        knx, kny, knok = np.empty(n), np.empty(n), np.empty(n, np.bool_)
        _normals(kx, ky, kok, knx, kny, knok, 0.4)
        self._kf = _Keyframe(pose.copy(), ranges.copy(), kx, ky, knx, kny, knok)
        return True

    def _bank_add(self, frame: int) -> None:
        """Keep the current keyframe in the bank (it was just made)."""
        self._bank_poses = np.vstack((self._bank_poses, self._kf.pose))
        self._bank_frames = np.append(self._bank_frames, frame)
        self._bank.append(self._kf)

    def _match(self, kf: _Keyframe, guess: np.ndarray, prior_w: np.ndarray) -> tuple[int, np.ndarray]:
        """Match the current scan's points (already in _cx, _cy, _cok) against keyframe `kf`:
        (matched points, the current pose in the keyframe's frame)."""
        inc = np.empty(3)
        used = _match(kf.x, kf.y, kf.nx, kf.ny, kf.ok, self._cx, self._cy, self._cok, float(self._ang[0]),
                      math.radians(self.fov_deg) / self._n_beams, guess, prior_w, self.iterations, self.window,
                      self.max_match_m, 0.03, 0.01, inc)
        return used, inc

    def _near_bank(self, pose: np.ndarray, radius: float, older_than: int | None):
        """Index of the bank keyframe nearest `pose` (metres plus half the heading difference in
        rad) within `radius`, made before frame `older_than` (None: any); -1 if none."""
        if not len(self._bank_frames):
            return -1
        d = np.hypot(self._bank_poses[:, 0] - pose[0], self._bank_poses[:, 1] - pose[1])
        dh = np.abs(wrap_angle(self._bank_poses[:, 2] - pose[2]))
        score = d + 0.5 * dh
        score[(d > radius) | (dh > 0.5)] = np.inf
        if older_than is not None:
            score[self._bank_frames > older_than] = np.inf
        j = int(np.argmin(score))
        return j if np.isfinite(score[j]) else -1

    @property
    def bank_frames(self) -> np.ndarray:
        """The frame (of this odometry's count) each banked keyframe was made at, in bank order."""
        return self._bank_frames

    @property
    def bank_beams(self) -> list[int]:
        """The beam count of each banked keyframe's scan, in bank order."""
        return [k.ranges.size for k in self._bank]

    def anchored(self) -> bool:
        """True when the bank holds a keyframe a revisit could go back to from here (within
        `revisit_m`, plus half the heading difference, facing within 0.5 rad the way the robot
        faces now, made at least `revisit_frames` frames ago): ground covered the same way."""
        if not self.revisit or self.pose_ is None:
            return False
        return self._near_bank(self.pose_, self.revisit_m, self.frames_ - self.revisit_frames) >= 0

    def _next_keyframe(self, scan: np.ndarray) -> None:
        """The keyframe moves on: back to a banked keyframe of ground covered long ago if the
        scan matches it (the drift since then is taken out), else to this scan, banked if no
        banked keyframe lies within 0.3 m."""
        if self.revisit:
            j = self._near_bank(self.pose_, self.revisit_m, self.frames_ - self.revisit_frames)
            if j >= 0:
                kf = self._bank[j]
                used, inc = self._match(kf, relative_pose(kf.pose, self.pose_), self._revisit_w)
                q = compose(kf.pose, inc)
                # a drift since then, not a jump: a match that moves the robot further is more
                # likely a slide along a corridor than the truth
                if used >= self.revisit_points and np.all(np.isfinite(q)) and \
                        math.hypot(q[0] - self.pose_[0], q[1] - self.pose_[1]) <= self.revisit_shift_m and \
                        abs(wrap_angle(float(q[2] - self.pose_[2]))) <= 0.1:
                    self.pose_ = q
                    self._kf = kf
                    self.revisits_ += 1
                    self.revisited_ = int(self._bank_frames[j])
                    return
        self._new_keyframe(scan)

    def _new_keyframe(self, scan: np.ndarray) -> None:
        if self._keyframe(scan, self.pose_) and self.revisit and self._near_bank(self.pose_, 0.3, None) < 0:
            self._bank_add(self.frames_)

    def update(self, odometry, ranges) -> np.ndarray:
        """The corrected odometry pose for this frame, from its wheel odometry pose and laser
        ranges (None: no scan this frame)."""
        odo = np.asarray(odometry, dtype=float)
        if odo.shape != (3,) or not np.all(np.isfinite(odo)):
            raise ValueError(f"odometry must be a finite (x, y, heading), got {odometry!r}")
        self.frames_ += 1
        self.revisited_ = -1
        scan = None if ranges is None else np.ascontiguousarray(ranges, dtype=float).ravel()
        if self.pose_ is None:
            self.pose_ = odo.copy()
            self._last_odo = odo
            self.matched_ = 0
            if scan is not None and scan.size >= 3:
                self._new_keyframe(scan)
            return self.pose_.copy()
        wheel = relative_pose(self._last_odo, odo)
        self._last_odo = odo
        predicted = compose(self.pose_, wheel)
        if scan is None or scan.size < 3 or self._kf is None or scan.shape[0] != self._n_beams:
            self.pose_ = predicted
            self.fallbacks_ += 1
            self.matched_ = 0
            if scan is not None and scan.size >= 3:
                self._new_keyframe(scan)
            return self.pose_.copy()
        _scan_points(scan, self._ang, self.max_range_m, self._cx, self._cy, self._cok)
        used, inc = self._match(self._kf, relative_pose(self._kf.pose, predicted), self._prior_w)
        if used < self.min_points or not np.all(np.isfinite(inc)):
            self.pose_ = predicted
            self.fallbacks_ += 1
            self.matched_ = 0
            self._new_keyframe(scan)
            return self.pose_.copy()
        self.pose_ = compose(self._kf.pose, inc)
        self.matched_ = int(used)
        if math.hypot(inc[0], inc[1]) > self.keyframe_m or abs(inc[2]) > self.keyframe_rad \
                or used < 1.5 * self.min_points:
            self._next_keyframe(scan)
        return self.pose_.copy()


def scan_odometry(params) -> ScanOdometry | None:
    """The scan matcher that `LocalizerParams` asks for, or None where it turns scan odometry off."""
    if not params.scan_odometry:
        return None
    return ScanOdometry(ScanParams(fov_deg=params.laser_fov_deg, max_range_m=params.laser_max_range_m,
                                   keyframe_m=params.scan_keyframe_m, keyframe_rad=params.scan_keyframe_rad,
                                   revisit=params.scan_revisit))
