"""The tracker (topomem.slam.localize.Localizer) on its own: fed odometry increments and the places a
frame offers (Candidates), through its public methods only. Fast: no map, no camera."""

import math

import numpy as np
import pytest

from topomem.slam.geometry import compose, wrap_angle
from topomem.slam.localize import Candidates, Localizer
from topomem.params import LocalizerParams


def tracker(**kw):
    # the track guard holds a jump back for dozens of frames, and without a laser the camera-only
    # tests (a distinctive view held for hold_frames, tests/test_localize_camera.py) hold `localized`
    # back: these tests look at the belief itself
    return Localizer(LocalizerParams(track=False, camera_checks=False, **kw), seed=3)


def seen(xy, heading=None, score=None):
    """Candidates at xy (K x 2), seen facing `heading` (rad, one per place; None: no clear view)."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    k = len(xy)
    hv = np.zeros((k, 2)) if heading is None else np.column_stack((np.cos(heading), np.sin(heading)))
    return Candidates(xy, hv, np.ones(k) if score is None else np.asarray(score, float))


@pytest.mark.parametrize("start", [(0.0, 0.0, 0.0), (2.0, -1.0, 1.1), (-3.0, 4.0, -2.5)])
def test_increments_move_the_belief_as_the_robot_moved(start):
    """Dead reckoning alone: every increment (forward, sideways, turning) moves the estimate by
    the same rigid motion, in the robot's frame."""
    loc = tracker()
    loc.start_at(start)
    truth = np.array(start, float)
    for inc in [(0.3, 0.0, 0.0), (0.2, 0.15, 0.3), (0.0, -0.2, -0.1), (0.25, 0.1, 0.6), (0.1, -0.3, 0.0)] * 2:
        loc.predict(inc)
        truth = compose(truth, inc)
    pose, conf, _ = loc.estimate()
    assert math.dist(pose[:2], truth[:2]) < 0.1, (pose, truth)
    assert abs(wrap_angle(pose[2] - truth[2])) < 0.05


@pytest.mark.parametrize("heading", [0.5, 2.0, -1.2, 3.0])
def test_the_estimate_keeps_the_heading_it_was_started_with(heading):
    loc = tracker()
    loc.start_at((1.0, 1.0, heading))
    pose, conf, ok = loc.estimate()
    assert abs(wrap_angle(pose[2] - heading)) < 0.02
    assert conf > 0.9 and ok


def _two_clusters(loc, a, b):
    """Half the belief at pose a, half at pose b (through the saved state, as a map file holds it)."""
    arrays, meta = loc.get_state()
    n = loc.params.n_particles
    rng = np.random.default_rng(1)
    p = np.empty((n, 3))
    p[: n // 2] = a
    p[n // 2:] = b
    p[:, :2] += 0.02 * rng.standard_normal((n, 2))
    arrays = {**arrays, "particles": p, "weights": np.full(n, 1.0 / n)}
    loc.set_state(arrays, {**meta, "lost": False, "frames": loc.params.settle_frames})


def test_a_place_seen_facing_one_way_favours_the_hypotheses_facing_that_way():
    """Two places, equally alike, each seen facing east: the hypotheses facing east win, those
    facing west (at the other place) lose."""
    loc = tracker(inject_floor=0.0, inject_max=0.0)
    _two_clusters(loc, (0.0, 0.0, 0.0), (5.0, 0.0, math.pi))
    for _ in range(3):
        loc.predict((0.0, 0.0, 0.0))
        loc.correct(seen([(0.0, 0.0), (5.0, 0.0)], heading=np.array([0.0, 0.0])))
    pose, conf, _ = loc.estimate()
    assert math.dist(pose[:2], (0.0, 0.0)) < 0.3, pose
    assert conf > 0.8


def test_the_place_that_looks_like_the_view_wins_between_two_clusters():
    loc = tracker(inject_floor=0.0, inject_max=0.0)
    _two_clusters(loc, (0.0, 0.0, 0.0), (5.0, 0.0, 0.0))
    for _ in range(3):
        loc.predict((0.0, 0.0, 0.0))
        loc.correct(seen([(0.0, 0.0), (5.0, 0.0)], score=[0.05, 1.0]))
    pose, conf, _ = loc.estimate()
    assert math.dist(pose[:2], (5.0, 0.0)) < 0.3, pose


def test_an_unknown_start_settles_on_the_place_the_views_keep_naming():
    """Kidnapped: the belief starts over every place and is not localized at once; a few frames of
    views that name one place (the robot driving on through it) make it localized there."""
    loc = tracker()
    places = np.array([[0.0, 0.0], [4.0, 0.0], [0.0, 4.0], [4.0, 4.0]])
    loc.start_unknown(places)
    pose, conf, ok = loc.estimate()
    assert not ok
    xy = np.array([4.0, 4.0])
    states = []
    for i in range(20):
        loc.predict((0.05, 0.0, 0.0))
        xy = xy + (0.05, 0.0)
        loc.correct(seen(np.vstack((places, xy)), score=[0.01, 0.01, 0.01, 0.01, 1.0]))
        pose, conf, ok = loc.estimate()
        states.append(ok)
    assert not states[0]  # one frame is not enough (settle_frames)
    assert states[-1] and math.dist(pose[:2], xy) < 0.4, (pose, xy)
