"""The replay queue (Eq. 17-18's schedule): what the memory owes to replay, in which order, and
how much of it each frame feeds.

A mini-batch that ends owes the replay of its sequences: from each start (the batch's winners on
the "recent" schedule, every live place on "paper", plus `replay_random` drawn places) the place
and up to `replay_depth` kept successors. The owed inputs are kept flat, oldest first: per input
the EPMN node's id, the slot it was queued at (an input whose slot no longer holds that id was
pruned since and is skipped), whether a sequence starts there, and whether the input goes through
the EPMN's learning (False: to the SMN alone, `MemoryParams.replay_random_layers`). The next
mini-batch's frames feed them in whole sequences (`quota`); `Memory.replay` feeds the rest.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from topomem.engine.draw import draw_live
from topomem.engine.schedule import replay_quota

_NO_SLOTS = np.zeros(0, dtype=np.int64)


class Owed(NamedTuple):
    """The owed inputs as the compiled kernels take them (the whole arrays; `head` is the next)."""

    ids: np.ndarray  # int64: EPMN node ids
    slots: np.ndarray  # int64: the slot each was queued at
    first: np.ndarray  # bool: a sequence starts here
    through: np.ndarray  # bool: the input goes through the EPMN's learning


class Queued(NamedTuple):
    """What `queue_owed` (the compiled queue of a mini-batch) returns."""

    ids: np.ndarray
    slots: np.ndarray
    first: np.ndarray
    through: np.ndarray
    queued: int  # inputs queued; 0: the arrays are the old ones, left as they were


class ReplayQueue:
    """The replay owed, the mini-batch's winners it is queued from, and the per-frame quota.

    `queue_batch` owes a finished mini-batch's sequences; `take` and `advance` hand them out in
    whole sequences, oldest first; `pending` and `pending_semantic` read what is owed as lists;
    `get_state` / `set_state` are what a map file keeps."""

    def __init__(self) -> None:
        self.recent: list[int] = []  # EPMN winners of the current mini-batch (slots)
        self._ids = np.zeros(0, dtype=np.int64)
        self._slots = np.zeros(0, dtype=np.int64)
        self._first = np.zeros(0, dtype=np.bool_)
        self._through = np.zeros(0, dtype=np.bool_)
        self._head = 0

    # ------------------------------------------------------------ reading
    @property
    def head(self) -> int:
        """The index of the next owed input in `owed()`'s arrays."""
        return self._head

    def owed(self) -> Owed:
        """The owed arrays (not copies: read-only to the caller) from index 0; `head` is the next."""
        return Owed(self._ids, self._slots, self._first, self._through)

    def n_owed(self) -> int:
        """Owed inputs not fed yet (pruned ones included)."""
        return self._ids.size - self._head

    def owing(self) -> bool:
        """Whether any input is still owed."""
        return self._head < self._ids.size

    def pending(self) -> list[list[int]]:
        """The sequences owed, as EPMN node ids, oldest first."""
        h = self._head
        ids = self._ids[h:]
        if not ids.size:
            return []
        return [seq.tolist() for seq in np.split(ids, np.flatnonzero(self._first[h:])[1:])]

    def pending_semantic(self) -> list[bool]:
        """Per owed sequence: True where it feeds the SMN alone."""
        h = self._head
        return (~self._through[h:][self._first[h:]]).tolist()

    def quota(self, frames: int, batch_size: int, budget: int) -> int | None:
        """Owed inputs for a frame (`engine.schedule.replay_quota`; None: all that is owed).
        `frames`: the frames learned once this one is counted."""
        q = replay_quota(frames, batch_size, self.n_owed(), budget)
        return None if q < 0 else q

    # ------------------------------------------------------------ owing
    def owe(self, ids: np.ndarray, slots: np.ndarray, lengths: list[int], alone: list[bool]) -> None:
        """Append sequences (flat `ids` and `slots`, their `lengths`, each >= 1, and per sequence
        whether it feeds the SMN alone) after what is still owed."""
        n_seq = np.array(lengths, dtype=np.int64)
        if n_seq.size and n_seq.min() < 1:
            raise ValueError("every owed sequence holds at least its start")
        first = np.zeros(int(n_seq.sum()), dtype=np.bool_)
        first[np.cumsum(n_seq) - n_seq] = True
        through = np.repeat(~np.array(alone, dtype=np.bool_), n_seq)
        ids, slots = np.asarray(ids).astype(np.int64, copy=False), np.asarray(slots).astype(np.int64, copy=False)
        if ids.size != first.size or slots.size != first.size:
            raise ValueError(f"{ids.size} ids and {slots.size} slots for sequences of {first.size} inputs")
        h = self._head
        if h >= self._ids.size:  # (the common case: nothing is still owed)
            self._ids, self._slots, self._first, self._through = ids, slots, first, through
        else:
            self._ids = np.concatenate((self._ids[h:], ids))
            self._slots = np.concatenate((self._slots[h:], slots))
            self._first = np.concatenate((self._first[h:], first))
            self._through = np.concatenate((self._through[h:], through))
        self._head = 0

    def replace(self, queued: Queued) -> None:
        """Take the owed arrays the compiled queue built (`Queued`; none where it queued nothing)."""
        if queued.queued:
            self._ids, self._slots, self._first, self._through = queued[:4]
            self._head = 0

    def set_pending(self, seqs: list[list[int]], alone: list[bool], slot_of: dict) -> None:
        """Replace what is owed by these sequences of EPMN node ids (empty ones are dropped), with
        per sequence whether it feeds the SMN alone; `slot_of` maps a live id to its slot (an id
        it lacks is owed at slot -1: skipped)."""
        if len(seqs) != len(alone):
            raise ValueError(f"{len(seqs)} owed sequences but {len(alone)} flags of their layers")
        keep = [(list(seq), bool(a)) for seq, a in zip(seqs, alone) if len(seq)]
        ids = np.array([int(i) for seq, _ in keep for i in seq], dtype=np.int64)
        slots = np.array([slot_of.get(int(i), -1) for i in ids.tolist()], dtype=np.int64)
        self._head = self._ids.size  # nothing owed before these
        self.owe(ids, slots, [len(seq) for seq, _ in keep], [a for _, a in keep])

    def check_consistency(self) -> None:
        """Raise AssertionError where the owed arrays disagree or the head is mid-sequence."""
        owed = (self._ids, self._slots, self._first, self._through)
        assert len({a.size for a in owed}) == 1 and 0 <= self._head <= self._ids.size, "owed replay arrays disagree"
        assert self._head == self._ids.size or self._first[self._head], "owed replay starts mid-sequence"

    def clear(self) -> None:
        """Owe nothing."""
        self._head = self._ids.size

    # ------------------------------------------------------------ the schedule
    def starts(self, layer, schedule: str, n_random: int, rng) -> tuple[list[int], list[int]]:
        """The next replay's start slots in the EPMN `layer` (None: none) on `schedule`
        (MemoryParams.replay): (every live place, or the mini-batch's live winners once each in
        the order they first won; the `n_random` drawn extra starts of the recent schedule)."""
        if layer is None or schedule == "off":
            return [], []
        if schedule == "paper":
            return [int(s) for s in layer.live_slots()], []
        recent = list(dict.fromkeys(s for s in self.recent if layer.alive_[s]))
        return recent, self.drawn_starts(layer, n_random, rng).tolist()

    @staticmethod
    def drawn_starts(layer, n_random: int, rng) -> np.ndarray:
        """The recent schedule's random extra start slots (int64), drawn from `rng`."""
        k = min(n_random, layer.n_nodes)
        return draw_live(rng, layer.alive_, layer.high_, k) if k else _NO_SLOTS

    def queue_batch(self, layer, params, rng, queue_owed=None) -> None:
        """Owe the replay of the mini-batch that just ended (its winners in `recent`, which
        empties) on the EPMN `layer`, by `params` (a MemoryParams: replay, replay_depth,
        replay_random, replay_random_depth, replay_random_layers). `queue_owed`, where given, is
        the compiled queue (a callable on the kernel's arguments, giving a `Queued`): the recent
        schedule then queues in one call; the code after it is its reference."""
        depth = params.replay_depth
        drawn_depth = depth if params.replay_random_depth < 0 else params.replay_random_depth
        drawn_alone = params.replay_random_layers == "semantic"  # (drawn sequences feed the SMN alone)
        if queue_owed is not None and params.replay == "recent":
            drawn = self.drawn_starts(layer, params.replay_random, rng)
            recent = np.array(self.recent, dtype=np.int64)
            self.recent = []
            if layer.n_nodes < 2:
                return
            self.replace(Queued(*queue_owed((recent, layer.alive_, layer.succ_slots_, layer.ids_, depth, drawn,
                                             drawn_depth, drawn_alone, self._ids, self._slots, self._first,
                                             self._through, self._head))))
            return
        recent, drawn = self.starts(layer, params.replay, params.replay_random, rng)
        self.recent = []
        if layer is None or layer.n_nodes < 2:  # one place: nothing to consolidate, and no region to add
            return
        if not recent and not drawn:
            return
        flat, lengths = layer.replay_sequences(recent, depth)
        layer.replay_sequences(drawn, drawn_depth, flat, lengths)
        slots = np.array(flat, dtype=np.int64)
        self.owe(layer.ids_[slots], slots, lengths, [False] * len(recent) + [drawn_alone] * len(drawn))

    # ------------------------------------------------------------ feeding
    def take(self, budget: int | None, slot_of: dict) -> tuple[list[list[int | None]], list[bool], int]:
        """Hand out whole owed sequences, oldest first, while the inputs taken stay within `budget`
        (None: all), and at least one: (the sequences as slots by `slot_of`, None for an id no
        longer live; per sequence whether it feeds the SMN alone; the live inputs taken)."""
        ids, first, through = self._ids, self._first, self._through
        n, pos, fed = ids.size, self._head, 0
        seqs, alone = [], []
        while pos < n:
            q = pos + 1
            while q < n and not first[q]:
                q += 1
            if budget is not None and fed > 0 and fed + (q - pos) > budget:
                break
            seq = [slot_of.get(i) for i in ids[pos:q].tolist()]
            seqs.append(seq)
            alone.append(not through[pos])
            fed += len(seq) - seq.count(None)
            pos = q
        self._head = pos
        return seqs, alone, fed

    def advance(self, end: int) -> None:
        """The owed inputs before index `end` are fed."""
        if not self._head <= end <= self._ids.size:
            raise ValueError(f"owed end {end} outside {self._head} .. {self._ids.size}")
        self._head = end

    # ------------------------------------------------------------ persistence
    def get_state(self) -> tuple[dict[str, np.ndarray], dict]:
        """What is owed (arrays from the head on, copies) and the mini-batch's winners."""
        h = self._head
        arrays = {"ids": self._ids[h:].copy(), "slots": self._slots[h:].copy(), "first": self._first[h:].copy(),
                  "through": self._through[h:].copy()}
        return arrays, {"recent": [int(s) for s in self.recent]}

    def set_state(self, arrays: dict[str, np.ndarray], meta: dict) -> None:
        """The state `get_state` gave, checked: equal lengths, a sequence starting at input 0."""
        ids, slots = np.asarray(arrays["ids"], dtype=np.int64), np.asarray(arrays["slots"], dtype=np.int64)
        first, through = np.asarray(arrays["first"], dtype=np.bool_), np.asarray(arrays["through"], dtype=np.bool_)
        if not (ids.ndim == slots.ndim == first.ndim == through.ndim == 1
                and ids.size == slots.size == first.size == through.size):
            raise ValueError("the owed replay's arrays differ in shape")
        if ids.size and not first[0]:
            raise ValueError("the owed replay does not start with a sequence")
        recent = [int(s) for s in meta.get("recent", [])]
        self._ids, self._slots, self._first, self._through = ids.copy(), slots.copy(), first.copy(), through.copy()
        self._head = 0
        self.recent = recent
