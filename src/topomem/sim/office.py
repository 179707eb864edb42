"""The built-in office: a labelled building generated from a seed, no files needed.

Layout: an east-west corridor with rooms on both sides, each joined to it by a 1 m doorway; a
second, north-south corridor closes the west end. Rooms: offices, a kitchen, a printer area (a
niche open to the corridor), a meeting room with a table, a toilet. Room sizes, their order and the
door positions follow the seed.
"""

from __future__ import annotations

import numpy as np

from topomem.sim.world import Room, World

RES = 0.05  # m per cell
WALL = 0.1  # m


def _rect(x0, y0, x1, y1) -> np.ndarray:
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)


def build_office(seed: int = 0) -> World:
    """The office for `seed` (a World with rooms). About 34 m x 15 m."""
    rng = np.random.default_rng(seed)
    north = ["office-1", "kitchen", "office-2", "meeting-room", "office-3"]
    south = ["office-4", "printer-area", "office-5", "toilet", "office-6"]
    rng.shuffle(north)
    rng.shuffle(south)
    xw = 3.0  # west corridor, x in [1, 3]
    c_lo, c_hi = 6.5, 8.5  # main corridor, y
    depth_n, depth_s = 5.0, 5.5
    room_width = lambda: float(rng.choice([3.5, 4.0, 4.5, 5.0, 5.5]))

    rooms: list[Room] = []
    walls: list[tuple[float, float, float, float]] = []  # wall rectangles (x0, y0, x1, y1)
    doors: list[tuple[float, float, float, float]] = []  # gaps cut after walls

    def row(names, y_wall, y_far):
        x = xw
        for i, name in enumerate(names):
            w = room_width()
            x1 = x + w
            y0, y1 = sorted((y_wall, y_far))
            rooms.append(Room(label=name, name=f"{name}", outline=_rect(x, y0, x1, y1)))
            if i < len(names) - 1:  # the last room reaches the building's east wall
                walls.append((x1 - WALL / 2, y0, x1 + WALL / 2, y1))
            if name == "printer-area":
                gap = (x + 0.3, x1 - 0.3)  # a niche: nearly the whole side is open
            else:
                d = float(rng.uniform(x + 0.4, x1 - 1.4))
                gap = (d, d + 1.0)
            doors.append((gap[0], y_wall - WALL, gap[1], y_wall + WALL))
            x = x1
        return x

    xe_n = row(north, c_hi, c_hi + depth_n)
    xe_s = row(south, c_lo, c_lo - depth_s)
    xe = max(xe_n, xe_s) + 1.5
    y_min, y_max = c_lo - depth_s, c_hi + depth_n
    rooms.append(Room(label="corridor", name="corridor-main", outline=_rect(xw, c_lo, xe, c_hi)))
    rooms.append(Room(label="corridor", name="corridor-west", outline=_rect(1.0, y_min, xw, y_max)))
    # rooms past the shorter row's end reach the east wall
    for r in rooms:
        if r.name in north[-1:] + south[-1:]:
            r.outline[1:3, 0] = xe

    width = xe + 1.0
    height = y_max + 1.0
    h, w = int(round(height / RES)), int(round(width / RES))
    occ = np.ones((h, w), bool)

    def cells(x0, y0, x1, y1):
        c0, c1 = int(np.floor(x0 / RES)), int(np.ceil(x1 / RES))
        r0, r1 = h - int(np.ceil(y1 / RES)), h - int(np.floor(y0 / RES))
        return slice(max(r0, 0), min(r1, h)), slice(max(c0, 0), min(c1, w))

    occ[cells(1.0 + WALL / 2, y_min + WALL / 2, xe - WALL / 2, y_max - WALL / 2)] = False
    for y in (c_lo, c_hi):  # corridor walls
        occ[cells(xw, y - WALL / 2, xe, y + WALL / 2)] = True
    occ[cells(xw - WALL / 2, y_min, xw + WALL / 2, y_max)] = True  # west corridor wall
    for wl in walls:
        occ[cells(*wl)] = True
    for d in doors:
        occ[cells(*d)] = False
    # the west corridor opens to the main one, and to each row's first room by a door
    occ[cells(xw - WALL, c_lo + 0.2, xw + WALL, c_hi - 0.2)] = False
    for y0 in (c_hi + 1.5, c_lo - 2.5):
        occ[cells(xw - WALL, y0, xw + WALL, y0 + 1.0)] = False
    # furniture: a meeting table and a kitchen counter island
    for r in rooms:
        cx, cy = r.centre
        if r.label == "meeting-room":
            occ[cells(cx - 1.0, cy - 0.5, cx + 1.0, cy + 0.5)] = True
        if r.label == "kitchen":
            occ[cells(cx - 0.4, cy + 0.6, cx + 0.4, cy + 1.2)] = True
    return World(occ, RES, np.zeros(2), rooms, name=f"office-{seed}")
