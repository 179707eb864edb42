"""The planner (topomem.nav) on its own: fed a map whose links were driven one way, the other way,
both ways, or never, through `place_graph`, `plan` and `playback`."""

import math

import numpy as np
import pytest

from topomem import Memory
from topomem.nav import place_graph, plan, playback
from test_nav import features as look, route


def headings(pts):
    d = np.gradient(pts, axis=0)
    return np.arctan2(d[:, 1], d[:, 0])


def survey(mem, pts, t0):
    """Places made without driving between them: each frame starts a new run (no link)."""
    for i, (p, h) in enumerate(zip(pts, headings(pts))):
        mem.reset_context()
        mem.observe(look(p), p, heading=float(h), time=t0 + 0.2 * i)


def drive(mem, pts, t0):
    for i, (p, h) in enumerate(zip(pts, headings(pts))):
        mem.observe(look(p), p, heading=float(h), time=t0 + 0.2 * i)


@pytest.fixture(scope="module")
def maps():
    """L-shaped way (0,0) -> (3,0) -> (3,2), its places surveyed first, then driven in one direction
    only: `back` drove it from (3,2) to (0,0), `ahead` from (0,0) to (3,2), `both` there and back."""
    way = route([(0, 0), (3, 0), (3, 2)])
    out = {}
    for name, runs in (("back", [way[::-1]]), ("ahead", [way]), ("both", [way, way[::-1]])):
        mem = Memory(seed=0)
        survey(mem, way, 0.0)
        for r, pts in enumerate(runs):
            mem.reset_context()
            drive(mem, pts, 100.0 * (r + 1))
        out[name] = mem
    return out


def ends(mem):
    return mem.nearest_place(0.0, 0.0), mem.nearest_place(3.0, 2.0)


@pytest.mark.parametrize("name", ["back", "ahead", "both"])
def test_links_driven_either_way_make_driven_edges(maps, name):
    mem = maps[name]
    g = place_graph(mem)
    links = mem.links()
    assert len(links)
    for a, b in links.tolist():
        if a != b:
            assert g[a][b]["driven"], (a, b)


@pytest.mark.parametrize("name", ["back", "ahead", "both"])
def test_a_route_over_driven_links_plays_back_to_the_goal(maps, name):
    """From (0,0) to (3,2): every action is a drive (reversed where only the way back was driven),
    and playing the actions back from the start place, facing the way the robot faced there on its
    drives, ends at the goal place."""
    mem = maps[name]
    a, b = ends(mem)
    p = plan(mem, b, start=a, undriven_penalty=math.inf)  # (a corner's undriven shortcut left out)
    assert p.ok and p.path[0] == a and p.path[-1] == b
    assert all(act["driven"] for act in p.actions)
    assert all(act["reversed"] == (name == "back") for act in p.actions)
    start = (*mem.place_position(a), 0.0 if name != "back" else math.pi)
    end = playback(p.actions, start)[-1]
    assert math.dist(end[:2], mem.place_position(b)) < 0.35, (end, mem.place_position(b))
    # the way is 5 m long; a driven edge costs what was driven (once each way in "both")
    assert 4.5 < p.length_m < 5.6, p.length_m
    assert p.cost == pytest.approx(p.length_m)


def test_plans_either_way_over_one_way_links_have_the_same_length(maps):
    mem = maps["back"]
    a, b = ends(mem)
    there, back = plan(mem, b, start=a, undriven_penalty=math.inf), plan(mem, a, start=b, undriven_penalty=math.inf)
    assert there.ok and back.ok
    assert there.length_m == pytest.approx(back.length_m)
    assert [act["reversed"] for act in back.actions] == [False] * len(back.actions)


def test_undriven_edges_cost_the_straight_line_times_the_penalty():
    """Surveyed places only: no edge was driven."""
    mem = Memory(seed=0)
    survey(mem, route([(0, 0), (3, 0)]), 0.0)
    for pen in (1.0, 2.5):
        g = place_graph(mem, undriven_penalty=pen)
        assert g.number_of_edges() > 0
        for a, b, d in g.edges(data=True):
            assert not d["driven"]
            straight = float(np.linalg.norm(mem.place_position(a) - mem.place_position(b)))
            assert d["straight_m"] == pytest.approx(straight)
            assert d["length_m"] == pytest.approx(straight)
            assert d["cost"] == pytest.approx(pen * straight)
    assert place_graph(mem, undriven_penalty=math.inf).number_of_edges() == 0
