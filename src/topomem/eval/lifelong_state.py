"""A lifelong run's state on disk (`topomem.eval.lifelong`): what resuming needs besides the map,
checked as untrusted input (keys, types, ranges, the agreement of its parts), and written durably."""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path

from topomem.sim.sensors import CONDITIONS

LAP_COLUMNS = ["lap", "condition", "episodic_nodes", "semantic_nodes", "episodic_edges", "semantic_edges",
               "memory_bytes", "accuracy_0.1m", "accuracy_0.25m", "label_accuracy", "ms_per_frame_median",
               "ms_per_frame_p99", "label_accuracy_learning"]
MAX_LAPS = 10_000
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


def same_run(p: dict) -> dict:
    """A run's parameters but the planned laps (--resume --laps N extends a run)."""
    return {k: v for k, v in p.items() if k != "laps"}


def _no_constant(name: str):
    raise ValueError(f"it holds {name}, which is not a JSON number")


def read_state_file(f: Path) -> dict:
    """lifelong.json, size-capped, strict JSON (no NaN or Infinity), checked."""
    try:
        size = f.stat().st_size
        if size > MAX_STATE_BYTES:
            raise ValueError(f"{f} is {size} bytes, more than a run's state ({MAX_STATE_BYTES})")
        state = json.loads(f.read_bytes(), parse_constant=_no_constant)
    except (ValueError, RecursionError, UnicodeError) as e:
        raise ValueError(f"{f} is damaged: {' '.join(str(e).split())[:200]}") from None
    return check_state(state, str(f))


def write_durably(path: Path, text: str) -> None:
    """`text` into `path` by a synced temporary of a unique name and a rename, then the folder synced."""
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

