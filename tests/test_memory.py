"""The two-layer Memory: streams, growth, replay, persistence and bad input."""

import math
import sqlite3

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import topomem
from topomem import MapFileError, Memory, MemoryParams


def loop_frame(i, n=200, radius=4.0, phase=0.0):
    """A frame on a closed circular path: features a smooth function of position."""
    a = 2 * math.pi * (i + phase) / n
    p = np.array([radius * math.cos(a), radius * math.sin(a)])
    k = np.arange(1, 9)
    f = np.concatenate([np.sin(p[0] * k), np.cos(p[1] * k), np.sin(p[1] * k + 0.5)])
    label = "north" if p[1] > 0 else "south"
    return f, p, a + math.pi / 2, label


def feed(mem, frames, start=0):
    return [mem.observe(f, p, heading=h, label=z, time=0.2 * i) for i, (f, p, h, z) in enumerate(frames, start)]


def snapshot(mem):
    arrays = {}
    for name, layer in (("e", mem.episodic), ("s", mem.semantic)):
        arr, meta = layer.get_state()
        arrays.update({f"{name}/{k}": v for k, v in arr.items()})
        arrays[f"{name}/meta"] = np.array(sorted(meta.items()), dtype=object)
    return arrays


def assert_same_map(m1, m2):
    s1, s2 = snapshot(m1), snapshot(m2)
    assert s1.keys() == s2.keys()
    for k in s1:
        assert np.array_equal(s1[k], s2[k]), k


def test_observe_returns_estimate_and_graph():
    mem = Memory()
    ests = feed(mem, [loop_frame(i) for i in range(59)])  # no replay after the last frame
    e = ests[-1]
    assert isinstance(e.episodic_node, int) and e.label in ("north", "south")
    assert e.position.shape == (2,) and 0 < e.activity <= 1
    g = mem.to_networkx()
    assert g.number_of_nodes() == mem.episodic.n_nodes
    assert sum(1 for *_, d in g.edges(data=True) if d["age"] is not None) == 2 * mem.episodic.n_edges
    node = g.nodes[e.episodic_node]
    assert node["x"] == pytest.approx(e.position[0])
    driven = [d for *_, d in g.edges(data=True) if "turn_rad" in d]
    assert driven and all(d["distance_m"] > 0 and d["duration_s"] > 0 for d in driven)
    sg = mem.to_networkx("semantic")
    assert sg.number_of_nodes() == mem.semantic.n_nodes
    assert set(nx_labels(sg)) <= {"north", "south"}


def nx_labels(g):
    return [d["label"] for _, d in g.nodes(data=True)]


def test_links_store_a_drivable_action():
    # straight line east at 0.5 m/s: every link says go ~forward, no turn
    mem = Memory()
    for i in range(80):
        x = 0.1 * i
        mem.observe(np.array([math.sin(x), math.cos(x), math.sin(2 * x)]), (x, 0.0), heading=0.0, time=0.2 * i)
    g = mem.to_networkx()
    acts = [d for *_, d in g.edges(data=True) if "turn_rad" in d]
    assert acts
    for d in acts:
        assert abs(d["turn_rad"]) < 1e-9 and abs(d["dy_m"]) < 1e-9
        assert d["speed_mps"] == pytest.approx(0.5)
        # forward links go forward, and the odometer agrees with the displacement
        assert d["distance_m"] == pytest.approx(abs(d["dx_m"]))


def test_bounded_growth_over_ten_laps():
    mem = Memory()
    n = 400  # 6.3 cm between frames, COLD's spacing at 5 Hz
    counts, accs = [], []
    for lap in range(10):
        hits = []
        for i in range(n):
            f, p, h, z = loop_frame(i, n, phase=0.31 * lap)
            mem.observe(f, p, heading=h, label=z)
        # localize this lap's frames against the map as it stands
        mem.reset_context()
        for i in range(n):
            f, p, h, _ = loop_frame(i, n, phase=0.31 * lap)
            e = mem.localize(f, p, h)
            hits.append(np.linalg.norm(e.position - p) < 0.1)
        mem.reset_context()
        counts.append(mem.episodic.n_nodes)
        accs.append(np.mean(hits))
    assert counts[9] <= 1.2 * counts[1], counts
    assert accs[9] >= accs[1] - 1e-9, accs
    mem.check_consistency()


def test_replay_schedules():
    frames = [loop_frame(i) for i in range(40)]
    paper = Memory(MemoryParams(replay="paper"))
    feed(paper, frames[:10])
    n = paper.episodic.n_nodes
    # the paper's schedule starts a sequence at every node
    assert len(paper.replay_starts()) == n
    bounded = Memory(MemoryParams(replay="recent", replay_random=2))
    feed(bounded, frames[:9])
    starts = bounded.replay_starts()
    assert len(starts) <= 9 + 2
    # replay restores the live recurrent state
    k = bounded.episodic.kernel_.copy()
    prev = bounded.episodic.prev_winner_
    fed = bounded.replay()
    assert fed >= len(starts)
    assert np.array_equal(bounded.episodic.kernel_, k) and bounded.episodic.prev_winner_ == prev
    off = Memory(MemoryParams(replay="off"))
    feed(off, frames[:10])
    assert off.replay() == 0


def test_drawn_replay_starts_take_their_own_depth():
    """replay_random_depth sets how far the random extra starts' sequences run (-1: replay_depth,
    as the last mini-batch's winners'); the winners' sequences keep replay_depth."""
    frames = [loop_frame(i) for i in range(60)]
    lengths = {}
    for drawn_depth in (-1, 0, 1):
        mem = Memory(MemoryParams(replay="recent", replay_random=5, replay_depth=3, replay_random_depth=drawn_depth,
                                  batch_size=1000))
        feed(mem, frames)
        recent, drawn = mem.replay_queue.starts(mem.episodic, "recent", 5, mem.rng_)
        assert len(drawn) == 5 and recent
        mem.replay_queue.queue_batch(mem.episodic, mem.params, mem.rng_)
        seqs = mem.pending_
        assert len(seqs) == len(recent) + len(drawn)
        lengths[drawn_depth] = [len(q) for q in seqs[len(recent):]]
        assert max(len(q) for q in seqs[: len(recent)]) == 4  # the loop's places all have successors
    # (a place with no successor yet ends its sequence early)
    assert max(lengths[-1]) == 4 and set(lengths[0]) == {1} and max(lengths[1]) == 2 and min(lengths[1]) >= 1
    for bad in (-2, 1.0, True, 101):
        with pytest.raises(ValueError, match="replay_random_depth"):
            MemoryParams(replay_random_depth=bad).validate()


def test_replay_moves_the_map_but_adds_no_node():
    frames = [loop_frame(i) for i in range(30)]
    mem = Memory(MemoryParams(replay="off"))
    feed(mem, frames)
    w = mem.episodic.state_.copy()
    n = mem.episodic.n_nodes
    mem.params = MemoryParams(replay="paper")
    mem.replay()
    assert mem.episodic.n_nodes == n
    assert not np.array_equal(w, mem.episodic.state_)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**16),
    n=st.integers(5, 120),
    dim=st.integers(1, 6),
    labelled=st.floats(0, 1),
)
def test_random_streams_stay_consistent_and_deterministic(seed, n, dim, labelled):
    rng = np.random.default_rng(seed)
    walk = np.cumsum(rng.normal(0, 0.15, (n, 2)), axis=0)
    feats = rng.normal(size=(n, dim))
    labels = [str(rng.integers(0, 4)) if rng.random() < labelled else None for _ in range(n)]

    def run():
        m = Memory(MemoryParams(batch_size=int(rng_b.integers(1, 12))), seed=seed)
        for f, p, z in zip(feats, walk, labels):
            m.observe(f, p, label=z)
        return m

    rng_b = np.random.default_rng(seed)
    m1 = run()
    rng_b = np.random.default_rng(seed)
    m2 = run()
    m1.check_consistency()
    assert_same_map(m1, m2)
    lo = 1 - 1 / m1.params.episodic.lam
    r = m1.episodic.regularity_[m1.episodic.live_slots()]
    assert np.all((r >= lo - 1e-9) & (r <= 1))


def test_save_load_continue_identical(tmp_path):
    frames = [loop_frame(i, phase=0.1 * (i // 200)) for i in range(400)]
    whole = Memory(seed=3)
    est_whole = feed(whole, frames)
    part = Memory(seed=3)
    feed(part, frames[:137])
    part.save(tmp_path / "map.db")
    resumed = Memory.load(tmp_path / "map.db")
    est_rest = [resumed.observe(f, p, heading=h, label=z, time=0.2 * (i + 137))
                for i, (f, p, h, z) in enumerate(frames[137:])]
    for a, b in zip(est_whole[137:], est_rest):
        assert (a.episodic_node, a.semantic_node, a.label) == (b.episodic_node, b.semantic_node, b.label)
        assert np.array_equal(a.position, b.position) and a.activity == b.activity
    assert_same_map(whole, resumed)
    assert resumed.params == whole.params
    # the file is readable elsewhere: plain SQLite with a nodes table
    con = sqlite3.connect(tmp_path / "map.db")
    n = con.execute("SELECT COUNT(*) FROM nodes WHERE layer='episodic'").fetchone()[0]
    con.close()
    assert n == part.episodic.n_nodes


def test_empty_memory_round_trips(tmp_path):
    Memory(seed=5).save(tmp_path / "e.db")
    m = Memory.load(tmp_path / "e.db")
    assert m.seed == 5 and m.episodic is None


def test_atomic_save_keeps_previous_file(tmp_path, monkeypatch):
    path = tmp_path / "map.db"
    mem = Memory()
    feed(mem, [loop_frame(i) for i in range(30)])
    mem.save(path)
    before = path.read_bytes()
    feed(mem, [loop_frame(i) for i in range(30, 60)], start=30)

    import topomem.io.store as store

    def crash(*a, **k):
        raise OSError("disk died mid-save")

    monkeypatch.setattr(store, "_write_readable", crash)
    with pytest.raises(OSError):
        mem.save(path)
    assert path.read_bytes() == before
    assert not [p for p in tmp_path.iterdir() if p.name != "map.db"]
    assert Memory.load(path).n_frames_ == 30


def test_corrupt_truncated_newer_files(tmp_path):
    path = tmp_path / "map.db"
    mem = Memory()
    feed(mem, [loop_frame(i) for i in range(50)])
    mem.save(path)
    data = path.read_bytes()
    (tmp_path / "trunc.db").write_bytes(data[: len(data) // 2])
    with pytest.raises(MapFileError, match="corrupt|truncated|not a"):
        Memory.load(tmp_path / "trunc.db")
    (tmp_path / "junk.db").write_bytes(b"this is not a map" * 100)
    with pytest.raises(MapFileError):
        Memory.load(tmp_path / "junk.db")
    with pytest.raises(MapFileError, match="not found"):
        Memory.load(tmp_path / "missing.db")
    # flip bytes inside an array blob: the checksum catches it
    con = sqlite3.connect(path)
    blob = bytearray(con.execute("SELECT data FROM arrays WHERE name='episodic/state'").fetchone()[0])
    blob[100] ^= 0xFF
    con.execute("UPDATE arrays SET data=? WHERE name='episodic/state'", (bytes(blob),))
    con.commit()
    con.close()
    with pytest.raises(MapFileError, match="checksum"):
        Memory.load(path)
    mem.save(path)
    con = sqlite3.connect(path)
    con.execute("UPDATE meta SET value='99' WHERE key='format_version'")
    con.commit()
    con.close()
    with pytest.raises(MapFileError, match="version 99"):
        Memory.load(path)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(features=np.ones(5)), "length 5"),
        (dict(features=np.array([1.0, np.nan, 0, 0])), "NaN"),
        (dict(features=np.array([1.0, np.inf, 0, 0])), "NaN or inf"),
        (dict(features=np.ones((2, 2))), "1-D"),
        (dict(position=(1.0, 2.0, 3.0)), "two numbers"),
        (dict(position="here"), "two numbers"),
        (dict(position=(np.nan, 0.0)), "position contains NaN"),
        (dict(label=3), "label must be a string"),
        (dict(label=""), "non-empty"),
        (dict(heading=float("nan")), "heading"),
        (dict(time="noon"), "time"),
    ],
)
def test_bad_input_is_refused_and_changes_nothing(kwargs, message):
    mem = Memory()
    for i in range(25):
        mem.observe(np.array([math.sin(i), math.cos(i), 1.0, 0.5]), (0.1 * i, 0.0), label="a")
    before = snapshot(mem)
    frames, labels = mem.n_frames_, list(mem.labels_.names)
    args = dict(features=np.ones(4), position=(0.0, 0.0), heading=None, label=None, time=None)
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        mem.observe(**args)
    after = snapshot(mem)
    for k in before:
        assert np.array_equal(before[k], after[k]), k
    assert mem.n_frames_ == frames and mem.labels_.names == labels


def test_bad_params_named():
    from topomem import LayerParams

    with pytest.raises(ValueError, match="rho_a"):
        Memory(MemoryParams(episodic=LayerParams(rho_a=2.0)))
    with pytest.raises(ValueError, match="replay"):
        Memory(MemoryParams(replay="sometimes"))
    with pytest.raises(ValueError, match="position_scale_m"):
        Memory(MemoryParams(position_scale_m=-1.0))
    with pytest.raises(ValueError, match="unknown"):
        MemoryParams.from_dict({"episodic": {"nope": 1}})


def test_localize_needs_a_map_and_does_not_learn():
    mem = Memory()
    with pytest.raises(ValueError, match="empty"):
        mem.localize(np.ones(3), (0, 0))
    feed(mem, [loop_frame(i) for i in range(50)])
    w = mem.episodic.state_.copy()
    n = mem.episodic.n_nodes
    mem.localize(*loop_frame(7)[:3])
    assert np.array_equal(w, mem.episodic.state_) and mem.episodic.n_nodes == n


def test_version_exposed():
    assert topomem.__version__


def test_replay_may_add_regions_but_never_places():
    frames = [loop_frame(i) for i in range(120)]
    mem = Memory(MemoryParams(replay="off"))
    feed(mem, frames)
    # relabel half the places: replaying them must open regions with the new label
    ep = mem.episodic
    z = mem.labels_.add("west")
    ep.ensure_label_columns(z + 1)
    mem.semantic.ensure_label_columns(z + 1)
    west = ep.live_slots()[ep.positions(ep.live_slots())[:, 0] < 0]
    ep.labels_[west] = 0.0
    ep.labels_[west, z] = 5.0
    n_ep, n_sm = ep.n_nodes, mem.semantic.n_nodes
    k_ep = ep.kernel_[: ep.high_].copy()
    k_sm = mem.semantic.kernel_[: mem.semantic.high_].copy()
    mem.params = MemoryParams(replay="paper", replay_semantic_insertion=True)
    mem.replay()
    assert ep.n_nodes == n_ep
    assert mem.semantic.n_nodes > n_sm
    sm = mem.semantic
    assert "west" in {mem.labels_.name(l) for l in sm.labels_of(sm.live_slots())}
    assert np.array_equal(ep.kernel_[: ep.high_], k_ep)
    assert np.array_equal(sm.kernel_[: k_sm.size], k_sm)
    mem.check_consistency()


def test_paper_preset_is_table_2():
    p = MemoryParams.paper()
    for layer in (p.episodic, p.semantic):
        assert (layer.alpha1, layer.alpha2, layer.sigma_i2, layer.sigma2) == (0.5, 0.5, 1.1, 1.4)
        assert (layer.rho_a, layer.rho_r, layer.gamma_b, layer.gamma_n, layer.tau_b) == (0.75, 0.1, 0.2, 0.001, 0.5)
        assert (layer.psi, layer.lam, layer.context) == (0.001, 1.05, "all")
    assert p.replay == "paper" and p.batch_size == 10 and not p.replay_semantic_insertion
    mem = Memory(p)
    feed(mem, [loop_frame(i) for i in range(40)])
    mem.check_consistency()
    assert MemoryParams.from_dict(p.to_dict()) == p
