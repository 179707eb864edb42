"""What every command shares: the consoles, the one-line error, the output folder's INCOMPLETE
marker, the checks of options that several commands take, and loading a map."""

from __future__ import annotations

import math
import os
from pathlib import Path

import typer
from rich.console import Console

from topomem.memory import Memory

console = Console(stderr=True, emoji=False)
stdout = Console(emoji=False, soft_wrap=True)

FEATURES = ("auto", "camera", "laser", "both", "hog", "gist")  # hog, gist: docs/features.md
MAX_ODOMETRY_NOISE = 100.0
INCOMPLETE = "INCOMPLETE"  # present while a command writes its output folder


def fail(msg: str) -> None:
    """One line `error: ...` on stderr, exit code 2."""
    from rich.markup import escape

    msg = " ".join(str(msg).split())  # one line, whatever the message held
    console.print(f"[red]error:[/red] {escape(msg)}", soft_wrap=True, markup=True, highlight=False)
    raise typer.Exit(code=2)


def check_common(seed: int, odometry_noise: float, features: str, sensors: str | None = None) -> None:
    """Options shared by map and eval, checked before anything runs."""
    from topomem.io.sensing import SENSORS, check_features

    if sensors is not None and sensors not in SENSORS:
        fail(f"--sensors must be one of {', '.join(SENSORS)}, got {sensors!r}")
    try:
        check_features(sensors, features)
    except ValueError as e:
        fail(str(e))
    if seed < 0:
        fail(f"--seed must be an integer >= 0, got {seed}")
    if not (math.isfinite(odometry_noise) and 0 <= odometry_noise <= MAX_ODOMETRY_NOISE):
        fail(f"--odometry-noise must be a number in [0, {MAX_ODOMETRY_NOISE:g}], got {odometry_noise}")
    if features not in FEATURES:
        fail(f"--features must be one of {', '.join(FEATURES)}, got {features!r}")


def check_condition(condition: str) -> None:
    if condition not in ("cloudy", "sunny", "night"):
        fail(f"unknown condition {condition!r}: use cloudy, sunny or night")


def check_camera(camera: str) -> None:
    from topomem.sim.sensors import CAMERA_MODES

    if camera not in CAMERA_MODES:
        fail(f"--camera must be one of {', '.join(CAMERA_MODES)}, got {camera!r}")


def check_odometry(odometry: str, rrd: str | None = None) -> None:
    if odometry not in ("recorded", "wheel"):
        fail(f"--odometry must be recorded or wheel, got {odometry!r}")
    check_rrd(rrd)


def check_rrd(rrd: str | None) -> None:
    if rrd is not None and (not rrd.strip() or not Path(rrd).resolve().parent.is_dir() or Path(rrd).is_dir()):
        fail(f"--rrd {rrd!r}: give a file in an existing folder")


def open_recorder(rrd: str | None, view: bool, name: str):
    """The rerun recorder of a run (topomem.eval.view) for --rrd and/or --view; None for neither."""
    if rrd is None and not view:
        return None
    from topomem.eval.view import Recorder, ViewerError

    try:
        return Recorder(rrd, name=name, view=view)
    except ImportError as e:
        fail(str(e))
    except ViewerError as e:
        fail(f"--view: {e}")
    except (RuntimeError, OSError) as e:  # rerun reports a file it cannot create as RuntimeError
        fail(f"cannot write --rrd {rrd}: {e}")


def check_out(out: str | None, what: str = "an output folder") -> None:
    if out is not None and not out.strip():
        fail(f"--out is empty: give {what}")


def load_map(map_file: Path, allow_empty: bool = False) -> Memory:
    from topomem.io.store import MapFileError

    try:
        mem = Memory.load(map_file)
    except MapFileError as e:
        fail(str(e))
    if mem.episodic is None and not allow_empty:
        fail(f"{map_file} holds an empty map")
    return mem


# ------------------------------------------------------------------ the output folder
_BEFORE: dict[Path, dict | None] = {}  # what each output folder held before the command


def prepare_out(out: str, force: bool = False, writes_map: bool = True) -> Path:
    """The output folder, created and marked INCOMPLETE until the command finishes. A folder that
    holds a map.db is not overwritten without --force (eval never overwrites a map's folder)."""
    check_out(out)
    path = Path(out)
    if path.exists() and not path.is_dir():
        fail(f"--out {out} exists and is not a folder")
    _BEFORE[path] = _listing(path) if path.is_dir() else None
    if (path / "map.db").exists():
        if not writes_map:
            fail(f"--out {out} holds a map.db: write the evaluation to another folder")
        if not force:
            fail(f"--out {out} already holds a map.db: choose another folder, or give --force to replace it")
    try:
        path.mkdir(parents=True, exist_ok=True)
        (path / INCOMPLETE).write_text("topomem is writing this folder; if this file remains, the run was "
                                       "interrupted and the other files here are not a complete result.\n")
    except OSError as e:
        fail(f"cannot write to --out {out}: {e.strerror or e}")
    return path


def _listing(path: Path) -> dict:
    return {e.name: e.stat().st_mtime_ns for e in os.scandir(path)}


def finish_out(path: Path) -> None:
    """The folder is complete: its INCOMPLETE marker goes."""
    (path / INCOMPLETE).unlink(missing_ok=True)
    _BEFORE.pop(path, None)


def undo_untouched(path: Path) -> None:
    """A command that failed before writing anything leaves the folder as it found it; one that
    wrote something leaves the INCOMPLETE marker."""
    before = _BEFORE.pop(path, None)
    try:
        now = _listing(path)
        now.pop(INCOMPLETE, None)
        if now == (before or {}):
            (path / INCOMPLETE).unlink(missing_ok=True)
            if before is None:
                path.rmdir()
    except OSError:
        pass
