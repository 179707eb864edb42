"""The paper's evaluation protocol (SPEC 5): one learning pass, then a frozen inference pass.

`learn_pass` feeds every frame once, in order, replaying after every mini-batch; `inference_pass`
runs the sequence again through the frozen map from a fresh recurrent start and scores each frame.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from .datasets.sources import Source
from .features import RandomCNN, laser_features
from .frame import Frame
from .geometry import Rigid2D, align_rigid
from .memory import Memory

THRESHOLDS_M = (0.1, 0.25, 0.5)


class Featurizer:
    """Frame -> feature vector: the random CNN on the image, laser features on the scan, or both
    (each block unit-norm, then joined; the memory rescales the whole to unit norm)."""

    def __init__(self, use: str = "auto", seed: int = 0, dim: int = 256):
        if use not in ("auto", "camera", "laser", "both"):
            raise ValueError(f"features must be auto, camera, laser or both, got {use!r}")
        self.use = use
        self.cnn = RandomCNN(dim=dim, seed=seed)

    def batch(self, frames: list[Frame]) -> np.ndarray:
        f0 = frames[0]
        use = self.use
        if f0.features is not None and (use == "auto" or (f0.image is None and f0.laser is None)):
            # computed by the source, or by this featurizer in the learning pass
            return np.stack([f.features for f in frames])
        if use == "auto":
            use = "camera" if f0.image is not None else "laser"
        parts = []
        if use in ("camera", "both"):
            if f0.image is None:
                raise ValueError("this source has no camera images; use --features laser")
            parts.append(self.cnn(np.stack([f.image for f in frames])))
        if use in ("laser", "both"):
            if f0.laser is None:
                raise ValueError("this source has no laser scans; use --features camera")
            parts.append(laser_features(np.stack([f.laser for f in frames])))
        return np.concatenate(parts, axis=1)


@dataclass
class Pass:
    """Per-frame records of one pass over a source."""

    winners: list[int] = field(default_factory=list)  # EPMN winner id per frame
    ms_per_frame: list[float] = field(default_factory=list)
    nodes_over_time: list[tuple[int, int]] = field(default_factory=list)  # (episodic, semantic)
    tqe_over_time: list[float] = field(default_factory=list)
    snapshots: list[tuple[int, np.ndarray, str | None]] = field(default_factory=list)  # camera strip
    records: list[Frame] = field(default_factory=list)  # the frames with features, without sensor data
    memory_ms: list[float] = field(default_factory=list)  # Memory.observe alone, per frame
    memory_flush_ms: float = 0.0  # the replay still owed when the input stopped, and the last pruning


def _chunks(it, n):
    buf = []
    for x in it:
        buf.append(x)
        if len(buf) == n:
            yield buf
            buf = []
    if buf:
        yield buf


def _inputs(frame: Frame, use_odometry: bool):
    p = frame.odometry if use_odometry else frame.pose
    return p[:2], float(p[2])


def unknown_start_transform(seed: int) -> Rigid2D:
    """The seeded rigid transform that `--start unknown` applies to a run's odometry, so that its
    frame has nothing to do with the map's: only the images can place it."""
    rng = np.random.Generator(np.random.PCG64([int(seed), 0x5A27]))
    tx, ty = rng.uniform(-100.0, 100.0, 2)
    return Rigid2D(float(rng.uniform(-np.pi, np.pi)), float(tx), float(ty))


def learn_pass(mem: Memory, source: Source, featurizer: Featurizer, use_odometry: bool = False,
               progress=None) -> Pass:
    """Feed every frame once (learning). Time per frame includes sensors and features."""
    out = Pass()
    every = max(1, source.n_frames // 8)
    t0 = time.perf_counter()
    for chunk in _chunks(source.frames(), 32):
        feats = featurizer.batch(chunk)
        t_sense = (time.perf_counter() - t0) / len(chunk)  # simulation or decoding, and features
        for fr, fv in zip(chunk, feats):
            if fr.image is not None and fr.index % every == 0 and len(out.snapshots) < 8:
                out.snapshots.append((fr.index, fr.image, fr.label))
            t1 = time.perf_counter()
            pos, heading = _inputs(fr, use_odometry)
            t2 = time.perf_counter()
            # the laser always goes in: it corrects odometry, and its hits are the localizer's field
            est = mem.observe(fv, pos, heading=heading, label=fr.label, time=fr.time, odometry=use_odometry,
                              laser=fr.laser)
            t3 = time.perf_counter()
            out.memory_ms.append(1e3 * (t3 - t2))
            out.ms_per_frame.append(1e3 * (t3 - t1 + t_sense))
            out.records.append(dataclasses.replace(fr, image=None, features=fv))
            out.winners.append(est.episodic_node)
            out.nodes_over_time.append((mem.episodic.n_nodes, mem.semantic.n_nodes))
            x = mem.episodic.encode(fv / (np.linalg.norm(fv) or 1.0), est.pose[:2])
            out.tqe_over_time.append(float(np.linalg.norm(x - mem.episodic.weights_[mem.episodic.slot(est.episodic_node)])))
        if progress:
            progress(len(chunk))
        t0 = time.perf_counter()
    t1 = time.perf_counter()
    mem.replay()  # the input stopped
    mem.prune()
    out.memory_flush_ms = 1e3 * (time.perf_counter() - t1)
    return out


def node_truth(learned: Pass) -> dict[int, np.ndarray]:
    """Each EPMN node's ground-truth position: mean true position of the frames it won (scoring only)."""
    ids = np.array(learned.winners)
    true = np.array([r.pose[:2] for r in learned.records])
    order = np.unique(ids)
    idx = np.searchsorted(order, ids)
    sums = np.zeros((order.size, 2))
    np.add.at(sums, idx, true)
    counts = np.bincount(idx, minlength=order.size)
    return {int(n): sums[i] / counts[i] for i, n in enumerate(order)}


def inference_pass(mem: Memory, source: Source, learned: Pass | None, featurizer: Featurizer,
                   use_odometry: bool = False, truth: dict[int, np.ndarray] | None = None,
                   progress=None, start: str = "known", seed: int = 0) -> tuple[dict, list[dict]]:
    """Frozen map, fresh recurrent start; score every frame. Returns (metrics, per-frame rows).

    With `learned` (the learning pass over the same source) its frames and features are reused, so
    the sensors are not simulated twice; without it the source is read and featurized again.

    With `truth` (node id -> true position), positions are scored against ground truth: the node's
    true position vs the frame's true pose (for drifting odometry).

    With `use_odometry` the memory's localizer places every frame from the odometry increments and
    the images. `start="unknown"` first moves the odometry by a seeded random rigid transform and
    starts the belief uniform over the map (a kidnapped robot); "known" starts at the first
    odometry pose, which is the true one."""
    if start not in ("known", "unknown"):
        raise ValueError(f"start must be 'known' or 'unknown', got {start!r}")
    mem.reset_context()
    move = unknown_start_transform(seed) if start == "unknown" else None
    if move is not None:
        use_odometry = True
        mem.relocalize(None)
    ep, sm = mem.episodic, mem.semantic
    rows = []
    frames_iter = iter(learned.records) if learned is not None else source.frames()
    ms = []
    t0 = time.perf_counter()
    for chunk in _chunks(frames_iter, 32):
        feats = featurizer.batch(chunk)  # the learning pass's records carry their features
        t_sense = (time.perf_counter() - t0) / len(chunk)
        odo_in = np.array([f.odometry for f in chunk]) if use_odometry else None
        if move is not None:
            odo_in = move.poses(odo_in)
        for k, (fr, fv) in enumerate(zip(chunk, feats)):
            t1 = time.perf_counter()
            if use_odometry:
                pos, heading = odo_in[k, :2], float(odo_in[k, 2])
            else:
                pos, heading = _inputs(fr, False)
            est = mem.localize(fv, pos, heading, odometry=use_odometry, laser=fr.laser if use_odometry else None)
            eslot = ep.slot(est.episodic_node)
            sslot = sm.slot(est.semantic_node)
            x = ep.encode(fv / (np.linalg.norm(fv) or 1.0), est.pose[:2])
            w = ep.weights_[eslot]
            node_pos = est.position if truth is None else truth.get(est.episodic_node, est.position)
            ref = fr.pose[:2] if (truth is not None or use_odometry) else pos
            rows.append({
                "index": fr.index, "time": fr.time,
                "true_x": fr.pose[0], "true_y": fr.pose[1], "true_heading": fr.pose[2],
                "odom_x": fr.odometry[0], "odom_y": fr.odometry[1], "odom_heading": fr.odometry[2],
                "label": fr.label, "episodic_node": est.episodic_node, "semantic_node": est.semantic_node,
                "predicted_label": est.label,
                "node_x": float(node_pos[0]), "node_y": float(node_pos[1]),
                "ref_x": float(ref[0]), "ref_y": float(ref[1]),
                "position_error_m": float(np.linalg.norm(np.asarray(node_pos) - ref)),
                "tqe_episodic": float(np.linalg.norm(x - w)),
                "tqe_semantic": float(np.linalg.norm(w - sm.weights_[sslot])),
                "est_x": float(est.pose[0]), "est_y": float(est.pose[1]), "est_heading": float(est.pose[2]),
                "confidence": est.confidence, "localized": est.localized,
            })
            ms.append(1e3 * (time.perf_counter() - t1 + t_sense))
        if progress:
            progress(len(chunk))
        t0 = time.perf_counter()
    if truth is not None:
        nodes = np.array(list(truth.values()))
    else:
        nodes = ep.positions(ep.live_slots())
    metrics = summarize(mem, rows, nodes)
    metrics["localization"] = localization_metrics(rows, nodes)
    metrics["localization"]["start"] = start
    metrics["timing"] = timing(ms)
    return metrics, rows


RELOCALIZED_M = 0.5  # a relocalized estimate stays within this distance ...
RELOCALIZED_FRAMES = 20  # ... for this many frames in a row


def relocalized_after(err: np.ndarray) -> int | None:
    """The first frame from which the estimate stays within RELOCALIZED_M of the truth for
    RELOCALIZED_FRAMES frames (None if never)."""
    ok = (np.asarray(err) <= RELOCALIZED_M).astype(np.int64)
    n = RELOCALIZED_FRAMES
    if ok.size < n:
        return None
    run = np.convolve(ok, np.ones(n, dtype=np.int64), mode="valid")  # run[i] = sum ok[i:i+n]
    hit = np.flatnonzero(run == n)
    return int(hit[0]) if hit.size else None


def localization_metrics(rows: list[dict], node_positions: np.ndarray | None = None) -> dict:
    """The estimate against ground truth (scoring only), and the raw odometry for comparison."""
    est = np.array([[r["est_x"], r["est_y"]] for r in rows])
    true = np.array([[r["true_x"], r["true_y"]] for r in rows])
    odo = np.array([[r["odom_x"], r["odom_y"]] for r in rows])
    err = np.linalg.norm(est - true, axis=1)
    out = {
        "accuracy_0.25m": float(np.mean(err <= 0.25)),
        "accuracy_0.5m": float(np.mean(err <= 0.5)),
        "median_error_m": float(np.median(err)),
        "odometry_median_error_m": float(np.median(np.linalg.norm(odo - true, axis=1))),
        "relocalized_after_frames": relocalized_after(err),
        "localized_share": float(np.mean([bool(r["localized"]) for r in rows])),
        # reported localized but more than 0.5 m off: what a lost robot must never be
        "false_localized_share": float(np.mean([bool(r["localized"]) and e > RELOCALIZED_M for r, e in zip(rows, err)])),
    }
    if node_positions is not None and len(node_positions):
        on_map = _nearest_distance(true, node_positions) <= COVERED_M
        out["accuracy_0.5m_on_map"] = float(np.mean(err[on_map] <= 0.5)) if on_map.any() else None
    return out


def map_ate(mem: Memory, truth: dict[int, np.ndarray]) -> float | None:
    """RMS distance between each live place's stored position and its ground-truth position (the
    mean true position of the frames it won), after the best rigid alignment (as evo's APE)."""
    ep = mem.episodic
    ids = [i for i in truth if i in ep.id_to_slot_]
    if len(ids) < 3:
        return None
    stored = ep.positions([ep.slot(i) for i in ids])
    ref = np.array([truth[i] for i in ids])
    r, t = align_rigid(stored, ref)
    return float(np.sqrt(np.mean(np.sum((stored @ r.T + t - ref) ** 2, axis=1))))


def timing(ms_per_frame: list[float]) -> dict:
    ms = np.asarray(ms_per_frame, float)
    return {"ms_per_frame_median": float(np.median(ms)), "ms_per_frame_p99": float(np.percentile(ms, 99))}


def memory_timing(learned: Pass) -> dict:
    """The memory's share of a learning pass: Memory.observe alone, and the final replay."""
    ms = np.asarray(learned.memory_ms, float)
    return {"memory_ms_per_frame_median": float(np.median(ms)), "memory_ms_per_frame_p99": float(np.percentile(ms, 99)),
            "memory_ms_per_frame_mean": float(ms.mean()), "memory_s_total": float(ms.sum() + learned.memory_flush_ms) / 1e3,
            "learning_s_total": float(np.sum(learned.ms_per_frame) + learned.memory_flush_ms) / 1e3}


def _nearest_distance(points: np.ndarray, nodes: np.ndarray, chunk: int = 1024) -> np.ndarray:
    out = np.empty(len(points))
    for k in range(0, len(points), chunk):
        p = points[k : k + chunk]
        out[k : k + chunk] = np.sqrt(((p[:, None, :] - nodes[None, :, :]) ** 2).sum(-1).min(axis=1))
    return out


COVERED_M = 0.5  # a frame is on the map when some place lies within this distance


def summarize(mem: Memory, rows: list[dict], node_positions: np.ndarray | None = None) -> dict:
    """Metrics over per-frame rows. With the map's node positions, also the share of frames that
    lie on the map (a place within COVERED_M) and the accuracy among those: what matters when
    another run, which may go where the map never went, is localized against it."""
    err = np.array([r["position_error_m"] for r in rows])
    labelled = [r for r in rows if r["label"] is not None]
    epmn = {
        "nodes": mem.episodic.n_nodes,
        "edges": mem.episodic.n_edges,
        "tqe": float(np.mean([r["tqe_episodic"] for r in rows])),
        "position_error_m": float(err.mean()),
    }
    for t in THRESHOLDS_M:
        epmn[f"accuracy_{t}m"] = float(np.mean(err <= t))
    if node_positions is not None and len(node_positions):
        refs = np.array([[r["ref_x"], r["ref_y"]] for r in rows])
        nearest = _nearest_distance(refs, node_positions)
        on_map = nearest <= COVERED_M
        epmn["on_map_share"] = float(on_map.mean())
        # the bound on accuracy_0.1m: frames for which the map has any place within 0.1 m
        epmn["place_within_0.1m_share"] = float(np.mean(nearest <= 0.1))
        epmn["accuracy_0.1m_on_map"] = float(np.mean(err[on_map] <= 0.1)) if on_map.any() else None
    smn = {
        "nodes": mem.semantic.n_nodes,
        "edges": mem.semantic.n_edges,
        "tqe": float(np.mean([r["tqe_semantic"] for r in rows])),
        "label_accuracy": float(np.mean([r["predicted_label"] == r["label"] for r in labelled])) if labelled else None,
    }
    return {"frames": len(rows), "epmn": epmn, "smn": smn}
