"""Procedural buildings (sim:building): connected, labelled, navigable, toured."""

import numpy as np
import pytest
from scipy import ndimage

from topomem.io.datasets import open_source
from topomem.sim.building import build_building, building_tour
from topomem.sim.robot import DEFAULT_RADIUS_M
from topomem.sim.world import room_type


def standable(world, room, radius, inset=0.0):
    """Cells whose centre lies inside the room's outline (a rectangle; less `inset` metres along
    its edges) with at least `radius` to any wall."""
    xs, ys = world.cell_centres()
    lo, hi = room.outline.min(0) + inset, room.outline.max(0) - inset
    inside = ((ys > lo[1]) & (ys < hi[1]))[:, None] & ((xs > lo[0]) & (xs < hi[0]))[None, :]
    return inside & (world.clearance >= radius)


@pytest.mark.parametrize("block", range(4))
def test_buildings_are_connected_labelled_and_navigable(block):
    """For 100 seeds: every room has room for the robot (at its radius and at the tour planner's
    0.3 m), all of them in one piece of free space; labels as a building has them."""
    for seed in range(25 * block, 25 * block + 25):
        w = build_building(seed)
        assert w.occupied[0].all() and w.occupied[-1].all() and w.occupied[:, 0].all() and w.occupied[:, -1].all()
        rooms = [r for r in w.rooms if r.label != "corridor"]
        corridors = [r for r in w.rooms if r.label == "corridor"]
        assert len(corridors) >= 2, seed  # a main corridor and a branch at least
        assert 10 <= len(rooms) <= 16
        labels = [r.label for r in rooms]
        assert len(set(labels)) == len(labels), seed  # every room its own label
        types = {room_type(lab) for lab in labels}
        assert {"office", "kitchen", "meeting-room", "printer-area", "toilet"} <= types, (seed, types)
        for radius in (DEFAULT_RADIUS_M, 0.3):
            comp, _ = ndimage.label(w.clearance >= radius)
            pieces = set()
            for r in w.rooms:
                m = standable(w, r, radius)
                assert m.any(), f"seed {seed}: {r.name} has no cell for the robot at {radius} m"
                # the room's label is what its most open point (0.3 m inside its outline) reads
                deep = standable(w, r, radius, inset=0.3)
                rr, cc = np.unravel_index(np.argmax(np.where(deep, w.clearance, -1)), m.shape)
                assert deep[rr, cc]
                xs, ys = w.cell_centres()
                assert w.label_at((xs[cc], ys[rr])) == r.label
                pieces |= set(np.unique(comp[m]).tolist())
            # one piece of free space holds a cell of every room
            shared = set.intersection(*[set(np.unique(comp[standable(w, r, radius)]).tolist()) for r in w.rooms])
            assert shared - {0}, f"seed {seed}: the rooms are not all connected at radius {radius} m"


def test_rooms_option_and_seeds_differ():
    w = build_building(5, rooms=30)
    assert sum(r.label != "corridor" for r in w.rooms) == 30
    a, b = build_building(1000), build_building(1001)
    assert a.occupied.shape != b.occupied.shape or not np.array_equal(a.occupied, b.occupied)
    assert np.array_equal(build_building(1000).occupied, a.occupied)  # deterministic
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="seed"):
            build_building(bad)
    with pytest.raises(ValueError, match="rooms"):
        build_building(3, rooms=2)


@pytest.mark.parametrize("seed", [3, 17, 1000])
def test_tour_visits_every_room_and_laps(seed):
    w = build_building(seed)
    t, poses = building_tour(w, laps=1, seed=seed)
    assert np.all(w.clearance_at(poses[:, :2]) > 0.1)
    seen = {w.label_at(p[:2]) for p in poses}
    assert seen == {r.label for r in w.rooms}
    assert np.allclose(np.diff(t), 0.2)
    t2, poses2 = building_tour(w, laps=2, seed=seed)
    assert len(poses2) > 1.8 * len(poses)
    assert np.linalg.norm(poses2[len(poses) - 1, :2] - poses[0, :2]) < 0.6  # a lap ends where it began


def test_source_opens_a_building():
    src = open_source("sim:building:seed=4:rooms=6", camera="hard", seed=2)
    assert src.kind == "sim" and src.info["camera"] == "hard" and src.info["rooms"] == 6
    frames = src.frames()
    f0 = next(frames)
    assert f0.image.shape == (48, 64, 3) and f0.laser is not None and f0.label is not None
    with pytest.raises(ValueError, match="seed=N"):
        open_source("sim:building")
    with pytest.raises(ValueError, match="unknown sim:building option"):
        open_source("sim:building:seed=1:size=3")
    with pytest.raises(ValueError, match="camera"):
        open_source("sim:building:seed=1", camera="foggy")


def test_map_command_on_a_building_saves_the_camera(tmp_path):
    import json

    from typer.testing import CliRunner

    from topomem.cli import app

    runner = CliRunner()
    out = tmp_path / "run"
    r = runner.invoke(app, ["map", "sim:building:seed=5:rooms=4", "--camera", "blind", "--out", str(out)])
    assert r.exit_code == 0, r.output
    m = json.loads((out / "metrics.json").read_text())
    assert m["camera"] == "blind" and m["frames"] > 100 and m["source"] == "sim:building:seed=5:rooms=4"
    r = runner.invoke(app, ["map", "sim:building:seed=5:rooms=4", "--camera", "foggy", "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "--camera must be one of easy, hard, blind" in r.output
    assert not (tmp_path / "x").exists()
