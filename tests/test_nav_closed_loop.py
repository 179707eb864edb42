"""Closed-loop navigation: the simulated robot, the world changing under it, region behaviours,
the controller replanning round a blocked corridor, `topomem navigate-bench`."""

import copy
import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from topomem import Memory
from topomem.cli import app
from topomem.slam.geometry import wrap_angle
from topomem.eval.metrics import Featurizer, learn_pass
from topomem.io.datasets.sources import Source
from topomem.nav.behaviours import CAREFUL, CORRIDOR, BehaviourTable
from topomem.nav.bench import LearnedWorld, Task, run_task
from topomem.nav.controller import Controller
from topomem.sim import GridPlanner, Laser, Odometry, Robot, build_office, tour
from topomem.sim.motion import WallFollower, drive_path, guarded, wall_follow
from topomem.sim.stream import simulate
from topomem.sim.world import Room, World

runner = CliRunner()
RES = 0.05


def rect(x0, y0, x1, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)


def ring_world() -> World:
    """A ring of 1.6 m corridors round a 8 m x 4 m block: the hall along the bottom, the lab
    along the top, a corridor on each side. Two ways from the hall to the lab."""
    w, h = 11.2, 7.2
    occ = np.zeros((int(round(h / RES)), int(round(w / RES))), bool)
    occ[:2, :] = occ[-2:, :] = True
    occ[:, :2] = occ[:, -2:] = True
    world = World(occ, RES, np.zeros(2), [
        Room("hall", "hall", rect(0, 0, w, 1.6)), Room("lab", "lab", rect(0, 5.6, w, h)),
        Room("corridor", "corridor-west", rect(0, 1.6, 1.6, 5.6)),
        Room("corridor", "corridor-east", rect(9.6, 1.6, w, 5.6))], name="ring")
    world.block(rect(1.6, 1.6, 9.6, 5.6))  # the block in the middle
    return world


RING = ring_world()


@pytest.fixture(scope="module")
def ring():
    """The ring, learned from one drive round it anticlockwise (the recorded pose)."""
    world = ring_world()
    loop = np.array([(0.8, 0.8), (10.4, 0.8), (10.4, 6.4), (0.8, 6.4), (0.8, 0.8), (4.0, 0.8)])
    corners = [np.linspace(a, b, max(2, int(np.linalg.norm(b - a) / 0.1))) for a, b in zip(loop[:-1], loop[1:])]
    poses = drive_path(world, np.vstack(corners), start_heading=0.0)
    times = np.arange(len(poses)) / 5.0
    source = Source("ring", "sim", len(poses), lambda: simulate(world, times, poses, None), world)
    mem = Memory(seed=0)
    fz = Featurizer("auto", seed=0)
    learned = learn_pass(mem, source, fz)
    return LearnedWorld("ring", mem, world, fz, poses, [r.label for r in learned.records])


# ------------------------------------------------------------------ the robot
def test_robot_frames_are_the_simulators_along_the_same_poses():
    """Wall following, closed loop on a sensing Robot, gives the poses of `wall_follow` and the
    frames `simulate` renders along them."""
    w = build_office(0)
    start = np.array([6.0, 7.5, 0.0])
    times, poses = wall_follow(w, start, 40)
    robot = Robot(w, start, seed=3, radius_m=0.0)
    policy = WallFollower(w)
    frames = [robot.frame()]
    for _ in range(39):
        v, turn = policy(robot.pose_, 0.2)
        frames.append(robot.step(guarded(w, robot.pose_, v, turn, 0.2, 0.15), turn, 0.2))
    ref = list(simulate(w, times, poses, None, seed=3))
    assert len(frames) == len(ref) == 40
    for f, g in zip(frames, ref):
        assert f.index == g.index and f.label == g.label
        assert np.array_equal(f.pose, g.pose)
        # noise 0: the true pose (Odometry.run leaves headings unwrapped)
        assert f.odometry[:2] == pytest.approx(g.odometry[:2], abs=1e-9)
        assert wrap_angle(float(f.odometry[2] - g.odometry[2])) == pytest.approx(0.0, abs=1e-9)
        assert f.time == pytest.approx(g.time) and f.speed_mps == pytest.approx(g.speed_mps, abs=1e-9)
        assert f.turn_rad == pytest.approx(g.turn_rad, abs=1e-12)
        assert np.array_equal(f.image, g.image) and np.array_equal(f.laser, g.laser)


def test_robot_stops_at_a_wall_counts_the_contact_and_drifts_with_noisy_odometry():
    w = ring_world()
    robot = Robot(w, (0.8, 0.8, math.pi), camera=None, laser=None, radius_m=0.2)
    for _ in range(40):  # 8 m/s-seconds towards the west wall, 0.7 m away
        robot.step(0.5, 0.0, 0.2)
    assert robot.collisions_ > 0
    assert w.clearance_at(robot.pose_[:2]) >= 0.2
    assert robot.pose_[0] == pytest.approx(0.3, abs=0.11)  # stopped at its radius from the wall
    assert robot.distance_m_ == pytest.approx(0.8 - robot.pose_[0], abs=1e-9)
    # turning on the spot is never a collision
    n = robot.collisions_
    robot.step(0.0, 1.0, 0.2)
    assert robot.collisions_ == n
    # noisy odometry: seeded per frame, drifts from the truth, the same for the same seed
    runs = []
    for seed in (1, 1, 2):
        r = Robot(w, (0.8, 0.8, 0.0), camera=None, laser=None, odometry=Odometry.level(1.0), seed=seed)
        for _ in range(100):
            r.step(0.4, 0.05, 0.2)
        runs.append(r.odometry_.copy())
        truth = r.pose_
    assert np.array_equal(runs[0], runs[1]) and not np.array_equal(runs[0], runs[2])
    assert 0.0 < np.linalg.norm(runs[0][:2] - truth[:2]) < 2.0
    with pytest.raises(ValueError, match="dt"):
        robot.step(0.1, 0.0, 0.0)
    with pytest.raises(ValueError, match="pose"):
        Robot(w, (0.0, 1.0))


def test_blocking_a_region_changes_rays_clearance_and_grid_plans():
    w = ring_world()
    gp = GridPlanner(w, clearance_m=0.3)
    a, b = (0.8, 3.0), (0.8, 4.5)
    short = gp.path(a, b)
    assert len(short) < 25  # straight up the west corridor
    laser = Laser(noise_m=0.0)
    before = laser.scan(w, np.array([0.8, 2.0, math.pi / 2]))[90]
    assert w.block((0.0, 3.4, 1.6, 3.8)) > 0  # shut the west corridor
    after = laser.scan(w, np.array([0.8, 2.0, math.pi / 2]))[90]
    assert before > 3.0 and after == pytest.approx(1.4, abs=0.06)
    assert w.clearance_at((0.8, 3.6)) == 0.0
    long = gp.path(a, b)  # the planner sees the change: round the ring
    assert len(long) > 150 and long[:, 0].max() > 9.6
    assert w.block((0.0, 3.4, 1.6, 3.8), occupied=False) > 0  # opened again
    assert len(gp.path(a, b)) == len(short)
    with pytest.raises(ValueError, match="rectangle"):
        w.block((1.0, 1.0, 0.0, 2.0))
    with pytest.raises(ValueError, match="outline"):
        w.block([[0, 0], [1, 1]])


# ------------------------------------------------------------------ behaviours
def test_behaviour_table_defaults_and_a_users_file(tmp_path):
    t = BehaviourTable()
    assert t("corridor") == CORRIDOR and t("CR-A") == CORRIDOR and t("corridor-main") == CORRIDOR
    assert t("office-3") == CAREFUL and t("2PO1-A") == CAREFUL and t(None) == CAREFUL
    assert t("DW-1").name == "doorway"
    spec = {"behaviours": {"sprint": {"speed_mps": 0.8, "lookahead_m": 1.5, "clearance_m": 0.1,
                                      "wall_following": True}},
            "regions": {"lab": "sprint", "*": "obstacle-avoidance"}}
    (tmp_path / "b.json").write_text(json.dumps(spec))
    (tmp_path / "b.yaml").write_text("behaviours:\n  sprint: {speed_mps: 0.8, lookahead_m: 1.5, clearance_m: 0.1, "
                                     "wall_following: true}\nregions:\n  lab: sprint\n  '*': obstacle-avoidance\n")
    for f in ("b.json", "b.yaml"):
        u = BehaviourTable.load(tmp_path / f)
        assert u("lab").speed_mps == 0.8 and u("corridor") == CAREFUL
        assert BehaviourTable.from_dict(u.to_dict())("lab") == u("lab")
    bad = [({"regions": {"lab": "sprint"}}, "does not define"),
           ({"regions": {"lab": "obstacle-avoidance"}}, "default"),
           ({"behaviours": {"x": {"speed_mps": 0, "lookahead_m": 1, "clearance_m": 0.1, "wall_following": True}},
             "regions": {"*": "x"}}, "speed_mps"),
           ({"behaviours": {"x": {"speed_mps": 0.3, "lookahead_m": 1, "clearance_m": 0.1}}, "regions": {"*": "x"}},
            "lacks wall_following"),
           ({"behaviours": {"x": {"speed_mps": 0.3, "lookahead_m": 1, "clearance_m": 0.1, "wall_following": "yes",
                                  }}, "regions": {"*": "x"}}, "true or false"),
           ({"regions": {"*": "obstacle-avoidance"}, "extra": 1}, "unknown key"),
           ([1, 2], "mapping")]
    for data, msg in bad:
        with pytest.raises(ValueError, match=msg):
            BehaviourTable.from_dict(data)
    (tmp_path / "broken.yaml").write_text("regions: [unclosed")
    with pytest.raises(ValueError, match="not valid YAML"):
        BehaviourTable.load(tmp_path / "broken.yaml")
    with pytest.raises(FileNotFoundError):
        BehaviourTable.load(tmp_path / "missing.json")


def test_behaviours_switch_at_region_boundaries(ring):
    """Hall -> lab by the west corridor: fast wall following in the corridor, slow obstacle
    avoidance in the hall and the lab, switching where the robot crosses between them."""
    o = run_task(ring, Task(np.array([3.5, 0.8, math.pi]), "lab"), seed=1)
    assert o.success and o.collisions == 0
    t = o.truth[: len(o.behaviours)]
    true = [ring.world.label_at(p[:2]) for p in t]
    inside = np.array([ring.world.clearance_at(p[:2]) > 0 for p in t])
    beh = np.array(o.behaviours)
    corridor = np.array([lab == "corridor" for lab in true]) & (t[:, 1] > 2.4) & (t[:, 1] < 4.8) & inside
    rooms = np.array([lab in ("hall", "lab") for lab in true]) & ((t[:, 1] < 1.0) | (t[:, 1] > 6.2)) & inside
    assert corridor.sum() > 10 and rooms.sum() > 10
    assert np.mean(beh[corridor] == CORRIDOR.name) > 0.9
    assert np.mean(beh[rooms] == CAREFUL.name) > 0.9
    # the switches happen near the boundaries (y = 1.6 and 5.6), not in the middle of a region
    switch = np.flatnonzero(beh[1:] != beh[:-1]) + 1
    assert len(switch) >= 2
    assert all(min(abs(t[k, 1] - 1.6), abs(t[k, 1] - 5.6)) < 0.8 for k in switch)
    # and the controller honours them: its speed never exceeds the region's behaviour's
    speed = {CORRIDOR.name: CORRIDOR.speed_mps, CAREFUL.name: CAREFUL.speed_mps, "doorway": 0.2}
    driven = np.linalg.norm(np.diff(o.truth[:, :2], axis=0), axis=1) * 5.0  # step k: after frame k
    assert np.all(driven <= np.array([speed[b] for b in beh[: len(driven)]]) + 1e-6)
    assert driven[corridor[: len(driven)]].max() > CAREFUL.speed_mps + 0.1


# ------------------------------------------------------------------ the controller
def test_blocked_corridor_mid_task_replans_and_arrives(ring):
    """Hall -> lab: the way by the west corridor is shorter; it is shut while the robot drives
    it. The robot must find the way blocked, replan round the east side and still arrive."""
    world = ring.world
    shut = (0.0, 3.4, 1.6, 3.8)

    def close_door(robot, step):
        if step == 15:
            world.block(shut)

    try:
        free = run_task(ring, Task(np.array([3.5, 0.8, math.pi]), "lab"), seed=2)
        assert free.success and free.truth[:, 0].max() < 5.0  # the short way: west
        o = run_task(ring, Task(np.array([3.5, 0.8, math.pi]), "lab"), seed=2, change=close_door)
    finally:
        world.block(shut, occupied=False)
    assert o.success, o.reason
    assert o.collisions == 0
    assert o.replans >= 1 and any("blocked" in r for r in o.replan_reasons)
    assert o.truth[:, 0].max() > 9.6  # it went round by the east corridor
    assert len(o.routes) >= 2 and o.routes[-1][:, 0].max() > 9.0


def test_controller_never_reads_the_frames_truth(ring):
    """The same drive from frames whose true pose and label are hidden (NaN, None) or present:
    identical commands."""
    def drive(hide):
        robot = Robot(ring.world, (3.5, 0.8, 0.0), seed=4)
        ctl = Controller(copy.deepcopy(ring.memory), "lab", ring.featurizer)  # the same localizer state
        ctl.start()
        frame, out = robot.frame(), []
        for _ in range(30):
            f = dataclasses.replace(frame, pose=np.full(3, np.nan), label=None) if hide else frame
            v, w = ctl(f)
            out.append((v, w))
            frame = robot.step(v, w, 0.2)
        return np.array(out)

    a, b = drive(True), drive(False)
    assert np.all(np.isfinite(a)) and np.array_equal(a, b)


def test_unknown_goal_label_fails_cleanly(ring):
    o = run_task(ring, Task(np.array([3.5, 0.8, 0.0]), "kitchen"), seed=1, max_steps=20)
    assert not o.success and o.steps == 0 and "unknown label" in o.reason


# ------------------------------------------------------------------ the command
def test_navigate_bench_cli_errors(tmp_path):
    r = runner.invoke(app, ["navigate-bench", "sim:office", "--tasks", "0"])
    assert r.exit_code == 2 and "--tasks" in r.output
    r = runner.invoke(app, ["navigate-bench", "sim:office", "--tasks", "2", "--odometry-noise", "-1"])
    assert r.exit_code == 2 and "--odometry-noise" in r.output
    r = runner.invoke(app, ["navigate-bench", str(tmp_path / "nowhere"), "--tasks", "1"])
    assert r.exit_code == 2 and "nowhere" in r.output
    (tmp_path / "t.json").write_text(json.dumps({"regions": {"lab": "obstacle-avoidance"}}))
    r = runner.invoke(app, ["navigate-bench", "sim:office", "--tasks", "1", "--behaviours", str(tmp_path / "t.json")])
    assert r.exit_code == 2 and "default" in r.output


def test_navigate_bench_cli_json_keys_and_figure(ring, tmp_path, monkeypatch):
    """The command on the ring (learned once by the fixture): the issue's JSON keys, a figure,
    and the same result for the same seed."""
    import topomem.nav.bench as bench

    monkeypatch.setattr(bench, "learn_world", lambda spec, **kw: ring)
    runs = [runner.invoke(app, ["navigate-bench", "sim:office", "--tasks", "2", "--seed", "3", "--json",
                                "--out", str(tmp_path / "out")]) for _ in range(2)]
    for r in runs:
        assert r.exit_code == 0, r.output
    d = json.loads(runs[0].output)
    assert {"success_rate", "length_ratio", "collisions", "replans", "ms_per_step"} <= set(d)
    assert d["tasks"] == 2 and 0.0 <= d["success_rate"] <= 1.0 and d["collisions"] == 0
    e = json.loads(runs[1].output)
    for k in ("success_rate", "length_ratio", "collisions", "replans", "steps"):
        assert d[k] == e[k]  # deterministic for a seed (timings aside)
    assert (tmp_path / "out" / "routes.png").stat().st_size > 10_000


@settings(max_examples=25, deadline=None)
@given(st.lists(st.tuples(st.floats(-0.3, 1.0), st.floats(-2.0, 2.0)), min_size=1, max_size=60),
       st.floats(0.05, 0.3))
def test_no_command_stream_drives_the_robot_into_a_wall(commands, radius):
    """Whatever it is told, the robot's body never overlaps an occupied cell; every refused move
    is a counted collision and leaves the position where it was."""
    w = RING
    robot = Robot(w, (0.8, 0.8, 0.3), camera=None, laser=None, radius_m=radius)
    for v, turn in commands:
        before = robot.pose_.copy()
        n = robot.collisions_
        robot.move(v, turn, 0.2)
        assert w.clearance_at(robot.pose_[:2]) >= radius
        if robot.collisions_ > n:
            assert np.array_equal(robot.pose_[:2], before[:2])
        else:
            assert np.hypot(*(robot.pose_[:2] - before[:2])) == pytest.approx(abs(v) * 0.2, abs=1e-9)


# ------------------------------------------------------------------ steering while not localized
def _blind_drive(ring, steps, offset=(0.0, 0.0), start=(3.5, 0.8, 0.0), **kw):
    """Drive `steps` frames to the lab, camera-only with the blind camera (the localizer can
    never say localized), the odometry shifted by `offset` (a planted error in where the
    controller believes it starts). (controller, true poses, odometries, commands)."""
    from topomem.sim.sensors import blind_image

    robot = Robot(ring.world, start, seed=4)
    ctl = Controller(copy.deepcopy(ring.memory), "lab", ring.featurizer, memory_laser=False, **kw)
    ctl.start()
    ctl.localizer_poses = []  # the memory's own estimates, frame by frame
    frame, truth, odos, cmds, said = robot.frame(), [], [], [], []
    for _ in range(steps):
        f = dataclasses.replace(frame, pose=np.full(3, np.nan), label=None,
                                image=blind_image(*frame.image.shape[:2]),
                                odometry=frame.odometry + np.array([offset[0], offset[1], 0.0]))
        v, w = ctl(f)
        said.append(ctl.estimate_.localized)
        ctl.localizer_poses.append(np.asarray(ctl.estimate_.pose, float))
        truth.append(robot.pose_.copy()), odos.append(f.odometry), cmds.append((v, w))
        if ctl.done:
            break
        frame = robot.step(v, w, 0.2)
    assert not any(said)  # blind and without scans: never localized
    return ctl, np.array(truth), np.array(odos), np.array(cmds)


def test_while_not_localized_it_steers_by_dead_reckoning(ring):
    """With dead_reckoning, while not localized, the pose the controller steers by is the odometry
    since the start composed onto the start; without (the default) it is the localizer's estimate."""
    from topomem.slam.geometry import compose, relative_pose

    ctl, truth, odos, _ = _blind_drive(ring, 40, dead_reckoning=True)
    steered = np.array([s.estimate for s in ctl.log_])
    dr = np.array([compose(steered[0], relative_pose(odos[0], o)) for o in odos])
    assert np.allclose(steered, dr, atol=1e-9)
    assert np.linalg.norm(steered[-1, :2] - truth[-1, :2]) < 0.05  # exact wheels: exact steering
    # the start's pose is the localizer's; steered by it only while localized
    assert np.allclose(steered[0], ctl.localizer_poses[0])
    off, _, _, _ = _blind_drive(ring, 40)
    assert np.allclose(np.array([s.estimate for s in off.log_]), np.array(off.localizer_poses))
    far = _blind_drive(ring, 40, offset=(0.0, 0.0), dead_reckoning=True)[0]
    assert not np.allclose(np.array([s.estimate for s in far.log_]), np.array(far.localizer_poses), atol=1e-6)


def test_a_robot_that_believes_itself_beside_the_way_does_not_swing_on_the_spot(ring):
    """Believing itself 1.2 m east of where it stands in the west corridor (inside the block),
    the way it wants lies to its left, through the corridor's west wall. A turn aside keeps to
    its side: the robot moves on along the corridor instead of turning left and right on the
    spot frame after frame."""
    ctl, truth, _, cmds = _blind_drive(ring, 150, offset=(1.2, 0.0), start=(0.8, 3.0, math.pi / 2))
    w = cmds[:, 1]
    full = np.abs(w) >= ctl.max_turn_rps - 1e-9
    swings = np.count_nonzero(full[1:] & full[:-1] & (np.sign(w[1:]) != np.sign(w[:-1])) & (cmds[1:, 0] < 0.05))
    assert swings <= 5
    assert np.ptp(truth[:, 1]) > 1.0  # it moved along the corridor
