"""Motion: recorded pose sequences, and behaviours of the simulated robot (`sim.robot.Robot`).

The tour, the path following, the wall following and the wandering are policies: each turns the
robot's pose into a velocity command (v, w) for one unicycle step (`geometry.unicycle_step`),
checked against the world's clearance before it is sent, and the robot moves. Every generator
returns (times s, poses N x 3 (x m, y m, heading rad)) at a fixed frame rate. `GridPlanner` plans
the ground-truth tours on the occupancy grid; it is not the memory's planner (`topomem.nav`).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from topomem.model.checks import check_pose_line
from topomem.slam.geometry import Rigid2D, unicycle_step, wrap_angle  # Rigid2D re-exported: the readers use it from here
from topomem.sim.robot import Robot
from topomem.sim.world import World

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
class GridPlanner:
    """Shortest paths on a 0.1 m grid of cells with at least `clearance_m` to any wall, for the
    simulator's ground-truth tours and for scoring (not the memory's planner, `topomem.nav`).

    A step costs its length times (1 + wall_cost / clearance): with wall_cost > 0 paths keep to
    the middle of corridors, with 0 they are the shortest on the grid. The grid is rebuilt when
    the world changes (`World.block`)."""

    def __init__(self, world: World, clearance_m: float = 0.3, step_m: float = 0.1, wall_cost: float = 0.5):
        self.world = world
        self.step = step_m
        self.clearance_m = clearance_m
        self.wall_cost = wall_cost
        x0, x1, y0, y1 = world.extent
        xs = np.arange(x0 + step_m / 2, x1, step_m)
        ys = np.arange(y0 + step_m / 2, y1, step_m)
        gx, gy = np.meshgrid(xs, ys)
        self.xy = np.column_stack((gx.ravel(), gy.ravel()))
        self.shape = gx.shape
        self._build()

    def _build(self) -> None:
        world, step_m = self.world, self.step
        self.version = world.version
        self.clear = world.clearance_at(self.xy)
        ok = self.clear >= self.clearance_m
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
            cost = w * step_m * (1.0 + self.wall_cost / np.minimum(self.clear[a[keep]], self.clear[b[keep]]))
            rows.append(a[keep]); cols.append(b[keep]); wts.append(cost)
        r, c, wt = np.concatenate(rows), np.concatenate(cols), np.concatenate(wts)
        n = ok.size
        self.graph = coo_matrix((np.concatenate((wt, wt)), (np.concatenate((r, c)), np.concatenate((c, r)))),
                                shape=(n, n)).tocsr()
        self.ok = ok

    def _fresh(self) -> None:
        if self.version != self.world.version:
            self._build()

    def nearest_cell(self, xy) -> int:
        self._fresh()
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

    def distances(self, a) -> np.ndarray:
        """Path cost from point a to every cell (inf where unreachable)."""
        return dijkstra(self.graph, indices=self.nearest_cell(a))

    def reachable(self, a) -> np.ndarray:
        """Mask over planner cells reachable from point a."""
        return np.isfinite(self.distances(a))

    def room_goal(self, room_outline: np.ndarray) -> np.ndarray:
        """The most open planner cell inside a room polygon."""
        from matplotlib.path import Path as Polygon

        self._fresh()
        inside = Polygon(room_outline).contains_points(self.xy) & self.ok
        if not inside.any():
            raise ValueError("room has no cell the robot can stand in")
        i = np.flatnonzero(inside)
        return self.xy[i[np.argmax(self.clear[i])]]


# ------------------------------------------------------------------ policies
def guarded(world: World, pose: np.ndarray, v: float, w: float, dt: float, margin_m: float,
            substeps: int = 1) -> float:
    """The speed to send: v, or 0 (turn on the spot) when the step would end closer than
    margin_m to a wall."""
    if v and world.clearance_at(unicycle_step(pose, v, w, dt, substeps)[:2]) < margin_m:
        return 0.0
    return v


class PurePursuit:
    """Follow waypoints (K x 2) by pure pursuit: steer to the point `lookahead_m` along the path
    beyond the progress made so far; slow down in sharp turns and near the end."""

    def __init__(self, waypoints: np.ndarray, speed_mps: float = 0.3, lookahead_m: float = 0.6,
                 max_turn_rps: float = 1.0):
        self.waypoints = np.asarray(waypoints, float)
        self.speed_mps = speed_mps
        self.lookahead_m = lookahead_m
        self.max_turn_rps = max_turn_rps
        seg = np.linalg.norm(np.diff(self.waypoints, axis=0), axis=1)
        self.arc_ = np.concatenate(([0.0], np.cumsum(seg)))
        self.progress_m_ = 0.0

    def __call__(self, pose: np.ndarray, dt: float) -> tuple[float, float] | None:
        """(v, w) for this step, or None once the end is reached."""
        wp, arc = self.waypoints, self.arc_
        total = arc[-1]
        # progress along the path: nearest waypoint ahead of the last progress point
        window = np.flatnonzero((arc >= self.progress_m_ - 0.2) & (arc <= self.progress_m_ + 2.0))
        j = window[np.argmin(np.linalg.norm(wp[window] - pose[:2], axis=1))]
        self.progress_m_ = max(self.progress_m_, arc[j])
        if total - self.progress_m_ < 0.1 and np.linalg.norm(wp[-1] - pose[:2]) < 0.15:
            return None
        target = wp[min(np.searchsorted(arc, self.progress_m_ + self.lookahead_m), len(arc) - 1)]
        bearing = math.atan2(target[1] - pose[1], target[0] - pose[0])
        err = wrap_angle(bearing - pose[2])
        turn = float(np.clip(err / dt, -self.max_turn_rps, self.max_turn_rps))
        v = self.speed_mps * max(0.15, math.cos(err)) if abs(err) < 1.2 else 0.05
        v = min(v, max(0.05, np.linalg.norm(wp[-1] - pose[:2]) / dt))
        return v, turn


class WallFollower:
    """Follow the wall on one side at about `distance_m`, steering along the clearance field's
    level line and turning away when the way ahead closes."""

    def __init__(self, world: World, distance_m: float = 0.6, speed_mps: float = 0.3, side: str = "right"):
        if side not in ("left", "right"):
            raise ValueError(f"side must be left or right, got {side!r}")
        self.world = world
        self.distance_m = distance_m
        self.speed_mps = speed_mps
        self.side = side

    def __call__(self, pose: np.ndarray, dt: float) -> tuple[float, float]:
        world = self.world
        sign = -1.0 if self.side == "right" else 1.0
        h = world.resolution * 2
        x, y = pose[:2]
        gx = (world.clearance_at((x + h, y)) - world.clearance_at((x - h, y))) / (2 * h)
        gy = (world.clearance_at((x, y + h)) - world.clearance_at((x, y - h))) / (2 * h)
        c = float(world.clearance_at((x, y)))
        # tangent of the level line, wall on the chosen side, plus a pull to the wanted distance
        tx, ty = -sign * gy, sign * gx
        k = float(np.clip((self.distance_m - c) * 2.0, -1.0, 1.0))
        dx, dy = tx + k * gx, ty + k * gy
        desired = math.atan2(dy, dx) if (dx or dy) else pose[2]
        ahead = world.clearance_at((x + 0.4 * math.cos(pose[2]), y + 0.4 * math.sin(pose[2])))
        if ahead < 0.3:
            desired = pose[2] - sign * 1.0  # corner: turn away from the wall
        err = wrap_angle(desired - pose[2])
        turn = float(np.clip(err / dt, -1.0, 1.0))
        return self.speed_mps * max(0.15, math.cos(err)), turn


class Wanderer:
    """Obstacle avoidance: drive ahead with a random turn, veer to the more open side when the
    way closes."""

    def __init__(self, world: World, speed_mps: float = 0.3, seed: int = 0):
        self.world = world
        self.speed_mps = speed_mps
        self.rng = np.random.default_rng(seed)

    def __call__(self, pose: np.ndarray, dt: float) -> tuple[float, float]:
        x, y, th = pose
        probe = [self.world.clearance_at((x + 0.6 * math.cos(th + a), y + 0.6 * math.sin(th + a)))
                 for a in (0.5, 0.0, -0.5)]
        turn = 0.3 * self.rng.standard_normal()
        v = self.speed_mps
        if probe[1] < 0.4:
            turn = 1.0 if probe[0] > probe[2] else -1.0
            v = 0.05
        return v, turn


def run_policy(world: World, start, policy, n_steps: int, rate_hz: float = 5.0, margin_m: float = 0.15,
               substeps: int = 1) -> np.ndarray:
    """Poses (at most n_steps + 1 x 3) of a sensorless robot driven by `policy(pose, dt)` from
    `start`; a step that would end within margin_m of a wall turns on the spot instead. Stops
    early when the policy returns None."""
    dt = 1.0 / rate_hz
    robot = Robot(world, start, camera=None, laser=None, radius_m=0.0, substeps=substeps)
    out = [robot.pose_.copy()]
    for _ in range(n_steps):
        cmd = policy(robot.pose_, dt)
        if cmd is None:
            break
        v, w = cmd
        robot.move(guarded(world, robot.pose_, v, w, dt, margin_m, substeps), w, dt)
        out.append(robot.pose_.copy())
    return np.array(out)


# ------------------------------------------------------------------ driving
def drive_path(world: World, waypoints: np.ndarray, start_heading: float = 0.0, speed_mps: float = 0.3,
               rate_hz: float = 5.0, lookahead_m: float = 0.6, max_turn_rps: float = 1.0) -> np.ndarray:
    """Poses of a differential-drive robot following waypoints by pure pursuit (N x 3)."""
    dt = 1.0 / rate_hz
    waypoints = np.asarray(waypoints, float)
    total = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(waypoints, axis=0), axis=1))))[-1]
    budget = int(20 * total / (0.05 * dt) / 20) + 200
    start = np.array([waypoints[0, 0], waypoints[0, 1], start_heading], float)
    policy = PurePursuit(waypoints, speed_mps, lookahead_m, max_turn_rps)
    return run_policy(world, start, policy, budget, rate_hz, margin_m=0.12, substeps=4)


def tour(world: World, laps: int = 1, seed: int = 0, speed_mps: float = 0.3, rate_hz: float = 5.0,
         planner: GridPlanner | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Visit every room in turn, `laps` times (the same order each lap). Returns times, poses."""
    planner = planner or GridPlanner(world)
    rng = np.random.default_rng(seed)
    goals = [planner.room_goal(r.outline) for r in world.rooms]
    order = sorted(range(len(goals)), key=lambda i: (goals[i][0], goals[i][1]))
    if rng.random() < 0.5:
        order = order[::-1]
    route = [goals[i] for i in order]
    return drive_route(world, planner, route + [route[0]], laps, speed_mps, rate_hz)


def drive_route(world, planner, route, laps: int, speed_mps: float, rate_hz: float):
    """(times, poses) of driving the planner's paths between consecutive points of `route`, `laps`
    times over, each leg starting where the last one ended."""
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
    """Follow the wall on one side at about `distance_m` (`WallFollower`)."""
    poses = run_policy(world, start, WallFollower(world, distance_m, speed_mps, side), n_frames - 1, rate_hz)
    return np.arange(len(poses)) / rate_hz, poses


def wander(world: World, start: np.ndarray, n_frames: int, seed: int = 0, speed_mps: float = 0.3,
           rate_hz: float = 5.0) -> tuple[np.ndarray, np.ndarray]:
    """Obstacle avoidance: drive ahead, veer to the more open side when the way closes (`Wanderer`)."""
    poses = run_policy(world, start, Wanderer(world, speed_mps, seed), n_frames - 1, rate_hz)
    return np.arange(len(poses)) / rate_hz, poses
