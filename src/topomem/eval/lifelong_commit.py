"""A lifelong run's lap commit and what a resume reads back (`topomem.eval.lifelong`).

The commit of a lap is map.db with the run's state inside its meta table (one atomic, synced
replace: the map and the run's state can never disagree), then lifelong.json, a readable copy
(synced and renamed too). laps.csv gets the lap's row only after the commit; a resume rewrites
laps.csv and cuts frames.csv back to the committed laps.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

from topomem.eval.lifelong_state import (LAP_COLUMNS, RUN_KEY, check_state, read_state_file, same_run,
                                         write_durably)
from topomem.memory import Memory


def commit_lap(memory: Memory, state: dict, out: Path) -> None:
    """map.db with `state` in its commit, then lifelong.json (a copy of `state`)."""
    from topomem.io.store import save_memory

    save_memory(memory, out / "map.db", extra={RUN_KEY: state})
    write_state_copy(state, out)


def write_state_copy(state: dict, out: Path) -> None:
    """lifelong.json, the readable copy of the run's state (a resume trusts map.db's own)."""
    write_durably(out / "lifelong.json", json.dumps(state, indent=1))


def read_saved(out: Path) -> tuple[dict, Memory, int | None]:
    """(the run's state, the map, the lap lifelong.json holds or None) of the run saved in `out`,
    every part checked before anything in `out` changes (ValueError naming what is wrong).

    The state is map.db's own copy (written in the map's commit); lifelong.json must agree with it
    or lag behind it by the laps a kill between the two writes lost. A map saved before the state
    went into map.db is resumed from lifelong.json."""
    from topomem.io.store import load_memory

    f, db = out / "lifelong.json", out / "map.db"
    if not f.is_file() and not db.is_file():
        raise FileNotFoundError(f"{out} holds no lifelong.json and no map.db: not a lifelong run's folder")
    copy = read_state_file(f) if f.is_file() else None
    if not db.is_file():
        raise ValueError(f"{out} holds lifelong.json but no map.db: the run's map is missing")
    extra: dict = {}
    mem = load_memory(db, extra=extra)
    if RUN_KEY in extra:
        state = check_state(extra[RUN_KEY], f"{db}'s run state")
        if copy is not None and same_run(copy["params"]) != same_run(state["params"]):
            raise ValueError(f"{f} and {db} belong to different runs (their parameters differ)")
        if copy is not None and copy["lap"] > state["lap"]:
            raise ValueError(f"{f} says lap {copy['lap']} but {db} holds lap {state['lap']}: "
                             "the files are of different runs")
    elif copy is None:
        raise ValueError(f"{db} holds no lifelong run state and {out} has no lifelong.json")
    else:
        state = copy
    return state, mem, None if copy is None else copy["lap"]


def append_lap_row(out: Path, row: dict) -> None:
    """A committed lap's row into laps.csv (a failed save leaves laps.csv as it was)."""
    new = not (out / "laps.csv").exists()
    with open(out / "laps.csv", "a", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=LAP_COLUMNS)
        if new:
            w.writeheader()
        w.writerow(row)


def rewrite_laps(out: Path, rows: list[dict], frame_columns: list[str]) -> None:
    """laps.csv as the saved state knows it (`rows`: a lap cut short by an interrupt is dropped),
    and frames.csv cut back to the frames of those laps."""
    lap = len(rows)
    with open(out / "laps.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=LAP_COLUMNS)
        w.writeheader()
        w.writerows(rows)
    frames = out / "frames.csv"
    if frames.exists() and lap == 0:
        frames.unlink()
    elif frames.exists():
        keep = out / "frames.csv.tmp"
        with open(frames, newline="") as src, open(keep, "w", newline="") as dst:
            r, w = csv.reader(src), csv.writer(dst)
            w.writerow(next(r, frame_columns))
            for rec in r:
                if len(rec) == len(frame_columns) and rec[0].isdigit() and int(rec[0]) <= lap:
                    w.writerow(rec)
        keep.replace(frames)
