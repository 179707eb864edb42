"""Planar geometry shared by the memory, the localizer and the readers: one helper per thing."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

try:  # the scalar helpers below are plain Python, and compiled inline where a kernel calls them
    from numba.extending import register_jitable as _jitable
except ImportError:
    def _jitable(f):
        return f


@_jitable
def wrap_float(a: float) -> float:
    """One angle (rad, a float) folded into [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def wrap_angle(a):
    """Angle(s) in radians folded into [-pi, pi); scalars stay scalars."""
    if isinstance(a, (float, int)):
        return wrap_float(a)
    return (np.asarray(a, dtype=float) + np.pi) % (2.0 * np.pi) - np.pi


@lru_cache(maxsize=16)
def beam_angles(n: int, fov_deg: float) -> np.ndarray:
    """The bearings (rad) of a scan's n beams, evenly spaced over fov_deg from -fov/2 (read-only,
    shared between calls)."""
    fov = math.radians(fov_deg)
    a = -fov / 2 + fov * np.arange(n) / n
    a.flags.writeable = False
    return a


def relative_pose(a, b) -> np.ndarray:
    """The motion from pose a to pose b (x, y, heading) in a's frame: (dx, dy, dtheta)."""
    return np.array(relative_pose_values(a, b))


def relative_pose_values(a, b) -> tuple[float, float, float]:
    """`relative_pose` as three floats (no array: a frame's procedural link takes them one by one)."""
    return relative_xyt(a[0], a[1], a[2], b[0], b[1], b[2])


@_jitable
def relative_xyt(ax, ay, ah, bx, by, bh):
    """`relative_pose` from the pose (ax, ay, ah) to (bx, by, bh), as three floats (what the
    compiled frame's driven link calls, `_rows.drive`)."""
    c, s = math.cos(ah), math.sin(ah)
    ddx, ddy = bx - ax, by - ay
    return c * ddx + s * ddy, -s * ddx + c * ddy, wrap_float(float(bh - ah))


def compose(pose, rel) -> np.ndarray:
    """Pose (x, y, heading) moved by the motion rel (dx, dy in its own frame, dtheta)."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.array([pose[0] + c * rel[0] - s * rel[1], pose[1] + s * rel[0] + c * rel[1],
                     wrap_angle(float(pose[2] + rel[2]))])


def compose_increment(poses: np.ndarray, dx, dy, dth) -> None:
    """Move poses (N x 3, in place) by increments (dx, dy in each pose's own frame, dtheta);
    each increment may be a scalar or one value per pose."""
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    poses[:, 0] += c * dx - s * dy
    poses[:, 1] += s * dx + c * dy
    poses[:, 2] = wrap_angle(poses[:, 2] + dth)


@dataclass(frozen=True)
class Rigid2D:
    """p' = R(theta) p + (tx, ty), heading' = heading + theta."""

    theta: float = 0.0
    tx: float = 0.0
    ty: float = 0.0

    @classmethod
    def from_align_json(cls, path: str | Path) -> "Rigid2D":
        try:
            a = json.loads(Path(path).read_text())
            out = cls(float(a["theta_rad"]), float(a["tx"]), float(a["ty"]))
        except (ValueError, KeyError, TypeError) as e:
            raise ValueError(f"{path}: expected {{\"theta_rad\": r, \"tx\": m, \"ty\": m}} ({type(e).__name__}: {e})") from None
        if not all(math.isfinite(v) for v in (out.theta, out.tx, out.ty)) or max(abs(out.tx), abs(out.ty)) > 1e5:
            raise ValueError(f"{path}: theta_rad, tx and ty must be finite (|t| <= 1e5 m)")
        return out

    def inverse(self) -> "Rigid2D":
        """The transform back: inverse().points(points(p)) == p."""
        c, s = math.cos(self.theta), math.sin(self.theta)
        return Rigid2D(-self.theta, -(c * self.tx + s * self.ty), s * self.tx - c * self.ty)

    def points(self, xy: np.ndarray) -> np.ndarray:
        """Transform points (..., 2)."""
        xy = np.asarray(xy, float)
        c, s = math.cos(self.theta), math.sin(self.theta)
        return np.stack((c * xy[..., 0] - s * xy[..., 1] + self.tx, s * xy[..., 0] + c * xy[..., 1] + self.ty), -1)

    def poses(self, poses: np.ndarray) -> np.ndarray:
        """Transform poses (N x 3)."""
        out = np.empty_like(np.asarray(poses, float))
        out[:, :2] = self.points(poses[:, :2])
        out[:, 2] = wrap_angle(poses[:, 2] + self.theta)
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


def unicycle_step(pose, v: float, w: float, dt: float, substeps: int = 1) -> np.ndarray:
    """The pose (x, y, heading) after driving at v m/s and turning at w rad/s for dt seconds:
    `substeps` Euler steps, each turning first and then moving along the new heading; the heading
    comes back wrapped. With v = 0 the robot turns on the spot in one step."""
    x, y, h = float(pose[0]), float(pose[1]), float(pose[2])
    if v == 0:
        h = h + w * dt
    else:
        ds, dh = v * dt / substeps, w * dt / substeps
        for _ in range(substeps):
            h += dh
            x += ds * math.cos(h)
            y += ds * math.sin(h)
    return np.array([x, y, wrap_angle(h)])
