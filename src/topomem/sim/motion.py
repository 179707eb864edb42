"""Motion: recorded pose sequences, and a simulated differential-drive robot with behaviours.

Every generator returns (times s, poses N x 3 (x m, y m, heading rad)) at a fixed frame rate.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from ..checks import check_pose_line
from ..geometry import Rigid2D  # noqa: F401 (re-exported: the readers use it from here)
from .world import World

_PLACE = re.compile(r"t(?P<t>[-\d.]+)_x(?P<x>[-\d.e]+)_y(?P<y>[-\d.e]+)_a(?P<a>[-\d.e]+)\.\w+$")


def read_places_lst(path: str | Path) -> tuple[np.ndarray, np.ndarray, list[str], list[str]]:
    """A COLD places.lst: (times, poses N x 3 in the places.lst frame, labels, image names)."""
    path = Path(path)
    times, poses, labels, names = [], [], [], []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        parts = line.split()
        m = _PLACE.search(parts[0]) if parts else None
        if m is None or len(parts) < 2:
            raise ValueError(f"{path}:{n}: expected 't<time>_x<x>_y<y>_a<heading>.jpeg LABEL', got {line[:80]!r}")
        try:
            t, pose = float(m["t"]), (float(m["x"]), float(m["y"]), float(m["a"]))
        except ValueError:
            raise ValueError(f"{path}:{n}: bad number in {parts[0][:80]!r}") from None
        check_pose_line(f"{path}:{n}", *pose, t)
        if times and t < times[-1]:
            raise ValueError(f"{path}:{n}: time {t} runs backwards (previous line: {times[-1]})")
        times.append(t)
        poses.append(pose)
        labels.append(parts[1])
        names.append(parts[0])
    if not times:
        raise ValueError(f"{path} holds no frames")
    return np.array(times), np.array(poses), labels, names


def apply_alignment(poses: np.ndarray, align_path: str | Path) -> np.ndarray:
    """Map places.lst poses into the map frame: p_map = R(theta) p + t, heading + theta."""
    return Rigid2D.from_align_json(align_path).poses(poses)


# ------------------------------------------------------------------ planning
class Planner:
    """Shortest paths on a 0.1 m grid of cells with at least `clearance_m` to any wall."""

    def __init__(self, world: World, clearance_m: float = 0.3, step_m: float = 0.1):
        self.world = world
        self.step = step_m
        x0, x1, y0, y1 = world.extent
        xs = np.arange(x0 + step_m / 2, x1, step_m)
        ys = np.arange(y0 + step_m / 2, y1, step_m)
        gx, gy = np.meshgrid(xs, ys)
        self.xy = np.column_stack((gx.ravel(), gy.ravel()))
        self.shape = gx.shape
        self.clear = world.clearance_at(self.xy)
        ok = self.clear >= clearance_m
        idx = np.arange(ok.size).reshape(self.shape)
        rows, cols, wts = [], [], []
        for dr, dc, w in ((0, 1, 1.0), (1, 0, 1.0), (1, 1, math.sqrt(2)), (1, -1, math.sqrt(2))):
            H, W = self.shape
            c0, c1 = max(0, -dc), W - max(0, dc)
            a = idx[0 : H - dr, c0:c1]
            b = idx[dr:H, c0 + dc : c1 + dc]
            a, b = a.ravel(), b.ravel()
            keep = ok[a] & ok[b]
            # prefer the middle of corridors: cost grows near walls
            cost = w * step_m * (1.0 + 0.5 / np.minimum(self.clear[a[keep]], self.clear[b[keep]]))
            rows.append(a[keep]); cols.append(b[keep]); wts.append(cost)
        r, c, wt = np.concatenate(rows), np.concatenate(cols), np.concatenate(wts)
        n = ok.size
        self.graph = coo_matrix((np.concatenate((wt, wt)), (np.concatenate((r, c)), np.concatenate((c, r)))),
                                shape=(n, n)).tocsr()
        self.ok = ok

    def nearest_cell(self, xy) -> int:
        d = np.where(self.ok, np.hypot(self.xy[:, 0] - xy[0], self.xy[:, 1] - xy[1]), np.inf)
        return int(np.argmin(d))

    def path(self, a, b) -> np.ndarray:
        """Waypoints (K x 2, m) from point a to point b; raises ValueError if b is unreachable."""
        s, g = self.nearest_cell(a), self.nearest_cell(b)
        _, pred = dijkstra(self.graph, indices=s, return_predecessors=True)
        if g != s and pred[g] < 0:
            raise ValueError(f"no path from {tuple(np.round(a, 2))} to {tuple(np.round(b, 2))}")
        out = [g]
        while out[-1] != s:
            out.append(pred[out[-1]])
        return self.xy[out[::-1]]

    def reachable(self, a) -> np.ndarray:
        """Mask over planner cells reachable from point a."""
        dist = dijkstra(self.graph, indices=self.nearest_cell(a))
        return np.isfinite(dist)

    def room_goal(self, room_outline: np.ndarray) -> np.ndarray:
        """The most open planner cell inside a room polygon."""
        from matplotlib.path import Path as Polygon

        inside = Polygon(room_outline).contains_points(self.xy) & self.ok
        if not inside.any():
            raise ValueError("room has no cell the robot can stand in")
        i = np.flatnonzero(inside)
        return self.xy[i[np.argmax(self.clear[i])]]


# ------------------------------------------------------------------ driving
def drive_path(world: World, waypoints: np.ndarray, start_heading: float = 0.0, speed_mps: float = 0.3,
               rate_hz: float = 5.0, lookahead_m: float = 0.6, max_turn_rps: float = 1.0) -> np.ndarray:
    """Poses of a differential-drive robot following waypoints by pure pursuit (N x 3)."""
    dt = 1.0 / rate_hz
    pose = np.array([waypoints[0, 0], waypoints[0, 1], start_heading], float)
    out = [pose.copy()]
    seg = np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
    arc = np.concatenate(([0.0], np.cumsum(seg)))
    total = arc[-1]
    s_here = 0.0
    for _ in range(int(20 * total / (0.05 * dt) / 20) + 200):
        # progress along the path: nearest waypoint ahead of the last progress point
        window = np.flatnonzero((arc >= s_here - 0.2) & (arc <= s_here + 2.0))
        j = window[np.argmin(np.linalg.norm(waypoints[window] - pose[:2], axis=1))]
        s_here = max(s_here, arc[j])
        if total - s_here < 0.1 and np.linalg.norm(waypoints[-1] - pose[:2]) < 0.15:
            break
        target = waypoints[min(np.searchsorted(arc, s_here + lookahead_m), len(arc) - 1)]
        bearing = math.atan2(target[1] - pose[1], target[0] - pose[0])
        err = (bearing - pose[2] + math.pi) % (2 * math.pi) - math.pi
        turn = float(np.clip(err / dt, -max_turn_rps, max_turn_rps))
        v = speed_mps * max(0.15, math.cos(err)) if abs(err) < 1.2 else 0.05
        v = min(v, max(0.05, np.linalg.norm(waypoints[-1] - pose[:2]) / dt))
        new = pose.copy()
        for _sub in range(4):  # integrate the unicycle in substeps
            new[2] += turn * dt / 4
            new[0] += v * dt / 4 * math.cos(new[2])
            new[1] += v * dt / 4 * math.sin(new[2])
        if world.clearance_at(new[:2]) < 0.12:  # would graze a wall: turn on the spot instead
            new = pose.copy()
            new[2] += turn * dt
        new[2] = (new[2] + math.pi) % (2 * math.pi) - math.pi
        pose = new
        out.append(pose.copy())
    return np.array(out)


def tour(world: World, laps: int = 1, seed: int = 0, speed_mps: float = 0.3, rate_hz: float = 5.0,
         planner: Planner | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Visit every room in turn, `laps` times (the same order each lap). Returns times, poses."""
    planner = planner or Planner(world)
    rng = np.random.default_rng(seed)
    goals = [planner.room_goal(r.outline) for r in world.rooms]
    order = sorted(range(len(goals)), key=lambda i: (goals[i][0], goals[i][1]))
    if rng.random() < 0.5:
        order = order[::-1]
    route = [goals[i] for i in order]
    route = route + [route[0]]
    legs = [planner.path(a, b) for a, b in zip(route, route[1:])]
    pieces, heading = [], 0.0
    for _ in range(laps):
        for leg in legs:
            if pieces:
                leg = np.vstack((pieces[-1][-1, :2], leg))
            piece = drive_path(world, leg, start_heading=heading, speed_mps=speed_mps, rate_hz=rate_hz)
            heading = piece[-1, 2]
            pieces.append(piece if not len(pieces) else piece[1:])
    poses = np.vstack(pieces)
    return np.arange(len(poses)) / rate_hz, poses


def wall_follow(world: World, start: np.ndarray, n_frames: int, distance_m: float = 0.6, speed_mps: float = 0.3,
                rate_hz: float = 5.0, side: str = "right") -> tuple[np.ndarray, np.ndarray]:
    """Follow the wall on one side at about `distance_m`, steering along the clearance field's
    level line and turning away when the way ahead closes."""
    dt = 1.0 / rate_hz
    sign = -1.0 if side == "right" else 1.0
    pose = np.array(start, float)
    out = [pose.copy()]
    h = world.resolution * 2
    for _ in range(n_frames - 1):
        x, y = pose[:2]
        gx = (world.clearance_at((x + h, y)) - world.clearance_at((x - h, y))) / (2 * h)
        gy = (world.clearance_at((x, y + h)) - world.clearance_at((x, y - h))) / (2 * h)
        c = float(world.clearance_at((x, y)))
        # tangent of the level line, wall on the chosen side, plus a pull to the wanted distance
        tx, ty = -sign * gy, sign * gx
        k = float(np.clip((distance_m - c) * 2.0, -1.0, 1.0))
        dx, dy = tx + k * gx, ty + k * gy
        desired = math.atan2(dy, dx) if (dx or dy) else pose[2]
        ahead = world.clearance_at((x + 0.4 * math.cos(pose[2]), y + 0.4 * math.sin(pose[2])))
        if ahead < 0.3:
            desired = pose[2] - sign * 1.0  # corner: turn away from the wall
        err = (desired - pose[2] + math.pi) % (2 * math.pi) - math.pi
        turn = float(np.clip(err / dt, -1.0, 1.0))
        v = speed_mps * max(0.15, math.cos(err))
        new = pose.copy()
        new[2] += turn * dt
        new[0] += v * dt * math.cos(new[2])
        new[1] += v * dt * math.sin(new[2])
        if world.clearance_at(new[:2]) < 0.15:
            new = pose.copy()
            new[2] += turn * dt
        new[2] = (new[2] + math.pi) % (2 * math.pi) - math.pi
        pose = new
        out.append(pose.copy())
    return np.arange(len(out)) / rate_hz, np.array(out)


def wander(world: World, start: np.ndarray, n_frames: int, seed: int = 0, speed_mps: float = 0.3,
           rate_hz: float = 5.0) -> tuple[np.ndarray, np.ndarray]:
    """Obstacle avoidance: drive ahead, veer to the more open side when the way closes."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate_hz
    pose = np.array(start, float)
    out = [pose.copy()]
    for _ in range(n_frames - 1):
        x, y, th = pose
        probe = [world.clearance_at((x + 0.6 * math.cos(th + a), y + 0.6 * math.sin(th + a))) for a in (0.5, 0.0, -0.5)]
        turn = 0.3 * rng.standard_normal()
        v = speed_mps
        if probe[1] < 0.4:
            turn = 1.0 if probe[0] > probe[2] else -1.0
            v = 0.05
        new = np.array([x, y, th + turn * dt])
        new[0] += v * dt * math.cos(new[2])
        new[1] += v * dt * math.sin(new[2])
        if world.clearance_at(new[:2]) < 0.15:
            new = np.array([x, y, th + turn * dt])
        new[2] = (new[2] + math.pi) % (2 * math.pi) - math.pi
        pose = new
        out.append(pose.copy())
    return np.arange(len(out)) / rate_hz, np.array(out)
