"""The replay queue on its own: fed mini-batches of frames, what it owes (`pending_`,
`pending_semantic_`), how the owed replay is spread over the next mini-batch, and `set_pending`.
On the compiled engine and on the NumPy reference (TOPOMEM_ENGINE=numpy)."""

import dataclasses

import numpy as np
import pytest

from topomem import Memory, MemoryParams
from topomem.memory import CompiledPaths


def look(i):
    x = 0.1 * i
    k = np.arange(1, 9)
    return np.concatenate([np.sin(0.9 * x * k), np.cos(0.7 * x * k + 1.0)])


@pytest.fixture(params=["compiled", "numpy"])
def engine(request, monkeypatch):
    if request.param == "numpy":
        monkeypatch.setenv("TOPOMEM_ENGINE", "numpy")
    else:
        monkeypatch.delenv("TOPOMEM_ENGINE", raising=False)
    return request.param


def memory(paths=None, **kw):
    return Memory(dataclasses.replace(MemoryParams(), **kw), seed=0, paths=paths)


def feed(mem, lo, hi):
    return [mem.observe(look(i), np.array([0.1 * i, 0.0]), label="ab"[(i // 7) % 2]) for i in range(lo, hi)]


def owed(mem):
    return sum(len(s) for s in mem.pending_)


@pytest.mark.parametrize("queue_compiled", [True, False])
def test_a_mini_batch_owes_sequences_from_its_winners_and_from_drawn_places(engine, queue_compiled):
    mem = memory(CompiledPaths(queue_compiled=queue_compiled), replay_depth=3, replay_random=4, replay_random_depth=0)
    ests = feed(mem, 0, 30)  # three mini-batches of 10
    batch = [e.episodic_node for e in ests[20:30]]
    seqs, alone = mem.pending_, mem.pending_semantic_
    assert len(seqs) == len(alone) and seqs
    recent = [s for s, a in zip(seqs, alone) if not a]
    drawn = [s for s, a in zip(seqs, alone) if a]
    # the recent sequences start at the batch's winners, once each, in the order they first won
    assert [s[0] for s in recent] == list(dict.fromkeys(batch))
    assert all(1 <= len(s) <= 4 for s in recent)
    assert any(len(s) > 1 for s in recent)
    # the drawn ones: replay_random of them, replay_random_depth 0 steps on (their start alone)
    assert len(drawn) == 4 and all(len(s) == 1 for s in drawn)
    live = set(mem.place_ids().tolist())
    assert all(i in live for s in seqs for i in s)


def test_the_owed_replay_is_spread_over_the_next_mini_batch(engine):
    """What a mini-batch owes is fed over the frames of the next one, a share each frame: some of it
    still owed on its last frame but one, none of it left after its last frame."""
    mem = memory(replay_depth=3, replay_random=10)
    feed(mem, 0, 20)
    before = owed(mem)
    assert before >= 20
    left, won = [], []
    for i in range(20, 30):
        won += [e.episodic_node for e in feed(mem, i, i + 1)]
        left.append(owed(mem))
    assert all(a >= b for a, b in zip(left[:-2], left[1:-1]))
    assert left[0] < before  # fed from the first frame on ...
    assert left[4] >= 0.3 * before  # ... a share at a time
    assert left[-2] > 0, left  # the last frame but one leaves some for the last
    # the last frame fed the rest: what is owed now is the new mini-batch's alone
    recent = [s[0] for s, a in zip(mem.pending_, mem.pending_semantic_) if not a]
    assert recent == list(dict.fromkeys(won))


def test_a_budget_feeds_one_whole_sequence_a_frame(engine):
    """replay_budget 1: each frame feeds one sequence (at least one, whole, even though it is longer
    than the budget), the last frame of the mini-batch the rest."""
    mem = memory(replay_depth=3, replay_random=10, replay_budget=1)
    feed(mem, 0, 20)
    n = [len(mem.pending_)]
    for i in range(20, 29):
        feed(mem, i, i + 1)
        n.append(len(mem.pending_))
    assert n[0] >= 10
    assert np.all(np.diff(n) == -1), n


@pytest.mark.parametrize("seqs, alone", [
    ([[3, 4, 5], [7], [1, 2]], [False, True, False]),
    ([[9, 8, 7, 6]], [True]),
    ([], []),
])
def test_set_pending_round_trips(seqs, alone):
    mem = memory()
    feed(mem, 0, 5)
    mem.set_pending(seqs, alone)
    assert mem.pending_ == seqs
    assert mem.pending_semantic_ == alone
    mem.check_consistency()


def test_replay_feeds_everything_owed_and_says_how_much(engine):
    mem = memory(replay_depth=2, replay_random=3)
    feed(mem, 0, 25)
    total = owed(mem)
    # what the current (unfinished) mini-batch will owe is queued by replay() too
    fed = mem.replay()
    assert fed >= total and mem.pending_ == []
    mem.check_consistency()
