"""Real-time behaviour: replay spread over frames within a budget, and BLAS thread limits."""

import math

import numpy as np
import pytest

from topomem import CompiledPaths, Memory, MemoryParams
from topomem.engine import threads
from topomem.engine.frames import FrameEngine
from topomem.model.irkm import IRKM

from test_memory import assert_same_map, loop_frame


def fed_per_frame(mem, n, start=0):
    """Observe n loop frames; per frame, the replay inputs fed (every one is an SMN step beside the
    frame's own, wherever it is fed: in the frame's compiled call or after it) and what was
    pending before it."""
    fed, owed_before = [], []
    for i in range(start, start + n):
        owed_before.append(sum(len(s) for s in mem.pending_))
        seen = mem.semantic.n_seen_ if mem.semantic is not None else 0
        f, p, h, z = loop_frame(i, 300)
        mem.observe(f, p, heading=h, label=z, time=0.2 * i)
        fed.append(mem.semantic.n_seen_ - seen - 1)
    return fed, owed_before


def feed_owed(mem):
    """Feed everything the memory owes (and not the current mini-batch's replay, as `replay`
    would): the frame engine's `replay_some` on the memory's replay queue."""
    return mem.engine.replay_some(mem.episodic, mem.semantic, mem.replay_queue, None,
                                  mem.params.replay_semantic_insertion)


def queue_batch(mem):
    """Owe the current mini-batch's replay (the replay queue's `queue_batch`, through the compiled queue)."""
    mem.replay_queue.queue_batch(mem.episodic, mem.params, mem.rng_, lambda args: mem.engine.call("queue_owed", args))


def test_replay_is_spread_over_the_next_mini_batch():
    mem = Memory(MemoryParams(batch_size=10), seed=1)
    fed, owed = fed_per_frame(mem, 60)
    # the frame that ends a mini-batch queues its replay and feeds none of it
    assert all(fed[i] == 0 for i in range(9, 60, 10) if owed[i] == 0)
    for b in range(1, 5):
        frames = range(10 * b, 10 * b + 10)
        total = owed[10 * b]
        assert total > 0
        # evenly spread: every frame feeds at most ceil(owed / 10) plus what whole sequences add
        # (a frame stops before a sequence that would pass its quota, so the quotas left rise, and
        # the frame that ends the mini-batch feeds what is left: up to two sequences over), and the
        # whole debt is paid within the mini-batch
        per = math.ceil(total / 10)
        assert max(fed[i] for i in frames) <= per + 2 * (mem.params.replay_depth + 1)
        assert sum(fed[i] for i in frames) <= total
        assert sum(fed[i] for i in frames) >= total - 2 * (mem.params.replay_depth + 1)  # pruned nodes skipped
        assert sum(1 for i in frames if fed[i] > 0) >= 5


def test_budget_caps_each_frame_and_the_rest_waits_for_the_batch_end():
    mem = Memory(MemoryParams(batch_size=10, replay_budget=4), seed=1)
    fed, owed = fed_per_frame(mem, 40)
    for i in range(10, 40):
        if i % 10 != 9:  # not the last frame of a mini-batch
            assert fed[i] <= 4
    assert max(fed) > 4  # the last frame of a mini-batch pays what is left


def test_all_at_once_schedule_is_topomem_0_1():
    mem = Memory(MemoryParams(batch_size=10, replay_budget=-1), seed=1)
    fed, owed = fed_per_frame(mem, 40)
    assert all(o == 0 for o in owed)
    assert all(fed[i] > 0 for i in range(9, 40, 10))
    assert all(fed[i] == 0 for i in range(40) if i % 10 != 9)


def test_replay_flushes_what_is_owed_and_restores_the_live_state():
    mem = Memory(seed=2)
    fed_per_frame(mem, 13)
    assert mem.pending_ and mem.recent_
    k = mem.episodic.kernel_.copy()
    prev = mem.episodic.prev_winner_
    owed = sum(len(s) for s in mem.pending_)
    assert mem.replay() >= owed
    assert mem.pending_ == [] and mem.recent_ == []
    assert np.array_equal(mem.episodic.kernel_, k) and mem.episodic.prev_winner_ == prev


def test_pending_sequence_with_a_pruned_node_skips_it():
    mem = Memory(seed=2)
    fed_per_frame(mem, 12)
    ep = mem.episodic
    victim = mem.pending_[0][0]
    ep.remove(ep.slot(victim))
    n = sum(len(s) for s in mem.pending_)
    gone = sum(s.count(victim) for s in mem.pending_)
    assert feed_owed(mem) == n - gone
    mem.check_consistency()


@pytest.mark.parametrize("engine_name", ["numba32", "numpy"])
def test_an_owed_input_whose_slot_a_new_place_took_is_skipped(monkeypatch, engine_name):
    """The owed replay keeps each input's slot as it was queued: once that place is removed and a
    new place takes the slot, the input is skipped (the new place is not replayed in its stead),
    by the compiled feed and by the reference alike."""
    monkeypatch.setenv("TOPOMEM_ENGINE", engine_name)
    mem = Memory(seed=2)
    fed_per_frame(mem, 12)
    ep = mem.episodic
    victim = mem.pending_[0][0]
    slot = ep.slot(victim)
    ep.remove(slot)
    far = ep.state_[ep.live_slots()[0], : ep.dim] + 50.0
    ep.new_node(far, np.zeros(ep.state_.shape[1] - ep.dim), 1.0)
    assert ep.alive_[slot] and int(ep.ids_[slot]) != victim  # the slot now holds another place
    before = ep.state_[slot].copy()
    n = sum(len(s) for s in mem.pending_)
    gone = sum(s.count(victim) for s in mem.pending_)
    assert feed_owed(mem) == n - gone
    assert mem.pending_ == []
    # the new place, far from every replayed weight, was not fed: its weight did not move
    assert np.array_equal(ep.state_[slot, : ep.dim], before[: ep.dim])
    mem.check_consistency()


def test_save_load_mid_debt_continues_identically(tmp_path):
    whole, part = Memory(seed=4), Memory(seed=4)
    fed_per_frame(whole, 90)
    fed_per_frame(part, 44)
    assert part.pending_  # saved while replay is still owed
    part.save(tmp_path / "m.db")
    resumed = Memory.load(tmp_path / "m.db")
    assert resumed.pending_ == part.pending_
    fed_per_frame(resumed, 46, start=44)
    assert_same_map(whole, resumed)
    assert resumed.pending_ == whole.pending_


@pytest.mark.parametrize("layers", ["semantic", "both"])
def test_drawn_sequences_feed_the_smn_alone_unless_both_layers_are_asked(layers):
    """replay_random_layers: the recent schedule's drawn sequences leave the EPMN as it was
    ("semantic": every place's weight, regularity and edges unchanged) while the SMN learns one
    input per replayed place, the place's own weight with its label; with "both" they go through
    the EPMN's learning too. The recent starts feed both layers either way."""
    import copy

    mem = Memory(MemoryParams(replay_random_layers=layers, replay_random=6), seed=5)
    fed_per_frame(mem, 60)
    mem.replay()  # nothing owed
    ep, sm = mem.episodic, mem.semantic
    queue_batch(mem)  # recent_ is empty now: six drawn sequences alone
    assert len(mem.pending_) == 6 and mem.pending_semantic_ == [layers == "semantic"] * 6
    inputs = sum(len(s) for s in mem.pending_)
    before = copy.deepcopy(mem)
    e_seen, s_seen = ep.n_seen_, sm.n_seen_
    assert feed_owed(mem) == inputs
    assert sm.n_seen_ == s_seen + inputs
    assert not np.array_equal(sm.state_, before.semantic.state_)
    same = (np.array_equal(ep.state_, before.episodic.state_) and np.array_equal(ep.regularity_, before.episodic.regularity_)
            and ep.edges_ == before.episodic.edges_)
    assert same == (layers == "semantic")
    assert ep.n_seen_ == e_seen + (0 if layers == "semantic" else inputs)
    # a mini-batch's own winners still replay through the EPMN
    fed_per_frame(mem, 10, start=60)
    assert mem.recent_ == [] and not any(mem.pending_semantic_[: len(mem.pending_) - 6])
    assert all(mem.pending_semantic_[-6:]) == (layers == "semantic")
    mem.check_consistency()


def test_thread_count_from_params_or_environment(monkeypatch):
    monkeypatch.delenv("TOPOMEM_THREADS", raising=False)
    assert threads.resolve(0) == 1 and threads.resolve(3) == 3
    monkeypatch.setenv("TOPOMEM_THREADS", "2")
    assert threads.resolve(0) == 2 and threads.resolve(1) == 1
    mem = Memory()
    mem.observe([1.0, 0.0], (0.0, 0.0))
    assert mem.episodic.threads == 2 and mem.semantic.threads == 2
    monkeypatch.setenv("TOPOMEM_THREADS", "many")
    with pytest.raises(ValueError, match="TOPOMEM_THREADS"):
        threads.resolve(0)
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="threads"):
            MemoryParams(threads=bad).validate()
    with pytest.raises(ValueError, match="replay_budget"):
        MemoryParams(replay_budget=-2).validate()


@pytest.mark.parametrize("n", [1, 2])
def test_reference_engine_runs_blas_within_the_limit(monkeypatch, n):
    monkeypatch.setenv("TOPOMEM_ENGINE", "numpy")
    seen = []
    orig = IRKM.energies

    def spy(self, x, context):
        seen.append(threads.blas_threads())
        return orig(self, x, context)

    monkeypatch.setattr(IRKM, "energies", spy)
    mem = Memory(MemoryParams(threads=n))
    for i in range(20):
        f, p, h, z = loop_frame(i)
        mem.observe(f, p, label=z)
    assert seen and set(seen) == {n}


# ------------------------------------------------------------------ the frame check's fast path
from hypothesis import given, settings, strategies as st  # noqa: E402


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**16),
    scale=st.sampled_from([1e-200, 1e-151, 1e-140, 1e-3, 1.0, 1e140, 1e151, 1e200]),
    bad=st.sampled_from([None, "nan", "inf", "far", "int-heading", "np-heading"]),
)
def test_fast_frame_check_gives_what_the_full_checks_give(seed, scale, bad):
    """Memory takes the common frame (float64 arrays, features neither huge nor tiny) through a
    shorter check. With it and with every frame sent through the full checks, a stream gives the
    same estimates and the same map bit for bit, and bad frames the same errors."""
    rng = np.random.default_rng(seed)

    def stream(mem):
        out = []
        for i in range(60):
            f, p, h, z = loop_frame(i, 300)
            f = np.asarray(f, dtype=np.float64) * scale * (1 + rng.random())
            p = np.asarray(p, dtype=np.float64)
            if i == 40 and bad == "nan":
                f[3] = np.nan
            elif i == 40 and bad == "inf":
                p = np.array([np.inf, 0.0])
            elif i == 40 and bad == "far":
                p = np.array([2e5, 0.0])
            elif bad == "int-heading":
                h = int(h)
            elif bad == "np-heading":
                h = np.float32(h)
            try:
                out.append(mem.observe(f, p, heading=h, label=z, time=0.2 * i))
            except ValueError as e:
                out.append(str(e))
        return out

    seed_rng = rng.bit_generator.state
    fast = Memory(MemoryParams(batch_size=7), seed=1)
    a = stream(fast)
    rng.bit_generator.state = seed_rng
    full = Memory(MemoryParams(batch_size=7), seed=1, paths=CompiledPaths(fast_checks=False))
    b = stream(full)
    for x, y in zip(a, b):
        if isinstance(x, str):
            assert x == y
        else:
            assert (x.episodic_node, x.semantic_node, x.label, x.activity) == (y.episodic_node, y.semantic_node, y.label, y.activity)
    assert_same_map(fast, full)
    assert (bad in ("nan", "inf", "far")) == any(isinstance(x, str) for x in a)


_FIRST_LOADS = r'''
import sys
import numpy as np
from numba.core.registry import CPUDispatcher
from topomem import Memory, MemoryParams
from topomem.engine import draw as _draw
from topomem.engine import edges as _edges
from topomem.engine import kernels as _kernels
from topomem import memory as M

if sys.argv[1] == "cold":  # the control: as if the kernels were warm already, so none is loaded early
    M._warmed = True


def loaded():
    return {(m.__name__, n): len(d.signatures) for m in (_kernels, _edges, _draw) for n, d in vars(m).items()
            if isinstance(d, CPUDispatcher)}


rng = np.random.default_rng(1)
feats = rng.normal(size=(300, 16))
# (one reserved region slot: replay calls that run out of them and go on in calls of their own)
mem = Memory(MemoryParams(batch_size=5), paths=M.CompiledPaths(replay_slots=1))
mem.observe(feats[0], np.zeros(2), label="a")
before = loaded()
for i in range(1, 150):  # labels that change, so that replay adds regions
    mem.observe(feats[i], np.array([0.2 * i, 0.0]), label="abc"[(i // 3) % 3])
mem.localize(feats[5], np.array([1.0, 0.0]))
for i in range(150, 220):
    mem.observe(feats[i - 150], np.array([0.2 * (i - 150), 0.1]), heading=0.0, odometry=True,
                label="abc"[(i // 3) % 3])
ep = mem.episodic
live = ep.live_slots()
ep.move_places(live[:3], ep.positions(live[:3]) + 0.2)
ep.remove(int(live[4]))
for i in range(220, 300):
    mem.observe(feats[i], np.array([0.2 * (i - 220), -0.1]), label="abc"[(i // 3) % 3])
mem.replay()
after = loaded()
print(sorted(k for k in after if after[k] != before.get(k)))
'''


def test_no_compiled_kernel_is_first_loaded_after_the_first_frame():
    """The first frame loads every kernel a run calls from Python (`memory.warm_kernels`), so that
    none stalls a frame deep in a run on its first use: in a fresh process, a stream with replay
    that outruns its reserved region slots, odometry frames, `localize`, moved and removed places
    and a final replay loads nothing new after the first frame. The control (the warm-up skipped)
    shows that the same stream does load kernels after its first frame."""
    import subprocess
    import sys

    def late(mode):
        out = subprocess.run([sys.executable, "-c", _FIRST_LOADS, mode], capture_output=True, text=True,
                             timeout=900, check=True)
        return out.stdout.strip().splitlines()[-1]

    assert late("warm") == "[]"
    cold = late("cold")
    assert cold != "[]" and "frame_replay" in cold


# ------------------------------------------------------------------ the frame kernels' entry points
@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**16), batch=st.sampled_from([3, 10]),
       replay=st.sampled_from(["recent", "off", "paper"]))
def test_every_frame_kernel_call_has_the_types_its_entry_point_was_taken_for(seed, batch, replay):
    """`Memory` calls the frame kernels through the entry points compiled for the first frame's
    argument types (`kernels.direct`, `FrameEngine.entry`), which check no type. Over a stream of every kind of input
    the checks let through (lists, float32, non-contiguous and read-only arrays, zero features,
    huge and tiny values, int positions, new labels, none), every call's arguments have exactly
    those types; and the map is the one the dispatchers give."""
    from topomem.engine import kernels as _kernels

    rng = np.random.default_rng(seed)
    frames = []
    for i in range(45):
        f, p, h, z = loop_frame(i, 300)
        f = np.asarray(f, dtype=np.float64)
        kind = int(rng.integers(0, 8))
        if kind == 1:
            f = list(f)
        elif kind == 2:
            f = f.astype(np.float32)
        elif kind == 3:
            f = np.repeat(f, 2)[::2]  # a strided view
        elif kind == 4:
            f = f.copy()
            f.flags.writeable = False
        elif kind == 5:
            f = np.repeat(np.zeros_like(f), 2)[::2]  # zero features, returned as they came
        elif kind == 6:
            f = f * float(rng.choice([1e-200, 1e200]))
        elif kind == 7:
            p = [int(p[0]), int(p[1])]
        frames.append((f, p, h, z if rng.random() < 0.9 else None))

    kept, calls, entry = {}, [], {}

    wrapped = {}

    class Checked(FrameEngine):
        def entry(self, name, args):
            if name in wrapped:
                return wrapped[name]
            call = super().entry(name, args)
            disp = getattr(_kernels, name)
            kept[name] = tuple(disp.typeof_pyval(a) for a in args)
            entry[name] = call is not disp

            def checked(*a):
                calls.append((name, tuple(disp.typeof_pyval(v) for v in a)))
                return call(*a)
            wrapped[name] = checked
            return checked

    mem = Memory(MemoryParams(batch_size=batch, replay=replay), seed=1)
    mem.engine = Checked()
    ref = Memory(MemoryParams(batch_size=batch, replay=replay), seed=1, paths=CompiledPaths(direct_calls=False))
    for f, p, h, z in frames:
        a = mem.observe(f, p, heading=h, label=z)
        b = ref.observe(f, p, heading=h, label=z)
        assert (a.episodic_node, a.semantic_node, a.label, a.activity) == (b.episodic_node, b.semantic_node, b.label, b.activity)
    assert "frame" in kept and all(entry.values())  # (the calls went through entry points)
    for name, types in calls:
        assert types == kept[name], name
    assert not ref.engine.entry_points()
    assert_same_map(mem, ref)
