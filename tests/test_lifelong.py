"""The lifelong experiment end to end on the office (cheap features): a changed building is
learned and its closed passage forgotten, output streams and survives an interrupt, and a run
continued from its saved lap equals the uninterrupted one."""

import csv
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from topomem import Memory
from topomem.cli import app
from topomem.eval.lifelong import FRAME_COLUMNS, LAP_COLUMNS, Lifelong, cheap_features
from topomem.sim import build_office
from topomem.sim.changes import close_doorway, doorways, office_change, open_doorway, relabel_room

runner = CliRunner()
TIMING = ("ms_per_frame_median", "ms_per_frame_p99")


def read_csv(path):
    with open(path, newline="") as fh:
        return list(csv.reader(fh))


class Interrupt(Exception):
    pass


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    out = tmp_path_factory.mktemp("whole")
    run = Lifelong("sim:office", laps=3, change_at=1, features="cheap", seed=2)
    result = run.run(out)
    return out, run, result


def test_changed_office_is_learned_and_the_closed_passage_forgotten(uninterrupted):
    _, run, result = uninterrupted
    ch = result["change"]
    # with the cheap stand-in the room's look does not change, so its places keep their old label
    # counts a little longer than with the camera (docs/lifelong.md: 97.6 % on the first lap there)
    assert ch["laps_to_learn_new_room"] in (1, 2), ch["laps"]
    assert ch["laps"][0]["new_room_label_accuracy"] >= 0.85 and ch["new_room_label_accuracy"] >= 0.85
    assert ch["stale_places_left"] == 0 and ch["laps_to_forget"] is not None and ch["laps_to_forget"] <= 2
    assert ch["laps"][0]["bumps"] >= 1, "the robot never met the new wall"
    # the map has places in the new doorway, and none where the wall now stands
    xy = run.memory_.place_positions()
    new_door = np.array(ch["opened"]).reshape(2, 2).mean(0)
    assert np.min(np.linalg.norm(xy - new_door, axis=1)) < 0.3
    assert [r["lap"] for r in result["laps"]] == [1, 2, 3]


def test_interrupted_run_leaves_complete_rows_and_continues_identically(uninterrupted, tmp_path):
    whole, _, result = uninterrupted
    n1 = sum(1 for r in read_csv(whole / "frames.csv")[1:] if r[0] == "1")

    def stop(done):
        if done == n1 + 500:  # in the middle of lap 2
            raise Interrupt

    run = Lifelong("sim:office", laps=3, change_at=1, features="cheap", seed=2)
    with pytest.raises(Interrupt):
        run.run(tmp_path, on_frame=stop)
    laps = read_csv(tmp_path / "laps.csv")
    assert laps[0] == LAP_COLUMNS and len(laps) == 2 and laps[1][0] == "1"
    frames = read_csv(tmp_path / "frames.csv")
    assert frames[0] == FRAME_COLUMNS and len(frames) == 1 + n1 + 500  # every frame done is written
    assert all(len(r) == len(FRAME_COLUMNS) for r in frames)
    # continue from the lap saved: the same laps, frames and map as the run never interrupted
    back = Lifelong.load(tmp_path)
    assert back.lap_ == 1
    res = back.run(tmp_path)
    strip = lambda rows: [{k: v for k, v in r.items() if k not in TIMING} for r in rows]
    assert strip(res["laps"]) == strip(result["laps"])
    assert {k: v for k, v in res["change"].items()} == result["change"]
    ms = FRAME_COLUMNS.index("ms")
    a = [r[:ms] + r[ms + 1:] for r in read_csv(whole / "frames.csv")]
    b = [r[:ms] + r[ms + 1:] for r in read_csv(tmp_path / "frames.csv")]
    assert a == b
    m1, m2 = Memory.load(whole / "map.db"), Memory.load(tmp_path / "map.db")
    assert np.array_equal(m1.place_ids(), m2.place_ids())
    assert np.array_equal(m1.episodic.state_[: m1.episodic.high_], m2.episodic.state_[: m2.episodic.high_])
    assert np.array_equal(m1.blocked_links(), m2.blocked_links())


def test_cli_lifelong_json_and_files(tmp_path):
    out = tmp_path / "run"
    r = runner.invoke(app, ["lifelong", "sim:office", "--laps", "2", "--features", "cheap", "--conditions",
                            "night,cloudy", "--out", str(out), "--json"])
    assert r.exit_code == 0, r.output
    data = json.loads(r.stdout)
    assert set(data) == {"laps", "change", "camera"} and data["change"] is None and data["camera"] == "easy"
    assert [row["condition"] for row in data["laps"]] == ["night", "cloudy"]
    assert list(data["laps"][0]) == LAP_COLUMNS
    rows = read_csv(out / "laps.csv")
    assert rows[0] == LAP_COLUMNS and len(rows) == 3
    assert not (out / "INCOMPLETE").exists()
    assert (out / "figures" / "lifelong.png").stat().st_size > 0
    # --resume to more laps continues the saved run
    r = runner.invoke(app, ["lifelong", "sim:office", "--laps", "3", "--out", str(out), "--resume", "--json"])
    assert r.exit_code == 0, r.output
    assert [row["lap"] for row in json.loads(r.stdout)["laps"]] == [1, 2, 3]


@pytest.mark.parametrize("args, message", [
    (["--laps", "0"], "laps"),
    (["--laps", "2", "--change-at", "2"], "change_at"),
    (["--laps", "2", "--conditions", "foggy"], "foggy"),
    (["--laps", "2", "--odometry-noise", "-1"], "odometry-noise"),
    (["--laps", "2", "--features", "laser"], "features"),
    (["--laps", "2", "--resume"], "lifelong.json"),
])
def test_cli_lifelong_bad_input(tmp_path, args, message):
    r = runner.invoke(app, ["lifelong", "sim:office", "--out", str(tmp_path / "x"), *args])
    assert r.exit_code == 2 and message in r.output, r.output


def test_cli_lifelong_bad_world(tmp_path):
    for world in ("sim:castle", str(tmp_path / "nowhere"), "sim:office:laps=3"):
        r = runner.invoke(app, ["lifelong", world, "--laps", "1", "--out", str(tmp_path / "x")])
        assert r.exit_code == 2 and "error" in r.output, r.output


def test_changes_return_new_worlds_and_keep_rooms_reachable():
    from topomem.sim import GridPlanner

    w = build_office(0)
    occ = w.occupied.copy()
    new, ch = office_change(w)
    assert np.array_equal(w.occupied, occ), "the change edited the world it was given"
    room = next(r for r in new.rooms if r.label == ch.new_label)
    assert [r.label for r in w.rooms].count(ch.new_label) == 0
    doors = doorways(new, room)
    assert len(doors) == 1 and abs(np.mean(doors[0][::2]) - np.mean(ch.opened[::2])) < 0.2
    p = GridPlanner(new)
    corridor = np.array([12.0, 7.5])
    p.path(corridor, p.room_goal(room.outline))  # reachable through the new doorway
    # closing and reopening the same doorway gives the old grid back where the wall stood
    seg = doorways(w, next(r for r in w.rooms if r.name == ch.room))[0]
    shut = close_doorway(w, seg)
    assert not doorways(shut, next(r for r in shut.rooms if r.name == ch.room))
    again = open_doorway(shut, seg, depth_m=0.2)
    assert doorways(again, next(r for r in again.rooms if r.name == ch.room))
    with pytest.raises(ValueError, match="no room"):
        relabel_room(w, "attic", "x")


def test_cheap_features_are_deterministic_smooth_and_light_dependent():
    poses = np.array([[1.0, 2.0, 0.0], [1.02, 2.0, 0.0], [5.0, 2.0, 0.0]])
    a = cheap_features(poses, "cloudy", seed=1)
    assert np.allclose(np.linalg.norm(a, axis=1), 1.0)
    assert np.array_equal(a, cheap_features(poses, "cloudy", seed=1))
    assert a[0] @ a[1] > 0.99 and a[0] @ a[2] < 0.9
    assert a[0] @ cheap_features(poses, "night", seed=1)[0] < a[0] @ a[1]


def test_lap_labels_are_scored_on_the_frozen_map_and_the_pass_changes_nothing(uninterrupted):
    """label_accuracy is what the map, frozen at the lap's end, names for the lap's frames when it
    is not told their labels (label_accuracy_learning: the estimate of observe, made after the
    frame's label was counted). The frozen pass leaves every learned and carried array as it was."""
    import copy

    from topomem.eval.lifelong import frozen_labels
    from test_memory import assert_same_map

    _, run, result = uninterrupted
    for row in result["laps"]:
        assert 0.5 < row["label_accuracy"] <= 1.0 and 0.5 < row["label_accuracy_learning"] <= 1.0
    mem = run.memory_
    before = copy.deepcopy(mem)
    rng = np.random.default_rng(0)
    xy = mem.place_positions()[:40]
    poses = np.column_stack([xy, rng.uniform(-3, 3, len(xy))])
    feats = rng.normal(size=(len(xy), mem.n_features))
    named = frozen_labels(mem, feats, poses)
    assert len(named) == len(xy) and all(n is None or isinstance(n, str) for n in named)
    assert_same_map(before, mem)
    for a, b in ((before.episodic, mem.episodic), (before.semantic, mem.semantic)):
        assert np.array_equal(a.kernel_[: a.high_], b.kernel_[: b.high_]) and a.prev_winner_ == b.prev_winner_
