"""Tracking on a learned map: the localizer's belief fed each frame, with the places it weighs.

`Tracker` runs the particle belief (`localize.Localizer`) over a frame: predict by the odometry
increment, correct by the places that look like the frame and the places around the belief (and
by the laser's fit to the map's hits), and say where the robot is. It chooses the candidate places:
from every place, or on a large map from a spatial index around the particles.
"""

from __future__ import annotations

import numpy as np

from topomem.slam.geometry import beam_angles, relative_pose
from topomem.slam.localize import Candidates, Localizer
from topomem.slam.scanfield import scan_points


class Tracker:
    """The belief over the robot's pose on the map and the places it is weighed by.

    Parameters: `params`, the memory's LocalizerParams; `seed`. Learned state: `localizer_`.
    """

    def __init__(self, params, seed: int = 0):
        self.params = params
        self.localizer_ = Localizer(params, seed=seed)

    def step(self, ep, f: np.ndarray, odo: np.ndarray, last: np.ndarray | None, start, scanned: bool,
             laser: tuple | None = None) -> tuple[np.ndarray, float, bool]:
        """One frame of the belief on the layer `ep`: start it (at `start`: a pose, "odometry" for
        where the odometry says, "unknown" for anywhere) when `last` is None, else predict by the
        increment from `last` to `odo` (`scanned`: the odometry is scan-matched); correct by the
        candidate places and, with `laser` = (scan, field) where the field has hits, the scan's
        fit. Returns (pose, confidence, localized)."""
        loc = self.localizer_
        if last is None:
            if isinstance(start, str) and start == "unknown":
                loc.start_unknown(ep.positions(ep.live_slots()) if ep is not None else np.zeros((0, 2)))
            else:
                loc.start_at(odo if isinstance(start, str) else start)
        else:
            loc.predict(relative_pose(last, odo), scanned)
        pts = field = None
        if laser is not None and laser[0] is not None and laser[1] is not None and laser[1].ready:
            lp = self.params
            pts = scan_points(laser[0], beam_angles(laser[0].size, lp.laser_fov_deg), lp.laser_max_range_m, lp.field_beams)
            field = laser[1]
        extra = self.params.lost_candidates if (loc.lost_ and pts is not None) else 0
        loc.correct(self.candidates(ep, f, None if loc.lost_ else loc.pose_, extra), pts, field)
        return loc.estimate(lambda xy, r: self.place_near(ep, xy, r))

    def place_near(self, ep, xy, radius_m: float) -> bool:
        """Whether the layer `ep` has a place within radius_m of xy (the track guard: the map
        knows what a robot there should see)."""
        if ep is None or ep.n_nodes == 0:
            return False
        if 0 <= self.params.index_min_places <= ep.n_nodes:  # the spatial index (slots_within)
            x, y = float(xy[0]), float(xy[1])
            s = ep.slots_within((x - radius_m, y - radius_m), (x + radius_m, y + radius_m))
            return bool(s.size) and bool(np.any(ep.sq_distances_of(xy, s) <= radius_m**2))
        d2 = ep.sq_distances(xy)
        return bool(np.any((d2 <= radius_m**2) & ep.alive_[: ep.high_]))

    def candidates(self, ep, f: np.ndarray, near: np.ndarray | None, extra: int = 0) -> Candidates | None:
        """The places of `ep` that look most like this frame, and the places nearest the last
        estimate `near` (so that the tracked hypothesis is weighed by what its own surroundings
        look like even when aliased places elsewhere look better), and `extra` places drawn at
        random (a lost robot with a laser: the laser can tell a place that looks only fair)."""
        if ep is None or ep.n_nodes == 0:
            return None
        lp, loc = self.params, self.localizer_
        if near is not None and not extra and 0 <= lp.index_min_places <= ep.n_nodes \
                and loc.frames_ % lp.global_every != 0:
            cand = self.indexed_candidates(ep, f, near)
            if cand is not None:
                return cand
        cos = ep.appearance(f)
        k = min(lp.candidates, cos.size)
        top = np.argpartition(-cos, k - 1)[:k]
        if near is not None and lp.local_candidates:
            d2 = ep.sq_distances(near)
            d2[~np.isfinite(cos)] = np.inf
            m = min(lp.local_candidates, d2.size)
            top = np.union1d(top, np.argpartition(d2, m - 1)[:m])
        if extra:
            live = np.flatnonzero(np.isfinite(cos))
            top = np.union1d(top, loc.rng_.choice(live, size=min(extra, live.size), replace=False))
        top = top[np.isfinite(cos[top])]
        if top.size == 0:
            return None
        # absolute, not relative to the best: a poor best match is no evidence (new ground, or aliasing)
        return Candidates(ep.positions(top), ep.view_[top], np.exp(lp.appearance_kappa * (cos[top] - 1.0)))

    def indexed_candidates(self, ep, f: np.ndarray, near: np.ndarray) -> Candidates | None:
        """`candidates` of a tracking belief on a large map (LocalizerParams.index_min_places) from
        a spatial index over the places (`EpisodicLayer.slots_within`): the places within
        index_radius_m of the box of the hypotheses, the best-looking of them and the nearest to
        the estimate `near`; appearance computed for those only. None when no place is there."""
        lp = self.params
        pts = self.localizer_.particles_
        r = lp.index_radius_m
        slots = ep.slots_within(pts[:, :2].min(0) - r, pts[:, :2].max(0) + r)
        if slots.size == 0:
            return None
        cos = ep.appearance_of(f, slots)
        k = min(lp.candidates, slots.size)
        top = np.argpartition(-cos, k - 1)[:k]
        if lp.local_candidates:
            xy = ep.positions(slots)
            d2 = (xy[:, 0] - float(near[0])) ** 2 + (xy[:, 1] - float(near[1])) ** 2
            m = min(lp.local_candidates, d2.size)
            top = np.union1d(top, np.argpartition(d2, m - 1)[:m])
        top = top[np.isfinite(cos[top])]
        if top.size == 0:
            return None
        s = slots[top]
        return Candidates(ep.positions(s), ep.view_[s], np.exp(lp.appearance_kappa * (cos[top] - 1.0)))

    # ------------------------------------------------------------ state
    def get_state(self) -> tuple[dict[str, np.ndarray], dict]:
        """(arrays, meta) in the map file's layout: arrays "localizer/*", meta "localizer"."""
        arr, meta = self.localizer_.get_state()
        return {f"localizer/{k}": v for k, v in arr.items()}, {"localizer": meta}

    def set_state(self, arrays: dict[str, np.ndarray], meta: dict) -> None:
        """What `get_state` gave."""
        self.localizer_.set_state({k[len("localizer/"):]: v for k, v in arrays.items() if k.startswith("localizer/")},
                                  meta["localizer"])
