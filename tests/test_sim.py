"""Worlds, ray casting, camera, laser, odometry and features."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from topomem.io.features import RandomCNN, laser_features
from topomem.sim import Camera, Laser, Odometry, GridPlanner, build_office, cast_rays, tour, wall_follow, wander
from topomem.sim.motion import apply_alignment, read_places_lst
from topomem.sim.sensors import cast_rays_numpy
from topomem.sim.world import World, load_ros_map

from conftest import DATA  # noqa: E402

needs_data = pytest.mark.needs_data  # skipped without the data, a failure in CI (conftest.py)


def box_world():
    """A 10 m x 6 m room at 0.05 m, walls one cell thick, origin at (0, 0)."""
    occ = np.zeros((120, 200), bool)
    occ[0, :] = occ[-1, :] = True
    occ[:, 0] = occ[:, -1] = True
    return World(occ, 0.05, np.zeros(2))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**16), res_kind=st.sampled_from(["float", "float64", "float32", "int"]),
       shape=st.sampled_from([(1,), (7,), (3, 5)]), max_range=st.sampled_from([0.3, 2.0, 20.0, 1e3]))
def test_compiled_ray_casting_is_the_array_version_bit_for_bit(seed, res_kind, shape, max_range):
    """`cast_rays` traces each ray on its own in compiled code; `cast_rays_numpy` steps all rays
    together. On random grids (walls, pillars, open edges), from inside and outside the grid, with
    the resolution a Python float, an int or a NumPy scalar (which changes the type the clearance
    steps are taken in), every distance is the same float."""
    rng = np.random.default_rng(seed)
    h, w = int(rng.integers(5, 60)), int(rng.integers(5, 60))
    occ = rng.random((h, w)) < rng.choice([0.0, 0.02, 0.2])
    if rng.random() < 0.5:
        occ[0, :] = occ[-1, :] = True
    res = {"float": float(rng.choice([0.05, 0.1, 0.25])), "float64": np.float64(0.05), "float32": np.float32(0.1),
           "int": 1}[res_kind]
    world = World(occ, res, rng.normal(0.0, 2.0, 2))
    size = np.array([w, h]) * float(res)
    origin = world.origin + rng.uniform(-0.2, 1.2, 2) * size
    angles = rng.uniform(-4.0, 4.0, shape)
    got = cast_rays(world, origin, angles, max_range)
    want = cast_rays_numpy(world, origin, angles, max_range)
    assert got.shape == want.shape == shape
    assert got.tobytes() == want.tobytes()


def test_ray_casting_known_distances():
    w = box_world()
    pose = np.array([3.0, 2.0])
    d = cast_rays(w, pose, np.array([0.0, math.pi / 2, math.pi, -math.pi / 2]), 20.0)
    # walls are the cells x in [0, 0.05) and [9.95, 10); y in [0, 0.05) and [5.95, 6)
    assert d == pytest.approx([9.95 - 3.0, 5.95 - 2.0, 3.0 - 0.05, 2.0 - 0.05], abs=0.05)
    assert cast_rays(w, pose, np.array([0.0]), 2.0)[0] == pytest.approx(2.0)


def test_laser_and_camera_agree_on_wall_distance():
    w = box_world()
    pose = np.array([3.0, 3.0, 0.0])
    scan = Laser(n_beams=180, noise_m=0.0).scan(w, pose)
    ahead = scan[90]  # beam 90 of -90..+89 looks straight ahead
    cam = Camera()
    centre = cast_rays(w, pose[:2], pose[2] + cam.column_angles[[31, 32]], cam.max_range_m).mean()
    assert ahead == pytest.approx(6.95, abs=0.05)
    assert centre == pytest.approx(ahead, abs=0.05)
    # and the rendered wall's apparent height shrinks with that distance
    img_near = cam.render(w, np.array([8.0, 3.0, 0.0]))
    img_far = cam.render(w, pose)
    ceiling = img_far[0, 32].astype(int)  # the far wall leaves ceiling above it
    wall_rows = lambda im: int(np.sum(np.abs(im[:24, 32].astype(int) - ceiling).sum(1) > 0))
    assert wall_rows(img_near) > wall_rows(img_far)


def test_office_is_connected_and_labelled():
    w = build_office(0)
    labels = {r.label for r in w.rooms}
    assert {"corridor", "kitchen", "printer-area", "meeting-room"} <= labels
    assert sum(l.startswith("office") for l in labels) >= 4
    p = GridPlanner(w)
    reach = p.reachable(p.room_goal(w.rooms[0].outline))
    for r in w.rooms:
        g = p.room_goal(r.outline)
        assert reach[p.nearest_cell(g)], f"{r.name} unreachable"
        assert w.label_at(g) == r.label


def test_tour_never_enters_walls_and_visits_every_room():
    w = build_office(1)
    t, poses = tour(w, laps=1, seed=1)
    assert np.all(w.is_free(poses[:, :2]))
    seen = {w.label_at(p[:2]) for p in poses}
    assert seen == {r.label for r in w.rooms}
    speed = np.linalg.norm(np.diff(poses[:, :2], axis=0), axis=1) / np.diff(t)
    assert speed.max() <= 0.5 + 1e-9
    for behaviour in (wall_follow(w, poses[0], 600), wander(w, poses[0], 600, seed=2)):
        assert np.all(w.is_free(behaviour[1][:, :2]))


def test_images_differ_between_rooms_more_than_along_a_corridor():
    w = build_office(0)
    cam, cnn = Camera(), RandomCNN()
    corridor = next(r for r in w.rooms if r.name == "corridor-main")
    cy = corridor.centre[1]
    along = [np.array([x, cy, 0.0]) for x in np.linspace(10.0, 11.0, 6)]
    f_along = cnn(np.stack([cam.render(w, p) for p in along]))
    d_along = np.linalg.norm(f_along[1:] - f_along[0], axis=1).mean()
    p = GridPlanner(w)
    rooms = [np.array([*p.room_goal(r.outline), 0.5]) for r in w.rooms if r.label != "corridor"]
    f_rooms = cnn(np.stack([cam.render(w, q) for q in rooms]))
    d_rooms = np.linalg.norm(f_rooms[:, None] - f_rooms[None], axis=2)[np.triu_indices(len(rooms), 1)].mean()
    assert d_rooms > d_along
    # deterministic for a seed, night darker than sunny
    rng = lambda: np.random.default_rng(4)
    a = cam.render(w, along[0], "cloudy", rng())
    assert np.array_equal(a, cam.render(w, along[0], "cloudy", rng()))
    assert cam.render(w, along[0], "night", rng()).mean() < cam.render(w, along[0], "sunny", rng()).mean()
    with pytest.raises(ValueError, match="condition"):
        cam.render(w, along[0], "foggy")


def test_random_cnn_deterministic_unit_norm():
    img = np.random.default_rng(0).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    f1, f2 = RandomCNN(seed=3)(img), RandomCNN(seed=3)(img)
    assert f1.shape == (256,) and np.linalg.norm(f1) == pytest.approx(1.0)
    assert np.array_equal(f1, f2)
    assert not np.allclose(f1, RandomCNN(seed=4)(img))
    with pytest.raises(ValueError, match="48 x 64"):
        RandomCNN()(np.zeros((10, 10, 3), np.uint8))
    g = laser_features(np.linspace(1, 5, 180))
    assert g.shape == (36,) and np.linalg.norm(g) == pytest.approx(1.0)


def test_odometry_drift_grows_with_distance():
    n = 2000
    x = np.linspace(0, 200, n)
    poses = np.column_stack((x, np.zeros(n), np.zeros(n)))
    odo = Odometry.level(1.0).run(poses, np.random.default_rng(0))
    err = np.linalg.norm(odo[:, :2] - poses[:, :2], axis=1)
    assert err[n // 10] < err[n // 2] < err[-1]
    assert np.allclose(Odometry().run(poses, np.random.default_rng(0)), poses)


@needs_data
def test_cold_trajectory_stays_in_free_space():
    seq = DATA / "cold" / "freiburg" / "seq1_cloudy1"
    w = load_ros_map(seq / "map" / "map.yaml", seq / "map" / "labels.json")
    _, raw, labels, _ = read_places_lst(seq / "places.lst")
    poses = apply_alignment(raw, seq / "align.json")
    share = w.is_free(poses[:, :2]).mean()
    assert share > 0.95, share
    assert w.label_at(poses[0, :2]) is not None


def test_rigid_transform_points_and_poses_agree(tmp_path):
    import json

    from topomem.sim.motion import Rigid2D

    (tmp_path / "align.json").write_text(json.dumps({"theta_rad": math.pi / 2, "tx": 1.0, "ty": -2.0}))
    t = Rigid2D.from_align_json(tmp_path / "align.json")
    poses = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, math.pi / 2]])
    out = t.poses(poses)
    assert out[:, :2] == pytest.approx(t.points(poses[:, :2]))
    assert out[0] == pytest.approx([1.0, -1.0, math.pi / 2])
    assert out[1, :2] == pytest.approx([-1.0, -2.0]) and abs(out[1, 2]) == pytest.approx(math.pi)
    assert apply_alignment(poses, tmp_path / "align.json") == pytest.approx(out)
