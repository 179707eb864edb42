"""Planning on the memory: the graph read API, the planner, action playback, `topomem navigate`."""

import dataclasses
import json
import math

import networkx as nx
import numpy as np
import pytest
from typer.testing import CliRunner

from topomem import Memory, MemoryParams
from topomem.cli import app
from topomem.nav import parse_goal, place_graph, plan, playback

runner = CliRunner()


def route(corners, step=0.1):
    """Points every `step` metres along the polyline through `corners`."""
    pts = []
    for a, b in zip(corners[:-1], corners[1:]):
        a, b = np.asarray(a, float), np.asarray(b, float)
        n = max(1, int(round(np.linalg.norm(b - a) / step)))
        pts += [a + (b - a) * k / n for k in range(n)]
    return np.array(pts + [np.asarray(corners[-1], float)])


def features(p):
    """Features a smooth function of position, so that each stretch looks like itself."""
    k = np.arange(1, 9)
    return np.concatenate([np.sin(0.7 * p[0] * k), np.cos(0.7 * p[1] * k), np.sin(0.5 * (p[0] + p[1]) * k + 0.5)])


def heading_at(pts, i):
    d = pts[min(i + 1, len(pts) - 1)] - pts[max(i - 1, 0)]
    return math.atan2(d[1], d[0])


def drive(mem, pts, label=lambda p: None, t0=0.0):
    """Observe one frame per point, heading along the route, 0.2 s apart (0.5 m/s)."""
    return [mem.observe(features(p), p, heading=heading_at(pts, i), label=label(p), time=t0 + 0.2 * i)
            for i, p in enumerate(pts)]


def office_label(p):
    return "office" if p[0] > 3.5 and p[1] > 2.0 else "corridor"


@pytest.fixture(scope="module")
def loop_map():
    """A 4 m x 3 m rectangle driven once anticlockwise from the origin: (0,0) -> (4,0) -> (4,3)
    -> (0,3) -> (0,0); the corner at (4,3) is the office, the rest corridor."""
    mem = Memory(seed=0)
    drive(mem, route([(0, 0), (4, 0), (4, 3), (0, 3), (0, 0)]), label=office_label)
    return mem


def short_edge_life():
    p = MemoryParams()
    return dataclasses.replace(p, episodic=dataclasses.replace(p.episodic, a_max=5))


@pytest.fixture(scope="module")
def two_corridors():
    """Two corridors 20 m apart, driven in two runs. With a short edge life the GWR edge that
    joined the second run's first place to the first corridor ages out: two separate parts.
    The places it joins win again only in replay (the second run's first places lie between the
    corridors), so the drawn sequences go through the EPMN here (replay_random_layers "both"):
    fed to the SMN alone, those edges never age and the corridors stay joined. The second
    corridor is driven twice there and back, so that enough drawn replay reaches them (once gave
    two parts for four of six memory seeds, twice for all six)."""
    mem = Memory(dataclasses.replace(short_edge_life(), replay_random_layers="both"), seed=0)
    drive(mem, route([(0, 0), (4, 0)]), label=lambda p: "lab")
    mem.reset_context()
    drive(mem, route([(0, 20), (4, 20), (0, 20), (4, 20), (0, 20)]), label=lambda p: "kitchen", t0=100.0)
    return mem


# ------------------------------------------------------------ the read API
def test_read_api_agrees_with_the_layers(loop_map):
    mem, ep = loop_map, loop_map.episodic
    ids = mem.place_ids()
    assert ids.dtype == np.int64 and np.all(np.diff(ids) > 0) and ids.size == ep.n_nodes
    xy = mem.place_positions()
    assert xy.shape == (ids.size, 2)
    for i in (ids[0], ids[ids.size // 2], ids[-1]):
        assert mem.place_position(int(i)) == pytest.approx(ep.positions(ep.slot(int(i))))
        assert mem.place_position(int(i)) == pytest.approx(xy[np.searchsorted(ids, i)])
    assert mem.place_positions([ids[3], ids[1]]) == pytest.approx(xy[[3, 1]])
    # neighbours: GWR edges and driven links, both ways, never the place itself
    edges = {tuple(e) for e in mem.edges().tolist()}
    links = {tuple(e) for e in mem.links().tolist()}
    assert edges and links and all(a < b for a, b in edges)
    for i in ids.tolist():
        expect = {b for a, b in edges if a == i} | {a for a, b in edges if b == i}
        expect |= {b for a, b in links if a == i} | {a for a, b in links if b == i}
        expect.discard(i)
        assert mem.neighbours(i) == sorted(expect)
    a, b = next(iter(sorted(links)))
    act = mem.link(a, b)
    assert act["count"] >= 1 and act["distance_m"] > 0 and set(act) >= {"dx_m", "dy_m", "turn_rad", "duration_s"}
    if (b, a) not in links:
        assert mem.link(b, a) is None  # the way back was never driven
    with pytest.raises(KeyError, match="no place with id"):
        mem.place_position(10**6)
    with pytest.raises(ValueError, match="integer"):
        mem.neighbours("3")


def test_labels_nearest_place_and_last_place(loop_map):
    mem = loop_map
    office = mem.places_of("office")
    own = mem.places_of("office", by="place")
    assert office.size and own.size
    # every office place lies in the office corner; region and own label agree on this clean map
    assert np.all(mem.place_positions(office)[:, 0] > 3.0) and np.all(mem.place_positions(office)[:, 1] > 1.5)
    # one region per label here: the two readings agree but for a place or two at the doorway,
    # where a place's own frames and its nearest region may fall either side of the door line
    assert len(set(own.tolist()) ^ set(office.tolist())) <= 2
    assert all(mem.place_label(int(i)) == "office" for i in own)
    assert all(mem.region_label(int(i)) == "office" for i in office)
    assert mem.places_of("kitchen").size == 0
    with pytest.raises(ValueError, match="by must be"):
        mem.places_of("office", by="room")
    n = mem.nearest_place(4.02, 2.98)
    d = np.linalg.norm(mem.place_positions() - [4.02, 2.98], axis=1)
    assert mem.place_position(n) == pytest.approx(mem.place_positions()[np.argmin(d)])
    with pytest.raises(ValueError, match="finite"):
        mem.nearest_place(float("nan"), 0.0)
    # the last frame was at the origin: the memory's current place is there
    assert np.linalg.norm(mem.place_position(mem.last_place())) < 0.3
    assert Memory().last_place() is None and Memory().place_ids().size == 0


# ------------------------------------------------------------ the planner
def test_shortest_way_round_the_loop_both_directions(loop_map):
    mem = loop_map
    a, b = mem.nearest_place(0, 0), mem.nearest_place(4, 0)
    there = plan(mem, b, start=a)
    assert there.ok and there.path[0] == a and there.path[-1] == b
    # the 4 m side, not the 10 m way round: every place of the route lies on the y = 0 side
    assert np.all(np.abs(mem.place_positions(there.path)[:, 1]) < 0.3)
    assert 3.5 < there.length_m < 4.5
    assert all(s["driven"] and not s["reversed"] for s in there.actions)
    assert len(there.actions) == len(there.path) - 1
    assert [s["from"] for s in there.actions] == there.path[:-1] and [s["to"] for s in there.actions] == there.path[1:]
    # back: driven only the other way, so the short side is taken on reversed links
    back = plan(mem, a, start=b)
    assert back.ok and back.path == there.path[::-1]
    assert back.length_m == pytest.approx(there.length_m)
    assert all(s["driven"] and s["reversed"] for s in back.actions)
    # a reversed action is the inverse motion: ahead becomes behind
    assert all(s["dx_m"] < 0 for s in back.actions)


def test_avoided_edges_send_the_route_the_long_way(loop_map):
    """A way found blocked (`avoid`): leaving one edge of the short side out sends the route
    round the other three sides, and never through that edge."""
    mem = loop_map
    a, b = mem.nearest_place(0, 0), mem.nearest_place(4, 0)
    short = plan(mem, b, start=a)
    cut = (short.path[len(short.path) // 2], short.path[len(short.path) // 2 + 1])
    g = place_graph(mem, avoid=[cut[::-1]])  # either order
    assert not g.has_edge(*cut) and g.number_of_edges() == place_graph(mem).number_of_edges() - 1
    # every edge of the short side is left out: the long way round (about 10 m)
    side = list(zip(short.path[:-1], short.path[1:]))
    near = [(x, y) for x, y in place_graph(mem).edges() if np.abs(mem.place_positions([x, y])[:, 1]).max() < 0.3
            and 0.3 < mem.place_position(x)[0] < 3.7]
    long = plan(mem, b, start=a, avoid=side + near)
    assert long.ok and 9.0 < long.length_m < 11.5
    assert np.any(mem.place_positions(long.path)[:, 1] > 2.5)  # by the far side
    assert not ({tuple(sorted(e)) for e in zip(long.path[:-1], long.path[1:])} & {tuple(sorted(e)) for e in side + near})


def test_label_goal_takes_the_nearest_place_of_the_label(loop_map):
    mem = loop_map
    p = plan(mem, "office", start=(0.0, 0.0))
    assert p.ok and p.reached_label == "office" and p.goal == {"kind": "label", "label": "office"}
    assert p.goal_place in set(mem.places_of("office").tolist())
    # the office begins at y = 2 on the x = 4 side: 4 m + 2 m, not 4 + 3 + 4 + 1 the other way
    assert 5.5 < p.length_m < 6.6
    lengths = [plan(mem, int(g), start=(0.0, 0.0)).length_m for g in mem.places_of("office")]
    assert p.length_m == pytest.approx(min(lengths))


def test_position_goal_and_text_goals(loop_map, tmp_path):
    mem = loop_map
    p = plan(mem, (2.0, 3.1), start=mem.nearest_place(0, 0))
    assert p.ok and p.goal_place == mem.nearest_place(2.0, 3.1)
    assert p.goal["offset_m"] == pytest.approx(np.linalg.norm(mem.place_position(p.goal_place) - [2.0, 3.1]))
    assert plan(mem, "2.0,3.1", start=mem.nearest_place(0, 0)).path == p.path
    assert plan(mem, f"node:{p.goal_place}", start=mem.nearest_place(0, 0)).path == p.path
    assert parse_goal("label:1,2") == {"kind": "label", "label": "1,2"}
    assert parse_goal(" -1.5 , 2e0 ") == {"kind": "position", "position": [-1.5, 2.0]}
    # from an estimate: the place it names (on a copy: localizing moves the recurrent state)
    mem.save(tmp_path / "copy.db")
    copy = Memory.load(tmp_path / "copy.db")
    est = copy.localize(features(np.array([2.0, 0.0])), (2.0, 0.0), heading=0.0)
    assert np.linalg.norm(est.position - [2.0, 0.0]) < 0.2
    assert plan(copy, "office", start=est).path[0] == est.episodic_node
    # start at the goal: a route of one place and no actions
    same = plan(mem, p.goal_place, start=p.goal_place)
    assert same.ok and same.path == [p.goal_place] and same.actions == [] and same.length_m == 0.0


def test_unknown_label_and_missing_place_are_answers_not_exceptions(loop_map):
    p = plan(loop_map, "kitchen", start=(0.0, 0.0))
    assert not p.ok and p.path == [] and p.actions == []
    assert "unknown label 'kitchen'" in p.reason and "'office'" in p.reason and "'corridor'" in p.reason
    q = plan(loop_map, "node:99999", start=(0.0, 0.0))
    assert not q.ok and "no place with id 99999" in q.reason
    e = plan(Memory(), "office")
    assert not e.ok and "empty" in e.reason


@pytest.mark.parametrize("goal", ["", "node:", "node:-3", "node:1.5", "1,,2", "label:", None, True, -1,
                                  (1.0, float("nan")), (1, 2, 3), {"kind": "room"}])
def test_malformed_goals_raise(loop_map, goal):
    with pytest.raises(ValueError):
        plan(loop_map, goal, start=(0.0, 0.0))


def test_malformed_start_and_penalty_raise(loop_map):
    with pytest.raises(ValueError, match="start"):
        plan(loop_map, "office", start=(0.0,))
    with pytest.raises(ValueError, match="undriven_penalty"):
        plan(loop_map, "office", start=(0.0, 0.0), undriven_penalty=0.5)


def test_disconnected_goal(two_corridors):
    mem = two_corridors
    g = place_graph(mem)
    assert nx.number_connected_components(g) == 2
    p = plan(mem, "kitchen", start=(0.0, 0.0))
    assert not p.ok and p.path == [] and "not joined" in p.reason and "'kitchen'" in p.reason
    # within a part the planner still works, and a position in the other part is unreachable too
    assert plan(mem, (4.0, 0.0), start=(0.0, 0.0)).ok
    assert not plan(mem, (4.0, 20.0), start=(0.0, 0.0)).ok
    assert plan(mem, "kitchen", start=(4.0, 20.0)).ok


def test_undriven_edges_cost_more_or_are_left_out():
    # the two corridors joined by the GWR edge of the second run's first place (edges live long)
    mem = Memory(seed=0)
    drive(mem, route([(0, 0), (4, 0)]), label=lambda p: "lab")
    mem.reset_context()
    drive(mem, route([(0, 1), (4, 1)]), label=lambda p: "kitchen", t0=100.0)
    g = place_graph(mem)
    undriven = [(a, b, d) for a, b, d in g.edges(data=True) if not d["driven"]]
    assert undriven and all(d["cost"] == pytest.approx(1.5 * d["straight_m"]) for *_, d in undriven)
    assert all(d["cost"] == d["length_m"] for *_, d in g.edges(data=True) if d["driven"])
    # the goal by the places' own labels: the corridors lie 1 m apart, so the region of the first
    # corridor's far end may be the kitchen's, and a route to it needs no jump
    p = plan(mem, "kitchen", start=(0.0, 0.0), by="place")
    assert p.ok and any(not s["driven"] for s in p.actions)
    jump = next(s for s in p.actions if not s["driven"])
    assert jump["dx_m"] is None and jump["count"] == 0.0 and jump["distance_m"] > 0
    assert p.cost > p.length_m  # the undriven metres were weighed at 1.5
    strict = plan(mem, "kitchen", start=(0.0, 0.0), undriven_penalty=math.inf, by="place")
    assert not strict.ok and "along driven links" in strict.reason
    assert all(d["driven"] for *_, d in place_graph(mem, math.inf).edges(data=True))


def test_action_playback_reproduces_the_recorded_traversal():
    """Played back from the pose that entered the start place, the driven actions of a route
    along an L-shaped traversal (3 m east, a left turn, 3 m north) end at the pose that entered
    the goal place. Each link holds the motion from entering one place to entering the next, so
    on a route driven once the composition is exact: tolerance 1 mm in position, 1e-6 rad."""
    mem = Memory(seed=0)
    pts = route([(0, 0), (3, 0), (3, 3)])
    ests = drive(mem, pts)
    won = [e.episodic_node for e in ests]
    entered = {}
    for i, n in enumerate(won):
        if n not in entered:
            entered[n] = i
    start, goal = won[0], won[-1]
    p = plan(mem, goal, start=start)
    assert p.ok and all(s["driven"] and not s["reversed"] for s in p.actions)
    i0, i1 = entered[start], entered[goal]
    poses = playback(p.actions, (*pts[i0], heading_at(pts, i0)))
    assert poses.shape == (len(p.path), 3)
    assert np.linalg.norm(poses[-1, :2] - pts[i1]) < 1e-3
    assert abs(math.remainder(poses[-1, 2] - heading_at(pts, i1), 2 * math.pi)) < 1e-6
    # the displacement 3 m east + 2.9 m north is reproduced, and the places lie on the way
    assert poses[-1, :2] - poses[0, :2] == pytest.approx(pts[i1] - pts[i0], abs=1e-3)
    assert np.max(np.linalg.norm(poses[:, :2] - mem.place_positions(p.path), axis=1)) < 0.2
    # the expected length is the distance driven between those frames
    assert p.length_m == pytest.approx(0.1 * (i1 - i0), abs=1e-6)


def test_playback_of_an_undriven_step_goes_straight_along_its_bearing():
    act = {"driven": False, "bearing_rad": math.pi / 2, "distance_m": 2.0}
    assert playback([act], (1.0, 1.0, 0.0))[-1] == pytest.approx([1.0, 3.0, math.pi / 2])
    with pytest.raises(ValueError, match="pose"):
        playback([act], (0.0, 0.0))


# ------------------------------------------------------------ the command line
def test_navigate_cli_json_figure_and_errors(loop_map, tmp_path):
    loop_map.save(tmp_path / "map.db")
    db = str(tmp_path / "map.db")
    r = runner.invoke(app, ["navigate", db, "--to", "office", "--from", "0,0", "--json", "--out", str(tmp_path / "o")])
    assert r.exit_code == 0, r.output
    d = json.loads(r.stdout)
    assert {"path", "actions", "length_m", "goal", "ok", "reason"} <= set(d)
    assert d["ok"] and d["reason"] is None and d["goal"] == {"kind": "label", "label": "office"}
    assert d["path"] == plan(loop_map, "office", start=(0.0, 0.0)).path
    assert len(d["actions"]) == len(d["path"]) - 1 and 5.5 < d["length_m"] < 6.6
    assert (tmp_path / "o" / "route.png").stat().st_size > 5000
    # without --from: the place the map last recognized (the origin, where the drive ended)
    r = runner.invoke(app, ["navigate", db, "--to", "node:%d" % loop_map.nearest_place(4, 0), "--json"])
    assert r.exit_code == 0, r.output
    assert json.loads(r.stdout)["path"][0] == loop_map.last_place()
    # the route as text, from a place id
    start = loop_map.nearest_place(0, 0)
    r = runner.invoke(app, ["navigate", db, "--to", "4,0", "--from", f"node:{start}"])
    assert r.exit_code == 0 and f"route from place {start} " in r.stdout and "driven" in r.stdout
    assert len([ln for ln in r.stdout.splitlines() if "->" in ln]) == len(plan(loop_map, (4.0, 0.0), start=start).actions)
    # no route: an answer on stdout with --json, exit 1
    r = runner.invoke(app, ["navigate", db, "--to", "kitchen", "--json"])
    assert r.exit_code == 1
    d = json.loads(r.stdout)
    assert d["ok"] is False and "unknown label" in d["reason"]
    # malformed input: one-line errors, exit 2
    for args, msg in ((["--to", "node:abc"], "bad --to"), (["--to", "1,,2"], "bad --to"),
                      (["--to", "office", "--from", "kitchen"], "bad --from"),
                      (["--to", "office", "--undriven-penalty", "0.5"], "--undriven-penalty")):
        r = runner.invoke(app, ["navigate", db, *args])
        assert r.exit_code == 2 and msg in r.output, (args, r.output)
    r = runner.invoke(app, ["navigate", str(tmp_path / "nope.db"), "--to", "office"])
    assert r.exit_code == 2
