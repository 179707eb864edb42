"""The lifelong experiment's lap scorer (`topomem.eval.lifelong`): per frame, the place recognized
against where the frames it won before truly were; per lap, the laps.csv row, and after a change
the new room's and the closed passage's figures. Ground truth is used here only, never by the memory."""

from __future__ import annotations

import math

import numpy as np

from topomem.memory import Memory
from topomem.sim.changes import Change, distance_to_segment

FRAME_COLUMNS = ["lap", "frame", "time", "true_x", "true_y", "true_heading", "label", "episodic_node",
                 "predicted_label", "node_x", "node_y", "est_x", "est_y", "position_error_m", "pose_error_m",
                 "ms", "bump"]
STALE_M = 0.25  # a place within this distance of the walled-up doorway is a place of the closed passage


def frozen_labels(mem: Memory, feats, poses: np.ndarray) -> list[str | None]:
    """The room the map, frozen at the end of a lap, names for each of the lap's frames, none of
    them told its label: the lap run through the map again in inference (SPEC 5: recurrence from a
    fresh start, no learning) at the poses the memory put the frames at. The live recurrent state
    is put back afterwards, so that the run continues as if this pass had not happened."""
    with mem.recurrence_kept(fresh=True):
        return [mem.localize(f, p[:2], heading=float(p[2])).label for f, p in zip(feats, poses)]


class LapScore:
    """One lap's score, frame by frame. `truth` (place id -> [sum of true x, sum of true y, count]
    of the frames it won) is the run's, updated in place; `new_label` the changed room's name
    after a change (None before)."""

    def __init__(self, truth: dict[int, list], n: int, new_label: str | None = None):
        self.truth = truth
        self.n = n
        self.new_label = new_label
        self.ms = np.empty(n)
        self.est_poses = np.empty((n, 3))  # where the memory put each frame, for the frozen-map pass
        self.hit01 = self.hit025 = self.lab_n = self.lab_ok = self.new_n = self.new_ok = 0

    def frame(self, i: int, est, true_pose: np.ndarray, label: str | None, ms: float) -> tuple[float, float]:
        """Score frame `i` of the lap (its estimate, true pose, label and memory time); returns
        (position_error_m: the winning place's truth against the frame's, inf for a place seen
        for the first time, pose_error_m)."""
        self.ms[i] = ms
        self.est_poses[i] = est.pose
        seen = self.truth.get(est.episodic_node)
        if seen is None:
            err = math.inf
            seen = self.truth[est.episodic_node] = [0.0, 0.0, 0]
        else:
            err = math.hypot(seen[0] / seen[2] - true_pose[0], seen[1] / seen[2] - true_pose[1])
        seen[0] += true_pose[0]
        seen[1] += true_pose[1]
        seen[2] += 1
        self.hit01 += err <= 0.1
        self.hit025 += err <= 0.25
        if label is not None:
            self.lab_n += 1
            self.lab_ok += est.label == label
            if label == self.new_label:
                self.new_n += 1
                self.new_ok += est.label == self.new_label
        return err, math.hypot(est.pose[0] - true_pose[0], est.pose[1] - true_pose[1])

    def row(self, lap: int, condition: str, mem: Memory, frozen: list, labels: list) -> dict:
        """The lap's laps.csv row (LAP_COLUMNS); `frozen` the frozen map's labels of the lap's frames."""
        from topomem.io.store import state_bytes

        told = [(i, lab) for i, lab in enumerate(labels) if lab is not None]
        named = sum(frozen[i] == lab for i, lab in told)
        ep, sm = mem.episodic, mem.semantic
        row = {"lap": lap, "condition": condition, "episodic_nodes": ep.n_nodes, "semantic_nodes": sm.n_nodes,
               "episodic_edges": ep.n_edges, "semantic_edges": sm.n_edges, "memory_bytes": state_bytes(mem),
               "accuracy_0.1m": self.hit01 / self.n, "accuracy_0.25m": self.hit025 / self.n,
               "label_accuracy": named / len(told) if told else None,
               "ms_per_frame_median": float(np.median(self.ms)),
               "ms_per_frame_p99": float(np.percentile(self.ms, 99)),
               "label_accuracy_learning": self.lab_ok / self.lab_n if self.lab_n else None}
        return row

    def change_row(self, lap: int, mem: Memory, change: Change, frozen: list, labels: list, bumps: int) -> dict:
        """After a change: the new room's frames and how many the frozen map names right, the
        places left of the closed passage, the blocked links, the bumps and the places forgotten."""
        xy = mem.place_positions()
        stale = int(np.sum(distance_to_segment(xy, change.closed) <= STALE_M)) if len(xy) else 0
        new_frames = [i for i, lab in enumerate(labels) if lab is not None and lab == self.new_label]
        new_named = sum(frozen[i] == self.new_label for i in new_frames)
        return {"lap": lap, "new_room_frames": self.new_n,
                "new_room_label_accuracy": new_named / len(new_frames) if new_frames else None,
                "new_room_label_accuracy_learning": self.new_ok / self.new_n if self.new_n else None,
                "stale_places": stale, "blocked_links": int(len(mem.blocked_links())),
                "bumps": bumps, "places_forgotten": mem.forgetting.n_forgotten_}
