"""Every value a map file gives the model is checked, whatever its checksum says: hand-edited (and
re-signed) values raise MapFileError naming the key, never another exception, never a map that
loads and then fails in `observe` or makes the next save unloadable; sizes and work are bounded."""

import json
import math
import random
import time

import numpy as np
import pytest

from topomem import MapFileError, Memory, MemoryParams
from topomem.model.checks import MAX_FEATURES

from test_store import _edited, _resign


def frame(i):
    a = 2 * math.pi * i / 40
    p = (3 * math.cos(a), 3 * math.sin(a))
    f = np.array([math.sin(p[0]), math.cos(p[1]), math.sin(2 * p[0]), 1.0])
    return f, p, a + math.pi / 2, "north" if p[1] > 0 else "south"


def go(mem, lo, hi):
    for i in range(lo, hi):
        f, p, h, z = frame(i)
        mem.observe(f, p, heading=h, label=z, time=0.2 * i, odometry=True)


@pytest.fixture(scope="module")
def odo_map(tmp_path_factory):
    mem = Memory(seed=0)
    go(mem, 0, 60)
    path = tmp_path_factory.mktemp("odo") / "m.db"
    mem.save(path)
    return path


def _meta(*keys, value):
    def edit(m):
        d = m
        for k in keys[:-1]:
            d = d[k]
        d[keys[-1]] = value
    return edit


def _array(name, fn):
    def edit(a):
        d, s, b = a[name]
        x = np.frombuffer(b, dtype=np.dtype(d)).reshape(s).copy()
        x = fn(x)
        a[name] = (d, list(x.shape), x.astype(np.dtype(d)).tobytes())
    return edit


def _nan_at(k):
    def fn(x):
        x.reshape(-1)[k] = np.nan
        return x
    return fn


NAN, INF = float("nan"), float("inf")


@pytest.mark.parametrize("edit_meta, edit_arrays, message", [
    (None, _array("episodic/motion", _nan_at(3)), "episodic/motion"),
    (_meta("mapping", "pose", value=[NAN, 0.0, 0.0]), None, "'mapping' 'pose'"),
    (_meta("mapping", "pose", value=[1.0, 2.0]), None, "'mapping' 'pose'"),
    (_meta("mapping", "pose", value=[1e300, 0.0, 0.0]), None, "'mapping' 'pose'"),
    (_meta("mapping", "streak", value=INF), None, "'streak'"),
    (_meta("mapping", "streak_last", value=[11, [NAN, 0.0]]), None, "'streak_last'"),
    (_meta("mapping", "since_match_m", value=-1.0), None, "'since_match_m'"),
    (_meta("mapping", "last_vouched", value=[36, [NAN, 0.0, 0.0], 0.0]), None, "'last_vouched'"),
    (_meta("mapping", "last_vouched", value=[36, [0.0, 0.0, 0.0], INF]), None, "'last_vouched'"),
    (_meta("mapping", "last_vouched", value="x"), None, "'last_vouched'"),
    (_meta("last_odometry", value=[0.0, NAN, 0.0]), None, "'last_odometry'"),
    (_meta("last_odometry", value=[0.0, 0.0]), None, "'last_odometry'"),
    (_meta("n_frames", value=10**30), None, "'n_frames'"),
    (_meta("localizer", "lost", value="no"), None, "'lost'"),
    (_meta("localizer", "w_slow", value=NAN), None, "'w_slow'"),
    (_meta("localizer", "support", value=INF), None, "'support'"),
    (_meta("localizer", "frames", value=-10), None, "'frames'"),
    (_meta("localizer", "frames", value=INF), None, "'frames'"),
    (_meta("localizer", "rng", value={"bit_generator": "PCG64", "state": {"state": -1, "inc": 3}}), None, "'rng'"),
    (_meta("rng", value={"bit_generator": "PCG64", "state": {"state": 2**200, "inc": 3}}), None, "'rng'"),
    (_meta("closures", value=INF), None, "'closures'"),
    (_meta("start", value="sideways"), None, "'start'"),
    (_meta("last_time", value=1e300), None, "'last_time'"),
    (_meta("params", "localizer", "n_particles", value=10**9), None, "n_particles must be at most"),
    (_meta("params", "max_labels", value=1), None, "max_labels"),
    (None, _array("episodic/born", lambda x: x + 10**6), "born"),
    (None, lambda a: a.__setitem__("episodic/kernel", ("<f8", [2**64], b"")), "bytes"),
    (None, lambda a: a.__setitem__("episodic/kernel", ("<f8", [2**40, 2**40], b"")), "bytes"),
    (None, _array("graph/batches", lambda x: np.column_stack((x[:, :2], np.full(len(x), 1000), x[:, 3]))),
     "neither 1 iteration nor closure_iterations"),
])
def test_a_value_out_of_type_or_range_is_refused(odo_map, tmp_path, edit_meta, edit_arrays, message):
    with pytest.raises(MapFileError, match=message):
        Memory.load(_edited(odo_map, tmp_path, edit_meta, edit_arrays))


def _leaves(obj, path=()):
    if isinstance(obj, dict):
        for k, v in obj.items():
            yield from _leaves(v, path + (k,))
    elif isinstance(obj, list) and obj and len(obj) <= 4:
        for i, v in enumerate(obj):
            yield from _leaves(v, path + (i,))
        yield path
    else:
        yield path


HOSTILE = [NAN, INF, -INF, -10, 10**30, 2**64, "no", None, [], {}, True, 1e300, -1]


def test_no_hand_edit_of_any_meta_value_gets_past_load_but_as_map_file_error(odo_map, tmp_path):
    """Every leaf of the meta table (and its short lists) set to hostile values: load raises
    MapFileError or gives a memory that observes, saves and loads again."""
    import sqlite3

    con = sqlite3.connect(odo_map)
    meta = {k: json.loads(v) for k, v in con.execute("SELECT key, value FROM meta") if k != "checksum"}
    con.close()
    cases = [(p, v) for p in _leaves(meta) if p and p[0] not in ("magic", "format_version", "topomem_version")
             for v in HOSTILE]
    random.Random(4).shuffle(cases)
    loaded = refused = 0
    for path, value in cases[:500]:
        def edit(m, path=path, value=value):
            d = m
            for k in path[:-1]:
                d = d[k]
            d[path[-1]] = value
        bad = _edited(odo_map, tmp_path, edit)
        try:
            mem = Memory.load(bad)
        except MapFileError:
            refused += 1
            continue
        loaded += 1
        try:
            go(mem, 60, 64)
            mem.save(tmp_path / "again.db")
            Memory.load(tmp_path / "again.db")
        except Exception as e:  # noqa: BLE001 - what escapes is the failure
            pytest.fail(f"meta {path} = {value!r} loaded, then {type(e).__name__}: {e}")
    assert refused > loaded > 0


def _empty_layers_with(n_features):
    """A consistent map whose layers are built but hold no node, declaring n_features."""
    def edit_meta(m):
        for name in ("episodic", "semantic"):
            lm = m["layers"][name]
            lm.update(high=0, next_id=0, prev_winner=-1, n_seen=0)
            lm["dim"] = n_features + 2
            lm["context_dims"] = 0
        m["layers"]["episodic"]["n_features"] = n_features
        m.update(recent=[], pending=[], pending_semantic=[])

    def edit_arrays(a):
        for k in list(a):
            if k.startswith(("episodic/", "semantic/")) and k != "episodic/motion":
                d, s, _ = a[k]
                s = [0] + s[1:] if k.split("/")[1] not in ("state",) else [0, n_features + 2]
                a[k] = (d, s, b"")
            if k.startswith("graph/"):
                d, s, _ = a[k]
                a[k] = (d, [0] + s[1:], b"")
    return edit_meta, edit_arrays


def test_a_map_declaring_huge_features_over_empty_layers_allocates_nothing(odo_map, tmp_path):
    m, a = _empty_layers_with(4)
    small = _edited(odo_map, tmp_path, m, a)
    mem = Memory.load(small)  # the crafted file is otherwise consistent: it loads at a sane size
    assert mem.episodic.n_nodes == 0 and mem.episodic.n_features == 4
    m, a = _empty_layers_with(10**8)
    huge = tmp_path / "huge.db"
    huge.write_bytes(small.read_bytes())
    _resign(huge, m, a)
    with pytest.raises(MapFileError, match="n_features"):
        Memory.load(huge)
    with pytest.raises(ValueError, match="at most"):
        Memory().observe(np.ones(MAX_FEATURES + 1), (0.0, 0.0))


def test_integer_parameters_have_upper_bounds():
    import dataclasses

    for sub, name in (("localizer", "n_particles"), ("localizer", "candidates"), ("localizer", "closure_iterations")):
        p = MemoryParams()
        p = dataclasses.replace(p, **{sub: dataclasses.replace(getattr(p, sub), **{name: 10**9})})
        with pytest.raises(ValueError, match=f"{name} must be at most"):
            p.validate()
    with pytest.raises(ValueError, match="batch_size"):
        MemoryParams(batch_size=10**9).validate()
    with pytest.raises(ValueError, match="a_max must be at most"):
        MemoryParams.from_dict({"episodic": {"a_max": 10**12}}).validate()
    MemoryParams().validate()


def test_a_legal_pose_graph_history_still_replays(odo_map, tmp_path):
    """The history check lets through what save writes: 1 iteration, or closure_iterations at a closure."""
    back = Memory.load(odo_map)
    it = back.loops.graph_.get_state()["batches"][:, 2]
    assert set(it.tolist()) <= {1, back.params.localizer.closure_iterations} and back.loops.n_closures_ >= 1
