"""The lifelong experiment's tours: the world a WORLD argument names, and the path, labels and bumps of
each lap through it (`topomem.eval.lifelong`). Ground truth only: the memory never sees these poses."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from topomem.sim.changes import Change, grid_change, office_change
from topomem.sim.motion import GridPlanner, drive_path
from topomem.sim.world import World

BLOCKED_CLEARANCE_M = 0.2  # an old path this near a wall of the changed world goes through it
STOP_CLEARANCE_M = 0.3  # where the robot stops, meeting the wall
RATE_HZ = 5.0


@dataclass
class LapWorld:
    """A world and how a lap goes through it: a list of goals (office) or a recorded path (COLD)."""

    world: World
    planner: GridPlanner
    goals: list[np.ndarray] | None = None
    recorded: np.ndarray | None = None  # N x 3 world-frame poses of the recorded run
    recorded_labels: list[str] | None = None


def open_world(spec: str):
    """(world, change function, recorded poses, recorded labels) of a WORLD argument."""
    if spec.startswith("sim:building"):
        from topomem.io.datasets.sources import open_building

        # a building's laps are --laps
        return open_building(spec, allowed=("seed", "rooms"))[0], office_change, None, None
    if spec.startswith("sim:"):
        parts = spec.split(":")
        if len(parts) < 2 or parts[1] != "office":
            raise ValueError(f"unknown simulated world {spec!r}: the simulated ones are sim:office[:seed=N] and "
                             f"sim:building:seed=N[:rooms=R]")
        seed = 0
        for p in parts[2:]:
            k, _, v = p.partition("=")
            if k != "seed" or not v.isdigit():
                raise ValueError(f"bad option {p!r} of {spec}: lifelong takes only seed=N (the laps are --laps)")
            seed = int(v)
        from topomem.sim.office import build_office

        return build_office(seed), office_change, None, None
    path = Path(spec)
    if not path.is_dir() or not (path / "places.lst").is_file():
        raise FileNotFoundError(f"WORLD {spec} is neither sim:office nor a COLD folder with places.lst")
    for need in ("map/map.yaml", "map/labels.json", "align.json"):
        if not (path / need).is_file():
            raise FileNotFoundError(f"COLD folder {path} has no {need}: lifelong drives its map")
    from topomem.slam.geometry import Rigid2D
    from topomem.sim.motion import read_places_lst
    from topomem.sim.world import load_ros_map

    world = load_ros_map(path / "map" / "map.yaml", path / "map" / "labels.json")
    _, raw, labels, _ = read_places_lst(path / "places.lst")
    align = Rigid2D.from_align_json(path / "align.json")
    world.anchor = align.inverse()  # the camera's textures live in the lab's shared frame
    poses = align.poses(raw)
    return world, grid_change, poses, labels


def blocked_at(world: World, path: np.ndarray, before: World) -> int:
    """Index of the first point of `path` that lies in reach of a wall of `world` that `before`
    did not have (a recorded path may pass near old walls), -1 if none."""
    near = world.clearance_at(path) < BLOCKED_CLEARANCE_M
    bad = np.flatnonzero(near & (before.clearance_at(path) >= BLOCKED_CLEARANCE_M))
    return int(bad[0]) if bad.size else -1


def lap_world(world: World, recorded, labels, goals=None) -> LapWorld:
    """A world with its planner, and its lap: the goals in a fixed order (simulated) or the recorded run."""
    planner = GridPlanner(world)
    if recorded is not None:
        return LapWorld(world, planner, recorded=recorded, recorded_labels=labels)
    if goals is None:
        goals = [planner.room_goal(r.outline) for r in world.rooms]
        goals = [goals[i] for i in sorted(range(len(goals)), key=lambda i: (goals[i][0], goals[i][1]))]
    return LapWorld(world, planner, goals=goals)


def drive(place: LapWorld, start: np.ndarray, goal: np.ndarray, old: LapWorld | None,
          pieces: list, bumps: list) -> np.ndarray:
    """Drive from `start` to `goal` in place.world; with `old`, first along the path planned on
    the old layout, up to where it meets the new wall (a bump), then replanned."""
    pose = start
    if old is not None:
        path = old.planner.path(pose[:2], goal)
        k = blocked_at(place.world, path, old.world)
        if k >= 0:
            stop = np.flatnonzero(place.world.clearance_at(path[: k + 1]) >= STOP_CLEARANCE_M)
            if stop.size and stop[-1] > 0:
                piece = drive_path(place.world, np.vstack((pose[:2], path[1 : stop[-1] + 1])), start_heading=pose[2],
                                   rate_hz=RATE_HZ)
                # face the way it meant to go, as it stops at the wall
                ahead = path[min(k + 2, len(path) - 1)] - piece[-1, :2]
                face = piece[-1].copy()
                face[2] = math.atan2(ahead[1], ahead[0])
                piece = np.vstack((piece, face))
                pieces.append(piece[1:])
                bumps.append(sum(len(p) for p in pieces) - 1)
                pose = piece[-1]
    path = place.planner.path(pose[:2], goal)
    piece = drive_path(place.world, np.vstack((pose[:2], path[1:])), start_heading=pose[2], rate_hz=RATE_HZ)
    pieces.append(piece[1:])
    return piece[-1]


class Tour:
    """A WORLD argument's world and its lap, and with `change_at=K` the changed world driven after
    lap K (`topomem.sim.changes`: the old route first, up to the new wall)."""

    def __init__(self, spec: str, change_at: int | None = None):
        world, change_fn, recorded, labels = open_world(spec)
        self.change_at = change_at
        self.before = lap_world(world, recorded, labels)
        self.after: LapWorld | None = None
        self.change: Change | None = None
        self.recorded_old: str | None = None  # (COLD) the changed room's name in the recorded labels
        if change_at is not None:
            changed, self.change = change_fn(world) if recorded is None else change_fn(world, recorded)
            self.after = lap_world(changed, recorded, labels, goals=self.before.goals)
            if recorded is not None:
                # the room's own name in the recorded labels: the commonest among its frames
                room = next(i for i, r in enumerate(changed.rooms) if r.label == self.change.new_label)
                inside = changed.room_index(recorded[:, :2]) == room
                names = [lab for lab, hit in zip(labels, inside.tolist()) if hit]
                self.recorded_old = max(sorted(set(names)), key=names.count)

    def lap(self, lap: int, pose: np.ndarray | None) -> tuple[np.ndarray, list[str | None], list[int], LapWorld]:
        """True poses, labels and bump frames (indices into the lap) of lap `lap` (1-based), starting
        where the last lap ended (`pose`, None on the first lap), and the world driven."""
        changed = self.change_at is not None and lap > self.change_at
        place = self.after if changed else self.before
        old = self.before if (changed and lap == self.change_at + 1) else None
        pieces: list[np.ndarray] = []
        bumps: list[int] = []
        if place.recorded is not None:
            rec = place.recorded
            labels: list[str | None] = []
            if pose is not None:
                # the drive from where the last lap ended back to the recorded start
                drive(place, pose, rec[0, :2], old, pieces, bumps)
                # off the recorded run no label is known (the map's polygons name rooms otherwise)
                labels += [None] * sum(len(piece) for piece in pieces)
            k = blocked_at(place.world, rec[:, :2], self.before.world) if changed else -1
            if k < 0:
                pieces.append(rec)
                labels += list(place.recorded_labels)
            else:
                # the recorded run goes through the closed doorway: it is driven up to there,
                # the robot meets the wall, and drives the rest planned from there
                stop = np.flatnonzero(place.world.clearance_at(rec[: k + 1, :2]) >= STOP_CLEARANCE_M)
                cut = int(stop[-1]) + 1 if stop.size else 1
                # it faces the way the recorded run went on, and meets the wall
                ahead = rec[min(k + 2, len(rec) - 1), :2] - rec[cut - 1, :2]
                face = rec[cut - 1].copy()
                face[2] = math.atan2(ahead[1], ahead[0])
                pieces.append(np.vstack((rec[:cut], face)))
                labels += list(place.recorded_labels[:cut]) + [place.recorded_labels[cut - 1]]
                n = sum(len(p) for p in pieces)
                bumps.append(n - 1)
                after = [p for p in range(cut, len(rec)) if place.world.clearance_at(rec[p, :2]) >= STOP_CLEARANCE_M
                         and place.planner.reachable(rec[cut - 1, :2])[place.planner.nearest_cell(rec[p, :2])]]
                if after:
                    drive(place, face, rec[after[0], :2], None, pieces, bumps)
                    labels += [None] * (sum(len(p) for p in pieces) - n)
                    pieces.append(rec[after[0]:])
                    labels += list(place.recorded_labels[after[0]:])
            poses = np.vstack(pieces)
            if changed:  # the recorded labels know the room by its old use
                labels = [self.change.new_label if lab == self.recorded_old else lab for lab in labels]
            return poses, labels, bumps, place
        goals = place.goals
        if pose is None:
            pose = np.array([goals[0][0], goals[0][1], 0.0])
            pieces.append(pose[None, :])
        for g in goals[1:] + goals[:1]:
            pose = drive(place, pose, g, old, pieces, bumps)
        poses = np.vstack(pieces)
        labels = [place.world.label_at(p[:2]) for p in poses]
        return poses, labels, bumps, place

