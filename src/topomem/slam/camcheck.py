"""The camera-only tests of the localizer: is the view distinctive, and has the answer held?

Without a scan nothing but the images says where the robot is, and images alias (two identical
rooms, a corridor that looks the same for metres, a blind camera). `CameraCheck` lets an estimate
count as localized only when, besides the belief's own tests:

- the view is distinctive: the best-looking candidate within `cluster_m` of the estimate (its
  score weighed by how well its viewing direction agrees with the estimate's heading, as the
  belief weighs it) looks more like the frame than the best candidate further than `distinct_m`
  away. The log of the ratio, bounded to +-2 a frame, is averaged at `distinct_rate`, and the mean
  must reach `distinct_min`;
- it has held: those tests have passed for `hold_frames` frames in a row at an estimate that moved
  as the odometry did (within `track_m` and `track_rad` of the last one moved by it).

The parameters are `topomem.params.LocalizerParams`'; the state is three values, saved with the
localizer's.
"""

from __future__ import annotations

import math

import numpy as np

from topomem.slam.geometry import compose, wrap_angle

CAP = 2.0  # log units: one frame's say is bounded


class CameraCheck:
    """distinct_ : running mean of the log distinctiveness; held_ : frames in a row the tests
    passed; held_pose_ : the estimate they last passed at, moved by the odometry since."""

    def __init__(self, params):
        self.params = params
        self.reset()

    def reset(self) -> None:
        self.distinct_, self.held_, self.held_pose_ = 0.0, 0, None

    def moved(self, delta) -> None:
        """The odometry increment (dx, dy in the robot frame, dtheta) since the last frame."""
        if self.held_pose_ is not None:
            self.held_pose_ = compose(self.held_pose_, delta)

    def distinctiveness(self, cand, pose: np.ndarray) -> float:
        """This frame's log ratio of the best candidate near `pose` (facing about its way) to the
        best far from it, bounded to +-CAP (-CAP: no candidate near it)."""
        pr = self.params
        if cand is None or len(cand.score) == 0:
            return -CAP
        dx = cand.xy[:, 0] - pose[0]
        dy = cand.xy[:, 1] - pose[1]
        d2 = dx * dx + dy * dy
        near = d2 <= pr.cluster_m**2
        if not near.any():
            return -CAP
        far = d2 > pr.distinct_m**2
        hv = cand.heading[near]
        facing = math.cos(pose[2]) * hv[:, 0] + math.sin(pose[2]) * hv[:, 1] - cand.strength[near]
        best = float((cand.score[near] * np.exp(pr.heading_kappa * facing)).max())
        if not far.any():
            return CAP
        m = math.log(max(best, 1e-300) / max(float(cand.score[far].max()), 1e-300))
        return min(CAP, max(-CAP, m))

    def check(self, cand, pose: np.ndarray, localized: bool) -> bool:
        """Whether the estimate `pose`, localized by the belief's own tests or not, passes."""
        pr = self.params
        self.distinct_ += pr.distinct_rate * (self.distinctiveness(cand, pose) - self.distinct_)
        if not (localized and self.distinct_ >= pr.distinct_min):
            self.held_, self.held_pose_ = 0, None
            return False
        h = self.held_pose_
        same = (h is not None and math.dist(h[:2], pose[:2]) <= pr.track_m
                and abs(wrap_angle(float(pose[2] - h[2]))) <= pr.track_rad)
        self.held_ = self.held_ + 1 if same else 1
        self.held_pose_ = pose.copy()
        return self.held_ >= pr.hold_frames

    # ------------------------------------------------------------ persistence
    def get_state(self) -> dict:
        return {"distinct": self.distinct_, "held": self.held_,
                "held_pose": None if self.held_pose_ is None else [float(v) for v in self.held_pose_]}

    def set_state(self, cam: dict | None) -> None:
        """From `get_state`'s dict (None: a map saved before these tests, none held yet);
        ValueError naming what is damaged."""
        self.reset()
        if cam is None:
            return
        if not isinstance(cam, dict):
            raise ValueError("localizer camera state must be a mapping")
        d, held, hp = cam.get("distinct"), cam.get("held"), cam.get("held_pose")
        if isinstance(d, bool) or not isinstance(d, (int, float)) or not math.isfinite(d):
            raise ValueError(f"localizer camera distinctiveness must be a finite number, got {d!r}")
        if isinstance(held, bool) or not isinstance(held, int) or held < 0:
            raise ValueError(f"localizer camera held frames must be an integer >= 0, got {held!r}")
        if hp is not None:
            a = np.asarray(hp, dtype=np.float64) if isinstance(hp, list) else None
            if a is None or a.shape != (3,) or not np.all(np.isfinite(a)):
                raise ValueError(f"localizer camera held pose must be three finite numbers, got {hp!r}")
            self.held_pose_ = a
        self.distinct_, self.held_ = float(d), held
