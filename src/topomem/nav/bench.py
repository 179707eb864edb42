"""Closed-loop navigation tasks: learn a world from an exploration run, then drive seeded tasks.

`learn_world(spec)` maps the world from its exploration run (the built-in office's tour; a COLD
folder's recorded trajectory through its map, in the map's frame) the way `topomem map` does:
the recorded pose, the simulated camera. `run_task` puts a `sim.Robot` at a start pose, hands
its frames to a `Controller` and scores the drive against ground truth, which only the scoring
reads: whether the robot stopped inside a region of the goal label, how long it drove against
the shortest collision-free path to where it stopped, the collisions. `navigate_bench` runs N
seeded tasks (`topomem navigate-bench`).
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from topomem.nav.behaviours import BehaviourTable
from topomem.nav.controller import Controller

RATE_HZ = 5.0


@dataclass
class LearnedWorld:
    """A learned world: the memory, the simulator's world and what scoring needs."""

    name: str
    memory: object
    world: object  # sim.World, in the memory's frame
    featurizer: object
    explored: np.ndarray  # the exploration run's true poses (N x 3), for start poses and scoring
    labels: list  # their labels
    _tree: object = None
    camera: str = "easy"  # the simulated camera's mode (sim.Camera), for the tasks' robot too
    sensors: str | None = None  # what reached the memory while learning (topomem.io.sensing)

    def true_label(self, xy) -> str | None:
        """The ground-truth label at a point (scoring only): the room polygon's label where the
        world's rooms carry the memory's labels (the office), else the label of the nearest
        explored frame within 1 m (COLD, whose polygons name rooms differently)."""
        xy = np.asarray(xy, float)
        lab = self.world.label_at(xy)
        if lab is not None and lab in self.memory.label_names():
            return lab
        if self._tree is None:
            from scipy.spatial import cKDTree

            self._tree = cKDTree(self.explored[:, :2])
        d, i = self._tree.query(xy)
        return self.labels[int(i)] if d <= 1.0 else None


def learn_world(spec: str, seed: int = 0, progress=None, camera: str = "easy",
                sensors: str | None = None, features: str = "auto") -> LearnedWorld:
    """Learn `spec` (sim:office[:seed=K], sim:building:seed=N or a COLD folder with map/ and
    align.json) from its exploration run, seen through the camera mode `camera`. `sensors`:
    camera keeps every scan from the memory (topomem.io.sensing). `features`: eval.metrics.Featurizer's.
    FileNotFoundError / ValueError name what is wrong."""
    from topomem.io.sensing import with_sensors
    from topomem.sim.sensors import CAMERA_MODES, Camera
    from topomem.io.datasets import open_source
    from topomem.io.datasets.sources import Source
    from topomem.memory import Memory
    from topomem.eval.metrics import Featurizer, learn_pass
    from topomem.sim.motion import Rigid2D, read_places_lst
    from topomem.sim.stream import simulate
    from topomem.sim.world import load_ros_map

    if camera not in CAMERA_MODES:
        raise ValueError(f"unknown camera {camera!r}: use {', '.join(CAMERA_MODES)}")
    if spec.startswith("sim:"):
        source = open_source(spec, seed=seed, camera=camera)
    else:
        path = Path(spec)
        if not (path / "places.lst").is_file():
            raise FileNotFoundError(f"{spec} is not a COLD folder (no places.lst)")
        for need in ("map/map.yaml", "map/labels.json", "align.json"):
            if not (path / need).is_file():
                raise FileNotFoundError(f"COLD folder {spec} has no {need}: navigation needs its map")
        times, raw, labels, _ = read_places_lst(path / "places.lst")
        world = load_ros_map(path / "map" / "map.yaml", path / "map" / "labels.json")
        align = Rigid2D.from_align_json(path / "align.json")
        world.anchor = align.inverse()  # the camera's textures live in the lab's shared frame
        poses = align.poses(raw)
        # the robot drives in the map's frame, so the memory learns there too
        t = times - times[0]
        source = Source(f"{path.parent.name}/{path.name}", "cold", len(t),
                        lambda: simulate(world, t, poses, labels, camera=Camera(mode=camera), seed=seed), world, {})
    source, use = with_sensors(source, sensors)
    mem = Memory(seed=seed)
    featurizer = Featurizer(features, seed=mem.seed)
    learned = learn_pass(mem, source, featurizer, False, progress=progress)
    explored = np.array([r.pose for r in learned.records])
    labels = [r.label for r in learned.records]
    return LearnedWorld(source.name, mem, source.world, featurizer, explored, labels, camera=camera,
                        sensors=use.name or sensors)


@dataclass
class Task:
    start: np.ndarray  # true start pose (x, y, heading)
    goal: str  # a label of the memory


@dataclass
class Outcome:
    """How one task went (ground truth used here only)."""

    task: Task
    success: bool
    stopped: bool  # the controller said it arrived
    steps: int
    driven_m: float
    shortest_m: float | None  # shortest collision-free path from the start to where it stopped
    collisions: int
    replans: int
    controller_ms: list = field(default_factory=list)
    sim_ms: list = field(default_factory=list)
    truth: np.ndarray | None = None  # the driven poses
    routes: list = field(default_factory=list)  # the planned routes (map frame)
    behaviours: list = field(default_factory=list)  # per step
    reason: str | None = None
    replan_reasons: list = field(default_factory=list)


def make_tasks(w: LearnedWorld, n: int, seed: int, radius_m: float) -> list[Task]:
    """n seeded tasks: a start on the explored path (clear of walls) facing a random way, and a
    goal label other than the start's."""
    rng = np.random.Generator(np.random.PCG64([seed, 0x7A5C]))
    labels = [lab for lab in w.memory.label_names() if w.memory.places_of(lab).size]
    clear = w.world.clearance_at(w.explored[:, :2])
    ok = np.flatnonzero(clear >= radius_m + 0.25)
    tasks = []
    while len(tasks) < n:
        i = int(ok[rng.integers(ok.size)])
        here = w.true_label(w.explored[i, :2])
        goals = [lab for lab in labels if lab != here]
        goal = goals[int(rng.integers(len(goals)))]
        start = np.array([w.explored[i, 0], w.explored[i, 1], float(rng.uniform(-math.pi, math.pi))])
        tasks.append(Task(start, goal))
    return tasks


def shortest_path_m(world, a, b, radius_m: float) -> float | None:
    """Length of the shortest path from a to b keeping radius_m from walls: the grid's shortest
    path (`sim.GridPlanner`, no wall cost), pulled taut where the straight line is free."""
    gp = _grid(world, radius_m)
    try:
        pts = gp.path(a, b)
    except ValueError:
        return None
    pts = np.vstack((np.asarray(a, float)[:2], pts, np.asarray(b, float)[:2]))

    def free(p, q):
        n = max(2, int(math.ceil(np.linalg.norm(q - p) / 0.05)) + 1)
        s = p + np.linspace(0.0, 1.0, n)[:, None] * (q - p)
        return bool(np.all(world.clearance_at(s) >= radius_m))

    length, i = 0.0, 0
    while i < len(pts) - 1:
        j = i + 1
        while j + 1 < len(pts) and free(pts[i], pts[j + 1]):
            j += 1
        length += float(np.linalg.norm(pts[j] - pts[i]))
        i = j
    return length


_GRIDS: dict = {}


def _grid(world, radius_m):
    from topomem.sim.motion import GridPlanner

    key = (id(world), world.version, radius_m)
    if key not in _GRIDS:
        _GRIDS.clear()
        _GRIDS[key] = GridPlanner(world, clearance_m=radius_m, step_m=0.1, wall_cost=0.0)
    return _GRIDS[key]


def run_task(w: LearnedWorld, task: Task, odometry_noise: float = 0.0, seed: int = 0, radius_m: float = 0.1,
             behaviours: BehaviourTable | None = None, max_steps: int | None = None, change=None,
             keep_images: bool = False, sensors: str | None = None) -> Outcome:
    """Drive one task closed loop. `change(robot, step)` may alter the world while the robot
    runs (e.g. block a corridor at some step). The controller sees frames without their true
    pose and label. It drives on a copy of the memory (localizing moves its recurrent context
    and the localizer's random state), so a task's result does not depend on the tasks before.
    `sensors` (default: the world's, as learned): camera hands the memory no scan; the controller's
    own check of the way ahead still reads the range sensor (it keeps the body off walls; it never
    places the robot on the map)."""
    import copy

    from topomem.sim.robot import Robot
    from topomem.sim.sensors import Camera, Laser, Odometry

    world = w.world
    odo = Odometry.level(odometry_noise) if odometry_noise else Odometry()
    laser = Laser()
    robot = Robot(world, task.start, camera=Camera(mode=w.camera), laser=laser, odometry=odo, seed=seed,
                  radius_m=radius_m)
    ctl = Controller(copy.deepcopy(w.memory), {"kind": "label", "label": task.goal}, w.featurizer, behaviours=behaviours,
                     radius_m=radius_m, rate_hz=RATE_HZ, laser_angles=laser.angles, laser_max_m=laser.max_range_m,
                     memory_laser=(sensors or w.sensors) != "camera")
    ctl.start()
    if max_steps is None:
        max_steps = int(RATE_HZ * 240)
    dt = 1.0 / RATE_HZ
    truth = [robot.pose_.copy()]
    c_ms, s_ms = [], []
    t0 = time.perf_counter()
    frame = robot.frame()
    s_ms.append(1e3 * (time.perf_counter() - t0))
    step = 0
    while step < max_steps and not ctl.done:
        if change is not None:
            change(robot, step)
        blind = dataclasses.replace(frame, pose=np.full(3, np.nan), label=None)
        t1 = time.perf_counter()
        v, wz = ctl(blind)
        t2 = time.perf_counter()
        c_ms.append(1e3 * (t2 - t1))
        if ctl.done:
            break
        frame = robot.step(v, wz, dt)
        s_ms.append(1e3 * (time.perf_counter() - t2))
        truth.append(robot.pose_.copy())
        step += 1
    truth = np.array(truth)
    end = robot.pose_
    success = bool(ctl.status_.arrived and w.true_label(end[:2]) == task.goal)
    shortest = shortest_path_m(world, task.start[:2], end[:2], radius_m) if success else None
    reason = ctl.status_.failed or (None if ctl.status_.arrived else f"step budget ({max_steps}) spent")
    if ctl.status_.arrived and not success:
        reason = f"stopped in {w.true_label(end[:2])!r}, not {task.goal!r}"
    return Outcome(task, success, ctl.status_.arrived, step, robot.distance_m_, shortest, robot.collisions_,
                   ctl.status_.replans, c_ms, s_ms, truth, ctl.plans_, [s.behaviour for s in ctl.log_], reason,
                   list(ctl.status_.reasons))


def summarize(outcomes: list[Outcome]) -> dict:
    """success_rate, length_ratio (mean over successful tasks of driven / shortest), collisions,
    replans (totals), ms_per_step (the controller's median: features, localization, control)."""
    ok = [o for o in outcomes if o.success and o.shortest_m]
    ratios = [o.driven_m / o.shortest_m for o in ok if o.shortest_m > 0.05]
    c_ms = np.concatenate([o.controller_ms for o in outcomes]) if outcomes else np.zeros(0)
    s_ms = np.concatenate([o.sim_ms for o in outcomes]) if outcomes else np.zeros(0)
    return {
        "success_rate": float(np.mean([o.success for o in outcomes])) if outcomes else 0.0,
        "length_ratio": float(np.mean(ratios)) if ratios else None,
        "collisions": int(sum(o.collisions for o in outcomes)),
        "replans": int(sum(o.replans for o in outcomes)),
        "ms_per_step": float(np.median(c_ms)) if c_ms.size else None,
        "sim_ms_per_step": float(np.median(s_ms)) if s_ms.size else None,
        "tasks": len(outcomes),
        "steps": int(sum(o.steps for o in outcomes)),
        "failures": [{"task": i, "goal": o.task.goal, "reason": o.reason}
                     for i, o in enumerate(outcomes) if not o.success],
    }


def navigate_bench(spec: str, tasks: int, seed: int = 0, odometry_noise: float = 0.0, radius_m: float = 0.1,
                   behaviours: BehaviourTable | None = None, world: LearnedWorld | None = None,
                   progress=None, camera: str = "easy",
                   sensors: str | None = None) -> tuple[dict, list[Outcome], LearnedWorld]:
    """Learn `spec` through camera mode `camera` (or reuse `world`, which keeps its own), run
    `tasks` seeded tasks; (summary, outcomes, world). `sensors`: camera keeps every scan from the
    memory, learning and driving."""
    w = world or learn_world(spec, seed=0, camera=camera, sensors=sensors)
    outcomes = []
    for k, task in enumerate(make_tasks(w, tasks, seed, radius_m)):
        outcomes.append(run_task(w, task, odometry_noise, seed=seed * 1000 + k + 1, radius_m=radius_m,
                                 behaviours=behaviours, sensors=sensors))
        if progress:
            progress(1)
    out = summarize(outcomes)
    out.update({"world": w.name, "seed": seed, "odometry_noise": odometry_noise, "radius_m": radius_m,
                "camera": w.camera, "sensors": sensors or w.sensors})
    return out, outcomes, w


__all__ = ["learn_world", "make_tasks", "run_task", "summarize", "navigate_bench", "shortest_path_m",
           "Task", "Outcome", "LearnedWorld"]
