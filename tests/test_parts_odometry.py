"""Map odometry on its own: the memory's dead reckoning fed routes and their mirror images, and
the scan matcher (topomem.slam.scanmatch.ScanOdometry) fed a drive with drifting wheels and laser
scans, through public methods only."""

import dataclasses
import math

import numpy as np
import pytest

from topomem import Memory, MemoryParams
from topomem.slam.geometry import compose, wrap_angle
from topomem.slam.scanmatch import ScanOdometry
from topomem.sim import Laser, Odometry, build_office, tour
from topomem.sim.sensors import frame_rng


def odometry_route(n=120, seed=0):
    """A wandering drive as odometry poses: forward steps with turns left and right."""
    rng = np.random.default_rng(seed)
    pose = np.array([0.5, -0.3, 0.4])
    out = [pose]
    for i in range(n - 1):
        turn = 0.25 * math.sin(i / 9.0) + 0.05 * rng.standard_normal()
        pose = compose(pose, (0.08, 0.01 * math.cos(i / 5.0), turn))
        out.append(pose)
    return np.array(out)


def look(i):
    rng = np.random.default_rng([11, i])
    return rng.normal(size=16)  # every frame looks new: no place is recognized


def mapped(poses, **loc):
    p = MemoryParams()
    mem = Memory(dataclasses.replace(p, localizer=dataclasses.replace(p.localizer, **loc)), seed=0)
    return [mem.observe(look(i), q[:2], heading=float(q[2]), odometry=True) for i, q in enumerate(poses)]


def mirror(poses):
    return np.column_stack((poses[:, 0], -poses[:, 1], -poses[:, 2]))


@pytest.mark.parametrize("closure", [False, True])
def test_dead_reckoning_follows_the_odometry_and_its_mirror_image(closure):
    """A run that starts where its odometry says: the map-frame pose is the odometry itself while
    nothing is recognized; the mirrored route gives the mirrored poses."""
    route = odometry_route()
    est = np.array([e.pose for e in mapped(route, loop_closure=closure)])
    np.testing.assert_allclose(est[:, :2], route[:, :2], atol=1e-9)
    assert np.all(np.abs(wrap_angle(est[:, 2] - route[:, 2])) < 1e-9)
    est_m = np.array([e.pose for e in mapped(mirror(route), loop_closure=closure)])
    np.testing.assert_allclose(est_m, mirror(est), atol=1e-9)


def test_confidence_falls_with_the_distance_driven_since_a_match():
    route = odometry_route()
    ests = mapped(route, loop_closure=False)
    driven = np.concatenate(([0.0], np.cumsum(np.hypot(*np.diff(route[:, :2], axis=0).T))))
    conf = np.array([e.confidence for e in ests])
    assert conf[0] == pytest.approx(1.0)
    assert np.all(np.diff(conf) < 0)
    # a tenth of the metres driven: 1 / (1 + d / 10)
    np.testing.assert_allclose(conf, 1.0 / (1.0 + driven / 10.0), rtol=1e-6)


@pytest.fixture(scope="module")
def drive():
    """350 frames of an office tour: true poses, drifting wheels (noise level 2), laser scans."""
    world = build_office(0)
    _, poses = tour(world, laps=1, seed=0)
    poses = poses[:350]
    wheels = Odometry.level(2.0).run(poses, np.random.Generator(np.random.PCG64([0, 7])))
    laser = Laser()
    scans = np.array([laser.scan(world, p, frame_rng(0, i, "laser")) for i, p in enumerate(poses)])
    return poses, wheels, scans


def _err(est, poses):
    return np.hypot(est[:, 0] - poses[:, 0], est[:, 1] - poses[:, 1])


def test_scan_matching_takes_out_the_drift_of_the_wheels(drive):
    poses, wheels, scans = drive
    so = ScanOdometry()
    est = np.array([so.update(o, s) for o, s in zip(wheels, scans)])
    e_wheel, e_scan = _err(wheels, poses), _err(est, poses)
    assert e_wheel[-1] > 0.8
    assert e_scan.max() < 0.25 and e_scan[-1] < 0.2 * e_wheel[-1], (e_scan.max(), e_wheel[-1])
    h_wheel = abs(wrap_angle(wheels[-1, 2] - poses[-1, 2]))
    assert abs(wrap_angle(est[-1, 2] - poses[-1, 2])) < 0.3 * h_wheel
    assert so.scanned and so.fallbacks_ == 0


def test_scan_matching_takes_out_the_drift_of_the_mirrored_drive(drive):
    """The same drive in the mirror image of the building (wheels and scans mirrored: a turn to
    the left is one to the right) is corrected as well."""
    poses, wheels, scans = drive
    so = ScanOdometry()
    est = np.array([so.update(o, s[::-1]) for o, s in zip(mirror(wheels), scans)])
    e_wheel, e_scan = _err(mirror(wheels), mirror(poses)), _err(est, mirror(poses))
    assert e_scan.max() < 0.3 and e_scan[-1] < 0.25 * e_wheel[-1], (e_scan.max(), e_wheel[-1])
