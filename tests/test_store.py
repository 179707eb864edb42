"""The map file as untrusted input, and saves that never lose or litter: paths, schema, hand
edits, fuzzing, concurrent and killed saves, symlinks, FIFOs and file modes."""

import json
import math
import os
import sqlite3
import stat
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from topomem import MapFileError, Memory, MemoryParams
from topomem.io import store


def small_memory(n=40, seed=0):
    mem = Memory(seed=seed)
    for i in range(n):
        a = 2 * math.pi * i / 40
        p = (3 * math.cos(a), 3 * math.sin(a))
        f = np.array([math.sin(p[0]), math.cos(p[1]), math.sin(2 * p[0]), 1.0])
        mem.observe(f, p, heading=a, label="north" if p[1] > 0 else "south", time=0.2 * i)
    return mem


def state_of(mem):
    meta, arrays = store.map_state(mem)
    return json.dumps(meta, sort_keys=True), {k: v.tobytes() + str(v.shape).encode() for k, v in arrays.items()}


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    d = tmp_path_factory.mktemp("saved")
    mem = small_memory()
    mem.save(d / "map.db")
    return mem, d / "map.db"


@pytest.mark.parametrize("name", ["site#2.db", "what?.db", "100%.db", "a%20b.db", "sp ace.db", "q?mode=rw#x.db"])
def test_paths_with_uri_characters_load_the_right_file(tmp_path, name):
    decoy = small_memory(12, seed=1)
    for d in ("site", "what", "100", "a b", "sp ace", "q"):
        decoy.save(tmp_path / d)  # the file a bad URI would open instead
    mem = small_memory(30, seed=2)
    mem.save(tmp_path / name)
    back = Memory.load(tmp_path / name)
    assert back.n_frames_ == 30 and state_of(back) == state_of(mem)


def _rewrite(src, dst, sql_statements):
    dst.write_bytes(src.read_bytes())
    con = sqlite3.connect(dst)
    for s in sql_statements:
        con.execute(s)
    con.commit()
    con.close()


def test_a_recursive_view_in_meta_is_refused_fast(saved, tmp_path):
    _, path = saved
    bad = tmp_path / "view.db"
    _rewrite(path, bad, [
        "ALTER TABLE meta RENAME TO meta_old",
        "CREATE VIEW meta AS WITH RECURSIVE r(key, value) AS (SELECT 'k', '0' UNION ALL "
        "SELECT key, value || value FROM r) SELECT key, value FROM r",
    ])
    t0 = time.perf_counter()
    with pytest.raises(MapFileError, match="view 'meta'"):
        Memory.load(bad)
    assert time.perf_counter() - t0 < 2.0


@pytest.mark.parametrize("statements, message", [
    (["CREATE TRIGGER t AFTER INSERT ON meta BEGIN SELECT 1; END"], "trigger"),
    (["CREATE INDEX i ON arrays(dtype)"], "index 'i'"),
    (["ALTER TABLE meta ADD COLUMN extra TEXT"], "'meta' table is not the one"),
    (["DROP TABLE arrays"], "no 'arrays' table"),
    (["CREATE VIEW v AS SELECT 1"], "view 'v'"),
])
def test_schema_other_than_the_written_one_is_refused(saved, tmp_path, statements, message):
    _, path = saved
    bad = tmp_path / "bad.db"
    _rewrite(path, bad, statements)
    with pytest.raises(MapFileError, match=message):
        Memory.load(bad)


def _resign(path, edit_meta=None, edit_arrays=None):
    """A deliberate hand edit that also recomputes the checksum: the layout checks must name it."""
    con = sqlite3.connect(path)
    meta = {k: json.loads(v) for k, v in con.execute("SELECT key, value FROM meta")}
    arrays = {n: (d, json.loads(s), b) for n, d, s, b in con.execute("SELECT name, dtype, shape, data FROM arrays")}
    meta.pop("checksum")
    if edit_meta:
        edit_meta(meta)
    if edit_arrays:
        edit_arrays(arrays)
    decoded = {}
    for n, (d, s, b) in arrays.items():
        try:
            decoded[n] = np.frombuffer(b, dtype=np.dtype(d)).reshape(s)
        except ValueError:
            decoded[n] = np.frombuffer(b, dtype=np.uint8)
    checksum = store.map_checksum(meta, decoded)
    con.execute("DELETE FROM meta")
    con.execute("DELETE FROM arrays")
    con.executemany("INSERT INTO meta VALUES (?, ?)", [(k, json.dumps(v)) for k, v in meta.items()])
    con.execute("INSERT INTO meta VALUES ('checksum', ?)", (json.dumps(checksum),))
    con.executemany("INSERT INTO arrays VALUES (?, ?, ?, ?)", [(n, d, json.dumps(s), b) for n, (d, s, b) in arrays.items()])
    con.commit()
    con.close()


def _drop(key):
    return lambda m: m.pop(key)


def _set(key, value):
    return lambda m: m.__setitem__(key, value)


def _layer_meta(key, value):
    return lambda m: m["layers"]["episodic"].__setitem__(key, value)


def _shape(name, shape):
    def edit(a):
        d, _, b = a[name]
        a[name] = (d, shape, b)
    return edit


def _array_drop(name):
    return lambda a: a.pop(name)


def _ids_dup(a):
    d, s, b = a["episodic/ids"]
    ids = np.frombuffer(b, dtype="<i8").copy()
    ids[1] = ids[0]
    a["episodic/ids"] = (d, s, ids.tobytes())


def _edge_to_nowhere(a):
    d, s, b = a["episodic/edges"]
    e = np.frombuffer(b, dtype="<i8").reshape(s).copy()
    e[0, 1] = 10_000
    a["episodic/edges"] = (d, s, e.tobytes())


def _nan_state(a):
    d, s, b = a["semantic/state"]
    st_ = np.frombuffer(b, dtype="<f8").copy()
    st_[3] = np.nan
    a["semantic/state"] = (d, s, st_.tobytes())


def _edited(path, tmp_path, edit_meta=None, edit_arrays=None):
    """A copy of the map file at `path` with its meta and arrays edited and re-signed."""
    bad = tmp_path / "edited.db"
    bad.write_bytes(path.read_bytes())
    _resign(bad, edit_meta, edit_arrays)
    return bad


@pytest.mark.parametrize("edit_meta, edit_arrays, message", [
    (_drop("rng"), None, r"lacks \['rng'\]"),
    (_drop("layers"), None, r"lacks \['layers'\]"),
    (_set("n_frames", "many"), None, "'n_frames' has the wrong type"),
    (_set("labels", ["a", "a"]), None, "distinct"),
    (_set("params", {"batch_size": 0}), None, "batch_size"),
    (_set("params", {"episodic": {"alpha1": True}}), None, "alpha1"),
    (_set("params", {"replay_random_layers": "episodic"}), None, "replay_random_layers"),
    (_set("pending", [["7"]]), None, "'pending' must be"),
    (_set("pending_semantic", [1]), None, "'pending_semantic' must be"),
    (_set("rng", {"bit_generator": "nope"}), None, "inconsistent"),
    (_set("last_position", [1.0]), None, "last_position"),
    (_layer_meta("high", 10**6), None, "shape"),
    (_layer_meta("dim", 3), None, "dim 3"),
    (_layer_meta("prev_winner", 99999), None, "prev_winner"),
    (lambda m: m["layers"]["semantic"].pop("n_seen"), None, r"lacks \['n_seen'\]"),
    (None, _shape("episodic/state", [3, 3]), "holds .* bytes"),
    (None, _shape("episodic/kernel", [-1]), "bad shape"),
    (None, _array_drop("semantic/free"), r"lacks arrays \['free'\]"),
    (None, _ids_dup, "distinct"),
    (None, _edge_to_nowhere, "does not exist"),
    (None, _nan_state, "NaN"),
    (None, lambda a: a.__setitem__("episodic/extra", ("<f8", [1], b"\0" * 8)), "unknown arrays"),
    (None, lambda a: a.__setitem__("episodic/state", ("O", [1], b"\0" * 8)), "dtype 'O'"),
])
def test_hand_edited_maps_name_the_problem(saved, tmp_path, edit_meta, edit_arrays, message):
    _, path = saved
    with pytest.raises(MapFileError, match=message):
        Memory.load(_edited(path, tmp_path, edit_meta, edit_arrays))


def test_a_map_saved_before_replay_random_layers_goes_on_as_it_was_saved(tmp_path):
    """A map whose parameters and replay debt predate `replay_random_layers` was learned with every
    replayed sequence fed through both layers: it loads with "both", its owed sequences marked so,
    and goes on as a memory built with "both" does."""
    from test_memory import loop_frame

    both = MemoryParams(replay_random_layers="both")
    mem = Memory(both, seed=3)
    for i in range(44):
        f, p, h, z = loop_frame(i, 300)
        mem.observe(f, p, heading=h, label=z)
    assert mem.pending_ and not any(mem.pending_semantic_)
    mem.save(tmp_path / "m.db")

    def old(meta):
        meta["params"].pop("replay_random_layers")
        meta.pop("pending_semantic")

    back = Memory.load(_edited(tmp_path / "m.db", tmp_path, old))
    assert back.params.replay_random_layers == "both" and back.pending_semantic_ == [False] * len(back.pending_)
    for m in (mem, back):
        for i in range(44, 80):
            f, p, h, z = loop_frame(i, 300)
            m.observe(f, p, heading=h, label=z)
    assert state_of(back) == state_of(mem)


def test_resigned_unchanged_map_still_loads(saved, tmp_path):
    # the edit helper itself is faithful: with no edit the map loads as saved
    mem, path = saved
    copy = tmp_path / "same.db"
    copy.write_bytes(path.read_bytes())
    _resign(copy)
    assert state_of(Memory.load(copy)) == state_of(mem)


def test_fuzz_byte_flips_and_truncations(saved, tmp_path):
    """Every damaged copy either loads the identical state or raises MapFileError."""
    mem, path = saved
    data = path.read_bytes()
    want = state_of(mem)
    rng = np.random.default_rng(8)
    bad = tmp_path / "fuzz.db"
    offsets = np.unique(np.concatenate([np.arange(0, 100), rng.integers(0, len(data), 400)]))
    outcomes = {"identical": 0, "refused": 0}
    for off in offsets.tolist():
        b = bytearray(data)
        b[off] ^= int(rng.integers(1, 256))
        bad.write_bytes(bytes(b))
        try:
            got = Memory.load(bad)
        except MapFileError:
            outcomes["refused"] += 1
            continue
        assert state_of(got) == want, f"flip at {off} loaded a different state"
        outcomes["identical"] += 1
    flips = dict(outcomes)
    for cut in np.unique(rng.integers(0, len(data), 60)).tolist() + [0, 1, 99, 100, 4096]:
        bad.write_bytes(data[:cut])
        try:
            got = Memory.load(bad)
        except MapFileError:
            outcomes["refused"] += 1
            continue
        # only the tables written for other tools (nodes, edges) may be cut off unnoticed
        assert state_of(got) == want, f"truncation at {cut} loaded a different state"
        outcomes["identical"] += 1
    assert flips["refused"] > 50 and flips["identical"] > 0, flips
    assert outcomes["refused"] - flips["refused"] > 40, outcomes


def test_two_threads_saving_one_path_never_corrupt_it(tmp_path):
    a, b = small_memory(30, seed=1), small_memory(50, seed=2)
    path = tmp_path / "map.db"
    errors = []
    for _ in range(10):
        barrier = threading.Barrier(2)

        def save(m):
            try:
                barrier.wait()
                m.save(path)
            except Exception as e:  # noqa: BLE001 - reported below
                errors.append(e)

        ts = [threading.Thread(target=save, args=(m,)) for m in (a, b)]
        for t in ts:
            t.start()
        for t in ts:
            t.join()
        assert Memory.load(path).n_frames_ in (30, 50)
    assert not errors
    assert [p.name for p in tmp_path.iterdir()] == ["map.db"]


def test_a_killed_save_leaves_litter_that_the_next_save_removes(tmp_path):
    path = tmp_path / "map.db"
    small_memory(20).save(path)
    script = (
        "import os, sys, numpy as np; from topomem import Memory; import topomem.io.store as s\n"
        "m = Memory()\n"
        "for i in range(30): m.observe(np.array([1.0, i % 3, 0.5]), (0.1 * i, 0.0))\n"
        "s._write_readable = lambda *a: os._exit(9)\n"  # die mid-save, no cleanup
        f"m.save({str(path)!r})\n"
    )
    r = subprocess.run([sys.executable, "-c", script], capture_output=True)
    assert r.returncode == 9, r.stderr
    litter = [p for p in tmp_path.iterdir() if p.name != "map.db"]
    assert litter and all(p.name.startswith(".map.db.tmp-") for p in litter)
    assert Memory.load(path).n_frames_ == 20  # the killed save lost nothing
    small_memory(25).save(path)
    assert [p.name for p in tmp_path.iterdir()] == ["map.db"]
    # a temporary of a live process (this one) is not touched
    mine = tmp_path / f".map.db.tmp-{os.getpid()}-abc"
    mine.write_bytes(b"in progress")
    small_memory(25).save(path)
    assert mine.exists()


def test_save_writes_through_a_symlink_and_keeps_the_mode(tmp_path):
    real = tmp_path / "maps" / "real.db"
    real.parent.mkdir()
    small_memory(20).save(real)
    os.chmod(real, 0o640)
    link = tmp_path / "map.db"
    link.symlink_to(real)
    small_memory(33).save(link)
    assert link.is_symlink() and os.readlink(link) == str(real)
    assert Memory.load(real).n_frames_ == 33
    assert stat.S_IMODE(real.stat().st_mode) == 0o640
    assert sorted(p.name for p in real.parent.iterdir()) == ["real.db"]


def test_new_file_mode_follows_the_umask(tmp_path):
    old = os.umask(0o027)
    try:
        small_memory(12).save(tmp_path / "m.db")
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "m.db").stat().st_mode) == 0o640


def test_save_refuses_fifos_and_devices(tmp_path):
    fifo = tmp_path / "pipe.db"
    os.mkfifo(fifo)
    mem = small_memory(12)
    with pytest.raises(ValueError, match="not a regular file"):
        mem.save(fifo)
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    with pytest.raises(ValueError, match="not a regular file"):
        mem.save("/dev/null")
    with pytest.raises(MapFileError, match="not a regular file"):
        Memory.load(fifo)
    assert [p.name for p in tmp_path.iterdir()] == ["pipe.db"]


def _drifting_frames(lo, hi):
    from test_memory import loop_frame

    for i in range(lo, hi):
        f, p, h, z = loop_frame(i, 300)
        yield f, np.asarray(p) + 0.001 * i, h + 0.0005 * i, z, 0.2 * i  # drifting odometry


def _observe(mem, lo, hi):
    return [(e.episodic_node, e.semantic_node, e.label, e.pose.tolist(), e.position.tolist())
            for e in (mem.observe(f, p, heading=h, label=z, time=t, odometry=True)
                      for f, p, h, z, t in _drifting_frames(lo, hi))]


@pytest.fixture(scope="module")
def drifting(tmp_path_factory):
    """A memory learned from drifting odometry (so with an iSAM2 pose graph that has closed a
    loop), saved after 330 frames; the memory itself then goes on uninterrupted."""
    from topomem import MemoryParams

    mem = Memory(MemoryParams(batch_size=7), seed=1)
    _observe(mem, 0, 330)
    assert mem.loops.n_closures_ >= 1 and len(mem.loops.graph_.factors_) > 10
    path = tmp_path_factory.mktemp("drift") / "m.db"
    mem.save(path)
    return mem, path


def test_a_memory_with_a_pose_graph_copies_and_pickles_as_it_saves(drifting, tmp_path):
    """A memory learned from drifting odometry holds an iSAM2 pose graph, which neither copies nor
    pickles; copy.deepcopy, pickle and loading the map file replay its update history, so each
    copy continues bit for bit as the memory never saved does (estimates, places, positions) --
    through the loop closures that re-solve the graph after the save."""
    import copy
    import pickle

    mem, path = drifting
    copies = [copy.deepcopy(mem), pickle.loads(pickle.dumps(mem)), Memory.load(path)]
    closures = mem.loops.n_closures_
    runs = [_observe(m, 330, 1210) for m in [mem] + copies]  # a closure at frame 1200
    assert mem.loops.n_closures_ > closures, "no loop closed after the save: the test would prove nothing"
    assert runs[0] == runs[1] == runs[2] == runs[3]
    for m in copies:
        assert np.array_equal(m.place_ids(), mem.place_ids())
        assert np.array_equal(m.place_positions(), mem.place_positions())
        assert state_of(m) == state_of(mem)


def test_the_pose_graph_update_history_is_bounded_and_loads_fast(drifting):
    _, path = drifting
    g = Memory.load(path).loops.graph_
    batches = g.get_state()["batches"]
    # a row per update that handed iSAM2 something new: never more than the factors and places
    assert 0 < len(batches) <= len(g.factors_) + len(g.initial_)
    assert batches[-1, 0] == len(g.factors_)
    t = time.perf_counter()
    Memory.load(path)
    assert time.perf_counter() - t < 5.0


def _batches(edit):
    def apply(a):
        d, s, b = a["graph/batches"]
        rows = np.frombuffer(b, dtype="<i8").reshape(s).copy()
        rows = edit(rows)
        a["graph/batches"] = (d, list(rows.shape), rows.astype("<i8").tobytes())
    return apply


def _col(k, value, row=-1):
    def edit(rows):
        rows[row, k] = value
        return rows
    return edit


@pytest.mark.parametrize("edit, message", [
    (_col(0, 10**6), "update history is malformed"),  # more factors than the map holds
    (_col(1, 10**6), "update history is malformed"),  # more places than the map holds
    (_col(2, 0), "update history is malformed"),  # no iterations
    (_col(3, 7), "update history is malformed"),  # estimated neither 0 nor 1
    (lambda r: r[::-1].copy(), "update history is malformed"),  # counts that shrink
    (lambda r: np.vstack((r, r[-1:])), "update history is malformed"),  # an update with nothing new
    (lambda r: r[:, :3].copy(), "graph/batches has shape"),
    (lambda r: np.zeros((10**5, 4), np.int64) + 1, "more updates than"),
])
def test_a_malformed_pose_graph_history_names_the_problem(drifting, tmp_path, edit, message):
    _, path = drifting
    with pytest.raises(MapFileError, match=message):
        Memory.load(_edited(path, tmp_path, None, _batches(edit)))


def test_a_history_whose_update_names_a_later_place_is_refused(drifting, tmp_path):
    # the first update hands over one place fewer than its factors name: its factor refers to a
    # place iSAM2 has not been given yet
    _, path = drifting
    bad = tmp_path / "edited.db"
    bad.write_bytes(path.read_bytes())

    def edit(rows):
        k = int(np.flatnonzero(rows[:, 1] >= 2)[0])
        rows[k, 1] -= 1
        if k > 0 and rows[k, 1] < rows[k - 1, 1]:
            pytest.skip("no such update in this map")
        return rows
    _resign(bad, None, _batches(edit))
    with pytest.raises(MapFileError, match="unknown place|malformed"):
        Memory.load(bad)


def test_a_map_without_the_history_still_loads_in_one_batch(drifting, tmp_path):
    # maps written before the history was kept: rebuilt in one batch, as before
    _, path = drifting
    old = tmp_path / "old.db"
    old.write_bytes(path.read_bytes())
    _resign(old, None, _array_drop("graph/batches"))
    m, ref = Memory.load(old), Memory.load(path)
    assert m.loops.graph_.factors_ == ref.loops.graph_.factors_ and m.loops.graph_.initial_ == ref.loops.graph_.initial_
    assert np.array_equal(m.place_positions(), ref.place_positions())
    assert m.loops.graph_.get_state()["batches"].tolist() == [[len(m.loops.graph_.factors_), len(m.loops.graph_.initial_), 1, 0]]
    assert len(ref.loops.graph_.get_state()["batches"]) > 1


def test_saved_at_a_lap_and_continued_at_odometry_noise_1_equals_the_uninterrupted_run(tmp_path):
    """Odometry noise level 1 (the simulator's wheel base) around a loop, six laps: saved after the
    first lap, before any loop has closed, loaded, and continued; the loop closes after the save
    (iSAM2 re-solves), and every estimate and the final map equal the run never saved, bit for bit.
    (Rebuilding the graph in one batch instead left the positions 1e-14..1e-5 m apart.)"""
    from topomem import MemoryParams
    from topomem.sim.sensors import Odometry
    from test_memory import loop_frame

    n, laps = 300, 6
    true = [loop_frame(i, n) for i in range(n * laps)]
    odo = Odometry.level(1).run(np.array([[p[0], p[1], h] for _, p, h, _ in true]), np.random.Generator(np.random.PCG64(5)))

    def go(mem, lo, hi):
        return [(e.episodic_node, e.semantic_node, e.label, e.pose.tolist(), e.position.tolist()) for e in
                (mem.observe(true[i][0], odo[i, :2], heading=float(odo[i, 2]), label=true[i][3], time=0.2 * i,
                             odometry=True) for i in range(lo, hi))]

    mem = Memory(MemoryParams(batch_size=7), seed=1)
    go(mem, 0, n)
    closures = mem.loops.n_closures_
    mem.save(tmp_path / "lap1.db")
    back = Memory.load(tmp_path / "lap1.db")
    a, b = go(mem, n, n * laps), go(back, n, n * laps)
    assert mem.loops.n_closures_ > closures, "no loop closed after the save: the test would prove nothing"
    assert a == b
    assert mem.episodic.n_nodes == back.episodic.n_nodes and mem.semantic.n_nodes == back.semantic.n_nodes
    assert np.array_equal(mem.place_ids(), back.place_ids())
    assert np.array_equal(mem.place_positions(), back.place_positions())
    assert state_of(mem) == state_of(back)
