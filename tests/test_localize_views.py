"""The view memory (topomem.slam.views): per place a view per heading sector, learned while mapping,
compared by the camera-only localizer with the frame; saved in the map file, checked on load."""

import dataclasses
import math
import sqlite3

import numpy as np
import pytest

from topomem import Memory, MemoryParams
from topomem.io.mapcheck import MapContentError, check_views
from topomem.slam.views import ViewMemory, check_view_arrays


def unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def test_a_place_keeps_one_view_per_heading_sector():
    rng = np.random.default_rng(0)
    east, west = unit(rng.normal(size=16)), unit(rng.normal(size=16))
    vm = ViewMemory(bins=4, rate=0.1)
    for _ in range(5):
        vm.learn_one(3, 7, 2.5 * east, 0.05)  # any scale: taken at unit norm
        vm.learn_one(3, 7, west, math.pi - 0.05)
    assert vm.n_views == 2
    ids = np.array([-1, -1, -1, 7])
    cos = np.array([-np.inf, -np.inf, -np.inf, 0.2])  # the place's own features look only fair
    best, rows = vm.appearance(west, ids, cos)
    assert best[3] == pytest.approx(1.0, abs=1e-6)  # its westward view is the frame
    assert np.isneginf(best[:3]).all()  # free slots stay free
    assert rows[3, vm.sector(math.pi)] == pytest.approx(1.0, abs=1e-6)
    assert rows[3, vm.sector(0.0)] == pytest.approx(float(east @ west), abs=1e-5)
    assert np.isneginf(rows[3, [vm.sector(math.pi / 2), vm.sector(-math.pi / 2)]]).all()  # never seen that way
    xy, heading, score = vm.candidates(rows[[3]], np.array([[1.0, 2.0]]), np.zeros((1, 2)), best[[3]],
                                       vm.directions(np.array([3])), 10.0)
    # one candidate a view, at the place, facing the way the view was seen, scored by it
    assert xy.shape == (2, 2) and np.allclose(xy, [1.0, 2.0])
    by_way = {round(math.atan2(h[1], h[0])): s for h, s in zip(heading, score)}
    assert by_way[3] == pytest.approx(1.0, abs=1e-5) and by_way[0] < 0.01


def test_a_slot_taken_by_a_new_place_forgets_the_old_views_and_stale_ids_are_not_offered():
    vm = ViewMemory(bins=4)
    vm.learn_one(0, 1, np.ones(8), 0.0)
    vm.learn_one(0, 2, -np.ones(8), math.pi)  # slot 0 now holds place 2
    assert vm.n_views == 1 and vm.high_ == 1  # (the freed row is reused)
    _, rows = vm.appearance(unit(np.ones(8)), np.array([2]), np.array([0.0]))
    assert np.isneginf(rows[0, vm.sector(0.0)]) and rows[0, vm.sector(math.pi)] == pytest.approx(-1.0, abs=1e-6)
    # the layer says slot 0 holds place 5 (place 2 was removed): its views are not 5's
    best, rows = vm.appearance(unit(np.ones(8)), np.array([5]), np.array([0.3]))
    assert best[0] == 0.3 and np.isneginf(rows).all()


def test_the_state_round_trips_and_damage_is_refused():
    rng = np.random.default_rng(1)
    vm = ViewMemory(bins=4)
    for i in range(40):
        vm.learn_one(int(rng.integers(0, 10)), 100, rng.normal(size=12), float(rng.uniform(-4, 4)))
    st = vm.get_state()
    back = ViewMemory(bins=4)
    back.set_state(st)
    f = unit(rng.normal(size=12))
    ids, cos = np.full(10, 100), np.zeros(10)
    a, ra = vm.appearance(f, ids, cos)
    b, rb = back.appearance(f, ids, cos)
    np.testing.assert_allclose(a, b, atol=1e-6)
    np.testing.assert_allclose(ra, rb, atol=1e-6)
    empty = ViewMemory(bins=4)
    empty.set_state({})  # a map saved before the view memory: it starts empty
    assert empty.n_views == 0
    bad = [
        {**st, "views": np.where(np.arange(st["views"].size).reshape(st["views"].shape) == 0, np.nan, st["views"])},
        {**st, "view_keys": st["view_keys"] * np.array([1, 1, 0, 1]) + np.array([0, 0, 4, 0])},  # sector 4 of 4
        {**st, "view_keys": np.vstack([st["view_keys"][:1], st["view_keys"][:-1]])},  # a sector twice
        {**st, "view_headings": st["view_headings"] * 3.0},
        {**st, "view_keys": st["view_keys"] + np.array([[0, 0, 0, 0]] * (len(st["views"]) - 1) + [[0, 1, 0, 0]])},
        {k: v for k, v in st.items() if k != "view_headings"},
        {**st, "views": st["views"][:, :5]},
    ]
    for arrays in bad[:-1]:
        with pytest.raises(ValueError, match="view memory"):
            check_view_arrays(arrays, 4)
    with pytest.raises(MapContentError, match="localizer/views"):
        check_views({f"localizer/{k}": v for k, v in bad[-1].items()}, MemoryParams(),
                    {"high": 10, "n_features": 12})
    with pytest.raises(MapContentError, match="localizer/views"):  # a slot the place layer does not have
        check_views({f"localizer/{k}": v for k, v in st.items()}, MemoryParams(), {"high": 3, "n_features": 12})
    check_views({f"localizer/{k}": v for k, v in st.items()}, MemoryParams(), {"high": 10, "n_features": 12})


def corridor_view(x, heading):
    """A corridor 0..20 m whose view facing west at x is much like its view facing east at 20 - x:
    driven back, every place looks like another place learned the first way."""
    k = np.arange(1, 9)
    east = math.cos(heading) > 0
    u = x if east else 20.0 - x
    # (and a little of what only this way shows: the far end of the corridor)
    end = np.array([1.0, 0.0]) if east else np.array([0.0, 1.0])
    return np.concatenate([np.sin(k * u / 2.1), np.cos(k * u / 3.3), 0.7 * end])


def drive(x0, x1, step=0.05):
    n = int(round(abs(x1 - x0) / step))
    xs = x0 + (x1 - x0) * np.arange(n) / n
    return np.column_stack([xs, np.zeros(n), np.full(n, 0.0 if x1 > x0 else math.pi)])


def learned(bins, index_min_places=5000):
    p = MemoryParams()
    lp = dataclasses.replace(p.localizer, view_bins=bins, index_min_places=index_min_places)
    mem = Memory(dataclasses.replace(p, localizer=lp), seed=0)
    poses = np.vstack([drive(0.0, 20.0), drive(20.0, 0.0)])
    for i, q in enumerate(poses):
        mem.observe(corridor_view(q[0], q[2]), q[:2], heading=q[2], time=0.2 * i)
    return mem


def track(mem, truth):
    mem.reset_context()
    mem.relocalize(truth[0])
    err, loc = [], []
    for q in truth:
        e = mem.localize(corridor_view(q[0], q[2]), q[:2], q[2], odometry=True)
        err.append(math.hypot(e.pose[0] - q[0], e.pose[1] - q[1]))
        loc.append(e.localized)
    return np.array(err), np.array(loc)


@pytest.mark.parametrize("index_min_places", [5000, 0])  # every place offered, or the spatial index's
def test_a_corridor_driven_back_is_recognized_by_its_views_of_that_way(index_min_places):
    back = drive(18.0, 2.0)
    with_views = learned(4, index_min_places)
    assert with_views.views.n_views > with_views.episodic.n_nodes  # places seen both ways have two
    err, loc = track(with_views, back)
    assert np.mean(err <= 0.25) >= 0.9 and loc[-100:].mean() >= 0.8
    assert not np.any(loc & (err > 0.5))
    # the planted bug: without the view memory the places, learned mostly facing east, look too
    # much like the aliased ones: the same drive is reported localized on far fewer frames
    err0, loc0 = track(learned(0, index_min_places), back)
    assert loc0.mean() < loc.mean() - 0.3


def test_views_are_saved_and_a_map_without_them_still_loads(tmp_path):
    mem = learned(4)
    mem.save(tmp_path / "m.db")
    back = Memory.load(tmp_path / "m.db")
    assert back.views.n_views == mem.views.n_views
    for k, v in mem.views.get_state().items():
        np.testing.assert_allclose(back.views.get_state()[k], v, atol=1e-6)
    with sqlite3.connect(tmp_path / "m.db") as con:
        names = {r[0] for r in con.execute("select name from arrays")}
    assert {"localizer/views", "localizer/view_keys", "localizer/view_headings"} <= names
    # a map saved before the view memory (none saved): it loads, with no views, and localizes
    mem.views = ViewMemory(4)
    mem.save(tmp_path / "old.db")
    old = Memory.load(tmp_path / "old.db")
    assert old.views.n_views == 0
    err, _ = track(old, drive(2.0, 18.0))
    assert np.mean(err <= 0.5) > 0.5
