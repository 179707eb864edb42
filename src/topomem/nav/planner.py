"""Plans on the memory: from a place to a label, a position or a place, over the EPMN's graph.

The graph is the memory's own (`Memory.edges`, `Memory.links`, read through its public API):
places joined by a GWR edge or a driven link. An edge the robot drove (either way) costs the
mean odometer distance of its drives; an edge it never drove costs the straight line between the
places times `undriven_penalty` (inf leaves such edges out). Dijkstra finds the cheapest route;
for a label, from every place of that label at once (the nearest by route wins).
docs/navigation.md has the choices and their measurements.
"""

from __future__ import annotations

import math
import re
from dataclasses import asdict, dataclass, field

import networkx as nx
import numpy as np

from topomem.slam.geometry import wrap_angle

DEFAULT_UNDRIVEN_PENALTY = 1.5  # cost of a never-driven GWR edge per metre of straight line
# a start or goal given as a position must lie within this of a place of the map (metres): beyond
# it the nearest place is no answer ("from 1000,1000 on a 20 m map: already there")
DEFAULT_MAX_OFFSET_M = 2.0

_NODE = re.compile(r"^node:\s*(\S+)$")
_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_XY = re.compile(rf"^\s*({_NUMBER})\s*,\s*({_NUMBER})\s*$")


@dataclass
class Plan:
    """A route over the memory's places.

    ok: whether a route was found; when False, `reason` says why in one sentence and `path`,
    `actions` are empty. path: place ids from the start to the goal place (both included).
    actions: one per consecutive pair (see `plan`). length_m: the expected distance to drive
    (driven edges: their mean odometer distance; undriven: the straight line). cost: what the
    route was chosen by (length with undriven metres weighted by the penalty). goal: what was
    asked ({"kind": "label"|"position"|"place", ...}); goal_place: the place reached.
    reached_label: the label of the goal place's region (None: unlabelled)."""

    ok: bool
    goal: dict
    start: int | None = None
    goal_place: int | None = None
    path: list[int] = field(default_factory=list)
    actions: list[dict] = field(default_factory=list)
    length_m: float = 0.0
    cost: float = 0.0
    reached_label: str | None = None
    reason: str | None = None
    start_offset_m: float | None = None  # how far the start position lies from its place (None: a place was given)
    goal_offset_m: float | None = None  # how far the goal position lies from its place (None: not a position)

    def to_dict(self) -> dict:
        """JSON-able: path, actions, length_m, goal, ok, reason and the rest."""
        return asdict(self)


def parse_goal(text: str) -> dict:
    """A goal written as text: "node:N" (a place id), "X,Y" (a position in metres, map frame),
    "label:NAME" or NAME (a label; the prefix lets a label look like the other two).
    ValueError for a malformed goal."""
    if not isinstance(text, str):
        raise ValueError(f"a goal as text is a string, got {type(text).__name__} {text!r}")
    t = text.strip()
    if not t:
        raise ValueError("the goal is empty: give a label, X,Y or node:N")
    if t.startswith("label:"):
        name = t[len("label:"):].strip()
        if not name:
            raise ValueError("label: needs a name after it, e.g. label:kitchen")
        return {"kind": "label", "label": name}
    m = _NODE.match(t)
    if m or t.startswith("node:"):
        raw = m.group(1) if m else ""
        if not re.fullmatch(r"\d+", raw):
            raise ValueError(f"node:N needs a place id N (an integer >= 0), got {t!r}")
        return {"kind": "place", "place": int(raw)}
    m = _XY.match(t)
    if m:
        return _position_goal(float(m.group(1)), float(m.group(2)))
    parts = t.split(",")
    if len(parts) == 2 and all(_is_float(q) for q in parts):  # nan,1 or inf,0: a position, malformed
        return _position_goal(float(parts[0]), float(parts[1]))
    if "," in t and re.fullmatch(r"[\s\d.eE+,-]+", t):
        raise ValueError(f"a position goal is two numbers X,Y in metres, got {t!r}")
    return {"kind": "label", "label": t}


def _is_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _position_goal(x: float, y: float) -> dict:
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ValueError(f"a position goal needs finite coordinates, got ({x}, {y})")
    return {"kind": "position", "position": [float(x), float(y)]}


def as_goal(goal) -> dict:
    """A goal from Python: a string (as `parse_goal`), an int place id, (x, y), or a goal dict.
    Always a new dict."""
    if isinstance(goal, dict):  # as parse_goal writes it
        kind = goal.get("kind")
        if kind == "label":
            return {"kind": "label", "label": _label_text(goal.get("label"))}
        if kind in ("place", "position") and kind in goal:
            return as_goal(goal[kind])
        raise ValueError(f"a goal dict has kind label, position or place and its value, got {goal!r}")
    if isinstance(goal, str):
        return parse_goal(goal)
    if isinstance(goal, bool) or goal is None:
        raise ValueError(f"a goal is a label, (x, y) or a place id, got {goal!r}")
    if isinstance(goal, (int, np.integer)):
        if goal < 0:
            raise ValueError(f"a place id is an integer >= 0, got {goal}")
        return {"kind": "place", "place": int(goal)}
    try:
        xy = np.asarray(goal, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"a goal is a label, (x, y) or a place id, got {type(goal).__name__} {goal!r}") from None
    if xy.shape != (2,):
        raise ValueError(f"a position goal is two numbers (x, y), got shape {xy.shape}")
    return _position_goal(float(xy[0]), float(xy[1]))


def _label_text(label) -> str:
    if not isinstance(label, str) or not label.strip():
        raise ValueError(f"a label goal needs a non-empty string, got {label!r}")
    return label.strip()


def place_graph(mem, undriven_penalty: float = DEFAULT_UNDRIVEN_PENALTY, avoid=()) -> nx.Graph:
    """The memory's places as an undirected networkx Graph keyed by place id. Nodes carry x, y
    (m). Edges carry straight_m (between the stored positions), driven (the robot drove it one
    way or both), length_m (mean odometer distance of the drives, else straight_m) and cost
    (length_m if driven, else straight_m * undriven_penalty). With an infinite penalty the
    undriven edges are left out. `avoid`: pairs of place ids (either order) whose edge is left
    out, e.g. a way the robot found blocked. Pairs the robot found blocked
    (`Memory.blocked_links`) are left out too."""
    _check_penalty(undriven_penalty)
    g = nx.Graph()
    ids = mem.place_ids()
    if ids.size == 0:
        return g
    xy = mem.place_positions()  # in place_ids() order
    for i, (x, y) in zip(ids.tolist(), xy.tolist()):
        g.add_node(i, x=x, y=y)
    edges, links = mem.edges(), mem.links()
    pairs = np.concatenate((edges, np.sort(links, axis=1))) if links.size else edges
    if pairs.size == 0:
        return g
    pairs = np.unique(pairs, axis=0)
    pairs = pairs[pairs[:, 0] != pairs[:, 1]]
    blocked = mem.blocked_links()  # ways the robot found closed by a wall
    if blocked.size:
        pairs = pairs[~(pairs[:, None, :] == blocked[None, :, :]).all(-1).any(1)]
    rows = np.searchsorted(ids, pairs)
    straight = np.linalg.norm(xy[rows[:, 0]] - xy[rows[:, 1]], axis=1)
    driven: dict[tuple[int, int], list[float]] = {}
    for a, b in links.tolist():
        driven.setdefault((min(a, b), max(a, b)), []).append(mem.link(a, b)["distance_m"])
    for (a, b), s in zip(pairs.tolist(), straight.tolist()):
        d = driven.get((a, b))
        if d is not None:
            length = float(np.mean(d))
            g.add_edge(a, b, straight_m=s, driven=True, length_m=length, cost=length)
        elif math.isfinite(undriven_penalty):
            g.add_edge(a, b, straight_m=s, driven=False, length_m=s, cost=s * undriven_penalty)
    for a, b in avoid:
        if g.has_edge(int(a), int(b)):
            g.remove_edge(int(a), int(b))
    return g


def _check_penalty(p) -> None:
    if isinstance(p, bool) or not isinstance(p, (int, float, np.number)) or math.isnan(p) or p < 1.0:
        raise ValueError(f"undriven_penalty must be a number >= 1 (inf leaves undriven edges out), got {p!r}")


def _offset(mem, place: int, xy) -> float:
    return float(np.linalg.norm(mem.place_position(place) - np.asarray(xy, dtype=np.float64)))


def _start_place(mem, start) -> tuple[int | None, str | None, float | None]:
    """(place id, None, offset) or (None, why there is no start, None); offset: metres from a start
    position to its place (None for a place). ValueError for a malformed start."""
    s, why = _start_id(mem, start)
    if s is None or isinstance(start, (int, np.integer)) or start is None:
        return s, why, None
    from topomem.memory import Estimate

    xy = start.pose[:2] if isinstance(start, Estimate) else start
    return s, why, _offset(mem, s, xy)


def _start_id(mem, start) -> tuple[int | None, str | None]:
    from topomem.memory import Estimate

    ids = set(mem.place_ids().tolist())
    if start is None:
        p = mem.last_place()
        if p is None:
            return None, "the memory has no current place (nothing observed since it started or was reset): give a start"
        return p, None
    if isinstance(start, Estimate):
        if start.episodic_node in ids:
            return int(start.episodic_node), None
        return mem.nearest_place(float(start.pose[0]), float(start.pose[1])), None
    if isinstance(start, bool):
        raise ValueError(f"a start is a place id, (x, y) or an Estimate, got {start!r}")
    if isinstance(start, (int, np.integer)):
        if start < 0:
            raise ValueError(f"a place id is an integer >= 0, got {start}")
        if int(start) not in ids:
            return None, f"no place with id {start} in this map (start)"
        return int(start), None
    try:
        xy = np.asarray(start, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"a start is a place id, (x, y) or an Estimate, got {type(start).__name__} {start!r}") from None
    if xy.shape != (2,) or not np.all(np.isfinite(xy)):
        raise ValueError(f"a start position is two finite numbers (x, y), got {start!r}")
    return mem.nearest_place(float(xy[0]), float(xy[1])), None


def plan(mem, to, start=None, undriven_penalty: float = DEFAULT_UNDRIVEN_PENALTY, by: str = "region",
         avoid=(), graph: nx.Graph | None = None, max_offset_m: float = DEFAULT_MAX_OFFSET_M) -> Plan:
    """The cheapest route on `mem` from `start` to the goal `to`.

    to: a label (the nearest by route of the places that carry it, see `Memory.places_of` and
    `by`), a position (x, y) in metres (the place nearest it), a place id (int), or the same as
    text (`parse_goal`: "kitchen", "label:kitchen", "2.5,-1", "node:17").
    start: a place id, a position (x, y) (the place nearest it), an `Estimate` (its place; the
    place nearest its pose if that place is gone), or None: the place the memory last recognized
    (`Memory.last_place`, the localizer's current place while it runs).

    Each action (consecutive places a -> b) holds from, to, driven, reversed, distance_m,
    duration_s, speed_mps, dx_m, dy_m, turn_rad, count (the link's, `Memory.link`), bearing_rad
    (the map-frame direction from a to b) and map_dx_m, map_dy_m (b's stored position minus a's).
    reversed: only b -> a was driven; the action is that drive's inverse motion. An undriven edge
    (driven False, reversed False): turn to bearing_rad, drive distance_m straight; its duration,
    speed, dx, dy and turn are None and count 0.

    avoid: edges (pairs of place ids) to leave out (see `place_graph`); graph: a `place_graph`
    of this memory built already (then `undriven_penalty` and `avoid` are its own).

    max_offset_m: a start or goal position farther than this from every place of the map gives
    ok=False (the plan reports both distances, start_offset_m and goal_offset_m, either way).

    An unknown label, a place id not in the map, a goal in another part of the map, a start or goal
    off the map, or an empty map give ok=False with a reason; a malformed goal, start, penalty or
    max_offset_m raises ValueError."""
    goal = as_goal(to)
    _check_penalty(undriven_penalty)
    if isinstance(max_offset_m, bool) or not isinstance(max_offset_m, (int, float, np.number)) \
            or math.isnan(max_offset_m) or max_offset_m < 0:
        raise ValueError("max_offset_m must be a distance >= 0 in metres (inf: any)")
    if by not in ("region", "place"):
        raise ValueError(f"by must be 'region' or 'place', got {by!r}")
    if mem.episodic is None or mem.episodic.n_nodes == 0:
        return Plan(False, goal, reason="the map is empty: it has no places")
    s, why, start_off = _start_place(mem, start)
    if s is None:
        return Plan(False, goal, reason=why)
    targets, why = _targets(mem, goal, by)
    goal_off = goal.get("offset_m")
    offsets = dict(start_offset_m=start_off, goal_offset_m=goal_off)
    if not targets:
        return Plan(False, goal, start=s, reason=why, **offsets)
    for what, off in (("start", start_off), ("goal", goal_off)):
        if off is not None and off > max_offset_m:
            return Plan(False, goal, start=s, reason=f"the {what} lies {off:.2f} m from the nearest place of the map, "
                        f"more than max_offset_m {max_offset_m:g} m: it is not on this map", **offsets)
    g = place_graph(mem, undriven_penalty, avoid) if graph is None else graph
    try:
        cost, route = nx.multi_source_dijkstra(g, set(targets), target=s, weight="cost")
    except nx.NetworkXNoPath:
        what = (f"place {targets[0]}" if len(targets) == 1 else
                f"any of the {len(targets)} places of label {goal['label']!r}")
        extra = "" if math.isfinite(undriven_penalty) else " along driven links"
        return Plan(False, goal, start=s, reason=f"no route from place {s} to {what}{extra}: "
                    "they lie in parts of the map that are not joined", **offsets)
    path = [int(p) for p in reversed(route)]
    actions = [_action(mem, g, a, b) for a, b in zip(path[:-1], path[1:])]
    length = float(sum(g[a][b]["length_m"] for a, b in zip(path[:-1], path[1:])))
    return Plan(True, goal, start=s, goal_place=path[-1], path=path, actions=actions, length_m=length,
                cost=float(cost), reached_label=mem.region_label(path[-1]), **offsets)


def _targets(mem, goal: dict, by: str) -> tuple[list[int], str | None]:
    ids = mem.place_ids()
    if goal["kind"] == "place":
        if goal["place"] not in set(ids.tolist()):
            return [], f"no place with id {goal['place']} in this map (it may have been pruned)"
        return [goal["place"]], None
    if goal["kind"] == "position":
        x, y = goal["position"]
        p = mem.nearest_place(x, y)
        goal["offset_m"] = float(np.linalg.norm(mem.place_position(p) - np.array([x, y])))
        return [p], None
    label = goal["label"]
    found = mem.places_of(label, by=by)
    if found.size == 0:
        names = mem.label_names()
        if label in names:
            return [], f"no place lies in a region labelled {label!r} now" + (
                "" if by == "place" else " (try by='place')")
        known = ", ".join(repr(n) for n in names) if names else "none: this map was learned without labels"
        return [], f"unknown label {label!r}: this map's labels are {known}"
    return found.tolist(), None


def _action(mem, g: nx.Graph, a: int, b: int) -> dict:
    pa, pb = mem.place_position(a), mem.place_position(b)
    d = pb - pa
    base = {"from": a, "to": b, "bearing_rad": math.atan2(d[1], d[0]),
            "map_dx_m": float(d[0]), "map_dy_m": float(d[1])}
    fwd = mem.link(a, b)
    if fwd is not None:
        return {**base, "driven": True, "reversed": False, **fwd}
    back = mem.link(b, a)
    if back is not None:
        # the inverse rigid motion: where the pose entering a lies seen from the drive's end
        t = back["turn_rad"]
        c, s = math.cos(t), math.sin(t)
        dx, dy = back["dx_m"], back["dy_m"]
        return {**base, "driven": True, "reversed": True, **back,
                "dx_m": -(c * dx + s * dy), "dy_m": -(-s * dx + c * dy), "turn_rad": wrap_angle(-t)}
    return {**base, "driven": False, "reversed": False, "count": 0.0, "distance_m": g[a][b]["straight_m"],
            "duration_s": None, "speed_mps": None, "dx_m": None, "dy_m": None, "turn_rad": None}


def playback(actions: list[dict], pose=(0.0, 0.0, 0.0)) -> np.ndarray:
    """The poses (x, y, heading) reached by playing `actions` back from `pose` in the map frame,
    one row per action plus the start: a driven action moves by its (dx_m, dy_m) in the robot
    frame and turns by turn_rad; an undriven one turns to bearing_rad and drives distance_m."""
    q = np.asarray(pose, dtype=np.float64)
    if q.shape != (3,) or not np.all(np.isfinite(q)):
        raise ValueError(f"pose must be three finite numbers (x, y, heading), got {pose!r}")
    out = [q.copy()]
    x, y, h = q
    for act in actions:
        if act["driven"]:
            c, s = math.cos(h), math.sin(h)
            x, y = x + c * act["dx_m"] - s * act["dy_m"], y + s * act["dx_m"] + c * act["dy_m"]
            h = wrap_angle(h + act["turn_rad"])
        else:
            h = act["bearing_rad"]
            x, y = x + act["distance_m"] * math.cos(h), y + act["distance_m"] * math.sin(h)
        out.append(np.array([x, y, h]))
    return np.array(out)
