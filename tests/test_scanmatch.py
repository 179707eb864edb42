"""Scan odometry: laser scans matched against keyframes correct drifting wheel odometry."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from topomem import MemoryParams
from topomem.slam.geometry import Rigid2D, wrap_angle
from topomem.slam.scanmatch import ScanOdometry, scan_odometry
from topomem.sim import Laser, Odometry, build_office, tour
from topomem.sim.sensors import frame_rng


@pytest.fixture(scope="module")
def office_drive():
    """The first 600 frames of an office tour: true poses, drifting wheels (level 1), laser scans."""
    world = build_office(0)
    _, poses = tour(world, laps=1, seed=0)
    poses = poses[:600]
    wheels = Odometry.level(1.0).run(poses, np.random.Generator(np.random.PCG64([0, 7])))
    laser = Laser()
    scans = np.array([laser.scan(world, p, frame_rng(0, i, "laser")) for i, p in enumerate(poses)])
    return poses, wheels, scans


def corrected(odo, scans, **kw):
    so = ScanOdometry(**kw)
    return np.array([so.update(o, s) for o, s in zip(odo, scans)]), so


def errors(est, poses):
    return np.hypot(est[:, 0] - poses[:, 0], est[:, 1] - poses[:, 1])


def test_scans_take_out_most_of_the_wheel_drift(office_drive):
    poses, wheels, scans = office_drive
    est, so = corrected(wheels, scans)
    e_wheel, e_scan = errors(wheels, poses), errors(est, poses)
    assert e_wheel[-1] > 1.0  # the wheels have drifted metres by the end
    assert e_scan[-1] < 0.25 * e_wheel[-1]
    assert np.median(e_scan) < 0.5 * np.median(e_wheel)
    heading_wheel = abs(wrap_angle(wheels[-1, 2] - poses[-1, 2]))
    heading_scan = abs(wrap_angle(est[-1, 2] - poses[-1, 2]))
    assert heading_scan < 0.3 * heading_wheel
    assert so.fallbacks_ == 0 and so.matched_ > 40


def test_perfect_wheels_stay_nearly_perfect(office_drive):
    poses, _, scans = office_drive
    est, _ = corrected(poses, scans)
    assert errors(est, poses).max() < 0.1


def test_without_scans_it_is_the_wheel_odometry(office_drive):
    _, wheels, _ = office_drive
    est, so = corrected(wheels, [None] * len(wheels))
    np.testing.assert_allclose(est, wheels, atol=1e-9)
    assert so.fallbacks_ == len(wheels) - 1


def test_a_blind_scan_falls_back_to_the_wheels(office_drive):
    poses, wheels, scans = office_drive
    scans = scans.copy()
    scans[300:305] = np.nan  # five frames of a broken scanner: no returns at all
    est, so = corrected(wheels, scans)
    # five blind frames, and the first scan after them, which has no keyframe to match yet
    assert so.fallbacks_ == 6
    assert np.all(np.isfinite(est))
    # the frames without scans move exactly as the wheels did
    so2 = ScanOdometry()
    for o, s in zip(wheels[:300], scans[:300]):
        so2.update(o, s)
    before = so2.pose_.copy()
    after = so2.update(wheels[300], scans[300])
    from topomem.slam.geometry import compose, relative_pose
    np.testing.assert_allclose(after, compose(before, relative_pose(wheels[299], wheels[300])), atol=1e-12)


@settings(max_examples=10, deadline=None)
@given(theta=st.floats(-math.pi, math.pi), tx=st.floats(-50, 50), ty=st.floats(-50, 50))
def test_it_uses_only_increments(office_drive, theta, tx, ty):
    """Odometry in any frame gives the same corrected motion in that frame: nothing absolute is read,
    which is what an unknown start needs."""
    _, wheels, scans = office_drive
    move = Rigid2D(theta, tx, ty)
    a, _ = corrected(wheels[:150], scans[:150])
    b, _ = corrected(move.poses(wheels[:150]), scans[:150])
    moved = move.poses(a)
    np.testing.assert_allclose(b[:, :2], moved[:, :2], atol=1e-6)
    np.testing.assert_allclose(wrap_angle(b[:, 2] - moved[:, 2]), 0.0, atol=1e-8)


def test_bad_input_is_named():
    so = ScanOdometry()
    with pytest.raises(ValueError, match="odometry"):
        so.update([0.0, 1.0], None)
    with pytest.raises(ValueError, match="odometry"):
        so.update([0.0, np.nan, 0.0], None)
    with pytest.raises(ValueError, match="fov_deg"):
        ScanOdometry(fov_deg=0)
    with pytest.raises(ValueError, match="laser_fov_deg"):
        MemoryParams.from_dict({"localizer": {"laser_fov_deg": 400.0}}).validate()
    assert scan_odometry(MemoryParams().localizer) is not None
    off = MemoryParams.from_dict({"localizer": {"scan_odometry": False}})
    assert scan_odometry(off.localizer) is None


def test_the_memory_maps_at_the_scan_corrected_pose(office_drive):
    from topomem import Memory
    poses, wheels, scans = office_drive
    feats = [np.r_[np.cos(np.arange(8) * p[0] / 3), np.sin(np.arange(8) * p[1] / 3)] for p in poses]
    err = {}
    for name, laser in (("wheels", [None] * len(poses)), ("scan", scans)):
        mem = Memory(seed=0)
        e = [mem.observe(f, o[:2], heading=o[2], time=0.2 * i, odometry=True, laser=s).pose
             for i, (f, o, s) in enumerate(zip(feats, wheels, laser))]
        err[name] = errors(np.array(e), poses)[-1]
    assert err["scan"] < 0.25 * err["wheels"], err
    # a scan that is not a 1-D array of ranges is refused, and nothing is learned from the frame
    n = mem.n_frames_
    with pytest.raises(ValueError, match="laser"):
        mem.observe(feats[0], wheels[-1, :2], heading=wheels[-1, 2], odometry=True, laser=np.ones((2, 90)))
    with pytest.raises(ValueError, match="laser"):
        mem.observe(feats[0], wheels[-1, :2], heading=wheels[-1, 2], odometry=True, laser="far")
    assert mem.n_frames_ == n


def test_a_saved_map_continues_the_scan_odometry_exactly(office_drive, tmp_path):
    from topomem import Memory
    poses, wheels, scans = office_drive
    feats = [np.r_[np.cos(np.arange(8) * p[0] / 3), np.sin(np.arange(8) * p[1] / 3)] for p in poses[:240]]

    def feed(mem, lo, hi):
        return [mem.observe(feats[i], wheels[i, :2], heading=wheels[i, 2], time=0.2 * i, odometry=True,
                            laser=scans[i]).pose for i in range(lo, hi)]

    whole = Memory(seed=0)
    a = feed(whole, 0, 240)
    first = Memory(seed=0)
    feed(first, 0, 120)
    first.save(tmp_path / "half.db")
    again = Memory.load(tmp_path / "half.db")
    b = feed(again, 120, 240)
    np.testing.assert_array_equal(np.array(a[120:]), np.array(b))
    # a damaged keyframe is refused with a clear error
    state = again.odometry.scan_.get_state()
    state["keyframe_pose"] = [0.0, float("nan"), 0.0]
    with pytest.raises(ValueError, match="keyframe_pose"):
        again.odometry.scan_.set_state(state)


@pytest.fixture(scope="module")
def office_two_laps():
    world = build_office(0)
    _, poses = tour(world, laps=2, seed=0)
    wheels = Odometry.level(2.0).run(poses, np.random.Generator(np.random.PCG64([3, 7])))
    laser = Laser()
    scans = np.array([laser.scan(world, p, frame_rng(3, i, "laser")) for i, p in enumerate(poses)])
    return poses, wheels, scans, len(poses) // 2


def test_back_on_old_ground_the_banked_keyframes_take_out_the_drift(office_two_laps):
    poses, wheels, scans, lap = office_two_laps
    plain, _ = corrected(wheels, scans, revisit=False)
    est, so = corrected(wheels, scans)
    e_plain, e_rev = errors(plain, poses), errors(est, poses)
    np.testing.assert_array_equal(est[:200], plain[:200])  # nothing to revisit yet: the same odometry
    assert so.revisits_ > 50
    # the second lap is anchored to the first: its error does not grow past the first lap's
    assert e_rev[lap:].max() <= e_rev[:lap].max() + 0.05
    assert e_rev[lap:].max() < e_plain[lap:].max()
    # the bank holds the ground covered, not the frames: a second lap adds few keyframes
    banked_lap1 = int((so.bank_frames <= lap).sum())
    assert len(so.bank_frames) < 1.2 * banked_lap1


def test_the_bank_survives_a_state_round_trip(office_two_laps):
    poses, wheels, scans, lap = office_two_laps
    k = lap + 300
    a = ScanOdometry()
    for o, s in zip(wheels[:k], scans[:k]):
        a.update(o, s)
    b = ScanOdometry()
    b.set_state(a.get_state())
    rest_a = [a.update(o, s) for o, s in zip(wheels[k:k + 300], scans[k:k + 300])]
    rest_b = [b.update(o, s) for o, s in zip(wheels[k:k + 300], scans[k:k + 300])]
    np.testing.assert_array_equal(np.array(rest_a), np.array(rest_b))
    assert a.revisits_ == b.revisits_ > 0
    bad = a.get_state()
    bad["bank_frames"] = bad["bank_frames"][:-1]
    with pytest.raises(ValueError, match="bank"):
        ScanOdometry().set_state(bad)


def test_a_scanner_with_another_beam_count_starts_a_new_bank(office_drive):
    poses, wheels, scans = office_drive
    so = ScanOdometry()
    for o, s in zip(wheels[:200], scans[:200]):
        so.update(o, s)
    assert len(so.bank_beams) > 0
    for o, s in zip(wheels[200:260], scans[200:260, ::2]):  # every other beam: 90 over the same field
        p = so.update(o, s)
    assert np.all(np.isfinite(p))
    assert all(n == 90 for n in so.bank_beams)
