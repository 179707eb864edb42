"""Lifelong: the robot tours a world lap after lap, learning all the while, and scores itself after
each lap (issue 11, docs/lifelong.md).

The world is the built-in office (`sim:office`, `sim:office:seed=3`) or a COLD folder's occupancy
map along its recorded trajectory (a return drive closes each lap). The light cycles through the
conditions, one a lap; the odometry runs on across laps, so its drift accumulates. With
`change_at=K` the world is swapped after lap K for a variant (`topomem.sim.changes`): a doorway
walled up, a new one, a room put to a new use. On lap K + 1 the robot still drives its old route,
meets the new wall (its bumper tells the memory: `Memory.blocked_ahead`), and replans; later laps
follow the new layout.

Ground truth (true poses, room labels, the change) is used only to score: the memory sees the
features, the odometry (or the recorded pose when the noise is 0), the frame's label and the
bumper. Per frame results go to `frames.csv` as they are made; per lap a row goes to `laps.csv`;
what is kept in memory per frame is one lap's timing array, dropped when the lap ends.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from topomem.slam.geometry import compose, relative_pose
from topomem.memory import Memory
from topomem.params import ForgetParams, MemoryParams
from topomem.sim.changes import Change, distance_to_segment, grid_change, office_change
from topomem.sim.motion import GridPlanner, drive_path
from topomem.sim.sensors import CAMERA_MODES, CONDITIONS, Camera, Laser, Odometry, cast_rays, frame_rng
from topomem.sim.world import World

LASER = Laser()  # the simulator's scanner

LAP_COLUMNS = ["lap", "condition", "episodic_nodes", "semantic_nodes", "episodic_edges", "semantic_edges",
               "memory_bytes", "accuracy_0.1m", "accuracy_0.25m", "label_accuracy", "ms_per_frame_median",
               "ms_per_frame_p99", "label_accuracy_learning"]
FRAME_COLUMNS = ["lap", "frame", "time", "true_x", "true_y", "true_heading", "label", "episodic_node",
                 "predicted_label", "node_x", "node_y", "est_x", "est_y", "position_error_m", "pose_error_m",
                 "ms", "bump"]
STALE_M = 0.25  # a place within this distance of the walled-up doorway is a place of the closed passage
BLOCKED_CLEARANCE_M = 0.2  # an old path this near a wall of the changed world goes through it
STOP_CLEARANCE_M = 0.3  # where the robot stops, meeting the wall
RATE_HZ = 5.0
MAX_LAPS = 10_000


LIFELONG_RHO_LABEL = 1.0  # the EPMN's label test in the lifelong memory (docs/lifelong.md "Labels")


def lifelong_params(base: MemoryParams | None = None) -> MemoryParams:
    """The memory of the lifelong experiment: the given (default) parameters with forgetting on,
    the old-hit matching and the loop closure of mapping off, and the EPMN's label test (`LayerParams.rho_label`) at LIFELONG_RHO_LABEL unless the given
    parameters set one: a frame whose place names another room makes a place of its own, so
    places end at door lines and a room put to a new use gets places under its new name."""
    base = MemoryParams() if base is None else base
    ep = base.episodic
    if ep.rho_label == 0:
        ep = dataclasses.replace(ep, rho_label=LIFELONG_RHO_LABEL)
    # no matching against old laser hits (LocalizerParams.map_match) over many laps: with it and the
    # label test together the noise-1 office grew again after lap 18 (747 -> 795 places by lap 26,
    # docs/lifelong.md "Fourth session"); hits laid laps ago are also what a changed building makes stale
    # no loop closure either: closures that come late (the first at lap 22 of the noise-1 office)
    # re-solve the pose graph and move places that had settled; accuracy within 0.1 m then sank from
    # 0.963 (laps 11-20) to 0.806 (laps 91-100) and the regions and map bytes grew 1.20 x and 1.40 x
    # from lap 20 to 100; without: 0.950 and 0.955, 1.05 x and 1.05 x (docs/lifelong.md)
    loc = dataclasses.replace(base.localizer, map_match=False, loop_closure=False)
    return dataclasses.replace(base, episodic=ep, localizer=loc, forget=dataclasses.replace(base.forget, enabled=True))


def cheap_features(poses: np.ndarray, condition: str, seed: int = 0, dim: int = 64) -> np.ndarray:
    """A cheap deterministic stand-in for the camera (benchmarks, tests): seeded random Fourier
    features of the position (scale about 1 m) and heading, plus a fixed offset per light
    condition. N x dim, unit rows."""
    rng = np.random.Generator(np.random.PCG64([int(seed), 0xC0FFEE]))
    w = rng.normal(0.0, 1.0, (3, dim))
    b = rng.uniform(0.0, 2 * np.pi, dim)
    light = {c: rng.normal(0.0, 0.3 / math.sqrt(dim), dim) for c in CONDITIONS}
    p = np.asarray(poses, float).reshape(-1, 3)
    q = np.column_stack((p[:, 0], p[:, 1], 0.5 * np.sin(p[:, 2]))) @ w + b
    f = np.cos(q) + light[condition]
    f = np.column_stack((f, 0.5 * np.cos(p[:, 2]), 0.5 * np.sin(p[:, 2])))
    return f / np.linalg.norm(f, axis=1, keepdims=True)


# ------------------------------------------------------------------ worlds and laps
@dataclass
class _Place:
    """A world and how a lap goes through it: a list of goals (office) or a recorded path (COLD)."""

    world: World
    planner: GridPlanner
    goals: list[np.ndarray] | None = None
    recorded: np.ndarray | None = None  # N x 3 world-frame poses of the recorded run
    recorded_labels: list[str] | None = None


def _open_world(spec: str):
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


def _blocked_at(world: World, path: np.ndarray, before: World) -> int:
    """Index of the first point of `path` that lies in reach of a wall of `world` that `before`
    did not have (a recorded path may pass near old walls), -1 if none."""
    near = world.clearance_at(path) < BLOCKED_CLEARANCE_M
    bad = np.flatnonzero(near & (before.clearance_at(path) >= BLOCKED_CLEARANCE_M))
    return int(bad[0]) if bad.size else -1


def _frozen_labels(mem: Memory, feats, poses: np.ndarray) -> list[str | None]:
    """The room the map, frozen at the end of a lap, names for each of the lap's frames, none of
    them told its label: the lap run through the map again in inference (SPEC 5: recurrence from a
    fresh start, no learning) at the poses the memory put the frames at. The live recurrent state
    is put back afterwards, so that the run continues as if this pass had not happened."""
    with mem.recurrence_kept(fresh=True):
        return [mem.localize(f, p[:2], heading=float(p[2])).label for f, p in zip(feats, poses)]


# -------------------------------------------------------------- the run's state on disk
RUN_KEY = "lifelong"  # the meta entry of map.db that holds the run's state
MAX_STATE_BYTES = 256 << 20  # lifelong.json larger than this is not a run's state
_PARAM_TYPES = {"world": (str,), "laps": (int,), "conditions": (list,), "odometry_noise": (int, float),
                "change_at": (int, type(None)), "seed": (int,), "features": (str,), "forget": (bool,),
                "camera": (str,), "sensors": (str, type(None))}
# keys a run saved by an older topomem may lack, with the values it ran with
_PARAM_DEFAULTS = {"forget": True, "camera": "easy", "sensors": None}
_STATE_KEYS = {"params", "memory_params", "lap", "frames", "pose", "odometry", "rows", "change_rows", "truth"}
_CHANGE_KEYS = {"lap", "new_room_frames", "new_room_label_accuracy", "new_room_label_accuracy_learning",
                "stale_places", "blocked_links", "bumps", "places_forgotten"}
_COUNT_COLUMNS = ("episodic_nodes", "semantic_nodes", "episodic_edges", "semantic_edges", "memory_bytes")
_SHARE_COLUMNS = ("accuracy_0.1m", "accuracy_0.25m", "label_accuracy", "label_accuracy_learning")


def _int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _share(v, optional: bool = True) -> bool:
    return (v is None and optional) or (_num(v) and 0.0 <= v <= 1.0)


def check_state(state, where: str) -> dict:
    """A run's saved state (lifelong.json or map.db's copy) checked for keys, types, ranges and
    the agreement of its parts; returns it, or raises ValueError naming `where` and the fault.
    Values are named by their key, never echoed (they are untrusted)."""
    def bad(msg: str):
        raise ValueError(f"{where} is damaged: {msg}")

    if not isinstance(state, dict) or set(state) != _STATE_KEYS:
        bad(f"expected an object with keys {sorted(_STATE_KEYS)}")
    p = state["params"]
    if not isinstance(p, dict) or set(p) - set(_PARAM_DEFAULTS) != set(_PARAM_TYPES) - set(_PARAM_DEFAULTS) \
            or not set(p) <= set(_PARAM_TYPES):
        bad(f"'params' must be an object with keys {sorted(_PARAM_TYPES)}")
    for k, v in _PARAM_DEFAULTS.items():  # (runs saved before these were kept)
        p.setdefault(k, v)
    for k, types in _PARAM_TYPES.items():
        if not isinstance(p[k], types) or (bool not in types and isinstance(p[k], bool)):
            bad(f"params '{k}' has the wrong type ({type(p[k]).__name__})")
    if not all(isinstance(c, str) for c in p["conditions"]):
        bad("params 'conditions' must be a list of names")
    if not isinstance(state["memory_params"], dict):
        bad("'memory_params' must be an object")
    lap, frames = state["lap"], state["frames"]
    if not (_int(lap) and 1 <= lap <= MAX_LAPS):
        bad(f"'lap' must be a whole number in [1, {MAX_LAPS}]")
    if not (_int(frames) and lap <= frames <= 10**12):
        bad("'frames' must be a whole number of at least one a lap")
    for k in ("pose", "odometry"):
        v = state[k]
        if not (isinstance(v, list) and len(v) == 3 and all(_num(x) and abs(x) <= 1e6 for x in v)):
            bad(f"'{k}' must be three finite numbers")
    rows = state["rows"]
    if not (isinstance(rows, list) and len(rows) == lap):
        bad("'rows' must be a list of one row per lap done")
    for i, r in enumerate(rows):
        # (rows of runs saved before label_accuracy_learning was kept lack it)
        if not (isinstance(r, dict) and set(LAP_COLUMNS) - {"label_accuracy_learning"} <= set(r) <= set(LAP_COLUMNS)):
            bad(f"'rows' entry {i} must be an object with the laps.csv columns")
        if r["lap"] != i + 1 or not _int(r["lap"]) or r["condition"] not in CONDITIONS:
            bad(f"'rows' entry {i} has a wrong lap or condition")
        if not all(_int(r[c]) and r[c] >= 0 for c in _COUNT_COLUMNS):
            bad(f"'rows' entry {i} has a count that is not a whole number >= 0")
        if not all(_share(r.get(c), optional=c.startswith("label")) for c in _SHARE_COLUMNS):
            bad(f"'rows' entry {i} has an accuracy outside [0, 1]")
        if not all(_num(r[c]) and r[c] >= 0 for c in ("ms_per_frame_median", "ms_per_frame_p99")):
            bad(f"'rows' entry {i} has a time that is not a finite number >= 0")
    ch = state["change_rows"]
    if not (isinstance(ch, list) and len(ch) <= lap):
        bad("'change_rows' must be a list of at most one row per lap")
    for i, r in enumerate(ch):
        if not (isinstance(r, dict) and set(r) == _CHANGE_KEYS and _int(r["lap"]) and 1 <= r["lap"] <= lap
                and all(_int(r[c]) and r[c] >= 0 for c in _CHANGE_KEYS if c.startswith(("new_room_f", "stale", "blocked",
                                                                                      "bumps", "places")))
                and _share(r["new_room_label_accuracy"]) and _share(r["new_room_label_accuracy_learning"])):
            bad(f"'change_rows' entry {i} is malformed")
    truth = state["truth"]
    if not isinstance(truth, list):
        bad("'truth' must be a list")
    ids = set()
    for t in truth:
        if not (isinstance(t, list) and len(t) == 4 and _int(t[0]) and t[0] >= 0 and _num(t[1]) and _num(t[2])
                and _int(t[3]) and t[3] >= 0 and t[0] not in ids):
            bad("'truth' must be distinct [place id, sum x, sum y, count] entries")
        ids.add(t[0])
    return state


def _same_run(p: dict) -> dict:
    """A run's parameters but the planned laps (--resume --laps N extends a run)."""
    return {k: v for k, v in p.items() if k != "laps"}


def _no_constant(name: str):
    raise ValueError(f"it holds {name}, which is not a JSON number")


def _read_state_file(f: Path) -> dict:
    """lifelong.json, size-capped, strict JSON (no NaN or Infinity), checked."""
    try:
        size = f.stat().st_size
        if size > MAX_STATE_BYTES:
            raise ValueError(f"{f} is {size} bytes, more than a run's state ({MAX_STATE_BYTES})")
        state = json.loads(f.read_bytes(), parse_constant=_no_constant)
    except (ValueError, RecursionError, UnicodeError) as e:
        raise ValueError(f"{f} is damaged: {' '.join(str(e).split())[:200]}") from None
    return check_state(state, str(f))


def _write_durably(path: Path, text: str) -> None:
    """`text` into `path` by a synced temporary of a unique name and a rename, then the folder synced."""
    import os
    import tempfile

    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.tmp-", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    try:
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


class Lifelong:
    """The lifelong experiment. Parameters in __init__; `run(out)` runs (or continues) the laps.

    world: "sim:office[:seed=N]" or a COLD folder; laps >= 1; conditions: the light, one a lap,
    cycling; odometry_noise: the wheel-odometry level (0: the memory gets the recorded pose);
    change_at: the lap after which the world changes (None: never); seed: sensors, odometry and
    memory; features: "camera" (rendered images through the random CNN) or "cheap"
    (`cheap_features`); camera: the simulated camera's mode (easy, hard or blind, `sim.Camera`);
    params: the memory's; forget: turn its forgetting on (`lifelong_params`;
    False runs the same experiment with the given parameters as they are, for comparison).

    Learned state: memory_ (the Memory), lap_ (laps done), frames_ (frames done), pose_ and
    odometry_ (the true and odometry pose at the end of the last lap), rows_ (the laps.csv rows),
    change_rows_ (per lap after a change: new-room frames and hits, stale places), truth_ (for
    scoring only: per live place, the true positions of the frames it won, summed).
    """

    def __init__(self, world: str = "sim:office", laps: int = 20, conditions: tuple[str, ...] = CONDITIONS,
                 odometry_noise: float = 0.0, change_at: int | None = None, seed: int = 0,
                 features: str = "camera", params: MemoryParams | None = None, forget: bool = True,
                 camera: str = "easy", sensors: str | None = None):
        if isinstance(laps, bool) or not isinstance(laps, int) or not 1 <= laps <= MAX_LAPS:
            raise ValueError(f"laps must be an integer in [1, {MAX_LAPS}], got {laps!r}")
        conditions = tuple(conditions)
        if not conditions or any(c not in CONDITIONS for c in conditions):
            raise ValueError(f"conditions must be a non-empty list of {', '.join(CONDITIONS)}, got {list(conditions)}")
        if not (isinstance(odometry_noise, (int, float)) and math.isfinite(odometry_noise) and 0 <= odometry_noise <= 100):
            raise ValueError(f"odometry_noise must be a number in [0, 100], got {odometry_noise!r}")
        if change_at is not None and (isinstance(change_at, bool) or not isinstance(change_at, int)
                                      or not 1 <= change_at < laps):
            raise ValueError(f"change_at must be a lap in [1, laps - 1] = [1, {laps - 1}], got {change_at!r}")
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
        if features not in ("camera", "cheap"):
            raise ValueError(f"features must be camera or cheap, got {features!r}")
        if camera not in CAMERA_MODES:
            raise ValueError(f"camera must be one of {', '.join(CAMERA_MODES)}, got {camera!r}")
        self.camera = camera
        self.world = world
        self.laps = laps
        self.conditions = conditions
        self.odometry_noise = float(odometry_noise)
        self.change_at = change_at
        self.seed = seed
        self.features = features
        from topomem.io.sensing import check_sensors

        # camera: no scan reaches the memory (the simulator has both: the default is camera+laser)
        self.sensors = check_sensors(sensors) or "camera+laser"
        if not isinstance(forget, bool):
            raise ValueError(f"forget must be true or false, got {forget!r}")
        self.forget = forget
        base = MemoryParams() if params is None else params
        self.params = lifelong_params(base) if forget else base
        self.memory_: Memory | None = None
        self.lap_ = 0
        self.frames_ = 0
        self.pose_: np.ndarray | None = None
        self.odometry_: np.ndarray | None = None
        self.rows_: list[dict] = []
        self.change_rows_: list[dict] = []
        self.truth_: dict[int, list] = {}  # scoring only: place id -> sum of true x, y of its frames, count
        self._copy_lap: int | None = None  # the lap lifelong.json holds, where it was read
        self._setup()

    # -------------------------------------------------------------- set-up
    def _setup(self) -> None:
        world, change_fn, recorded, labels = _open_world(self.world)
        self._before = self._place(world, recorded, labels)
        self._after: _Place | None = None
        self.change_: Change | None = None
        if self.change_at is not None:
            changed, self.change_ = change_fn(world) if recorded is None else change_fn(world, recorded)
            self._after = self._place(changed, recorded, labels, goals=self._before.goals)
            if recorded is not None:
                # the room's own name in the recorded labels: the commonest among its frames
                room = next(i for i, r in enumerate(changed.rooms) if r.label == self.change_.new_label)
                inside = changed.room_index(recorded[:, :2]) == room
                names = [lab for lab, hit in zip(labels, inside.tolist()) if hit]
                self._recorded_old = max(sorted(set(names)), key=names.count)
        if self.features == "camera":
            from topomem.io.features import RandomCNN

            self._camera = Camera(mode=self.camera)
            self._cnn = RandomCNN(dim=256, seed=self.seed)

    def _place(self, world: World, recorded, labels, goals=None) -> _Place:
        planner = GridPlanner(world)
        if recorded is not None:
            return _Place(world, planner, recorded=recorded, recorded_labels=labels)
        if goals is None:
            goals = [planner.room_goal(r.outline) for r in world.rooms]
            goals = [goals[i] for i in sorted(range(len(goals)), key=lambda i: (goals[i][0], goals[i][1]))]
        return _Place(world, planner, goals=goals)

    def params_dict(self) -> dict:
        return {"world": self.world, "laps": self.laps, "conditions": list(self.conditions),
                "odometry_noise": self.odometry_noise, "change_at": self.change_at, "seed": self.seed,
                "features": self.features, "forget": self.forget, "camera": self.camera,
                "sensors": self.sensors}

    # -------------------------------------------------------------- one lap's path
    def _drive(self, place: _Place, start: np.ndarray, goal: np.ndarray, old: _Place | None,
               pieces: list, bumps: list) -> np.ndarray:
        """Drive from `start` to `goal` in place.world; with `old`, first along the path planned on
        the old layout, up to where it meets the new wall (a bump), then replanned."""
        pose = start
        if old is not None:
            path = old.planner.path(pose[:2], goal)
            k = _blocked_at(place.world, path, old.world)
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

    def _lap_path(self, lap: int) -> tuple[np.ndarray, list[str | None], list[int], _Place]:
        """True poses, labels and bump frames (indices into the lap) of lap `lap` (1-based)."""
        changed = self.change_at is not None and lap > self.change_at
        place = self._after if changed else self._before
        old = self._before if (changed and lap == self.change_at + 1) else None
        pieces: list[np.ndarray] = []
        bumps: list[int] = []
        if place.recorded is not None:
            rec = place.recorded
            labels: list[str | None] = []
            pose = self.pose_
            if pose is not None:
                # the drive from where the last lap ended back to the recorded start
                self._drive(place, pose, rec[0, :2], old, pieces, bumps)
                # off the recorded run no label is known (the map's polygons name rooms otherwise)
                labels += [None] * sum(len(piece) for piece in pieces)
            k = _blocked_at(place.world, rec[:, :2], self._before.world) if changed else -1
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
                    self._drive(place, face, rec[after[0], :2], None, pieces, bumps)
                    labels += [None] * (sum(len(p) for p in pieces) - n)
                    pieces.append(rec[after[0]:])
                    labels += list(place.recorded_labels[after[0]:])
            poses = np.vstack(pieces)
            if changed:  # the recorded labels know the room by its old use
                labels = [self.change_.new_label if lab == self._recorded_old else lab for lab in labels]
            return poses, labels, bumps, place
        goals = place.goals
        pose = self.pose_ if self.pose_ is not None else np.array([goals[0][0], goals[0][1], 0.0])
        if self.pose_ is None:
            pieces.append(pose[None, :])
        for g in goals[1:] + goals[:1]:
            pose = self._drive(place, pose, g, old, pieces, bumps)
        poses = np.vstack(pieces)
        labels = [place.world.label_at(p[:2]) for p in poses]
        return poses, labels, bumps, place

    def _odometry(self, lap: int, poses: np.ndarray) -> np.ndarray:
        """The odometry of a lap, continuing from where the last lap's ended."""
        if self.odometry_noise == 0:
            return poses.copy()
        odo = Odometry.level(self.odometry_noise)
        rng = np.random.Generator(np.random.PCG64([self.seed, 7, lap]))
        if self.pose_ is None:
            return odo.run(poses, rng)
        run = odo.run(np.vstack((self.pose_, poses)), rng)
        return np.array([compose(self.odometry_, relative_pose(run[0], q)) for q in run[1:]])

    def _features(self, place: _Place, poses: np.ndarray, condition: str) -> np.ndarray:
        if self.features == "cheap":
            return cheap_features(poses, condition, self.seed)
        out = np.empty((len(poses), self._cnn.dim))
        for k in range(0, len(poses), 32):
            imgs = [self._camera.render(place.world, poses[i], condition, frame_rng(self.seed, self.frames_ + i, "camera"),
                                        time_s=(self.frames_ + i) / RATE_HZ, run=self.seed)
                    for i in range(k, min(k + 32, len(poses)))]
            out[k : k + len(imgs)] = self._cnn(np.stack(imgs))
        return out

    # -------------------------------------------------------------- running
    def run(self, out: str | Path | None = None, on_lap: Callable[[dict], None] | None = None,
            on_frame: Callable[[int], None] | None = None, stop_after: int | None = None) -> dict:
        """Run the laps not yet done (all of them on a fresh run). With `out`, frames.csv and
        laps.csv are appended to as frames and laps end, and map.db + lifelong.json are saved
        after every lap (`Lifelong.load(out)` continues from there). `on_lap(row)` after each
        lap, `on_frame(frames done)` after each frame, `stop_after` laps at most this call.
        Returns {"laps": rows, "change": ...}."""
        out = None if out is None else Path(out)
        if self.memory_ is None:
            self.memory_ = Memory(self.params, seed=self.seed)
        if out is None:
            return self._run_laps(None, on_lap, on_frame, stop_after)
        from topomem.io.folderlock import folder_lock

        out.mkdir(parents=True, exist_ok=True)
        with folder_lock(out):  # one writer per folder (FolderLocked for a second one)
            self._rewrite_laps(out)
            if self.lap_ > 0 and self._copy_lap != self.lap_:
                # a copy a kill left a lap behind map.db's (or none) is brought up to date
                _write_durably(out / "lifelong.json", json.dumps(self.state_dict(), indent=1))
                self._copy_lap = self.lap_
            return self._run_laps(out, on_lap, on_frame, stop_after)

    def _run_laps(self, out, on_lap, on_frame, stop_after) -> dict:
        done = 0
        while self.lap_ < self.laps and (stop_after is None or done < stop_after):
            self._run_lap(out, on_frame)
            done += 1
            if out is not None:
                self.save(out)
                self._append_lap_row(out)
            if on_lap:
                on_lap(self.rows_[-1])
        return self.result()

    def _run_lap(self, out: Path | None, on_frame) -> None:
        lap = self.lap_ + 1
        condition = self.conditions[(lap - 1) % len(self.conditions)]
        poses, labels, bumps, place = self._lap_path(lap)
        odo = self._odometry(lap, poses)
        feats = self._features(place, poses, condition)
        mem = self.memory_
        use_odo = self.odometry_noise > 0
        n = len(poses)
        ms = np.empty(n)
        est_poses = np.empty((n, 3))  # where the memory put each frame, for the frozen-map pass
        hit01 = hit025 = lab_n = lab_ok = 0
        new_n = new_ok = 0
        new_label = self.change_.new_label if (self.change_ is not None and lap > self.change_at) else None
        bump_set = set(bumps)
        fh = open(out / "frames.csv", "a", newline="") if out is not None else None
        try:
            w = csv.writer(fh) if fh is not None else None
            if fh is not None and fh.tell() == 0:
                w.writerow(FRAME_COLUMNS)
            for i in range(n):
                src = odo[i] if use_odo else poses[i]
                # the laser corrects drifting odometry (scan odometry); the recorded pose needs none
                scan = (LASER.scan(place.world, poses[i], frame_rng(self.seed, self.frames_ + i, "laser"))
                        if use_odo and self.sensors != "camera" else None)
                t0 = time.perf_counter()
                est = mem.observe(feats[i], src[:2], heading=float(src[2]), label=labels[i],
                                  time=(self.frames_ + i) / RATE_HZ, odometry=use_odo, laser=scan)
                if i in bump_set:  # the laser's beam straight ahead measures the wall met
                    mem.blocked_ahead(float(cast_rays(place.world, poses[i, :2], np.array([poses[i, 2]]), 2.0)[0]))
                ms[i] = 1e3 * (time.perf_counter() - t0)
                est_poses[i] = est.pose
                # scoring (ground truth from here on): the place recognized against where the frames
                # it won before truly were (a place seen for the first time is no recognition)
                seen = self.truth_.get(est.episodic_node)
                if seen is None:
                    err = math.inf
                    seen = self.truth_[est.episodic_node] = [0.0, 0.0, 0]
                else:
                    err = math.hypot(seen[0] / seen[2] - poses[i, 0], seen[1] / seen[2] - poses[i, 1])
                seen[0] += poses[i, 0]
                seen[1] += poses[i, 1]
                seen[2] += 1
                perr = math.hypot(est.pose[0] - poses[i, 0], est.pose[1] - poses[i, 1])
                hit01 += err <= 0.1
                hit025 += err <= 0.25
                if labels[i] is not None:
                    lab_n += 1
                    lab_ok += est.label == labels[i]
                    if labels[i] == new_label:
                        new_n += 1
                        new_ok += est.label == new_label
                if w is not None:
                    w.writerow([lap, self.frames_ + i, f"{(self.frames_ + i) / RATE_HZ:.1f}", f"{poses[i, 0]:.4f}",
                                f"{poses[i, 1]:.4f}", f"{poses[i, 2]:.4f}", labels[i] or "", est.episodic_node,
                                est.label or "", f"{est.position[0]:.4f}", f"{est.position[1]:.4f}",
                                f"{est.pose[0]:.4f}", f"{est.pose[1]:.4f}", f"{err:.4f}", f"{perr:.4f}",
                                f"{ms[i]:.3f}", int(i in bump_set)])
                if on_frame:
                    on_frame(self.frames_ + i + 1)
        finally:
            if fh is not None:
                fh.close()
        from topomem.io.store import state_bytes

        frozen = _frozen_labels(mem, feats, est_poses)
        told = [(i, lab) for i, lab in enumerate(labels) if lab is not None]
        named = sum(frozen[i] == lab for i, lab in told)
        ep, sm = mem.episodic, mem.semantic
        row = {"lap": lap, "condition": condition, "episodic_nodes": ep.n_nodes, "semantic_nodes": sm.n_nodes,
               "episodic_edges": ep.n_edges, "semantic_edges": sm.n_edges, "memory_bytes": state_bytes(mem),
               "accuracy_0.1m": hit01 / n, "accuracy_0.25m": hit025 / n,
               "label_accuracy": named / len(told) if told else None,
               "ms_per_frame_median": float(np.median(ms)), "ms_per_frame_p99": float(np.percentile(ms, 99)),
               "label_accuracy_learning": lab_ok / lab_n if lab_n else None}
        if self.change_ is not None and lap > self.change_at:
            xy = mem.place_positions()
            stale = int(np.sum(distance_to_segment(xy, self.change_.closed) <= STALE_M)) if len(xy) else 0
            new_frames = [i for i, lab in told if lab == new_label]
            new_named = sum(frozen[i] == new_label for i in new_frames)
            self.change_rows_.append({"lap": lap, "new_room_frames": new_n,
                                      "new_room_label_accuracy": new_named / len(new_frames) if new_frames else None,
                                      "new_room_label_accuracy_learning": new_ok / new_n if new_n else None,
                                      "stale_places": stale, "blocked_links": int(len(mem.blocked_links())),
                                      "bumps": len(bumps), "places_forgotten": mem.forgetting.n_forgotten_})
        live = set(mem.place_ids().tolist())
        self.truth_ = {k: v for k, v in self.truth_.items() if k in live}  # bounded by the map
        self.pose_ = poses[-1].copy()
        self.odometry_ = odo[-1].copy()
        self.frames_ += n
        self.lap_ = lap
        self.rows_.append(row)

    def _append_lap_row(self, out: Path) -> None:
        """The last lap's row into laps.csv, once the lap is committed (a failed save leaves
        laps.csv as it was; a resume rewrites it from the committed state anyway)."""
        new = not (out / "laps.csv").exists()
        with open(out / "laps.csv", "a", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=LAP_COLUMNS)
            if new:
                w.writeheader()
            w.writerow(self.rows_[-1])

    def _rewrite_laps(self, out: Path) -> None:
        """laps.csv as the saved state knows it (a lap cut short by an interrupt is dropped),
        and frames.csv cut back to the frames of those laps."""
        with open(out / "laps.csv", "w", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=LAP_COLUMNS)
            w.writeheader()
            w.writerows(self.rows_)
        frames = out / "frames.csv"
        if frames.exists() and self.lap_ == 0:
            frames.unlink()
        elif frames.exists():
            keep = out / "frames.csv.tmp"
            with open(frames, newline="") as src, open(keep, "w", newline="") as dst:
                r, w = csv.reader(src), csv.writer(dst)
                w.writerow(next(r, FRAME_COLUMNS))
                for rec in r:
                    if len(rec) == len(FRAME_COLUMNS) and rec[0].isdigit() and int(rec[0]) <= self.lap_:
                        w.writerow(rec)
            keep.replace(frames)

    # -------------------------------------------------------------- results
    def change_summary(self) -> dict | None:
        """new_room_label_accuracy (last lap), laps_to_learn_new_room (laps after the change until
        the new room's frames are >= 90 % labelled right; None if never), stale_places_left (places
        of the closed passage at the last lap), laps_to_forget (laps until none is left)."""
        if self.change_ is None:
            return None
        rows = self.change_rows_
        learn = next((r["lap"] - self.change_at for r in rows
                      if r["new_room_label_accuracy"] is not None and r["new_room_label_accuracy"] >= 0.9), None)
        forget = next((r["lap"] - self.change_at for r in rows if r["stale_places"] == 0), None)
        last = rows[-1] if rows else None
        return {"new_room_label_accuracy": None if last is None else last["new_room_label_accuracy"],
                "laps_to_learn_new_room": learn,
                "stale_places_left": None if last is None else last["stale_places"],
                "laps_to_forget": forget,
                "change_at": self.change_at, **self.change_.to_dict(), "laps": rows}

    def result(self) -> dict:
        return {"laps": list(self.rows_), "change": self.change_summary(), "camera": self.camera}

    # -------------------------------------------------------------- save and load
    def state_dict(self) -> dict:
        """This run's parameters and state after its last lap (what resuming needs besides the map)."""
        return {"params": self.params_dict(), "memory_params": self.params.to_dict(), "lap": self.lap_,
                "frames": self.frames_, "pose": self.pose_.tolist(), "odometry": self.odometry_.tolist(),
                "rows": self.rows_, "change_rows": self.change_rows_,
                "truth": [[k, *v] for k, v in sorted(self.truth_.items())]}

    def save(self, out: str | Path) -> None:
        """The lap's commit: map.db with this run's state inside its meta table (one atomic, synced
        replace: the map and the run's state can never disagree), then lifelong.json, a readable
        copy of the state (synced and renamed too; a resume trusts map.db's copy)."""
        from topomem.io.store import save_memory

        out = Path(out)
        state = self.state_dict()
        save_memory(self.memory_, out / "map.db", extra={RUN_KEY: state})
        _write_durably(out / "lifelong.json", json.dumps(state, indent=1))
        self._copy_lap = self.lap_

    @classmethod
    def load(cls, out: str | Path) -> "Lifelong":
        """The run saved in `out`, ready to continue with `run(out)`. Everything is checked before
        anything in `out` changes; a damaged or mismatched state raises ValueError naming it.

        The state is map.db's own copy (written in the map's commit); lifelong.json must agree with
        it or lag behind it by the laps a kill between the two writes lost. A map saved before the
        state went into map.db is resumed from lifelong.json, which must then match its frames."""
        from topomem.io.store import load_memory

        out = Path(out)
        f, db = out / "lifelong.json", out / "map.db"
        if not f.is_file() and not db.is_file():
            raise FileNotFoundError(f"{out} holds no lifelong.json and no map.db: not a lifelong run's folder")
        copy = _read_state_file(f) if f.is_file() else None
        if not db.is_file():
            raise ValueError(f"{out} holds lifelong.json but no map.db: the run's map is missing")
        extra: dict = {}
        mem = load_memory(db, extra=extra)
        if RUN_KEY in extra:
            state = check_state(extra[RUN_KEY], f"{db}'s run state")
            if copy is not None and _same_run(copy["params"]) != _same_run(state["params"]):
                raise ValueError(f"{f} and {db} belong to different runs (their parameters differ)")
            if copy is not None and copy["lap"] > state["lap"]:
                raise ValueError(f"{f} says lap {copy['lap']} but {db} holds lap {state['lap']}: "
                                 "the files are of different runs")
        elif copy is None:
            raise ValueError(f"{db} holds no lifelong run state and {out} has no lifelong.json")
        else:
            state = copy
        p = state["params"]
        try:
            run = cls(p["world"], p["laps"], tuple(p["conditions"]), p["odometry_noise"], p["change_at"], p["seed"],
                      p["features"], MemoryParams.from_dict(state["memory_params"]), p["forget"],
                      p["camera"], p["sensors"])
        except (ValueError, TypeError) as e:
            raise ValueError(f"the run state in {out} is damaged: {e}") from None
        if run.params.to_dict() != mem.params.to_dict():
            raise ValueError(f"the run state in {out} names memory parameters other than map.db's")
        if state["frames"] != mem.n_frames_:
            raise ValueError(f"the run state in {out} says lap {state['lap']} ({state['frames']} frames) but map.db "
                             f"has learned {mem.n_frames_} frames: the files are of different laps or runs")
        if state["lap"] > run.laps:
            raise ValueError(f"the run state in {out} says lap {state['lap']} of a run of {run.laps} laps")
        run.lap_, run.frames_ = state["lap"], state["frames"]
        run.pose_ = np.array(state["pose"], dtype=float)
        run.odometry_ = np.array(state["odometry"], dtype=float)
        run.rows_, run.change_rows_ = [dict(r) for r in state["rows"]], [dict(r) for r in state["change_rows"]]
        run.truth_ = {k: [float(x), float(y), c] for k, x, y, c in state["truth"]}
        live = set(mem.place_ids().tolist())
        if not set(run.truth_) <= live:
            raise ValueError(f"the run state in {out} scores places map.db does not hold")
        run.memory_ = mem
        run._copy_lap = None if copy is None else copy["lap"]
        return run

    def extend(self, laps: int) -> None:
        """Run to `laps` laps in all (more than planned at construction)."""
        if isinstance(laps, bool) or not isinstance(laps, int) or not self.lap_ <= laps <= MAX_LAPS:
            raise ValueError(f"laps must be an integer in [{self.lap_}, {MAX_LAPS}], got {laps!r}")
        self.laps = laps


def figure_laps(rows: list[dict], path: Path, title: str = "") -> Path:
    """Places, accuracy and time per frame against the lap."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lap = [r["lap"] for r in rows]
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.6))
    ax[0].plot(lap, [r["episodic_nodes"] for r in rows], "o-", label="places (EPMN)")
    ax[0].plot(lap, [r["semantic_nodes"] for r in rows], "s-", label="regions (SMN)")
    ax[0].set_ylabel("nodes")
    for key in ("accuracy_0.1m", "accuracy_0.25m", "label_accuracy"):
        ax[1].plot(lap, [np.nan if r[key] is None else r[key] for r in rows], "o-", label=key)
    ax[1].set_ylim(0, 1.02)
    ax[2].plot(lap, [r["ms_per_frame_median"] for r in rows], "o-", label="median")
    ax[2].plot(lap, [r["ms_per_frame_p99"] for r in rows], "s-", label="p99")
    ax[2].set_ylabel("ms per frame (memory)")
    for a in ax:
        a.set_xlabel("lap")
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
