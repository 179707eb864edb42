"""Procedural buildings: a seed gives a labelled office building never seen before.

`build_building(seed, rooms=R)` lays out a corridor network (a main corridor, one to three
branches off it, sometimes a second corridor off a branch's end), packs rooms along both sides of
every corridor (each with a 1 m door onto its corridor; the printer area is a niche open along its
whole side), and names them: offices, a kitchen, meeting rooms, a printer area, toilets, a storage
room. Meeting rooms hold a table, the kitchen a counter island, large offices a desk against the
far wall. The World it returns has the occupancy grid (0.05 m cells, 0.1 m walls) and the labelled
room polygons, as `build_office` makes.

`building_tour(world, laps)` drives the robot through every room (nearest room next, on the
planner's paths) and back to the start, `laps` times.

Seeds below 1000 are for development; figures are reported on seeds 1000 and up.
"""

from __future__ import annotations

import math

import numpy as np

from topomem.sim.motion import GridPlanner, drive_route
from topomem.sim.world import Room, World

RES = 0.05  # m per cell
WALL = 0.1  # m
CORRIDOR_W = 2.0  # m
DOOR_W = 1.0  # m
MIN_ROOMS, MAX_ROOMS = 4, 60
MARGIN = 1.0  # m of outside around the building


def _rect(x0, y0, x1, y1) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)


class _Layout:
    """Axis-aligned rectangles (x0, y0, x1, y1) claimed so far, to place new ones without overlap."""

    def __init__(self):
        self.rects: list[tuple[float, float, float, float]] = []

    def free(self, r, ignore=()) -> bool:
        x0, y0, x1, y1 = r
        for k, (a0, b0, a1, b1) in enumerate(self.rects):
            if k in ignore:
                continue
            if x0 < a1 - 1e-6 and a0 < x1 - 1e-6 and y0 < b1 - 1e-6 and b0 < y1 - 1e-6:
                return False
        return True

    def add(self, r) -> int:
        self.rects.append(tuple(float(v) for v in r))
        return len(self.rects) - 1


def _corridors(rng: np.random.Generator, n_rooms: int):
    """The corridor network: a list of (rect, axis 'x' or 'y') and the junctions between them
    (rect of the opening cut through the wall between two corridors)."""
    # about 4.5 m of corridor side per room, packed at about 70 %
    total = max(16.0, n_rooms * 4.5 / 2 / 0.7)
    n_branch = int(rng.integers(1, 4)) if total > 24 else 1
    main_len = float(np.clip(total * rng.uniform(0.45, 0.6), 14.0, 70.0))
    y0 = 0.0
    main = (0.0, y0, main_len, y0 + CORRIDOR_W)
    lay = _Layout()
    cors = [(main, "x")]
    lay.add(main)
    joints = []
    branch_len = (total - main_len) / n_branch
    # branch positions along the main corridor, at least 9 m apart and 3 m from its ends
    xs: list[float] = []
    for _ in range(50):
        if len(xs) == n_branch:
            break
        x = float(rng.uniform(3.0, main_len - 3.0 - CORRIDOR_W))
        if all(abs(x - o) >= 9.0 for o in xs):
            xs.append(x)
    ends = []
    for x in sorted(xs):
        up = bool(rng.random() < 0.5)
        length = float(np.clip(branch_len * rng.uniform(0.8, 1.25), 7.0, 30.0))
        if up:
            r = (x, y0 + CORRIDOR_W, x + CORRIDOR_W, y0 + CORRIDOR_W + length)
            joint = (x + WALL, y0 + CORRIDOR_W - WALL, x + CORRIDOR_W - WALL, y0 + CORRIDOR_W + WALL)
            end = (r[3], +1)
        else:
            r = (x, y0 - length, x + CORRIDOR_W, y0)
            joint = (x + WALL, y0 - WALL, x + CORRIDOR_W - WALL, y0 + WALL)
            end = (r[1], -1)
        lay.add(r)
        cors.append((r, "y"))
        joints.append(joint)
        ends.append((r, end))
    # sometimes a second corridor leaves a branch's end sideways
    if ends and rng.random() < 0.6:
        r, (yend, sign) = ends[int(rng.integers(len(ends)))]
        length = float(rng.uniform(8.0, 16.0))
        east = bool(rng.random() < 0.5)
        # the arm runs along the branch's last corridor width, sharing its side
        ya, yb = (yend - CORRIDOR_W, yend) if sign > 0 else (yend, yend + CORRIDOR_W)
        side = (r[2], ya, r[2] + length, yb) if east else (r[0] - length, ya, r[0], yb)
        if lay.free(side):
            lay.add(side)
            cors.append((side, "x"))
            xj = r[2] if east else r[0]
            joints.append((xj - WALL, ya + WALL, xj + WALL, yb - WALL))
    return cors, joints, lay


def _pack_rooms(rng, cors, lay: _Layout, n_rooms: int):
    """Rooms along both sides of every corridor: (rect, door rect, corridor index, side)."""
    rooms = []
    sides = []
    for ci, (r, axis) in enumerate(cors):
        for side in (-1, +1):
            sides.append((ci, r, axis, side))
    order = rng.permutation(len(sides))
    for k in order:
        ci, r, axis, side = sides[k]
        x0, y0, x1, y1 = r
        lo, hi = (x0, x1) if axis == "x" else (y0, y1)
        s = lo + float(rng.uniform(0.0, 0.6))
        while s < hi - 2.9 and len(rooms) < n_rooms:
            placed = False
            width = float(rng.choice([3.0, 3.5, 4.0, 4.5, 5.0, 5.5, 6.0]))
            for wdt in (width, 4.0, 3.0):
                wdt = min(wdt, hi - s)
                if wdt < 2.9:
                    continue
                for depth in (float(rng.uniform(4.0, 6.0)), 4.0, 3.2):
                    if axis == "x":
                        rr = (s, y1, s + wdt, y1 + depth) if side > 0 else (s, y0 - depth, s + wdt, y0)
                    else:
                        rr = (x1, s, x1 + depth, s + wdt) if side > 0 else (x0 - depth, s, x0, s + wdt)
                    if lay.free(rr):
                        lay.add(rr)
                        d = float(rng.uniform(s + 0.4, s + wdt - 0.4 - DOOR_W))
                        if axis == "x":
                            yw = y1 if side > 0 else y0
                            door = (d, yw - WALL, d + DOOR_W, yw + WALL)
                        else:
                            xw = x1 if side > 0 else x0
                            door = (xw - WALL, d, xw + WALL, d + DOOR_W)
                        rooms.append((rr, door, ci, side, axis, (s, s + wdt)))
                        s += wdt
                        placed = True
                        break
                if placed:
                    break
            if not placed:
                s += 0.5
    return rooms


def _names(rng, n: int) -> list[str]:
    """Room labels for n rooms: one kitchen, a printer area, meeting rooms and toilets by size,
    sometimes a storage room, offices for the rest (numbered, as COLD numbers its offices)."""
    special = ["kitchen", "printer-area", "meeting-room-1", "toilet-1"]
    if n >= 10:
        special.append("meeting-room-2")
    if n >= 14:
        special.append("toilet-2")
    if n >= 8 and rng.random() < 0.5:
        special.append("storage")
    special = special[: max(n - 2, 1)]
    names = special + [f"office-{k + 1}" for k in range(n - len(special))]
    return [names[i] for i in rng.permutation(n)]


def build_building(seed: int = 0, rooms: int | None = None) -> World:
    """The building for `seed` with `rooms` rooms besides the corridors (default: 10-16 by the
    seed; MIN_ROOMS..MAX_ROOMS). Raises ValueError for a bad seed or room count."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"a building's seed is an integer >= 0, got {seed!r}")
    rng = np.random.Generator(np.random.PCG64([int(seed), 0xB01D]))
    n_rooms = int(rng.integers(10, 17)) if rooms is None else rooms
    if isinstance(n_rooms, bool) or not isinstance(n_rooms, (int, np.integer)) or not MIN_ROOMS <= n_rooms <= MAX_ROOMS:
        raise ValueError(f"a building has {MIN_ROOMS}..{MAX_ROOMS} rooms, got {rooms!r}")
    for attempt in range(20):
        cors, joints, lay = _corridors(rng, n_rooms)
        packed = _pack_rooms(rng, cors, lay, n_rooms)
        if len(packed) == n_rooms:
            break
    else:  # pragma: no cover - the corridors are sized for the rooms; twenty misses do not happen
        raise ValueError(f"could not fit {n_rooms} rooms in building {seed}")
    names = _names(rng, n_rooms)

    allr = [c[0] for c in cors] + [p[0] for p in packed]
    lo = np.min([[r[0], r[1]] for r in allr], axis=0) - MARGIN
    hi = np.max([[r[2], r[3]] for r in allr], axis=0) + MARGIN
    h, w = int(math.ceil((hi[1] - lo[1]) / RES)), int(math.ceil((hi[0] - lo[0]) / RES))
    occ = np.ones((h, w), bool)

    def cells(x0, y0, x1, y1):
        c0, c1 = int(round((x0 - lo[0]) / RES)), int(round((x1 - lo[0]) / RES))
        r0, r1 = h - int(round((y1 - lo[1]) / RES)), h - int(round((y0 - lo[1]) / RES))
        return slice(max(r0, 0), min(r1, h)), slice(max(c0, 0), min(c1, w))

    half = WALL / 2
    for r in allr:
        occ[cells(r[0] + half, r[1] + half, r[2] - half, r[3] - half)] = False
    for j in joints:
        occ[cells(*j)] = False
    out_rooms: list[Room] = []
    for k, (r, _) in enumerate(cors):
        out_rooms.append(Room("corridor", f"corridor-{k + 1}", _rect(*r)))
    for (rr, door, ci, side, axis, (s0, s1)), name in zip(packed, names):
        if name == "printer-area":  # a niche: nearly the whole side is open
            if axis == "x":
                door = (s0 + 0.3, door[1], s1 - 0.3, door[3])
            else:
                door = (door[0], s0 + 0.3, door[2], s1 - 0.3)
        occ[cells(*door)] = False
        out_rooms.append(Room(name, name, _rect(*rr)))
        # furniture, clear of the door side
        x0, y0, x1, y1 = rr
        cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
        if name.startswith("meeting-room"):
            a, b = (1.0, 0.45) if (x1 - x0) >= (y1 - y0) else (0.45, 1.0)
            if min(x1 - x0, y1 - y0) >= 3.5:
                occ[cells(cx - a, cy - b, cx + a, cy + b)] = True
        elif name == "kitchen":
            occ[cells(cx - 0.4, cy - 0.3, cx + 0.4, cy + 0.3)] = True
        elif name.startswith("office") and (x1 - x0) * (y1 - y0) >= 20.0:
            # a desk against the wall opposite the door
            if axis == "x":
                yf = y1 if side > 0 else y0
                yy = (yf - half - 0.7, yf - half) if side > 0 else (yf + half, yf + half + 0.7)
                occ[cells(cx - 0.7, yy[0], cx + 0.7, yy[1])] = True
            else:
                xf = x1 if side > 0 else x0
                xx = (xf - half - 0.7, xf - half) if side > 0 else (xf + half, xf + half + 0.7)
                occ[cells(xx[0], cy - 0.7, xx[1], cy + 0.7)] = True
    # the room polygons in the grid's frame: the grid starts at lo
    return World(occ, RES, lo.astype(float), out_rooms, name=f"building-{seed}")


def building_tour(world: World, laps: int = 1, seed: int = 0, speed_mps: float = 0.3, rate_hz: float = 5.0,
                  planner: GridPlanner | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Visit every room, `laps` times: from the westmost room (the eastmost for odd seeds), the
    nearest room not yet visited next (path length on the planner), then back to the start; the
    same order every lap. Returns times, poses."""
    planner = planner or GridPlanner(world)
    goals = [planner.room_goal(r.outline) for r in world.rooms]
    first = min(range(len(goals)), key=lambda i: (goals[i][0], goals[i][1]))
    if seed % 2:
        first = max(range(len(goals)), key=lambda i: (goals[i][0], goals[i][1]))
    cells = np.array([planner.nearest_cell(g) for g in goals])
    order, left = [first], set(range(len(goals))) - {first}
    while left:
        d = planner.distances(goals[order[-1]])[cells]
        nxt = min(left, key=lambda i: (d[i], i))
        if not np.isfinite(d[nxt]):
            raise ValueError(f"{world.name}: room {world.rooms[nxt].name} is not reachable")
        order.append(nxt)
        left.remove(nxt)
    return drive_route(world, planner, [goals[i] for i in order] + [goals[first]], laps, speed_mps, rate_hz)
