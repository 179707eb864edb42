"""The sparse label counts (`_vcounts`) against the dense V they replace: the same counts, winners
and agreed labels on random streams, in memory and through a map file; dense maps still load."""

from __future__ import annotations

import os

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from topomem import Memory
from topomem.engine import vcounts as _vcounts
from topomem.model.irkm import IRKM


def dense_count(row, label, phi_plus, phi_minus):
    """Eq. 19-21 on a dense row, as topomem computed it before the counts were sparse."""
    row -= phi_minus
    row[label] += phi_minus + phi_plus
    np.maximum(row, 0.0, out=row)


def dense_label_of(row):
    return -1 if not row.any() else int(np.argmax(row))


def dense_agreed(row, margin):
    own = dense_label_of(row)
    if own < 0:
        return -1
    second = float(np.partition(row, -2)[-2])
    return own if row[own] - second >= margin * row[own] else -1


ops = st.lists(st.tuples(st.sampled_from(["count", "count", "count", "new", "clear"]), st.integers(0, 5),
                         st.integers(0, 11)), min_size=1, max_size=300)


@settings(max_examples=60, deadline=None)
@given(ops, st.sampled_from([(1.0, 0.1), (1.0, 0.3), (0.5, 0.5), (1.0, 0.0), (0.25, 0.07)]),
       st.floats(0.0, 0.9))
def test_sparse_counts_equal_dense_counts_on_random_streams(stream, phis, margin):
    phi_plus, phi_minus = phis
    rows, cols = 6, 12
    d = np.zeros((rows, cols))
    v = _vcounts.empty(rows)
    for op, s, z in stream:
        if op == "count":
            dense_count(d[s], z, phi_plus, phi_minus)
            _vcounts.count(v, s, z, phi_plus, phi_minus)
        elif op == "new":
            d[s] = 0.0
            d[s, z] = 1.0
            _vcounts.clear(v, s)
            _vcounts.set_one(v, s, z)
        else:
            d[s] = 0.0
            _vcounts.clear(v, s)
        if _vcounts.full(v, s):  # as IRKM.widen keeps a free entry
            v = _vcounts.widened(v, 2 * _vcounts.entries(v))
        assert np.array_equal(_vcounts.dense(v, np.arange(rows), cols), d)  # bit for bit
        for r in range(rows):
            assert _vcounts.label_of(v, r) == dense_label_of(d[r])
            assert _vcounts.agreed_label(v, r, margin) == dense_agreed(d[r], margin)
    back = _vcounts.from_triplets(_vcounts.triplets(v, rows), rows)
    assert np.array_equal(_vcounts.dense(back, np.arange(rows), cols), d)
    assert np.array_equal(_vcounts.dense(_vcounts.from_dense(d, rows), np.arange(rows), cols), d)


def test_ties_go_to_the_lowest_column_as_the_dense_argmax():
    v = _vcounts.empty(1, 4)
    v = _vcounts.put_row(v, 0, np.array([0.0, 0.0, 2.0, 0.0, 2.0]))
    v[0, 1:3] = v[0, 1:3][::-1].copy()  # the entries' order within the row means nothing
    v[0, 5:7] = v[0, 5:7][::-1].copy()
    assert _vcounts.label_of(v, 0) == 2
    assert _vcounts.agreed_label(v, 0, 0.1) == -1  # a tie is no agreement


def labelled_stream(seed, n, n_labels):
    rng = np.random.default_rng(seed)
    proj = rng.normal(0, 1.5, (64, 2))
    out = []
    for i in range(n):
        p = np.array([0.06 * (i % 150), 0.5 * (i // 150)]) + rng.normal(0, 0.01, 2)
        f = np.cos(proj @ p + np.arange(64))
        z = None if rng.random() < 0.1 else f"room-{int(rng.integers(0, n_labels))}"
        out.append((f, p, z))
    return out


@pytest.mark.parametrize("engine", ["numba32", "numpy"])
@given(seed=st.integers(0, 999), n_labels=st.integers(1, 9))
@settings(max_examples=4, deadline=None)
def test_a_memorys_sparse_counts_equal_the_dense_recount_through_save_and_load(engine, seed, n_labels, tmp_path_factory):
    """A memory fed random labels: each layer's winners and agreed labels are those of its counts
    read as the dense V (never negative, none on removed nodes), and the counts come back from a
    map file as they were."""
    before = os.environ.get("TOPOMEM_ENGINE")
    os.environ["TOPOMEM_ENGINE"] = engine
    try:
        mem = Memory(seed=seed)
        for f, p, z in labelled_stream(seed, 400, n_labels):
            mem.observe(f, p, label=z)
    finally:
        if before is None:
            del os.environ["TOPOMEM_ENGINE"]
        else:
            os.environ["TOPOMEM_ENGINE"] = before
    assert mem.episodic.engine == engine
    for layer in (mem.episodic, mem.semantic):
        d = np.asarray(layer.labels_)[: layer.high_]
        live = layer.live_slots()
        assert np.all(d >= 0) and not d[~layer.alive_[: layer.high_]].any()
        assert np.array_equal(layer.labels_of(live), [dense_label_of(r) for r in d[live]])
        for s in live.tolist():
            assert layer.label_of(s) == dense_label_of(d[s])
            assert layer.agreed_label(s, 0.3) == dense_agreed(d[s], 0.3)
    path = tmp_path_factory.mktemp("sparse") / "map.db"
    mem.save(path)
    back = Memory.load(path)
    for a, b in ((mem.episodic, back.episodic), (mem.semantic, back.semantic)):
        assert np.array_equal(np.asarray(a.labels_)[: a.high_], np.asarray(b.labels_)[: b.high_])
        assert a.n_label_columns == b.n_label_columns


def test_a_map_with_dense_counts_still_loads_and_continues_the_same(tmp_path, monkeypatch):
    """A map file written as topomem wrote it before the counts were sparse (a dense `labels`
    array per layer) loads into sparse counts, and continues exactly as the sparse one."""
    mem = Memory(seed=3)
    stream = labelled_stream(3, 500, 5)
    for f, p, z in stream[:400]:
        mem.observe(f, p, label=z)
    new = tmp_path / "new.db"
    mem.save(new)
    get_state = IRKM.get_state

    def dense_state(self, copy=True):
        arrays, meta = get_state(self, copy)
        del arrays["label_counts"]
        arrays["labels"] = np.asarray(self.labels_)[: self.high_].copy()
        return arrays, meta

    monkeypatch.setattr(IRKM, "get_state", dense_state)
    old = tmp_path / "old.db"
    mem.save(old)
    monkeypatch.setattr(IRKM, "get_state", get_state)
    import sqlite3
    names = {r[0] for r in sqlite3.connect(old).execute("SELECT name FROM arrays")}
    assert "episodic/labels" in names and "episodic/label_counts" not in names
    a, b = Memory.load(new), Memory.load(old)
    for la, lb in ((a.episodic, b.episodic), (a.semantic, b.semantic)):
        assert np.array_equal(np.asarray(la.labels_)[: la.high_], np.asarray(lb.labels_)[: lb.high_])
    for f, p, z in stream[400:]:
        ea, eb = a.observe(f, p, label=z), b.observe(f, p, label=z)
        assert (ea.episodic_node, ea.semantic_node, ea.label) == (eb.episodic_node, eb.semantic_node, eb.label)


def test_a_damaged_label_count_is_refused(tmp_path):
    """A count of a label the map does not name, or of a removed node, is named on load."""
    import json
    import sqlite3

    from topomem.io.store import MapFileError

    mem = Memory(seed=1)
    for f, p, z in labelled_stream(1, 200, 3):
        mem.observe(f, p, label=z)
    path = tmp_path / "map.db"
    mem.save(path)
    con = sqlite3.connect(path)
    data, shape = con.execute("SELECT data, shape FROM arrays WHERE name='episodic/label_counts'").fetchone()
    t = np.frombuffer(data, dtype="<f8").reshape(json.loads(shape)).copy()
    t[0, 1] = 50.0  # a column no label names
    con.execute("UPDATE arrays SET data=? WHERE name='episodic/label_counts'", (t.tobytes(),))
    con.commit()
    con.close()
    with pytest.raises(MapFileError, match="label_counts counts a label the map does not name"):
        Memory.load(path)
