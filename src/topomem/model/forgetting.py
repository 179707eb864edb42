"""Forgetting: places that the robot keeps not finding are removed, and ways found walled are blocked.

`Forgetting` judges, after each learned frame, the place expected on the robot's passage (the
nearest to a confident pose): a passage it never won is a miss, and `misses` misses in a row doom
it. A place whose label a frame contradicted takes `contradiction_misses` at once, and hands its
edges and links to the new place made instead (`hand_over`). `blocked_ahead` marks the ways that
cross a wall met straight ahead. It decides; the memory removes (`Memory.forget_places`).
"""

from __future__ import annotations

import math

import numpy as np


def segments_cross(a: np.ndarray, b: np.ndarray, p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """For segments a[i]-b[i] (N x 2 each): does each cross the segment p-q? (Proper or touching
    crossings; collinear overlaps count as crossing.)"""
    def orient(o, x, y):
        return (x[..., 0] - o[..., 0]) * (y[..., 1] - o[..., 1]) - (x[..., 1] - o[..., 1]) * (y[..., 0] - o[..., 0])

    p_, q_ = np.broadcast_to(p, a.shape), np.broadcast_to(q, a.shape)
    d1, d2 = orient(p_, q_, a), orient(p_, q_, b)
    d3, d4 = orient(a, b, p_), orient(a, b, q_)
    proper = (d1 * d2 <= 0) & (d3 * d4 <= 0)
    # collinear pairs pass the sign test everywhere: require their bounding boxes to overlap
    col = (d1 == 0) & (d2 == 0)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    box = np.all((np.maximum(lo, np.minimum(p, q)) <= np.minimum(hi, np.maximum(p, q))), axis=1)
    return proper & (~col | box)


class Forgetting:
    """Which places to forget and which ways are blocked.

    Parameters: `params`, the memory's ForgetParams. Learned state: `blocked_` (place id pairs
    a < b whose way a wall blocks), `expected_` (id of the place expected on the current passage,
    -1 for none) and `expected_won_`, `pose_` (the last pose judged), `n_forgotten_`.
    """

    def __init__(self, params):
        self.params = params
        self.blocked_: set[tuple[int, int]] = set()
        self.expected_ = -1
        self.expected_won_ = False
        self.pose_: np.ndarray | None = None
        self.n_forgotten_ = 0

    @property
    def active(self) -> bool:
        """Whether frames need judging: forgetting is on, or some way is blocked (a drive clears it)."""
        return self.params.enabled or bool(self.blocked_)

    def step(self, ep, entered: tuple[int, int], pose: np.ndarray, sure: bool, contradicted: int = -1) -> list[int]:
        """After a learned frame: `entered` is (the previous winner, the winner) as slots of the
        layer `ep`, `pose` the estimate and `sure` whether it is confident enough to judge by
        (localized, confidence >= params.confidence). A drive between two places clears their
        block; the expected place is judged when its passage ends; a place `contradicted` (it would
        have won, but the frame's label differs from its own) takes contradiction_misses misses
        and hands its edges and links over to the winner. Returns the slots to remove now.
        O(places) vectorised work, no loop over places."""
        prev, winner = entered
        fp, ids = self.params, ep.ids_
        wid = int(ids[winner])
        if prev >= 0 and prev != winner and ep.alive_[prev] and self.blocked_:
            pid = int(ids[prev])
            self.blocked_.discard((min(pid, wid), max(pid, wid)))
        if not fp.enabled:
            return []
        self.pose_ = np.asarray(pose, float).copy()
        ep.misses_[winner] = 0
        j = ep.nearest_slot(pose[:2], fp.radius_m) if sure else -1
        jid = int(ids[j]) if j >= 0 else -1
        doomed = []
        if contradicted >= 0 and contradicted != winner:
            ep.misses_[contradicted] += fp.contradiction_misses
            if ep.misses_[contradicted] >= fp.misses:
                self.hand_over(ep, contradicted, winner)
                doomed.append(contradicted)
        if jid != self.expected_:
            old = ep.id_to_slot_.get(self.expected_)
            if old is not None and not self.expected_won_ and old != winner:
                ep.misses_[old] += 1
                if ep.misses_[old] >= fp.misses and old not in doomed:
                    doomed.append(old)
            self.expected_, self.expected_won_ = jid, False
        if j == winner:
            self.expected_won_ = True
        return doomed

    def hand_over(self, ep, old: int, new: int) -> None:
        """The place `new` (slot), made for a frame whose label contradicted the place `old`, takes
        its part before `old` is removed: each GWR edge of `old` becomes an edge of `new` and each
        driven link to or from `old` a link of `new` (`EpisodicLayer.take_links`), except over a
        blocked pair. Without it, on a route driven once (each place a cut vertex) removing a door
        line's place cut the map in two. O(degree of old)."""
        ids = ep.ids_
        oid = int(ids[old])
        edged = set(ep.neighbours(old).tolist())
        near = edged | ep.links_from_.get(old, set()) | ep.links_to_.get(old, set())
        walled = {n for n in near if (min(oid, int(ids[n])), max(oid, int(ids[n]))) in self.blocked_}
        for n in sorted(edged - walled - {new}):
            if not ep.has_edge(new, n):
                ep.connect(new, n)
        ep.take_links(old, new, walled)

    def forgot(self, place_id: int) -> None:
        """The place `place_id` is gone: no block names it and it is expected no more."""
        self.blocked_ = {p for p in self.blocked_ if place_id not in p}
        if self.expected_ == place_id:
            self.expected_, self.expected_won_ = -1, False

    def blocked_ahead(self, ep, last_pose: np.ndarray | None, range_m=None) -> tuple[set[tuple[int, int]], list[int]]:
        """A wall `range_m` (default params.range_m) straight ahead of the last pose judged (else
        `last_pose`, the last frame's): every GWR edge and driven link of `ep` whose straight line
        crosses the wall's face (contact_width_m to either side) is blocked from now on; returns
        (the pairs newly blocked, the slots of the places that stand where nothing can stand now:
        from wall_band_m before the face to wall_depth_m + wall_band_m beyond it, within
        contact_width_m of the heading; the last winner excepted). ValueError for a bad range or
        no pose to be blocked at."""
        r = self.params.range_m if range_m is None else range_m
        if isinstance(r, bool) or not isinstance(r, (int, float, np.number)) or not math.isfinite(r) or r <= 0:
            raise ValueError(f"range_m must be a finite number > 0 metres, got {range_m!r}")
        range_m = float(r)
        pose = self.pose_ if self.pose_ is not None else last_pose
        if ep is None or ep.n_nodes == 0 or pose is None:
            raise ValueError("this memory has no pose to be blocked at: observe frames first")
        fp = self.params
        p, u = pose[:2], np.array([math.cos(pose[2]), math.sin(pose[2])])
        across = np.array([-u[1], u[0]])
        w0, w1 = p + range_m * u - fp.contact_width_m * across, p + range_m * u + fp.contact_width_m * across
        pairs = ep.segment_pairs()
        hit = np.zeros(len(pairs), dtype=bool)
        if len(pairs):
            hit = segments_cross(ep.positions(pairs[:, 0]), ep.positions(pairs[:, 1]), w0, w1)
        ids = ep.ids_
        new = {(int(min(ids[m], ids[n])), int(max(ids[m], ids[n]))) for m, n in pairs[hit].tolist()}
        self.blocked_ |= new
        live = ep.live_slots()
        rel = ep.positions(live) - p
        along, side = rel @ u, np.abs(rel @ across)
        inside = ((along >= range_m - fp.wall_band_m) & (along <= range_m + fp.wall_depth_m + fp.wall_band_m)
                  & (side <= fp.contact_width_m))
        return new, [int(s) for s in live[inside] if s != ep.prev_winner_]

    def blocked_links(self) -> np.ndarray:
        """Pairs of place ids (a < b, rows sorted) whose way a wall blocks."""
        return np.array(sorted(self.blocked_), dtype=np.int64).reshape(-1, 2)

    # ------------------------------------------------------------ state
    def get_state(self) -> tuple[dict[str, np.ndarray], dict]:
        """(arrays, meta) in the map file's layout: meta "forget", absent from maps that never
        forgot (their files stay as they were)."""
        if not (self.params.enabled or self.blocked_ or self.n_forgotten_):
            return {}, {}
        return {}, {"forget": {"blocked": [list(p) for p in sorted(self.blocked_)], "expected": self.expected_,
                               "expected_won": self.expected_won_, "forgotten": self.n_forgotten_,
                               "pose": None if self.pose_ is None else self.pose_.tolist()}}

    def set_state(self, arrays: dict[str, np.ndarray], meta: dict) -> None:
        """What `get_state` gave (nothing: forgetting starts afresh)."""
        fg = meta.get("forget")
        if fg is None:
            return
        self.blocked_ = {(int(a), int(b)) for a, b in fg["blocked"]}
        self.expected_ = int(fg["expected"])
        self.expected_won_ = bool(fg["expected_won"])
        self.n_forgotten_ = int(fg["forgotten"])
        self.pose_ = None if fg["pose"] is None else np.array(fg["pose"], dtype=float).reshape(3)
