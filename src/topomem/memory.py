"""The two layers wired together: observe a frame, localize, replay, prune, save and load."""

from __future__ import annotations

import math
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import networkx as nx
import numpy as np

from topomem.engine.sync import lock_of, serialized
from topomem.model.checks import MAX_FEATURES, MAX_POSITION_M, check_laser, check_position, check_time_order, is_complex, real_array, unit_norm
from topomem.model import irkm as _irkm
from topomem.engine.draw import draw_live
from topomem.engine import threads
from topomem.model.episodic import EpisodicLayer
from topomem.slam.geometry import beam_angles, compose, relative_pose, wrap_angle
from topomem.model.mapview import MapView
from topomem.model.labels import LabelSet
from topomem.slam.localize import Candidates, Localizer
from topomem.slam.views import ViewMemory
from topomem.slam.scanfield import HitGrid, scan_points
from topomem.engine.schedule import replay_quota
from topomem.params import MemoryParams
from topomem.slam.posegraph import PlaceGraph
from topomem.slam.scanmatch import scan_odometry
from topomem.model.semantic import SemanticLayer

_F64 = np.dtype(np.float64)

_NO_SLOTS = np.zeros(0, dtype=np.int64)


# slots reserved for the regions a compiled replay call may add (Memory._feed_compiled)
REPLAY_SLOTS = 16

@dataclass(frozen=True)
class Estimate:
    """Where the memory thinks a frame is. Node ids are stable for the life of the node."""

    episodic_node: int  # id of the EPMN winner (a place)
    semantic_node: int  # id of the SMN winner (a region)
    # what room the robot is in: the winning place's own label (V's argmax: the commonest label of
    # the frames it won) where those frames agree on it (MemoryParams.label_margin), else its
    # region's (a place with split or no label counts); None when neither has one. Measured better
    # than the region's alone (docs/lifelong.md): a region straddles room borders, a place far less
    label: str | None
    position: np.ndarray  # the place's stored (x, y), metres
    activity: float  # EPMN winner's activity a_b in (0, 1]
    semantic_activity: float
    inserted: bool  # this frame created the place
    pose: np.ndarray  # the robot's (x, y, heading) in the map frame: the input pose, or the localizer's
    confidence: float  # share of the belief near `pose` (1 when the input is the recorded pose)
    localized: bool  # the memory knows where the robot is; False while it is lost
    region_label: str | None = None  # the SMN winner's label (SPEC 5's SMN accuracy; region behaviours)

    @classmethod
    def _made(cls, fields: dict) -> "Estimate":
        """The memory's own construction, once a frame, of fields it has just made (every field
        given, as a dict the estimate then owns): the same frozen object as `Estimate(**fields)`
        without the frozen dataclass's setattr per field (about 1.4 us of a frame's 50), nor a
        copy of the dict (0.6 us more)."""
        est = object.__new__(cls)
        object.__setattr__(est, "__dict__", fields)
        return est


def _segments_cross(a: np.ndarray, b: np.ndarray, p: np.ndarray, q: np.ndarray) -> np.ndarray:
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


def _correction_grid(step_m: float = 0.04, reach_m: float = 0.2, step_rad: float = 0.02,
                     reach_rad: float = 0.08) -> np.ndarray:
    """The small pose corrections (dx, dy, dtheta) a scan is matched over, (N, 3)."""
    xy = np.arange(-reach_m, reach_m + 1e-9, step_m)
    th = np.arange(-reach_rad, reach_rad + 1e-9, step_rad)
    X, Y, T = np.meshgrid(xy, xy, th, indexing="ij")
    return np.column_stack((X.ravel(), Y.ravel(), T.ravel()))


_CORRECTIONS = _correction_grid()  # the grid _match_old_hits scores, made once


_warmed = False  # warm_kernels has run in this process


def warm_kernels() -> None:
    """Load every compiled kernel that a stream calls from Python, once per process, by running a
    small throwaway memory through what a long run meets: frames through both layers in one call
    and with their share of replay, odometry frames (the layers stepped one by one, the
    localizer's appearance products, loop closure), `localize`, moved and removed places, a
    replay to the end, and a replay that goes on after its first call. numba loads a kernel (from
    its cache, or compiles it) on its first call; without this, a first use deep in a run (the
    first replay that goes on in a call of its own, after an edge row filled, at frame 4,365 of
    the Freiburg seq1-3 stream) stalled that frame by 30-40 ms. `Memory` calls it when it builds compiled
    layers, so the first frame pays for all of it. The user's memory is not touched."""
    global _warmed, REPLAY_SLOTS
    if _warmed:
        return
    _warmed = True
    rng = np.random.default_rng(0)
    reserved, REPLAY_SLOTS = REPLAY_SLOTS, 1  # so that a replay call runs out of region slots
    try:
        feats = rng.normal(size=(40, 8))
        plain = Memory(MemoryParams(replay="off"))  # frames with no replay owed
        for i in range(4):
            plain.observe(feats[i], np.array([0.3 * i, 0.0]), label="a")
        mem = Memory(MemoryParams(batch_size=2))
        for i in range(24):  # labels that change often, so that replay adds regions
            mem.observe(feats[i], np.array([0.3 * i, 0.0]), label="ab"[(i // 2) % 2])
        mem.localize(feats[3], np.array([0.9, 0.0]))
        for i in range(24, 40):  # odometry: the unfused step, appearance, loop closure
            mem.observe(feats[i - 24], np.array([0.3 * (i - 24), 0.05]), heading=0.0, odometry=True,
                        label="ab"[(i // 2) % 2])
        ep = mem.episodic
        live = ep.live_slots()
        ep.move_places(live[:2], ep.positions(live[:2]) + 0.1)
        ep.has_edge(int(live[0]), int(live[1]))
        ep.remove(int(live[2]))
        mem.replay()
    finally:
        REPLAY_SLOTS = reserved


@dataclass(frozen=True)
class CompiledPaths:
    """Which fused paths of the compiled engines a memory takes. Each is on by default; off, the
    memory takes the plainer path the tests hold the fused one against (the same map).

    fuse_layers: a live frame steps both layers in one call (`_kernels.frame`) where nothing moves
    a place between the two steps; off, one call a layer.
    fold_replay: the frame's share of the owed replay in that same call (`_kernels.frame_replay`);
    off, fed after the frame in calls of its own.
    queue_compiled: the recent schedule's replay queued at the end of a mini-batch in one compiled
    call (`_kernels.queue_owed`); off, queued in Python.
    direct_calls: the frame kernels called through their entry points rather than their
    dispatchers (which type every argument on every call).
    """

    fuse_layers: bool = True
    fold_replay: bool = True
    queue_compiled: bool = True
    direct_calls: bool = True


class Memory:
    """Lifelong topological memory of places (EPMN) and labelled regions (SMN).

    Feed frames with `observe` (learning) or `localize` (no learning). Parameters are fixed at
    construction; learned state carries a trailing underscore.
    """

    def __init__(self, params: MemoryParams | None = None, seed: int = 0, paths: CompiledPaths | None = None):
        params = MemoryParams() if params is None else params
        if not isinstance(params, MemoryParams):
            raise ValueError(f"params must be a MemoryParams, got {type(params).__name__}")
        params.validate()
        if not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
        paths = CompiledPaths() if paths is None else paths
        if not isinstance(paths, CompiledPaths):
            raise ValueError(f"paths must be a CompiledPaths, got {type(paths).__name__}")
        self.params = params
        self.paths = paths
        self.seed = int(seed)
        self.rng_ = np.random.Generator(np.random.PCG64(self.seed))
        self.labels_ = LabelSet()
        self.episodic: EpisodicLayer | None = None
        self.semantic: SemanticLayer | None = None
        self.n_frames_ = 0
        self.recent_: list[int] = []  # EPMN winners of the current mini-batch (slots)
        # the replay owed (`_queue_replay`), oldest first, one entry an input from `_owed_head` on:
        # the EPMN node's id, the slot it was queued at (an input whose slot no longer holds its
        # id was pruned since and is skipped), True where a sequence starts, True where the input
        # goes through the EPMN's learning (False: to the SMN alone, replay_random_layers). Read
        # as lists through `pending_` and `pending_semantic_`.
        self._owed_ids = np.zeros(0, dtype=np.int64)
        self._owed_slots = np.zeros(0, dtype=np.int64)
        self._owed_first = np.zeros(0, dtype=np.bool_)
        self._owed_through = np.zeros(0, dtype=np.bool_)
        self._owed_head = 0
        self._saved_k = (np.empty(0), np.empty(0))  # scratch of the compiled replay (_recurrence_buffers)
        self._kept_slots = None  # _region_slots' last slots for new regions, and what they were taken from
        # the frame kernels' entry points for this memory's argument types (`_direct_call`)
        self._direct: dict = {}
        self._frame_kept = None  # _frame_ref's object, and what it was built from
        self.last_time_: float | None = None
        self.last_position_: np.ndarray | None = None
        self.last_heading_ = 0.0
        # odometry input (observe/localize with odometry=True): the belief over the robot's pose
        self.localizer_ = Localizer(params.localizer, seed=self.seed)
        self.views_ = ViewMemory(params.localizer.view_bins, params.localizer.view_rate)  # views by heading (camera only)
        self.last_odometry_: np.ndarray | None = None  # the previous frame's odometry pose
        self.start_: str | np.ndarray = "odometry"  # how the next run starts: see relocalize()
        self.graph_ = PlaceGraph(params.localizer)  # places learned from odometry, for loop closure
        # the wheel odometry corrected by laser scan matching, where frames bring scans
        self.scan_ = scan_odometry(params.localizer)
        # the laser's hits at the poses the memory learned its frames at: the localizer's field
        lp = params.localizer
        self.field_ = HitGrid(lp.field_res_m, lp.field_max_m) if lp.laser_field else None
        self.n_closures_ = 0
        # where the map was learned (the CLI sets it: source spec, world seed), so that a later run
        # of a simulated world localizes in the same one; None: not recorded
        self.world_: dict | None = None
        self.n_hit_matches_ = 0  # mapping: frames whose pose the old laser hits corrected
        self.odo_fix_: np.ndarray | None = None  # their correction of the odometry: fixed = fix o odometry
        self.raw_odometry_: np.ndarray | None = None  # the last frame's odometry before the fix
        # mapping: per banked scan keyframe (by the scan odometry's frame count), the map pose
        # relative to the odometry when it was made (map pose = T o odometry; `map_match_rebase`)
        self.bank_frames_: dict[int, np.ndarray] = {}
        self.new_banked_: list[int] = []
        self.scan_revisits_seen_ = 0  # the scan odometry's revisit count, and the frame it last grew
        self.scan_revisit_frame_ = -(1 << 30)
        # mapping from odometry: the dead-reckoned map-frame pose, the streak of frames that
        # recognized an old place (slot and position of the last), metres since the last match
        self.map_pose_ = np.zeros(3)
        self.streak_ = 0
        self.streak_last_: tuple[int, np.ndarray] | None = None
        self.since_match_m_ = 0.0
        self.pinned_ = -1  # id of the place the last snap pinned the pose to
        # the last place of the pose graph the robot entered, and the odometry when it did
        self.last_vouched_: tuple[int, np.ndarray, float] | None = None  # (id, odometry, heading offset) at entry
        # forgetting (params.forget, docs/lifelong.md): links found blocked (place id pairs a < b),
        # the place expected on the current passage and whether it won, the last pose estimate,
        # places removed so far, and removed places the pose graph still holds
        self.blocked_: set[tuple[int, int]] = set()
        self.expected_ = -1
        self.expected_won_ = False
        self.forget_pose_: np.ndarray | None = None
        self.n_forgotten_ = 0
        self.graph_dead_ = 0

    # ------------------------------------------------------------ input checks
    @property
    def n_features(self) -> int | None:
        return None if self.episodic is None else self.episodic.n_features

    def _check_frame(self, features, position, heading, time):
        """The frame's features and position checked: (g, norm, position), the unit features
        being g / norm. g is a C-contiguous writeable float64 array, the caller's own (then not
        written) or a fresh one (with norm 1.0): the type the frame kernels' entry points take."""
        fast = self._fast_frame(features, position)
        if (fast is not None and (heading is None or (isinstance(heading, float) and math.isfinite(heading)))
                and (time is None or (isinstance(time, float) and math.isfinite(time)))):
            return fast
        f = real_array(features, "features", "a 1-D array of numbers")
        if f.ndim != 1 or f.size == 0:
            raise ValueError(f"features must be a non-empty 1-D array, got shape {f.shape}")
        if self.n_features is not None and f.size != self.n_features:
            raise ValueError(f"features have length {f.size}, this memory was built on length {self.n_features}")
        if not np.isfinite(f).all():
            raise ValueError("features contain NaN or inf")
        if is_complex(position) or (isinstance(position, (list, tuple)) and any(is_complex(v) for v in position)):
            raise ValueError("position must be real numbers (x, y) in metres, got complex values")
        try:
            p = np.asarray(position, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"position must be two numbers (x, y) in metres, got {position!r}") from None
        if p.shape != (2,):
            raise ValueError(f"position must be two numbers (x, y) in metres, got shape {p.shape}")
        if not np.isfinite(p).all():
            raise ValueError("position contains NaN or inf")
        check_position(p)
        for name, v in (("heading", heading), ("time", time)):
            if v is not None and (isinstance(v, bool) or is_complex(v) or not isinstance(v, (int, float, np.number))
                                  or not math.isfinite(v)):
                raise ValueError(f"{name} must be a finite real number or None, got {v!r}")
        return np.array(unit_norm(f), order="C"), 1.0, p

    def _fast_frame(self, features, position):
        """The common frame (float64 arrays of the right shapes, finite, features neither huge nor
        tiny) checked in a few operations: (g, norm, position) as `_check_frame` gives them, the
        unit features g / norm exactly what the full checks return; or None for anything else
        (the full checks then decide)."""
        if (type(features) is not np.ndarray or features.dtype != _F64 or features.ndim != 1
                or type(position) is not np.ndarray or position.dtype != _F64 or position.shape != (2,)
                or features.size != self.n_features):
            return None
        # NaN for any NaN; compiled (one pass, no temporary) where the kernels are loaded, for a
        # C-contiguous writeable array (the type it is loaded for)
        k = _irkm._kernels
        carray = features.flags.carray  # (then typed as the entry point was taken for: float64, 1-D, C)
        peak = self._kernel_call("peak_abs", (features,)) if k is not None and carray else float(np.abs(features).max())
        if not (1e-150 < peak < 1e150):  # where unit_norm divides by the norm, sqrt(f . f); no inf
            return None
        x, y = position.tolist()
        if not (abs(x) <= MAX_POSITION_M and abs(y) <= MAX_POSITION_M):  # False for NaN
            return None
        norm = math.sqrt(float(features.dot(features)))
        # (the division waits for whoever needs the unit features: the frame kernels divide as
        # they copy them in, the same IEEE division)
        return (features, norm, position) if carray else (features / norm, 1.0, position)

    def _build(self, n_features: int) -> None:
        p = self.params
        self.episodic = EpisodicLayer(p.episodic, n_features, p.position_scale_m)
        sem_dim = n_features + 2
        sem_ctx = {"all": sem_dim, "features": n_features, "none": 0}[p.semantic.context]
        self.semantic = SemanticLayer(p.semantic, sem_dim, sem_ctx, low_dims=n_features)
        self.episodic.threads = self.semantic.threads = threads.resolve(p.threads)
        if self.episodic._compiled:
            warm_kernels()

    # ------------------------------------------------------------ frames
    @serialized
    def observe(self, features, position, heading=None, label=None, time=None, odometry: bool = False,
                laser=None) -> Estimate:
        """Learn one frame: features (any length, scaled to unit norm), position (x, y) metres,
        heading radians, label a place name, time seconds. Returns the estimate for this frame.

        With `odometry=True` the position and heading are the robot's odometry, which may drift
        and may live in any frame: only its increment since the last frame is used. The memory
        then learns at its own map-frame estimate (the localizer's), closes loops where the images
        recognize a known place, and corrects the places since the last confident match.
        `laser` (the frame's scan ranges, metres, beams evenly spaced over
        `LocalizerParams.laser_fov_deg`) first corrects the odometry by scan matching
        (topomem.slam.scanmatch) with `odometry=True`; with or without it, its returns join the map's
        grid of laser hits at the pose the frame is learned at (topomem.slam.scanfield), which the
        localizer weighs its hypotheses by."""
        g, norm, p = self._check_frame(features, position, heading, time)
        f = g / norm if odometry else None  # the unit features (see below where not odometry)
        if odometry and heading is None:
            raise ValueError("odometry input needs a heading: the increment is taken in the robot frame")
        # a label this memory knows was checked when it first came (and `check` costs 1 us a frame)
        known = self.labels_.index(label) if type(label) is str else -1
        if known < 0:
            LabelSet.check(label)
            if label is not None and len(self.labels_) >= self.params.max_labels:
                raise ValueError(f"this memory already holds {len(self.labels_)} distinct labels, its max_labels: "
                                 "a new label is refused (is a frame id or time part of the labels?)")
        if self.episodic is None and g.size > MAX_FEATURES:
            raise ValueError(f"features have length {g.size}; at most {MAX_FEATURES}")
        if time is not None:
            check_time_order(self.last_time_, time)
        scan = None if laser is None else check_laser(laser)
        if odometry:
            p, heading = self._scan_corrected(p, heading, scan)
            self.raw_odometry_ = np.array([p[0], p[1], float(heading)])
            if self.odo_fix_ is not None:  # the old laser hits' corrections so far (_match_old_hits)
                q = compose(self.odo_fix_, (p[0], p[1], float(heading)))
                p, heading = q[:2], float(q[2])
        if self.episodic is None:
            self._build(g.size)
        ep, sm = self.episodic, self.semantic
        z = -1
        if label is not None:
            z = known if known >= 0 else self.labels_.add(label)
            if z >= ep.n_label_columns or z >= sm.n_label_columns:
                ep.ensure_label_columns(z + 1)
                sm.ensure_label_columns(z + 1)
        t = self._frame_time(time)
        x, y = p.tolist()  # (p: two float64s)
        h = self._frame_heading(x, y, heading)
        if odometry:
            pose, conf, ok = self._dead_reckon(f, np.array((x, y, h)), scan)
            # a correction by old laser hits moved the odometry too (so that the pose graph's links,
            # which are odometry, agree with where the places are learned)
            p, h = self.last_odometry_[:2].copy(), float(self.last_odometry_[2])
            x, y = p.tolist()
        else:
            pose, conf, ok = np.array((x, y, h)), 1.0, True
        prev = ep.prev_winner_
        closing = odometry and self.params.localizer.loop_closure
        # both layers in one compiled call where nothing moves a place between their steps
        fused = self.paths.fuse_layers and not closing and ep._compiled and ep.n_seen_ >= 2 and sm.n_seen_ >= 2
        # this frame's share of the owed replay in the same call, where nothing the frame does
        # before the replay would read the layers after it (forgetting removes places first)
        owed = self._owed_head < self._owed_ids.size
        fold = self.paths.fold_replay and fused and owed and not self.params.forget.enabled
        place_xy = None
        # the driven action is measured in the odometry's own frame: increments are what it is good at
        if fused:  # (the compiled frame also counts the transitions and takes the driven link)
            odometer = ep.odometer_after(x, y)
            res, sres, region, own, place_xy, fed = self._step_layers(g, norm, pose, z, fold, (x, y, h, t, odometer))
            owed = owed and not fed
            if res.inserted:  # (the compiled frame wrote the viewing direction)
                ep.born(res.winner, self.n_frames_)
            ep.moved(x, y, h, t, odometer)
        else:  # f, z and the position are checked above
            if f is None:
                f = g / norm
            res, region, own = ep.step_checked(ep.encode(f, pose[:2]), z), None, None
            ep.see(res.winner, float(pose[2]), self.n_frames_, res.inserted)
            ep.record_motion(prev, res.winner, x, y, h, t)
        if scan is not None and self.field_ is not None:
            lp = self.params.localizer
            self.field_.add(pose, scan, self._beam_angles(scan.size), lp.laser_max_range_m, self.n_frames_)
        if closing:
            self._close_loops(f, prev, res.winner, res.inserted, pose, np.array((x, y, h)))
        if not fused:
            sres = sm.step_checked(ep.state_[res.winner, : ep.dim], z)
        self.views_.learn_one(res.winner, int(ep.ids_[res.winner]), g, float(pose[2]))
        self.n_frames_ += 1
        self.last_time_, self.last_position_, self.last_heading_ = t, p, h
        self.recent_.append(res.winner)
        est = self._estimate(res.winner, res.activity, sres.winner, sres.activity, res.inserted, pose, conf, ok,
                             region, own, place_xy)
        if self.params.forget.enabled or self.blocked_:
            # with the EPMN's label test (LayerParams.rho_label): the place this frame's label
            # contradicted, so that a new place was made instead, takes contradiction_misses misses
            test = ep.params.rho_label > 0 and res.inserted and z >= 0 and res.best != res.winner
            own = ep.label_of(res.best) if test else -1
            self._forget_step(prev, res.winner, pose, conf, ok, res.best if own not in (-1, z) else -1)
        if owed and self._owed_head < self._owed_ids.size:  # (not fed by this frame's compiled call)
            self._replay_some(self._replay_quota())
        if self.n_frames_ % self.params.batch_size == 0:
            self._queue_replay()
            if self.params.replay_budget < 0:
                self._replay_some(None)
            self.prune()
        return est

    @serialized
    def localize(self, features, position, heading=None, odometry: bool = False, laser=None) -> Estimate:
        """The estimate for a frame without learning; the recurrent context keeps running.
        With `odometry=True` the position and heading are odometry (see `observe`, also for
        `laser`): the localizer tracks the robot on the map from the odometry increments and the
        images."""
        if self.episodic is None or self.episodic.n_nodes == 0:
            raise ValueError("this memory is empty: observe frames before localizing")
        g, norm, p = self._check_frame(features, position, heading, None)
        f = g / norm
        scan = check_laser(laser)
        if odometry:
            if heading is None:
                raise ValueError("odometry input needs a heading: the increment is taken in the robot frame")
            p, heading = self._scan_corrected(p, heading, scan)
            pose, conf, ok = self._track(f, np.array([p[0], p[1], float(heading)]), scan)
        else:
            pose, conf, ok = np.array([p[0], p[1], 0.0 if heading is None else float(heading)]), 1.0, True
        ep, sm = self.episodic, self.semantic
        res = ep.step(ep.encode(f, pose[:2]), learn=False)
        sres = sm.step(ep.weights_[res.winner].copy(), learn=False)
        return self._estimate(res.winner, res.activity, sres.winner, sres.activity, False, pose, conf, ok)

    @serialized
    def reset_context(self) -> None:
        """Start the recurrence afresh (C = 0, every K = 1), as for a new run. A run fed as
        odometry then starts where its first odometry pose says (its frame is the map frame);
        call `relocalize` after this for a start anywhere else."""
        if self.episodic is not None:
            self.episodic.reset_context()
            self.semantic.reset_context()
            self.episodic.break_motion()
        self.last_position_ = None
        self.last_time_ = None
        self.last_odometry_ = None
        self.last_vouched_ = None
        self.odo_fix_ = None  # a new run's odometry: the old corrections do not apply
        self.bank_frames_ = {}
        self.start_ = "odometry"
        if self.scan_ is not None:
            self.scan_.reset()
            self.scan_revisits_seen_ = self.scan_.revisits_

    @serialized
    def relocalize(self, pose=None) -> None:
        """Restart the belief over the robot's pose. With `pose` (x, y, heading in the map frame)
        the next odometry frame is taken to be there; with None the robot may be anywhere on the
        map (a kidnapped robot): the belief starts uniform and converges from what it sees."""
        if pose is not None:
            q = np.asarray(pose, dtype=np.float64)
            if q.shape != (3,) or not np.all(np.isfinite(q)):
                raise ValueError(f"pose must be three finite numbers (x, y, heading), got {pose!r}")
            self.start_ = q.copy()
        else:
            self.start_ = "unknown"
        self.last_odometry_ = None
        self.last_vouched_ = None
        self.odo_fix_ = None
        self.bank_frames_ = {}
        if self.scan_ is not None:
            self.scan_.reset()
        if self.episodic is not None:
            self.episodic.break_motion()

    # ------------------------------------------------------------ the localizer
    def _scan_corrected(self, p: np.ndarray, heading: float, scan) -> tuple[np.ndarray, float]:
        """The odometry pose corrected by scan matching (the wheels alone without scans, or with
        `LocalizerParams.scan_odometry` off)."""
        if self.scan_ is None:
            return p, heading
        so = self.scan_
        banked = so.bank_frames.size
        q = so.update((p[0], p[1], float(heading)), scan)
        self.new_banked_ = so.bank_frames[banked:].tolist()
        return q[:2], float(q[2])

    def _dead_reckon(self, f: np.ndarray, odo: np.ndarray, scan: np.ndarray | None = None) -> tuple[np.ndarray, float, bool]:
        """Mapping from odometry: the map-frame pose is the last one moved by the odometry
        increment, and snaps to an old place when `closure_frames` frames in a row recognize old
        places near it (cosine >= closure_cos, within search_m, each the same place as the last,
        joined to it or its temporal successor, spaced as the odometry moved).
        The snap makes the next link contradict the stored positions, which closes the loop in
        the pose graph (`_close_loops`). The particle belief is not used here: while the map is
        being made, the places around the robot are its own odometry, and aliased views elsewhere
        would pull it away (measured: docs/localization.md)."""
        lp = self.params.localizer
        if self.last_odometry_ is None:
            self.map_pose_ = (odo if isinstance(self.start_, str) else self.start_).copy()
            self.streak_, self.streak_last_ = 0, None
        else:
            inc = relative_pose(self.last_odometry_, odo)
            self.map_pose_ = compose(self.map_pose_, inc)
            self.since_match_m_ += math.hypot(inc[0], inc[1])
        self.last_odometry_ = odo
        ep = self.episodic
        match = -1
        best_cos = -np.inf
        if ep is not None and ep.n_nodes and lp.loop_closure:
            cos = ep.appearance(f)
            cos[ep.born_[: ep.high_] > self.n_frames_ - lp.young_frames] = -np.inf
            d2 = ep.sq_distances(self.map_pose_)
            cos[d2 > lp.search_m**2] = -np.inf
            j = int(np.argmax(cos))
            best_cos = float(cos[j])
            if cos[j] >= lp.closure_cos:
                match = j
        if self.scan_ is not None and self.scan_.revisits_ != self.scan_revisits_seen_:
            self.scan_revisits_seen_, self.scan_revisit_frame_ = self.scan_.revisits_, self.n_frames_
            t = self.bank_frames_.get(self.scan_.revisited_) if lp.map_match_rebase else None
            if t is not None:
                # back on a keyframe banked long ago: the robot is where it was then, so the map
                # pose stands to the odometry as it stood then (what the old hits' corrections and
                # snaps did since was done elsewhere, and the places here were learned then)
                self.map_pose_ = compose(t, self.raw_odometry_)
        # the old hits correct where nothing else can: not where the view recognizes an old place
        # (a loop closes there) nor where the scan odometry has lately re-anchored on a banked scan
        # (ground driven the same way: measured on the office, matching there too fought both)
        recent = self.n_frames_ - self.scan_revisit_frame_ < lp.map_match_age
        if lp.map_match_unanchored and self.scan_ is not None and not recent:
            recent = self.scan_.anchored()
        if scan is not None and best_cos < lp.closure_cos and not recent:
            c = self._match_old_hits(scan)
            if c is not None:
                # the correction, relative to the pose, applies to the map pose and the odometry alike
                self.map_pose_ = compose(self.map_pose_, c)
                self.last_odometry_ = compose(odo, c)
                self.odo_fix_ = compose(self.last_odometry_, relative_pose(self.raw_odometry_, (0.0, 0.0, 0.0)))
        if match < 0:
            self.streak_, self.streak_last_ = 0, None
        else:
            xy = ep.positions(match)
            consistent = False
            if self.streak_last_ is not None:
                last, last_xy = self.streak_last_
                # a revisit follows the places in the order the map knows: the same place, one it
                # is joined to, or its temporal successor; aliased views elsewhere seldom do
                follows = (match == last or ep.has_edge(last, match) or ep.trans_.get(last, match) is not None
                           or ep.trans_.get(match, last) is not None)
                consistent = follows and abs(math.dist(xy, last_xy) - math.hypot(*inc[:2])) <= lp.closure_spacing_m
            self.streak_ = self.streak_ + 1 if consistent else 1
            self.streak_last_ = (match, xy.copy())
            # how far odometry can have drifted from this place since it was made bounds the jump
            # (scan-matched odometry drifts far less than the wheels)
            driven = ep.odometer_m_ - ep.born_m_[match]
            scanned = self.scan_ is not None and self.scan_.scanned
            rate = lp.closure_rate_scan if scanned else lp.closure_rate
            plausible = math.dist(xy, self.map_pose_[:2]) <= lp.closure_base_m + rate * driven
            if self.streak_ >= lp.closure_frames and not plausible:
                self.streak_, self.streak_last_ = 0, None
            elif self.streak_ >= lp.closure_frames and not (int(ep.ids_[match]) == self.pinned_
                                                             and self.since_match_m_ < lp.repin_m):
                # (a place the pose was pinned to on this passage already leaves it to the odometry:
                # re-pinning on every frame the robot still recognizes it would hold the pose there
                # while the robot drives on)
                # wheel headings drift too: take the place's viewing direction where it has a clear
                # one. A scan-matched heading is better than any place's view (a running mean of the
                # directions it was seen from): measured on the office, 5 laps, taking the view made
                # lap 5 / lap 2 = 1.108 places and map ATE 0.18 m, keeping the heading 1.018 and 0.11 m
                v = ep.view_[match]
                h = self.map_pose_[2]
                if not scanned and v @ v > 0.5:
                    h = math.atan2(v[1], v[0])
                self.map_pose_ = np.array([xy[0], xy[1], h])
                self.since_match_m_ = 0.0
                self.pinned_ = int(ep.ids_[match])
        if lp.map_match_rebase:
            for frame in self.new_banked_:
                self.bank_frames_[int(frame)] = compose(self.map_pose_, relative_pose(self.raw_odometry_, (0.0, 0.0, 0.0)))
        self.new_banked_ = []
        conf = 1.0 / (1.0 + self.since_match_m_ / 10.0)
        return self.map_pose_.copy(), conf, True

    def _match_old_hits(self, scan: np.ndarray) -> np.ndarray | None:
        """Mapping: where the scan sees ground that frames long ago hit (the laser's hits more than
        `map_match_age` frames old), correct the dead-reckoned pose by matching the scan against
        them. A corridor revisited the other way shares no view with its first pass, but its walls
        are the same walls. The correction is the mean of a posterior over a grid of small
        corrections: the scan's fit to the old hits (the likelihood field, weight
        `map_match_weight`) times a Gaussian prior around no correction, so a direction the walls
        leave free (along a corridor) stays where the odometry put it."""
        lp, g = self.params.localizer, self.field_
        before = self.n_frames_ - lp.map_match_age
        if g is None or not lp.map_match or before <= 0 or not g.ready:
            return None
        pts = scan_points(scan, self._beam_angles(scan.size), lp.laser_max_range_m, lp.map_match_beams)
        if pts is None or pts.shape[0] < lp.map_match_beams // 2:
            return None
        grid = _CORRECTIONS
        base = self.map_pose_
        # ground driven the same way is the scan odometry's revisits' (and matching there fought
        # them); the walls of a corridor driven back are seen from the other side of the robot
        sectors = g.facing_away(float(base[2]), lp.map_match_turn_rad) if lp.map_match_turn_rad > 0 else None
        poses = np.column_stack((base[0] + grid[:, 0], base[1] + grid[:, 1], base[2] + grid[:, 2]))
        ll, _ = g.fit(poses, pts, lp.field_sigma_m, lp.map_match_rand, before, sectors)
        # the share of the scan that old hits explain at all: new ground is no evidence
        best = int(np.argmax(ll))
        near = g.distance_share(poses[best], pts, 2.0 * lp.field_sigma_m, before, sectors)
        if near < lp.map_match_overlap:
            return None
        logp = (lp.map_match_weight * ll - 0.5 * (grid[:, 0] ** 2 + grid[:, 1] ** 2) / lp.map_match_prior_m**2
                - 0.5 * grid[:, 2] ** 2 / lp.map_match_prior_rad**2)
        w = np.exp(logp - logp.max())
        w /= w.sum()
        d = w @ grid
        # one frame moves the pose a little at most: drift is slow, a wrong match must not throw it
        d[:2] *= min(1.0, lp.map_match_step_m / max(math.hypot(d[0], d[1]), 1e-12))
        d[2] = max(-lp.map_match_step_rad, min(lp.map_match_step_rad, d[2]))
        self.n_hit_matches_ += 1
        # as a motion in the robot's frame at the pose
        c, s_ = math.cos(base[2]), math.sin(base[2])
        return np.array([c * d[0] + s_ * d[1], -s_ * d[0] + c * d[1], d[2]])

    def _track(self, f: np.ndarray, odo: np.ndarray, scan: np.ndarray | None = None) -> tuple[np.ndarray, float, bool]:
        """One frame of the belief: predict by the odometry increment, correct by appearance (and
        by the laser's fit to the map's hits where the frame has a scan and the map has hits)."""
        loc = self.localizer_
        if self.last_odometry_ is None:
            if isinstance(self.start_, str) and self.start_ == "unknown":
                ep = self.episodic
                loc.start_unknown(ep.positions(ep.live_slots()) if ep is not None else np.zeros((0, 2)))
            else:
                loc.start_at(odo if isinstance(self.start_, str) else self.start_)
        else:
            loc.predict(relative_pose(self.last_odometry_, odo), self.scan_ is not None and self.scan_.scanned)
        self.last_odometry_ = odo
        pts = field = None
        if scan is not None and self.field_ is not None and self.field_.ready:
            lp = self.params.localizer
            pts = scan_points(scan, self._beam_angles(scan.size), lp.laser_max_range_m, lp.field_beams)
            field = self.field_
        extra = self.params.localizer.lost_candidates if (loc.lost_ and pts is not None) else 0
        loc.correct(self._candidates(f, None if loc.lost_ else loc.pose_, extra, views=scan is None), pts, field)
        return loc.estimate(self._place_near)

    def _place_near(self, xy, radius_m: float) -> bool:
        """Whether the map has a place within radius_m of xy (the localizer's track guard: the map
        knows what a robot there should see)."""
        ep = self.episodic
        if ep is None or ep.n_nodes == 0:
            return False
        if 0 <= self.params.localizer.index_min_places <= ep.n_nodes:  # the spatial index (slots_within)
            x, y = float(xy[0]), float(xy[1])
            s = ep.slots_within((x - radius_m, y - radius_m), (x + radius_m, y + radius_m))
            return bool(s.size) and bool(np.any(ep.sq_distances_of(xy, s) <= radius_m**2))
        d2 = ep.sq_distances(xy)
        return bool(np.any((d2 <= radius_m**2) & ep.alive_[: ep.high_]))

    def _beam_angles(self, n: int) -> np.ndarray:
        """The bearings of a scan's n beams over `laser_fov_deg` (geometry.beam_angles)."""
        return beam_angles(n, self.params.localizer.laser_fov_deg)

    def _close_loops(self, f: np.ndarray, prev: int, winner: int, inserted: bool, pose: np.ndarray,
                     odo: np.ndarray) -> None:
        """Keep the pose graph of places; re-solve it when a link closes a loop (contradicts the
        stored positions by more than closure_m) and move the places by the solution.

        Only a place the robot can vouch for joins the graph: one it just made, one of the current
        stretch (younger than young_frames), or an old place whose view matches the frame (cosine
        >= closure_cos). A drifted position alone may make an old place win; such a visit stays a
        driven action in the EPMN but never constrains the graph. Each factor is the odometry's
        motion from entering the last vouched place to entering this one (place to place, as the
        variables are places), once per pair of places, so the graph grows with the map only."""
        if winner == prev and not inserted:
            return
        ep, g, lp = self.episodic, self.graph_, self.params.localizer
        w = ep.weights_[winner, : ep.n_features]
        seen = float(w @ f) / max(float(np.linalg.norm(w)), 1e-12) >= lp.closure_cos
        if not (inserted or ep.born_[winner] > self.n_frames_ - lp.young_frames or seen):
            return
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
            # A place's variable keeps the heading of the robot when it joined the graph; the robot
            # may enter it later facing elsewhere. The factor is the robot's motion between the two
            # entries, turned into the places' own frames by the robot's heading at each entry.
            drive = relative_pose(lodo, odo)
            rel = compose((0.0, 0.0, turned), drive)  # from place a's frame ...
            rel[2] = wrap_angle(float(rel[2]) - (float(pose[2]) - g.heading(wid)))  # ... to place b's
            g.add_link(lid, wid, rel, math.hypot(drive[0], drive[1]))
            old = not inserted and ep.born_[winner] <= self.n_frames_ - lp.young_frames
            if old and lid in ep.id_to_slot_:
                a = (*ep.positions(ep.slot(lid)), g.heading(lid))
                closure = g.residual(a, ep.positions(winner), rel) > lp.closure_m
        if wid in g:
            self.last_vouched_ = (wid, odo.copy(), wrap_angle(float(pose[2]) - g.heading(wid)))
        moved = g.update(solve=closure)
        if closure:
            self.n_closures_ += 1
            self.bank_frames_ = {}  # the places moved: the map poses kept at the banked keyframes are stale
        live = [(ep.id_to_slot_[i], d) for i, d in moved.items() if i in ep.id_to_slot_]
        if live:
            slots = np.array([s for s, _ in live])
            d = np.array([d for _, d in live])
            ep.move_places(slots, ep.positions(slots) + d[:, :2])
            # the viewing directions turn with their places
            c, s_ = np.cos(d[:, 2]), np.sin(d[:, 2])
            v = ep.view_[slots]
            ep.view_[slots] = np.column_stack((c * v[:, 0] - s_ * v[:, 1], s_ * v[:, 0] + c * v[:, 1]))

    def _candidates(self, f: np.ndarray, near: np.ndarray | None, extra: int = 0, views: bool = False) -> Candidates | None:
        """The places that look most like this frame, and the places nearest the last estimate
        `near` (so that the tracked hypothesis is weighed by what its own surroundings look like
        even when aliased places elsewhere look better), and `extra` places drawn at random (a lost
        robot with a laser: the laser can tell a place that looks only fair, and the camera alone
        would never propose it)."""
        ep = self.episodic
        if ep is None or ep.n_nodes == 0:
            return None
        lp = self.params.localizer
        if near is not None and not extra and 0 <= lp.index_min_places <= ep.n_nodes \
                and self.localizer_.frames_ % lp.global_every != 0:
            cand = self._indexed_candidates(f, near, views)
            if cand is not None:
                return cand
        cos = ep.appearance(f)
        # camera only (`views`): each place by its views in the heading sectors it was seen in
        cos, rows = self.views_.appearance(f, ep.ids_[: cos.size], cos) if views else (cos, None)
        k = min(lp.candidates, cos.size)
        top = np.argpartition(-cos, k - 1)[:k]
        if near is not None and lp.local_candidates:
            d2 = ep.sq_distances(near)
            d2[~np.isfinite(cos)] = np.inf
            m = min(lp.local_candidates, d2.size)
            top = np.union1d(top, np.argpartition(d2, m - 1)[:m])
        if extra:
            live = np.flatnonzero(np.isfinite(cos))
            top = np.union1d(top, self.localizer_.rng_.choice(live, size=min(extra, live.size), replace=False))
        top = top[np.isfinite(cos[top])]
        if top.size == 0:
            return None
        # absolute, not relative to the best: a poor best match is no evidence (new ground, or aliasing)
        return Candidates(*self.views_.candidates(None if rows is None else rows[top], ep.positions(top), ep.view_[top],
                                                  cos[top], self.views_.directions(top), lp.appearance_kappa))

    def _indexed_candidates(self, f: np.ndarray, near: np.ndarray, views: bool = False) -> Candidates | None:
        """`_candidates` of a tracking belief on a large map (LocalizerParams.index_min_places)
        from a spatial index over the places (`EpisodicLayer.slots_within`): the places within
        index_radius_m of the box of the hypotheses, the best-looking of them and the nearest to
        the estimate `near`; appearance computed for those only. None when no place is there (the
        caller offers every place)."""
        ep, lp = self.episodic, self.params.localizer
        pts = self.localizer_.particles_
        r = lp.index_radius_m
        slots = ep.slots_within(pts[:, :2].min(0) - r, pts[:, :2].max(0) + r)
        if slots.size == 0:
            return None
        cos = ep.appearance_of(f, slots)
        cos, rows = self.views_.appearance(f, ep.ids_[slots], cos, slots) if views else (cos, None)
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
        return Candidates(*self.views_.candidates(None if rows is None else rows[top], ep.positions(s), ep.view_[s],
                                                  cos[top], self.views_.directions(s), lp.appearance_kappa))

    def _frame_time(self, time) -> float:
        if time is not None:
            return float(time)
        if self.last_time_ is None:
            return 0.0
        return self.last_time_ + self.params.frame_interval_s

    def _frame_heading(self, x: float, y: float, heading) -> float:
        if heading is not None:
            return float(heading)
        # No compass: take the direction of motion, and keep the last one while standing still.
        last = self.last_position_
        if last is not None:
            lx, ly = last.tolist()
            dx, dy = x - lx, y - ly  # (p - last, as floats)
            if math.hypot(dx, dy) > 1e-3:
                return math.atan2(dy, dx)
        return self.last_heading_

    def _step_layers(self, g: np.ndarray, norm: float, pose: np.ndarray, z: int, fold: bool, motion: tuple):
        """A live frame's steps of both layers in one call of `_kernels.frame` (what `step_checked`
        of the EPMN on the encoded frame, then of the SMN on its winner's weight, do, the EPMN
        winner's viewing direction, `EpisodicLayer.see`, at the pose's heading, and the driven
        link, `EpisodicLayer.record_motion`, at `motion`: the odometry's x, y, heading, the time and
        the odometer after this frame, which the caller then records, `EpisodicLayer.moved`); with `fold`,
        of `_kernels.frame_replay`, which also feeds this frame's share of the owed replay (`_replay_quota`
        inputs, None: all), as `_replay_some` would after the frame. Returns (EPMN StepResult, SMN
        StepResult, the SMN winner's label column, the EPMN winner's agreed label column, the EPMN
        winner's position before the replay or None, whether this frame's replay was fed); the two
        columns as `_estimate` takes them."""
        ep, sm = self.episodic, self.semantic
        e_new, s_new = ep.new_slot(), sm.new_slot()
        e_prev, s_prev = ep.prev_winner_, sm.prev_winner_
        scale = ep.position_scale_m
        if fold:  # (before the layers' refs are taken: room for the new regions may grow the SMN)
            new_slots = self._region_slots(REPLAY_SLOTS + 1)  # [0] is s_new
            saved_e, saved_s = self._saved_k
            if saved_e.size <= ep.high_ or saved_s.size <= sm.high_:
                saved_e, saved_s = self._recurrence_buffers(ep.high_ + 1, sm.high_ + 1)
        px, py, heading = pose.tolist()
        live = (self._frame_ref(), g, norm, px, py, scale, z, self.params.label_margin, e_new, e_prev, ep.high_, s_new,
                s_prev, sm.high_, ep._zero, ep._mirror, ep._bound, sm._bound, heading) + motion
        if not fold:
            out = self._kernel_call("frame", live)
            if out[18]:
                self._pairs_room()
            xy = np.array([out[16] * scale, out[17] * scale])  # as EpisodicLayer.positions
            return (ep.stepped(e_prev, out[:7], True, True, True), sm.stepped(s_prev, out[7:14], True, True, True),
                    out[14], out[15], xy, False)
        p = self.params
        out = self._kernel_call("frame_replay", live + (
            self._owed_ids, self._owed_slots, self._owed_first, self._owed_through, self._owed_head, self.n_frames_ + 1,
            p.batch_size, p.replay_budget, saved_e, saved_s, ep.ids_, p.replay_semantic_insertion, new_slots))
        if out[18]:
            self._pairs_room()
        res, sres = ep.stepped(e_prev, out[:7], True, True, True), sm.stepped(s_prev, out[7:14], True, True, True)
        xy = np.array([out[16] * scale, out[17] * scale])  # as EpisodicLayer.positions
        end = out[24]
        if out[26]:  # (the common case: the replay fed its inputs to the end, nothing to adopt or widen)
            self._owed_head = end
            return res, sres, out[14], out[15], xy, True
        used0 = out[25]
        if end == self._owed_head:  # the live step filled an edge row: the replay follows the widening
            return res, sres, out[14], out[15], xy, False
        n_e0, n_s0 = ep.high_, sm.high_  # the recurrence the kernel kept (before the replay's regions)
        i, e_prev, s_prev = self._replayed(out[19:24], new_slots, used0)
        if i < end:
            self._replay_from(self._owed_head, i, end, e_prev, s_prev, False, saved_e, saved_s, n_e0, n_s0)
        self._owed_head = end
        ep.prev_winner_, sm.prev_winner_ = res.winner, sres.winner
        return res, sres, out[14], out[15], xy, True

    def _frame_ref(self):
        """The `_kernels.FrameRef` the frame kernels take: both layers' `kernel_ref`, their temporal
        counts' and the EPMN's driven links' `PairsRef`s, the EPMN's input buffer, viewing
        directions and anchor. Kept while the layers keep their `kernel_args` tuples and their
        pairs their compiled objects (a replaced array drops one of them; `check_consistency`
        checks that the kept object holds the layers' arrays)."""
        ep, sm = self.episodic, self.semantic
        k = self._frame_kept
        if (k is None or ep._args is not k[0] or sm._args is not k[1] or ep.trans_._ref is not k[2]
                or sm.trans_._ref is not k[3] or ep.drives_._ref is not k[4]):
            E, S = ep.kernel_ref(), sm.kernel_ref()
            ET, ST, ED = ep.pairs_ref(), sm.pairs_ref(), ep.drives_ref()
            F = _irkm._kernels.frame_ref(E, S, ET, ST, ED, ep._input, ep.view_, ep.anchor)
            k = self._frame_kept = (ep._args, sm._args, ET, ST, ED, F)
        return k[5]

    def _check_frame_ref(self) -> None:
        """The `FrameRef` the next frame takes (`_frame_ref`: the kept one, or one built again)
        holds the layers' own arrays. Only where the frame kernels have run (one is kept)."""
        if self._frame_kept is None:
            return
        ep, sm = self.episodic, self.semantic
        e, s, et, st, ed, x, view, anchor = _irkm._kernels.frame_arrays(self._frame_ref())
        mine = (ep._fresh_kernel_args(), sm._fresh_kernel_args(), ep.trans_.fields(), sm.trans_.fields(),
                ep.drives_.fields())
        for held, have in zip((e, s, et, st, ed), mine):
            assert all(a is b for a, b in zip(held, have) if isinstance(b, np.ndarray)), "kept frame object holds other arrays"
        assert x is ep._input and view is ep.view_ and anchor is ep.anchor, "kept frame object holds other arrays"

    def _pairs_room(self) -> None:
        """A free entry again in every row of the layers' pairs (the compiled frame filled one)."""
        self.episodic.trans_.keep_room()
        self.semantic.trans_.keep_room()
        self.episodic.drives_.keep_room()

    def _kernel_call(self, name: str, args: tuple):
        """The compiled kernel `name` (a frame kernel, the features' peak, the replay queue) called on `args`, through
        the entry point kept for this memory (`_direct_call`)."""
        call = self._direct.get(name)
        if call is None:
            call = self._direct_call(name, args)
        return call(*args)

    def _direct_call(self, name: str, args: tuple):
        """`_kernels.direct` for the compiled kernel `name` on these arguments (the first frame's),
        kept for this memory's later frames: their argument types are the same (the layers' arrays
        keep their dtypes and layouts, `_check_frame` gives C-contiguous writeable features). Where
        `CompiledPaths.direct_calls` is off, the dispatcher itself."""
        fn = getattr(_irkm._kernels, name)
        if not self.paths.direct_calls:
            return fn
        call = _irkm._kernels.direct(fn, args)
        if call is not fn:  # (none compiled for these types yet: the dispatcher compiles it now)
            self._direct[name] = call
        return call

    def __getstate__(self):  # (copy, pickle) the entry points are this process's machine code
        state = self.__dict__.copy()
        state["_direct"] = {}
        state["_frame_kept"] = None
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self.__dict__.setdefault("_direct", {})  # (a memory pickled before the entry points)
        self._frame_kept = None

    def _estimate(self, e: int, ea: float, s: int, sa: float, inserted: bool, pose: np.ndarray,
                  confidence: float, localized: bool, region_col: int | None = None,
                  own: int | None = None, place_xy: np.ndarray | None = None) -> Estimate:
        """The frame's estimate; `region_col` and `own` (label columns, -1 for none) and the place's
        position `place_xy` where the compiled frame has already read them (`_step_layers`)."""
        ep, sm = self.episodic, self.semantic
        region = self.labels_.name(sm.label_of(s) if region_col is None else region_col)
        # the place's own label where its frames agree on it; where they are split (a door line
        # through it, a room renamed since) the region decides
        if own is None:
            own = ep.agreed_label(e, self.params.label_margin)
        return Estimate._made({
            "pose": pose,
            "confidence": float(confidence),
            "localized": bool(localized),
            "episodic_node": ep.ids_.item(e),
            "semantic_node": sm.ids_.item(s),
            "label": region if own < 0 else self.labels_.name(own),
            "region_label": region,
            "position": ep.positions(e) if place_xy is None else place_xy,  # a new array already
            "activity": ea,
            "semantic_activity": sa,
            "inserted": inserted,
        })

    # ------------------------------------------------------------ consolidation
    def replay_starts(self) -> list[int]:
        """EPMN slots whose sequences the next replay feeds, by the configured schedule."""
        recent, drawn = self._replay_starts()
        return recent + drawn

    def _replay_starts(self) -> tuple[list[int], list[int]]:
        """The next replay's start slots: (every node or the last mini-batch's winners, the
        random extra starts of the recent schedule)."""
        ep = self.episodic
        if ep is None or self.params.replay == "off":
            return [], []
        if self.params.replay == "paper":
            return [int(s) for s in ep.live_slots()], []
        starts = list(dict.fromkeys(s for s in self.recent_ if ep.alive_[s]))
        return starts, self._drawn_starts().tolist()

    def _drawn_starts(self) -> np.ndarray:
        """The recent schedule's random extra start slots (int64), drawn from the seeded RNG."""
        ep = self.episodic
        k = min(self.params.replay_random, ep.n_nodes)
        return draw_live(self.rng_, ep.alive_, ep.high_, k) if k else _NO_SLOTS

    def replay(self) -> int:
        """Eq. 17-18: feed remembered sequences to both layers (learning on, insertion off): what
        earlier mini-batches still owe, then the current one's. Call it when the input stops.
        The live recurrent state is restored afterwards. Returns the number of inputs replayed."""
        if self.episodic is None:
            return 0
        self._queue_replay()
        return self._replay_some(None)

    def _queue_replay(self) -> None:
        """Owe the replay of the mini-batch that just ended: its sequences join `pending_`. The
        recent schedule on the compiled engines queues them in one compiled call
        (`_kernels.queue_owed`, with `CompiledPaths.queue_compiled`); the code below is its reference."""
        ep, p = self.episodic, self.params
        depth = p.replay_depth
        drawn_depth = depth if p.replay_random_depth < 0 else p.replay_random_depth
        drawn_alone = p.replay_random_layers == "semantic"  # (drawn sequences feed the SMN alone)
        if self.paths.queue_compiled and p.replay == "recent" and ep is not None and ep._compiled:
            drawn = self._drawn_starts()
            recent = np.array(self.recent_, dtype=np.int64)
            self.recent_ = []
            if ep.n_nodes < 2:
                return
            out = self._kernel_call("queue_owed", (
                recent, ep.alive_, ep.succ_slots_, ep.ids_, depth, drawn, drawn_depth, drawn_alone, self._owed_ids,
                self._owed_slots, self._owed_first, self._owed_through, self._owed_head))
            if out[4]:
                self._owed_ids, self._owed_slots, self._owed_first, self._owed_through = out[:4]
                self._owed_head = 0
            return
        recent, drawn = self._replay_starts()
        self.recent_ = []
        if ep.n_nodes < 2:  # one place: nothing to consolidate, and no region to add
            return
        if not recent and not drawn:
            return
        flat, lengths = ep.replay_sequences(recent, depth)
        ep.replay_sequences(drawn, drawn_depth, flat, lengths)
        alone = [False] * len(recent) + [drawn_alone] * len(drawn)
        slots = np.array(flat, dtype=np.int64)
        self._owe(ep.ids_[slots], slots, lengths, alone)

    def _owe(self, ids: np.ndarray, slots: np.ndarray, lengths: list[int], alone: list[bool]) -> None:
        """Append sequences (flat `ids` and `slots`, their `lengths`, and per sequence whether it
        feeds the SMN alone) to the replay owed."""
        n_seq = np.array(lengths, dtype=np.int64)  # (every sequence holds its start: lengths >= 1)
        first_a = np.zeros(int(n_seq.sum()), dtype=np.bool_)
        first_a[np.cumsum(n_seq) - n_seq] = True
        through_a = np.repeat(~np.array(alone, dtype=np.bool_), n_seq)
        h = self._owed_head
        ids, slots = ids.astype(np.int64, copy=False), slots.astype(np.int64, copy=False)
        if h >= self._owed_ids.size:  # (the common case: nothing is still owed)
            self._owed_ids, self._owed_slots = ids, slots
            self._owed_first, self._owed_through = first_a, through_a
        else:
            self._owed_ids = np.concatenate((self._owed_ids[h:], ids))
            self._owed_slots = np.concatenate((self._owed_slots[h:], slots))
            self._owed_first = np.concatenate((self._owed_first[h:], first_a))
            self._owed_through = np.concatenate((self._owed_through[h:], through_a))
        self._owed_head = 0

    @property
    def pending_(self) -> list[list[int]]:
        """The replay sequences owed, as EPMN node ids, oldest first."""
        h = self._owed_head
        ids = self._owed_ids[h:]
        if not ids.size:
            return []
        return [seq.tolist() for seq in np.split(ids, np.flatnonzero(self._owed_first[h:])[1:])]

    @property
    def pending_semantic_(self) -> list[bool]:
        """Per owed sequence: True where it feeds the SMN alone (MemoryParams.replay_random_layers)."""
        h = self._owed_head
        return (~self._owed_through[h:][self._owed_first[h:]]).tolist()

    def set_pending(self, seqs: list[list[int]], alone: list[bool]) -> None:
        """Replace the replay owed by these sequences of EPMN node ids (a loaded map's; empty ones
        are dropped), with per sequence whether it feeds the SMN alone."""
        if len(seqs) != len(alone):
            raise ValueError(f"{len(seqs)} owed sequences but {len(alone)} flags of their layers")
        keep = [(list(seq), bool(a)) for seq, a in zip(seqs, alone) if len(seq)]
        lookup = self.episodic.id_to_slot_ if self.episodic is not None else {}
        ids = np.array([int(i) for seq, _ in keep for i in seq], dtype=np.int64)
        slots = np.array([lookup.get(int(i), -1) for i in ids.tolist()], dtype=np.int64)
        self._owed_head = self._owed_ids.size  # nothing owed before these
        self._owe(ids, slots, [len(seq) for seq, _ in keep], [a for _, a in keep])

    def _replay_quota(self, frames: int | None = None) -> int | None:
        """Replay inputs for this frame (`_schedule.replay_quota`; None: all that is owed).
        `frames`: the frames learned once this one is counted (default: n_frames_, counted already)."""
        p = self.params
        q = replay_quota(self.n_frames_ if frames is None else frames, p.batch_size,
                         self._owed_ids.size - self._owed_head, p.replay_budget)
        return None if q < 0 else q

    def _replay_some(self, budget: int | None) -> int:
        """Feed whole pending sequences, oldest first, up to `budget` inputs (at least one sequence;
        None: all). Nodes pruned since a sequence was queued are skipped. Returns inputs fed."""
        ep, sm = self.episodic, self.semantic
        if self._owed_head >= self._owed_ids.size:
            return 0
        if ep._compiled and ep.n_seen_ >= 2 and sm.n_seen_ >= 2:
            return self._feed_compiled(-1 if budget is None else budget)
        # the reference: the same sequences, fed input by input
        ids, first, through = self._owed_ids, self._owed_first, self._owed_through
        n, pos, fed = ids.size, self._owed_head, 0
        seqs, alone = [], []
        while pos < n:
            q = pos + 1
            while q < n and not first[q]:
                q += 1
            if budget is not None and fed > 0 and fed + (q - pos) > budget:
                break
            seq = [ep.id_to_slot_.get(i) for i in ids[pos:q].tolist()]
            seqs.append(seq)
            alone.append(not through[pos])
            fed += len(seq) - seq.count(None)
            pos = q
        self._owed_head = pos
        saved = self._recurrence()  # recurrence_kept's save and restore, without a generator a frame
        try:
            self._feed(seqs, alone)
        finally:
            self._restore_recurrence(saved)
        return fed

    def _recurrence(self) -> tuple:
        """Both layers' recurrent state: (EPMN K, EPMN last winner, SMN K, SMN last winner)."""
        ep, sm = self.episodic, self.semantic
        return ep.kernel_[: ep.high_].copy(), ep.prev_winner_, sm.kernel_[: sm.high_].copy(), sm.prev_winner_

    def _restore_recurrence(self, saved: tuple) -> None:
        """Put back what `_recurrence` saved; nodes added since keep theirs (the state goes back
        into the old prefix)."""
        ep, sm = self.episodic, self.semantic
        ek, ep.prev_winner_, sk, sm.prev_winner_ = saved
        ep.kernel_[: ek.size] = ek
        sm.kernel_[: sk.size] = sk

    @contextmanager
    def recurrence_kept(self, fresh: bool = False):
        """Within the block the layers' recurrent state (every K and the last winners) may change;
        after it the live state is back as it was (replay, or an inference pass over frames
        already learned). With `fresh`, the block starts from a fresh recurrence (SPEC 5: C = 0,
        every K = 1). Nodes added inside keep theirs: the state goes back into the old prefix."""
        if self.episodic is None:  # nothing learned yet: no recurrent state
            yield self
            return
        saved = self._recurrence()
        if fresh:
            self.episodic.reset_context()
            self.semantic.reset_context()
        try:
            yield self
        finally:
            self._restore_recurrence(saved)

    def _feed(self, seqs: list[list[int | None]], alone: list[bool]) -> None:
        """Replay sequences of EPMN slots (None: pruned since queued) through both layers, input
        by input (the reference; `_feed_compiled` does the same in one compiled call). A sequence
        marked in `alone` feeds the SMN alone: each node's own weight, which is what the EPMN's
        step would pass on (a node's weight as the input makes that node the EPMN's winner, and
        insertion is off), without the EPMN's learning (MemoryParams.replay_random_layers)."""
        ep, sm = self.episodic, self.semantic
        dim, insert = ep.dim, self.params.replay_semantic_insertion
        for seq, semantic_only in zip(seqs, alone):
            ep.reset_context()
            sm.reset_context()
            for u in seq:
                if u is None:
                    continue
                z = ep.label_of(u)
                # the inputs are node weights, read before the step writes anything. The node's own
                # label goes to the SMN (SPEC 2: "through it, to the SMN with each node's winning
                # label"), not back into the node's counts: that would only repeat its argmax, several
                # times a frame, until no labelled frame could change it (a room put to a new use kept
                # its old name for good: docs/lifelong.md)
                w = u if semantic_only else ep.step_checked(ep.state_[u, :dim], -1, insert=False, temporal=False).winner
                sm.step_checked(ep.state_[w, :dim], z, insert=insert, temporal=False)

    def _feed_compiled(self, budget: int) -> int:
        """`_replay_some` in calls of `_kernels.replay` (budget < 0: all that is owed): one, unless an
        edge row fills (the edge arrays widen) or the slots reserved for new regions run out (more
        are reserved). The kernel keeps the live recurrence; the previous winners are put back
        here. Returns the inputs fed."""
        ep, sm = self.episodic, self.semantic
        i = self._owed_head
        end, fed = _irkm._kernels.owed_end(self._owed_ids, self._owed_slots, self._owed_first, i, budget, ep.ids_,
                                           ep.alive_, ep.high_)
        e_live, s_live = ep.prev_winner_, sm.prev_winner_
        saved_e, saved_s = self._recurrence_buffers(ep.high_, sm.high_)
        self._replay_from(i, i, end, e_live, s_live, True, saved_e, saved_s, ep.high_, sm.high_)
        self._owed_head = end
        ep.prev_winner_, sm.prev_winner_ = e_live, s_live
        return fed

    def _region_slots(self, n: int) -> np.ndarray:
        """The next n slots new regions may take, in the order IRKM._new_node would take them (the
        free ones, ascending, then the unused ones), with room for them."""
        sm = self.semantic
        # the last frame's, while no region was made or removed (read-only to the kernels)
        kept = self._kept_slots
        if kept is not None and kept[0] == sm.high_ and kept[1] == n and kept[2] == sm.free_ and kept[3] <= sm.state_.shape[0]:
            return kept[4]
        if sm.free_:
            free = sorted(sm.free_)[:n]
            slots = np.array(free + list(range(sm.high_, sm.high_ + n - len(free))), dtype=np.int64)
        else:  # (no region was removed)
            slots = np.arange(sm.high_, sm.high_ + n, dtype=np.int64)
        need = int(slots[-1]) + 1
        sm._ensure_capacity(need)  # ascending: free slots lie below high_
        self._kept_slots = (sm.high_, n, list(sm.free_), need, slots)
        return slots

    def _replay_from(self, start: int, i: int, end: int, e_prev: int, s_prev: int, save: bool, saved_e: np.ndarray,
                     saved_s: np.ndarray, n_e0: int, n_s0: int) -> None:
        """Owed inputs i .. end-1 of the replay of start .. end-1 in calls of `_kernels.replay`, from
        the previous winners given (`save`: this is the replay's first call, i == start, which keeps
        the live recurrence of the layers' first n_e0 and n_s0 slots in `saved_e` and `saved_s`;
        the last call puts it back)."""
        ep, sm = self.episodic, self.semantic
        k = _irkm._kernels
        insert = self.params.replay_semantic_insertion
        while i < end:
            # a few slots at a time: replay seldom adds a region, and reserved rows are memory kept
            new_slots = self._region_slots(REPLAY_SLOTS)
            out = k.replay(
                self._owed_ids, self._owed_slots, self._owed_first, self._owed_through, start, i, end, save, saved_e, saved_s,
                n_e0, n_s0, ep.ids_, insert, new_slots, 0, e_prev, s_prev, ep.high_, sm.high_, ep.kernel_ref(),
                sm.kernel_ref(), ep._zero, ep._mirror, ep._bound, sm._bound)
            save = False
            i, e_prev, s_prev = self._replayed(out, new_slots, 0)

    def _replayed(self, out: tuple, new_slots: np.ndarray, used0: int) -> tuple[int, int, int]:
        """The Python side of one call of `_kernels.replay` (its 5 values `out`, from `new_slots[used0]`
        on): the new regions' ids, wider edge rows when one filled (the steps counted themselves).
        Returns (next input, EPMN previous winner, SMN previous winner)."""
        ep, sm = self.episodic, self.semantic
        i, e_prev, s_prev, used, full = out
        if used > used0:  # (seldom: replay adds few regions)
            for slot in new_slots[used0:used].tolist():
                sm.adopt_new_slot(slot)
        if full:
            ep._widen()
            sm._widen()
        return i, e_prev, s_prev

    def _recurrence_buffers(self, n_e: int, n_s: int) -> tuple[np.ndarray, np.ndarray]:
        """Room for n_e EPMN and n_s SMN values of K, where the compiled replay keeps the live
        recurrence (kept between frames, doubled when a layer outgrows it)."""
        e, s = self._saved_k
        if e.size < n_e:
            e = np.empty(max(n_e, 2 * e.size))
        if s.size < n_s:
            s = np.empty(max(n_s, 2 * s.size))
        self._saved_k = (e, s)
        return e, s

    def prune(self) -> tuple[list[int], list[int]]:
        """Eq. 11 in both layers. Returns the removed (episodic ids, semantic ids)."""
        if self.episodic is None:
            return [], []
        e = self.episodic.prune() if self.params.episodic.prune else []
        s = self.semantic.prune() if self.params.semantic.prune else []
        self.graph_dead_ += sum(1 for i in e if i in self.graph_)  # dropped in batches (_compact_graph)
        return e, s

    # ------------------------------------------------------------ forgetting
    def _forget_step(self, prev: int, winner: int, pose: np.ndarray, conf: float, ok: bool,
                     contradicted: int = -1) -> None:
        """After each learned frame (params.forget): a transition the robot drove clears the
        block of its pair; the place expected on this frame (the nearest to the confident pose,
        within radius_m) is judged when its passage ends: a passage it never won is a miss, and
        `misses` misses in a row remove it. A place `contradicted` (it would have won the frame,
        but the frame's label differs from its own and a new place was made) takes
        `contradiction_misses` misses: a room put to a new use loses its old places as it is
        driven through. When that removes it, the new place takes its edges and links first
        (`_hand_over`), so that the map stays joined where it stood. O(places) vectorised work, no
        loop over places."""
        ep, fp = self.episodic, self.params.forget
        ids = ep.ids_
        wid = int(ids[winner])
        if prev >= 0 and prev != winner and ep.alive_[prev] and self.blocked_:
            pid = int(ids[prev])
            self.blocked_.discard((min(pid, wid), max(pid, wid)))
        if not fp.enabled:
            return
        self.forget_pose_ = np.asarray(pose, float).copy()
        ep.misses_[winner] = 0
        j = ep.nearest_slot(pose[:2], fp.radius_m) if ok and conf >= fp.confidence else -1
        jid = int(ids[j]) if j >= 0 else -1
        doomed = []
        if contradicted >= 0 and contradicted != winner:
            ep.misses_[contradicted] += fp.contradiction_misses
            if ep.misses_[contradicted] >= fp.misses:
                self._hand_over(contradicted, winner)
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
        if doomed:
            self.forget_places(doomed)
        if self.graph_dead_ > max(16, len(self.graph_.initial_) // 4):
            self._compact_graph()

    def _hand_over(self, old: int, new: int) -> None:
        """The place `new` (slot), made for a frame whose label contradicted the place `old`, takes
        its part before `old` is removed: each GWR edge of `old` becomes an edge of `new` (age 0)
        and each driven link to or from `old` a link of `new` (`EpisodicLayer.take_links`: the
        drive into where `old` stood is the drive into where `new` stands now), except over a pair
        the robot found blocked (`blocked_ahead`). Without it the places on either side of `old`
        were joined only through it: on a route driven once (a chain of places, each a cut
        vertex) removing a door line's place cut the map in two. O(degree of old)."""
        ep = self.episodic
        ids = ep.ids_
        oid = int(ids[old])
        edged = set(ep.neighbours(old).tolist())
        near = edged | ep.links_from_.get(old, set()) | ep.links_to_.get(old, set())
        walled = {n for n in near if (min(oid, int(ids[n])), max(oid, int(ids[n]))) in self.blocked_}
        for n in sorted(edged - walled - {new}):
            if not ep.has_edge(new, n):
                ep.connect(new, n)
        ep.take_links(old, new, walled)

    def forget_places(self, place_slots) -> list[int]:
        """Remove places (EPMN slots) and every reference to them: layer arrays and indexes,
        driven links, blocked pairs, the replay queue (by id, skipped when fed), this mini-batch's
        winners, the loop-closure streak, the expected place. The pose graph drops their
        variables in batches (`_compact_graph`). Returns the removed ids."""
        ep = self.episodic
        removed = []
        for s in sorted({int(s) for s in place_slots}):
            if not ep.alive_[s]:
                continue
            pid = int(ep.ids_[s])
            self.blocked_ = {p for p in self.blocked_ if pid not in p}
            self.recent_ = [u for u in self.recent_ if u != s]
            if self.streak_last_ is not None and self.streak_last_[0] == s:
                self.streak_, self.streak_last_ = 0, None
            if self.expected_ == pid:
                self.expected_, self.expected_won_ = -1, False
            if pid in self.graph_:
                self.graph_dead_ += 1
            removed.append(ep.remove(s))
        self.n_forgotten_ += len(removed)
        return removed

    def _compact_graph(self) -> None:
        """Drop the removed places' variables from the pose graph (one batch rebuild)."""
        ep = self.episodic
        dead = [i for i in self.graph_.initial_ if i not in ep.id_to_slot_]
        self.graph_.forget(dead)
        self.graph_dead_ = 0
        if self.last_vouched_ is not None and self.last_vouched_[0] not in self.graph_:
            self.last_vouched_ = None

    @serialized
    def blocked_ahead(self, range_m: float | None = None) -> dict:
        """The robot met a wall `range_m` straight ahead (a bumper or the laser's range; default
        params.forget.range_m) where the map may have a way. Every GWR edge and driven link whose
        straight line crosses the wall's face (contact_width_m to either side) is marked blocked; the
        places that stand where nothing can stand now (from wall_band_m before the wall's face to
        wall_depth_m + wall_band_m beyond it: in a wall up to wall_depth_m thick, or too near its
        far side; within contact_width_m to either side of the heading) are removed. Places
        further beyond are left alone. Uses the pose estimate of the last observed frame.
        Returns {"blocked": place id pairs [a, b] still in the map, "removed": place ids}."""
        fp = self.params.forget
        r = fp.range_m if range_m is None else range_m
        if isinstance(r, bool) or not isinstance(r, (int, float, np.number)) or not math.isfinite(r) or r <= 0:
            raise ValueError(f"range_m must be a finite number > 0 metres, got {range_m!r}")
        ep = self.episodic
        pose = self.forget_pose_ if self.forget_pose_ is not None else (
            None if self.last_position_ is None else np.array([*self.last_position_, self.last_heading_]))
        if ep is None or ep.n_nodes == 0 or pose is None:
            raise ValueError("this memory has no pose to be blocked at: observe frames first")
        p, u = pose[:2], np.array([math.cos(pose[2]), math.sin(pose[2])])
        across = np.array([-u[1], u[0]])
        # the wall's face, as wide as the band the robot checks to either side
        w0, w1 = p + r * u - fp.contact_width_m * across, p + r * u + fp.contact_width_m * across
        pairs = ep.segment_pairs()
        hit = np.zeros(len(pairs), dtype=bool)
        if len(pairs):
            hit = _segments_cross(ep.positions(pairs[:, 0]), ep.positions(pairs[:, 1]), w0, w1)
        ids = ep.ids_
        new = {(int(min(ids[m], ids[n])), int(max(ids[m], ids[n]))) for m, n in pairs[hit].tolist()}
        self.blocked_ |= new
        live = ep.live_slots()
        rel = ep.positions(live) - p
        along = rel @ u
        side = np.abs(rel @ across)
        inside = (along >= r - fp.wall_band_m) & (along <= r + fp.wall_depth_m + fp.wall_band_m) & (side <= fp.contact_width_m)
        doomed = [int(s) for s in live[inside] if s != ep.prev_winner_]
        removed = self.forget_places(doomed)
        gone = set(removed)
        return {"blocked": sorted([list(pr) for pr in new if not (set(pr) & gone)]), "removed": sorted(removed)}

    def blocked_links(self) -> np.ndarray:
        """Pairs of place ids (a < b, rows sorted) whose way the robot found blocked by a wall
        (`blocked_ahead`); a drive between them clears the block. A planner must not use them."""
        arr = np.array(sorted(self.blocked_), dtype=np.int64).reshape(-1, 2)
        return arr

    # ------------------------------------------------------------ queries
    def label_names(self) -> list[str]:
        return list(self.labels_.names)

    # ------------------------------------------------------------ the graph, read only (MapView)
    @property
    def view(self) -> MapView:
        """The map as a read-only graph (`topomem.model.mapview.MapView`): places by id, their positions,
        labels and regions, edges, driven links, and `to_networkx`."""
        return MapView(self)

    def regions(self) -> dict[int, int]:
        """EPMN node id -> SMN node id of the region whose weight is nearest the place's weight. See `MapView.regions`."""
        return MapView(self).regions()

    def place_ids(self) -> np.ndarray:
        """Ids of the live places (EPMN nodes), ascending. Empty (int64) before the first frame. See `MapView.place_ids`."""
        return MapView(self).place_ids()

    def place_positions(self, place_ids=None) -> np.ndarray:
        """Stored (x, y) in metres, map frame, of the given places (default: all, in `place_ids()` ... See `MapView.place_positions`."""
        return MapView(self).place_positions(place_ids)

    def place_position(self, place_id: int) -> np.ndarray:
        """Stored (x, y) in metres of one place. KeyError for an id that is not (or no longer) a place. See `MapView.place_position`."""
        return MapView(self).place_position(place_id)

    def place_label(self, place_id: int) -> str | None:
        """The place's own label: the most frequent label of the frames it won (argmax of its row ... See `MapView.place_label`."""
        return MapView(self).place_label(place_id)

    def region_label(self, place_id: int) -> str | None:
        """The label of the place's region: the SMN node nearest the place's weight ... See `MapView.region_label`."""
        return MapView(self).region_label(place_id)

    def neighbours(self, place_id: int) -> list[int]:
        """Ids of the places joined to `place_id` by a GWR edge or by a link the robot drove in ... See `MapView.neighbours`."""
        return MapView(self).neighbours(place_id)

    def edges(self) -> np.ndarray:
        """The GWR edges as an E x 2 array of place ids (a < b per row, rows sorted). See `MapView.edges`."""
        return MapView(self).edges()

    def links(self) -> np.ndarray:
        """The driven (procedural) links as an L x 2 array of directed place-id pairs ... See `MapView.links`."""
        return MapView(self).links()

    def link(self, a: int, b: int) -> dict[str, float] | None:
        """The mean action of the robot's drives from place `a` to place `b`, None if it never ... See `MapView.link`."""
        return MapView(self).link(a, b)

    def places_of(self, label: str, by: str = "region") -> np.ndarray:
        """Ids of the places that carry `label`, ascending; empty when none does (or the label was ... See `MapView.places_of`."""
        return MapView(self).places_of(label, by)

    def nearest_place(self, x: float, y: float) -> int:
        """Id of the place whose stored position is nearest (x, y) metres (map frame); ties go ... See `MapView.nearest_place`."""
        return MapView(self).nearest_place(x, y)

    def last_place(self) -> int | None:
        """Id of the place the memory last recognized (the last frame's EPMN winner), None when ... See `MapView.last_place`."""
        return MapView(self).last_place()

    def to_networkx(self, layer: str = "episodic") -> nx.DiGraph | nx.Graph:
        """The map as a graph keyed by node id. See `MapView.to_networkx`."""
        return MapView(self).to_networkx(layer)

    # ------------------------------------------------------------ files
    def locked(self):
        """`with memory.locked():` -- hold this memory's lock (the one `observe` and `save` take),
        to read it consistently while another thread feeds it (topomem.engine.sync)."""
        return lock_of(self)

    @serialized
    def save(self, path: str | Path, key: str | bytes | None = None) -> None:
        """Write the whole memory to one SQLite map file, atomically (signed with `key`, else
        TOPOMEM_MAP_KEY, if either is set: topomem.io.signing)."""
        from topomem.io.store import save_memory

        save_memory(self, Path(path), key=key)

    @classmethod
    def load(cls, path: str | Path, key: str | bytes | None = None) -> "Memory":
        """Read a map file written by `save`; continuing it equals an uninterrupted run. With a
        key (`key`, else TOPOMEM_MAP_KEY) the map must carry a signature made with it."""
        from topomem.io.store import load_memory

        return load_memory(Path(path), key=key)

    def check_consistency(self) -> None:
        if self.episodic is not None:
            self.episodic.check_consistency()
            self.semantic.check_consistency()
            live = self.episodic.id_to_slot_
            assert all(a in live and b in live and a < b for a, b in self.blocked_), "blocked pair of a removed place"
            self._check_frame_ref()
        owed = (self._owed_ids, self._owed_slots, self._owed_first, self._owed_through)
        assert len({a.size for a in owed}) == 1 and 0 <= self._owed_head <= self._owed_ids.size, "owed replay arrays disagree"
        assert self._owed_head == self._owed_ids.size or self._owed_first[self._owed_head], "owed replay starts mid-sequence"
