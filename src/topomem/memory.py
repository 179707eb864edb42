"""The two layers wired together: observe a frame, localize, replay, prune, save and load."""

from __future__ import annotations

import math
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from topomem.engine.sync import lock_of, serialized
from topomem.model.checks import MAX_FEATURES, check_laser, check_time_order, checked_frame
from topomem.model import irkm as _irkm
from topomem.engine.draw import draw_live
from topomem.engine import threads
from topomem.model.episodic import EpisodicLayer
from topomem.model.estimate import Estimate, estimate_of
from topomem.slam.geometry import beam_angles
from topomem.model.forgetting import Forgetting
from topomem.model.mapview import MapReads
from topomem.model.labels import LabelSet
from topomem.slam.loops import LoopCloser
from topomem.slam.mapodometry import MapOdometry
from topomem.slam.tracking import Tracker
from topomem.slam.scanfield import FieldState, HitGrid
from topomem.engine.schedule import replay_quota
from topomem.params import MemoryParams
from topomem.model.semantic import SemanticLayer


_NO_SLOTS = np.zeros(0, dtype=np.int64)


# slots reserved for the regions a compiled replay call may add (Memory._feed_compiled)
REPLAY_SLOTS = 16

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


class Memory(MapReads):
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
        self.last_odometry_: np.ndarray | None = None  # the previous frame's odometry pose
        self.start_: str | np.ndarray = "odometry"  # how the next run starts: see relocalize()
        # where the map was learned (the CLI sets it: source spec, world seed), so that a later run
        # of a simulated world localizes in the same one; None: not recorded
        self.world_: dict | None = None
        # the parts: the laser's hits at the poses frames were learned at (the localizer's field),
        # the belief over the pose on the map, the mapping pose from odometry, the pose graph of
        # places (loop closure), forgetting and blocked ways
        lp = params.localizer
        self.field_ = HitGrid(lp.field_res_m, lp.field_max_m) if lp.laser_field else None
        self.tracker = Tracker(lp, seed=self.seed)
        self.odometry = MapOdometry(lp, self.field_)
        self.loops = LoopCloser(lp)
        self.forgetting = Forgetting(params.forget)

    # ------------------------------------------------------------ input checks
    @property
    def n_features(self) -> int | None:
        return None if self.episodic is None else self.episodic.n_features

    def _check_frame(self, features, position, heading, time):
        """`checks.checked_frame` for this memory (the compiled peak where the kernels are loaded)."""
        peak = None if _irkm._kernels is None else self._peak_abs
        return checked_frame(features, position, heading, time, self.n_features, peak)

    def _peak_abs(self, features) -> float:
        return self._kernel_call("peak_abs", (features,))

    def build(self, n_features: int) -> None:
        """Make the two layers for frames of n_features (the first frame, or a map being loaded)."""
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
        known = self.labels_.checked_index(label, self.params.max_labels)
        if self.episodic is None and g.size > MAX_FEATURES:
            raise ValueError(f"features have length {g.size}; at most {MAX_FEATURES}")
        if time is not None:
            check_time_order(self.last_time_, time)
        scan = None if laser is None else check_laser(laser)
        if odometry:
            p, heading = self.odometry.fixed(*self.odometry.scan_corrected(p, heading, scan))
        if self.episodic is None:
            self.build(g.size)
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
            pose, conf, self.last_odometry_ = self.odometry.step(ep, f, np.array((x, y, h)), self.last_odometry_,
                                                                 self.start_, self.n_frames_, scan)
            ok = True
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
        if closing and self.loops.step(ep, f, (prev, res.winner, res.inserted), pose, np.array((x, y, h)), self.n_frames_):
            self.odometry.moved_places()
        if not fused:
            sres = sm.step_checked(ep.state_[res.winner, : ep.dim], z)
        self.n_frames_ += 1
        self.last_time_, self.last_position_, self.last_heading_ = t, p, h
        self.recent_.append(res.winner)
        est = self._estimate(res, sres, res.inserted, pose, (conf, ok), None if region is None else (region, own, place_xy))
        if self.forgetting.active:
            # with the EPMN's label test (LayerParams.rho_label): the place this frame's label
            # contradicted, so that a new place was made instead, takes contradiction_misses misses
            test = ep.params.rho_label > 0 and res.inserted and z >= 0 and res.best != res.winner
            own = ep.label_of(res.best) if test else -1
            sure = ok and conf >= self.params.forget.confidence
            doomed = self.forgetting.step(ep, (prev, res.winner), pose, sure, res.best if own not in (-1, z) else -1)
            if doomed:
                self.forget_places(doomed)
            if self.params.forget.enabled:
                self.loops.compact(ep)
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
            p, heading = self.odometry.scan_corrected(p, heading, scan)
            odo = np.array([p[0], p[1], float(heading)])
            pose, conf, ok = self.tracker.step(self.episodic, f, odo, self.last_odometry_, self.start_,
                                               self.odometry.scanned, (scan, self.field_))
            self.last_odometry_ = odo
        else:
            pose, conf, ok = np.array([p[0], p[1], 0.0 if heading is None else float(heading)]), 1.0, True
        ep, sm = self.episodic, self.semantic
        res = ep.step(ep.encode(f, pose[:2]), learn=False)
        sres = sm.step(ep.weights_[res.winner].copy(), learn=False)
        return self._estimate(res, sres, False, pose, (conf, ok))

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
        self.start_ = "odometry"
        self.loops.new_run()
        self.odometry.new_run()  # a new run's odometry: the old corrections do not apply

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
        self.loops.new_run()
        self.odometry.new_run(revisits=False)
        if self.episodic is not None:
            self.episodic.break_motion()

    # ------------------------------------------------------------ the localizer
    def _beam_angles(self, n: int) -> np.ndarray:
        """The bearings of a scan's n beams over `laser_fov_deg` (geometry.beam_angles)."""
        return beam_angles(n, self.params.localizer.laser_fov_deg)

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

    def _estimate(self, res, sres, inserted: bool, pose: np.ndarray, judged: tuple, read: tuple | None = None) -> Estimate:
        """`estimate.estimate_of` this memory's layers and labels."""
        return estimate_of((self.episodic, self.semantic, self.labels_, self.params.label_margin), res, sres, inserted,
                           pose, judged, read)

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
        self.loops.forgot(e)  # (dropped from the pose graph in batches)
        return e, s

    # ------------------------------------------------------------ forgetting
    def forget_places(self, place_slots) -> list[int]:
        """Remove places (EPMN slots) and every reference to them: layer arrays and indexes,
        driven links, blocked pairs, the replay queue (by id, skipped when fed), this mini-batch's
        winners, the loop-closure streak, the expected place. The pose graph drops their
        variables in batches (`LoopCloser.compact`). Returns the removed ids."""
        ep = self.episodic
        removed = []
        for s in sorted({int(s) for s in place_slots}):
            if not ep.alive_[s]:
                continue
            pid = int(ep.ids_[s])
            self.forgetting.forgot(pid)
            self.odometry.forgot(s)
            self.loops.forgot([pid])
            self.recent_ = [u for u in self.recent_ if u != s]
            removed.append(ep.remove(s))
        self.forgetting.n_forgotten_ += len(removed)
        return removed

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
        pose = self.forgetting.pose_ if self.forgetting.pose_ is not None else (
            None if self.last_position_ is None else np.array([*self.last_position_, self.last_heading_]))
        if ep is None or ep.n_nodes == 0 or pose is None:
            raise ValueError("this memory has no pose to be blocked at: observe frames first")
        new, doomed = self.forgetting.blocked_ahead(ep, pose, float(r))
        removed = self.forget_places(doomed)
        gone = set(removed)
        return {"blocked": sorted([list(pr) for pr in new if not (set(pr) & gone)]), "removed": sorted(removed)}

    def blocked_links(self) -> np.ndarray:
        """Pairs of place ids (a < b, rows sorted) whose way the robot found blocked by a wall
        (`blocked_ahead`); a drive between them clears the block. A planner must not use them."""
        return self.forgetting.blocked_links()

    def parts(self) -> dict:
        """The parts whose state a map file holds beside the layers' and the memory's own, by name;
        each has `get_state() -> (arrays, meta)` in the file's layout and `set_state(arrays, meta)`."""
        return {"tracker": self.tracker, "loops": self.loops, "odometry": self.odometry,
                "field": FieldState(self.field_), "forgetting": self.forgetting}

    # ------------------------------------------------------------ queries
    def label_names(self) -> list[str]:
        return list(self.labels_.names)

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
            assert all(a in live and b in live and a < b for a, b in self.forgetting.blocked_), "blocked pair of a removed place"
            self._check_frame_ref()
        owed = (self._owed_ids, self._owed_slots, self._owed_first, self._owed_through)
        assert len({a.size for a in owed}) == 1 and 0 <= self._owed_head <= self._owed_ids.size, "owed replay arrays disagree"
        assert self._owed_head == self._owed_ids.size or self._owed_first[self._owed_head], "owed replay starts mid-sequence"
