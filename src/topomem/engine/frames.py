"""The frame engine: a memory's live frames through both layers, and its replay fed through them,
in the compiled kernels (`engine.frame`, `engine.replay`) or on the NumPy reference.

`FrameEngine` keeps what the kernels take from one frame to the next: the kernels' entry points
for this memory's argument types, the `FrameRef` of both layers, the slots new regions may take,
and the buffers where the compiled replay keeps the live recurrence. It takes the layers (an
EPMN and an SMN: `topomem.model`'s layers, passed in, never imported) and the replay queue
(`topomem.model.replay.ReplayQueue`) as arguments; it holds none of their state.
"""

from __future__ import annotations

from contextlib import contextmanager
from typing import NamedTuple

import numpy as np


def _kernels():
    """The compiled kernels module (imports numba: only for compiled layers)."""
    from topomem.engine import kernels
    return kernels


class FrameSteps(NamedTuple):
    """A live frame's steps of both layers (`FrameEngine.step_layers`)."""

    episodic: object  # the EPMN's StepResult
    semantic: object  # the SMN's StepResult
    region_label: int  # the SMN winner's label column (-1: none)
    place_label: int  # the EPMN winner's agreed label column (-1: none)
    place_xy: np.ndarray  # the EPMN winner's position (metres), read before the replay
    replay_fed: bool  # this frame's share of the owed replay was fed in the same call


class FrameEngine:
    """Steps both layers of a memory through its frames and feeds its replay.

    `region_slots`: the slots reserved for the regions one compiled replay call may add (more are
    reserved, and the call goes on, when they run out). `direct_calls`: call the frame kernels
    through their entry points rather than their dispatchers (which type every argument)."""

    def __init__(self, region_slots: int = 16, direct_calls: bool = True):
        if int(region_slots) < 1:
            raise ValueError(f"region_slots must be >= 1, got {region_slots!r}")
        self.region_slots = int(region_slots)
        self.direct_calls = bool(direct_calls)
        self._direct: dict = {}  # the kernels' entry points for this memory's argument types
        self._frame_kept = None  # frame_ref's object, and what it was built from
        self._kept_slots = None  # _new_region_slots' last slots, and what they were taken from
        # where the compiled replay keeps the live K (per layer: the values, and per group of 64
        # slots whether it held K != 0)
        self._saved_k = (np.empty(0), np.empty(0), np.empty(0, dtype=np.bool_), np.empty(0, dtype=np.bool_))

    def __getstate__(self):  # (copy, pickle) the entry points are this process's machine code
        state = self.__dict__.copy()
        state["_direct"] = {}
        state["_frame_kept"] = None
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._frame_kept = None

    # ------------------------------------------------------------ kernel calls
    def call(self, name: str, args: tuple):
        """The compiled kernel `name` called on `args`, through `entry`."""
        return self.entry(name, args)(*args)

    def entry(self, name: str, args: tuple):
        """What `call` calls for kernel `name`: the entry point kept for this memory's argument
        types, taken on the first call (later calls must pass the same types: the layers keep
        their arrays' dtypes and layouts, and the frame checks give C-contiguous writeable
        features); the dispatcher itself without `direct_calls` or where none is compiled yet
        (it compiles one on this call)."""
        fn = self._direct.get(name)
        if fn is None:
            fn = getattr(_kernels(), name)
            if self.direct_calls:
                call = _kernels().direct(fn, args)
                if call is not fn:
                    self._direct[name] = fn = call
        return fn

    def entry_points(self) -> list[str]:
        """The kernels called through a kept entry point so far."""
        return sorted(self._direct)

    def frame_ref(self, ep, sm):
        """The `FrameRef` the frame kernels take: both layers' `kernel_ref`, their temporal counts'
        and the EPMN's driven links' `PairsRef`s, the EPMN's input buffer, viewing directions and
        anchor. Kept while the layers keep their kernel argument tuples and their pairs their
        compiled objects (a replaced array drops one of them; `check_frame_ref` checks it)."""
        k = self._frame_kept
        if (k is None or ep.kept_kernel_args is not k[0] or sm.kept_kernel_args is not k[1]
                or ep.trans_.kept_ref is not k[2] or sm.trans_.kept_ref is not k[3] or ep.drives_.kept_ref is not k[4]):
            E, S = ep.kernel_ref(), sm.kernel_ref()
            ET, ST, ED = ep.pairs_ref(), sm.pairs_ref(), ep.drives_ref()
            F = _kernels().frame_ref(E, S, ET, ST, ED, ep.input_buffer, ep.view_, ep.anchor)
            k = self._frame_kept = (ep.kept_kernel_args, sm.kept_kernel_args, ET, ST, ED, F)
        return k[5]

    def check_frame_ref(self, ep, sm) -> None:
        """The `FrameRef` the next frame takes holds the layers' own arrays (only where the frame
        kernels have run: one is kept)."""
        if self._frame_kept is None:
            return
        held = _kernels().frame_arrays(self.frame_ref(ep, sm))
        mine = (ep.fresh_kernel_args(), sm.fresh_kernel_args(), ep.trans_.fields(), sm.trans_.fields(),
                ep.drives_.fields())
        for got, have in zip(held[:5], mine):
            assert all(a is b for a, b in zip(got, have) if isinstance(b, np.ndarray)), "kept frame object holds other arrays"
        assert held[5] is ep.input_buffer and held[6] is ep.view_ and held[7] is ep.anchor, \
            "kept frame object holds other arrays"

    @staticmethod
    def _pairs_room(ep, sm) -> None:
        """A free entry again in every row of the layers' pairs (the compiled frame filled one)."""
        ep.trans_.keep_room()
        sm.trans_.keep_room()
        ep.drives_.keep_room()

    # ------------------------------------------------------------ live frames
    def step_layers(self, ep, sm, queue, frame: tuple, fold: bool, schedule: tuple) -> FrameSteps:
        """A live frame's steps of both layers in one call of the compiled `frame` (the EPMN's
        step on the encoded frame, then the SMN's on its winner's weight, the EPMN winner's viewing
        direction at the pose's heading, the temporal counts and the driven link at the motion);
        with `fold`, of `frame_replay`, which also feeds this frame's share of what `queue` owes.

        `frame`: (g, norm, pose, z, margin, motion): the features g (unit features g / norm), the
        map pose (x, y, heading), the label column (-1: none), MemoryParams.label_margin, and the
        odometry's (x, y, heading, time, odometer after this frame). `schedule`: (frames learned
        with this one, batch_size, replay_budget, replay_semantic_insertion)."""
        g, norm, pose, z, margin, motion = frame
        e_new, s_new = ep.new_slot(), sm.new_slot()
        e_prev, s_prev = ep.prev_winner_, sm.prev_winner_
        scale = ep.position_scale_m
        if fold:  # (before the layers' refs are taken: room for the new regions may grow the SMN)
            new_slots = self._new_region_slots(sm, self.region_slots + 1)  # [0] is s_new
            saved = self._saved_k
            if saved[0].size <= ep.high_ or saved[1].size <= sm.high_:
                saved = self._recurrence_buffers(ep.high_ + 1, sm.high_ + 1)
        k = _kernels()
        px, py, heading = pose.tolist()
        live = (px, py, heading, scale, z, margin, e_new, e_prev, ep.high_, s_new, s_prev, sm.high_) + motion
        flags = (ep.zero, ep.mirror, ep.use_bound, sm.use_bound)
        F = self.frame_ref(ep, sm)
        if not fold:
            out = k.FrameOut(*self.call("frame", (F, g, norm, live, flags)))
            if out.filled:
                self._pairs_room(ep, sm)
            xy = np.array([out.px * scale, out.py * scale])  # as EpisodicLayer.positions
            return FrameSteps(ep.stepped(e_prev, out.e, True, True, True), sm.stepped(s_prev, out.s, True, True, True),
                              out.region, out.own, xy, False)
        frames, batch, budget, insert = schedule
        owed = queue.owed()
        head = queue.head
        raw = self.call("frame_replay", (F, g, norm, live, flags, tuple(owed), head, (frames, batch, budget),
                                         saved, ep.ids_, insert, new_slots))
        out, rep = k.FrameOut(*raw[0]), k.FoldOut(*raw[1])
        if out.filled:
            self._pairs_room(ep, sm)
        res, sres = ep.stepped(e_prev, out.e, True, True, True), sm.stepped(s_prev, out.s, True, True, True)
        xy = np.array([out.px * scale, out.py * scale])  # as EpisodicLayer.positions
        steps = FrameSteps(res, sres, out.region, out.own, xy, True)
        if rep.done:  # (the common case: the replay fed its inputs to the end, nothing to adopt or widen)
            queue.advance(rep.end)
            return steps
        if rep.end == head:  # the live step filled an edge row: the replay follows the widening
            return steps._replace(replay_fed=False)
        n_e0, n_s0 = ep.high_, sm.high_  # the recurrence the kernel kept (before the replay's regions)
        i, e_prev, s_prev = self._replayed(ep, sm, k.ReplayOut(*rep.replay), new_slots, rep.used0)
        if i < rep.end:
            self._replay_from(ep, sm, owed, (head, i, rep.end), e_prev, s_prev, False,
                              (saved[0], saved[1], n_e0, n_s0, saved[2], saved[3]),
                              insert)
        queue.advance(rep.end)
        ep.prev_winner_, sm.prev_winner_ = res.winner, sres.winner
        return steps

    # ------------------------------------------------------------ replay
    def replay_some(self, ep, sm, queue, budget: int | None, insert: bool) -> int:
        """Feed whole owed sequences of `queue`, oldest first, up to `budget` inputs (at least one
        sequence; None: all) through both layers, learning on, insertion only in the SMN and only
        with `insert` (MemoryParams.replay_semantic_insertion); nodes pruned since a sequence was
        queued are skipped, and the live recurrence is put back after. Returns the inputs fed."""
        if not queue.owing():
            return 0
        if ep.compiled and ep.n_seen_ >= 2 and sm.n_seen_ >= 2:
            return self._feed_compiled(ep, sm, queue, -1 if budget is None else budget, insert)
        seqs, alone, fed = queue.take(budget, ep.id_to_slot_)
        with self.recurrence_kept(ep, sm):
            self.feed(ep, sm, seqs, alone, insert)
        return fed

    @staticmethod
    def feed(ep, sm, seqs: list[list[int | None]], alone: list[bool], insert: bool) -> None:
        """Replay sequences of EPMN slots (None: pruned since queued) through both layers, input
        by input (the reference the compiled replay is held against). A sequence marked in
        `alone` feeds the SMN alone: each node's own weight, which is what the EPMN's step would
        pass on (a node's weight as the input makes that node the EPMN's winner, and insertion is
        off), without the EPMN's learning (MemoryParams.replay_random_layers)."""
        dim = ep.dim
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
                # times a frame, until no labelled frame could change it
                w = u if semantic_only else ep.step_checked(ep.state_[u, :dim], -1, insert=False, temporal=False).winner
                sm.step_checked(ep.state_[w, :dim], z, insert=insert, temporal=False)

    @staticmethod
    def recurrence(ep, sm) -> tuple:
        """Both layers' recurrent state: (EPMN K, EPMN last winner, SMN K, SMN last winner)."""
        return ep.kernel_[: ep.high_].copy(), ep.prev_winner_, sm.kernel_[: sm.high_].copy(), sm.prev_winner_

    @staticmethod
    def restore_recurrence(ep, sm, saved: tuple) -> None:
        """Put back what `recurrence` saved; nodes added since keep theirs (the state goes back
        into the old prefix)."""
        ek, ep.prev_winner_, sk, sm.prev_winner_ = saved
        ep.kernel_[: ek.size] = ek
        sm.kernel_[: sk.size] = sk
        ep.kernel_written()
        sm.kernel_written()

    @contextmanager
    def recurrence_kept(self, ep, sm, fresh: bool = False):
        """Within the block the layers' recurrent state may change; after it the live state is
        back as it was. With `fresh`, the block starts from a fresh recurrence (C = 0, every K = 1)."""
        saved = self.recurrence(ep, sm)
        if fresh:
            ep.reset_context()
            sm.reset_context()
        try:
            yield
        finally:
            self.restore_recurrence(ep, sm, saved)

    def _feed_compiled(self, ep, sm, queue, budget: int, insert: bool) -> int:
        """`replay_some` in calls of the compiled `replay` (budget < 0: all that is owed): one,
        unless an edge row fills (the edge arrays widen) or the slots reserved for new regions run
        out (more are reserved). The kernel keeps the live recurrence; the previous winners are
        put back here. Returns the inputs fed."""
        k = _kernels()
        owed, i = queue.owed(), queue.head
        end, fed = k.owed_end(owed.ids, owed.slots, owed.first, i, budget, ep.ids_, ep.alive_, ep.high_)
        e_live, s_live = ep.prev_winner_, sm.prev_winner_
        se, ss, de, ds = self._recurrence_buffers(ep.high_, sm.high_)
        self._replay_from(ep, sm, owed, (i, i, end), e_live, s_live, True, (se, ss, ep.high_, sm.high_, de, ds),
                          insert)
        queue.advance(end)
        ep.prev_winner_, sm.prev_winner_ = e_live, s_live
        return fed

    def _new_region_slots(self, sm, n: int) -> np.ndarray:
        """The next n slots new regions may take, in the order the layer takes them (the free
        ones, ascending, then the unused ones), with room for them."""
        kept = self._kept_slots  # the last frame's, while no region was made or removed
        if (kept is not None and kept[0] == sm.high_ and kept[1] == n and kept[2] == sm.free_
                and kept[3] <= sm.state_.shape[0]):
            return kept[4]
        if sm.free_:
            free = sorted(sm.free_)[:n]
            slots = np.array(free + list(range(sm.high_, sm.high_ + n - len(free))), dtype=np.int64)
        else:  # (no region was removed)
            slots = np.arange(sm.high_, sm.high_ + n, dtype=np.int64)
        need = int(slots[-1]) + 1
        sm.ensure_capacity(need)  # ascending: free slots lie below high_
        self._kept_slots = (sm.high_, n, list(sm.free_), need, slots)
        return slots

    def _replay_from(self, ep, sm, owed, span: tuple, e_prev: int, s_prev: int, save: bool, saved: tuple,
                     insert: bool) -> None:
        """Owed inputs i .. end-1 of the replay of start .. end-1 (`span`: start, i, end) in calls
        of the compiled `replay`, from the previous winners given (`save`: the replay's first
        call, i == start, which keeps the live recurrence of the layers' first n_e0 and n_s0
        slots in `saved` = (saved_e, saved_s, n_e0, n_s0, and per group of 64 slots whether it held
        K != 0, dirty_e, dirty_s); the last call puts it back)."""
        k = _kernels()
        start, i, end = span
        flags = (ep.zero, ep.mirror, ep.use_bound, sm.use_bound)
        while i < end:
            # a few slots at a time: replay seldom adds a region, and reserved rows are memory kept
            new_slots = self._new_region_slots(sm, self.region_slots)
            out = k.ReplayOut(*k.replay(tuple(owed), (start, i, end), save, saved, ep.ids_, insert, new_slots, 0,
                                        (e_prev, s_prev, ep.high_, sm.high_), ep.kernel_ref(), sm.kernel_ref(), flags))
            save = False
            i, e_prev, s_prev = self._replayed(ep, sm, out, new_slots, 0)

    @staticmethod
    def _replayed(ep, sm, out, new_slots: np.ndarray, used0: int) -> tuple[int, int, int]:
        """The Python side of one call of the compiled `replay` (`out`, a `ReplayOut`, from
        `new_slots[used0]` on): the new regions' ids, wider edge rows when one filled. Returns
        (next input, EPMN previous winner, SMN previous winner)."""
        if out.used > used0:  # (seldom: replay adds few regions)
            for slot in new_slots[used0:out.used].tolist():
                sm.adopt_new_slot(slot)
        if out.full:
            ep.widen()
            sm.widen()
        return out.next, out.e_prev, out.s_prev

    def _recurrence_buffers(self, n_e: int, n_s: int) -> tuple:
        """Room for n_e EPMN and n_s SMN values of K and their groups' flags, where the compiled
        replay keeps the live recurrence (kept between frames, doubled when a layer outgrows it):
        (saved_e, saved_s, dirty_e, dirty_s)."""
        e, s, de, ds = self._saved_k
        if e.size < n_e:
            e = np.empty(max(n_e, 2 * e.size))
        if s.size < n_s:
            s = np.empty(max(n_s, 2 * s.size))
        if de.size < (e.size + 63) // 64:
            de = np.zeros((e.size + 63) // 64, dtype=np.bool_)
        if ds.size < (s.size + 63) // 64:
            ds = np.zeros((s.size + 63) // 64, dtype=np.bool_)
        self._saved_k = (e, s, de, ds)
        return self._saved_k
