"""The one frame record that every source yields (simulator, COLD, CARMEN, ROS bags)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from topomem.slam.geometry import wrap_angle


@dataclass
class Frame:
    """One sensor frame. Poses are (x m, y m, heading rad) in the source's map frame."""

    index: int
    time: float  # seconds
    pose: np.ndarray  # true pose (ground truth; from SLAM or laser localization on real data)
    odometry: np.ndarray  # odometry pose (drifts on real wheels; equals pose when noise is off)
    turn_rad: float = 0.0  # action since the previous frame: heading change
    speed_mps: float = 0.0  # and mean forward speed
    image: np.ndarray | None = None  # H x W x 3 uint8
    laser: np.ndarray | None = None  # ranges in metres, evenly spaced over the scan's field
    label: str | None = None  # true place label, when known
    features: np.ndarray | None = None  # precomputed sensory features, when the source has them


def action_at(times: np.ndarray, poses: np.ndarray, i: int) -> tuple[float, float]:
    """(turn rad, speed m/s) from frame i - 1 to frame i; (0, 0) for the first frame."""
    if i == 0:
        return 0.0, 0.0
    dt = max(float(times[i] - times[i - 1]), 1e-6)
    turn = float(wrap_angle(float(poses[i, 2] - poses[i - 1, 2])))
    return turn, float(np.hypot(*(poses[i, :2] - poses[i - 1, :2])) / dt)
