"""A changing building: whole-world variants of a World (a closed doorway, a new doorway, a room
that changed its use). Each function returns a new World and leaves its argument untouched.

The lifelong experiment (`topomem.eval.lifelong`) swaps the world for such a variant between laps.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from topomem.sim.world import Room, World

NEW_ROOM_LABEL = "new-room"


@dataclass(frozen=True)
class Change:
    """What changed: the doorway closed and the one opened (segments (x0, y0, x1, y1) in metres),
    the room whose use changed, its label before and after."""

    closed: tuple[float, float, float, float]
    opened: tuple[float, float, float, float] | None
    room: str
    old_label: str | None
    new_label: str

    def to_dict(self) -> dict:
        return {"closed": list(self.closed), "opened": None if self.opened is None else list(self.opened),
                "room": self.room, "old_label": self.old_label, "new_label": self.new_label}


def _copy(world: World, occupied: np.ndarray, rooms: list[Room] | None = None, name: str | None = None) -> World:
    return World(occupied, world.resolution, world.origin.copy(),
                 copy.deepcopy(world.rooms) if rooms is None else rooms, name=name or world.name, anchor=world.anchor)


def _cells_near(world: World, seg, half_width: float) -> np.ndarray:
    """Mask of grid cells whose centre lies within half_width of the segment."""
    h, w = world.shape
    x0, y0, x1, y1 = seg
    cols = world.origin[0] + (np.arange(w) + 0.5) * world.resolution
    rows = world.origin[1] + (h - 1 - np.arange(h) + 0.5) * world.resolution
    gx, gy = np.meshgrid(cols, rows)
    d = np.array([x1 - x0, y1 - y0])
    t = np.clip(((gx - x0) * d[0] + (gy - y0) * d[1]) / max(float(d @ d), 1e-12), 0.0, 1.0)
    return np.hypot(gx - (x0 + t * d[0]), gy - (y0 + t * d[1])) <= half_width


def distance_to_segment(xy: np.ndarray, seg) -> np.ndarray:
    """Distance (m) of each point (N x 2) to the segment (x0, y0, x1, y1)."""
    xy = np.asarray(xy, float).reshape(-1, 2)
    a, b = np.array(seg[:2], float), np.array(seg[2:], float)
    d = b - a
    t = np.clip(((xy - a) @ d) / max(float(d @ d), 1e-12), 0.0, 1.0)
    return np.linalg.norm(xy - (a + t[:, None] * d), axis=1)


def doorways(world: World, room: Room, min_width_m: float = 0.5) -> list[tuple[float, float, float, float]]:
    """The gaps in a room's outline: runs of free cells along each edge of its polygon, at
    least `min_width_m` long, as segments (x0, y0, x1, y1)."""
    out = []
    pts = room.outline
    step = world.resolution / 2
    for k in range(len(pts)):
        a, b = pts[k], pts[(k + 1) % len(pts)]
        n = max(int(np.linalg.norm(b - a) / step), 2)
        s = np.linspace(0.0, 1.0, n)
        xy = a + s[:, None] * (b - a)
        free = world.is_free(xy)
        edges = np.flatnonzero(np.diff(np.concatenate(([0], free.astype(np.int8), [0]))))
        for i, j in zip(edges[::2], edges[1::2]):
            p, q = xy[i], xy[j - 1]
            if np.linalg.norm(q - p) >= min_width_m:
                out.append((float(p[0]), float(p[1]), float(q[0]), float(q[1])))
    return out


def close_doorway(world: World, seg, thickness_m: float = 0.2) -> World:
    """The world with a wall of `thickness_m` built across the doorway `seg`."""
    occ = world.occupied.copy()
    occ |= _cells_near(world, seg, thickness_m / 2)
    return _copy(world, occ)


def open_doorway(world: World, seg, depth_m: float = 0.3) -> World:
    """The world with the cells within depth_m / 2 of `seg` cleared: a new doorway."""
    occ = world.occupied.copy()
    occ &= ~_cells_near(world, seg, depth_m / 2)
    return _copy(world, occ)


def relabel_room(world: World, room_name: str, label: str) -> World:
    """The world with room `room_name` carrying a new label (a room put to another use)."""
    rooms = copy.deepcopy(world.rooms)
    hit = [r for r in rooms if r.name == room_name]
    if not hit:
        raise ValueError(f"no room named {room_name!r} in {world.name}")
    hit[0].label = label
    hit[0].name = f"{room_name}-as-{label}"  # a new name: its walls look new to the camera
    return _copy(world, world.occupied, rooms)


def office_change(world: World) -> tuple[World, Change]:
    """The built-in office after a refit: the first room (in the world's order) with a single
    doorway of about 1 m gets that doorway walled up and a new one at the far end of the same
    wall, and becomes a `new-room`. Every room stays reachable."""
    for room in world.rooms:
        if room.label == "corridor":
            continue
        doors = doorways(world, room)
        if len(doors) != 1 or not 0.7 <= np.hypot(doors[0][2] - doors[0][0], doors[0][3] - doors[0][1]) <= 1.3:
            continue
        x0, y0, x1, y1 = doors[0]
        # the edge of the outline the doorway lies on
        pts = room.outline
        best = None
        for k in range(len(pts)):
            a, b = pts[k], pts[(k + 1) % len(pts)]
            d = float(distance_to_segment(np.array([[x0, y0], [x1, y1]]), (*a, *b)).max())
            if best is None or d < best[0]:
                best = (d, a, b)
        _, a, b = best
        length = float(np.linalg.norm(b - a))
        u = (b - a) / length
        s0 = float((np.array([x0, y0]) - a) @ u)
        s1 = float((np.array([x1, y1]) - a) @ u)
        lo, hi = min(s0, s1), max(s0, s1)
        # the new doorway (1 m) at the end of the wall farther from the old one, 0.3 m from the corner
        if (lo + hi) / 2 < length / 2:
            n0, n1 = length - 1.3, length - 0.3
        else:
            n0, n1 = 0.3, 1.3
        if n0 < hi + 0.4 and n1 > lo - 0.4:
            continue  # the wall is too short for two doorways apart
        p, q = a + n0 * u, a + n1 * u
        opened = (float(p[0]), float(p[1]), float(q[0]), float(q[1]))
        # close the old gap a little wider than measured (the samples lie inside its cells)
        pad = world.resolution
        closed = (float(x0 - pad * u[0]), float(y0 - pad * u[1]), float(x1 + pad * u[0]), float(y1 + pad * u[1]))
        new = close_doorway(world, closed)
        new = open_doorway(new, opened)
        new = relabel_room(new, room.name, NEW_ROOM_LABEL)
        new.name = f"{world.name}-changed"
        return new, Change(closed, opened, room.name, room.label, NEW_ROOM_LABEL)
    raise ValueError(f"{world.name} has no room with a single doorway to change")


def grid_change(world: World, path_xy: np.ndarray) -> tuple[World, Change]:
    """A recorded map after a change (a COLD lab): the doorway room (label DW) that the path
    crosses most often is walled up (a 2 m wall across the path's way through it, at the middle of
    its visits), and the labelled room the path spends most frames in becomes a `new-room`. The
    robot's route then has to go around, or stop."""
    idx = world.room_index(np.asarray(path_xy, float)[:, :2])
    counts = np.bincount(idx[idx >= 0], minlength=len(world.rooms))
    dw = [i for i, r in enumerate(world.rooms) if r.label == "DW" and counts[i] > 0]
    if not dw:
        raise ValueError(f"{world.name}: the path crosses no doorway (DW) room to close")
    d = max(dw, key=lambda i: (counts[i], -i))
    # wall it up across the way the path goes through it, through the middle of its visits
    pts = np.asarray(path_xy, float)[idx == d, :2]
    c = pts.mean(0)
    _, _, vt = np.linalg.svd(pts - c, full_matrices=False)
    along = vt[0] if len(pts) > 1 else np.array([1.0, 0.0])
    across = np.array([-along[1], along[0]])
    closed = (*(c - 1.0 * across), *(c + 1.0 * across))
    closed = tuple(float(v) for v in closed)
    new = close_doorway(world, closed)
    rooms = [i for i, r in enumerate(world.rooms) if r.label not in ("DW", "CR") and counts[i] > 0]
    if not rooms:
        raise ValueError(f"{world.name}: the path visits no labelled room to change")
    room = world.rooms[max(rooms, key=lambda i: (counts[i], -i))]
    new = relabel_room(new, room.name, NEW_ROOM_LABEL)
    new.name = f"{world.name}-changed"
    return new, Change(closed, None, room.name, room.label, NEW_ROOM_LABEL)
