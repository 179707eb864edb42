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

from topomem.slam.geometry import wrap_angle
from topomem.sim.world import World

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


CAMERA_MODES = ("easy", "hard", "blind")


def _first_wall_rays(occ, h, w, gx, gy, res, ox, oy, dx, dy, t_max, out_t, out_face):
    """Exact grid traversal (Amanatides and Woo) of each ray from (ox, oy) to the first occupied
    cell (or the grid's edge) within t_max: the distance to where the ray enters that cell, and
    the face it enters through as the outward normal 0 +x, 1 +y, 2 -x, 3 -y (-1: no wall within
    t_max, or the ray starts inside one)."""
    u0 = (ox - gx) / res
    v0 = (oy - gy) / res
    for k in range(dx.size):
        ex, ey = dx[k], dy[k]
        i = int(np.floor(u0))
        j = int(np.floor(v0))
        si = 1 if ex > 0 else -1
        sj = 1 if ey > 0 else -1
        big = 1e30
        tdi = res / abs(ex) if ex != 0 else big
        tdj = res / abs(ey) if ey != 0 else big
        if ex > 0:
            tmi = ((i + 1) - u0) * res / ex
        elif ex < 0:
            tmi = (i - u0) * res / ex
        else:
            tmi = big
        if ey > 0:
            tmj = ((j + 1) - v0) * res / ey
        elif ey < 0:
            tmj = (j - v0) * res / ey
        else:
            tmj = big
        t = 0.0
        face = -1
        hit = False
        while t <= t_max:
            if i < 0 or i >= w or j < 0 or j >= h or occ[(h - 1 - j) * w + i]:
                hit = True
                break
            if tmi < tmj:
                t = tmi
                tmi += tdi
                i += si
                face = 2 if si > 0 else 0
            else:
                t = tmj
                tmj += tdj
                j += sj
                face = 3 if sj > 0 else 1
        if hit and t <= t_max:
            out_t[k] = t
            out_face[k] = face
        else:
            out_t[k] = t_max
            out_face[k] = -1


_first_wall = _first_wall_rays if _jit is None else _jit(_first_wall_rays)

_NORMALS = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0], [0.0, 0.0]])


@dataclass(frozen=True)
class Camera:
    """A pinhole camera at the robot, looking ahead; renders W x H RGB by ray casting the grid.

    Appearance belongs to the building, not to the run: a wall's colour comes from the type of the
    room it bounds (`world.room_type`: "CR", "office", "kitchen"; never a per-run room name) and
    its pattern from the wall point's position in the building's frame (`World.anchor`, the
    grid's own frame by default), so a wall looks the same from every pose and every run.

    mode "easy": a colour per room type and per 3 m of the building, panels of 0.5 m, a third
    carrying a poster (unique, busy texture). "hard": rooms of one type share a muted colour and
    texture, panels of 1 m repeat every third one, few posters drawn from three designs per type;
    people walk about and furniture stands in the rooms (both placed by the run's seed, so a second
    run sees them elsewhere; the camera sees them, the laser and planner do not); the exposure
    drifts within a run; the image is blurred and noisier. "blind": one fixed image every frame,
    the control that shows what the images add.
    """

    width: int = 64
    height: int = 48
    fov_deg: float = 70.0
    max_range_m: float = 12.0
    wall_height_m: float = 2.4
    eye_height_m: float = 1.0
    panel_m: float = 0.5
    mode: str = "easy"

    def __post_init__(self):
        if self.mode not in CAMERA_MODES:
            raise ValueError(f"camera mode must be one of {', '.join(CAMERA_MODES)}, got {self.mode!r}")

    @property
    def column_angles(self) -> np.ndarray:
        """Ray angle of each image column relative to the heading (left positive), radians."""
        f = (self.width / 2) / math.tan(math.radians(self.fov_deg) / 2)
        u = (np.arange(self.width) + 0.5) - self.width / 2
        return -np.arctan(u / f)

    # ------------------------------------------------------------ geometry
    def wall_hits(self, world: World, pose: np.ndarray) -> dict:
        """Per image column: dist (m to the wall surface), point (the surface point, world frame),
        key_point (half a cell inside the wall, in the building's frame: what the texture is keyed
        to), face (outward normal 0 +x, 1 +y, 2 -x, 3 -y in the building's frame; 4 none), type
        (the near-side room's type code), angle (absolute ray angle)."""
        pose = np.asarray(pose, float)
        ang = pose[2] + self.column_angles
        dx, dy = np.cos(ang), np.sin(ang)
        h, w = world.occupied.shape
        dist = np.empty(ang.size)
        face = np.empty(ang.size, np.int64)
        occ = world.occupied.ravel()
        _first_wall(occ, h, w, float(world.origin[0]), float(world.origin[1]), float(world.resolution),
                    float(pose[0]), float(pose[1]), dx, dy, float(self.max_range_m), dist, face)
        face = np.where(face < 0, 4, face)
        hx, hy = pose[0] + dist * dx, pose[1] + dy * dist
        n = _NORMALS[face]
        inner = np.column_stack((hx, hy)) - 0.5 * world.resolution * n
        back = np.maximum(dist - 0.15, 0.0)
        room = world.room_index(np.stack((pose[0] + back * dx, pose[1] + back * dy), -1))
        anchor = world.anchor
        if anchor is not None:
            inner = anchor.points(inner)
            c, s = math.cos(anchor.theta), math.sin(anchor.theta)
            n = np.column_stack((c * n[:, 0] - s * n[:, 1], s * n[:, 0] + c * n[:, 1]))
        # the face's outward normal in the building's frame, to the nearest axis
        fa = np.mod(np.round(np.arctan2(n[:, 1], n[:, 0]) / (math.pi / 2)).astype(np.int64), 4)
        fa = np.where(face == 4, 4, fa)
        return {"dist": dist, "point": np.column_stack((hx, hy)), "key_point": inner, "face": fa,
                "type": world.room_type_code(room), "angle": ang}

    def wall_texture(self, hits: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(wall RGB per column (W x 3), poster RGB per column, whether the column carries a
        poster) from `wall_hits`: a function of the room type and the keyed wall point only."""
        code = hits["type"]
        kx, ky = hits["key_point"][:, 0], hits["key_point"][:, 1]
        fa = hits["face"]
        if self.mode == "hard":
            # offices look like offices: a muted colour per type, one texture repeated
            base = np.stack([_hash01(code, np.full_like(code, k)) for k in range(3)], -1) * 0.3 + 0.4
            along = np.where((fa == 0) | (fa == 2), ky, kx)
            rep = np.mod(np.floor(along / 1.0).astype(np.int64), 3)
            shade = 0.9 + 0.1 * _hash01(rep, code)
            cell = (np.floor(kx / 1.0).astype(np.int64), np.floor(ky / 1.0).astype(np.int64), fa)
            has_poster = _hash01(*cell, np.full_like(code, 5)) < 0.08
            design = np.floor(3 * _hash01(*cell, np.full_like(code, 6))).astype(np.int64)
            poster = np.stack([_hash01(code, design, np.full_like(code, 11 + k)) for k in range(3)], -1) * 0.6 + 0.2
        else:
            # a colour per room type and 3 m of the building: walls of one type differ from one
            # part of the building to the next, as every room's did when colour came from its name
            coarse = (np.floor(kx / 3.0).astype(np.int64), np.floor(ky / 3.0).astype(np.int64), fa)
            base = np.stack([_hash01(*coarse, code, np.full_like(code, 31 + k)) for k in range(3)], -1) * 0.7 + 0.2
            cell = (np.floor(kx / self.panel_m).astype(np.int64), np.floor(ky / self.panel_m).astype(np.int64), fa)
            shade = 0.75 + 0.25 * _hash01(*cell, code)
            poster = np.stack([_hash01(*cell, code, np.full_like(code, 11 + k)) for k in range(3)], -1)
            has_poster = _hash01(*cell, np.full_like(code, 5)) < 0.35
        return base * shade[:, None], poster, has_poster

    def occluded(self, world: World, pose: np.ndarray, time_s: float = 0.0, run: int = 0) -> np.ndarray:
        """Per image column, whether a person or a piece of furniture stands between the camera
        and the wall (the hard camera only; all False otherwise)."""
        if self.mode != "hard":
            return np.zeros(self.width, bool)
        pose = np.asarray(pose, float)
        hits = self.wall_hits(world, pose)
        return _object_hits(_scene(world, int(run)), float(time_s), pose, hits["angle"], hits["dist"])[2]

    # ------------------------------------------------------------ rendering
    def render(self, world: World, pose: np.ndarray, condition: str = "cloudy",
               rng: np.random.Generator | None = None, *, time_s: float = 0.0, run: int = 0) -> np.ndarray:
        """H x W x 3 uint8 image from pose (x, y, heading). `time_s` (s into the run) and `run`
        (the run's seed) place the hard camera's people, furniture and exposure; `rng` draws the
        sensor noise."""
        if condition not in CONDITIONS:
            raise ValueError(f"condition must be one of {CONDITIONS}, got {condition!r}")
        if self.mode == "blind":
            return blind_image(self.height, self.width)
        pose = np.asarray(pose, float)
        hits = self.wall_hits(world, pose)
        dist = hits["dist"]
        rel = self.column_angles
        wall_col, poster, has_poster = self.wall_texture(hits)

        f = (self.width / 2) / math.tan(math.radians(self.fov_deg) / 2)
        cosr = np.cos(rel)
        depth = np.maximum(dist * cosr, 1e-3)
        rows = (np.arange(self.height) + 0.5)[:, None] - self.height / 2  # + is down
        top = -f * (self.wall_height_m - self.eye_height_m) / depth
        bottom = f * self.eye_height_m / depth
        wall = (rows >= top[None, :]) & (rows <= bottom[None, :]) & (dist < self.max_range_m)[None, :]
        # height on the wall of each pixel (m), for the poster band between 1.2 and 1.8 m
        z = self.eye_height_m - rows * depth[None, :] / f
        band = (z > 1.2) & (z < 1.8) & has_poster[None, :]
        img = np.empty((self.height, self.width, 3))
        here = world.room_type_code(world.room_index(pose[:2]))
        if self.mode == "hard":
            floor_col = np.array([_hash01(here, k + 21) for k in range(3)]) * 0.15 + 0.35
        else:  # a floor colour per room type and 3 m of the building, as the walls
            at = pose[:2] if world.anchor is None else world.anchor.points(pose[:2])
            cx, cy = int(math.floor(at[0] / 3.0)), int(math.floor(at[1] / 3.0))
            floor_col = np.array([_hash01(here, cx, cy, k + 21) for k in range(3)]) * 0.3 + 0.25
        ceil_col = np.array([0.85, 0.85, 0.82])
        img[:] = np.where((rows < 0)[:, :, None], ceil_col, floor_col)
        wall_rgb = np.broadcast_to(wall_col[None, :, :], (self.height, self.width, 3))
        wall_rgb = np.where(band[:, :, None], poster[None, :, :], wall_rgb)
        fog = np.exp(-dist / 15.0)[None, :, None]  # far walls fade a little
        img = np.where(wall[:, :, None], wall_rgb * (0.6 + 0.4 * fog), img)
        if self.mode == "hard":
            img = _draw_objects(img, _scene(world, int(run)), float(time_s), pose, hits["angle"], dist, cosr, rows,
                                f, self.eye_height_m)
            img = img * _exposure(int(run), float(time_s))
            img = _blur(img)
        img = _illuminate(img, condition, pose, rng, extra_sigma=0.03 if self.mode == "hard" else 0.0)
        return (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


_BLIND: dict = {}


def blind_image(h: int, w: int) -> np.ndarray:
    """The blind camera's one image: a plain grey, the same on every frame."""
    if (h, w) not in _BLIND:
        img = np.full((h, w, 3), 128, np.uint8)
        img.setflags(write=False)
        _BLIND[(h, w)] = img
    return _BLIND[(h, w)].copy()


# ---------------------------------------------------------------- the hard camera's moving parts
@dataclass(frozen=True)
class Scene:
    """People and furniture of one run in one world (cylinders the camera sees): centre (K x 2),
    radius, height, colour (K x 3), and for people their walk: direction (K x 2), amplitude (m),
    period (s), phase; furniture has amplitude 0."""

    centre: np.ndarray
    radius: np.ndarray
    height: np.ndarray
    colour: np.ndarray
    lower: np.ndarray  # the colour below 0.9 m (trousers; furniture: its own colour)
    direction: np.ndarray
    amplitude: np.ndarray
    period: np.ndarray
    phase: np.ndarray

    def positions(self, time_s: float) -> np.ndarray:
        """Where everyone is at time_s (K x 2): people walk back and forth along a line."""
        s = self.amplitude * np.sin(2 * math.pi * time_s / self.period + self.phase)
        return self.centre + s[:, None] * self.direction


PEOPLE_PER_M2 = 1 / 30.0
FURNITURE_PER_M2 = 1 / 12.0
_SCENES: dict = {}


def scene(world: World, run: int) -> Scene:
    """The hard camera's people and furniture for `run` (its seed) in `world`: people stand on
    free cells at least 0.6 m from walls, furniture on cells 0.35-1.2 m from them; a different run
    seed puts them elsewhere."""
    return _scene(world, run)


def _scene(world: World, run: int) -> Scene:
    key = (id(world), world.version, run)
    hit = _SCENES.get(key)
    if hit is not None and hit[0] is world:
        return hit[1]
    rng = np.random.Generator(np.random.PCG64([run, 0x5CE7E]))
    clear = world.clearance
    xs, ys = world.cell_centres()
    area = float(np.count_nonzero(clear > 0.3)) * world.resolution ** 2

    def pick(mask, n):
        idx = np.flatnonzero(mask.ravel())
        if idx.size == 0 or n == 0:
            return np.zeros((0, 2))
        sel = idx[rng.integers(0, idx.size, n)]
        r, c = np.divmod(sel, mask.shape[1])
        jitter = rng.uniform(-0.5, 0.5, (n, 2)) * world.resolution
        return np.column_stack((xs[c], ys[r])) + jitter

    n_people = int(np.clip(round(area * PEOPLE_PER_M2), 2, 60))
    n_furn = int(np.clip(round(area * FURNITURE_PER_M2), 2, 150))
    people = pick(clear >= 0.6, n_people)
    furn = pick((clear >= 0.35) & (clear <= 1.2), n_furn)
    n_people, n_furn = len(people), len(furn)
    th = rng.uniform(0, 2 * math.pi, n_people)
    shirt = rng.uniform(0.1, 0.9, (n_people, 3))
    trousers = rng.uniform(0.05, 0.35, (n_people, 3))
    wood = np.array([[0.45, 0.3, 0.18], [0.3, 0.3, 0.32], [0.6, 0.58, 0.55], [0.2, 0.25, 0.4]])
    fc = wood[rng.integers(0, len(wood), n_furn)] * rng.uniform(0.85, 1.15, (n_furn, 1))
    sc = Scene(
        centre=np.vstack((people, furn)),
        radius=np.concatenate((rng.uniform(0.2, 0.28, n_people), rng.uniform(0.2, 0.4, n_furn))),
        height=np.concatenate((rng.uniform(1.55, 1.9, n_people), rng.uniform(0.45, 1.1, n_furn))),
        colour=np.vstack((shirt, fc)),
        lower=np.vstack((trousers, fc)),
        direction=np.vstack((np.column_stack((np.cos(th), np.sin(th))), np.zeros((n_furn, 2)) + [1.0, 0.0])),
        amplitude=np.concatenate((rng.uniform(0.5, 2.0, n_people), np.zeros(n_furn))),
        period=np.concatenate((rng.uniform(8.0, 25.0, n_people), np.ones(n_furn))),
        phase=rng.uniform(0, 2 * math.pi, n_people + n_furn),
    )
    if len(_SCENES) > 16:
        _SCENES.clear()
    _SCENES[key] = (world, sc)
    return sc


def _object_hits(sc: Scene, time_s, pose, ang, dist):
    """Per column: the scene object the ray meets first before the wall (index into the scene),
    the distance to it, and whether there is one."""
    n = ang.size
    none = (np.zeros(n, np.int64), np.full(n, np.inf), np.zeros(n, bool))
    if sc.centre.shape[0] == 0:
        return none
    oc = sc.positions(time_s) - pose[None, :2]  # K x 2
    near = np.flatnonzero(np.einsum("ij,ij->i", oc, oc) < (dist.max() + 1.0) ** 2)
    if near.size == 0:
        return none
    oc, r = oc[near], sc.radius[near]
    dx, dy = np.cos(ang), np.sin(ang)
    tc = oc[:, 0:1] * dx[None, :] + oc[:, 1:2] * dy[None, :]  # K x W
    perp2 = np.einsum("ij,ij->i", oc, oc)[:, None] - tc ** 2
    gap = r[:, None] ** 2 - perp2
    t = np.where(gap > 0, tc - np.sqrt(np.maximum(gap, 0.0)), np.inf)
    t = np.where((t > 0.15) & (t < dist[None, :]), t, np.inf)
    k = np.argmin(t, axis=0)
    tk = t[k, np.arange(n)]
    return near[k], tk, np.isfinite(tk)


def _draw_objects(img, sc: Scene, time_s, pose, ang, dist, cosr, rows, f, eye):
    """Cylinders of the scene in front of the walls: per column the nearest one the ray meets."""
    k, tk, seen = _object_hits(sc, time_s, pose, ang, dist)
    if not seen.any():
        return img
    depth = np.maximum(np.where(seen, tk, 1.0) * cosr, 1e-3)
    z = eye - rows * depth[None, :] / f  # H x W
    height = sc.height[k]
    body = seen[None, :] & (z >= 0.0) & (z <= height[None, :])
    upper = sc.colour[k]
    lower = sc.lower[k]
    shade = 0.75 + 0.25 * np.abs(np.sin(ang))[:, None]  # a little modelling across the body
    col = np.where((z > 0.9)[:, :, None], upper[None] * shade[None], lower[None] * shade[None])
    return np.where(body[:, :, None], col, img)


def _exposure(run: int, time_s: float) -> np.ndarray:
    """The hard camera's gain at time_s of run `run`: a slow seeded drift of about +-30 %, with a
    small colour cast."""
    rng = np.random.Generator(np.random.PCG64([run, 0xE4905]))
    p1, p2 = rng.uniform(40.0, 90.0), rng.uniform(11.0, 23.0)
    f1, f2 = rng.uniform(0, 2 * math.pi, 2)
    cast = rng.uniform(-0.06, 0.06, 3)
    g = math.exp(0.25 * math.sin(2 * math.pi * time_s / p1 + f1) + 0.08 * math.sin(2 * math.pi * time_s / p2 + f2))
    return g * (1.0 + cast * math.sin(2 * math.pi * time_s / (1.7 * p1) + f2))


def _blur(img: np.ndarray) -> np.ndarray:
    """A [1 2 1] / 4 blur along both axes (edges repeated)."""
    p = np.pad(img, ((1, 1), (0, 0), (0, 0)), mode="edge")
    img = 0.25 * p[:-2] + 0.5 * p[1:-1] + 0.25 * p[2:]
    p = np.pad(img, ((0, 0), (1, 1), (0, 0)), mode="edge")
    return 0.25 * p[:, :-2] + 0.5 * p[:, 1:-1] + 0.25 * p[:, 2:]


def _illuminate(img: np.ndarray, condition: str, pose: np.ndarray, rng, extra_sigma: float = 0.0) -> np.ndarray:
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
        img = img + rng.normal(0.0, math.hypot(sigma, extra_sigma), img.shape)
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
