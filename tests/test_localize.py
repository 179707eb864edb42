"""The localizer and loop closure on hand-made worlds: aliasing, a kidnapped start, a loop closed
after drift, and that no estimate reads ground truth."""

import dataclasses
import math

import numpy as np
import pytest

from topomem import Memory, MemoryParams
from topomem.io.datasets.sources import Source
from topomem.model.frame import Frame
from topomem.slam.geometry import Rigid2D, align_rigid, relative_pose, wrap_angle
from topomem.eval.metrics import Featurizer, inference_pass, learn_pass, map_ate, relocalized_after
from conftest import drifting_odometry


def corridor_features(x, y, distinct=False):
    """Corridor views that depend only on x: two corridors at different y look the same, unless
    `distinct` (the far end of corridor B has a poster of its own)."""
    k = np.arange(1, 9)
    f = np.concatenate([np.sin(1.3 * x * k / 4), np.cos(1.3 * x * k / 4), np.zeros(8)])
    if distinct:
        f[16:] = 2.0 * np.cos(k * (x - 8.0))
    return f


def path(points, step=0.05):
    """Poses along straight segments through `points`, heading along the motion."""
    out = []
    for (x0, y0), (x1, y1) in zip(points[:-1], points[1:]):
        n = max(1, int(round(math.hypot(x1 - x0, y1 - y0) / step)))
        h = math.atan2(y1 - y0, x1 - x0)
        for i in range(n):
            out.append((x0 + (x1 - x0) * i / n, y0 + (y1 - y0) * i / n, h))
    return np.array(out)


def two_corridors():
    """Corridor A along y = 0 and corridor B along y = 6, both driven east, x from 0 to 10;
    only B's last two metres look different."""
    a = path([(0, 0), (10, 0)])
    b = path([(0, 6), (10, 6)])
    feats = [corridor_features(x, y, distinct=(y > 3 and x > 8)) for x, y, _ in np.vstack([a, b])]
    return np.vstack([a, b]), np.array(feats), len(a)


def learned(poses, feats, params=None):
    mem = Memory(params, seed=0)
    for i, (p, f) in enumerate(zip(poses, feats)):
        mem.observe(f, p[:2], heading=p[2], time=0.2 * i)
    return mem


def test_aliased_corridors_are_resolved_by_the_sequence():
    poses, feats, na = two_corridors()
    mem = learned(poses, feats)
    # a kidnapped robot drives corridor B from x = 1: the first metres look like A as much as B
    b = poses[na:]
    run = b[(b[:, 0] >= 1.0)]
    odo = Rigid2D(2.0, 40.0, -25.0).poses(run)  # a frame unrelated to the map
    mem.reset_context()
    mem.relocalize(None)
    ests = [mem.localize(corridor_features(x, y, distinct=x > 8), o[:2], o[2], odometry=True)
            for (x, y, _), o in zip(run, odo)]
    early = [e for e, p in zip(ests, run) if 2.0 < p[0] < 6.0]
    # while the views are ambiguous the belief keeps both corridors: never a confident wrong answer
    assert all(not e.localized or abs(e.pose[1] - 6.0) < 0.5 for e in early)
    assert min(e.confidence for e in early) < 0.8
    # once B's own end has been seen the belief is in B, localized, and right
    late = [(e, p) for e, p in zip(ests, run) if p[0] > 9.0]
    assert late
    for e, p in late:
        assert e.localized
        assert math.hypot(e.pose[0] - p[0], e.pose[1] - p[1]) < 0.3


def loop(n=160, radius=3.0, laps=1.0, phase=0.0):
    """Poses on a circle driven anticlockwise, and features that identify the place uniquely."""
    a = 2 * math.pi * (np.arange(int(n * laps)) / n + phase)
    poses = np.column_stack([radius * np.cos(a), radius * np.sin(a), wrap_angle(a + math.pi / 2)])
    return poses


def loop_features(p):
    k = np.arange(1, 7)
    return np.concatenate([np.sin(k * p[0] / 1.5), np.cos(k * p[1] / 1.5), np.sin(k * (p[0] + p[1]) / 2.0)])


def test_kidnapped_robot_relocalizes_and_says_so_while_lost():
    truth = loop(laps=2.0)
    mem = learned(truth, [loop_features(p) for p in truth])
    rng = np.random.default_rng(5)
    for trial in range(3):
        start = int(rng.integers(0, 160))
        run = loop(laps=0.5, phase=start / 160)
        tx, ty = rng.uniform(-30, 30, 2)
        odo = Rigid2D(rng.uniform(-3, 3), tx, ty).poses(run)
        mem.reset_context()
        mem.relocalize(None)
        err, loc = [], []
        for p, o in zip(run, odo):
            e = mem.localize(loop_features(p), o[:2], o[2], odometry=True)
            err.append(math.hypot(e.pose[0] - p[0], e.pose[1] - p[1]))
            loc.append(e.localized)
        assert not loc[0], "a robot that has seen one frame from nowhere is not localized"
        r = relocalized_after(np.array(err))
        assert r is not None and r <= 30, (trial, r)
        # reported localized means right
        assert all(e <= 0.5 for e, ok in zip(err, loc) if ok)


def map_after(truth, odo, params):
    mem = Memory(params, seed=0)
    winners = []
    for i, (p, o) in enumerate(zip(truth, odo)):
        e = mem.observe(loop_features(p), o[:2], heading=o[2], time=0.2 * i, odometry=True)
        winners.append(e.episodic_node)
    ep = mem.episodic
    # the ground-truth position of each place: the mean true position of the frames it won
    ids = np.array(winners)
    keep = [i for i in np.unique(ids) if i in ep.id_to_slot_]
    true = np.array([truth[ids == i, :2].mean(0) for i in keep])
    stored = ep.positions([ep.slot(i) for i in keep])
    r, t = align_rigid(stored, true)
    return mem, float(np.sqrt(np.mean(np.sum((stored @ r.T + t - true) ** 2, 1))))


def test_loop_closed_after_drift_corrects_the_places():
    truth = loop(n=200, radius=4.0, laps=1.6)
    odo = drifting_odometry(truth)
    assert np.hypot(*(odo[199, :2] - truth[199, :2])) > 1.0  # a lap drifts over a metre
    p = MemoryParams()
    closed, ate = map_after(truth, odo, p)
    open_, ate_open = map_after(truth, odo, dataclasses.replace(p, localizer=dataclasses.replace(p.localizer, loop_closure=False)))
    assert closed.loops.n_closures_ >= 1 and open_.loops.n_closures_ == 0
    assert ate < 0.5 * ate_open, (ate, ate_open)
    assert ate < 0.2
    # and the second lap reuses the first lap's places instead of making a new set
    first_lap, _ = map_after(truth[:200], odo[:200], p)
    assert closed.episodic.n_nodes <= 1.1 * first_lap.episodic.n_nodes


def frames_of(truth, odo, feats, labels=None):
    return [Frame(i, 0.2 * i, truth[i].copy(), odo[i].copy(), features=feats[i],
                  label=None if labels is None else labels[i]) for i in range(len(truth))]


def source_of(frames):
    return Source("hand-made", "sim", len(frames), lambda: iter([dataclasses.replace(f) for f in frames]))


def test_no_estimate_reads_ground_truth():
    truth = loop(n=160, laps=1.5)
    odo = drifting_odometry(truth, rad_per_m=0.02)
    feats = np.array([loop_features(p) for p in truth])
    rng = np.random.default_rng(0)
    noise = truth + rng.normal(0, 5.0, truth.shape)  # ground truth replaced by noise
    results = []
    for poses in (truth, noise):
        mem = Memory(seed=0)
        src = source_of(frames_of(poses, odo, feats))
        lp = learn_pass(mem, src, Featurizer(), use_odometry=True)
        _, rows = inference_pass(mem, src, lp, Featurizer(), use_odometry=True, start="unknown", seed=3)
        results.append((mem.episodic.positions(mem.episodic.live_slots()), np.array([[r["est_x"], r["est_y"], r["est_heading"]] for r in rows])))
    assert np.array_equal(results[0][0], results[1][0]), "the map changed with the ground truth"
    assert np.array_equal(results[0][1], results[1][1]), "the estimate changed with the ground truth"


def test_scoring_helpers():
    err = np.r_[np.ones(10), np.zeros(25)]
    assert relocalized_after(err) == 10
    err[20] = 1.0
    assert relocalized_after(err) is None  # 21..34 is only 14 frames
    assert relocalized_after(np.zeros(5)) is None
    # map ATE is blind to a rigid motion of the whole map, not to a distortion
    truth = loop(n=80)
    mem = learned(truth, [loop_features(p) for p in truth])
    ep = mem.episodic
    ids = [int(ep.ids_[s]) for s in ep.live_slots()]
    true = {i: ep.positions(ep.slot(i)) for i in ids}
    assert map_ate(mem, true) == pytest.approx(0.0, abs=1e-9)
    moved = Rigid2D(0.7, 3.0, -2.0).points(np.array(list(true.values())))
    assert map_ate(mem, {i: moved[k] for k, i in enumerate(ids)}) == pytest.approx(0.0, abs=1e-9)
    bent = {i: v * np.array([1.2, 1.0]) for i, v in true.items()}
    assert map_ate(mem, bent) > 0.1


def test_localizer_state_round_trips_through_the_map_file(tmp_path):
    truth = loop(laps=1.5)
    odo = drifting_odometry(truth)
    mem = Memory(seed=0)
    for i, (p, o) in enumerate(zip(truth[:150], odo[:150])):
        mem.observe(loop_features(p), o[:2], heading=o[2], time=0.2 * i, odometry=True)
    mem.save(tmp_path / "m.db")
    back = Memory.load(tmp_path / "m.db")
    assert np.array_equal(back.tracker.localizer_.particles_, mem.tracker.localizer_.particles_)
    assert np.array_equal(back.odometry.pose_, mem.odometry.pose_)
    assert back.loops.graph_.factors_ == mem.loops.graph_.factors_
    a = [mem.observe(loop_features(p), o[:2], heading=o[2], time=0.2 * (150 + i), odometry=True)
         for i, (p, o) in enumerate(zip(truth[150:], odo[150:]))]
    b = [back.observe(loop_features(p), o[:2], heading=o[2], time=0.2 * (150 + i), odometry=True)
         for i, (p, o) in enumerate(zip(truth[150:], odo[150:]))]
    assert [e.episodic_node for e in a] == [e.episodic_node for e in b]
    assert np.allclose([e.pose for e in a], [e.pose for e in b], atol=1e-6)


def test_odometry_input_needs_a_heading_and_relocalize_checks_its_pose():
    mem = Memory()
    with pytest.raises(ValueError, match="heading"):
        mem.observe(np.ones(4), (0.0, 0.0), odometry=True)
    with pytest.raises(ValueError, match="pose"):
        mem.relocalize((1.0, float("nan"), 0.0))


def test_loop_closure_figure_draws_both_maps(tmp_path):
    from topomem.eval.plots import figure_loop_closure

    truth = loop(n=120, radius=3.0, laps=1.3)
    odo = drifting_odometry(truth)
    p = MemoryParams()
    maps = []
    for name, closure in (("without", False), ("with", True)):
        q = dataclasses.replace(p, localizer=dataclasses.replace(p.localizer, loop_closure=closure))
        mem, _ = map_after(truth, odo, q)
        ids = [int(i) for i in mem.episodic.ids_[mem.episodic.live_slots()]]
        maps.append((name, mem, {i: mem.episodic.positions(mem.episodic.slot(i)) for i in ids}))
    out = figure_loop_closure(maps, None, tmp_path / "lc.png")
    assert out.is_file() and out.stat().st_size > 5000


def test_places_entered_facing_the_other_way_keep_the_graph_consistent():
    """Out along a corridor, back the other way through the same places, and out again: the pose
    graph's factors for the way back relate places whose variables face the other way. Were the
    robot's motion not turned into the places' frames, those factors would be pi off and the
    closure on the third pass would throw the places metres away."""
    out = path([(0, 0), (12, 0)])
    back = path([(12, 0), (0, 0)])
    truth = np.vstack([out, back, out, back, out])
    odo = drifting_odometry(truth, rad_per_m=0.004)

    def feats(p):
        k = np.arange(1, 9)
        facing = 1.0 if math.cos(p[2]) > 0 else -1.0  # the view ahead: east and west look different
        return np.concatenate([np.sin(k * p[0] / 2.0), np.cos(k * p[0] / 2.0), facing * np.cos(k * p[0] / 3.0)])

    mem = Memory(MemoryParams(), seed=0)
    winners = []
    for i, (p, o) in enumerate(zip(truth, odo)):
        winners.append(mem.observe(feats(p), o[:2], heading=o[2], time=0.2 * i, odometry=True).episodic_node)
    assert mem.loops.n_closures_ >= 1
    ep = mem.episodic
    ids = np.array(winners)
    keep = [i for i in np.unique(ids) if i in ep.id_to_slot_]
    true = np.array([truth[ids == i, :2].mean(0) for i in keep])
    stored = ep.positions([ep.slot(i) for i in keep])
    # every place stays near the corridor it was made in
    assert np.abs(stored[:, 1]).max() < 1.0, np.abs(stored[:, 1]).max()
    assert np.hypot(*(stored - true).T).max() < 1.0


# ---------------------------------------------------------------- the laser's hits as evidence

def walled(free, blocks=(), res=0.05, extent=(-2.0, 12.0, -2.0, 8.0)):
    """A world of rock with `free` rectangles (x0, x1, y0, y1) carved out and `blocks` put back."""
    from topomem.sim import World
    x0, x1, y0, y1 = extent
    w, h = int(round((x1 - x0) / res)), int(round((y1 - y0) / res))
    xs = x0 + (np.arange(w) + 0.5) * res
    ys = y0 + (h - 1 - np.arange(h) + 0.5) * res  # row 0 is the top
    X, Y = np.meshgrid(xs, ys)
    occ = np.ones((h, w), dtype=bool)
    for a, b, c, d in free:
        occ[(X >= a) & (X < b) & (Y >= c) & (Y < d)] = False
    for a, b, c, d in blocks:
        occ[(X >= a) & (X < b) & (Y >= c) & (Y < d)] = True
    return World(occ, res, (x0, y0))


def twin_corridors(deep=False):
    """Corridors A (y = 0) and B (y = 6) that the camera cannot tell apart anywhere; a 0.3 m pier
    every metre on A's south wall and on B's north wall. (Scan odometry needs walls that are not
    all parallel to the motion: in a bare corridor it slips along it.)"""
    piers = ([(x, x + 0.3, -1.0, -0.7) for x in np.arange(1.0, 10.0, 1.0)]
             + [(x, x + 0.3, 6.4 if deep else 6.7, 7.0) for x in np.arange(1.0, 10.0, 1.0)])
    return walled([(-1.0, 11.0, -1.0, 1.0), (-1.0, 11.0, 5.0, 7.0)], piers)


def scans_along(world, poses, seed=0):
    from topomem.sim import Laser
    las = Laser()
    return [las.scan(world, p, np.random.default_rng([seed, i])) for i, p in enumerate(poses)]


def learned_view(x, y):
    """What the map learned: A as the robot sees it now, B under another light (a little less like
    today's view than A is: the camera prefers the wrong corridor, as it can on a real run)."""
    f = corridor_features(x, y)
    if y > 3:
        f[16:] = 0.4 * np.cos(np.arange(8) + 2.0 * x)
    return f


def twin_map(deep=False):
    """Both corridors driven east and learned from the recorded pose, with their scans."""
    world = twin_corridors(deep)
    a, b = path([(0, 0), (10, 0)]), path([(0, 6), (10, 6)])
    poses = np.vstack([a, b])
    mem = Memory(seed=0)
    for i, (p, s) in enumerate(zip(poses, scans_along(world, poses))):
        mem.observe(learned_view(p[0], p[1]), p[:2], heading=p[2], time=0.2 * i, laser=s)
    return mem, world


def test_hit_grid_distances_and_state():
    from topomem.slam.scanfield import HitGrid
    g = HitGrid(0.05, 0.5)
    assert not g.ready
    angles = np.array([-0.5, 0.0, 0.5])
    g.add((1.0, 2.0, 0.0), np.array([2.0, 3.0, 10.0]), angles, 10.0)  # the third beam hit nothing
    assert len(g) == 2
    hit = np.array([1.0 + 3.0, 2.0])
    d = g.distance(np.array([hit, hit + (0.0, 0.3), hit + (0.0, 5.0)]))
    assert d[0] <= 0.05 and d[1] == pytest.approx(0.3, abs=0.06) and d[2] == 0.5
    # a pose that puts the returns on the hits fits; one turned away does not
    pts = np.array([[2.0 * math.cos(-0.5), 2.0 * math.sin(-0.5)], [3.0, 0.0]])
    ll, msd = g.fit(np.array([[1.0, 2.0, 0.0], [1.0, 2.0, 0.3]]), pts, 0.05, 0.0)
    assert msd[0] < 0.05**2 and msd[1] > 0.2**2 and ll[0] > ll[1]
    back = HitGrid(0.05, 0.5)
    back.set_state(g.get_state())
    assert np.array_equal(back.distance(np.array([hit])), g.distance(np.array([hit])))
    with pytest.raises(ValueError, match="integer"):
        back.set_state(np.zeros((3, 3)))
    # the cells first hit before a frame: a later scan adds its own, an earlier cell keeps its frame
    g.add((1.0, 2.0, 0.0), np.array([2.0, 3.0, 6.0]), angles, 10.0, frame=5)
    assert len(g) == 3 and len(g.cells(before=5)) == 2 and len(g.cells(before=6)) == 3
    far = np.array([[[1.0 + 6.0 * math.cos(0.5), 2.0 + 6.0 * math.sin(0.5)]]])
    assert g.distance(far[0])[0] <= 0.05
    assert g.fit(np.array([[1.0, 2.0, 0.0]]), np.array([[6.0 * math.cos(0.5), 6.0 * math.sin(0.5)]]), 0.05, 0.0,
                 before=5)[1][0] > 0.2**2


def kidnapped_in_b(mem, world, laser=True, seed=0):
    """A kidnapped robot drives corridor B east from x = 1 (odometry in an unrelated frame)."""
    b = path([(1.0, 6.0), (9.5, 6.0)])
    scans = scans_along(world, b, seed=7)
    odo = Rigid2D(2.0, 40.0, -25.0).poses(b)
    mem.reset_context()
    mem.relocalize(None)
    ests = [mem.localize(corridor_features(p[0], p[1]), o[:2], o[2], odometry=True, laser=s if laser else None)
            for p, o, s in zip(b, odo, scans)]
    err = np.array([math.hypot(e.pose[0] - p[0], e.pose[1] - p[1]) for e, p in zip(ests, b)])
    return ests, err


def test_the_laser_tells_corridors_apart_that_the_camera_cannot():
    mem, world = twin_map()
    assert len(mem.field_) > 0  # the map kept what the laser hit
    ests, err = kidnapped_in_b(mem, world, laser=True)
    r = relocalized_after(err)
    assert r is not None and r <= 30, r
    assert np.median(err[r:]) < 0.1
    assert all(e <= 0.5 for e, est in zip(err, ests) if est.localized), "reported localized means right"
    # the camera alone prefers corridor A all along: the belief settles there, 6 m off
    ests, err = kidnapped_in_b(mem, world, laser=False)
    assert np.median(err) > 5.0


def carried_off_course(mem, world):
    """The course of a robot tracked in corridor A from a known start, then carried to B at the
    same x while the odometry (continuous) says it drove on: (true poses, odometry, scans, frames
    in A), the memory's belief reset to the start."""
    a = path([(0.5, 0.0), (4.0, 0.0)])
    b = path([(4.0, 6.0), (9.5, 6.0)])
    truth = np.vstack([a, b])
    odo = np.vstack([a, b - (0.0, 6.0, 0.0)])
    scans = scans_along(world, truth, seed=3)
    mem.reset_context()
    mem.relocalize(truth[0])
    return truth, odo, scans, len(a)


def carried_off(mem, world):
    """`carried_off_course` driven through: the camera sees no change. Returns the estimates, the
    true poses and the number of frames in A."""
    truth, odo, scans, in_a = carried_off_course(mem, world)
    ests = [mem.localize(corridor_features(p[0], p[1]), o[:2], o[2], odometry=True, laser=s)
            for p, o, s in zip(truth, odo, scans)]
    return ests, truth, in_a


def test_a_robot_carried_off_is_lost_and_found_again_by_the_laser():
    # corridor B's piers twice as deep: walls that clearly differ (the belief is lost again only
    # when the scan misses the map by field_lost_m; a change as small as a door must not do it,
    # test_nav_closed_loop.py::test_blocked_corridor_mid_task_replans_and_arrives)
    mem, world = twin_map(deep=True)
    ests, truth, na = carried_off(mem, world)
    err = np.array([math.hypot(e.pose[0] - p[0], e.pose[1] - p[1]) for e, p in zip(ests, truth)])
    assert np.all(err[:na] < 0.2) and all(e.localized for e in ests[5:na])
    after = relocalized_after(err[na:])
    assert after is not None and after <= 40, after
    assert np.median(err[na + after:]) < 0.1
    # it stops saying it is localized within a few frames of being carried off
    wrong = [k for k, (e, est) in enumerate(zip(err[na:], ests[na:])) if est.localized and e > 0.5]
    assert len(wrong) <= 5 and all(k < 8 for k in wrong), wrong


def test_a_still_robot_adds_no_evidence_with_the_motion_gate():
    """A robot standing in corridor B where A's place looks a little better: frame after frame the
    same view would pile onto A; with update_min_m / update_min_rad it counts once."""
    poses, feats, na = two_corridors()
    base = MemoryParams()
    gated = dataclasses.replace(base, localizer=dataclasses.replace(base.localizer, update_min_m=0.02,
                                                                     update_min_rad=0.02))
    out = {}
    for name, params in (("every frame", base), ("gated", gated)):
        mem = learned(poses, feats, params)
        rng = np.random.default_rng(1)
        mem.reset_context()
        mem.relocalize(None)
        f = corridor_features(3.0, 0.0)  # what A's place at x = 3 saw: B's own place looks a bit less like it
        o = np.array([20.0, -5.0, 1.0])
        ests = []
        for i in range(40):
            jitter = rng.normal(0.0, 0.001, 3)  # a still robot's odometry barely moves
            ests.append(mem.localize(f + rng.normal(0, 0.01, f.size), (o + jitter)[:2], float(o[2] + jitter[2]),
                                     odometry=True))
        out[name] = ests
    # every frame's evidence applied: the belief piles onto one corridor ...
    assert max(e.confidence for e in out["every frame"]) > 0.6
    # ... the gated belief stays as unsure as one view makes it, and never says it is localized
    assert max(e.confidence for e in out["gated"]) < 0.6
    assert not any(e.localized for e in out["gated"])


def test_no_estimate_reads_ground_truth_with_a_laser():
    """As above, with scans: the map's hits and the laser's weight on the belief come from the
    scans (taken where the robot truly was, as a sensor's are), never from the frames' poses."""
    world = twin_corridors()
    truth = np.vstack([path([(0, 0), (10, 0)]), path([(0, 6), (10, 6)])])
    odo = drifting_odometry(truth, rad_per_m=0.02)
    feats = np.array([learned_view(p[0], p[1]) for p in truth])
    scans = scans_along(world, truth)
    noise = truth + np.random.default_rng(0).normal(0, 5.0, truth.shape)
    results = []
    for poses in (truth, noise):
        frames = [dataclasses.replace(f, laser=s) for f, s in zip(frames_of(poses, odo, feats), scans)]
        mem = Memory(seed=0)
        src = source_of(frames)
        lp = learn_pass(mem, src, Featurizer(), use_odometry=True)
        assert len(mem.field_) > 0
        _, rows = inference_pass(mem, src, lp, Featurizer(), use_odometry=True, start="unknown", seed=3)
        results.append((mem.episodic.positions(mem.episodic.live_slots()), mem.field_.get_state(),
                        np.array([[r["est_x"], r["est_y"], r["est_heading"]] for r in rows])))
    for a, b, what in zip(results[0], results[1], ("the map", "the laser hits", "the estimate")):
        assert np.array_equal(a, b), f"{what} changed with the ground truth"


def test_laser_hits_round_trip_through_the_map_file(tmp_path):
    mem, world = twin_map()
    mem.save(tmp_path / "m.db")
    back = Memory.load(tmp_path / "m.db")
    assert np.array_equal(back.field_.get_state(), mem.field_.get_state())
    a, err_a = kidnapped_in_b(mem, world)
    b, err_b = kidnapped_in_b(back, world)
    assert np.array_equal(err_a, err_b)
    # a map learned without a laser writes no hits and reads back without any
    plain = learned(*two_corridors()[:2])
    plain.save(tmp_path / "p.db")
    assert not Memory.load(tmp_path / "p.db").field_.ready


def facing_west(x):
    """The corridor's views facing the other way: nothing like those facing east."""
    k = np.arange(1, 9)
    return np.concatenate([np.zeros(8), np.cos(0.9 * x * k / 4 + k), np.sin(0.7 * x * k / 4)])


def test_mapping_corrects_drift_by_old_hits_on_a_corridor_driven_back():
    """Driven east and back west on wheel odometry that turns too much: the way back sees none of
    the views of the way out (the camera faces the other way), but the same walls. Matching the
    scan against the hits of long ago keeps the pose, and the places learned there, near the truth."""
    piers = ([(x, x + 0.25, -1.0, -0.75) for x in (0.7, 1.9, 2.6, 4.1, 5.5, 6.2, 7.8, 9.0)]
             + [(x, x + 0.25, 0.75, 1.0) for x in (1.2, 3.0, 3.7, 4.8, 6.9, 8.3, 9.6)])
    world = walled([(-1.0, 11.0, -1.0, 1.0)], piers)
    truth = np.vstack([path([(0, 0), (10, 0)]), path([(10, 0.05), (0, 0.05)])])
    odo = drifting_odometry(truth, rad_per_m=0.02)
    scans = scans_along(world, truth)
    back = truth[:, 2] > 1.0
    feats = [facing_west(p[0]) if b else corridor_features(p[0], 0.0) for p, b in zip(truth, back)]
    err = {}
    for match in (False, True):
        p = MemoryParams()
        p = dataclasses.replace(p, localizer=dataclasses.replace(p.localizer, scan_odometry=False, map_match=match))
        mem = Memory(p, seed=0)
        est = np.array([mem.observe(f, o[:2], heading=o[2], time=0.2 * i, odometry=True, laser=s).pose
                        for i, (f, o, s) in enumerate(zip(feats, odo, scans))])
        assert mem.loops.n_closures_ == 0  # no view was recognized: only the walls can correct it
        # the way back once the hits there are old enough (map_match_age frames)
        late = back & (truth[:, 0] < 6.0)
        err[match] = np.hypot(*(est[late, :2] - truth[late, :2]).T)
        if match:
            assert mem.odometry.n_hit_matches_ > 0
    assert np.median(err[False]) > 0.5  # the wheels alone are far off
    assert np.median(err[True]) < 0.5 * np.median(err[False]), (np.median(err[True]), np.median(err[False]))
    assert np.max(err[True]) < 0.4 and np.max(err[True][-20:]) < 0.2  # the last metre as near as the way out was


def place_view(x, y, light=0):
    """A view that only this place has (smooth over a few centimetres, unlike anything 0.5 m
    away); another `light` makes another view of it, unlike the first."""
    rng = np.random.default_rng([7, light])
    a, b = rng.normal(0.0, 1.5, (24, 2)), rng.uniform(0.0, 2 * math.pi, 24)
    return np.cos(a @ np.array([x, y]) + b)


def test_old_hits_match_only_the_walls_seen_facing_the_other_way():
    """A rectangle driven round and then along its bottom corridor again, the same way, under
    light that makes no view recognizable. The old hits there were all laid facing east, as the
    robot faces now: with the gate (`map_match_turn_rad`, a quarter turn by default) they are not
    matched (ground driven the same way is the scan odometry's revisits'); without it they are."""
    piers = ([(x, x + 0.25, -1.0, -0.75) for x in (0.7, 1.9, 2.6, 4.1, 5.5, 6.2, 7.8, 9.0)]
             + [(x, x + 0.25, 0.75, 1.0) for x in (1.2, 3.0, 3.7, 4.8, 6.9, 8.3)])
    world = walled([(-1.0, 11.0, -1.0, 1.0), (9.0, 11.0, -1.0, 7.0), (-1.0, 11.0, 5.0, 7.0), (-1.0, 1.0, -1.0, 7.0)],
                   piers)
    lap = path([(0, 0), (10, 0), (10, 6), (0, 6)])
    again = path([(0, 6), (0, 0), (10, 0)])  # under other light from the west corridor on
    truth = np.vstack([lap, again])
    odo = drifting_odometry(truth, rad_per_m=0.005)
    scans = scans_along(world, truth)
    feats = [place_view(p[0], p[1], light=int(i >= len(lap))) for i, p in enumerate(truth)]
    second = np.zeros(len(truth), dtype=bool)
    second[len(lap):] = True
    # (from x = 7.8 on the scan sees the east corridor, whose walls were hit driving north: a
    # quarter turn away, which the gate admits)
    inside = second & (truth[:, 1] < 0.5) & (truth[:, 0] > 2.0) & (truth[:, 0] < 7.0)
    matched = {}
    for turn in (0.0, None):
        p = MemoryParams()
        lp = dataclasses.replace(p.localizer, scan_odometry=False)
        if turn is not None:
            lp = dataclasses.replace(lp, map_match_turn_rad=turn)
        assert lp.map_match  # on by default
        mem = Memory(dataclasses.replace(p, localizer=lp), seed=0)
        count = np.zeros(len(truth), dtype=int)
        for i, (f, o, s) in enumerate(zip(feats, odo, scans)):
            mem.observe(f, o[:2], heading=o[2], time=0.2 * i, odometry=True, laser=s)
            count[i] = mem.odometry.n_hit_matches_
        assert mem.loops.n_closures_ == 0
        matched[turn] = int(np.diff(count, prepend=0)[inside].sum())
    assert matched[0.0] > 50, matched  # ungated: the same-way pass matches its own old walls
    assert matched[None] == 0, matched  # gated: it leaves them alone


def test_hit_sectors_round_trip_and_old_maps_count_every_heading():
    from topomem.slam.scanfield import HitGrid

    g = HitGrid()
    ang = np.linspace(-math.pi / 2, math.pi / 2, 181)
    g.add((0.0, 0.0, 0.0), np.full(181, 2.0), ang, 10.0, 0)  # facing east at frame 0
    g.add((0.0, 0.0, math.pi), np.full(181, 2.0), ang, 10.0, 5)  # facing west at frame 5
    east, west = g.sector(0.0), g.sector(math.pi)
    assert g.facing_away(0.0, math.pi / 2) == (2, 3, 4, 5, 6) and west in g.facing_away(0.0, math.pi / 2)
    assert east not in g.facing_away(0.1, math.pi / 2) and len(g.facing_away(0.0, 0.0)) == 8
    # the half circle east of the robot was hit facing east only, the west one facing west only
    e = g.cells(None, (east,))
    w = g.cells(None, (west,))
    assert e.shape[0] > 50 and w.shape[0] > 50 and np.all(e[:, 0] >= -1) and np.all(w[:, 0] <= 0)
    assert np.mean(e[:, 0]) > 10 and np.mean(w[:, 0]) < -10
    assert g.cells(5, (west,)).shape[0] == 0 and g.cells(6, (west,)).shape[0] == w.shape[0]
    assert g.cells(None, tuple(range(8))).shape == g.cells().shape
    back = HitGrid()
    back.set_state(g.get_state(), g.get_sectors())
    assert np.array_equal(back.get_state(), g.get_state()) and np.array_equal(back.get_sectors(), g.get_sectors())
    old = HitGrid()
    old.set_state(g.get_state())  # a map written before the sectors: every heading at the first hit
    assert old.cells(None, (east,)).shape == g.cells().shape
    with pytest.raises(ValueError):
        old.set_state(g.get_state(), g.get_sectors()[:, :3])


def test_a_revisit_puts_the_map_pose_back_where_it_stood_to_the_scan_odometry():
    """Driven east, back west and east again (each pass under its own light: no view is
    recognized). Before the last pass a correction made elsewhere shifts the odometry by 0.3 m (as
    the old hits' matching does: `odo_fix_`). Where the last pass drives ground banked by the
    first, the scan odometry's revisit puts the map pose where it stood to the scan odometry then
    (`map_match_rebase`), on the places learned there; without it the shift stays."""
    piers = ([(x, x + 0.25, -1.0, -0.75) for x in (0.7, 1.9, 2.6, 4.1, 5.5, 6.2, 7.8, 9.0)]
             + [(x, x + 0.25, 0.75, 1.0) for x in (1.2, 3.0, 3.7, 4.8, 6.9, 8.3, 9.6)])
    world = walled([(-1.0, 11.0, -1.0, 1.0)], piers)
    legs = [path([(0, 0), (10, 0)]), path([(10, 0.05), (0, 0.05)]), path([(0, 0), (10, 0)])]
    truth = np.vstack(legs)
    odo = drifting_odometry(truth, rad_per_m=0.005)
    scans = scans_along(world, truth)
    light = np.repeat([0, 1, 2], [len(leg) for leg in legs])
    feats = [place_view(p[0], p[1], light=int(k)) for p, k in zip(truth, light)]
    last = light == 2
    err = {}
    for rebase in (False, True):
        p = MemoryParams()
        p = dataclasses.replace(p, localizer=dataclasses.replace(p.localizer, map_match=False, map_match_rebase=rebase))
        mem = Memory(p, seed=0)
        est = []
        for i, (f, o, s) in enumerate(zip(feats, odo, scans)):
            if i == int(np.argmax(last)):
                mem.odometry.fix_ = np.array([0.0, 0.3, 0.0])  # a correction made elsewhere
            est.append(mem.observe(f, o[:2], heading=o[2], time=0.2 * i, odometry=True, laser=s).pose)
        est = np.array(est)
        assert mem.loops.n_closures_ == 0 and mem.odometry.scan_.revisits_ > 0
        late = last & (truth[:, 0] > 3.0)
        err[rebase] = np.median(np.hypot(*(est[late, :2] - truth[late, :2]).T))
        if rebase:
            assert len(mem.odometry.bank_frames_) > 0
    assert err[False] > 0.25, err
    assert err[True] < 0.1, err


def test_the_track_holds_the_estimate_until_a_jump_has_held():
    """`LocalizerParams.track`: the estimate may not leave its odometry track for a pose far away
    until the belief has been localized there for track_frames frames. A robot carried from A to
    B (the odometry says it drove on in A): the answer stays on the track, not localized (past the
    first few frames, while the belief itself is still in A), and
    moves to B once the belief has held B long enough."""
    mem, world = twin_map(deep=True)
    p = mem.params
    lp = dataclasses.replace(p.localizer, track=True, track_frames=20, track_first_frames=10)
    mem.params = dataclasses.replace(p, localizer=lp)
    mem.tracker.localizer_.params = lp
    ests, truth, na = carried_off(mem, world)
    est = np.array([e.pose for e in ests])
    assert mem.tracker.localizer_.track_ is not None
    # carried off: the belief finds B, but until it has held there the answer is the track (A)
    # and never localized
    jumped = np.flatnonzero(np.abs(est[na:, 1] - 6.0) < 0.5)
    assert jumped.size and jumped[0] >= 20, jumped[:3]
    held = slice(na, na + int(jumped[0]))
    assert np.all(np.abs(est[held, 1]) < 0.5)  # on the odometry's track in A
    # (the first frames after the carry the belief itself is still in A: the walls tell it soon)
    said = [k for k, e in enumerate(ests[held]) if e.localized]
    assert len(said) <= 5 and all(k < 8 for k in said), said
    # then found in B for the rest of the run
    err = np.hypot(*(est[na + int(jumped[0]):, :2] - truth[na + int(jumped[0]):, :2]).T)
    assert np.median(err) < 0.15 and err[-10:].max() < 0.3


def with_localizer(mem, **over):
    """The memory's localizer parameters (the defaults: the track guard on) with `over` set."""
    lp = dataclasses.replace(mem.params.localizer, **over)
    mem.params = dataclasses.replace(mem.params, localizer=lp)
    mem.tracker.localizer_.params = lp
    return lp


def test_a_carried_off_robot_is_followed_soon_because_its_track_no_longer_fits():
    """The track guard's early release (the defaults): carried from A to B (the odometry says it
    drove on in A), the scans do not fit A's walls at the track (B's piers are deeper), so once the
    belief has been localized in B for track_contra_frames frames the answer follows it, long
    before track_frames; with the release off (no fit counts as contradicting) it waits
    track_frames."""
    found = {}
    for name, over in (("release", {}), ("no release", {"track_contra_m": 1.0})):
        mem, world = twin_map(deep=True)
        lp = with_localizer(mem, **over)
        ests, truth, na = carried_off(mem, world)
        est = np.array([e.pose for e in ests])
        assert mem.tracker.localizer_.track_ is not None
        in_b = np.flatnonzero(np.abs(est[na:, 1] - 6.0) < 0.5)
        assert in_b.size, name
        found[name] = int(in_b[0])
        # held on the track in A (never localized there past the first frames) until it follows
        assert np.all(np.abs(est[na:na + found[name], 1]) < 0.5), name
        said = [k for k, e in enumerate(ests[na:na + found[name]]) if e.localized]
        assert len(said) <= 5 and all(k < 8 for k in said), (name, said)
        # and in B, right, for the rest of the run
        err = np.hypot(*(est[na + found[name]:, :2] - truth[na + found[name]:, :2]).T)
        assert np.median(err) < 0.15 and err[-10:].max() < 0.3, name
    # the belief is localized in B from about the 9th frame: the release counts from there
    assert lp.track_contra_frames <= found["release"] <= lp.track_contra_frames + 15, found
    assert found["no release"] >= lp.track_frames, found


def same_corridors():
    """Corridors A (y = 0) and B (y = 6) that neither the camera nor the laser can tell apart:
    the same piers on both south walls."""
    piers = [(x, x + 0.3, y - 1.0, y - 0.7) for x in np.arange(1.0, 10.0, 1.0) for y in (0.0, 6.0)]
    return walled([(-1.0, 11.0, -1.0, 1.0), (-1.0, 11.0, 5.0, 7.0)], piers)


def test_a_wrong_lock_whose_track_still_fits_is_held_for_track_frames():
    """The track guard's long hold (the defaults): tracked in A, the belief is thrown onto B (as a
    wrong lock after an injection: every hypothesis moved 6 m), which fits the scans as well as A
    does. The track in A still fits them too, so nothing contradicts it: the answer stays on the
    track, right and not localized, until the belief has been localized in B for track_frames
    frames. Without the guard the answer goes to B at once."""
    world = same_corridors()
    a, b = path([(0, 0), (10, 0)]), path([(0, 6), (10, 6)])
    poses = np.vstack([a, b])
    run = path([(0.5, 0.0), (9.5, 0.0)])
    lock = 45  # after the first track is made (track_first_frames)
    out = {}
    for name in ("guard", "no guard"):
        mem = Memory(seed=0)
        for i, (p, s) in enumerate(zip(poses, scans_along(world, poses))):
            mem.observe(corridor_features(p[0], p[1]), p[:2], heading=p[2], time=0.2 * i, laser=s)
        lp = with_localizer(mem) if name == "guard" else with_localizer(mem, track=False)
        mem.reset_context()
        mem.relocalize(run[0])
        ests = []
        for k, (p, s) in enumerate(zip(run, scans_along(world, run, seed=3))):
            if k == lock:
                mem.tracker.localizer_.particles_[:, 1] += 6.0  # the wrong lock
            ests.append(mem.localize(corridor_features(p[0], p[1]), p[:2], p[2], odometry=True, laser=s))
        out[name] = ests
    est = np.array([e.pose for e in out["guard"]])
    assert all(e.localized for e in out["guard"][10:lock]) and lock > lp.track_first_frames + 10
    # the belief sits in B: the guard's answer stays in A, right, and says it is not localized
    held = slice(lock, lock + lp.track_frames - 1)  # (the lock's own frame is the jump's first)
    assert np.all(np.hypot(*(est[held, :2] - run[held, :2]).T) < 0.3)
    assert not any(e.localized for e in out["guard"][held])
    # once the jump has held track_frames localized frames, it is taken
    assert np.all(np.abs(est[lock + lp.track_frames - 1:, 1] - 6.0) < 0.5)
    # without the guard the answer is the belief's: B, a few frames after the lock
    free = np.array([e.pose for e in out["no guard"]])
    assert np.all(np.abs(free[lock + 5:lock + 60, 1] - 6.0) < 0.5)


def test_the_track_guard_state_round_trips_through_the_map_file(tmp_path):
    """Saved while a jump is held (carried off, the belief in B, the answer still the track in A),
    a map loaded back answers every later frame as the one that went on."""
    mem, world = twin_map(deep=True)
    truth, odo, scans, in_a = carried_off_course(mem, world)
    cut = in_a + 15
    for p, o, s in zip(truth[:cut], odo[:cut], scans[:cut]):
        mem.localize(corridor_features(p[0], p[1]), o[:2], o[2], odometry=True, laser=s)
    loc = mem.tracker.localizer_
    assert loc.track_ is not None and loc.jump_ is not None and loc.jump_frames_ > 0 and loc.jump_contra_ > 0
    mem.save(tmp_path / "m.db")
    back = Memory.load(tmp_path / "m.db")
    bl = back.tracker.localizer_
    assert np.array_equal(bl.track_, loc.track_) and np.array_equal(bl.jump_, loc.jump_)
    assert (bl.jump_frames_, bl.jump_contra_, bl.track_fit_) == (loc.jump_frames_, loc.jump_contra_, loc.track_fit_)
    for p, o, s in zip(truth[cut:], odo[cut:], scans[cut:]):
        e1 = mem.localize(corridor_features(p[0], p[1]), o[:2], o[2], odometry=True, laser=s)
        e2 = back.localize(corridor_features(p[0], p[1]), o[:2], o[2], odometry=True, laser=s)
        assert np.array_equal(e1.pose, e2.pose) and e1.localized == e2.localized


def test_the_track_release_settings_are_validated_and_a_damaged_track_state_refused():
    from topomem.slam.localize import Localizer
    from topomem.params import LocalizerParams
    for over, needle in (({"track_contra_frames": 0}, "track_contra_frames must be an integer >= 1"),
                         ({"track_contra_frames": 2.5}, "track_contra_frames must be an integer"),
                         ({"track_contra_m": 0.0}, "track_contra_m must be > 0"),
                         ({"track_contra_m": float("nan")}, "track_contra_m must be a finite number")):
        with pytest.raises(ValueError, match=needle):
            LocalizerParams(**over).validate()
    loc = Localizer(LocalizerParams(), seed=0)
    arrays, meta = loc.get_state()
    assert meta["track"] == {"pose": None, "fit": None, "jump": None, "jump_frames": 0, "jump_contra": 0}
    for bad in ({"pose": [1.0, 2.0]}, {"jump": [0.0, float("inf"), 0.0]}, {"jump_frames": 2, "jump_contra": 3},
                {"fit": float("nan")}, {"fit": -0.1}, {"jump_frames": 2.5}, {"jump_contra": True}):
        m = {**meta, "track": {**meta["track"], **bad}}
        with pytest.raises(ValueError, match="localizer track"):
            Localizer(LocalizerParams(), seed=0).set_state(arrays, m)
    old = {k: v for k, v in meta.items() if k != "track"}  # a map saved before the guard's state was
    again = Localizer(LocalizerParams(), seed=0)
    again.set_state(arrays, old)
    assert again.track_ is None and again.jump_frames_ == 0


def test_a_rival_cluster_keeps_an_aliased_belief_from_counting_as_localized():
    """The two-corridor world at seed 0: without the rival guard (rival_share 1) drift alone tips
    the split belief past `confident` in the wrong corridor; with it the belief says so only once
    B's own end has decided it. And the share is validated."""
    from topomem.params import LocalizerParams
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="rival_share"):
            LocalizerParams(rival_share=bad).validate()
    poses, feats, na = two_corridors()
    b = poses[na:]
    run = b[(b[:, 0] >= 1.0)]
    odo = Rigid2D(2.0, 40.0, -25.0).poses(run)
    wrong = {}
    for share in (1.0, LocalizerParams().rival_share):
        p = MemoryParams()
        # (the camera-only tests off: they alone would keep this belief from counting as localized)
        mem = learned(poses, feats, dataclasses.replace(p, localizer=dataclasses.replace(p.localizer, rival_share=share,
                                                                                          camera_checks=False)))
        mem.reset_context()
        mem.relocalize(None)
        ests = [mem.localize(corridor_features(x, y, distinct=x > 8), o[:2], o[2], odometry=True)
                for (x, y, _), o in zip(run, odo)]
        wrong[share] = sum(e.localized and abs(e.pose[1] - 6.0) >= 0.5 for e, q in zip(ests, run) if q[0] < 6.0)
    assert wrong[1.0] > 10
    assert wrong[LocalizerParams().rival_share] == 0
