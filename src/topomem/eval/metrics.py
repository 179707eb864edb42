"""The paper's evaluation protocol (SPEC 5): one learning pass, then a frozen inference pass.

`learn_pass` feeds every frame once, in order, replaying after every mini-batch; `inference_pass`
runs the sequence again through the frozen map from a fresh recurrent start and scores each frame.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import os
import pickle
import struct
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from topomem.io.datasets.sources import Source
from topomem.io.features import RandomCNN, laser_features
from topomem.model.frame import Frame
from topomem.slam.geometry import Rigid2D, align_rigid
from topomem.memory import Memory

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


class FrameSpool:
    """The learning pass's frame records (features, poses, label, scan; no image) on disk, not in
    memory: appended as they are made, read back in order as often as asked (the inference pass
    reuses them so that the sensors are not simulated twice). A temporary file, gone when the
    spool is closed or collected."""

    _HEAD = struct.Struct("<Q")

    def __init__(self):
        self._fh = tempfile.TemporaryFile()
        self._end = 0
        self._n = 0

    def append(self, frame: Frame) -> None:
        data = pickle.dumps(frame, protocol=pickle.HIGHEST_PROTOCOL)
        self._fh.write(self._HEAD.pack(len(data)) + data)
        self._end += self._HEAD.size + len(data)
        self._n += 1

    def __len__(self) -> int:
        return self._n

    def __iter__(self):
        self._fh.flush()
        fd, at, end = self._fh.fileno(), 0, self._end
        while at < end:  # positioned reads: appending meanwhile does not disturb them
            (n,) = self._HEAD.unpack(os.pread(fd, self._HEAD.size, at))
            yield pickle.loads(os.pread(fd, n, at + self._HEAD.size))
            at += self._HEAD.size + n

    def close(self) -> None:
        self._fh.close()


class Thinned:
    """A per-frame series kept for a figure in bounded memory: block means, at most `cap` of them;
    when full, neighbouring blocks merge (mean of pairs) and the block length doubles."""

    def __init__(self, cap: int = 4096):
        self.cap = int(cap)
        self.block = 1
        self.values: list = []  # block means (tuples of floats)
        self._sum: np.ndarray | None = None
        self._k = 0

    def add(self, *v: float) -> None:
        x = np.asarray(v, dtype=float)
        self._sum = x if self._sum is None else self._sum + x
        self._k += 1
        if self._k == self.block:
            self.values.append(tuple((self._sum / self._k).tolist()))
            self._sum, self._k = None, 0
            if len(self.values) >= self.cap:
                v2 = self.values
                self.values = [tuple((np.add(v2[i], v2[i + 1]) / 2).tolist()) for i in range(0, len(v2) - 1, 2)]
                self.block *= 2

    def series(self) -> tuple[np.ndarray, np.ndarray]:
        """(frame index at each block's centre, block means as an array)."""
        vals = list(self.values)
        idx = self.block * np.arange(len(vals)) + (self.block - 1) / 2
        if self._k:  # the block being filled
            vals.append(tuple((self._sum / self._k).tolist()))
            idx = np.append(idx, self.block * len(self.values) + (self._k - 1) / 2)
        return idx, np.array(vals, dtype=float)


class TimeStats:
    """Milliseconds per frame in bounded memory: exact count, sum and mean; median and p99 from
    a histogram of 1,000 log-spaced bins from 1 us to 100 s (within 1.2 % of the exact ones)."""

    EDGES = np.geomspace(1e-3, 1e5, 1001)

    def __init__(self):
        self.counts = np.zeros(self.EDGES.size + 1, dtype=np.int64)
        self.n = 0
        self.total = 0.0

    def add(self, ms: float) -> None:
        self.counts[int(np.searchsorted(self.EDGES, ms))] += 1
        self.n += 1
        self.total += ms

    def quantile(self, q: float) -> float:
        """The q-quantile, as the geometric centre of the bin that holds it."""
        if self.n == 0:
            return math.nan
        k = int(np.searchsorted(np.cumsum(self.counts), math.floor(q * (self.n - 1)) + 1))  # 1-based rank
        e = self.EDGES
        lo, hi = e[max(k - 1, 0)], e[min(k, e.size - 1)]
        return float(math.sqrt(lo * hi))

    @property
    def mean(self) -> float:
        return self.total / self.n if self.n else math.nan


@dataclass
class Pass:
    """What a learning pass keeps: bounded summaries, not per-frame lists (docs/lifelong.md,
    streaming). The frames themselves are in `records`, a spool on disk."""

    n_frames: int = 0
    ms_per_frame: TimeStats = field(default_factory=TimeStats)  # sensors, features and the memory
    memory_ms: TimeStats = field(default_factory=TimeStats)  # Memory.observe alone
    nodes_over_time: Thinned = field(default_factory=Thinned)  # (episodic, semantic), for figures
    tqe_over_time: Thinned = field(default_factory=Thinned)
    snapshots: list[tuple[int, np.ndarray, str | None]] = field(default_factory=list)  # camera strip, <= 8
    records: FrameSpool = field(default_factory=FrameSpool)  # the frames with features, without images
    # scoring only: per place won, the running sums of the true x, y of the frames it won, and their count
    place_truth: dict[int, list] = field(default_factory=dict)
    memory_flush_ms: float = 0.0  # the replay still owed when the input stopped, and the last pruning

    def won(self, place: int, true_xy) -> None:
        """Frame won by `place`, truly at `true_xy` (scoring only)."""
        s = self.place_truth.get(place)
        if s is None:
            s = self.place_truth[place] = [0.0, 0.0, 0]
        s[0] += float(true_xy[0])
        s[1] += float(true_xy[1])
        s[2] += 1


def chunks(it, n):
    buf = []
    try:
        for x in it:
            buf.append(x)
            if len(buf) == n:
                yield buf
                buf = []
    except Exception:
        # the source failed: the frames it gave are still fed (and streamed out), then the error
        if buf:
            yield buf
        raise
    if buf:
        yield buf


def _inputs(frame: Frame, use_odometry: bool, trusted_odometry: bool = False):
    """The pose fed to the memory: the odometry when it drifts, else the recorded pose (a source
    whose `pose` is separate ground truth feeds its recorded odometry as the trusted pose)."""
    p = frame.odometry if (use_odometry or trusted_odometry) else frame.pose
    return p[:2], float(p[2])


def unknown_start_transform(seed: int) -> Rigid2D:
    """The seeded rigid transform that `--start unknown` applies to a run's odometry, so that its
    frame has nothing to do with the map's: only the images can place it."""
    rng = np.random.Generator(np.random.PCG64([int(seed), 0x5A27]))
    tx, ty = rng.uniform(-100.0, 100.0, 2)
    return Rigid2D(float(rng.uniform(-np.pi, np.pi)), float(tx), float(ty))


def learn_pass(mem: Memory, source: Source, featurizer: Featurizer, use_odometry: bool = False,
               progress=None, growth=None, trusted_odometry: bool = False) -> Pass:
    """Feed every frame once (learning). Time per frame includes sensors and features.
    `growth(frame, episodic_nodes, semantic_nodes)` is called after every frame (the CLI streams
    it to growth.csv); nothing per frame is kept in memory (`Pass`)."""
    out = Pass()
    every = max(1, source.n_frames // 8)
    t0 = time.perf_counter()
    for chunk in chunks(source.frames(), 32):
        feats = featurizer.batch(chunk)
        t_sense = (time.perf_counter() - t0) / len(chunk)  # simulation or decoding, and features
        for fr, fv in zip(chunk, feats):
            if fr.image is not None and fr.index % every == 0 and len(out.snapshots) < 8:
                out.snapshots.append((fr.index, fr.image, fr.label))
            t1 = time.perf_counter()
            pos, heading = _inputs(fr, use_odometry, trusted_odometry)
            t2 = time.perf_counter()
            # the laser always goes in: it corrects odometry, and its hits are the localizer's field
            est = mem.observe(fv, pos, heading=heading, label=fr.label, time=fr.time, odometry=use_odometry,
                              laser=fr.laser)
            t3 = time.perf_counter()
            out.memory_ms.add(1e3 * (t3 - t2))
            out.ms_per_frame.add(1e3 * (t3 - t1 + t_sense))
            out.records.append(dataclasses.replace(fr, image=None, features=fv))
            out.won(est.episodic_node, fr.pose[:2])
            ne, ns = mem.episodic.n_nodes, mem.semantic.n_nodes
            out.nodes_over_time.add(ne, ns)
            if growth is not None:
                growth(out.n_frames, ne, ns)
            out.n_frames += 1
            x = mem.episodic.encode(fv / (np.linalg.norm(fv) or 1.0), est.pose[:2])
            out.tqe_over_time.add(float(np.linalg.norm(x - mem.episodic.weights_[mem.episodic.slot(est.episodic_node)])))
        if progress:
            progress(len(chunk))
        t0 = time.perf_counter()
    t1 = time.perf_counter()
    mem.replay()  # the input stopped
    mem.prune()
    out.memory_flush_ms = 1e3 * (time.perf_counter() - t1)
    return out


def node_truth(learned: Pass) -> dict[int, np.ndarray]:
    """Each EPMN node's ground-truth position: mean true position of the frames it won (scoring
    only), keyed by node id in ascending order."""
    return {n: np.array(learned.place_truth[n][:2]) / learned.place_truth[n][2] for n in sorted(learned.place_truth)}


def inference_pass(mem: Memory, source: Source, learned: Pass | None, featurizer: Featurizer,
                   use_odometry: bool = False, truth: dict[int, np.ndarray] | None = None, *,
                   start: str = "known", seed: int = 0, trusted_odometry: bool = False,
                   **sinks) -> tuple[dict, list[dict] | None]:
    """Frozen map, fresh recurrent start; score every frame. Returns (metrics, per-frame rows).

    With `rows_csv` the rows are streamed to that CSV file as they are made (a header, then one
    line per frame; everything before an interrupt is on disk) and not kept: rows is None then,
    and the metrics are computed from the file's columns at the end.

    With `learned` (the learning pass over the same source) its frames and features are reused, so
    the sensors are not simulated twice; without it the source is read and featurized again.

    With `truth` (node id -> true position), positions are scored against ground truth: the node's
    true position vs the frame's true pose (for drifting odometry).

    With `use_odometry` the memory's localizer places every frame from the odometry increments and
    the images. `start="unknown"` first moves the odometry by a seeded random rigid transform and
    starts the belief uniform over the map (a kidnapped robot); "known" starts at the first
    odometry pose, which is the true one.

    `trusted_odometry`: the frames' `pose` is ground truth from elsewhere and their `odometry` the
    recorded pose, fed as trusted (the paper's protocol on a bag with --truth). `on_row(row)` is
    called after every frame (a recording for the viewer); `progress(k)` after every k frames.
    `sinks` are those three: rows_csv, on_row, progress."""
    unknown = set(sinks) - {"rows_csv", "on_row", "progress"}
    if unknown:
        raise TypeError(f"inference_pass() got unexpected keyword arguments {sorted(unknown)}")
    rows_csv, on_row, progress = sinks.get("rows_csv"), sinks.get("on_row"), sinks.get("progress")
    if start not in ("known", "unknown"):
        raise ValueError(f"start must be 'known' or 'unknown', got {start!r}")
    mem.reset_context()
    move = unknown_start_transform(seed) if start == "unknown" else None
    if move is not None:
        use_odometry = True
        mem.relocalize(None)
    ep = mem.episodic
    rows: list[dict] | None = [] if rows_csv is None else None
    stream = CsvStream(rows_csv) if rows_csv is not None else None
    frames_iter = iter(learned.records) if learned is not None else source.frames()
    ms = TimeStats()
    try:
        write = stream.write if stream is not None else (lambda row: None)
        emit = write if on_row is None else (lambda row: (write(row), on_row(row)))
        score_frames(mem, frames_iter, featurizer, Scoring(use_odometry, move, truth, trusted_odometry),
                     (rows, emit, ms, progress))
    finally:
        if stream is not None:
            stream.close()
    if truth is not None:
        nodes = np.array(list(truth.values()))
    else:
        nodes = ep.positions(ep.live_slots())
    if rows is not None or stream.rows == 0:
        cols = row_columns(rows or [])
    else:
        cols = read_columns(rows_csv, _METRIC_COLUMNS)
    metrics = summarize(mem, cols, nodes)
    metrics["localization"] = localization_metrics(cols, nodes)
    metrics["localization"]["start"] = start
    metrics["timing"] = timing(ms)
    return metrics, rows


class CsvStream:
    """A CSV file that gets its rows as they are made, each flushed; opened on the first row, so
    that a run that fails before its first frame leaves no file. `header`: the column names
    (default: the first row's keys, for rows given as dicts)."""

    def __init__(self, path: str | Path, header: list[str] | None = None):
        self.path = Path(path)
        self.header = header
        self.rows = 0
        self._fh = None
        self._w = None

    def write(self, row) -> None:
        if self._fh is None:
            self._fh = open(self.path, "w", newline="")
            self._w = csv.writer(self._fh)
            self._w.writerow(self.header if self.header is not None else list(row.keys()))
        self._w.writerow(list(row.values()) if isinstance(row, dict) else row)
        self._fh.flush()
        self.rows += 1

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()


@dataclass(frozen=True)
class Scoring:
    """How `score_frames` feeds and scores frames: from odometry (moved by `move`, an unknown
    start's transform, or None), against `truth` (node id -> true position, or None), with the
    frames' pose trusted as ground truth from elsewhere (`trusted_odometry`)."""

    use_odometry: bool = False
    move: object = None
    truth: dict | None = None
    trusted_odometry: bool = False


def score_frames(mem, frames_iter, featurizer, scoring: Scoring, sinks: tuple) -> None:
    """The frozen map's estimate of every frame, as a row. `sinks` = (rows, emit, ms, progress):
    each row is kept in `rows` (None: not kept) and handed to `emit(row)`; `ms` (TimeStats) gets
    each frame's time; `progress(k)` (or None) is called after each chunk of k frames."""
    rows, emit, ms, progress = sinks
    use_odometry, move, truth, trusted_odometry = scoring.use_odometry, scoring.move, scoring.truth, scoring.trusted_odometry
    ep, sm = mem.episodic, mem.semantic
    t0 = time.perf_counter()
    for chunk in chunks(frames_iter, 32):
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
                pos, heading = _inputs(fr, False, trusted_odometry)
            est = mem.localize(fv, pos, heading, odometry=use_odometry, laser=fr.laser if use_odometry else None)
            eslot = ep.slot(est.episodic_node)
            sslot = sm.slot(est.semantic_node)
            x = ep.encode(fv / (np.linalg.norm(fv) or 1.0), est.pose[:2])
            w = ep.weights_[eslot]
            node_pos = est.position if truth is None else truth.get(est.episodic_node, est.position)
            ref = fr.pose[:2] if (truth is not None or use_odometry or trusted_odometry) else pos
            row = {
                "index": fr.index, "time": fr.time,
                "true_x": fr.pose[0], "true_y": fr.pose[1], "true_heading": fr.pose[2],
                "odom_x": fr.odometry[0], "odom_y": fr.odometry[1], "odom_heading": fr.odometry[2],
                "label": fr.label, "episodic_node": est.episodic_node, "semantic_node": est.semantic_node,
                "predicted_label": est.region_label,  # the SMN winner's (SPEC 5)
                "node_x": float(node_pos[0]), "node_y": float(node_pos[1]),
                "ref_x": float(ref[0]), "ref_y": float(ref[1]),
                "position_error_m": float(np.linalg.norm(np.asarray(node_pos) - ref)),
                "tqe_episodic": float(np.linalg.norm(x - w)),
                "tqe_semantic": float(np.linalg.norm(w - sm.weights_[sslot])),
                "est_x": float(est.pose[0]), "est_y": float(est.pose[1]), "est_heading": float(est.pose[2]),
                "confidence": est.confidence, "localized": est.localized,
                # what room: the winning place's own label, its region's where it has none
                "estimated_label": est.label,
            }
            if rows is not None:
                rows.append(row)
            emit(row)
            ms.add(1e3 * (time.perf_counter() - t1 + t_sense))
        if progress:
            progress(len(chunk))
        t0 = time.perf_counter()


# the columns of the per-frame rows that the metrics read
_METRIC_COLUMNS = ("true_x", "true_y", "odom_x", "odom_y", "est_x", "est_y", "ref_x", "ref_y", "position_error_m",
                   "tqe_episodic", "tqe_semantic", "label", "predicted_label", "estimated_label", "localized")


_LABEL_COLUMNS = ("label", "predicted_label", "estimated_label")


def row_columns(rows: list[dict]) -> dict[str, np.ndarray]:
    """Per-frame rows as columns: numbers as float64, `localized` as bool, the labels as int codes
    (the same label the same code in every label column, -1 for none)."""
    codes: dict[str, int] = {}
    out = {}
    for k in _METRIC_COLUMNS:
        if k in _LABEL_COLUMNS:
            out[k] = np.array([-1 if r[k] is None else codes.setdefault(r[k], len(codes)) for r in rows], dtype=np.int32)
        elif k == "localized":
            out[k] = np.array([bool(r[k]) for r in rows], dtype=bool)
        else:
            out[k] = np.array([r[k] for r in rows], dtype=float)
    return out


def read_columns(path: str | Path, names=_METRIC_COLUMNS) -> dict[str, np.ndarray]:
    """Columns of a frames CSV written by `inference_pass(rows_csv=...)`, as `row_columns` makes them
    (the numbers as written: Python's float repr reads back exactly). Read a line at a time into
    compact arrays: about 8 bytes a frame per number column, 4 per label column."""
    from array import array

    codes: dict[str, int] = {}
    with open(path, newline="") as fh:
        r = csv.reader(fh)
        head = next(r)
        at = [(k, head.index(k)) for k in names]
        vals = {k: array("i") if k in _LABEL_COLUMNS else array("b") if k == "localized" else array("d")
                for k in names}
        for rec in r:
            for k, i in at:
                v = rec[i]
                if k in _LABEL_COLUMNS:
                    vals[k].append(-1 if v == "" else codes.setdefault(v, len(codes)))
                elif k == "localized":
                    vals[k].append(v == "True")
                else:
                    vals[k].append(float(v))
    out = {}
    for k, v in vals.items():
        dtype = np.int32 if k in _LABEL_COLUMNS else bool if k == "localized" else float
        out[k] = np.frombuffer(v, dtype=np.int8 if k == "localized" else dtype).astype(dtype) if len(v) else \
            np.zeros(0, dtype=dtype)
    return out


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


def localization_metrics(cols: dict[str, np.ndarray], node_positions: np.ndarray | None = None) -> dict:
    """The estimate against ground truth (scoring only), and the raw odometry for comparison.
    `cols`: the per-frame rows as columns (`read_columns`)."""
    est = np.column_stack((cols["est_x"], cols["est_y"]))
    true = np.column_stack((cols["true_x"], cols["true_y"]))
    odo = np.column_stack((cols["odom_x"], cols["odom_y"]))
    err = np.linalg.norm(est - true, axis=1)
    localized = np.asarray(cols["localized"], dtype=bool)
    out = {
        "accuracy_0.25m": float(np.mean(err <= 0.25)),
        "accuracy_0.5m": float(np.mean(err <= 0.5)),
        "median_error_m": float(np.median(err)),
        "odometry_median_error_m": float(np.median(np.linalg.norm(odo - true, axis=1))),
        "relocalized_after_frames": relocalized_after(err),
        "localized_share": float(np.mean(localized)),
        # reported localized but more than 0.5 m off: what a lost robot must never be
        "false_localized_share": float(np.mean(localized & (err > RELOCALIZED_M))),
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


def timing(ms: TimeStats) -> dict:
    return {"ms_per_frame_median": ms.quantile(0.5), "ms_per_frame_p99": ms.quantile(0.99)}


def memory_timing(learned: Pass) -> dict:
    """The memory's share of a learning pass: Memory.observe alone, and the final replay."""
    ms = learned.memory_ms
    return {"memory_ms_per_frame_median": ms.quantile(0.5), "memory_ms_per_frame_p99": ms.quantile(0.99),
            "memory_ms_per_frame_mean": ms.mean, "memory_s_total": (ms.total + learned.memory_flush_ms) / 1e3,
            "learning_s_total": (learned.ms_per_frame.total + learned.memory_flush_ms) / 1e3}


def _nearest_distance(points: np.ndarray, nodes: np.ndarray, chunk: int = 1024) -> np.ndarray:
    out = np.empty(len(points))
    for k in range(0, len(points), chunk):
        p = points[k : k + chunk]
        out[k : k + chunk] = np.sqrt(((p[:, None, :] - nodes[None, :, :]) ** 2).sum(-1).min(axis=1))
    return out


COVERED_M = 0.5  # a frame is on the map when some place lies within this distance


def summarize(mem: Memory, cols: dict[str, np.ndarray], node_positions: np.ndarray | None = None) -> dict:
    """Metrics over the per-frame rows, as columns (`read_columns`). With the map's node
    positions, also the share of frames that lie on the map (a place within COVERED_M) and the
    accuracy among those: what matters when another run, which may go where the map never went,
    is localized against it."""
    err = np.asarray(cols["position_error_m"], dtype=float)
    labelled = cols["label"] >= 0
    epmn = {
        "nodes": mem.episodic.n_nodes,
        "edges": mem.episodic.n_edges,
        "tqe": float(np.mean(cols["tqe_episodic"])),
        "position_error_m": float(err.mean()),
    }
    for t in THRESHOLDS_M:
        epmn[f"accuracy_{t}m"] = float(np.mean(err <= t))
    # the estimate's label (Estimate.label: the winning place's own, its region's where it has none)
    epmn["label_accuracy"] = float(np.mean(cols["estimated_label"][labelled] == cols["label"][labelled])) \
        if labelled.any() else None
    if node_positions is not None and len(node_positions):
        refs = np.column_stack((cols["ref_x"], cols["ref_y"]))
        nearest = _nearest_distance(refs, node_positions)
        on_map = nearest <= COVERED_M
        epmn["on_map_share"] = float(on_map.mean())
        # the bound on accuracy_0.1m: frames for which the map has any place within 0.1 m
        epmn["place_within_0.1m_share"] = float(np.mean(nearest <= 0.1))
        epmn["accuracy_0.1m_on_map"] = float(np.mean(err[on_map] <= 0.1)) if on_map.any() else None
    smn = {
        "nodes": mem.semantic.n_nodes,
        "edges": mem.semantic.n_edges,
        "tqe": float(np.mean(cols["tqe_semantic"])),
        "label_accuracy": float(np.mean(cols["predicted_label"][labelled] == cols["label"][labelled]))
        if labelled.any() else None,
    }
    return {"frames": int(err.size), "epmn": epmn, "smn": smn}
