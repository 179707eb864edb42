"""Simulated sensors: ray casting, a perspective camera, a laser scanner and wheel odometry.

Rays are sphere-traced through the world's distance field: each step advances by the clearance at
the current point, so a ray needs tens of steps, not one per cell, and all rays of a frame move
together as one numpy array.
"""

from __future__ import annotations

import math
import zlib
from dataclasses import dataclass

import numpy as np

from ..geometry import wrap_angle
from .world import World

CONDITIONS = ("cloudy", "sunny", "night")


try:  # the sphere tracing compiled, one ray at a time, where numba is there
    from numba import njit as _njit

    _jit = _njit(cache=True)
except ImportError:  # pragma: no cover - numba is a dependency; the NumPy version stands alone
    _jit = None


def cast_rays(world: World, origin: np.ndarray, angles: np.ndarray, max_range: float) -> np.ndarray:
    """Distance (m) from `origin` along each absolute angle (rad) to the first occupied cell,
    capped at max_range.

    Compiled (`_trace`) where numba is there and the world's clearance is float32 or float64;
    `cast_rays_numpy` otherwise, the reference it matches bit for bit: every ray takes the same
    IEEE operations in the same types (tests/test_sim.py)."""
    res = world.resolution
    eps = 0.5 * res
    clearance = world.clearance
    ct = np.result_type(clearance.dtype, eps)  # the type the array version's clearance steps take
    if _trace is None or ct not in (np.float32, np.float64):
        return cast_rays_numpy(world, origin, angles, max_range)
    angles = np.asarray(angles)
    h, w = world.occupied.shape
    out = np.empty(angles.size)
    _trace(np.ascontiguousarray(clearance, dtype=ct).ravel(), h, w, float(origin[0]), float(origin[1]),
           float(world.origin[0]), float(world.origin[1]), float(res), ct.type(eps),
           np.ascontiguousarray(np.cos(angles).ravel()), np.ascontiguousarray(np.sin(angles).ravel()),
           float(max_range), out)
    return out.reshape(angles.shape)


def _trace_rays(clearance, h, w, ox, oy, gx, gy, res, eps, dx, dy, max_range, out):
    """`cast_rays_numpy`'s steps for each ray on its own: the cell under the ray's point, its
    clearance (0 outside the grid), a hit below eps, else a step of max(clearance - eps, eps) in
    the clearance's type, added to the float64 distance; at most 200 steps; the distance capped."""
    for i in range(dx.size):
        t = 0.0
        ex, ey = dx[i], dy[i]
        for _ in range(200):
            col = int(np.floor((ox + t * ex - gx) / res))
            row = h - 1 - int(np.floor((oy + t * ey - gy) / res))
            if not (row >= 0 and row < h and col >= 0 and col < w):
                break  # a hit: the array version steps by 0.0
            step = clearance[row * w + col]
            if step < eps:
                break
            s = step - eps
            t += np.float64(s if (s >= eps or s != s) else eps)  # np.maximum(s, eps), NaN kept
            if t >= max_range:
                break
        out[i] = t if (t <= max_range or t != t) else max_range  # np.minimum(t, max_range)


_trace = None if _jit is None else _jit(_trace_rays)


def cast_rays_numpy(world: World, origin: np.ndarray, angles: np.ndarray, max_range: float) -> np.ndarray:
    """`cast_rays` on NumPy arrays, all rays of a frame stepping together (the reference)."""
    ox, oy = float(origin[0]), float(origin[1])
    h, w = world.occupied.shape
    gx, gy = float(world.origin[0]), float(world.origin[1])
    res = world.resolution
    clearance = world.clearance.ravel()
    eps = 0.5 * res
    out = np.zeros(angles.shape)
    # the rays still travelling, compacted as they finish
    idx = np.arange(angles.size)
    dx, dy = np.cos(angles).ravel(), np.sin(angles).ravel()
    t = np.zeros(angles.size)
    for _ in range(200):
        col = np.floor((ox + t * dx - gx) / res).astype(np.int64)
        row = h - 1 - np.floor((oy + t * dy - gy) / res).astype(np.int64)
        inside = (row >= 0) & (row < h) & (col >= 0) & (col < w)
        step = np.where(inside, clearance[np.clip(row, 0, h - 1) * w + np.clip(col, 0, w - 1)], 0.0)
        hit = (step < eps) | ~inside
        t += np.where(hit, 0.0, np.maximum(step - eps, eps))
        done = hit | (t >= max_range)
        if done.any():
            out.flat[idx[done]] = t[done]
            keep = ~done
            idx, dx, dy, t = idx[keep], dx[keep], dy[keep], t[keep]
            if idx.size == 0:
                break
    out.flat[idx] = t  # rays still open after the step budget
    return np.minimum(out, max_range)


@dataclass(frozen=True)
class Laser:
    """A planar scanner: n_beams over fov_deg centred ahead, Gaussian range noise (m)."""

    n_beams: int = 180
    fov_deg: float = 180.0
    max_range_m: float = 10.0
    noise_m: float = 0.01

    @property
    def angles(self) -> np.ndarray:
        """Beam angles relative to the heading, radians (-90 .. +89 degrees by default)."""
        fov = math.radians(self.fov_deg)
        return -fov / 2 + fov * np.arange(self.n_beams) / self.n_beams

    def scan(self, world: World, pose: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        r = cast_rays(world, pose[:2], pose[2] + self.angles, self.max_range_m)
        if rng is not None and self.noise_m > 0:
            r = r + rng.normal(0.0, self.noise_m, r.shape)
        return np.clip(r, 0.0, self.max_range_m)


def _mix(z: np.ndarray) -> np.ndarray:
    """splitmix64's finaliser: every input bit reaches every output bit."""
    z = z + np.uint64(0x9E3779B97F4A7C15)
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


def _hash01(*keys) -> np.ndarray:
    """A deterministic pseudo-random value in [0, 1) per integer key tuple (no RNG state)."""
    out = np.zeros(np.broadcast(*[np.asarray(k) for k in keys]).shape, dtype=np.uint64)
    with np.errstate(over="ignore"):
        for k in keys:
            out = _mix(out ^ np.asarray(k).astype(np.int64).astype(np.uint64))
    return (out >> np.uint64(40)).astype(np.float64) / float(1 << 24)


@dataclass(frozen=True)
class Camera:
    """A pinhole camera at the robot, looking ahead; renders W x H RGB by ray casting the grid.

    Walls take their colour from the room they bound and a pattern fixed to the hit point (panels
    of 0.5 m with a poster band), so a place looks the same on every visit and differs from others.
    """

    width: int = 64
    height: int = 48
    fov_deg: float = 70.0
    max_range_m: float = 12.0
    wall_height_m: float = 2.4
    eye_height_m: float = 1.0
    panel_m: float = 0.5

    @property
    def column_angles(self) -> np.ndarray:
        """Ray angle of each image column relative to the heading (left positive), radians."""
        f = (self.width / 2) / math.tan(math.radians(self.fov_deg) / 2)
        u = (np.arange(self.width) + 0.5) - self.width / 2
        return -np.arctan(u / f)

    def render(self, world: World, pose: np.ndarray, condition: str = "cloudy",
               rng: np.random.Generator | None = None) -> np.ndarray:
        """H x W x 3 uint8 image from pose (x, y, heading)."""
        if condition not in CONDITIONS:
            raise ValueError(f"condition must be one of {CONDITIONS}, got {condition!r}")
        rel = self.column_angles
        ang = pose[2] + rel
        dist = cast_rays(world, pose[:2], ang, self.max_range_m)
        hx = pose[0] + dist * np.cos(ang)
        hy = pose[1] + dist * np.sin(ang)
        # the room on the near side of the wall decides its colour
        back = np.maximum(dist - 0.15, 0.0)
        room = world.room_index(np.stack((pose[0] + back * np.cos(ang), pose[1] + back * np.sin(ang)), -1))
        code = world.room_code(room)
        base = np.stack([_hash01(code, np.full_like(code, k)) for k in range(3)], -1) * 0.7 + 0.2
        panel = np.floor(hx / self.panel_m) * 7919 + np.floor(hy / self.panel_m)
        shade = 0.75 + 0.25 * _hash01(panel.astype(np.int64), code)
        poster = np.stack([_hash01(panel.astype(np.int64), code, np.full_like(code, 11 + k)) for k in range(3)], -1)
        has_poster = _hash01(panel.astype(np.int64), np.full_like(code, 5)) < 0.35

        f = (self.width / 2) / math.tan(math.radians(self.fov_deg) / 2)
        depth = np.maximum(dist * np.cos(rel), 1e-3)
        rows = (np.arange(self.height) + 0.5)[:, None] - self.height / 2  # + is down
        top = -f * (self.wall_height_m - self.eye_height_m) / depth
        bottom = f * self.eye_height_m / depth
        wall = (rows >= top[None, :]) & (rows <= bottom[None, :]) & (dist < self.max_range_m)[None, :]
        # height on the wall of each pixel (m), for the poster band between 1.2 and 1.8 m
        z = self.eye_height_m - rows * depth[None, :] / f
        band = (z > 1.2) & (z < 1.8) & has_poster[None, :]
        img = np.empty((self.height, self.width, 3))
        floor_code = world.room_code(world.room_index(np.asarray(pose[:2])))
        floor_col = np.array([_hash01(floor_code, k + 21) for k in range(3)]) * 0.3 + 0.25
        ceil_col = np.array([0.85, 0.85, 0.82])
        img[:] = np.where((rows < 0)[:, :, None], ceil_col, floor_col)
        wall_rgb = (base * shade[:, None])[None, :, :] * np.ones((self.height, 1, 1))
        wall_rgb = np.where(band[:, :, None], poster[None, :, :], wall_rgb)
        fog = np.exp(-dist / 15.0)[None, :, None]  # far walls fade a little
        img = np.where(wall[:, :, None], wall_rgb * (0.6 + 0.4 * fog), img)
        img = _illuminate(img, condition, pose, rng)
        return (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def _illuminate(img: np.ndarray, condition: str, pose: np.ndarray, rng) -> np.ndarray:
    """COLD's runs differ in light: sunny is bright and warm with sun patches, night dark and noisy."""
    if condition == "sunny":
        h, w, _ = img.shape
        cols = np.arange(w)
        # sun patches fixed to the heading through windows: a smooth bright band
        patch = 0.25 * np.maximum(0.0, np.sin(cols / w * 3.0 + pose[2] * 2.0))
        img = img * np.array([1.25, 1.18, 1.0]) + patch[None, :, None]
        sigma = 0.01
    elif condition == "night":
        img = img * np.array([0.35, 0.33, 0.4]) + 0.02
        sigma = 0.04
    else:
        sigma = 0.015
    if rng is not None:
        img = img + rng.normal(0.0, sigma, img.shape)
    return img


@dataclass(frozen=True)
class Odometry:
    """Wheel odometry: integrates the true motion with noise proportional to it.

    Per step, translation gets relative noise `trans_noise` and rotation gets `rot_noise` radians
    per radian turned plus `drift_rad_per_m` per metre driven, so the error grows with distance.
    """

    trans_noise: float = 0.0
    rot_noise: float = 0.0
    drift_rad_per_m: float = 0.0

    @classmethod
    def level(cls, level: float) -> "Odometry":
        """A one-number noise level: 0 is perfect, 1 is a typical indoor wheel base (~2 % of distance)."""
        return cls(trans_noise=0.02 * level, rot_noise=0.02 * level, drift_rad_per_m=0.01 * level)

    def run(self, poses: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Odometry poses (N x 3) for true poses (N x 3), starting at the first true pose."""
        poses = np.asarray(poses, float)
        out = np.empty_like(poses)
        out[0] = poses[0]
        if len(poses) < 2:
            return out
        d = np.diff(poses[:, :2], axis=0)
        h0 = poses[:-1, 2]
        fwd = d[:, 0] * np.cos(h0) + d[:, 1] * np.sin(h0)
        side = -d[:, 0] * np.sin(h0) + d[:, 1] * np.cos(h0)
        dth = wrap_angle(np.diff(poses[:, 2]))
        n = len(fwd)
        dist = np.hypot(fwd, side)
        fwd_n = fwd * (1 + self.trans_noise * rng.standard_normal(n))
        side_n = side * (1 + self.trans_noise * rng.standard_normal(n))
        dth_n = dth * (1 + self.rot_noise * rng.standard_normal(n)) + self.drift_rad_per_m * dist * (
            1.0 + 0.5 * rng.standard_normal(n)
        )
        h = poses[0, 2] + np.concatenate(([0.0], np.cumsum(dth_n)))
        c, s = np.cos(h[:-1]), np.sin(h[:-1])
        out[1:, 0] = poses[0, 0] + np.cumsum(c * fwd_n - s * side_n)
        out[1:, 1] = poses[0, 1] + np.cumsum(s * fwd_n + c * side_n)
        out[:, 2] = h
        return out


def frame_rng(seed: int, index: int, stream: str) -> np.random.Generator:
    """A per-frame generator: the same frame gets the same noise however the run is split."""
    return np.random.Generator(np.random.PCG64([seed, index, zlib.crc32(stream.encode())]))
