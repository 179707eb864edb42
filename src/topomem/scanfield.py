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
def _fit(field, lo0, lo1, inv_res, max_m, poses, pts, inv2s2, rand, ll, msd):
    """For each pose: ll[i] = mean over the end points pts (B, 2, robot frame) of
    log((1 - rand) exp(-d^2 inv2s2) + rand), d the distance from the point seen from poses[i] to
    the nearest hit (field: distances, cell (0, 0) at cell (lo0, lo1)); msd[i] = the mean of d^2."""
    w, h = field.shape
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
            d = max_m
            if 0 <= ix < w and 0 <= iy < h:
                d = field[ix, iy]
            if rand > 0.0:
                acc += np.log((1.0 - rand) * np.exp(-d * d * inv2s2) + rand)
            else:
                acc -= d * d * inv2s2
            sq += d * d
        ll[i] = acc / nb
        msd[i] = sq / nb


_OFF = 1 << 30  # cell indices are offset by this into a key's two 32-bit halves (keys stay positive)


class HitGrid:
    """Occupied cells of `res_m` metres hit by the laser, and the distance field over them.

    Learned state: the unique occupied cells (x, y indices of cells of `res_m`, the map frame's
    origin at cell (0, 0)), kept as sorted int64 keys (x + 2^30) * 2^32 + (y + 2^30); `cells()`
    gives them as (N, 2)."""

    def __init__(self, res_m: float = 0.05, max_m: float = 0.5):
        self.res_m = float(res_m)
        self.max_m = float(max_m)  # distances are capped here (and the field reaches this far out)
        self.keys_ = np.zeros(0, dtype=np.int64)
        self._pending: list[np.ndarray] = []
        self._field: np.ndarray | None = None  # (W, H) float32 distances, metres, capped at max_m
        self._lo = np.zeros(2, dtype=np.int64)  # the field's cell (0, 0)

    def __len__(self) -> int:
        self._merge()
        return int(self.keys_.size)

    def cells(self) -> np.ndarray:
        """The occupied cells, (N, 2) int64."""
        self._merge()
        return np.column_stack(((self.keys_ >> 32) - _OFF, (self.keys_ & 0xFFFFFFFF) - _OFF))

    # ------------------------------------------------------------ learning
    def add(self, pose, ranges: np.ndarray, angles: np.ndarray, max_range_m: float) -> None:
        """Add a scan's returns (beams at `angles` relative to the heading; readings at or beyond
        `max_range_m` hit nothing) seen from `pose` (x, y, heading) in the map frame."""
        r = np.asarray(ranges, dtype=np.float64)
        ok = np.isfinite(r) & (r > 0) & (r < max_range_m)
        if not ok.any():
            return
        a = float(pose[2]) + angles[ok]
        ix = np.floor((pose[0] + r[ok] * np.cos(a)) / self.res_m).astype(np.int64)
        iy = np.floor((pose[1] + r[ok] * np.sin(a)) / self.res_m).astype(np.int64)
        self._pending.append(((ix + _OFF) << 32) | (iy + _OFF))
        if len(self._pending) >= 256:
            self._merge()

    def _merge(self) -> None:
        if self._pending:
            self.keys_ = np.unique(np.concatenate([self.keys_, *self._pending]))
            self._pending = []
            self._field = None

    # ------------------------------------------------------------ the field
    def _build(self) -> None:
        cells = self.cells()
        if cells.shape[0] == 0:
            return
        margin = int(math.ceil(self.max_m / self.res_m)) + 1
        lo = cells.min(axis=0) - margin
        shape = cells.max(axis=0) - lo + margin + 1
        free = np.ones(tuple(int(s) for s in shape), dtype=bool)
        c = cells - lo
        free[c[:, 0], c[:, 1]] = False
        self._field = np.minimum(distance_transform_edt(free) * self.res_m, self.max_m).astype(np.float32)
        self._lo = lo

    @property
    def ready(self) -> bool:
        """True when the grid holds any hit."""
        return bool(self.keys_.size) or bool(self._pending)

    def distance(self, xy: np.ndarray) -> np.ndarray:
        """Distance (m, capped at `max_m`) from each point (..., 2) in the map frame to the nearest
        occupied cell; points beyond the field's extent are `max_m` away."""
        if self._field is None or self._pending:
            self._build()
        f = self._field
        if f is None:
            return np.full(xy.shape[:-1], self.max_m)
        ij = np.floor(xy / self.res_m).astype(np.int64) - self._lo
        inside = (ij[..., 0] >= 0) & (ij[..., 0] < f.shape[0]) & (ij[..., 1] >= 0) & (ij[..., 1] < f.shape[1])
        out = np.full(xy.shape[:-1], self.max_m, dtype=np.float64)
        out[inside] = f[ij[..., 0][inside], ij[..., 1][inside]]
        return out

    def fit(self, poses: np.ndarray, pts: np.ndarray, sigma_m: float, rand: float) -> tuple[np.ndarray, np.ndarray]:
        """For each pose (N, 3) in the map frame, with the scan's end points `pts` (B, 2, robot
        frame): the mean over the points of the log of the likelihood field's
        (1 - rand) N(d; sigma_m) + rand (unnormalized: 0 when every point falls on a hit; the
        `rand` share is the beam that sees what the map never did, as AMCL's z_rand; with rand 0,
        -d^2 / (2 sigma_m^2)), and the mean squared distance d^2 (m^2; each d capped at `max_m`)."""
        if self._field is None or self._pending:
            self._build()
        n = poses.shape[0]
        ll, msd = np.empty(n), np.empty(n)
        if self._field is None:
            msd.fill(self.max_m**2)
            ll.fill(math.log(rand + (1 - rand) * math.exp(-0.5 * self.max_m**2 / sigma_m**2)) if rand > 0
                    else -0.5 * self.max_m**2 / sigma_m**2)
            return ll, msd
        _fit(self._field, int(self._lo[0]), int(self._lo[1]), 1.0 / self.res_m, self.max_m,
             np.ascontiguousarray(poses, dtype=np.float64), np.ascontiguousarray(pts, dtype=np.float64),
             0.5 / sigma_m**2, float(rand), ll, msd)
        return ll, msd

    # ------------------------------------------------------------ persistence
    def get_state(self) -> np.ndarray:
        """The occupied cells, (N, 2) int64 (what a map file stores)."""
        return self.cells()

    def set_state(self, cells: np.ndarray) -> None:
        c = np.asarray(cells)
        if c.ndim != 2 or c.shape[1] != 2 or not np.issubdtype(c.dtype, np.integer):
            raise ValueError("laser hits must be an (N, 2) integer array of cells")
        c = c.astype(np.int64)
        if c.size and (np.abs(c).max() >= _OFF):
            raise ValueError("laser hit cells lie out of range")
        self.keys_ = np.unique(((c[:, 0] + _OFF) << 32) | (c[:, 1] + _OFF))
        self._pending = []
        self._field = None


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
