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
import math
import time
from pathlib import Path
from typing import Callable

import numpy as np

from topomem.eval.lifelong_commit import (append_lap_row, commit_lap, read_saved, rewrite_laps,
                                          write_state_copy)
from topomem.eval.lifelong_score import FRAME_COLUMNS, STALE_M, LapScore, frozen_labels
from topomem.eval.lifelong_state import (LAP_COLUMNS, MAX_LAPS, MAX_STATE_BYTES, RUN_KEY, check_state,
                                         read_state_file, same_run, write_durably)
from topomem.eval.lifelong_tour import (BLOCKED_CLEARANCE_M, RATE_HZ, STOP_CLEARANCE_M, LapWorld, Tour,
                                        blocked_at, open_world)
from topomem.memory import Memory
from topomem.params import MemoryParams
from topomem.sim.changes import Change
from topomem.slam.geometry import compose, relative_pose
from topomem.sim.sensors import CAMERA_MODES, CONDITIONS, Camera, Laser, Odometry, cast_rays, frame_rng

# (every name here before the module was split stays importable from it)
__all__ = ["BLOCKED_CLEARANCE_M", "FRAME_COLUMNS", "LAP_COLUMNS", "LASER", "LIFELONG_RHO_LABEL", "MAX_LAPS",
           "MAX_STATE_BYTES", "RATE_HZ", "RUN_KEY", "STALE_M", "STOP_CLEARANCE_M", "LapScore",
           "LapWorld", "Lifelong", "Tour", "blocked_at", "check_state", "cheap_features", "figure_laps",
           "frozen_labels", "lifelong_params", "open_world", "read_state_file", "same_run", "write_durably"]

LASER = Laser()  # the simulator's scanner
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


class Lifelong:
    """The lifelong experiment. Parameters in __init__; `run(out)` runs (or continues) the laps.

    world: "sim:office[:seed=N]" or a COLD folder; laps >= 1; conditions: the light, one a lap,
    cycling; odometry_noise: the wheel-odometry level (0: the memory gets the recorded pose);
    change_at: the lap after which the world changes (None: never); seed: sensors, odometry and
    memory; features: "camera" (rendered images through the random CNN) or "cheap"
    (`cheap_features`); params: the memory's; forget: turn its forgetting on (`lifelong_params`;
    False runs the same experiment with the given parameters as they are, for comparison); by
    keyword only, camera: the simulated camera's mode (easy, hard or blind, `sim.Camera`) and
    sensors: camera or camera+laser (None: camera+laser).

    Learned state: memory_ (the Memory), lap_ (laps done), frames_ (frames done), pose_ and
    odometry_ (the true and odometry pose at the end of the last lap), rows_ (the laps.csv rows),
    change_rows_ (per lap after a change: new-room frames and hits, stale places), truth_ (for
    scoring only: per live place, the true positions of the frames it won, summed).
    """

    def __init__(self, world: str = "sim:office", laps: int = 20, conditions: tuple[str, ...] = CONDITIONS,
                 odometry_noise: float = 0.0, change_at: int | None = None, seed: int = 0,
                 features: str = "camera", params: MemoryParams | None = None, forget: bool = True,
                 **sensing):
        # sensing: camera="easy" (the simulated camera's mode) and sensors=None (camera+laser), by
        # keyword (kept apart so that the constructor stays within ten parameters)
        unknown = sorted(set(sensing) - {"camera", "sensors"})
        if unknown:
            raise TypeError(f"Lifelong() got unexpected keyword arguments {unknown}")
        camera, sensors = sensing.get("camera", "easy"), sensing.get("sensors")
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
        self.state_copy_lap_: int | None = None  # the lap lifelong.json holds, where it was read
        self._setup()

    # -------------------------------------------------------------- set-up
    def _setup(self) -> None:
        self.tour = Tour(self.world, self.change_at)  # the world, its laps, and the change after change_at
        self.change_: Change | None = self.tour.change
        if self.features == "camera":
            from topomem.io.features import RandomCNN

            self._camera = Camera(mode=self.camera)
            self._cnn = RandomCNN(dim=256, seed=self.seed)

    def params_dict(self) -> dict:
        return {"world": self.world, "laps": self.laps, "conditions": list(self.conditions),
                "odometry_noise": self.odometry_noise, "change_at": self.change_at, "seed": self.seed,
                "features": self.features, "forget": self.forget, "camera": self.camera,
                "sensors": self.sensors}

    # -------------------------------------------------------------- one lap's path
    def _lap_path(self, lap: int) -> tuple[np.ndarray, list[str | None], list[int], LapWorld]:
        """True poses, labels and bump frames (indices into the lap) of lap `lap` (1-based)."""
        return self.tour.lap(lap, self.pose_)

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

    def _features(self, place: LapWorld, poses: np.ndarray, condition: str) -> np.ndarray:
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
            on_frame: Callable[[int], None] | None = None, stop_after: int | None = None,
            on_lap_start: Callable[[int, int], None] | None = None) -> dict:
        """Run the laps not yet done (all of them on a fresh run). With `out`, frames.csv and
        laps.csv are appended to as frames and laps end, and map.db + lifelong.json are saved
        after every lap (`Lifelong.load(out)` continues from there). `on_lap_start(lap, frames
        in the lap)` before each lap, `on_frame(frames done)` after each frame, `on_lap(row)`
        after each lap, `stop_after` laps at most this call. Returns {"laps": rows, "change": ...}."""
        out = None if out is None else Path(out)
        if self.memory_ is None:
            self.memory_ = Memory(self.params, seed=self.seed)
        if out is None:
            return self._run_laps(None, on_lap, (on_lap_start, on_frame), stop_after)
        from topomem.io.folderlock import folder_lock

        out.mkdir(parents=True, exist_ok=True)
        with folder_lock(out):  # one writer per folder (FolderLocked for a second one)
            self._rewrite_laps(out)
            if self.lap_ > 0 and self.state_copy_lap_ != self.lap_:
                # a copy a kill left a lap behind map.db's (or none) is brought up to date
                write_state_copy(self.state_dict(), out)
                self.state_copy_lap_ = self.lap_
            return self._run_laps(out, on_lap, (on_lap_start, on_frame), stop_after)

    def _run_laps(self, out, on_lap, on_frames, stop_after) -> dict:
        done = 0
        while self.lap_ < self.laps and (stop_after is None or done < stop_after):
            self._run_lap(out, *on_frames)
            done += 1
            if out is not None:
                self.save(out)
                self._append_lap_row(out)
            if on_lap:
                on_lap(self.rows_[-1])
        return self.result()

    def _run_lap(self, out: Path | None, on_lap_start, on_frame) -> None:
        lap = self.lap_ + 1
        condition = self.conditions[(lap - 1) % len(self.conditions)]
        poses, labels, bumps, place = self._lap_path(lap)
        if on_lap_start:
            on_lap_start(lap, len(poses))
        odo = self._odometry(lap, poses)
        feats = self._features(place, poses, condition)
        mem = self.memory_
        use_odo = self.odometry_noise > 0
        n = len(poses)
        new_label = self.change_.new_label if (self.change_ is not None and lap > self.change_at) else None
        score = LapScore(self.truth_, n, new_label)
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
                ms = 1e3 * (time.perf_counter() - t0)
                # scoring (ground truth from here on)
                err, perr = score.frame(i, est, poses[i], labels[i], ms)
                if w is not None:
                    w.writerow([lap, self.frames_ + i, f"{(self.frames_ + i) / RATE_HZ:.1f}", f"{poses[i, 0]:.4f}",
                                f"{poses[i, 1]:.4f}", f"{poses[i, 2]:.4f}", labels[i] or "", est.episodic_node,
                                est.label or "", f"{est.position[0]:.4f}", f"{est.position[1]:.4f}",
                                f"{est.pose[0]:.4f}", f"{est.pose[1]:.4f}", f"{err:.4f}", f"{perr:.4f}",
                                f"{ms:.3f}", int(i in bump_set)])
                if on_frame:
                    on_frame(self.frames_ + i + 1)
        finally:
            if fh is not None:
                fh.close()
        frozen = frozen_labels(mem, feats, score.est_poses)
        row = score.row(lap, condition, mem, frozen, labels)
        if self.change_ is not None and lap > self.change_at:
            self.change_rows_.append(score.change_row(lap, mem, self.change_, frozen, labels, len(bumps)))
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
        append_lap_row(out, self.rows_[-1])

    def _rewrite_laps(self, out: Path) -> None:
        """laps.csv as the saved state knows it (a lap cut short by an interrupt is dropped),
        and frames.csv cut back to the frames of those laps."""
        rewrite_laps(out, self.rows_, FRAME_COLUMNS)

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
        commit_lap(self.memory_, self.state_dict(), Path(out))
        self.state_copy_lap_ = self.lap_

    @classmethod
    def load(cls, out: str | Path) -> "Lifelong":
        """The run saved in `out`, ready to continue with `run(out)`. Everything is checked before
        anything in `out` changes; a damaged or mismatched state raises ValueError naming it
        (`lifelong_commit.read_saved`: map.db's copy of the state, which lifelong.json must agree
        with or lag behind)."""
        out = Path(out)
        state, mem, copy_lap = read_saved(out)
        p = state["params"]
        try:
            run = cls(p["world"], p["laps"], tuple(p["conditions"]), p["odometry_noise"], p["change_at"], p["seed"],
                      p["features"], MemoryParams.from_dict(state["memory_params"]), p["forget"],
                      camera=p["camera"], sensors=p["sensors"])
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
        run.state_copy_lap_ = copy_lap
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
