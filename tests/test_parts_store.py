"""The map file round trip, part by part, down to every saved field: a memory with every part in
use (both layers, labels, the replay queue, odometry mapping with its pose graph and a closed loop,
the tracker, forgetting with a blocked way) is saved, loaded and saved again: the two files hold
the same meta values and arrays, key by key; and the loaded memory, continued, gives exactly the
estimates of the one that was never saved. A damaged localizer array is refused by name."""

import dataclasses
import json
import math
import sqlite3

import numpy as np
import pytest

from topomem import MapFileError, Memory, MemoryParams
from topomem.io import store
from topomem.slam.geometry import relative_pose, wrap_angle
from topomem.params import ForgetParams
from conftest import drifting_odometry as drifting, look


def circle(n, radius, laps):
    a = 2 * math.pi * (np.arange(int(n * laps)) / n)
    return np.column_stack([radius * np.cos(a), radius * np.sin(a), wrap_angle(a + math.pi / 2)])


TRUTH = circle(200, 4.0, 1.9)
ODO = drifting(TRUTH)
CUT = 301  # saved after a loop closed (between two matches), continued to the end


def label(p):
    return "north" if p[1] > 0 else "south"


def step(mem, i, localize=False):
    t, o = TRUTH[i], ODO[i]
    if localize:
        return mem.localize(look(t), o[:2], heading=float(o[2]), odometry=True)
    return mem.observe(look(t), o[:2], heading=float(o[2]), label=label(t), time=0.2 * i, odometry=True)


def fresh():
    p = MemoryParams()
    return Memory(dataclasses.replace(p, forget=ForgetParams(enabled=True, wall_band_m=0.01, wall_depth_m=0.0), replay_budget=2), seed=3)


@pytest.fixture(scope="module")
def run():
    """The memory at CUT, and its last estimate."""
    mem = fresh()
    for i in range(CUT):
        last = step(mem, i)
    mem.blocked_ahead(0.5)  # a way found blocked (and any place in the wall forgotten)
    return mem, last


def contents(path):
    con = sqlite3.connect(path)
    meta = {k: json.loads(v) for k, v in con.execute("SELECT key, value FROM meta")}
    arrays = {n: (d, json.loads(s), b) for n, d, s, b in con.execute("SELECT name, dtype, shape, data FROM arrays")}
    con.close()
    return meta, arrays


def test_the_memory_saved_uses_every_part(run):
    run, last = run
    assert run.loops.n_closures_ >= 1
    assert run.pending_ and run.blocked_links().size
    assert len(run.label_names()) == 2
    assert last.confidence < 1.0  # driven on since the last match: the distance is saved too


def test_save_load_save_gives_the_same_file_field_by_field(run, tmp_path):
    run, _ = run
    run.save(tmp_path / "a.db")
    Memory.load(tmp_path / "a.db").save(tmp_path / "b.db")
    (ma, aa), (mb, ab) = contents(tmp_path / "a.db"), contents(tmp_path / "b.db")
    assert sorted(ma) == sorted(mb)
    for key in ma:
        if isinstance(ma[key], dict):
            for sub in ma[key]:
                assert mb[key].get(sub) == ma[key][sub], f"meta {key}/{sub} differs after a round trip"
            assert sorted(ma[key]) == sorted(mb[key]), f"meta {key} holds other keys after a round trip"
        else:
            assert mb[key] == ma[key], f"meta {key} differs after a round trip"
    assert sorted(aa) == sorted(ab)
    for name in aa:
        assert aa[name] == ab[name], f"array {name} differs after a round trip"


@pytest.mark.parametrize("localize", [False, True])
def test_a_loaded_map_continues_as_the_one_never_saved(run, tmp_path, localize):
    run, _ = run
    path = tmp_path / "m.db"
    run.save(path)
    a = Memory.load(path)
    mem = fresh()  # the run never saved, made as `run` was (which other tests read unchanged)
    for i in range(CUT):
        step(mem, i)
    mem.blocked_ahead(0.5)
    for i in range(CUT, len(TRUTH)):
        e0, e1 = step(mem, i, localize), step(a, i, localize)
        assert e1.episodic_node == e0.episodic_node and e1.semantic_node == e0.semantic_node, i
        assert e1.label == e0.label and e1.localized == e0.localized, i
        assert e1.confidence == e0.confidence, (i, e0.confidence, e1.confidence)
        np.testing.assert_array_equal(e1.pose, e0.pose)
        np.testing.assert_array_equal(e1.position, e0.position)
    np.testing.assert_array_equal(a.place_ids(), mem.place_ids())
    np.testing.assert_array_equal(a.place_positions(), mem.place_positions())


def _resign(path, edit):
    """Edit the arrays of a saved map and sign it again (a crafted file: only the checks can tell)."""
    con = sqlite3.connect(path)
    meta = {k: json.loads(v) for k, v in con.execute("SELECT key, value FROM meta")}
    arrays = {n: (d, json.loads(s), b) for n, d, s, b in con.execute("SELECT name, dtype, shape, data FROM arrays")}
    meta.pop("checksum")
    edit(arrays)
    decoded = {n: np.frombuffer(b, dtype=np.dtype(d)).reshape(s) for n, (d, s, b) in arrays.items()}
    con.execute("DELETE FROM meta")
    con.execute("DELETE FROM arrays")
    con.executemany("INSERT INTO meta VALUES (?, ?)", [(k, json.dumps(v)) for k, v in meta.items()])
    con.execute("INSERT INTO meta VALUES ('checksum', ?)", (json.dumps(store.map_checksum(meta, decoded)),))
    con.executemany("INSERT INTO arrays VALUES (?, ?, ?, ?)", [(n, d, json.dumps(s), b) for n, (d, s, b) in arrays.items()])
    con.commit()
    con.close()


def _set_array(name, fn):
    def edit(arrays):
        d, s, b = arrays[name]
        a = np.frombuffer(b, dtype=np.dtype(d)).reshape(s).copy()
        fn(a)
        arrays[name] = (d, s, a.tobytes())
    return edit


@pytest.mark.parametrize("name, fn", [
    ("localizer/weights", lambda a: a.__setitem__(0, np.nan)),
    ("localizer/weights", lambda a: a.__setitem__(slice(None), 2.0 / a.size)),
    ("localizer/particles", lambda a: a.__setitem__((1, 2), np.inf)),
    ("graph/initial", lambda a: a.__setitem__((0, 1), np.nan)),
])
def test_a_damaged_localizer_or_pose_graph_array_is_refused_by_name(run, tmp_path, name, fn):
    run, _ = run
    path = tmp_path / "bad.db"
    run.save(path)
    _resign(path, _set_array(name, fn))
    with pytest.raises(MapFileError, match=name.split("/")[0]):
        Memory.load(path)
