"""Forgetting (MemoryParams.forget): a place the robot passes but no longer recognizes is removed,
a region it no longer visits is kept, a wall it meets blocks the links through it, and every
structure stays consistent through removals and a save/load."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from topomem import Memory, MemoryParams
from topomem.nav.planner import place_graph, plan
from topomem.params import ForgetParams
from topomem.slam.posegraph import PlaceGraph
from topomem.params import LocalizerParams
from topomem.io.store import MapFileError


def forgetting(**kw) -> MemoryParams:
    return MemoryParams(forget=ForgetParams(enabled=True, **kw))


def view(p, paint=0.0):
    """Features of a position (smooth in it); `paint` rotates them towards another appearance."""
    k = np.arange(1, 9)
    a = np.concatenate([np.sin(p[0] * k), np.cos(p[1] * k), np.sin(p[1] * k + 0.5)])
    b = np.concatenate([np.cos(p[0] * k + 1.0), np.sin(p[1] * k + 2.0), np.cos(p[0] * k - p[1])])
    return math.cos(paint) * a + math.sin(paint) * b


def circle(n=300, radius=3.0, centre=(0.0, 0.0)):
    for i in range(n):
        a = 2 * math.pi * i / n
        yield np.array([centre[0] + radius * math.cos(a), centre[1] + radius * math.sin(a)]), a + math.pi / 2


def test_repainted_half_is_forgotten_the_rest_kept():
    """Three laps of a circle; then the north half is repainted (a new appearance) for six laps:
    most places learned there with the old look lose passage after passage and go, the region is
    covered by places again, and the south keeps its places."""
    mem = Memory(forgetting())
    for _ in range(3):
        for p, h in circle():
            mem.observe(view(p), p, heading=h)
    before = set(mem.place_ids().tolist())
    north = {i for i, xy in zip(mem.place_ids().tolist(), mem.place_positions()) if xy[1] > 0.5}
    south = {i for i, xy in zip(mem.place_ids().tolist(), mem.place_positions()) if xy[1] < -0.5}
    assert mem.forgetting.n_forgotten_ == 0, "an unchanged loop forgot places"
    for _ in range(6):
        for p, h in circle():
            mem.observe(view(p, paint=1.4 if p[1] > 0 else 0.0), p, heading=h)
    now = set(mem.place_ids().tolist())
    assert len(north - now) >= 0.8 * len(north), f"only {len(north - now)} of {len(north)} repainted places went"
    assert len(south - now) <= 0.1 * len(south), f"{len(south - now)} of {len(south)} unchanged places removed"
    assert now - before, "the new look made no places"
    xy = mem.place_positions()
    for p, _ in circle():
        assert np.min(np.linalg.norm(xy - p, axis=1)) < 0.35, f"no place near {p} any more"
    mem.check_consistency()


def test_region_not_visited_lately_is_kept():
    """Two rooms (circles) visited in turn for two rounds, then only the first for eight laps:
    every place of the second is still there."""
    mem = Memory(forgetting())
    for _ in range(2):
        for c in ((0.0, 0.0), (10.0, 0.0)):
            for p, h in circle(centre=c):
                mem.observe(view(p), p, heading=h)
    far = {i for i, xy in zip(mem.place_ids().tolist(), mem.place_positions()) if xy[0] > 5}
    assert len(far) > 20
    for _ in range(8):
        for p, h in circle():
            mem.observe(view(p), p, heading=h)
    assert far <= set(mem.place_ids().tolist())


def test_forgetting_off_changes_nothing():
    """With forgetting off (the default), the memory learns bit for bit as without the feature."""
    a, b = Memory(), Memory(MemoryParams(forget=ForgetParams(enabled=False, misses=1)))
    for _ in range(2):
        for p, h in circle(n=150):
            for m in (a, b):
                m.observe(view(p, 1.4 if p[1] > 0 else 0.0), p, heading=h)
    assert np.array_equal(a.place_ids(), b.place_ids())
    assert np.array_equal(a.episodic.state_, b.episodic.state_)


def rectangle(n_side=40, w=4.0, h=2.0):
    """Frames around a w x h rectangle, counter-clockwise from (0, 0)."""
    corners = [(0, 0), (w, 0), (w, h), (0, h), (0, 0)]
    for (x0, y0), (x1, y1) in zip(corners, corners[1:]):
        for t in np.linspace(0, 1, n_side, endpoint=False):
            p = np.array([x0 + t * (x1 - x0), y0 + t * (y1 - y0)])
            yield p, math.atan2(y1 - y0, x1 - x0)


def rectangle_and_a_bottom_link(laps: int):
    """The rectangle learned `laps` times (narrow wall band); (memory, a, b): two neighbouring
    places on its bottom side between x = 1 and 3 m, a west of b (a thin wall: no depth)."""
    mem = Memory(forgetting(wall_band_m=0.02, wall_depth_m=0.0))
    for _ in range(laps):
        for p, h in rectangle():
            mem.observe(view(p), p, heading=h)
    ids, xy = mem.place_ids(), mem.place_positions()
    bottom = np.flatnonzero((np.abs(xy[:, 1]) < 0.05) & (xy[:, 0] > 1.0) & (xy[:, 0] < 3.0))
    bottom = bottom[np.argsort(xy[bottom, 0])]
    return mem, int(ids[bottom[2]]), int(ids[bottom[3]])


def test_wall_met_blocks_the_link_and_the_planner_goes_around(tmp_path):
    """Two laps of a rectangle; the robot then stands on the bottom side facing east and meets a
    wall between two places: the link between them is blocked (and stays blocked through a
    save/load), and a plan between them goes the other way round."""
    mem, a, b = rectangle_and_a_bottom_link(laps=2)
    assert b in mem.neighbours(a)
    pa, pb = mem.place_position(a), mem.place_position(b)
    mem.observe(view(pa), pa, heading=0.0)
    wall = 0.5 * (pa[0] + pb[0])
    res = mem.blocked_ahead(wall - pa[0])
    assert [min(a, b), max(a, b)] in res["blocked"]
    assert res["removed"] == []
    assert [min(a, b), max(a, b)] in mem.blocked_links().tolist()
    g = place_graph(mem)
    assert not g.has_edge(a, b)
    mem.save(tmp_path / "m.db")
    back = Memory.load(tmp_path / "m.db")
    assert np.array_equal(back.blocked_links(), mem.blocked_links())
    route = plan(back, f"node:{b}", start=a)
    assert route.ok
    ys = back.place_positions(route.path)[:, 1]
    assert ys.max() > 1.5, "the route did not go round by the top side"


@pytest.mark.parametrize("depth", [0.0, 0.3])
def test_wall_removes_the_places_standing_in_it(depth):
    """The wall's face 0.6 m ahead: the places from wall_band_m before it to wall_depth_m +
    wall_band_m beyond it go (in the wall, or too near its far side); none behind or further."""
    mem = Memory(forgetting(wall_band_m=0.15, wall_depth_m=depth))
    for _ in range(2):
        for p, h in rectangle():
            mem.observe(view(p), p, heading=h)
    start = np.array([1.0, 0.0])
    mem.observe(view(start), start, heading=0.0)
    xy = mem.place_positions()
    ids = mem.place_ids()
    res = mem.blocked_ahead(0.6)
    # every place on the bottom side between 0.45 m and 0.75 m + depth ahead went
    band = ids[(np.abs(xy[:, 1]) < 0.05) & (xy[:, 0] >= 1.46) & (xy[:, 0] <= 1.74 + depth)]
    assert set(band.tolist()) <= set(res["removed"]) and band.size
    kept = ids[(xy[:, 0] < 1.4) | (xy[:, 0] > 1.8 + depth) | (xy[:, 1] > 0.5)]
    assert not set(kept.tolist()) & set(res["removed"])
    assert depth == 0 or np.any((xy[:, 0] > 1.8) & (xy[:, 0] < 1.74 + depth) & np.isin(ids, res["removed"]))
    mem.check_consistency()


def test_a_drive_clears_the_block():
    mem, a, b = rectangle_and_a_bottom_link(laps=1)
    pa, pb = mem.place_position(a), mem.place_position(b)
    mem.observe(view(pa), pa, heading=0.0)
    mem.blocked_ahead(0.5 * (pb[0] - pa[0]))
    assert len(mem.blocked_links())
    for t in np.linspace(0, 1, 8):  # the door is open again: the robot drives a -> b
        p = pa + t * (pb - pa)
        mem.observe(view(p), p, heading=0.0)
    assert [min(a, b), max(a, b)] not in mem.blocked_links().tolist()


def test_blocked_ahead_errors():
    mem = Memory(forgetting())
    with pytest.raises(ValueError, match="no pose"):
        mem.blocked_ahead()
    mem.observe(view(np.zeros(2)), np.zeros(2), heading=0.0)
    for bad in (0.0, -1.0, math.nan, True, "1"):
        with pytest.raises(ValueError, match="range_m"):
            mem.blocked_ahead(bad)


def test_params_refuse_bad_forget_values():
    for bad in (dict(radius_m=0.0), dict(misses=0), dict(confidence=1.5), dict(wall_band_m=math.inf),
                dict(enabled="yes"), dict(wall_depth_m=-0.1), dict(wall_depth_m=math.nan),
                dict(contradiction_misses=-1)):
        with pytest.raises(ValueError, match="ForgetParams"):
            MemoryParams(forget=ForgetParams(**bad)).validate()
    with pytest.raises(ValueError, match="unknown forget"):
        MemoryParams.from_dict({"forget": {"nope": 1}})
    assert MemoryParams.from_dict(forgetting().to_dict()) == forgetting()


def test_map_file_with_bad_forget_state_is_refused(tmp_path):
    import json
    import sqlite3

    mem = Memory(forgetting(wall_band_m=0.02))
    for p, h in rectangle():
        mem.observe(view(p), p, heading=h)
    mem.save(tmp_path / "m.db")
    for bad in ({"blocked": [[5, 3]]}, {"expected": "x"}, {"pose": [1, 2]}, {"extra": 1}):
        path = tmp_path / "bad.db"
        path.write_bytes((tmp_path / "m.db").read_bytes())
        con = sqlite3.connect(path)
        fg = json.loads(con.execute("SELECT value FROM meta WHERE key='forget'").fetchone()[0])
        fg.update(bad)
        con.execute("UPDATE meta SET value=? WHERE key='forget'", (json.dumps(fg),))
        con.commit()
        con.close()
        with pytest.raises(MapFileError, match="forget"):
            Memory.load(path)


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.floats(0.05, 1.5), st.integers(0, 3)), min_size=1, max_size=4), st.integers(0, 2**16))
def test_removals_keep_everything_consistent_and_saved(tmp_path_factory, bumps, seed):
    """Random walls met at random frames of a repainting loop: the layers stay consistent, the
    replay queue and blocked pairs name live places only (or are skipped), and a save/load
    continues exactly as the original."""
    rng = np.random.default_rng(seed)
    mem = Memory(forgetting(misses=1), seed=seed)
    frames = list(circle(n=80, radius=2.0))
    when = {int(rng.integers(40, 240)): (r, k) for r, k in bumps}
    t = 0
    for lap in range(3):
        for p, h in frames:
            mem.observe(view(p, paint=0.7 * lap), p, heading=h + rng.normal(0, 0.1))
            if t in when:
                mem.blocked_ahead(when[t][0])
            t += 1
    mem.check_consistency()
    live = set(mem.place_ids().tolist())
    assert all(a in live and b in live for a, b in mem.blocked_links().tolist())
    assert all(mem.episodic.alive_[s] for s in mem.recent_)
    path = tmp_path_factory.mktemp("m") / "m.db"
    mem.save(path)
    back = Memory.load(path)
    for p, h in frames[:30]:
        e1 = mem.observe(view(p, 2.0), p, heading=h)
        e2 = back.observe(view(p, 2.0), p, heading=h)
        assert e1.episodic_node == e2.episodic_node
    assert np.array_equal(mem.place_ids(), back.place_ids())
    assert np.array_equal(mem.episodic.state_[: mem.episodic.high_], back.episodic.state_[: back.episodic.high_])


def test_pose_graph_forgets_places_and_keeps_the_rest_anchored():
    g = PlaceGraph(LocalizerParams())
    for i in range(5):
        g.add_place(i, (float(i), 0.0, 0.0))
    for i in range(4):
        g.add_link(i, i + 1, (1.0, 0.0, 0.0), 1.0)
    g.update(solve=True)
    g.forget([0, 2])
    assert 0 not in g and 2 not in g and 1 in g and 3 in g
    named = {int(v) for row in g.factors_ for v in row[:2] if v >= 0}
    assert not named & {0, 2}
    priors = {int(row[1]) for row in g.factors_ if row[0] == -2}
    assert priors == {1, 3}, "the places that lost a neighbour are held by a weak prior"
    g.add_place(5, (5.0, 0.0, 0.0))
    g.add_link(4, 5, (1.0, 0.0, 0.0), 1.0)
    moved = g.update(solve=True)
    assert all(k in (1, 3, 4, 5) for k in moved)
    g2 = PlaceGraph(LocalizerParams())
    g2.set_state(g.get_state())
    assert set(g2.initial_) == set(g.initial_)


def test_odometry_mapping_with_forgetting_keeps_the_graph_bounded():
    """From drifting odometry, with places removed as it goes (a slowly repainted loop), the pose
    graph drops their variables in batches: it keeps the live places plus at most a batch of
    removed ones, and the memory stays consistent and loadable."""
    from topomem.slam.geometry import compose, relative_pose

    mem = Memory(forgetting(misses=1, confidence=0.0))
    rng = np.random.default_rng(3)
    odo, prev = np.array([3.0, 0.0, math.pi / 2]), None
    for lap in range(6):
        for p, h in circle(n=120):
            true = np.array([p[0], p[1], h])
            if prev is not None:
                odo = compose(odo, relative_pose(prev, true) * (1 + 0.01 * rng.standard_normal(3)))
            prev = true
            mem.observe(view(p, paint=0.5 * lap), odo[:2], heading=float(odo[2]), odometry=True)
    mem.check_consistency()
    dead = [i for i in mem.loops.graph_.initial_ if i not in mem.episodic.id_to_slot_]
    assert mem.forgetting.n_forgotten_ > 16 + len(dead), "no batch of removed places was dropped from the graph"
    assert len(dead) == mem.loops.dead_ <= max(16, len(mem.loops.graph_.initial_) // 4)
    assert {int(r[1]) for r in mem.loops.graph_.factors_ if r[0] == -2}, "no weak prior was left"
