"""The two layers wired together: observe a frame, localize, replay, prune, save and load."""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from topomem.engine.sync import lock_of, serialized
from topomem.model.checks import MAX_FEATURES, check_laser, check_time_order, checked_frame, frame_heading, frame_time
from topomem.engine.frames import FrameEngine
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
from topomem.slam.views import ViewMemory, ViewsState
from topomem.slam.scanfield import FieldState, HitGrid
from topomem.model.replay import ReplayQueue
from topomem.params import MemoryParams
from topomem.model.semantic import SemanticLayer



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
    global _warmed
    if _warmed:
        return
    _warmed = True
    rng = np.random.default_rng(0)
    feats = rng.normal(size=(40, 8))
    plain = Memory(MemoryParams(replay="off"))  # frames with no replay owed
    for i in range(4):
        plain.observe(feats[i], np.array([0.3 * i, 0.0]), label="a")
    # (one reserved region slot: a replay call runs out of them and goes on in another)
    mem = Memory(MemoryParams(batch_size=2), paths=CompiledPaths(replay_slots=1))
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


@dataclass(frozen=True)
class CompiledPaths:
    """Which fused paths of the compiled engines a memory takes. Each is on by default; off, the
    memory takes the plainer path the tests hold the fused one against (the same map).

    fuse_layers: a live frame steps both layers in one call (`_kernels.frame`) where nothing moves
    a place between the two steps; off, one call a layer.
    fold_replay: the frame's share of the owed replay in that same call (`_kernels.frame_replay`);
    off, fed after the frame in calls of its own.
    queue_compiled: the recent schedule's replay queued at the end of a mini-batch in one compiled
    call (`kernels.queue_owed`); off, queued in Python.
    direct_calls: the frame kernels called through their entry points rather than their
    dispatchers (which type every argument on every call).
    replay_slots: the slots reserved for the regions one compiled replay call may add (more are
    reserved, and the call goes on, when they run out).
    position_bound: numba32 skips the blocks of slots the position bound puts at K = 0 (bit-exact).
    replay_row_test: the region layer's replayed inputs bounded row by row as its live ones are.
    fast_checks: the common frame (float64 arrays, features neither huge nor tiny) checked in a
    few operations; off, every frame takes the full checks (`checks.checked_frame`).
    """

    fuse_layers: bool = True
    fold_replay: bool = True
    queue_compiled: bool = True
    direct_calls: bool = True
    replay_slots: int = 16
    position_bound: bool = True
    replay_row_test: bool = True
    fast_checks: bool = True


def _checked_arguments(params, seed, paths) -> tuple[MemoryParams, CompiledPaths]:
    """Memory's arguments checked (ValueError naming the bad one), with their defaults."""
    params = MemoryParams() if params is None else params
    if not isinstance(params, MemoryParams):
        raise ValueError(f"params must be a MemoryParams, got {type(params).__name__}")
    params.validate()
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    paths = CompiledPaths() if paths is None else paths
    if not isinstance(paths, CompiledPaths):
        raise ValueError(f"paths must be a CompiledPaths, got {type(paths).__name__}")
    return params, paths


class Memory(MapReads):
    """Lifelong topological memory of places (EPMN) and labelled regions (SMN).

    Feed frames with `observe` (learning) or `localize` (no learning). Parameters are fixed at
    construction; learned state carries a trailing underscore.
    """

    def __init__(self, params: MemoryParams | None = None, seed: int = 0, paths: CompiledPaths | None = None):
        params, paths = _checked_arguments(params, seed, paths)
        self.params = params
        self.paths = paths
        self.seed = int(seed)
        self.rng_ = np.random.Generator(np.random.PCG64(self.seed))
        self.labels_ = LabelSet()
        self.episodic: EpisodicLayer | None = None
        self.semantic: SemanticLayer | None = None
        self.n_frames_ = 0
        self.replay_queue = ReplayQueue()  # the replay owed and this mini-batch's winners
        self.engine = FrameEngine(paths.replay_slots, paths.direct_calls)  # steps both layers, feeds the replay
        self.last_time_: float | None = None
        self.last_position_: np.ndarray | None = None
        self.last_heading_ = 0.0
        self.last_odometry_: np.ndarray | None = None  # the previous frame's odometry pose
        self.start_: str | np.ndarray = "odometry"  # how the next run starts: see relocalize()
        self.world_: dict | None = None  # where the map was learned (source, world seed; set by the CLI)
        # the parts: the laser's hits (the localizer's field), the belief, map odometry, the pose
        # graph, forgetting
        lp = params.localizer
        self.field_ = HitGrid(lp.field_res_m, lp.field_max_m) if lp.laser_field else None
        self.views = ViewMemory(lp.view_bins, lp.view_rate)  # what each place looks like each way (camera only)
        self.tracker = Tracker(lp, seed=self.seed, views=self.views)
        self.odometry = MapOdometry(lp, self.field_)
        self.loops = LoopCloser(lp)
        self.forgetting = Forgetting(params.forget)

    # ------------------------------------------------------------ input checks
    @property
    def n_features(self) -> int | None:
        return None if self.episodic is None else self.episodic.n_features

    def _check_frame(self, features, position, heading, time):
        """`checks.checked_frame` for this memory (the compiled peak where the kernels are loaded)."""
        peak = self._peak_abs if self.episodic is not None and self.episodic.compiled else None
        return checked_frame(features, position, heading, time, self.n_features, peak, self.paths.fast_checks)

    def _peak_abs(self, features) -> float:
        return self.engine.call("peak_abs", (features,))

    def build(self, n_features: int) -> None:
        """Make the two layers for frames of n_features (the first frame, or a map being loaded)."""
        p = self.params
        bounds = (self.paths.position_bound, self.paths.replay_row_test)
        self.episodic = EpisodicLayer(p.episodic, n_features, p.position_scale_m, bounds=bounds)
        sem_dim = n_features + 2
        sem_ctx = {"all": sem_dim, "features": n_features, "none": 0}[p.semantic.context]
        self.semantic = SemanticLayer(p.semantic, sem_dim, sem_ctx, low_dims=n_features, bounds=bounds)
        self.episodic.threads = self.semantic.threads = threads.resolve(p.threads)
        if self.episodic.compiled:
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
        t = frame_time(time, self.last_time_, self.params.frame_interval_s)
        x, y = p.tolist()  # (p: two float64s)
        h = frame_heading((x, y), heading, self.last_position_, self.last_heading_)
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
        fused = self.paths.fuse_layers and not closing and ep.compiled and ep.n_seen_ >= 2 and sm.n_seen_ >= 2
        # this frame's share of the owed replay in the same call, where nothing the frame does
        # before the replay would read the layers after it (forgetting removes places first)
        owed = self.replay_queue.owing()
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
            self.field_.add(pose, scan, beam_angles(scan.size, lp.laser_fov_deg), lp.laser_max_range_m, self.n_frames_)
        if closing and self.loops.step(ep, f, (prev, res.winner, res.inserted), pose, np.array((x, y, h)), self.n_frames_):
            self.odometry.moved_places()
        if not fused:
            sres = sm.step_checked(ep.state_[res.winner, : ep.dim], z)
        self.views.learn_one(res.winner, int(ep.ids_[res.winner]), g, float(pose[2]), norm)  # (g / norm: unit)
        self.n_frames_ += 1
        self.last_time_, self.last_position_, self.last_heading_ = t, p, h
        self.replay_queue.recent.append(res.winner)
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
        if owed and self.replay_queue.owing():  # (not fed by this frame's compiled call)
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
        self._new_run("odometry", revisits=True)

    @serialized
    def relocalize(self, pose=None) -> None:
        """Restart the belief over the robot's pose. With `pose` (x, y, heading in the map frame)
        the next odometry frame is taken to be there; with None the robot may be anywhere on the
        map (a kidnapped robot): the belief starts uniform and converges from what it sees."""
        q = None if pose is None else np.array(pose, dtype=np.float64)
        if q is not None and (q.shape != (3,) or not np.all(np.isfinite(q))):
            raise ValueError(f"pose must be three finite numbers (x, y, heading), got {pose!r}")
        self._new_run("unknown" if q is None else q, revisits=False)
        if self.episodic is not None:
            self.episodic.break_motion()

    def _new_run(self, start, revisits: bool) -> None:
        """The next odometry frame starts a run at `start`: the old corrections do not apply."""
        self.start_ = start
        self.last_odometry_ = None
        self.loops.new_run()
        self.odometry.new_run(revisits)

    def _step_layers(self, g: np.ndarray, norm: float, pose: np.ndarray, z: int, fold: bool, motion: tuple):
        """A live frame's steps of both layers in one compiled call (`FrameEngine.step_layers`), with
        `fold` this frame's share of the owed replay too; `motion` the odometry's (x, y, heading,
        time, odometer after this frame). Returns its `FrameSteps`."""
        p = self.params
        return self.engine.step_layers(self.episodic, self.semantic, self.replay_queue,
                                       (g, norm, pose, z, p.label_margin, motion), fold,
                                       (self.n_frames_ + 1, p.batch_size, p.replay_budget, p.replay_semantic_insertion))

    def _estimate(self, res, sres, inserted: bool, pose: np.ndarray, judged: tuple, read: tuple | None = None) -> Estimate:
        """`estimate.estimate_of` this memory's layers and labels."""
        return estimate_of((self.episodic, self.semantic, self.labels_, self.params.label_margin), res, sres, inserted,
                           pose, judged, read)

    # ------------------------------------------------------------ consolidation
    @property
    def recent_(self) -> list[int]:
        """EPMN winners (slots) of the current mini-batch, which its replay starts from."""
        return self.replay_queue.recent

    @recent_.setter
    def recent_(self, slots: list[int]) -> None:
        self.replay_queue.recent = list(slots)

    def replay_starts(self) -> list[int]:
        """EPMN slots whose sequences the next replay feeds, by the configured schedule."""
        p = self.params
        recent, drawn = self.replay_queue.starts(self.episodic, p.replay, p.replay_random, self.rng_)
        return recent + drawn

    def replay(self) -> int:
        """Eq. 17-18: feed remembered sequences to both layers (learning on, insertion off): what
        earlier mini-batches still owe, then the current one's. Call it when the input stops.
        The live recurrent state is restored afterwards. Returns the number of inputs replayed."""
        if self.episodic is None:
            return 0
        self._queue_replay()
        return self._replay_some(None)

    def _queue_replay(self) -> None:
        """Owe the replay of the mini-batch that just ended (`ReplayQueue.queue_batch`; on the
        compiled engines with `CompiledPaths.queue_compiled`, in one compiled call)."""
        ep = self.episodic
        compiled = self.paths.queue_compiled and ep is not None and ep.compiled
        self.replay_queue.queue_batch(ep, self.params, self.rng_,
                                      (lambda args: self.engine.call("queue_owed", args)) if compiled else None)

    def _replay_some(self, budget: int | None) -> int:
        """Feed whole owed sequences, oldest first, up to `budget` inputs (None: all): returns the
        inputs fed (`FrameEngine.replay_some`)."""
        return self.engine.replay_some(self.episodic, self.semantic, self.replay_queue, budget,
                                       self.params.replay_semantic_insertion)

    def _replay_quota(self) -> int | None:
        """Replay inputs for this frame, counted already (`ReplayQueue.quota`; None: all)."""
        p = self.params
        return self.replay_queue.quota(self.n_frames_, p.batch_size, p.replay_budget)

    @property
    def pending_(self) -> list[list[int]]:
        """The replay sequences owed, as EPMN node ids, oldest first."""
        return self.replay_queue.pending()

    @property
    def pending_semantic_(self) -> list[bool]:
        """Per owed sequence: True where it feeds the SMN alone (MemoryParams.replay_random_layers)."""
        return self.replay_queue.pending_semantic()

    def set_pending(self, seqs: list[list[int]], alone: list[bool]) -> None:
        """Replace the replay owed by these sequences of EPMN node ids (a loaded map's; empty ones
        are dropped), with per sequence whether it feeds the SMN alone."""
        self.replay_queue.set_pending(seqs, alone, self.episodic.id_to_slot_ if self.episodic is not None else {})

    @contextmanager
    def recurrence_kept(self, fresh: bool = False):
        """Within the block the layers' recurrent state (every K and the last winners) may change;
        after it the live state is back as it was (replay, or an inference pass over frames
        already learned). With `fresh`, the block starts from a fresh recurrence (SPEC 5: C = 0,
        every K = 1). Nodes added inside keep theirs: the state goes back into the old prefix."""
        if self.episodic is None:  # nothing learned yet: no recurrent state
            yield self
            return
        with self.engine.recurrence_kept(self.episodic, self.semantic, fresh):
            yield self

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
        ep = self.episodic
        last = None if self.last_position_ is None else np.array([*self.last_position_, self.last_heading_])
        new, doomed = self.forgetting.blocked_ahead(ep, last, range_m)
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
        return {"tracker": self.tracker, "loops": self.loops, "odometry": self.odometry, "field": FieldState(self.field_),
                "views": ViewsState(self.views), "forgetting": self.forgetting}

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
            self.engine.check_frame_ref(self.episodic, self.semantic)
        self.replay_queue.check_consistency()
