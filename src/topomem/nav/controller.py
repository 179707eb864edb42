"""Closed-loop navigation on the memory: drive to a goal, relocalizing every frame.

`Controller(memory, goal)` is called with each frame the robot senses and answers a velocity
command (v, w). Each frame it

1. relocalizes: `Memory.localize(features, odometry, odometry=True)` (the particle localizer on
   the learned map) gives the pose estimate and the region label (the semantic winner). With
   `dead_reckoning` on, it steers by that estimate only while the localizer says `localized`,
   and otherwise by the wheel odometry since the last localized frame (or the known start),
   composed onto the pose of that frame (off by default: at odometry noise 1 it lost more tasks
   on development buildings than it won);
2. reads the region's `Behaviour` (`nav.behaviours`): speed, lookahead, berth, wall following;
3. follows the plan (`nav.plan`): the plan's places, in order, are where the playback of its
   links' actions lands; the controller steers at the point `lookahead_m` further along that
   polyline from where the estimate projects on it (pure pursuit in the map frame), so every
   frame's relocalization corrects the playback;
4. checks the way with the laser: the free distance of a tube as wide as the body and the berth
   along candidate headings; it takes the free heading nearest the wanted one and slows for what
   is ahead; in corridors it keeps to the middle between the side walls. Once it turns aside
   (or on the spot) one way it keeps to that side until the way it wants is free again, so a
   robot facing a wall does not swing left and right for ever;
5. replans when it was lost (`lost_frames_replan` frames not localized) and finds itself again, when the estimate strays more than
   `off_route_m` from the route, or when the way is blocked (no progress along the route for
   `stuck_s`): the plan's edges near what the laser sees ahead are then left out;
6. stops inside the goal: within `goal_radius_m` of the goal place, chosen among the places of
   the goal label as the nearest by route of those at least `goal_depth_m` from any place of
   another label (deep in the room, not at its door).

It reads only what a robot has: the frame's odometry, laser and camera, and the memory. The
frame's true pose and label are never read (a test hands it frames whose pose is NaN).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from topomem.slam.geometry import compose, relative_pose, wrap_angle
from topomem.nav.behaviours import Behaviour, BehaviourTable
from topomem.nav.planner import DEFAULT_UNDRIVEN_PENALTY, Plan, as_goal, place_graph, plan

N_HEADINGS = 37  # candidate headings over the laser's front half, 5 degrees apart


@dataclass
class Step:
    """What the controller did on one frame (its log)."""

    estimate: np.ndarray  # (x, y, heading) map frame
    label: str | None
    behaviour: str
    v: float
    w: float
    localized: bool
    event: str | None = None  # "plan", "replan: ...", "arrived", "failed: ..."


@dataclass
class Status:
    arrived: bool = False
    failed: str | None = None
    replans: int = 0
    reasons: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class DriveParams:
    """How the controller drives (the `Controller` docstring says what each means); any of them may
    also be given to `Controller` by name."""

    radius_m: float = 0.1
    rate_hz: float = 5.0
    laser_angles: object = None
    laser_max_m: float = 10.0
    off_route_m: float = 1.0
    stuck_s: float = 6.0
    goal_radius_m: float = 0.35
    goal_depth_m: float = 1.2
    max_turn_rps: float = 1.2
    undriven_penalty: float = DEFAULT_UNDRIVEN_PENALTY
    max_replans: int = 20
    lost_frames_replan: int = 10
    block_tol_m: float = 0.15
    block_points: int = 8
    cooldown_s: float = 10.0
    memory_laser: bool = True
    dead_reckoning: bool = False
    aside_s: float = 20.0


class Controller:
    """Drive a robot to `goal` (a label, a place id, (x, y), or text as `nav.parse_goal`) on a
    learned `memory`. Call `start()` once the robot stands at its start (the memory's recurrent
    context restarts and the localizer takes the first odometry pose as the map pose: a known
    start), then `controller(frame) -> (v, w)` on every frame until `done`.

    featurizer: frame -> features as the map was learned (`metrics.Featurizer` with the map's
    seed). behaviours: a `BehaviourTable` (default: corridors fast with wall following, rooms
    slow with obstacle avoidance). radius_m: the body. rate_hz: the frame rate (for the turn
    rate). laser_angles: beam angles relative to the heading (rad); laser_max_m: the range.
    memory_laser: whether the scans reach the memory (False: camera and wheels alone place the robot;
    the laser still checks the way ahead). dead_reckoning: while the localizer is not localized,
    steer by the odometry since its last localized frame (False: by its estimate, localized or not).
    aside_s: how long a turn aside keeps to its side before the robot may turn back."""

    def __init__(self, memory, goal, featurizer, behaviours: BehaviourTable | None = None,
                 params: DriveParams | None = None, **settings):
        p = DriveParams(**settings) if params is None else dataclasses.replace(params, **settings)
        self.memory = memory
        self.goal = as_goal(goal)
        self.featurizer = featurizer
        self.behaviours = behaviours or BehaviourTable()
        for f in dataclasses.fields(DriveParams):  # (read as attributes: self.radius_m, ...)
            setattr(self, f.name, getattr(p, f.name))
        if p.laser_angles is None:
            from topomem.sim.sensors import Laser

            self.laser_angles = Laser().angles
        self.laser_angles = np.asarray(self.laser_angles, float)
        self.memory_laser = bool(p.memory_laser)  # False: the memory never sees a scan (--sensors camera)
        self.dead_reckoning = bool(p.dead_reckoning)
        # candidate headings and the beams' unit vectors, fixed: per frame one (beams x headings) pass
        self._phi = np.linspace(-math.pi / 2, math.pi / 2, N_HEADINGS)
        self._cos_b, self._sin_b = np.cos(self.laser_angles), np.sin(self.laser_angles)
        self._left = self.laser_angles > math.radians(55)
        self._right = self.laser_angles < -math.radians(55)

    # ---------------------------------------------------------------- state
    def start(self) -> None:
        """Restart for a new drive: fresh recurrent context, the localizer starts at the first
        odometry pose, no plan yet."""
        self.memory.reset_context()
        self.status_ = Status()
        self.plan_: Plan | None = None
        self.plans_: list[np.ndarray] = []  # every route driven at, as polylines (map frame)
        self.route_ = np.zeros((0, 2))
        self.arc_ = np.zeros(1)
        self.progress_m_ = 0.0
        self.best_remaining_m_ = math.inf
        self.frames_since_progress_ = 0
        self.lost_frames_ = 0
        self.blocked_frames_ = 0
        self.blocked_replans_ = 0
        self.block_cooldown_ = 0
        self.last_free_m_ = math.inf
        self.was_localized_ = False
        self.avoid_: set[tuple[int, int]] = set()
        self.goal_xy_: np.ndarray | None = None
        self.log_: list[Step] = []
        self.estimate_ = None
        self.anchor_: tuple[np.ndarray, np.ndarray] | None = None  # (map pose, odometry pose) last trusted
        self.side_ = 0.0  # the side (+1 left, -1 right) a turn aside keeps to; 0: none
        self.aside_frames_ = 0  # frames since the turn aside began
        self.spin_ = 0.0  # the way a turn on the spot goes

    @property
    def done(self) -> bool:
        return self.status_.arrived or self.status_.failed is not None

    # ---------------------------------------------------------------- planning
    def _goal_place(self, graph, start: int) -> int | None:
        """The goal place: for a label, the nearest by route of the places deep in its region
        (places whose own label and whose region both carry it, when there are such; depth is
        the distance to the nearest place whose own label is another)."""
        mem, goal = self.memory, self.goal
        if goal["kind"] != "label":
            return None  # plan() resolves places and positions itself
        ids = mem.place_ids()
        region = mem.places_of(goal["label"])
        own = mem.places_of(goal["label"], by="place")
        both = np.intersect1d(region, own)
        mine = both if both.size else region
        if mine.size == 0:
            return None
        xy = mem.place_positions()
        rows = np.searchsorted(ids, mine)
        others = np.setdiff1d(np.arange(ids.size), np.searchsorted(ids, np.union1d(own, mine)))
        if others.size:
            from scipy.spatial import cKDTree

            depth = cKDTree(xy[others]).query(xy[rows])[0]
        else:
            depth = np.full(rows.size, math.inf)
        import networkx as nx

        dist = nx.single_source_dijkstra_path_length(graph, start, weight="cost")
        reach = np.array([dist.get(int(p), math.inf) for p in mine])
        if not np.isfinite(reach).any():
            return None
        deep = depth >= min(self.goal_depth_m, float(np.max(depth[np.isfinite(reach)])))
        cand = np.flatnonzero(deep & np.isfinite(reach))
        return int(mine[cand[np.argmin(reach[cand])]])

    def _replan(self, pose: np.ndarray, why: str) -> bool:
        mem = self.memory
        graph = place_graph(mem, self.undriven_penalty, self.avoid_)
        result = None
        # from the nearest places (the nearest may sit at a way now left out)
        ids = mem.place_ids()
        d = np.linalg.norm(mem.place_positions() - pose[:2], axis=1)
        for s in ids[np.argsort(d, kind="stable")[:6]].tolist():
            if s not in graph:
                continue
            target = self._goal_place(graph, s)
            result = plan(mem, target if target is not None else self.goal, start=s, graph=graph)
            if result.ok:
                break
        if (result is None or not result.ok) and self.avoid_:
            # what blocked may have been a mistake: try every way again, and trust the laser's
            # block test again only after a while
            self.avoid_.clear()
            self.block_cooldown_ = int(self.cooldown_s * self.rate_hz)
            return self._replan(pose, why + " (forgetting the blocked ways)")
        if result is None or not result.ok:
            self.status_.failed = f"no route: {result.reason if result else 'no place near the estimate'}"
            return False
        if self.plan_ is not None:
            self.status_.replans += 1
            self.status_.reasons.append(why)
        self.plan_ = result
        route = np.vstack((pose[:2], mem.place_positions(result.path)))
        self.route_ = route
        self.arc_ = np.concatenate(([0.0], np.cumsum(np.linalg.norm(np.diff(route, axis=0), axis=1))))
        self.progress_m_ = 0.0
        self.best_remaining_m_ = math.inf
        self.frames_since_progress_ = 0
        self.goal_xy_ = route[-1]
        self.plans_.append(route.copy())
        return True

    def _project(self, xy: np.ndarray) -> tuple[float, float]:
        """(arc length of the nearest route point in a window ahead of the progress, distance)."""
        a, b = self.route_[:-1], self.route_[1:]
        s0 = self.arc_[:-1]
        win = np.flatnonzero((self.arc_[1:] >= self.progress_m_ - 0.5) & (s0 <= self.progress_m_ + 3.0))
        if win.size == 0:
            win = np.arange(len(a))
        a, b, s0 = a[win], b[win], s0[win]
        d = b - a
        L2 = np.maximum((d * d).sum(1), 1e-12)
        t = np.clip(((xy - a) * d).sum(1) / L2, 0.0, 1.0)
        p = a + t[:, None] * d
        dist = np.linalg.norm(p - xy, axis=1)
        k = int(np.argmin(dist))
        return float(s0[k] + t[k] * math.sqrt(L2[k])), float(dist[k])

    def _point_at(self, s: float) -> np.ndarray:
        s = min(max(s, 0.0), self.arc_[-1])
        k = int(np.clip(np.searchsorted(self.arc_, s) - 1, 0, len(self.route_) - 2))
        seg = self.arc_[k + 1] - self.arc_[k]
        t = 0.0 if seg <= 0 else (s - self.arc_[k]) / seg
        return self.route_[k] + t * (self.route_[k + 1] - self.route_[k])

    # ---------------------------------------------------------------- the laser
    def _free(self, scan: np.ndarray, half_width: float, phi: np.ndarray) -> np.ndarray:
        """Free distance (m) along each relative heading phi of a tube of that half width."""
        valid = scan < self.laser_max_m - 0.05
        px, py = scan[valid] * self._cos_b[valid], scan[valid] * self._sin_b[valid]
        c, s = np.cos(phi), np.sin(phi)
        along = px[:, None] * c[None, :] + py[:, None] * s[None, :]
        lat = np.abs(-px[:, None] * s[None, :] + py[:, None] * c[None, :])
        hit = (lat < half_width) & (along > 0)
        return np.where(hit, along, self.laser_max_m).min(axis=0) if px.size else np.full(phi.shape, self.laser_max_m)

    def _points(self, pose: np.ndarray, scan: np.ndarray, max_m: float) -> np.ndarray:
        """The laser's returns nearer than max_m, in the map frame through the estimate (P x 2)."""
        near = scan < min(max_m, self.laser_max_m - 0.05)
        ang = pose[2] + self.laser_angles[near]
        return pose[:2] + scan[near, None] * np.column_stack((np.cos(ang), np.sin(ang)))

    def _route_blockers(self, pose: np.ndarray, scan: np.ndarray, tol_m: float) -> np.ndarray:
        """The laser returns (map frame, within 2.5 m) that shut the route ahead (its next 2.5 m
        from the progress): within tol_m of it on both sides, at least 3 a side, as a wall
        across the way has; a wall the route passes close to lies on one side only."""
        pts = self._points(pose, scan, 2.5)
        s0, s1 = self.arc_[:-1], self.arc_[1:]
        ahead = np.flatnonzero((s1 >= self.progress_m_) & (s0 <= self.progress_m_ + 2.5))
        if pts.size == 0 or ahead.size == 0:
            return np.zeros((0, 2))
        a, b = self.route_[ahead], self.route_[ahead + 1]
        dist = _segment_distance(pts, a, b)
        k = dist.argmin(axis=1)
        near = dist[np.arange(len(pts)), k] < tol_m
        d = b[k] - a[k]
        side = np.sign(d[:, 0] * (pts[:, 1] - a[k, 1]) - d[:, 1] * (pts[:, 0] - a[k, 0]))
        if np.count_nonzero(near & (side > 0)) < 3 or np.count_nonzero(near & (side < 0)) < 3:
            return np.zeros((0, 2))
        return pts[near]

    def _edges_near(self, pts: np.ndarray, pose: np.ndarray) -> set[tuple[int, int]]:
        """The map's edges (GWR edges and driven links) passing within the body and 0.15 m of
        any of the points: the ways through what the laser saw."""
        if pts.size == 0:
            return set()
        mem = self.memory
        edges, links = mem.edges(), mem.links()
        pairs = np.unique(np.concatenate((edges, np.sort(links, axis=1))) if links.size else edges, axis=0)
        if pairs.size == 0:
            return set()
        ids, xy = mem.place_ids(), mem.place_positions()
        a, b = xy[np.searchsorted(ids, pairs[:, 0])], xy[np.searchsorted(ids, pairs[:, 1])]
        close = np.minimum(np.linalg.norm(a - pose[:2], axis=1), np.linalg.norm(b - pose[:2], axis=1)) < 4.0
        pairs, a, b = pairs[close], a[close], b[close]
        if pairs.size == 0:
            return set()
        dist = _segment_distance(pts, a, b).min(axis=0)
        return {(int(x), int(y)) for x, y in pairs[dist < self.radius_m + 0.15]}

    # ---------------------------------------------------------------- one frame
    def __call__(self, frame) -> tuple[float, float]:
        """The command (v m/s, w rad/s) for this frame. Reads frame.odometry, frame.laser and the
        features of frame.image/laser; nothing else of it."""
        if self.done:
            return 0.0, 0.0
        mem = self.memory
        f = self.featurizer.batch([frame])[0]
        odo = frame.odometry
        # scan odometry and the laser field; with memory_laser off the camera and wheels alone
        est = mem.localize(f, odo[:2], float(odo[2]), odometry=True,
                           laser=frame.laser if self.memory_laser else None)
        self.estimate_ = est
        pose = self._pose(est, odo)
        beh = self.behaviours(est.region_label)  # region behaviours: the semantic winner
        event = None
        if self.plan_ is None:
            if not self._replan(pose, "start"):
                return self._log(pose, est, beh, 0.0, 0.0, "failed: " + self.status_.failed)
            event = "plan"
        # lost and found again: the route may be far behind
        if not est.localized:
            self.lost_frames_ += 1 if self.was_localized_ else 0
        else:
            self.was_localized_ = True
            if self.lost_frames_ >= self.lost_frames_replan:
                self._replan(pose, "relocalized after being lost")
                event = "replan: lost"
            self.lost_frames_ = 0
        if self.goal_xy_ is not None and np.linalg.norm(pose[:2] - self.goal_xy_) < self.goal_radius_m:
            self.status_.arrived = True
            return self._log(pose, est, beh, 0.0, 0.0, "arrived")
        s, off = self._project(pose[:2])
        if off > self.off_route_m and est.localized:
            self._replan(pose, f"off route by {off:.2f} m")
            event = "replan: off route"
            s, off = self._project(pose[:2])
        self.progress_m_ = max(self.progress_m_, s)
        remaining = self.arc_[-1] - self.progress_m_ + off
        if remaining < self.best_remaining_m_ - 0.1:
            self.best_remaining_m_ = remaining
            self.frames_since_progress_ = 0
        else:
            self.frames_since_progress_ += 1
        scan = np.asarray(frame.laser, float)
        # the laser sees the way ahead shut (many returns on the route itself, several frames)
        self.block_cooldown_ = max(0, self.block_cooldown_ - 1)
        # only when the way to the lookahead point is obstructed within 1 m (the robot is held up)
        test = est.localized and self.block_cooldown_ == 0 and self.last_free_m_ < 1.0
        blockers = self._route_blockers(pose, scan, self.block_tol_m) if test else np.zeros((0, 2))
        self.blocked_frames_ = self.blocked_frames_ + 1 if len(blockers) >= self.block_points else 0
        why = None
        if self.blocked_frames_ >= 3:
            self.blocked_frames_ = 0
            self.avoid_ |= self._edges_near(blockers, pose)
            why, still = "the laser sees the route ahead shut", "still"
        elif self.frames_since_progress_ > self.stuck_s * self.rate_hz:
            # no progress for long: leave out the ways near what stands around the route ahead
            self.avoid_ |= self._edges_near(self._route_blockers(pose, scan, 0.35), pose)
            why, still = "no progress along the route", "no progress"
        if why is not None:
            self.blocked_replans_ += 1
            if self.blocked_replans_ > self.max_replans:
                self.status_.failed = f"blocked: {still} after {self.max_replans} replans for a blocked way"
                return self._log(pose, est, beh, 0.0, 0.0, "failed: blocked")
            if not self._replan(pose, "blocked: " + why):
                return self._log(pose, est, beh, 0.0, 0.0, "failed: " + self.status_.failed)
            event = "replan: blocked"
            s, off = self._project(pose[:2])
        target = self._point_at(s + beh.lookahead_m)
        to_goal = float(np.linalg.norm(self.goal_xy_ - pose[:2]))
        want = wrap_angle(math.atan2(target[1] - pose[1], target[0] - pose[0]) - pose[2])
        half = self.radius_m + beh.clearance_m
        if beh.wall_following and abs(want) < 0.6:
            left = scan[self._left].min() if self._left.any() else self.laser_max_m
            right = scan[self._right].min() if self._right.any() else self.laser_max_m
            if left < 1.5 and right < 1.5:  # between two walls: keep to the middle
                want += float(np.clip(0.4 * (left - right), -0.25, 0.25))
        v, w = self._command(scan, want, half, beh, to_goal, est.localized)
        return self._log(pose, est, beh, v, w, event)

    def _pose(self, est, odo) -> np.ndarray:
        """The pose to steer by: the estimate when localized (it becomes the anchor), else the
        odometry since the anchor composed onto it (the first frame anchors at the estimate: the
        known start)."""
        pose = np.asarray(est.pose, float)
        odo = np.asarray(odo, float)
        if not self.dead_reckoning:
            return pose
        if est.localized or self.anchor_ is None:
            self.anchor_ = (pose.copy(), odo.copy())
            return pose
        at, odo0 = self.anchor_
        return compose(at, relative_pose(odo0, odo))

    def _command(self, scan, want: float, half: float, beh: Behaviour, to_goal: float, localized: bool):
        dt = 1.0 / self.rate_hz
        behind = abs(want) > math.pi / 2
        if behind and not self.side_:  # the way lies behind: turn on the spot
            self.last_free_m_ = math.inf
            # nearly straight behind, the sign of `want` flips with every wobble of the estimate:
            # keep turning the way the turn began
            if not (self.spin_ and abs(want) > math.pi - 0.6):
                self.spin_ = math.copysign(1.0, want)
            return 0.0, self.spin_ * self.max_turn_rps
        self.spin_ = 0.0
        aim = float(np.clip(want, -math.pi / 2, math.pi / 2))
        free = self._free(scan, half, self._phi)
        need = min(0.8, to_goal + 0.1)
        at_want = float(self._free(scan, half, np.array([aim]))[0])
        self.last_free_m_ = at_want
        heading = aim
        if at_want < need or behind:
            # turned aside: keep to that side (the obstacle on the other), even once the way
            # lies behind, until the way wanted is free again or the turn has lasted too long
            self.aside_frames_ += 1
            if self.aside_frames_ > self.aside_s * self.rate_hz:
                self.side_, self.aside_frames_ = 0.0, 0
            ok = free >= need
            if not ok.any():
                ok = free >= free.max() - 1e-9
            cand = np.flatnonzero(ok)
            if self.side_:
                same = cand[self._phi[cand] * self.side_ >= 0]
                if same.size:
                    cand = same
                else:  # no way on that side: turn on further the same way rather than back
                    return 0.0, self.side_ * self.max_turn_rps
            heading = float(self._phi[cand[np.argmin(np.abs(self._phi[cand] - aim))]])
            if heading:
                self.side_ = math.copysign(1.0, heading)
        else:
            self.side_, self.aside_frames_ = 0.0, 0
        w = float(np.clip(heading / dt, -self.max_turn_rps, self.max_turn_rps))
        v = beh.speed_mps * max(0.0, math.cos(heading)) ** 2 if abs(heading) < 1.2 else 0.0
        if not localized:
            v *= 0.5
        v = min(v, max(0.05, to_goal / 1.0))
        # the motion goes along the heading after this step's turn: that way must be free
        ahead = float(self._free(scan, self.radius_m + 0.05, np.array([w * dt]))[0])
        v = min(v, max(0.0, (ahead - self.radius_m - 0.05) / (2 * dt)))
        return v, w

    def _log(self, pose, est, beh, v, w, event):
        self.log_.append(Step(pose.copy(), est.region_label, beh.name, float(v), float(w), bool(est.localized), event))
        return float(v), float(w)


def _segment_distance(pts: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance (P x S) from each point to each segment a -> b."""
    d = b - a
    L2 = np.maximum((d * d).sum(1), 1e-12)
    t = np.clip(((pts[:, None, :] - a[None]) * d[None]).sum(2) / L2[None], 0.0, 1.0)
    q = a[None] + t[..., None] * d[None]
    return np.linalg.norm(q - pts[:, None, :], axis=2)
