"""Checks of a map file's content before anything is built from it.

A map file is untrusted input: it may be truncated, corrupt, hand-edited or crafted. `store` reads
the two tables with bounded sizes; this module checks that what was read has the layout that
`Memory.save` writes (keys, types, shapes, index ranges), so that a bad file raises one
`MapFileError` naming the problem instead of failing somewhere deep in the model.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from topomem.model.checks import MAX_FEATURES  # feature length a map may declare (layers are allocated for it before any row)
from topomem.model.episodic import LINK_FIELDS
from topomem.params import MemoryParams
from topomem.slam.views import VIEW_ARRAYS, check_view_arrays

# dtype strings a map may hold, as written by save (little-endian)
DTYPES = {"<f8": np.float64, "<f4": np.float32, "<i8": np.int64, "|b1": np.bool_}  # (<f4: the view memory's rows)
MAX_ID = 2**62


class MapContentError(ValueError):
    """Raised by the checks here; store turns it into a MapFileError naming the file."""


def _fail(msg: str) -> None:
    raise MapContentError(msg)


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def decode_array(name: str, dtype: Any, shape: Any, data: Any) -> np.ndarray:
    """One row of the arrays table as an array, after checking dtype, shape and size."""
    dt = array_layout(name, dtype, shape, len(data) if isinstance(data, bytes) else None)
    a = np.frombuffer(data, dtype=dt).reshape(shape)
    return a.astype(DTYPES[dtype])  # native byte order, a private copy


def array_layout(name: str, dtype: Any, shape: Any, nbytes: int | None) -> np.dtype:
    """The stored (little-endian) dtype of a row of the arrays table that holds `nbytes` bytes
    (None: a value that is no BLOB), after checking dtype, shape and size."""
    if not isinstance(dtype, str) or dtype not in DTYPES:
        _fail(f"array {name!r} has dtype {dtype!r}; a map holds only {sorted(DTYPES)}")
    if not (isinstance(shape, list) and len(shape) <= 2 and all(_is_int(s) and s >= 0 for s in shape)):
        _fail(f"array {name!r} has a bad shape {shape!r}")
    if nbytes is None:
        _fail(f"array {name!r} holds no bytes")
    dt = np.dtype(DTYPES[dtype]).newbyteorder("<") if dtype != "|b1" else np.dtype(np.bool_)
    want = math.prod(shape) * dt.itemsize  # Python integers: a shape of 2^64 cannot overflow
    if want != nbytes:
        _fail(f"array {name!r} has shape {shape} ({want} bytes) but holds {nbytes} bytes")
    return dt


META_TYPES = {
    "magic": str, "format_version": int, "topomem_version": str, "params": dict, "seed": int,
    "rng": dict, "labels": list, "n_frames": int, "recent": list, "last_time": "num?",
    "last_position": "list?", "last_heading": "num", "layers": dict,
}
LAYER_META = ("dim", "context_dims", "high", "next_id", "prev_winner", "n_seen")


def check_meta(meta: dict) -> MemoryParams:
    """Keys and types of the meta table; returns the validated parameters."""
    missing = [k for k in META_TYPES if k not in meta]
    if missing:
        _fail(f"meta table lacks {missing}")
    for key, kind in META_TYPES.items():
        v = meta[key]
        ok = {
            str: lambda: isinstance(v, str),
            int: lambda: _is_int(v),
            dict: lambda: isinstance(v, dict),
            list: lambda: isinstance(v, list),
            "num": lambda: _is_num(v),
            "num?": lambda: v is None or _is_num(v),
            "list?": lambda: v is None or isinstance(v, list),
        }[kind]()
        if not ok:
            _fail(f"meta {key!r} has the wrong type: {type(v).__name__}")
    try:
        saved = meta["params"]
        if "replay_random_layers" not in saved:  # saved before it: the drawn sequences fed both layers
            saved = {**saved, "replay_random_layers": "both"}
        params = MemoryParams.from_dict(saved)
        params.validate()
    except (ValueError, TypeError) as e:
        _fail(f"meta 'params' is invalid: {e}")
    if meta["seed"] < 0 or meta["n_frames"] < 0:
        _fail("meta 'seed' and 'n_frames' must be >= 0")
    labels = meta["labels"]
    if not all(isinstance(z, str) and z.strip() for z in labels) or len(set(labels)) != len(labels):
        _fail("meta 'labels' must be distinct non-empty strings")
    lp = meta["last_position"]
    if lp is not None and not (len(lp) == 2 and all(_is_num(v) for v in lp)):
        _fail(f"meta 'last_position' must be two finite numbers, got {lp!r}")
    if not all(_is_int(s) and s >= 0 for s in meta["recent"]):
        _fail("meta 'recent' must hold slot numbers >= 0")
    pending = meta.get("pending", [])
    if not (isinstance(pending, list) and all(isinstance(seq, list) and all(_is_int(i) for i in seq)
                                              for seq in pending)):
        _fail("meta 'pending' must be a list of sequences of place ids")
    if "pending_semantic" in meta:
        alone = meta["pending_semantic"]
        if not (isinstance(alone, list) and len(alone) == len(pending) and all(isinstance(a, bool) for a in alone)):
            _fail("meta 'pending_semantic' must be one true or false for each owed sequence in 'pending'")
    if "forget" in meta:
        _check_forget(meta["forget"])
    layers = meta["layers"]
    if layers and set(layers) != {"episodic", "semantic"}:
        _fail(f"meta 'layers' must name episodic and semantic, got {sorted(layers)}")
    for name, lm in layers.items():
        if not isinstance(lm, dict):
            _fail(f"meta layer {name!r} is not an object")
        need = LAYER_META + (("n_features", "position_scale_m") if name == "episodic" else ())
        lacking = [k for k in need if k not in lm]
        if lacking:
            _fail(f"meta layer {name!r} lacks {lacking}")
        for k in LAYER_META:
            if not _is_int(lm[k]) or not (-1 <= lm[k] < MAX_ID):
                _fail(f"meta layer {name!r} {k!r} must be an integer, got {lm[k]!r}")
    if layers:
        nf = layers["episodic"]["n_features"]
        if not _is_int(nf) or nf < 1:
            _fail(f"meta 'n_features' must be an integer >= 1, got {nf!r}")
        if layers["episodic"]["position_scale_m"] != params.position_scale_m:
            _fail("meta 'position_scale_m' of the episodic layer differs from the parameters")
        for name in ("episodic", "semantic"):
            layer_params = getattr(params, name)
            dim = nf + 2
            ctx = {"all": dim, "features": nf, "none": 0}[layer_params.context]
            lm = layers[name]
            if (lm["dim"], lm["context_dims"]) != (dim, ctx):
                _fail(f"meta layer {name!r} has dim {lm['dim']} context {lm['context_dims']}, "
                      f"the parameters give {dim} and {ctx}")
    return params


def _check_forget(fg: Any) -> None:
    """The forgetting state: blocked place-id pairs (a < b), the expected place, counters, pose."""
    keys = {"blocked", "expected", "expected_won", "forgotten", "pose"}
    if not isinstance(fg, dict) or set(fg) != keys:
        _fail(f"meta 'forget' must be an object with keys {sorted(keys)}")
    b = fg["blocked"]
    if not isinstance(b, list) or not all(isinstance(p, list) and len(p) == 2 and all(_is_int(v) and 0 <= v < MAX_ID for v in p)
                                          and p[0] < p[1] for p in b):
        _fail("meta 'forget' blocked must be a list of place id pairs [a, b] with a < b")
    if not _is_int(fg["expected"]) or not -1 <= fg["expected"] < MAX_ID:
        _fail("meta 'forget' expected must be a place id or -1")
    if not isinstance(fg["expected_won"], bool):
        _fail("meta 'forget' expected_won must be true or false")
    if not _is_int(fg["forgotten"]) or fg["forgotten"] < 0:
        _fail("meta 'forget' forgotten must be an integer >= 0")
    pose = fg["pose"]
    if pose is not None and not (isinstance(pose, list) and len(pose) == 3 and all(_is_num(v) for v in pose)):
        _fail("meta 'forget' pose must be three finite numbers or null")


def _check_shapes(arr: dict[str, np.ndarray], expect: dict, prefix: str) -> None:
    """Each expected array's dtype and shape (None: any length on that axis)."""
    for key, (shape, dtype) in expect.items():
        a = arr[key]
        if a.dtype != dtype or a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
            _fail(f"{prefix}{key} has shape {a.shape} {a.dtype}, expected "
                  f"{tuple('N' if s is None else s for s in shape)} {np.dtype(dtype)}")


def check_layer(name: str, arr: dict[str, np.ndarray], lm: dict, n_label_names: int) -> None:
    """Shapes, dtypes and index ranges of one layer's arrays."""
    n = lm["high"]
    width = lm["dim"] + lm["context_dims"]
    expect = {
        "state": ((n, width), np.float64), "kernel": ((n,), np.float64), "regularity": ((n,), np.float64),
        "alive": ((n,), np.bool_), "ids": ((n,), np.int64),
        # the label counts: (slot, column, count) rows, or the dense V of maps saved before them
        **({"labels": ((n, None), np.float64)} if "labels" in arr else {"label_counts": ((None, 3), np.float64)}),
        "edges": ((None, 3), np.int64), "temporal": ((None, 3), np.float64), "free": ((None,), np.int64),
    }
    if name == "episodic":
        expect["links"] = ((None, 2 + len(LINK_FIELDS)), np.float64)
        expect["motion"] = ((10,), np.float64)
    optional = {"pending": ((n,), np.int64)}  # absent from maps saved before confirmation
    if name == "episodic":  # absent from maps saved before the localizer
        optional.update({"view": ((n, 2), np.float64), "born": ((n,), np.int64), "born_m": ((n,), np.float64),
                         "misses": ((n,), np.int64)})
    expect.update({k: v for k, v in optional.items() if k in arr})
    missing = sorted(set(expect) - set(arr))
    if missing:
        _fail(f"{name} layer lacks arrays {missing}")
    extra = sorted(set(arr) - set(expect))
    if extra:
        _fail(f"{name} layer has unknown arrays {extra}")
    _check_shapes(arr, expect, f"{name}/")
    if n < 0:
        _fail(f"{name} layer has a negative node count")
    lab = "labels" if "labels" in arr else "label_counts"
    for key in ("state", "kernel", "regularity", lab) + tuple(k for k in ("view", "born_m") if k in arr):
        if not np.all(np.isfinite(arr[key])):
            _fail(f"{name}/{key} holds NaN or inf")
    if np.any((arr["kernel"] < 0) | (arr["kernel"] > 1)) or np.any((arr["regularity"] < 0) | (arr["regularity"] > 1)):
        _fail(f"{name} kernel or regularity values lie outside [0, 1]")
    if lab == "labels":
        if np.any(arr["labels"] < 0):
            _fail(f"{name}/labels holds negative counts")
        if arr["labels"].shape[1] > n_label_names and np.any(arr["labels"][:, n_label_names:]):
            _fail(f"{name}/labels counts a label the map does not name")
    else:
        _check_label_counts(name, arr["label_counts"], arr["alive"], n, n_label_names)
    alive, ids = arr["alive"], arr["ids"]
    live_ids = ids[alive]
    if np.any(live_ids < 0) or np.any(live_ids >= lm["next_id"]) or np.unique(live_ids).size != live_ids.size:
        _fail(f"{name}/ids must be distinct and below next_id")
    if np.any(ids[~alive] != -1):
        _fail(f"{name}/ids gives an id to a removed node")
    dead = np.flatnonzero(~alive)
    if sorted(arr["free"].tolist()) != dead.tolist():
        _fail(f"{name}/free differs from the removed slots")

    def live(idx: np.ndarray, what: str) -> None:
        if idx.size and (np.any(idx != np.floor(idx)) or np.any(idx < 0) or np.any(idx >= n) or not np.all(alive[idx.astype(np.int64)])):
            _fail(f"{name}/{what} refers to a node that does not exist")

    e = arr["edges"]
    live(e[:, :2], "edges")
    if e.size and (np.any(e[:, 0] >= e[:, 1]) or np.any(e[:, 2] < 0)):
        _fail(f"{name}/edges must list each edge once (a < b) with an age >= 0")
    t = arr["temporal"]
    live(t[:, :2], "temporal")
    if t.size and not (np.all(np.isfinite(t[:, 2])) and np.all(t[:, 2] > 0)):
        _fail(f"{name}/temporal counts must be finite and > 0")
    if name == "episodic":
        links = arr["links"]
        live(links[:, :2], "links")
        if links.size and not (np.all(np.isfinite(links[:, 2:])) and np.all(links[:, 2] >= 1)):
            _fail(f"{name}/links hold non-finite values or counts below 1")
    if "pending" in arr:
        pend = arr["pending"]
        if np.any(pend < -2) or np.any(pend >= n) or np.any(pend[~alive] != -1) or not np.all(alive[pend[pend >= 0]]):
            _fail(f"{name}/pending holds values outside [-2, N) or refers to removed nodes")
    if "misses" in arr and (np.any(arr["misses"] < 0) or np.any(arr["misses"][~alive] != 0)):
        _fail(f"{name}/misses must be >= 0, and 0 on removed nodes")
    pw = lm["prev_winner"]
    if pw != -1 and not (0 <= pw < n and alive[pw]):
        _fail(f"{name} prev_winner {pw} is not a node")
    if lm["n_seen"] < 0 or lm["next_id"] < 0:
        _fail(f"{name} counters must be >= 0")


def _check_label_counts(name: str, c: np.ndarray, alive: np.ndarray, n: int, n_label_names: int) -> None:
    """(slot, column, count) rows: whole slots of live nodes, whole columns of named labels,
    counts > 0, each slot and column once, sorted."""
    if not c.size:
        return
    slots, cols = c[:, 0], c[:, 1]
    if np.any(slots != np.floor(slots)) or np.any(slots < 0) or np.any(slots >= n) \
            or not np.all(alive[slots.astype(np.int64)]):
        _fail(f"{name}/label_counts refers to a node that does not exist")
    if np.any(cols != np.floor(cols)) or np.any(cols < 0) or np.any(cols >= n_label_names):
        _fail(f"{name}/label_counts counts a label the map does not name")
    if not np.all(c[:, 2] > 0):
        _fail(f"{name}/label_counts holds counts that are not > 0")
    key = slots * max(n_label_names, 1) + cols
    if np.any(np.diff(key) <= 0):
        _fail(f"{name}/label_counts must list each node's label once, sorted")


def check_localizer(arr: dict[str, np.ndarray], n_particles: int) -> None:
    """The localizer's and the pose graph's arrays: shapes, dtypes, finite values."""
    expect = {
        "localizer/particles": ((n_particles, 3), np.float64), "localizer/weights": ((n_particles,), np.float64),
        "localizer/pose": ((3,), np.float64), "graph/factors": ((None, 6), np.float64),
        "graph/initial": ((None, 4), np.float64), "graph/solved": ((None, 4), np.float64),
    }
    missing = sorted(set(expect) - set(arr))
    if missing:
        _fail(f"it lacks localizer arrays {missing}")
    _check_shapes(arr, expect, "")
    for key in expect:
        if not np.all(np.isfinite(arr[key])):
            _fail(f"{key} holds NaN or inf")
    if "graph/batches" in arr:  # the iSAM2 update history (absent from maps before it was kept)
        _check_shapes(arr, {"graph/batches": ((None, 4), np.int64)}, "")
        b = arr["graph/batches"]
        if len(b) > len(arr["graph/factors"]) + len(arr["graph/initial"]):
            _fail("graph/batches has more updates than the pose graph has factors and places")
    w = arr["localizer/weights"]
    if np.any(w < 0) or not abs(float(w.sum()) - 1.0) < 1e-6:
        _fail("localizer/weights must be >= 0 and sum to 1")
    if arr["graph/solved"].shape[0] != arr["graph/initial"].shape[0]:
        _fail("graph/solved and graph/initial differ in length")



def check_views(arr: dict[str, np.ndarray], params: MemoryParams, layer: dict | None) -> None:
    """The view memory's arrays (absent from maps saved before it): all three or none; shapes,
    finite values, ranges; views as long as the features, of slots the place layer has (`layer`:
    its meta; None: a map without layers holds no views)."""
    have = [k for k in VIEW_ARRAYS if f"localizer/{k}" in arr]
    if not have:
        return
    try:
        check_view_arrays({k: arr.get(f"localizer/{k}") for k in VIEW_ARRAYS}, params.localizer.view_bins,
                          0 if layer is None else layer["high"])
    except (ValueError, AttributeError) as e:
        _fail(f"localizer/views: {e}")
    v = arr["localizer/views"]
    if v.shape[0] and v.shape[1] != layer["n_features"]:
        _fail(f"localizer/views hold views of length {v.shape[1]}, the map's features have length {layer['n_features']}")


# ------------------------------------------------------------------ every value, before use
MAX_FRAMES = 2**53  # frame counters: exact in a float, far beyond any robot's life at 100 Hz
MAX_COORD_M = 1e6  # poses the model keeps (map frame and odometry); inputs are bounded at 1e5 m
MAX_HEADING = 1e6  # radians: headings are kept unwrapped by some parts, but finite and bounded


def _num_list(v: Any, n: int, bound: float = MAX_COORD_M) -> bool:
    return isinstance(v, list) and len(v) == n and all(_is_num(x) and abs(x) <= bound for x in v)


def _pose(v: Any) -> bool:
    return _num_list(v, 3) and abs(v[2]) <= MAX_HEADING


def _count(v: Any, low: int = 0, high: int = MAX_FRAMES) -> bool:
    return _is_int(v) and low <= v <= high


def _rng(v: Any, what: str) -> None:
    if not (isinstance(v, dict) and isinstance(v.get("bit_generator"), str) and isinstance(v.get("state"), dict)):
        _fail(f"{what} is inconsistent: a generator state has 'bit_generator' and 'state'")
    if v["bit_generator"] != "PCG64":
        _fail(f"{what} is inconsistent: it names a generator other than PCG64")
    st = v["state"]
    if not all(_count(st.get(k), 0, 2**128 - 1) for k in ("state", "inc")):
        _fail(f"{what} holds a state that is not two 128-bit integers")
    if not (_count(v.get("has_uint32", 0), 0, 1) and _count(v.get("uinteger", 0), 0, 2**32 - 1)):
        _fail(f"{what} holds a malformed cached draw")


def check_values(meta: dict, arr: dict[str, np.ndarray], params: MemoryParams) -> None:
    """Every value of the meta table that `load` puts into the model, after `check_meta`: type,
    range and agreement, so that a file whose checksum is right but whose content is wrong (NaN
    in a pose, "no" for a flag, a counter of 10^300) raises here, not in the next `observe`.
    Values are named by their key, never echoed."""
    if not _count(meta["n_frames"]):
        _fail(f"meta 'n_frames' must be a whole number in [0, 2^53]")
    if not abs(meta["last_heading"]) <= MAX_HEADING:
        _fail("meta 'last_heading' is out of range")
    lt = meta["last_time"]
    if lt is not None and not abs(lt) <= 1e12:
        _fail("meta 'last_time' is out of range")
    lp = meta["last_position"]
    if lp is not None and not _num_list(lp, 2):
        _fail("meta 'last_position' is out of range")
    _rng(meta["rng"], "meta 'rng'")
    if len(meta["labels"]) > params.max_labels:
        _fail(f"meta 'labels' holds more labels than its max_labels ({params.max_labels})")
    layers = meta["layers"]
    if layers:
        nf = layers["episodic"]["n_features"]
        if nf > MAX_FEATURES:
            _fail(f"meta 'n_features' exceeds {MAX_FEATURES}")
        for name in ("episodic", "semantic"):
            if not _count(layers[name]["n_seen"], 0, MAX_FRAMES):
                _fail(f"meta layer {name!r} 'n_seen' is out of range")
        motion = arr.get("episodic/motion")
        if motion is not None and motion.shape == (10,):
            # the odometer, then the anchor (5) and the last pose (4), each all NaN (none) or all finite
            blocks_ok = all(np.all(np.isnan(m)) or np.all(np.isfinite(m)) for m in (motion[1:6], motion[6:10]))
            if not (math.isfinite(motion[0]) and motion[0] >= 0 and blocks_ok and np.all(np.abs(motion[np.isfinite(motion)]) <= 1e12)):
                _fail("episodic/motion holds NaN or inf where a value belongs (odometer, anchor or last pose)")
        born = arr.get("episodic/born")
        alive = arr.get("episodic/alive")
        if born is not None and alive is not None and born.shape == alive.shape and born[alive].size and \
                (born[alive].min() < 0 or born[alive].max() > meta["n_frames"]):
            _fail("episodic/born names a frame outside [0, n_frames]")
    if "localizer" not in meta:
        return
    for key in ("last_odometry", "start", "localizer", "closures", "mapping"):
        if key not in meta:
            _fail(f"meta table lacks {key!r}")
    lo = meta["last_odometry"]
    if lo is not None and not _pose(lo):
        _fail("meta 'last_odometry' must be three finite numbers in range, or null")
    start = meta["start"]
    if not (start in ("odometry", "unknown") or _pose(start) or _num_list(start, 2)):
        _fail("meta 'start' must be a start kind or a pose")
    if not _count(meta["closures"]) or not _count(meta.get("hit_matches", 0)):
        _fail("meta 'closures' and 'hit_matches' must be whole numbers >= 0")
    _check_localizer_meta(meta["localizer"])
    _check_mapping(meta["mapping"])


def _check_localizer_meta(lm: Any) -> None:
    if not isinstance(lm, dict):
        _fail("meta 'localizer' must be an object")
    need = ("w_slow", "w_fast", "frames", "lost", "support", "rng")
    lacking = [k for k in need if k not in lm]
    if lacking:
        _fail(f"meta 'localizer' lacks {lacking}")
    for k in ("w_slow", "w_fast", "support"):
        if not (_is_num(lm[k]) and 0 <= lm[k] <= 1e300):
            _fail(f"meta 'localizer' {k!r} must be a finite number >= 0")
    if not _count(lm["frames"]):
        _fail("meta 'localizer' 'frames' must be a whole number >= 0")
    if not isinstance(lm["lost"], bool):
        _fail("meta 'localizer' 'lost' must be true or false")
    fit = lm.get("fit")
    if fit is not None and not (_is_num(fit) and fit >= 0):
        _fail("meta 'localizer' 'fit' must be a finite number >= 0 or null")
    moved = lm.get("moved")
    if moved is not None and not (isinstance(moved, list) and len(moved) == 2
                                  and all(m is None or (_is_num(m) and m >= 0) for m in moved)):
        _fail("meta 'localizer' 'moved' must be two distances >= 0 (or null)")
    _rng(lm["rng"], "meta 'localizer' 'rng'")
    tr = lm.get("track")
    if tr is not None:
        keys = {"pose", "fit", "jump", "jump_frames", "jump_contra"}
        if not (isinstance(tr, dict) and set(tr) == keys):
            _fail(f"meta 'localizer' 'track' must be an object with keys {sorted(keys)}")
        if not all(tr[k] is None or _pose(tr[k]) for k in ("pose", "jump")):
            _fail("meta 'localizer' track poses must be three finite numbers or null")
        if not (_count(tr["jump_frames"]) and _count(tr["jump_contra"])):
            _fail("meta 'localizer' track frame counts must be whole numbers >= 0")


def _check_mapping(mp: Any) -> None:
    if not isinstance(mp, dict):
        _fail("meta 'mapping' must be an object")
    for k in ("pose", "streak", "streak_last", "since_match_m", "last_vouched"):
        if k not in mp:
            _fail(f"meta 'mapping' lacks {k!r}")
    if not _pose(mp["pose"]):
        _fail("meta 'mapping' 'pose' must be three finite numbers in range")
    if not _count(mp["streak"]):
        _fail("meta 'mapping' 'streak' must be a whole number >= 0")
    sl = mp["streak_last"]
    if sl is not None and not (isinstance(sl, list) and len(sl) == 2 and _count(sl[0], -1, MAX_ID) and _num_list(sl[1], 2)):
        _fail("meta 'mapping' 'streak_last' must be [place id, [x, y]] or null")
    if not (_is_num(mp["since_match_m"]) and 0 <= mp["since_match_m"] <= 1e12):
        _fail("meta 'mapping' 'since_match_m' must be a finite distance >= 0")
    if not _count(mp.get("pinned", -1), -1, MAX_ID):
        _fail("meta 'mapping' 'pinned' must be a place id or -1")
    fix = mp.get("odometry_fix")
    if fix is not None and not _pose(fix):
        _fail("meta 'mapping' 'odometry_fix' must be three finite numbers or null")
    lv = mp["last_vouched"]
    if lv is not None and not (isinstance(lv, list) and len(lv) in (2, 3) and _count(lv[0], -1, MAX_ID) and _pose(lv[1])
                               and (len(lv) == 2 or (_is_num(lv[2]) and abs(lv[2]) <= MAX_HEADING))):
        _fail("meta 'mapping' 'last_vouched' must be [place id, pose, heading] or null")
    bf = mp.get("bank_frames", [])
    if not (isinstance(bf, list) and all(isinstance(r, list) and len(r) == 4 and _count(r[0]) and _pose(r[1:])
                                         for r in bf)):
        _fail("meta 'mapping' 'bank_frames' must be [frame, x, y, heading] rows")


def check_history(arr: dict[str, np.ndarray], params: MemoryParams) -> None:
    """The pose graph's update history: each update ran 1 iteration or the parameters'
    closure_iterations (what save writes), so replaying it on load costs what learning did."""
    b = arr.get("graph/batches")
    if b is None or b.ndim != 2 or b.shape[1] != 4 or not len(b):
        return
    it = b[:, 2]
    if np.any((it != 1) & (it != params.localizer.closure_iterations)):
        _fail("pose graph update history is malformed: an update ran neither 1 iteration nor closure_iterations")
