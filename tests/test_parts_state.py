"""Memory's parts on their own: each fed through its public methods, and each part's state through
get_state / set_state into a fresh part of the same parameters, field by field."""

import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from topomem import Memory, MemoryParams
from topomem.model.forgetting import Forgetting, segments_cross
from topomem.params import ForgetParams, LocalizerParams
from topomem.slam.geometry import compose, relative_pose
from topomem.slam.loops import LoopCloser
from topomem.slam.mapodometry import MapOdometry
from topomem.slam.scanfield import FieldState
from topomem.slam.tracking import Tracker


def drive(n, seed, mirror=False):
    """Odometry poses of a wandering drive (mirrored: every turn the other way)."""
    rng = np.random.default_rng(seed)
    pose, out = np.array([0.2, -0.1, 0.3]), []
    for i in range(n):
        turn = (0.3 * math.sin(i / 7.0) + 0.05 * rng.standard_normal()) * (-1 if mirror else 1)
        pose = compose(pose, (0.07, 0.0, turn))
        out.append(pose)
    return out


def equal_states(a, b):
    (aa, am), (ba, bm) = a, b
    assert json.dumps(am, sort_keys=True) == json.dumps(bm, sort_keys=True)
    assert sorted(aa) == sorted(ba)
    for k in aa:
        assert aa[k].dtype == ba[k].dtype and np.array_equal(aa[k], ba[k]), k


# ---------------------------------------------------------------- map odometry
@pytest.mark.parametrize("start", ["odometry", "pose"])
def test_map_odometry_on_its_own_follows_the_increments_from_where_the_run_starts(start):
    """No layer yet (nothing to recognize): the mapping pose is the start moved by each increment,
    so it keeps the odometry's shape whatever the start."""
    lp = LocalizerParams(scan_odometry=False)
    odo = MapOdometry(lp)
    poses = drive(60, 1)
    begin = poses[0] if start == "odometry" else np.array([5.0, -2.0, 1.0])
    last = None
    for i, p in enumerate(poses):
        got, conf, last = odo.step(None, np.zeros(4), p, last, "odometry" if start == "odometry" else begin, i)
        want = compose(begin, relative_pose(poses[0], p))
        assert np.allclose(got[:2], want[:2], atol=1e-9) and math.isclose(math.cos(got[2] - want[2]), 1.0, abs_tol=1e-12)
        assert np.array_equal(last, p)
    assert odo.since_match_m_ == pytest.approx(0.07 * 59, rel=1e-9)
    assert conf == pytest.approx(1 / (1 + odo.since_match_m_ / 10))


def test_map_odometry_of_a_mirrored_drive_is_the_mirror_image():
    lp = LocalizerParams(scan_odometry=False)
    a, b = MapOdometry(lp), MapOdometry(lp)
    la = lb = None
    for i, (p, q) in enumerate(zip(drive(80, 2), drive(80, 2, mirror=True))):
        pa, _, la = a.step(None, np.zeros(4), p, la, np.zeros(3), i)
        pb, _, lb = b.step(None, np.zeros(4), q, lb, np.zeros(3), i)
    # the start (0.2, -0.1, 0.3) is not mirrored, the turns are: compare shapes from the first pose
    da = relative_pose(drive(80, 2)[0], drive(80, 2)[-1])
    db = relative_pose(drive(80, 2, mirror=True)[0], drive(80, 2, mirror=True)[-1])
    assert np.allclose(pa, da, atol=1e-9) and np.allclose(pb, db, atol=1e-9)
    assert np.allclose(da[:2] * [1, -1], db[:2], atol=1e-9) and math.isclose(da[2], -db[2], abs_tol=1e-9)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(-5, 5), min_size=3, max_size=3), st.integers(0, 7), st.floats(0, 30),
       st.one_of(st.none(), st.lists(st.floats(-1, 1), min_size=3, max_size=3)), st.integers(-1, 50))
def test_map_odometry_state_round_trips_field_by_field(pose, streak, since, fix, pinned):
    lp = LocalizerParams(scan_odometry=False)
    a = MapOdometry(lp)
    a.pose_, a.streak_, a.since_match_m_, a.pinned_ = np.array(pose), streak, since, pinned
    a.fix_ = None if fix is None else np.array(fix)
    a.streak_last_ = (3, np.array([1.0, 2.0])) if streak else None
    a.bank_frames_ = {4: np.array([0.1, 0.2, 0.3])}
    a.n_hit_matches_ = streak
    b = MapOdometry(lp)
    arrays, meta = a.get_state()
    b.set_state(arrays, json.loads(json.dumps(meta)))  # (through JSON, as the file holds it)
    equal_states(a.get_state(), b.get_state())


def test_map_odometry_refuses_a_pose_that_is_not_finite():
    a = MapOdometry(LocalizerParams(scan_odometry=False))
    arrays, meta = a.get_state()
    meta["mapping"]["pose"] = [0.0, float("nan"), 0.0]
    with pytest.raises(ValueError, match="mapping pose"):
        MapOdometry(a.params).set_state(arrays, meta)


# ---------------------------------------------------------------- the layers a part is fed
@pytest.fixture(scope="module")
def learned():
    """A memory that mapped a loop from odometry twice, with forgetting on (a factory of layers)."""
    p = MemoryParams()
    p = dataclasses.replace(p, forget=dataclasses.replace(p.forget, enabled=True))
    mem = Memory(p, seed=3)
    rng = np.random.default_rng(0)
    views = rng.normal(size=(40, 16))
    for lap in range(2):
        for i in range(40):
            a = 2 * math.pi * i / 40
            mem.observe(views[i] + 0.01 * rng.normal(size=16), (3 * math.cos(a), 3 * math.sin(a)),
                        heading=a + math.pi / 2, label="ab"[i // 20], odometry=True)
    return mem


def test_forgetting_fed_an_expected_place_that_never_wins_forgets_it_after_its_misses(learned):
    """Judged on its own: each passage that expects the place and ends without it winning is one
    miss; after `misses` passages the step returns it for removal, and no sooner."""
    ep = learned.episodic
    fp = ForgetParams(enabled=True, misses=3, radius_m=0.3, confidence=0.0)
    part = Forgetting(fp)
    live = ep.live_slots()
    target, other = int(live[0]), int(live[len(live) // 2])
    xy = ep.positions(target)
    doomed_at = None
    for passage in range(5):
        # a frame at the target's position (expected there) won by another place ...
        got = part.step(ep, (other, other), np.array([xy[0], xy[1], 0.0]), True)
        # ... then a frame far from every place ends the passage
        got += part.step(ep, (other, other), np.array([1e3, 1e3, 0.0]), True)
        if target in got:
            doomed_at = passage
            break
    assert doomed_at == fp.misses - 1
    ep.misses_[target] = 0  # (the fixture's layer is shared)


def test_forgetting_a_drive_clears_the_block_of_its_pair_and_state_round_trips(learned):
    ep = learned.episodic
    part = Forgetting(ForgetParams(enabled=True))
    a, b = (int(s) for s in ep.live_slots()[:2])
    ia, ib = int(ep.ids_[a]), int(ep.ids_[b])
    part.blocked_.add((min(ia, ib), max(ia, ib)))
    fresh = Forgetting(part.params)
    fresh.set_state(*part.get_state())
    equal_states(part.get_state(), fresh.get_state())
    part.step(ep, (a, b), np.array([0.0, 0.0, 0.0]), False)
    assert not part.blocked_ and part.blocked_links().shape == (0, 2)
    ep.misses_[:] = 0


def test_segments_cross_finds_the_crossing_and_not_the_miss():
    a = np.array([[0.0, -1.0], [5.0, -1.0]])
    b = np.array([[0.0, 1.0], [5.0, -0.5]])
    got = segments_cross(a, b, np.array([-1.0, 0.0]), np.array([1.0, 0.0]))
    assert got.tolist() == [True, False]


# ---------------------------------------------------------------- loop closure, tracker, field
def test_loop_closer_tracker_and_field_states_round_trip(learned):
    mem = learned
    assert mem.loops.graph_.initial_, "the fixture mapped no place into the pose graph"
    for part, fresh in ((mem.loops, LoopCloser(mem.params.localizer)),
                        (mem.tracker, Tracker(mem.params.localizer, seed=mem.seed))):
        arrays, meta = part.get_state()
        fresh.set_state(arrays, json.loads(json.dumps(meta)))
        equal_states(part.get_state(), fresh.get_state())
    assert FieldState(None).get_state() == ({}, {})


def test_loop_closer_refuses_a_heading_that_is_not_finite(learned):
    arrays, meta = learned.loops.get_state()
    meta = json.loads(json.dumps(meta))
    meta["mapping"]["last_vouched"] = [1, [0.0, 0.0, 0.0], float("inf")]
    with pytest.raises(ValueError, match="heading"):
        LoopCloser(learned.params.localizer).set_state(arrays, meta)


def test_the_memory_names_its_parts_and_saves_each(learned, tmp_path):
    parts = learned.parts()
    assert set(parts) == {"tracker", "loops", "odometry", "field", "forgetting"}
    learned.save(tmp_path / "m.db")
    back = Memory.load(tmp_path / "m.db")
    for name, part in parts.items():
        equal_states(part.get_state(), back.parts()[name].get_state())
