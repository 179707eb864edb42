"""The map file: one SQLite database holding a whole Memory.

Tables: `meta` (key -> JSON: format version, parameters, RNG state, labels, counters, checksum),
`arrays` (every learned array as raw little-endian bytes with dtype and shape), and two tables
written for people and other tools only: `nodes` and `edges` of both layers.
A save writes a temporary file beside the target and renames it over the target, so a crash
mid-save leaves the previous file whole. Arrays go to and from the file in chunks of CHUNK bytes
(SQLite's incremental BLOB I/O), straight from and into the arrays themselves: a save holds no
copy of an array, a load no copy of the file (memory: the arrays, plus a chunk).
"""

from __future__ import annotations

import hashlib
import json
import os
import sqlite3
import stat
import tempfile
import urllib.parse
from pathlib import Path

import numpy as np

from topomem import __version__
from topomem.io.mapcheck import (DTYPES, MapContentError, array_layout, check_history, check_layer, check_localizer,
                       check_meta, check_values)
from topomem.params import MemoryParams
from topomem.io.signing import map_key, sign, verify

FORMAT_VERSION = 2  # 2: label counts as sparse rows, arrays in chunks (version 1 maps still load)
MAGIC = "topomem-map"
CHUNK = 1 << 22  # bytes per BLOB read or write
EXTRA_KEYS = ("lifelong",)  # meta entries saved beside the memory (`save_memory(extra=...)`)


class MapFileError(ValueError):
    """A map file that cannot be read: missing, corrupt, truncated, or from a newer topomem."""


def _bytes_of(a: np.ndarray) -> memoryview:
    """An array's bytes, little-endian, C order, as a flat memoryview: of the array itself where it
    is already so (every array a memory keeps, on a little-endian machine), no copy."""
    a = np.ascontiguousarray(a)
    a = a.astype(a.dtype.newbyteorder("<"), copy=False)
    return memoryview(a.reshape(-1).view(np.uint8))


def map_checksum(meta: dict, arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    h.update(json.dumps(meta, sort_keys=True).encode())
    for key in sorted(arrays):
        a = arrays[key]
        h.update(key.encode())
        h.update(str(a.dtype).encode() + str(a.shape).encode())
        a = np.ascontiguousarray(a)
        h.update(memoryview(a.reshape(-1).view(np.uint8)))  # its bytes in memory order, not copied
    return h.hexdigest()


def map_state(memory, copy: bool = True) -> tuple[dict, dict[str, np.ndarray]]:
    """The meta and the arrays a map file holds; with copy=False the layers' per-slot arrays are
    views of the memory's own (for a save, which only reads them)."""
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
        "pending_semantic": [bool(a) for a in memory.pending_semantic_],
        "last_time": memory.last_time_,
        "last_position": None if memory.last_position_ is None else memory.last_position_.tolist(),
        "last_heading": memory.last_heading_,
        "last_odometry": None if memory.last_odometry_ is None else memory.last_odometry_.tolist(),
        "start": memory.start_ if isinstance(memory.start_, str) else list(map(float, memory.start_)),
        "layers": {},
    }
    arrays: dict[str, np.ndarray] = {}
    if getattr(memory, "world_", None) is not None:
        meta["world"] = memory.world_
    for part in memory.parts().values():  # each part's state, in the file's layout
        arr, pmeta = part.get_state()
        arrays.update(arr)
        for k, v in pmeta.items():  # (two parts share meta "mapping": one entry each)
            if isinstance(v, dict) and isinstance(meta.get(k), dict):
                meta[k].update(v)
            else:
                meta[k] = v
    if memory.episodic is not None:
        for name, layer in (("episodic", memory.episodic), ("semantic", memory.semantic)):
            arr, lmeta = layer.get_state(copy)
            meta["layers"][name] = lmeta
            for k, v in arr.items():
                arrays[f"{name}/{k}"] = v
    return meta, arrays


def state_bytes(memory) -> int:
    """The size of what a map file stores of `memory`: its arrays' bytes plus its meta as JSON."""
    meta, arrays = map_state(memory)
    return int(sum(a.nbytes for a in arrays.values()) + len(json.dumps(meta)))


def _umask() -> int:
    """The process umask, read without changing it (os.umask would race other threads)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    return 0o022


def _save_target(path: Path) -> Path:
    """The file a save replaces: a symlink's target (so the link stays a link), never a FIFO,
    device, socket or directory."""
    if path.is_dir():
        raise ValueError(f"{path} is a directory; give a file name such as {path / 'map.db'}")
    target = Path(os.path.realpath(path)) if path.is_symlink() else path
    try:
        st = os.stat(target)
    except FileNotFoundError:
        return target
    if stat.S_ISDIR(st.st_mode):
        raise ValueError(f"{path} is a directory; give a file name such as {path / 'map.db'}")
    if not stat.S_ISREG(st.st_mode):
        raise ValueError(f"{path} is not a regular file (a FIFO, device or socket): refusing to replace it")
    return target


def _tmp_prefix(target: Path) -> str:
    return f".{target.name}.tmp-"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return True
    return True


def clean_stale_temporaries(target: Path) -> list[Path]:
    """Remove temporary files that a killed save of `target` left behind: those named
    `.NAME.tmp-PID-*` whose process PID no longer runs on this machine. Returns what was removed."""
    prefix = _tmp_prefix(target)
    removed = []
    try:
        entries = list(os.scandir(target.parent))
    except OSError:
        return removed
    for e in entries:
        if not e.name.startswith(prefix):
            continue
        pid = e.name[len(prefix):].split("-", 1)[0]
        if not pid.isdigit() or _pid_alive(int(pid)):
            continue
        try:
            if e.is_file(follow_symlinks=False):
                os.unlink(e.path)
                removed.append(Path(e.path))
        except OSError:
            pass
    return removed


def save_memory(memory, path: Path, extra: dict | None = None, key: str | bytes | None = None) -> None:
    """Write `memory` to `path` (atomic replace); `extra` (key -> JSON value, keys in EXTRA_KEYS)
    goes into the meta table in the same commit (a lifelong run's state beside its map).

    The map is written to a temporary file of a unique name (`.NAME.tmp-PID-RANDOM`) beside the
    target, synced, and renamed over it; a symlink is written through to its target; the file
    keeps the mode of the file it replaces. Temporaries of killed saves are removed first."""
    path = Path(path)
    target = _save_target(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    meta, arrays = map_state(memory, copy=False)
    for k, v in (extra or {}).items():
        if k not in EXTRA_KEYS:
            raise ValueError(f"{k!r} is not a meta entry a map may carry besides the memory")
        meta[k] = v
    checksum = map_checksum(meta, arrays)
    signing_key = map_key(key)  # (topomem.io.signing: a keyed signature when a key is in force)
    try:
        mode = stat.S_IMODE(os.stat(target).st_mode)
    except FileNotFoundError:
        mode = 0o666 & ~_umask()
    clean_stale_temporaries(target)
    fd, tmp_name = tempfile.mkstemp(prefix=f"{_tmp_prefix(target)}{os.getpid()}-", dir=target.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    con = None
    try:
        con = sqlite3.connect(tmp)
        con.execute("PRAGMA journal_mode=OFF")  # a failed save discards the whole file: no journal
        with con:
            con.execute("CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)")
            con.execute(
                "CREATE TABLE arrays (name TEXT PRIMARY KEY, dtype TEXT NOT NULL, shape TEXT NOT NULL, data BLOB NOT NULL)"
            )
            con.executemany("INSERT INTO meta VALUES (?, ?)", [(k, json.dumps(v)) for k, v in meta.items()])
            con.execute("INSERT INTO meta VALUES ('checksum', ?)", (json.dumps(checksum),))
            if signing_key is not None:
                con.execute("INSERT INTO meta VALUES ('signature', ?)", (json.dumps(sign(checksum, signing_key)),))
            for k, a in arrays.items():
                _write_array(con, k, a)
            _write_readable(con, memory)
        con.close()
        con = None
        os.chmod(tmp, mode)
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, target)
        _fsync_dir(target.parent)
    except BaseException:
        if con is not None:
            con.close()
        try:
            tmp.unlink()
        except FileNotFoundError:
            pass
        raise


def _write_array(con: sqlite3.Connection, name: str, a: np.ndarray) -> None:
    """One row of the arrays table: a BLOB of the array's size, then its bytes chunk by chunk."""
    data = _bytes_of(a)
    dtype = a.dtype.newbyteorder("<").str
    cur = con.execute("INSERT INTO arrays VALUES (?, ?, ?, zeroblob(?))",
                      (name, dtype, json.dumps(list(a.shape)), data.nbytes))
    if data.nbytes:
        with con.blobopen("arrays", "data", cur.lastrowid) as blob:
            for i in range(0, data.nbytes, CHUNK):
                blob.write(data[i:i + CHUNK])


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _write_readable(con: sqlite3.Connection, memory) -> None:
    """The `nodes` and `edges` tables (for people and other tools): per layer its live nodes (id,
    x, y in metres, label, regularity) and its GWR edges once each (a < b by id, with their age),
    from the layers' arrays block by block."""
    con.execute("CREATE TABLE nodes (layer TEXT, id INTEGER, x REAL, y REAL, label TEXT, regularity REAL)")
    con.execute("CREATE TABLE edges (layer TEXT, a INTEGER, b INTEGER, age INTEGER)")
    if memory.episodic is None:
        return
    names = list(memory.labels_.names)
    nf, scale = memory.episodic.n_features, memory.params.position_scale_m
    for name, layer in (("episodic", memory.episodic), ("semantic", memory.semantic)):
        live = layer.live_slots()
        for b in range(0, live.size, 8192):
            s = live[b:b + 8192]
            xy = layer.state_[s, nf:nf + 2] * scale
            labs = layer.labels_of(s).tolist()
            con.executemany("INSERT INTO nodes VALUES (?, ?, ?, ?, ?, ?)", zip(
                [name] * s.size, layer.ids_[s].tolist(), xy[:, 0].tolist(), xy[:, 1].tolist(),
                [None if z < 0 else names[z] for z in labs], layer.regularity_[s].tolist()))
        edges = layer.edge_table()
        ids = layer.ids_
        for b in range(0, len(edges), 8192):
            e = edges[b:b + 8192]
            a, c = ids[e[:, 0]], ids[e[:, 1]]
            lo, hi = np.minimum(a, c), np.maximum(a, c)
            con.executemany("INSERT INTO edges VALUES (?, ?, ?, ?)",
                            zip([name] * len(e), lo.tolist(), hi.tolist(), e[:, 2].tolist()))


# The two tables load reads, exactly as save creates them: a crafted file cannot swap in a view,
# a virtual table or generated columns.
_SCHEMA = {
    "meta": "CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)",
    "arrays": "CREATE TABLE arrays (name TEXT PRIMARY KEY, dtype TEXT NOT NULL, shape TEXT NOT NULL, data BLOB NOT NULL)",
}
MAX_ROWS = 64  # meta holds 14 keys and arrays 20; more is not a map this topomem wrote
MAX_SCHEMA_ROWS = 64
_VM_STEPS = 10_000  # progress-handler calls (of 1000 SQLite VM steps each) a load may take


def _uri(path: Path) -> str:
    """A read-only SQLite URI for `path`, with `#`, `?`, `%` and spaces percent-encoded."""
    return "file:" + urllib.parse.quote(str(path.resolve()), safe="/") + "?mode=ro"


def _check_schema(con: sqlite3.Connection) -> None:
    rows = con.execute("SELECT type, name, sql FROM sqlite_master LIMIT ?", (MAX_SCHEMA_ROWS + 1,)).fetchall()
    if len(rows) > MAX_SCHEMA_ROWS:
        raise MapContentError("its schema holds too many objects")
    kinds = {}
    for kind, name, sql in rows:
        if kind not in ("table", "index"):
            raise MapContentError(f"its schema holds a {kind} {name!r}; a topomem map holds only tables")
        if kind == "index" and sql is not None:
            raise MapContentError(f"its schema holds an index {name!r} that topomem does not write")
        kinds[name] = (kind, sql)
    for name, sql in _SCHEMA.items():
        if name not in kinds:
            raise MapContentError(f"it has no {name!r} table")
        if kinds[name] != ("table", sql):
            raise MapContentError(f"its {name!r} table is not the one topomem writes: {kinds[name][1]!r}")


def _read_tables(path: Path) -> tuple[sqlite3.Connection, dict, list]:
    """The meta table and the arrays table's rows without their data (rowid, name, dtype, shape,
    BLOB size or None), read with bounded effort and memory; and the connection, open (the
    caller reads the BLOBs, `_read_array`, and closes it)."""
    size = path.stat().st_size
    con = sqlite3.connect(_uri(path), uri=True)
    steps = [0]

    def progress() -> int:
        steps[0] += 1
        return 1 if steps[0] > _VM_STEPS else 0

    con.set_progress_handler(progress, 1000)
    if hasattr(con, "setlimit"):  # Python >= 3.11: no string or blob larger than the file
        con.setlimit(sqlite3.SQLITE_LIMIT_LENGTH, max(size, 1 << 16))
    try:
        _check_schema(con)
        meta_rows = con.execute("SELECT key, value FROM meta LIMIT ?", (MAX_ROWS + 1,)).fetchall()
        raw = con.execute("SELECT rowid, name, dtype, shape, CASE typeof(data) WHEN 'blob' THEN length(data) END "
                          "FROM arrays LIMIT ?", (MAX_ROWS + 1,)).fetchall()
        if len(meta_rows) > MAX_ROWS or len(raw) > MAX_ROWS:
            raise MapContentError("its tables hold more rows than a topomem map has")
        meta = {}
        for k, v in meta_rows:
            if not isinstance(k, str) or not isinstance(v, str):
                raise MapContentError("its meta table holds a value that is not text")
            meta[k] = json.loads(v)
    except BaseException:
        con.close()
        raise
    return con, meta, raw


def _read_array(con: sqlite3.Connection, rowid: int, name: str, dtype, shape, nbytes) -> np.ndarray:
    """One array of the arrays table, checked (`array_layout`), read chunk by chunk into an array
    of its own (native byte order)."""
    dt = array_layout(name, dtype, shape, nbytes)
    buf = np.empty(nbytes, dtype=np.uint8)
    if nbytes:
        with con.blobopen("arrays", "data", rowid, readonly=True) as blob:
            for i in range(0, nbytes, CHUNK):
                part = blob.read(CHUNK)
                if len(part) != min(CHUNK, nbytes - i):
                    raise MapContentError(f"array {name!r} ends early")
                buf[i:i + len(part)] = np.frombuffer(part, dtype=np.uint8)
    a = buf.view(dt).reshape(shape)
    return a.astype(DTYPES[dtype], copy=False)  # native byte order (a copy only on a big-endian machine)


def load_memory(path: Path, extra: dict | None = None, key: str | bytes | None = None):
    """Read a map file; raises MapFileError naming what is wrong. With `extra` (a dict), the
    EXTRA_KEYS entries the file holds are put into it (checked by the checksum, not in content). The file is untrusted: its
    schema is checked before anything is read, what is read is bounded by the file's size, and
    every key, shape and index is checked before a Memory is built from it."""
    path = Path(path)
    if not path.exists():
        raise MapFileError(f"map file not found: {path}")
    if not path.is_file():
        raise MapFileError(f"{path} is not a regular file")
    try:
        con, meta, raw = _read_tables(path)
    except sqlite3.Error as e:
        raise MapFileError(f"{path} is not a readable topomem map (corrupt or truncated SQLite file: {e})") from None
    except (json.JSONDecodeError, RecursionError, UnicodeError) as e:
        raise MapFileError(f"{path} has a corrupt meta table: {e}") from None
    except MapContentError as e:
        raise MapFileError(f"{path} is not a topomem map: {e}") from None
    except (OSError, MemoryError) as e:
        raise MapFileError(f"{path} cannot be read: {type(e).__name__} {getattr(e, 'strerror', '') or ''}".strip()) from None
    try:
        return _load_checked(path, con, meta, raw, extra, key)
    except OSError as e:
        raise MapFileError(f"{path} cannot be read: {type(e).__name__} {getattr(e, 'strerror', '') or ''}".strip()) from None
    finally:
        con.close()


def _load_checked(path: Path, con: sqlite3.Connection, meta: dict, raw: list, extra: dict | None,
                  key: str | bytes | None):
    """`load_memory` once the tables are open: the checks, the arrays, the memory."""
    if meta.get("magic") != MAGIC:
        raise MapFileError(f"{path} is an SQLite file but not a topomem map")
    version = meta.get("format_version")
    if not isinstance(version, int) or version > FORMAT_VERSION:
        raise MapFileError(
            f"{path} has map format version {version}; this topomem {__version__} reads up to {FORMAT_VERSION}: upgrade topomem"
        )
    try:
        params = check_meta(meta)
        arrays: dict[str, np.ndarray] = {}
        for rowid, name, dtype, shape, nbytes in raw:
            if not isinstance(name, str) or not isinstance(shape, str):
                raise MapContentError("its arrays table holds a name or shape that is not text")
            try:
                arrays[name] = _read_array(con, rowid, name, dtype, json.loads(shape), nbytes)
            except sqlite3.Error as e:
                raise MapFileError(f"{path} is not a readable topomem map (corrupt or truncated SQLite file: {e})") from None
        layers = meta["layers"]
        split = {}
        for name in ("episodic", "semantic"):
            prefix = name + "/"
            split[name] = {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}
            if layers:
                check_layer(name, split[name], layers[name], len(meta["labels"]))
        split["localizer"] = {k: v for k, v in arrays.items() if k.startswith(("localizer/", "graph/"))}
        if "localizer" in meta:
            check_localizer(split["localizer"], params.localizer.n_particles)
            check_history(split["localizer"], params)
        check_values(meta, arrays, params)
        stray = [k for k in arrays if not k.startswith(("episodic/", "semantic/", "localizer/", "graph/"))] + \
            ([k for k in arrays if not k.startswith(("localizer/", "graph/"))] if not layers else [])
        if stray:
            raise MapContentError(f"it holds arrays of no layer: {sorted(set(stray))[:5]}")
    except MapContentError as e:
        raise MapFileError(f"{path} is damaged: {e}") from None
    except (json.JSONDecodeError, RecursionError) as e:
        raise MapFileError(f"{path} holds a damaged array shape: {e}") from None
    except (OverflowError, MemoryError, ValueError, TypeError) as e:
        raise MapFileError(f"{path} is damaged: a value is out of range ({type(e).__name__})") from None
    checksum = meta.pop("checksum", None)
    signature = meta.pop("signature", None)
    if checksum != map_checksum(meta, arrays):
        raise MapFileError(f"{path} fails its checksum: the file is corrupt or truncated")
    signing_key = map_key(key)
    if signing_key is not None and signature is None:
        raise MapFileError(f"{path} is not signed, and a map key is set (TOPOMEM_MAP_KEY or --key): refusing it")
    if signing_key is not None and not verify(signature, checksum, signing_key):
        raise MapFileError(f"{path} has a signature that does not match the map key: written with another key, "
                           "or changed since it was signed")
    try:
        mem = _build_memory(meta, params, split)
        mem.check_consistency()
    except (ValueError, TypeError, KeyError, IndexError, AssertionError, OverflowError, RuntimeError) as e:
        raise MapFileError(f"{path} is damaged: its state is inconsistent ({' '.join(str(e).split())[:300]})") from None
    except MemoryError:
        raise MapFileError(f"{path} is damaged: building it would take more memory than there is") from None
    if extra is not None:
        extra.update({k: meta[k] for k in EXTRA_KEYS if k in meta})
    return mem


def _build_memory(meta: dict, params: MemoryParams, split: dict):
    from topomem.memory import Memory

    mem = Memory(params, seed=meta["seed"])
    mem.rng_.bit_generator.state = meta["rng"]
    for name in meta["labels"]:
        mem.labels_.add(name)
    mem.n_frames_ = meta["n_frames"]
    world = meta.get("world")
    if world is not None and not (isinstance(world, dict) and len(world) <= 16 and all(
            isinstance(k, str) and (v is None or isinstance(v, (str, int, float))) for k, v in world.items())):
        raise ValueError("meta 'world' must map names to strings or numbers")
    mem.world_ = world
    mem.recent_ = list(meta["recent"])
    mem.last_time_ = meta["last_time"]
    mem.last_position_ = None if meta["last_position"] is None else np.array(meta["last_position"], float)
    mem.last_heading_ = meta["last_heading"]
    if "localizer" in meta:  # maps written before the localizer start it afresh
        mem.last_odometry_ = None if meta["last_odometry"] is None else np.array(meta["last_odometry"], dtype=float)
        start = meta["start"]
        mem.start_ = start if isinstance(start, str) else np.array(start, dtype=float)
        parts = mem.parts()
        try:
            for name in ("tracker", "loops", "odometry", "field"):
                parts[name].set_state(split["localizer"], meta)
        except (KeyError, ValueError, TypeError, IndexError, RuntimeError) as e:
            raise ValueError(f"its localizer state is damaged: {e}") from None
    forgetting = mem.forgetting
    forgetting.set_state({}, meta)
    layers = meta["layers"]
    if layers:
        mem.build(int(layers["episodic"]["n_features"]))
        for name, layer in (("episodic", mem.episodic), ("semantic", mem.semantic)):
            layer.set_state(split[name], layers[name])
            layer.ensure_label_columns(len(meta["labels"]))
        if any(s >= mem.episodic.high_ for s in mem.recent_):
            raise ValueError("meta 'recent' names a slot beyond the map")
        ep = mem.episodic
        if any(a not in ep.id_to_slot_ or b not in ep.id_to_slot_ for a, b in forgetting.blocked_):
            raise ValueError("meta 'forget' blocks a link of a place that does not exist")
        mem.loops.count_dead(ep)
    elif mem.recent_ or forgetting.blocked_:
        raise ValueError("an empty map has recent winners or blocked links")
    pending = [list(seq) for seq in meta.get("pending", [])]  # absent in maps of topomem 0.1
    # absent in maps saved before replay_random_layers: every owed sequence fed both layers then
    mem.set_pending(pending, list(meta.get("pending_semantic", [False] * len(pending))))
    return mem
