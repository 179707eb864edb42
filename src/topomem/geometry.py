"""Planar geometry shared by the memory, the localizer and the readers: one helper per thing."""

from __future__ import annotations

import math

import numpy as np


def wrap_angle(a):
    """Angle(s) in radians folded into [-pi, pi); scalars stay scalars."""
    if isinstance(a, (float, int)):
        return (a + math.pi) % (2.0 * math.pi) - math.pi
    return (np.asarray(a, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


def relative_pose(a, b) -> np.ndarray:
    """The motion from pose a to pose b (x, y, heading) in a's frame: (dx, dy, dtheta)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    ddx, ddy = b[0] - a[0], b[1] - a[1]
    return np.array([c * ddx + s * ddy, -s * ddx + c * ddy, wrap_angle(float(b[2] - a[2]))])


def compose_increment(poses: np.ndarray, dx, dy, dth) -> None:
    """Move poses (N x 3, in place) by increments (dx, dy in each pose's own frame, dtheta);
    each increment may be a scalar or one value per pose."""
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    poses[:, 0] += c * dx - s * dy
    poses[:, 1] += s * dx + c * dy
    poses[:, 2] = wrap_angle(poses[:, 2] + dth)


def rigid_transform(poses: np.ndarray, tx: float, ty: float, theta: float) -> np.ndarray:
    """Poses (N x 3) moved by the rigid transform p' = R(theta) p + t, heading' = heading + theta."""
    c, s = math.cos(theta), math.sin(theta)
    out = np.empty_like(np.asarray(poses, dtype=float))
    out[:, 0] = c * poses[:, 0] - s * poses[:, 1] + tx
    out[:, 1] = s * poses[:, 0] + c * poses[:, 1] + ty
    out[:, 2] = wrap_angle(poses[:, 2] + theta)
    return out


def align_rigid(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The rotation R and translation t that best map points a onto b (N x 2, least squares,
    Umeyama without scale), as evo's APE aligns a trajectory to its reference."""
    ma, mb = a.mean(0), b.mean(0)
    h = (a - ma).T @ (b - mb)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    r = vt.T @ np.diag([1.0, d]) @ u.T
    return r, mb - r @ ma
