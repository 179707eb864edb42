"""Worlds: an occupancy grid with labelled rooms and a distance field for fast ray casting.

A grid is read once (ROS map_server YAML + PNG/PGM) and never copied per frame. Cell (row, col)
covers x in [ox + col r, ox + (col + 1) r), y in [oy + (H - 1 - row) r, ...): the image's first
row is the top (largest y), as in map_server.
"""

from __future__ import annotations

import json
import math
import re
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from matplotlib.path import Path as Polygon
from PIL import Image
from scipy.ndimage import distance_transform_edt


_SUFFIX = re.compile(r"-[A-Z]$")  # COLD's lab suffix, "CR-A"
_RUN = re.compile(r"^\d+-(?=.*-\d+$)")  # a COLD room id's run prefix, "1-CR-1"


def room_type(label: str | None) -> str:
    """The kind of a room, from its label: COLD's lab suffix and run prefix, a room's number and
    the digits after a type's letters go ("CR-A" -> "CR", "2PO1-A" -> "2PO", "1-CR-1" -> "CR",
    "office-3" -> "office"); "kitchen", "meeting-room" stay. None -> ""."""
    if not label:
        return ""
    t = _RUN.sub("", label.strip())
    t = _SUFFIX.sub("", t)
    t = re.sub(r"-\d+$", "", t)  # a room's number, "office-3", "CR-1"
    t = re.sub(r"(?<=[A-Za-z])\d+$", "", t)  # "2PO1" -> "2PO"
    return t or label


@dataclass
class Room:
    label: str  # the place label users see, e.g. "CR-A", "kitchen"
    name: str  # unique room name, e.g. "1-CR-1"
    outline: np.ndarray  # K x 2 polygon vertices, metres

    @property
    def centre(self) -> np.ndarray:
        return self.outline.mean(axis=0)


@dataclass
class World:
    """An occupancy grid (True = occupied or unknown), its resolution (m/cell) and origin (m)."""

    occupied: np.ndarray
    resolution: float
    origin: np.ndarray
    rooms: list[Room] = field(default_factory=list)
    name: str = "world"
    # where the camera's textures are keyed: a rigid transform (geometry.Rigid2D) from this grid's
    # frame to the building's shared frame (a COLD lab's places.lst frame); None: the grid's own
    anchor: object = None

    def __post_init__(self):
        self.occupied = np.ascontiguousarray(self.occupied, dtype=bool)
        self.origin = np.asarray(self.origin, float)[:2]
        self._room_raster = None
        self._room_step = 0.1
        self.version = 0  # counts changes to the grid: caches built on it compare this
        self._update_clearance()

    def _update_clearance(self) -> None:
        # metres to the nearest occupied cell, for sphere-traced rays and clearance
        self.clearance = (distance_transform_edt(~self.occupied) * self.resolution).astype(np.float32)

    @property
    def shape(self) -> tuple[int, int]:
        return self.occupied.shape

    @property
    def extent(self) -> tuple[float, float, float, float]:
        """xmin, xmax, ymin, ymax in metres."""
        h, w = self.occupied.shape
        ox, oy = self.origin
        return ox, ox + w * self.resolution, oy, oy + h * self.resolution

    def cells(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rows, cols, inside) for points xy (..., 2) in metres."""
        xy = np.asarray(xy, float)
        h, w = self.occupied.shape
        col = np.floor((xy[..., 0] - self.origin[0]) / self.resolution).astype(np.int64)
        row = h - 1 - np.floor((xy[..., 1] - self.origin[1]) / self.resolution).astype(np.int64)
        inside = (row >= 0) & (row < h) & (col >= 0) & (col < w)
        return np.clip(row, 0, h - 1), np.clip(col, 0, w - 1), inside

    def is_free(self, xy) -> np.ndarray:
        r, c, inside = self.cells(xy)
        return inside & ~self.occupied[r, c]

    def clearance_at(self, xy) -> np.ndarray:
        r, c, inside = self.cells(xy)
        return np.where(inside, self.clearance[r, c], 0.0)

    # ---------------------------------------------------------------- changes
    def copy(self) -> "World":
        """An independent copy (its grid can change without touching this one)."""
        rooms = [Room(r.label, r.name, r.outline.copy()) for r in self.rooms]
        return World(self.occupied.copy(), self.resolution, self.origin.copy(), rooms, name=self.name,
                     anchor=self.anchor)

    def set_occupied(self, mask: np.ndarray, occupied: bool = True) -> int:
        """Mark the cells of a boolean grid mask occupied (or free); the distance field is
        recomputed and `version` counts the change, so planners and sensors see the new world.
        Returns the number of cells that changed."""
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != self.occupied.shape:
            raise ValueError(f"a cell mask has the grid's shape {self.occupied.shape}, got {mask.shape}")
        changed = int(np.count_nonzero(self.occupied[mask] != occupied))
        if changed:
            self.occupied[mask] = occupied
            self._update_clearance()
            self.version += 1
        return changed

    def cell_centres(self) -> tuple[np.ndarray, np.ndarray]:
        """x (W,) and y (H,) of the cell centres in metres, rows top (largest y) first."""
        h, w = self.occupied.shape
        xs = self.origin[0] + (np.arange(w) + 0.5) * self.resolution
        ys = self.origin[1] + (h - 1 - np.arange(h) + 0.5) * self.resolution
        return xs, ys

    def block(self, outline, occupied: bool = True) -> int:
        """Close a region (a door shut, an obstacle put down): every cell whose centre lies in
        the polygon `outline` (K x 2 metres; a rectangle may be given as (x0, y0, x1, y1)) becomes
        occupied; `occupied=False` clears it again. Returns the number of cells changed."""
        pts = np.asarray(outline, dtype=np.float64)
        if pts.shape == (4,):
            x0, y0, x1, y1 = pts
            if not (x1 > x0 and y1 > y0):
                raise ValueError(f"a rectangle is (x0, y0, x1, y1) with x1 > x0 and y1 > y0, got {tuple(pts)}")
            pts = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
        if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] < 3 or not np.all(np.isfinite(pts)):
            raise ValueError(f"an outline is K >= 3 finite (x, y) vertices or a rectangle (x0, y0, x1, y1), "
                             f"got shape {pts.shape}")
        xs, ys = self.cell_centres()
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        cols = np.flatnonzero((xs >= lo[0] - self.resolution) & (xs <= hi[0] + self.resolution))
        rows = np.flatnonzero((ys >= lo[1] - self.resolution) & (ys <= hi[1] + self.resolution))
        mask = np.zeros(self.occupied.shape, bool)
        if cols.size and rows.size:
            gx, gy = np.meshgrid(xs[cols], ys[rows])
            inside = Polygon(pts).contains_points(np.column_stack((gx.ravel(), gy.ravel())))
            mask[np.ix_(rows, cols)] = inside.reshape(gx.shape)
        return self.set_occupied(mask, occupied)

    # ---------------------------------------------------------------- rooms
    def _build_room_raster(self) -> None:
        """Room index per 0.1 m cell over the rooms' bounding box (-1 outside every room)."""
        if not self.rooms:
            self._room_raster = (np.zeros((1, 1), np.int16) - 1, np.zeros(2))
            return
        pts = np.concatenate([r.outline for r in self.rooms])
        lo = pts.min(axis=0) - 0.5
        hi = pts.max(axis=0) + 0.5
        s = self._room_step
        nx_, ny_ = int(np.ceil((hi[0] - lo[0]) / s)), int(np.ceil((hi[1] - lo[1]) / s))
        gx, gy = np.meshgrid(lo[0] + (np.arange(nx_) + 0.5) * s, lo[1] + (np.arange(ny_) + 0.5) * s)
        q = np.column_stack((gx.ravel(), gy.ravel()))
        raster = np.full(q.shape[0], -1, np.int16)
        # later rooms do not override earlier ones: polygons of real maps overlap at doorways
        for i in range(len(self.rooms) - 1, -1, -1):
            inside = Polygon(self.rooms[i].outline).contains_points(q)
            raster[inside] = i
        self._room_raster = (raster.reshape(ny_, nx_), lo)

    def room_index(self, xy) -> np.ndarray:
        """Index into `rooms` for each point (-1 where no room)."""
        if self._room_raster is None:
            self._build_room_raster()
        raster, lo = self._room_raster
        xy = np.asarray(xy, float)
        ix = np.floor((xy[..., 0] - lo[0]) / self._room_step).astype(np.int64)
        iy = np.floor((xy[..., 1] - lo[1]) / self._room_step).astype(np.int64)
        ny_, nx_ = raster.shape
        ok = (ix >= 0) & (ix < nx_) & (iy >= 0) & (iy < ny_)
        return np.where(ok, raster[np.clip(iy, 0, ny_ - 1), np.clip(ix, 0, nx_ - 1)], -1)

    def label_at(self, xy) -> str | None:
        """The room label at one point, or None outside every room."""
        i = int(self.room_index(np.asarray(xy, float)))
        return None if i < 0 else self.rooms[i].label

    def room_code(self, idx: np.ndarray) -> np.ndarray:
        """A stable integer per room (from its per-run name), -1 -> 0."""
        if not hasattr(self, "_codes"):
            self._codes = np.array([zlib.crc32(r.name.encode()) for r in self.rooms] + [0], dtype=np.int64)
        return self._codes[idx]

    def room_type_code(self, idx: np.ndarray) -> np.ndarray:
        """A stable integer per room from its type (`room_type` of its label), -1 -> 0: what the
        camera's wall colours are keyed to, so that rooms of one type in any run share it."""
        if getattr(self, "_type_codes", None) is None or len(self._type_codes) != len(self.rooms) + 1:
            self._type_codes = np.array([zlib.crc32(room_type(r.label).encode()) for r in self.rooms] + [0],
                                        dtype=np.int64)
        return self._type_codes[idx]


# -------------------------------------------------------------------- readers
def load_ros_map(yaml_path: str | Path, labels_path: str | Path | None = None) -> World:
    """Read a ROS map_server map (YAML + image); `labels_path` adds labels.json room polygons."""
    yaml_path = Path(yaml_path)
    if not yaml_path.is_file():
        raise FileNotFoundError(f"map YAML not found: {yaml_path}")
    try:
        meta = yaml.safe_load(yaml_path.read_text())
        if not isinstance(meta["image"], str):
            raise TypeError("image must be a file name")
        image = yaml_path.parent / meta["image"]
        res = float(meta["resolution"])
        origin = meta.get("origin", [0.0, 0.0, 0.0])
        origin = [float(v) for v in origin[:2]]
        free_thresh = float(meta.get("free_thresh", 0.196))
    except (yaml.YAMLError, KeyError, TypeError, ValueError, IndexError) as e:
        raise ValueError(f"{yaml_path} is not a map_server YAML (needs image, resolution, origin): {e}") from None
    if not (math.isfinite(res) and 0 < res <= 10):
        raise ValueError(f"{yaml_path}: resolution must be in (0, 10] metres per cell, got {res}")
    if len(origin) != 2 or not all(math.isfinite(v) and abs(v) <= 1e5 for v in origin):
        raise ValueError(f"{yaml_path}: origin must be finite metres [x, y, yaw], got {meta.get('origin')!r}")
    if not (math.isfinite(free_thresh) and 0 <= free_thresh <= 1):
        raise ValueError(f"{yaml_path}: free_thresh must lie in [0, 1], got {free_thresh}")
    folder = yaml_path.parent.resolve()
    if not image.resolve().is_relative_to(folder):
        raise ValueError(f"{yaml_path}: image {meta['image']!r} lies outside the map's folder {folder}")
    if not image.is_file():
        raise FileNotFoundError(f"map image not found: {image}")
    pix = _read_grey(image)
    if meta.get("negate", 0):
        pix = 1.0 - pix
    occ_prob = 1.0 - pix
    # unknown counts as occupied: a simulated robot must not drive or see through it
    occupied = occ_prob > free_thresh
    origin = np.array(origin[:2], float)
    occupied, origin = crop_to_free(occupied, res, origin)
    rooms = load_room_labels(labels_path) if labels_path else []
    return World(occupied, res, origin, rooms, name=yaml_path.parent.parent.name)


MAX_MAP_PIXELS = 100_000_000


def _read_grey(image: Path) -> np.ndarray:
    """The map image as grey levels in [0, 1]; ValueError for a truncated or non-image file."""
    try:
        with Image.open(image) as im:
            if im.width * im.height > MAX_MAP_PIXELS:
                raise ValueError(f"map image {image} has {im.width} x {im.height} pixels, more than {MAX_MAP_PIXELS}")
            grey = im.convert("L")
    except (OSError, Image.DecompressionBombError, SyntaxError) as e:
        raise ValueError(f"map image {image} is not a readable image (truncated or corrupt): {e}") from None
    return np.asarray(grey, dtype=np.float64) / 255.0


def crop_to_free(occupied: np.ndarray, res: float, origin: np.ndarray, margin_m: float = 1.0):
    """Cut a grid down to its free cells' bounding box plus a margin; returns (grid, origin).
    COLD maps are 98 % unknown: cropping makes the distance field 30 times cheaper."""
    free_rows = np.flatnonzero(~occupied.all(axis=1))
    free_cols = np.flatnonzero(~occupied.all(axis=0))
    if free_rows.size == 0:
        raise ValueError("the map has no free cell")
    h, w = occupied.shape
    m = int(round(margin_m / res))
    r0, r1 = max(free_rows[0] - m, 0), min(free_rows[-1] + m, h - 1)
    c0, c1 = max(free_cols[0] - m, 0), min(free_cols[-1] + m, w - 1)
    new_origin = np.array([origin[0] + c0 * res, origin[1] + (h - 1 - r1) * res])
    return occupied[r0 : r1 + 1, c0 : c1 + 1].copy(), new_origin


def load_room_labels(path: str | Path) -> list[Room]:
    """Rooms from a labels.json: rooms -> "S-LABEL-K" -> outline: segments [[x0,y0,0],[x1,y1,0]]."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except ValueError as e:
        raise ValueError(f"{path} is not valid JSON: {e}") from None
    rooms_in = data.get("rooms", {}) if isinstance(data, dict) else None
    if not isinstance(rooms_in, dict):
        raise ValueError(f"{path}: expected {{\"rooms\": {{NAME: {{\"outline\": [[[x0, y0, 0], [x1, y1, 0]], ...]}}}}}}")
    rooms = []
    for name, room in rooms_in.items():
        try:
            segs = np.asarray(room["outline"], float)
            if segs.ndim != 3 or segs.shape[1] != 2 or segs.shape[2] < 2 or segs.shape[0] < 3:
                raise ValueError(f"outline has shape {segs.shape}, expected K >= 3 segments of two points")
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"{path}: room {name!r} has a bad outline: {e}") from None
        if not np.all(np.isfinite(segs)):
            raise ValueError(f"{path}: room {name!r} outline holds NaN or inf")
        pts = segs[:, 0, :2]
        parts = name.split("-")
        label = "-".join(parts[1:-1]) if len(parts) >= 3 else name
        rooms.append(Room(label=label, name=name, outline=pts))
    return rooms
