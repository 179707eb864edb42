"""The map file: one SQLite database holding a whole Memory.

Tables: `meta` (key -> JSON: format version, parameters, RNG state, labels, counters, checksum),
`arrays` (every learned array as raw little-endian bytes with dtype and shape), and two tables
written for people and other tools only: `nodes` and `edges` of both layers.
A save writes a temporary file beside the target and renames it over the target, so a crash
mid-save leaves the previous file whole.
"""

from __future__ import annotations

import hashlib
import json
import os
import sqlite3
from pathlib import Path

import numpy as np

from . import __version__
from .params import MemoryParams

FORMAT_VERSION = 1
MAGIC = "topomem-map"


class MapFileError(ValueError):
    """A map file that cannot be read: missing, corrupt, truncated, or from a newer topomem."""


def _checksum(meta: dict, arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    h.update(json.dumps(meta, sort_keys=True).encode())
    for key in sorted(arrays):
        a = arrays[key]
        h.update(key.encode())
        h.update(str(a.dtype).encode() + str(a.shape).encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _collect(memory) -> tuple[dict, dict[str, np.ndarray]]:
    meta = {
        "magic": MAGIC,
        "format_version": FORMAT_VERSION,
        "topomem_version": __version__,
        "params": memory.params.to_dict(),
        "seed": memory.seed,
        "rng": memory.rng_.bit_generator.state,
        "labels": memory.labels_.names,
        "n_frames": memory.n_frames_,
        "recent": [int(s) for s in memory.recent_],
        "pending": [[int(i) for i in seq] for seq in memory.pending_],
        "last_time": memory.last_time_,
        "last_position": None if memory.last_position_ is None else memory.last_position_.tolist(),
        "last_heading": memory.last_heading_,
        "layers": {},
    }
    arrays: dict[str, np.ndarray] = {}
    if memory.episodic is not None:
        for name, layer in (("episodic", memory.episodic), ("semantic", memory.semantic)):
            arr, lmeta = layer.get_state()
            meta["layers"][name] = lmeta
            for k, v in arr.items():
                arrays[f"{name}/{k}"] = v
    return meta, arrays


def save_memory(memory, path: Path) -> None:
    """Write `memory` to `path` (atomic replace)."""
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path} is a directory; give a file name such as {path / 'map.db'}")
    path.parent.mkdir(parents=True, exist_ok=True)
    meta, arrays = _collect(memory)
    checksum = _checksum(meta, arrays)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    if tmp.exists():
        tmp.unlink()
    con = sqlite3.connect(tmp)
    try:
        with con:
            con.execute("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
            con.execute(
                "CREATE TABLE arrays (name TEXT PRIMARY KEY, dtype TEXT NOT NULL, shape TEXT NOT NULL, data BLOB NOT NULL)"
            )
            con.executemany("INSERT INTO meta VALUES (?, ?)", [(k, json.dumps(v)) for k, v in meta.items()])
            con.execute("INSERT INTO meta VALUES ('checksum', ?)", (json.dumps(checksum),))
            for k, a in arrays.items():
                a = np.ascontiguousarray(a)
                le = a.astype(a.dtype.newbyteorder("<"), copy=False)
                con.execute("INSERT INTO arrays VALUES (?, ?, ?, ?)",
                            (k, le.dtype.str, json.dumps(list(a.shape)), le.tobytes()))
            _write_readable(con, memory)
        con.close()
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        con.close()
        if tmp.exists():
            tmp.unlink()
        raise


def _write_readable(con: sqlite3.Connection, memory) -> None:
    con.execute("CREATE TABLE nodes (layer TEXT, id INTEGER, x REAL, y REAL, label TEXT, regularity REAL)")
    con.execute("CREATE TABLE edges (layer TEXT, a INTEGER, b INTEGER, age INTEGER)")
    for layer in ("episodic", "semantic"):
        g = memory.to_networkx(layer)
        con.executemany(
            "INSERT INTO nodes VALUES (?, ?, ?, ?, ?, ?)",
            [(layer, n, d["x"], d["y"], d["label"], d["regularity"]) for n, d in g.nodes(data=True)],
        )
        rows = [(layer, a, b, d.get("age")) for a, b, d in g.edges(data=True) if d.get("age") is not None]
        if layer == "episodic":
            rows = [r for r in rows if r[1] < r[2]]
        con.executemany("INSERT INTO edges VALUES (?, ?, ?, ?)", rows)


def load_memory(path: Path):
    """Read a map file; raises MapFileError naming what is wrong."""
    from .memory import Memory

    path = Path(path)
    if not path.is_file():
        raise MapFileError(f"map file not found: {path}")
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        try:
            meta = {k: json.loads(v) for k, v in con.execute("SELECT key, value FROM meta")}
            raw = con.execute("SELECT name, dtype, shape, data FROM arrays").fetchall()
        finally:
            con.close()
    except sqlite3.DatabaseError as e:
        raise MapFileError(f"{path} is not a readable topomem map (corrupt or truncated SQLite file: {e})") from None
    except json.JSONDecodeError as e:
        raise MapFileError(f"{path} has a corrupt meta table: {e}") from None
    if meta.get("magic") != MAGIC:
        raise MapFileError(f"{path} is an SQLite file but not a topomem map")
    version = meta.get("format_version")
    if not isinstance(version, int) or version > FORMAT_VERSION:
        raise MapFileError(
            f"{path} has map format version {version}; this topomem {__version__} reads up to {FORMAT_VERSION}: upgrade topomem"
        )
    arrays: dict[str, np.ndarray] = {}
    try:
        for name, dtype, shape, data in raw:
            arrays[name] = np.frombuffer(data, dtype=np.dtype(dtype)).reshape(json.loads(shape)).copy()
    except (ValueError, TypeError) as e:
        raise MapFileError(f"{path} holds a damaged array: {e}") from None
    checksum = meta.pop("checksum", None)
    if checksum != _checksum(meta, arrays):
        raise MapFileError(f"{path} fails its checksum: the file is corrupt or truncated")

    params = MemoryParams.from_dict(meta["params"])
    mem = Memory(params, seed=meta["seed"])
    mem.rng_.bit_generator.state = meta["rng"]
    for name in meta["labels"]:
        mem.labels_.add(name)
    mem.n_frames_ = meta["n_frames"]
    mem.recent_ = list(meta["recent"])
    mem.pending_ = [list(seq) for seq in meta.get("pending", [])]  # absent in maps of topomem 0.1
    mem.last_time_ = meta["last_time"]
    mem.last_position_ = None if meta["last_position"] is None else np.array(meta["last_position"])
    mem.last_heading_ = meta["last_heading"]
    layers = meta["layers"]
    if layers:
        mem._build(int(layers["episodic"]["n_features"]))
        for name, layer in (("episodic", mem.episodic), ("semantic", mem.semantic)):
            prefix = name + "/"
            arr = {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}
            layer.set_state(arr, layers[name])
    return mem
