"""Mapping from odometry over many laps: a recognized place pins the pose once per passage
(LocalizerParams.repin_m, docs/lifelong.md)."""

import dataclasses

import numpy as np

from topomem import Memory, MemoryParams


_W = np.random.Generator(np.random.PCG64(5)).normal(0.0, 4.0, 32)
_B = np.random.Generator(np.random.PCG64(6)).uniform(0.0, 2 * np.pi, 32)


def view(x):
    """A view that depends on x along a corridor (random Fourier features of x: no two places
    a few centimetres apart look alike)."""
    return np.cos(_W * x + _B)


def mapped_corridor(params):
    """A 6 m corridor mapped with the recorded pose, the context reset; (memory, time after it)."""
    mem = Memory(params, seed=0)
    t = 0.0
    for x in np.arange(0.0, 6.0, 0.05):
        mem.observe(view(x), (x, 0.0), heading=0.0, time=t)
        t += 0.2
    mem.reset_context()
    return mem, t


def drive_past_a_place_that_keeps_looking_the_same(repin_m):
    """A corridor mapped with the recorded pose, then the robot comes back on odometry to the
    place at x = 3 and drives on 0.6 m while every frame still looks like that place (as at the end
    of a lap, where the robot drives on past the last place made facing that way). Returns the
    estimates of the last drive and the odometry x of each of its frames."""
    p = MemoryParams()
    p = dataclasses.replace(p, localizer=dataclasses.replace(p.localizer, repin_m=repin_m))
    mem, t = mapped_corridor(p)
    # on odometry (the map frame's own, no drift): the views of x = 2.9 .. 3.0, then the view of
    # x = 3.0 while the robot drives on to x = 3.6
    xs = np.arange(2.9, 3.6001, 0.05)
    ests = []
    for x in xs:
        ests.append(mem.observe(view(min(x, 3.0)), (x, 0.0), heading=0.0, time=t, odometry=True))
        t += 0.2
    return ests, xs


def test_a_place_pins_the_pose_once_and_the_odometry_carries_it_on():
    ests, xs = drive_past_a_place_that_keeps_looking_the_same(repin_m=1.0)
    # the place was recognized and pinned the pose (off the odometry by the place's offset)
    assert max(abs(e.pose[0] - x) for e, x in zip(ests, xs)) > 0.01
    # after the pin, the pose follows the odometry: it ends where the robot is
    assert abs(ests[-1].pose[0] - xs[-1]) < 0.1, ests[-1].pose


def test_pinning_on_every_frame_holds_the_pose_at_the_place():
    """The behaviour the pin rule replaces: with repin_m = 0 every frame of the streak pins the
    pose to the place, so the pose stays there while the robot drives 0.6 m on."""
    ests, xs = drive_past_a_place_that_keeps_looking_the_same(repin_m=0.0)
    assert xs[-1] - ests[-1].pose[0] > 0.4, ests[-1].pose


def test_the_pin_survives_save_and_load(tmp_path):
    """A map saved just after the pin continues exactly as the run that was not interrupted."""
    p = MemoryParams()
    frames = [(x, min(x, 3.0)) for x in np.arange(2.9, 3.6001, 0.05)]

    a, t = mapped_corridor(p)
    out_a = []
    for k, (x, v) in enumerate(frames):
        out_a.append(a.observe(view(v), (x, 0.0), heading=0.0, time=t + 0.2 * k, odometry=True).pose)
    b, t = mapped_corridor(p)
    out_b = []
    for k, (x, v) in enumerate(frames):
        if k == 5:
            assert b.odometry.pinned_ >= 0  # pinned by now
            b.save(tmp_path / "m.db")
            b = Memory.load(tmp_path / "m.db")
        out_b.append(b.observe(view(v), (x, 0.0), heading=0.0, time=t + 0.2 * k, odometry=True).pose)
    assert np.array_equal(np.array(out_a), np.array(out_b))
