"""What the laser has hit, kept by the memory as a grid: the map's own obstacles, for the localizer.

While the memory learns, every frame that carries a scan adds its returns (beam end points, in the
map frame at the pose the memory learned the frame at) to a set of occupied cells. Against a map,
the localizer asks how far each of a hypothesis's beam end points would fall from the nearest
occupied cell (the likelihood field of Thrun, Burgard and Fox, Probabilistic Robotics 6.4, as
AMCL's `likelihood_field` model): a hypothesis facing the wrong way down an aliased corridor, or
a metre along it, puts its returns into free space, while the camera's features may look alike.

The distance field is computed from the cells when it is first needed after new hits (one exact
Euclidean distance transform over the cells' bounding box) and kept until the next hits. Nothing
here reads ground truth: the hits are placed at the memory's own pose.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from scipy.ndimage import distance_transform_edt


@njit(cache=True)
def _fit(dist, tab, out_tab, lo0, lo1, inv_res, max_m, poses, pts, ll, msd):
    """For each pose: ll[i] = mean over the end points pts (B, 2, robot frame) of tab at the
    point seen from poses[i] (out_tab beyond the field), msd[i] = the mean of dist^2 there
    (max_m beyond). dist and tab share their cells, cell (0, 0) at cell (lo0, lo1)."""
    w, h = dist.shape
    nb = pts.shape[0]
    for i in range(poses.shape[0]):
        c = np.cos(poses[i, 2])
        s = np.sin(poses[i, 2])
        acc = 0.0
        sq = 0.0
        for b in range(nb):
            x = poses[i, 0] + c * pts[b, 0] - s * pts[b, 1]
            y = poses[i, 1] + s * pts[b, 0] + c * pts[b, 1]
            ix = int(np.floor(x * inv_res)) - lo0
            iy = int(np.floor(y * inv_res)) - lo1
            if 0 <= ix < w and 0 <= iy < h:
                d = dist[ix, iy]
                acc += tab[ix, iy]
            else:
                d = max_m
                acc += out_tab
            sq += d * d
        ll[i] = acc / nb
        msd[i] = sq / nb


def _log_like(d, sigma_m: float, rand: float):
    """A beam's log likelihood at distance d from the nearest hit: log((1 - rand) N + rand),
    N = exp(-d^2 / (2 sigma_m^2)); with rand 0, -d^2 / (2 sigma_m^2)."""
    q = -0.5 * np.square(d) / sigma_m**2
    return q if rand <= 0 else np.log((1.0 - rand) * np.exp(q) + rand)


_OFF = 1 << 30  # cell indices are offset by this into a key's two 32-bit halves (keys stay positive)
_NEVER = np.iinfo(np.int64).max  # a heading sector that never hit a cell


class _Field:
    """Distances (m, capped) from every cell of a box to the nearest of some cells."""

    def __init__(self, cells: np.ndarray, res_m: float, max_m: float):
        margin = int(math.ceil(max_m / res_m)) + 1
        self.lo = cells.min(axis=0) - margin
        shape = cells.max(axis=0) - self.lo + margin + 1
        free = np.ones(tuple(int(s) for s in shape), dtype=bool)
        c = cells - self.lo
        free[c[:, 0], c[:, 1]] = False
        self.d = np.minimum(distance_transform_edt(free) * res_m, max_m).astype(np.float32)
        self.max_m = max_m
        self._tabs: dict[tuple[float, float], tuple[np.ndarray, float]] = {}

    def table(self, sigma_m: float, rand: float) -> tuple[np.ndarray, float]:
        """Each cell's beam log likelihood (`_log_like`), and the value beyond the box."""
        key = (float(sigma_m), float(rand))
        if key not in self._tabs:
            self._tabs[key] = (_log_like(self.d, sigma_m, rand).astype(np.float32),
                               float(_log_like(self.max_m, sigma_m, rand)))
        return self._tabs[key]


class HitGrid:
    """Occupied cells of `res_m` metres hit by the laser, and the distance field over them.

    Learned state: the unique occupied cells (x, y indices of cells of `res_m`, the map frame's
    origin at cell (0, 0)), kept as sorted int64 keys (x + 2^30) * 2^32 + (y + 2^30), the
    frame at which each cell was first hit, and for each of `sectors` equal sectors of the robot's
    heading the frame at which the cell was first hit by a robot heading in that sector (the
    largest int64 where none did); `cells()` gives them as (N, 2). The sectors let a scan be
    matched against the hits laid while the robot faced another way only (`facing_away`)."""

    def __init__(self, res_m: float = 0.05, max_m: float = 0.5, refresh_frames: int = 50, sectors: int = 8):
        self.res_m = float(res_m)
        self.max_m = float(max_m)  # distances are capped here (and the field reaches this far out)
        self.refresh_frames = int(refresh_frames)  # how stale the field of old hits may grow
        self.sectors = int(sectors)
        if self.sectors < 1:
            raise ValueError(f"sectors must be >= 1, got {sectors!r}")
        self.keys_ = np.zeros(0, dtype=np.int64)
        self.first_ = np.zeros(0, dtype=np.int64)  # frame of each cell's first hit
        self.sector_first_ = np.zeros((0, self.sectors), dtype=np.int64)  # ... by a robot heading in each sector
        self._pending: list[tuple[np.ndarray, int, int]] = []
        self._all: _Field | None = None  # the field over every hit
        # (sectors or None) -> (cut-off frame, the field over hits before it, laid from those sectors)
        self._old: dict[tuple[int, ...] | None, tuple[int, _Field | None]] = {}

    def __len__(self) -> int:
        self._merge()
        return int(self.keys_.size)

    def cells(self, before: int | None = None, sectors: tuple[int, ...] | None = None) -> np.ndarray:
        """The occupied cells, (N, 2) int64 (first hit before frame `before`, if given; by a robot
        heading in one of `sectors`, if given)."""
        self._merge()
        if sectors is not None:
            first = self.sector_first_[:, list(sectors)].min(axis=1) if sectors else np.full(self.keys_.size, _NEVER)
            k = self.keys_[first < (_NEVER if before is None else before)]
        else:
            k = self.keys_ if before is None else self.keys_[self.first_ < before]
        return np.column_stack(((k >> 32) - _OFF, (k & 0xFFFFFFFF) - _OFF))

    def sector(self, heading: float) -> int:
        """The heading sector of a robot heading `heading` (rad)."""
        return int(math.floor((heading % (2.0 * math.pi)) / (2.0 * math.pi) * self.sectors)) % self.sectors

    def facing_away(self, heading: float, turn_rad: float) -> tuple[int, ...]:
        """The sectors whose middle lies at least `turn_rad` from the middle of the sector of
        `heading`: the headings of a robot that faced the other way (turn_rad pi/2: at least a
        quarter turn away)."""
        c = self.sector(heading)
        width = 2.0 * math.pi / self.sectors
        out = []
        for b in range(self.sectors):
            k = min((b - c) % self.sectors, (c - b) % self.sectors)
            if k * width >= turn_rad - 1e-9:
                out.append(b)
        return tuple(out)

    # ------------------------------------------------------------ learning
    def add(self, pose, ranges: np.ndarray, angles: np.ndarray, max_range_m: float, frame: int = 0) -> None:
        """Add a scan's returns (beams at `angles` relative to the heading; readings at or beyond
        `max_range_m` hit nothing) seen from `pose` (x, y, heading) in the map frame at `frame`
        (non-decreasing from call to call)."""
        r = np.asarray(ranges, dtype=np.float64)
        ok = np.isfinite(r) & (r > 0) & (r < max_range_m)
        if not ok.any():
            return
        a = float(pose[2]) + angles[ok]
        ix = np.floor((pose[0] + r[ok] * np.cos(a)) / self.res_m).astype(np.int64)
        iy = np.floor((pose[1] + r[ok] * np.sin(a)) / self.res_m).astype(np.int64)
        self._pending.append((((ix + _OFF) << 32) | (iy + _OFF), int(frame), self.sector(float(pose[2]))))
        if len(self._pending) >= 256:
            self._merge()

    def _merge(self) -> None:
        if self._pending:
            old_keys, old_sf = self.keys_, self.sector_first_
            keys = np.concatenate([self.keys_] + [k for k, _, _ in self._pending])
            first = np.concatenate([self.first_] + [np.full(k.size, f, dtype=np.int64) for k, f, _ in self._pending])
            # a cell keeps the frame of its first hit: the stored cells come first, then by time
            self.keys_, at = np.unique(keys, return_index=True)
            self.first_ = first[at]
            sf = np.full((self.keys_.size, self.sectors), _NEVER, dtype=np.int64)
            sf[np.searchsorted(self.keys_, old_keys)] = old_sf
            for k, f, b in self._pending:  # frames do not decrease: the earliest first
                i = np.searchsorted(self.keys_, k)
                sf[i, b] = np.minimum(sf[i, b], f)
            self.sector_first_ = sf
            self._pending = []
            self._all = None

    # ------------------------------------------------------------ the field
    def _field(self, before: int | None, sectors: tuple[int, ...] | None = None) -> _Field | None:
        self._merge()
        if before is None and sectors is None:
            if self._all is None and self.keys_.size:
                self._all = _Field(self.cells(), self.res_m, self.max_m)
            return self._all
        cut = _NEVER if before is None else before
        old = self._old.get(sectors)
        if old is None or not (cut - self.refresh_frames <= old[0] <= cut):
            cells = self.cells(before, sectors)
            if sectors is not None and len(self._old) >= 4:  # a few headings' fields are kept
                self._old.pop(next(k for k in self._old if k is not None), None)
            old = self._old[sectors] = (cut, _Field(cells, self.res_m, self.max_m) if cells.shape[0] else None)
        return old[1]

    @property
    def ready(self) -> bool:
        """True when the grid holds any hit."""
        return bool(self.keys_.size) or bool(self._pending)

    def distance(self, xy: np.ndarray) -> np.ndarray:
        """Distance (m, capped at `max_m`) from each point (..., 2) in the map frame to the nearest
        occupied cell; points beyond the field's extent are `max_m` away."""
        f = self._field(None)
        if f is None:
            return np.full(xy.shape[:-1], self.max_m)
        ij = np.floor(xy / self.res_m).astype(np.int64) - f.lo
        inside = (ij[..., 0] >= 0) & (ij[..., 0] < f.d.shape[0]) & (ij[..., 1] >= 0) & (ij[..., 1] < f.d.shape[1])
        out = np.full(xy.shape[:-1], self.max_m, dtype=np.float64)
        out[inside] = f.d[ij[..., 0][inside], ij[..., 1][inside]]
        return out

    def fit(self, poses: np.ndarray, pts: np.ndarray, sigma_m: float, rand: float,
            before: int | None = None, sectors: tuple[int, ...] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """For each pose (N, 3) in the map frame, with the scan's end points `pts` (B, 2, robot
        frame): the mean over the points of the log of the likelihood field's
        (1 - rand) N(d; sigma_m) + rand (unnormalized: 0 when every point falls on a hit; the
        `rand` share is the beam that sees what the map never did, as AMCL's z_rand; with rand 0,
        -d^2 / (2 sigma_m^2)), and the mean squared distance d^2 (m^2; each d capped at `max_m`).
        With `before`, against the cells first hit before that frame only (the field of them is
        rebuilt when it is more than `refresh_frames` behind); with `sectors`, against the cells
        hit (before that frame) by a robot heading in one of those sectors only."""
        f = self._field(before, sectors)
        n = poses.shape[0]
        ll, msd = np.empty(n), np.empty(n)
        if f is None:
            msd.fill(self.max_m**2)
            ll.fill(float(_log_like(self.max_m, sigma_m, rand)))
            return ll, msd
        tab, out_tab = f.table(sigma_m, rand)
        _fit(f.d, tab, out_tab, int(f.lo[0]), int(f.lo[1]), 1.0 / self.res_m, self.max_m,
             np.ascontiguousarray(poses, dtype=np.float64), np.ascontiguousarray(pts, dtype=np.float64), ll, msd)
        return ll, msd

    def distance_share(self, pose, pts: np.ndarray, within_m: float, before: int | None = None,
                       sectors: tuple[int, ...] | None = None) -> float:
        """The share of the scan's end points `pts` (robot frame) that, seen from `pose`, fall
        within `within_m` of a hit (first hit before frame `before`, if given; from `sectors`,
        if given)."""
        f = self._field(before, sectors)
        if f is None or pts.shape[0] == 0:
            return 0.0
        c, s = math.cos(pose[2]), math.sin(pose[2])
        xy = np.column_stack((pose[0] + c * pts[:, 0] - s * pts[:, 1], pose[1] + s * pts[:, 0] + c * pts[:, 1]))
        ij = np.floor(xy / self.res_m).astype(np.int64) - f.lo
        inside = (ij[:, 0] >= 0) & (ij[:, 0] < f.d.shape[0]) & (ij[:, 1] >= 0) & (ij[:, 1] < f.d.shape[1])
        d = np.full(len(xy), self.max_m)
        d[inside] = f.d[ij[inside, 0], ij[inside, 1]]
        return float(np.mean(d <= within_m))

    # ------------------------------------------------------------ persistence
    def get_state(self) -> np.ndarray:
        """The occupied cells and the frame of each one's first hit, (N, 3) int64 (what a map
        file stores)."""
        self._merge()
        return np.column_stack((self.cells(), self.first_))

    def get_sectors(self) -> np.ndarray:
        """Per cell (in the order of `get_state`), the frame of its first hit from each heading
        sector, (N, sectors) int64 (-1 where none did; what a map file stores beside the cells)."""
        self._merge()
        return np.where(self.sector_first_ == _NEVER, -1, self.sector_first_)

    def set_state(self, cells: np.ndarray, sectors: np.ndarray | None = None) -> None:
        """Restore `get_state()` (and `get_sectors()`; without it, from a map written before the
        sectors were kept, every cell counts as hit from every heading at its first hit)."""
        c = np.asarray(cells)
        if c.ndim != 2 or c.shape[1] != 3 or not np.issubdtype(c.dtype, np.integer):
            raise ValueError("laser hits must be an (N, 3) integer array: cell x, cell y, first frame")
        c = c.astype(np.int64)
        if c.size and (np.abs(c[:, :2]).max() >= _OFF or c[:, 2].min() < 0):
            raise ValueError("laser hit cells lie out of range")
        keys = ((c[:, 0] + _OFF) << 32) | (c[:, 1] + _OFF)
        if sectors is None:
            sf = np.repeat(c[:, 2:3], self.sectors, axis=1)
        else:
            sf = np.asarray(sectors)
            if sf.shape != (c.shape[0], self.sectors) or not np.issubdtype(sf.dtype, np.integer):
                raise ValueError(f"laser hit sectors must be an (N, {self.sectors}) integer array beside the N cells")
            sf = sf.astype(np.int64)
            if sf.size and sf.min() < -1:
                raise ValueError("laser hit sector frames lie out of range")
            sf = np.where(sf < 0, _NEVER, sf)
        order = np.lexsort((c[:, 2], keys))  # by key, the earliest first
        self.keys_, at = np.unique(keys[order], return_index=True)
        self.first_ = c[order[at], 2]
        self.sector_first_ = sf[order[at]]
        self._pending = []
        self._all = None
        self._old = {}


def scan_points(ranges: np.ndarray, angles: np.ndarray, max_range_m: float, beams: int) -> np.ndarray | None:
    """About `beams` of the scan's returns (every k-th beam), as end points (B, 2) in the robot
    frame; None when none returns."""
    r = np.asarray(ranges, dtype=np.float64)
    step = max(1, r.size // max(1, beams))
    r, a = r[::step], angles[::step]
    ok = np.isfinite(r) & (r > 0) & (r < max_range_m)
    if not ok.any():
        return None
    return np.column_stack((r[ok] * np.cos(a[ok]), r[ok] * np.sin(a[ok])))


class FieldState:
    """A memory's `HitGrid` (or None: no laser field) as a part of its map file: arrays
    "localizer/hits" and "localizer/hit_sectors", absent from maps learned without a laser."""

    def __init__(self, grid: HitGrid | None):
        self.grid = grid

    def get_state(self) -> tuple[dict[str, np.ndarray], dict]:
        g = self.grid
        if g is None or not g.ready:
            return {}, {}
        return {"localizer/hits": g.get_state(), "localizer/hit_sectors": g.get_sectors()}, {}

    def set_state(self, arrays: dict[str, np.ndarray], meta: dict) -> None:
        if "localizer/hits" in arrays and self.grid is not None:
            self.grid.set_state(arrays["localizer/hits"], arrays.get("localizer/hit_sectors"))
