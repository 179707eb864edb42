"""Loop closure and the pose graph on their own: topomem.slam.posegraph.PlaceGraph fed places and
driven links whose noise grows with the distance driven, a place forgotten from a chain; and the
memory closing a loop driven with drifting odometry. Public methods only."""

import dataclasses
import math

import numpy as np
import pytest

from topomem import Memory, MemoryParams
from topomem.slam.geometry import relative_pose, wrap_angle
from topomem.params import LocalizerParams
from topomem.slam.posegraph import PlaceGraph
from conftest import drifting_odometry as drifting, look


def solved(g):
    """place id -> (x, y, heading) of the graph's last solution read."""
    return {int(r[0]): r[1:] for r in g.get_state()["solved"]}


def test_a_long_link_gives_way_to_a_chain_of_short_ones():
    """C is reached two ways: a chain of two 1 m links says x = 2, one link driven 8 m (round a
    detour) says x = 2.5. The solution weighs each by its noise, which grows with the distance
    driven: C lies where the inverse-variance mean of the two says."""
    lp = LocalizerParams()
    g = PlaceGraph(lp)
    g.add_place(0, (0.0, 0.0, 0.0))
    g.add_place(1, (1.0, 0.0, 0.0))
    g.add_place(2, (2.0, 0.0, 0.0))
    g.add_link(0, 1, (1.0, 0.0, 0.0), 1.0)
    g.add_link(1, 2, (1.0, 0.0, 0.0), 1.0)
    g.update(solve=False)
    g.add_link(0, 2, (2.5, 0.0, 0.0), 8.0)
    moved = g.update(solve=True)
    assert 2 in moved
    sd = lambda d: lp.link_sigma_m + lp.link_sigma_per_m * d  # noqa: E731
    v_chain, v_long = 2 * sd(1.0) ** 2, sd(8.0) ** 2
    want = (2.0 / v_chain + 2.5 / v_long) / (1 / v_chain + 1 / v_long)
    assert solved(g)[2][0] == pytest.approx(want, abs=0.02)
    assert solved(g)[0][:2] == pytest.approx([0.0, 0.0], abs=1e-3)  # the first place is held


def test_the_residual_is_measured_from_place_a_in_its_own_frame():
    # a faces north: a drive 1 m ahead ends 1 m north of it
    assert PlaceGraph.residual((1.0, 0.0, math.pi / 2), (1.0, 1.0), (1.0, 0.0, 0.0)) == pytest.approx(0.0, abs=1e-12)
    assert PlaceGraph.residual((0.0, 0.0, math.pi), (-2.0, 0.0), (2.0, 0.5, 0.3)) == pytest.approx(0.5)


def test_forgetting_a_place_of_a_chain_keeps_the_places_on_either_side_where_they_were():
    g = PlaceGraph(LocalizerParams())
    for i in range(5):
        g.add_place(i, (float(i), 0.0, 0.0))
    for i in range(4):
        g.add_link(i, i + 1, (1.0, 0.0, 0.0), 1.0)
    g.update(solve=True)
    before = solved(g)
    g.forget([2])
    assert 2 not in g
    for i in (0, 1, 3, 4):
        assert i in g
        assert solved(g)[i] == pytest.approx(before[i], abs=1e-9)
    # the part cut off is still anchored: a new link onwards solves, and nothing jumps
    g.add_place(5, (5.0, 0.0, 0.0))
    g.add_link(4, 5, (1.0, 0.0, 0.0), 1.0)
    g.update(solve=True)
    after = solved(g)
    for i in (0, 1, 3, 4):
        assert after[i] == pytest.approx(before[i], abs=1e-3)
    assert after[5][0] == pytest.approx(5.0, abs=1e-3)


# ------------------------------------------------------------ the memory closing a loop

def circle(n, radius, laps):
    a = 2 * math.pi * (np.arange(int(n * laps)) / n)
    return np.column_stack([radius * np.cos(a), radius * np.sin(a), wrap_angle(a + math.pi / 2)])


def place_error(truth, odo, closure):
    """RMS distance of the places from the true mean position of the frames each won (the map
    and the truth share the first pose)."""
    p = MemoryParams()
    mem = Memory(dataclasses.replace(p, localizer=dataclasses.replace(p.localizer, loop_closure=closure)), seed=0)
    won = [mem.observe(look(t), o[:2], heading=float(o[2]), time=0.2 * i, odometry=True).episodic_node
           for i, (t, o) in enumerate(zip(truth, odo))]
    won = np.array(won)
    ids = mem.place_ids()
    true = np.array([truth[won == i, :2].mean(0) for i in ids])
    return float(np.sqrt(np.mean(np.sum((mem.place_positions(ids) - true) ** 2, 1)))), mem


def test_a_loop_driven_with_drifting_odometry_closes_and_pulls_the_places_back():
    truth = circle(200, 4.0, 1.6)
    odo = drifting(truth)
    assert math.dist(odo[199, :2], truth[199, :2]) > 1.0
    err_closed, mem = place_error(truth, odo, True)
    err_open, _ = place_error(truth, odo, False)
    assert err_open > 0.5
    assert err_closed < 0.4 * err_open and err_closed < 0.25, (err_closed, err_open)
