"""The localizer with the camera alone knows when it does not know: two identical rooms split the
belief and it says so until the corridor between them decides; a blind camera never localizes."""

import dataclasses
import math

import numpy as np
import pytest

from topomem import Memory, MemoryParams
from topomem.slam.geometry import Rigid2D, wrap_angle

ROOMS = (0.0, 12.0)  # the x of the two rooms' centres; the corridor joins them along y = 0


def view(x, y, heading):
    """What the camera sees: in a room (within 2.5 m of its centre) a view that depends only on the
    pose relative to the room's centre, the same in both rooms; in the corridor a view of its own."""
    k = np.arange(1, 7)
    for cx in ROOMS:
        if math.hypot(x - cx, y) < 2.5:
            rx, ry = x - cx, y
            return np.concatenate([np.sin(k * rx / 1.3), np.cos(k * ry / 1.3), np.sin(k * (rx + ry) / 1.7 + heading)])
    return np.concatenate([np.cos(k * x / 1.1 + 2.0), np.sin(k * x / 2.3), 0.5 * np.ones(6)])


def circle(cx, r=1.5, n=120, laps=1.0, phase=0.0):
    a = 2 * math.pi * (np.arange(int(n * laps)) / n + phase)
    return np.column_stack([cx + r * np.cos(a), r * np.sin(a), wrap_angle(a + math.pi / 2)])


def line(x0, x1, step=0.05):
    n = int(round(abs(x1 - x0) / step))
    xs = x0 + (x1 - x0) * np.arange(n) / n
    return np.column_stack([xs, np.zeros(n), np.full(n, 0.0 if x1 > x0 else math.pi)])


def tour():
    """Room A's circle twice, the corridor to B, B's circle twice, the corridor back: the mapping run."""
    return np.vstack([circle(ROOMS[0], laps=2.0, phase=0.0), line(1.5, 10.5), circle(ROOMS[1], laps=2.0, phase=0.5),
                      line(10.5, 1.5)])


def learned(poses, feats):
    mem = Memory(MemoryParams(), seed=0)
    for i, (p, f) in enumerate(zip(poses, feats)):
        mem.observe(f, p[:2], heading=p[2], time=0.2 * i)
    return mem


def run(mem, truth, feats, start="unknown", move=Rigid2D(1.0, 30.0, -20.0)):
    odo = move.poses(truth) if start == "unknown" else truth
    mem.reset_context()
    if start == "unknown":
        mem.relocalize(None)
    out = []
    for p, o, f in zip(truth, odo, feats):
        e = mem.localize(f, o[:2], o[2], odometry=True)
        out.append((math.hypot(e.pose[0] - p[0], e.pose[1] - p[1]), e.localized))
    return np.array([o[0] for o in out]), np.array([o[1] for o in out])


def test_two_identical_rooms_are_not_localized_until_the_corridor_decides():
    poses = tour()
    mem = learned(poses, [view(*p) for p in poses])
    # kidnapped in room B: a lap and a half of its circle (it looks just like A), then out along the
    # corridor towards A, whose views are the corridor's own
    circ = circle(ROOMS[1], laps=1.5, phase=0.5)  # starts at (10.5, 0), facing -y
    out = line(10.5, 3.0)
    truth = np.vstack([circ, out])
    err, loc = run(mem, truth, [view(*p) for p in truth])
    in_room = slice(0, len(circ))
    # the belief splits between the rooms: never a confident answer in the room
    assert not loc[in_room].any()
    # once in the corridor the sequence decides, the robot says so, and it is right
    assert loc[len(circ):].any()
    first = len(circ) + int(np.flatnonzero(loc[len(circ):])[0])
    assert first < len(truth) - 60
    assert np.all(err[first:][loc[first:]] <= 0.5)
    # and never a frame reported localized while wrong
    assert not np.any(loc & (err > 0.5))


def test_without_the_distinctiveness_test_the_aliased_rooms_are_falsely_localized():
    """The planted bug: without the camera-only tests the same run says localized in the wrong room
    (so the test above can fail)."""
    poses = tour()
    feats = [view(*p) for p in poses]
    p = MemoryParams()
    off = dataclasses.replace(p, localizer=dataclasses.replace(p.localizer, camera_checks=False))
    mem = Memory(off, seed=0)
    for i, (q, f) in enumerate(zip(poses, feats)):
        mem.observe(f, q[:2], heading=q[2], time=0.2 * i)
    circ = circle(ROOMS[1], laps=1.5, phase=0.5)
    err, loc = run(mem, circ, [view(*q) for q in circ])
    assert np.any(loc & (err > 0.5))


@pytest.mark.parametrize("start", ["known", "unknown"])
def test_a_blind_camera_never_says_localized(start):
    poses = tour()
    blind = np.concatenate([np.ones(6), np.zeros(6), 0.3 * np.ones(6)])  # one fixed image
    mem = learned(poses, [blind] * len(poses))
    truth = np.vstack([circle(ROOMS[0], laps=1.0), line(1.5, 10.5)])
    err, loc = run(mem, truth, [blind] * len(truth), start=start)
    assert not loc.any()


def test_the_camera_checks_state_round_trips_and_damage_is_refused(tmp_path):
    poses = tour()
    mem = learned(poses, [view(*p) for p in poses])
    truth = line(3.0, 9.0)
    run(mem, truth, [view(*p) for p in truth], start="known")
    loc = mem.tracker.localizer_
    assert loc.held_ > 0 and loc.distinct_ > 0
    mem.save(tmp_path / "m.db")
    back = Memory.load(tmp_path / "m.db").tracker.localizer_
    assert (back.distinct_, back.held_) == (loc.distinct_, loc.held_)
    np.testing.assert_array_equal(back.held_pose_, loc.held_pose_)
    arrays, meta = loc.get_state()
    for bad in ({"distinct": float("nan"), "held": 1, "held_pose": None},
                {"distinct": 0.1, "held": -1, "held_pose": None},
                {"distinct": 0.1, "held": 1, "held_pose": [0.0, 1.0]}):
        with pytest.raises(ValueError, match="localizer"):
            back.set_state(arrays, {**meta, "camera": bad})
