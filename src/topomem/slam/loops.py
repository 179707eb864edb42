"""Loop closure: the places learned from odometry as a pose graph, re-solved when a drive closes a loop.

`LoopCloser` keeps the pose graph (`posegraph.PlaceGraph`) of the places the robot can vouch
for, adds a factor per pair of places driven between (the odometry's motion from entering one to
entering the next), and when a link contradicts the stored positions by more than `closure_m`
solves the graph and moves the places by the solution.
"""

from __future__ import annotations

import math

import numpy as np

from topomem.slam.geometry import compose, relative_pose, wrap_angle
from topomem.slam.posegraph import PlaceGraph


class LoopCloser:
    """The pose graph of places and what joins it to the robot's drive.

    Parameters: `params`, the memory's LocalizerParams. Learned state: `graph_`, `last_vouched_`
    (the last place of the graph the robot entered: id, odometry, heading offset at entry),
    `n_closures_` (loops closed so far), `dead_` (removed places the graph still holds).
    """

    def __init__(self, params):
        self.params = params
        self.graph_ = PlaceGraph(params)
        self.last_vouched_: tuple[int, np.ndarray, float] | None = None
        self.n_closures_ = 0
        self.dead_ = 0

    def new_run(self) -> None:
        """A new run (or a restarted belief): the next place entered starts a new chain of links."""
        self.last_vouched_ = None

    def step(self, ep, f: np.ndarray, entered: tuple[int, int, bool], pose: np.ndarray, odo: np.ndarray,
             n_frames: int) -> bool:
        """After the layer `ep` learned a frame from odometry: `entered` is (the previous winner,
        the winner, whether the winner was inserted), `pose` the map pose the frame was learned at
        and `odo` its odometry. Only a place the robot can vouch for joins the graph: one it just
        made, one of the current stretch (younger than young_frames), or an old place whose view
        matches the frame (cosine >= closure_cos); a drifted position alone may make an old place
        win, and such a visit never constrains the graph. Returns whether a loop closed (the
        places moved)."""
        prev, winner, inserted = entered
        if winner == prev and not inserted:
            return False
        g, lp = self.graph_, self.params
        w = ep.weights_[winner, : ep.n_features]
        seen = float(w @ f) / max(float(np.linalg.norm(w)), 1e-12) >= lp.closure_cos
        if not (inserted or ep.born_[winner] > n_frames - lp.young_frames or seen):
            return False
        wid = int(ep.ids_[winner])
        last = self.last_vouched_
        if last is not None and last[0] not in g:  # its factors were dropped (see PlaceGraph.update)
            last = None
        closure = False
        if not g.initial_:
            g.add_place(wid, (*ep.positions(winner), pose[2]))
        elif last is not None and last[0] != wid and (last[0], wid) not in g.pairs_:
            lid, lodo, turned = last
            if wid not in g:
                g.add_place(wid, (*ep.positions(winner), pose[2]))
            # a place's variable keeps the heading of the robot when it joined the graph; the
            # factor is the robot's motion between the two entries, turned into the places' frames
            drive = relative_pose(lodo, odo)
            rel = compose((0.0, 0.0, turned), drive)  # from place a's frame ...
            rel[2] = wrap_angle(float(rel[2]) - (float(pose[2]) - g.heading(wid)))  # ... to place b's
            g.add_link(lid, wid, rel, math.hypot(drive[0], drive[1]))
            old = not inserted and ep.born_[winner] <= n_frames - lp.young_frames
            if old and lid in ep.id_to_slot_:
                a = (*ep.positions(ep.slot(lid)), g.heading(lid))
                closure = g.residual(a, ep.positions(winner), rel) > lp.closure_m
        if wid in g:
            self.last_vouched_ = (wid, odo.copy(), wrap_angle(float(pose[2]) - g.heading(wid)))
        moved = g.update(solve=closure)
        if closure:
            self.n_closures_ += 1
        self._move(ep, moved)
        return closure

    @staticmethod
    def _move(ep, moved: dict[int, np.ndarray]) -> None:
        """Move the live places by the solution's (dx, dy, dtheta); their viewing directions turn with them."""
        live = [(ep.id_to_slot_[i], d) for i, d in moved.items() if i in ep.id_to_slot_]
        if not live:
            return
        slots = np.array([s for s, _ in live])
        d = np.array([d for _, d in live])
        ep.move_places(slots, ep.positions(slots) + d[:, :2])
        c, s_ = np.cos(d[:, 2]), np.sin(d[:, 2])
        v = ep.view_[slots]
        ep.view_[slots] = np.column_stack((c * v[:, 0] - s_ * v[:, 1], s_ * v[:, 0] + c * v[:, 1]))

    def forgot(self, place_ids) -> None:
        """Places removed from the map: the graph drops their variables in batches (`compact`)."""
        self.dead_ += sum(1 for i in place_ids if i in self.graph_)

    def compact(self, ep, force: bool = False) -> None:
        """Drop the removed places' variables from the pose graph (one batch rebuild) once there
        are enough of them (a quarter of the graph, at least 16), or now with `force`."""
        if not force and self.dead_ <= max(16, len(self.graph_.initial_) // 4):
            return
        self.graph_.forget([i for i in self.graph_.initial_ if i not in ep.id_to_slot_])
        self.dead_ = 0
        if self.last_vouched_ is not None and self.last_vouched_[0] not in self.graph_:
            self.last_vouched_ = None

    # ------------------------------------------------------------ state
    def get_state(self) -> tuple[dict[str, np.ndarray], dict]:
        """(arrays, meta) in the map file's layout: arrays "graph/*", meta "closures" and the
        entry "last_vouched" of meta "mapping"."""
        lv = self.last_vouched_
        meta = {"closures": self.n_closures_,
                "mapping": {"last_vouched": None if lv is None else [lv[0], lv[1].tolist(), lv[2]]}}
        return {f"graph/{k}": v for k, v in self.graph_.get_state().items()}, meta

    def set_state(self, arrays: dict[str, np.ndarray], meta: dict) -> None:
        """What `get_state` gave. ValueError for a value that cannot be this part's."""
        self.graph_.set_state({k[len("graph/"):]: v for k, v in arrays.items() if k.startswith("graph/")})
        self.n_closures_ = int(meta["closures"])
        lv = meta["mapping"]["last_vouched"]
        # (maps from before the entry heading was kept: the robot entered facing the place's way)
        self.last_vouched_ = None if lv is None else (int(lv[0]), np.array(lv[1], dtype=float).reshape(3),
                                                      float(lv[2]) if len(lv) > 2 else 0.0)
        if self.last_vouched_ is not None and not math.isfinite(self.last_vouched_[2]):
            raise ValueError("the heading of the last vouched place is not finite")

    def count_dead(self, ep) -> None:
        """After a load: how many of the graph's places the layer no longer holds."""
        self.dead_ = sum(1 for i in self.graph_.initial_ if i not in ep.id_to_slot_)
