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


# ----------------------------------------------------------------- the replay queue on its own
from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from topomem.model.replay import ReplayQueue  # noqa: E402

BATCH = st.lists(st.tuples(st.lists(st.integers(0, 50), min_size=1, max_size=5), st.booleans()), max_size=6)


def owe(queue, batch):
    """Owe a batch of (sequence of ids, feeds the SMN alone) with slot = id."""
    flat = np.array([i for seq, _ in batch for i in seq], dtype=np.int64)
    queue.owe(flat, flat, [len(seq) for seq, _ in batch], [a for _, a in batch])


@settings(max_examples=60, deadline=None)
@given(batches=st.lists(BATCH, min_size=1, max_size=4), budgets=st.lists(st.sampled_from([None, 0, 1, 3, 7]),
                                                                        min_size=1, max_size=6))
def test_a_queue_fed_batches_owes_them_oldest_first_and_hands_out_whole_sequences(batches, budgets):
    """Batches owed one after another are owed in that order (what is left of older ones first);
    `take` hands out whole sequences, oldest first, within the budget but at least one; after
    get_state / set_state the queue owes the same and hands out the same."""
    queue, want = ReplayQueue(), []
    for batch in batches:
        owe(queue, batch)
        want += [(seq, a) for seq, a in batch]
        assert queue.pending() == [s for s, _ in want]
        assert queue.pending_semantic() == [a for _, a in want]
        queue.check_consistency()
        arrays, meta = queue.get_state()
        copy = ReplayQueue()
        copy.set_state(arrays, meta)
        assert copy.pending() == queue.pending() and copy.pending_semantic() == queue.pending_semantic()
        for budget in budgets:
            seqs, alone, fed = queue.take(budget, {i: i for i in range(51)})
            got = copy.take(budget, {i: i for i in range(51)})
            assert (seqs, alone, fed) == got
            assert seqs == [s for s, _ in want[: len(seqs)]] and alone == [a for _, a in want[: len(seqs)]]
            assert fed == sum(len(s) for s in seqs)
            if want:
                assert seqs, "at least one sequence whenever something is owed"
                if budget is not None and len(seqs) > 1:
                    assert fed <= budget
                if budget is not None and len(seqs) < len(want):  # the next one would not fit
                    assert fed + len(want[len(seqs)][0]) > budget
            want = want[len(seqs):]
            assert queue.pending() == [s for s, _ in want]


def test_a_pruned_id_is_handed_out_as_none_and_not_counted():
    queue = ReplayQueue()
    owe(queue, [([1, 2, 3], False), ([4], True)])
    seqs, alone, fed = queue.take(None, {1: 10, 3: 30, 4: 40})  # 2 is gone
    assert seqs == [[10, None, 30], [40]] and alone == [False, True] and fed == 3
    assert not queue.owing() and queue.pending() == []


def test_the_quota_spreads_what_is_owed_over_the_frames_left():
    queue = ReplayQueue()
    owe(queue, [([i, i + 1], False) for i in range(0, 20, 2)])  # 20 inputs
    assert queue.n_owed() == 20
    assert queue.quota(11, 10, 0) == 2  # the first frame of a mini-batch of 10: 20 over 10 frames
    assert queue.quota(15, 10, 0) == 4  # 20 over the 6 frames left, rounded up
    assert queue.quota(15, 10, 3) == 3  # capped by the budget
    assert queue.quota(20, 10, 0) is None  # the mini-batch's last frame: all of it


def test_set_pending_maps_ids_to_slots_and_drops_empty_sequences():
    queue = ReplayQueue()
    queue.set_pending([[5, 6], [], [7]], [False, True, True], {5: 0, 7: 2})
    assert queue.pending() == [[5, 6], [7]] and queue.pending_semantic() == [False, True]
    assert queue.owed().slots.tolist() == [0, -1, 2]
    with pytest.raises(ValueError, match="flags"):
        queue.set_pending([[1]], [], {})


def test_set_state_refuses_arrays_that_disagree():
    queue = ReplayQueue()
    owe(queue, [([1, 2], False)])
    arrays, meta = queue.get_state()
    with pytest.raises(ValueError, match="shape"):
        ReplayQueue().set_state(dict(arrays, slots=arrays["slots"][:1]), meta)
    with pytest.raises(ValueError, match="start"):
        ReplayQueue().set_state(dict(arrays, first=np.zeros(2, dtype=bool)), meta)


def test_a_memory_saved_mid_debt_keeps_its_queue(tmp_path):
    """The queue a map file keeps (`pending_`, `pending_semantic_`, `recent_`) is the one the
    memory had; the loaded memory's queue get_state equals the saved one's."""
    mem = memory(replay_depth=2, replay_random=3)
    feed(mem, 0, 24)
    assert mem.pending_ and mem.recent_
    mem.save(tmp_path / "m.db")
    back = Memory.load(tmp_path / "m.db")
    (a, ma), (b, mb) = mem.replay_queue.get_state(), back.replay_queue.get_state()
    assert ma == mb and a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
