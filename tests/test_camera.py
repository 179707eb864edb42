"""The simulated camera: appearance anchored to the building, the hard and blind modes."""

import numpy as np
import pytest

from topomem.slam.geometry import Rigid2D
from topomem.sim import Camera, build_office, tour
from topomem.sim.sensors import CAMERA_MODES, frame_rng, scene
from topomem.sim.world import Room, World, room_type


def two_rooms(names=("1-CR-1", "1-2PO-1"), shift=(0.0, 0.0), anchor=None) -> World:
    """A 10 m x 6 m box split by a wall at x = 5 with a doorway; the grid moved by `shift` metres
    (whole cells), the rooms named `names`."""
    res = 0.05
    occ = np.zeros((120, 200), bool)
    occ[:2], occ[-2:], occ[:, :2], occ[:, -2:] = True, True, True, True
    occ[:, 99:101] = True
    occ[50:70, 99:101] = False  # the doorway
    sx, sy = shift
    rect = lambda x0, x1: np.array([[x0, 0.0], [x1, 0.0], [x1, 6.0], [x0, 6.0]]) + [sx, sy]
    rooms = [Room(room_type(names[0]), names[0], rect(0.0, 5.0)), Room(room_type(names[1]), names[1], rect(5.0, 10.0))]
    return World(occ, res, np.array([sx, sy]), rooms, anchor=anchor)


def test_room_type_strips_run_names_and_suffixes():
    assert [room_type(s) for s in ("1-CR-1", "2-CR-1", "CR-A", "2PO1-A", "office-3", "kitchen", "meeting-room")] == \
        ["CR", "CR", "CR", "2PO", "office", "kitchen", "meeting-room"]
    assert room_type(None) == ""


@pytest.mark.parametrize("mode", ["easy", "hard"])
def test_a_wall_looks_the_same_from_every_pose(mode):
    """Texture is a function of the wall point: wherever two poses see the same point of a wall,
    it has the same colour (a pattern keyed to the ray or the pose would fail)."""
    w = two_rooms()
    cam = Camera(mode=mode)
    rng = np.random.default_rng(0)
    pts, faces, cols = [], [], []
    for _ in range(60):
        pose = np.array([rng.uniform(0.5, 4.5), rng.uniform(0.5, 5.5), rng.uniform(-np.pi, np.pi)])
        hits = cam.wall_hits(w, pose)
        rgb, poster, has = cam.wall_texture(hits)
        pts.append(hits["point"])
        faces.append(hits["face"])
        cols.append(np.where(has[:, None], poster, rgb))
    pts, faces, cols = np.concatenate(pts), np.concatenate(faces), np.concatenate(cols)
    from scipy.spatial import cKDTree

    pairs = np.array(sorted(cKDTree(pts).query_pairs(0.004)))
    pairs = pairs[faces[pairs[:, 0]] == faces[pairs[:, 1]]]
    assert len(pairs) > 500
    same = np.all(np.abs(cols[pairs[:, 0]] - cols[pairs[:, 1]]) < 1e-9, axis=1)
    assert same.mean() > 0.97  # the rest straddle a panel's edge
    # and the texture does vary along the walls (not one colour everywhere); the hard camera's
    # repeats: three shades per room type and a few posters
    n = len(np.unique(np.round(cols, 6), axis=0))
    assert n > 50 if mode == "easy" else 4 <= n <= 20


@pytest.mark.parametrize("mode", CAMERA_MODES)
def test_two_runs_of_one_building_look_alike(mode):
    """Runs name their rooms differently ("1-CR-1", "2-CR-1") and map the building in frames of
    their own: the same pose in the building renders the same image."""
    cam = Camera(mode=mode)
    a = two_rooms(("1-CR-1", "1-2PO-1"))
    b = two_rooms(("2-CR-1", "2-2PO-2"))
    # run c's grid lies 3 m east and 1.5 m north of the building's frame; its anchor maps back
    c = two_rooms(("7-CR-3", "7-2PO-1"), shift=(3.0, 1.5), anchor=Rigid2D(0.0, -3.0, -1.5))
    for pose in ([2.0, 3.0, 0.3], [7.0, 1.0, 2.5], [4.0, 5.0, -1.2]):
        pose = np.array(pose)
        kw = dict(time_s=4.0, run=3)
        ia = cam.render(a, pose, "cloudy", None, **kw)
        assert np.array_equal(ia, cam.render(b, pose, "cloudy", None, **kw))
        shifted = pose + [3.0, 1.5, 0.0]
        if mode == "hard":  # the people are the run's own: compare where none is in view
            if cam.occluded(a, pose, **kw).any() or cam.occluded(c, shifted, **kw).any():
                continue
        ic = cam.render(c, shifted, "cloudy", None, **kw)
        assert np.abs(ia.astype(int) - ic).max() <= 1  # the same up to rounding


def test_without_the_anchor_a_moved_grid_looks_different():
    """The planted bug the anchor exists for: a run's grid in its own frame, no anchor."""
    cam = Camera()
    a = two_rooms()
    c = two_rooms(shift=(3.0, 1.5))
    pose = np.array([2.0, 3.0, 0.3])
    assert not np.array_equal(cam.render(a, pose), cam.render(c, pose + [3.0, 1.5, 0.0]))


def test_rooms_of_one_type_share_colour_in_the_hard_camera():
    w = build_office(0)
    offices = [i for i, r in enumerate(w.rooms) if r.label.startswith("office")]
    codes = w.room_type_code(np.array(offices))
    assert len(set(codes.tolist())) == 1
    others = w.room_type_code(np.array([i for i, r in enumerate(w.rooms) if not r.label.startswith("office")]))
    assert codes[0] not in set(others.tolist())


def test_hard_camera_is_seeded_and_deterministic():
    w = build_office(0)
    t, poses = tour(w, laps=1, seed=0)
    hard = Camera(mode="hard")
    idx = range(0, len(poses), 7)
    for i in list(idx)[:40]:
        kw = dict(time_s=float(t[i]), run=5)
        a = hard.render(w, poses[i], "cloudy", frame_rng(5, i, "camera"), **kw)
        assert np.array_equal(a, hard.render(w, poses[i], "cloudy", frame_rng(5, i, "camera"), **kw))
    # different run seeds put the people and the furniture elsewhere
    s0, s1 = scene(w, 0), scene(w, 1)
    assert s0.centre.shape[0] > 5
    assert not np.allclose(s0.positions(0.0)[:5], s1.positions(0.0)[:5])
    occ0 = np.array([hard.occluded(w, poses[i], float(t[i]), 0).mean() for i in idx])
    occ1 = np.array([hard.occluded(w, poses[i], float(t[i]), 1).mean() for i in idx])
    assert not np.array_equal(occ0, occ1)
    # occluders on some frames, not on every frame
    for occ in (occ0, occ1):
        assert 0.1 < np.mean(occ > 0) < 0.95
    # the people walk: the same run, another time
    assert not np.allclose(s0.positions(0.0), s0.positions(3.0))
    # the exposure drifts within a run (no noise: rng None, nobody in view)
    pose = poses[0]
    means = [hard.render(w, pose, "cloudy", None, time_s=ts, run=2).mean() for ts in np.arange(0, 120, 10.0)]
    assert max(means) - min(means) > 10
    easy = [Camera().render(w, pose, "cloudy", None, time_s=ts, run=2).mean() for ts in np.arange(0, 120, 10.0)]
    assert max(easy) - min(easy) == 0


def test_blind_camera_renders_one_image():
    w = build_office(0)
    cam = Camera(mode="blind")
    imgs = [cam.render(w, np.array([x, 7.5, h]), c, np.random.default_rng(i), time_s=i, run=i)
            for i, (x, h, c) in enumerate([(5.0, 0.0, "cloudy"), (12.0, 2.0, "night"), (20.0, -1.0, "sunny")])]
    assert imgs[0].shape == (cam.height, cam.width, 3) and imgs[0].dtype == np.uint8
    assert all(np.array_equal(imgs[0], im) for im in imgs[1:])
    with pytest.raises(ValueError, match="camera mode"):
        Camera(mode="foggy")
