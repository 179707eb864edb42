"""The compiled step against the NumPy reference.

Tolerances: the numba engine (float64 throughout) must make the same decisions as the reference on
every frame (winner, second, insertion, edges, labels) and keep every learned array within 1e-9
relative (the sums run in another order than BLAS's). The numba32 engine reads the feature columns
in float32: its energies must agree with the reference within 1e-5 absolute, and where the best two
nodes are further apart than that, it must pick the same winner. Its position bound (nodes whose
K is provably 0 are not computed) must change nothing: with and without it, every decision and
every learned array is the same bit for bit.
"""

import dataclasses
import os
from contextlib import contextmanager

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from topomem import CompiledPaths, Memory, MemoryParams
from topomem.engine import vcounts as _vcounts
from topomem.engine.frames import FrameEngine
from topomem.model import irkm as irkm_module
from topomem.model.irkm import IRKM, default_engine, kernels, load_kernels
from topomem.params import LayerParams

from test_memory import assert_same_map, snapshot


@contextmanager
def engine(name):
    old = os.environ.get("TOPOMEM_ENGINE")
    os.environ["TOPOMEM_ENGINE"] = name
    try:
        yield
    finally:
        if old is None:
            del os.environ["TOPOMEM_ENGINE"]
        else:
            os.environ["TOPOMEM_ENGINE"] = old


def stream(seed, n, dim, labelled):
    rng = np.random.default_rng(seed)
    walk = np.cumsum(rng.normal(0, 0.15, (n, 2)), axis=0)
    smooth = np.cumsum(rng.normal(0, 0.3, (n, dim)), axis=0)  # features that change along the walk
    labels = [str(int(p[0] > 0) + 2 * int(p[1] > 0)) if rng.random() < labelled else None for p in walk]
    return smooth, walk, labels


def run(name, params, seed, frames):
    with engine(name):
        mem = Memory(params, seed=seed)
        ests = [mem.observe(f, p, label=z) for f, p, z in zip(*frames)]
        loc = [mem.localize(f, p) for f, p in zip(frames[0][::7], frames[1][::7])]
    return mem, ests, loc


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**16),
    n=st.integers(3, 150),
    dim=st.integers(1, 12),
    labelled=st.floats(0, 1),
    context=st.sampled_from(["none", "features", "all"]),
    replay=st.sampled_from(["recent", "paper", "off"]),
    rho_label=st.sampled_from([0.0, 0.5, 1.0]),
)
def test_numba_engine_matches_the_reference(seed, n, dim, labelled, context, replay, rho_label):
    layer = LayerParams(context=context, rho_r=0.3, tau_b=0.9, sigma2=5.0)
    # the EPMN's label test (rho_label) runs inside the compiled step too
    params = MemoryParams(episodic=dataclasses.replace(layer, rho_label=rho_label), semantic=layer, replay=replay,
                          batch_size=7)
    frames = stream(seed, n, dim, labelled)
    ref, ref_est, ref_loc = run("numpy", params, seed, frames)
    got, got_est, got_loc = run("numba", params, seed, frames)
    for a, b in zip(ref_est + ref_loc, got_est + got_loc):
        assert (a.episodic_node, a.semantic_node, a.label, a.inserted) == (b.episodic_node, b.semantic_node, b.label, b.inserted)
        assert a.activity == pytest.approx(b.activity, rel=1e-9, abs=1e-300)
    got.check_consistency()
    for lr, lg in ((ref.episodic, got.episodic), (ref.semantic, got.semantic)):
        assert lr.edges_ == lg.edges_ and lr.next_ == lg.next_ and lr.free_ == lg.free_
        n_ = lr.high_
        assert lg.high_ == n_
        for name in ("state_", "regularity_", "kernel_", "labels_", "sqnorm_"):
            a, b = getattr(lr, name)[:n_], getattr(lg, name)[:n_]
            assert np.allclose(a, b, rtol=1e-9, atol=1e-12), name


def random_layer(rng, n, n_features, engine_name, context_dims):
    """A layer of n nodes with COLD-like inputs: unit-norm features, positions / 0.15 m up to 30 m."""
    dim = n_features + 2
    net = IRKM(LayerParams(context="all"), dim, context_dims, low_dims=n_features, engine=engine_name)
    for _ in range(n):
        f = rng.normal(size=n_features)
        w = np.concatenate((f / np.linalg.norm(f), rng.uniform(-30, 30, 2) / 0.15))
        net.new_node(w, w[:context_dims] + rng.normal(0, 0.05, context_dims), 1.0)
    net.n_seen_ = n
    return net


@pytest.mark.parametrize("context_dims", [0, 64, 66])
def test_float32_engine_energies_within_tolerance(context_dims):
    rng = np.random.default_rng(7)
    ref = random_layer(rng, 300, 64, "numpy", context_dims)
    f32 = random_layer(np.random.default_rng(7), 300, 64, "numba32", context_dims)
    ref.remove(17)  # a free slot in the middle
    f32.remove(17)
    decided = 0
    for k in range(200):
        # queries near a stored node: the hard case, where nearby places compete
        j = int(rng.choice(ref.live_slots()))
        x = ref.weights_[j] + rng.normal(0, 0.02, ref.dim)
        ctx = ref.global_context()
        t = ref.energies(x, ctx)
        r_ref = ref.step(x, learn=False)
        r_32 = f32.step(x, learn=False)
        live = ref.alive_[: ref.high_]
        # exp(-T) has slope at most 1, so 1e-5 on T bounds K too
        assert np.allclose(ref.kernel_[: ref.high_][live], f32.kernel_[: f32.high_][live], rtol=0, atol=1e-5)
        assert np.all(f32.kernel_[: f32.high_][~live] == 0.0)
        order = np.sort(t[live])
        if order[1] - order[0] > 1e-5:
            assert r_32.best == r_ref.best
            decided += 1
    assert decided > 150
    # with the position bound at work: nodes up to 60 m apart (in random order, so a block of four
    # slots spans much of the square and a quarter of the blocks lies beyond 8.6 m)
    # (with position context the boxes span the contexts' positions too, and little is skipped)
    assert f32.use_bound and f32.scan_rows_[0] < (0.8 if context_dims == 0 else 1.0) * f32.scan_slots_[0]


def test_engine_choice_is_checked(monkeypatch):
    monkeypatch.setenv("TOPOMEM_ENGINE", "fortran")
    with pytest.raises(ValueError, match="TOPOMEM_ENGINE"):
        default_engine()
    monkeypatch.delenv("TOPOMEM_ENGINE")
    assert default_engine() == "numba32"
    with pytest.raises(ValueError, match="engine"):
        IRKM(LayerParams(), 3, 0, engine="cuda")


# ------------------------------------------------------------------ the position bound
# numba32 skips the blocks of four slots whose box of positions puts every node's energy at or
# above _kernels.BOUND_T, where exp(-T) is exactly 0.0: with and without it, everything must be
# the same bit for bit.

BOUND = {"on": True}  # the position bound of the memories `run_events` makes (`CompiledPaths.position_bound`)


@contextmanager
def bound(on):
    old = BOUND["on"]
    BOUND["on"] = on
    try:
        yield
    finally:
        BOUND["on"] = old


def wide_stream(seed, n, dim, labelled, step_m):
    """A walk of `step_m` per frame (far beyond the bound's 8.6 m radius within a few hundred
    frames), features a smooth function of the walk."""
    rng = np.random.default_rng(seed)
    walk = np.cumsum(rng.normal(0, step_m, (n, 2)), axis=0)
    proj = rng.normal(0, 0.5, (dim, 2))
    feats = np.cos(walk @ proj.T + np.arange(dim))
    labels = [str(int(p[0] // 5)) if rng.random() < labelled else None for p in walk]
    return feats, walk, labels


def run_events(frames, params, seed, moves, paths=None):
    """Observe the frames; at given frames move some places (as loop closure does) or remove one,
    so that the boxes must follow insertion, adaptation, moves and removal."""
    paths = dataclasses.replace(CompiledPaths() if paths is None else paths, position_bound=BOUND["on"])
    with engine("numba32"):
        mem = Memory(params, seed=seed, paths=paths)
        ests = []
        for k, (f, p, z) in enumerate(zip(*frames)):
            ests.append(mem.observe(f, p, label=z))
            if k in moves and mem.episodic.n_nodes > 4:
                ep = mem.episodic
                live = ep.live_slots()
                kind, amount = moves[k]
                if kind == "move":
                    pick = live[:: max(1, live.size // 5)]
                    ep.move_places(pick, ep.positions(pick) + amount)
                else:
                    ep.remove(int(live[int(amount) % live.size]))
        loc = [mem.localize(f, p) for f, p in zip(frames[0][::5], frames[1][::5])]
    return mem, ests, loc


def assert_identical(a, b):
    (ma, ea, la), (mb, eb, lb) = a, b
    for x, y in zip(ea + la, eb + lb):
        assert (x.episodic_node, x.semantic_node, x.label, x.inserted) == (y.episodic_node, y.semantic_node, y.label, y.inserted)
        assert x.activity == y.activity and x.semantic_activity == y.semantic_activity
        assert np.array_equal(x.position, y.position)
    assert_same_map(ma, mb)
    for la_, lb_ in ((ma.episodic, mb.episodic), (ma.semantic, mb.semantic)):
        n = la_.high_
        assert np.array_equal(la_.kernel_[:n], lb_.kernel_[:n]) and np.array_equal(la_.sqnorm_[:n], lb_.sqnorm_[:n])


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**16),
    n=st.integers(3, 220),
    dim=st.integers(1, 24),
    labelled=st.floats(0, 1),
    step_m=st.sampled_from([0.05, 0.5, 3.0]),
    scale=st.sampled_from([0.05, 0.15, 0.5]),
    context=st.sampled_from(["none", "features", "all"]),
    replay=st.sampled_from(["recent", "off"]),
    events=st.dictionaries(st.integers(0, 220), st.tuples(st.sampled_from(["move", "remove"]),
                                                          st.floats(-30, 30)), max_size=6),
)
def test_position_bound_is_bit_exact(seed, n, dim, labelled, step_m, scale, context, replay, events):
    layer = LayerParams(context=context, rho_r=0.3, tau_b=0.9, sigma2=5.0)
    params = MemoryParams(episodic=layer, semantic=layer, replay=replay, batch_size=7, position_scale_m=scale)
    frames = wide_stream(seed, n, dim, labelled, step_m)
    with bound(False):
        plain = run_events(frames, params, seed, events)
    with bound(True):
        bounded = run_events(frames, params, seed, events)
    assert_identical(plain, bounded)
    bounded[0].check_consistency()
    assert np.array_equal(plain[0].episodic.scan_rows_, plain[0].episodic.scan_slots_)


# places moved (as loop closure does) or removed at some frames of a stream (`run_events`)
EVENTS = st.dictionaries(st.integers(0, 160), st.tuples(st.sampled_from(["move", "remove"]), st.floats(-3, 3)),
                         max_size=4)


# a stream of `wide_stream` (seed, frames, share labelled) for the tests that compare two ways
STREAM = dict(seed=st.integers(0, 2**16), n=st.integers(30, 160), labelled=st.sampled_from([0.0, 0.5, 1.0]))


def both_ways(name, frames, params, seed, events, **paths):
    """`run_events` with the compiled path `name` (`CompiledPaths`) off, then on (`paths`: the other
    fields of both)."""
    return (run_events(frames, params, seed, events, CompiledPaths(**{name: False}, **paths)),
            run_events(frames, params, seed, events, CompiledPaths(**paths)))


@settings(max_examples=20, deadline=None)
@given(
    **STREAM,
    replay=st.sampled_from(["recent", "off"]),
    rho_label=st.sampled_from([0.0, 1.0]),
    events=EVENTS,
)
def test_a_frame_through_both_layers_in_one_call_is_the_two_steps(seed, n, labelled, replay, rho_label, events):
    """`_kernels.frame` (the live frame's EPMN and SMN steps in one call) against the layers stepped
    one by one: every estimate, region label included, and every learned array the same, with
    insertions, the EPMN's label test, replay, moved and removed places between frames."""
    params = MemoryParams(episodic=dataclasses.replace(MemoryParams().episodic, rho_label=rho_label), replay=replay,
                          batch_size=7)
    frames = wide_stream(seed, n, 12, labelled, 0.3)
    apart, joined = both_ways("fuse_layers", frames, params, seed, events)
    assert_identical(apart, joined)
    assert [e.region_label for e in apart[1]] == [e.region_label for e in joined[1]]
    joined[0].check_consistency()


@settings(max_examples=20, deadline=None)
@given(
    **STREAM,
    replay=st.sampled_from(["recent", "paper"]),
    layers=st.sampled_from(["semantic", "both"]),
    insertion=st.booleans(),
    budget=st.sampled_from([0, 2]),
    reserved=st.sampled_from([1, 16]),
    events=EVENTS,
)
def test_the_frames_replay_in_its_own_call_is_the_replay_after_it(seed, n, labelled, replay, layers, insertion,
                                                                   budget, reserved, events):
    """`_kernels.frame_replay` (a frame and its share of the owed replay in one call) against the
    frame's call and the replay's calls after it: every estimate (the place's position is read
    before the replay moves it), every learned array, the regions replay makes (their slots after
    the one the frame may take) and the debt the same, with moved and removed places between frames.
    With one slot reserved for the regions a replay call may make, the replay that makes more
    goes on in calls after the frame's, from the recurrence the frame's call kept."""
    params = MemoryParams(replay=replay, replay_random_layers=layers, replay_semantic_insertion=insertion,
                          replay_budget=budget, batch_size=7)
    frames = wide_stream(seed, n, 12, labelled, 0.3)
    apart, joined = both_ways("fold_replay", frames, params, seed, events, replay_slots=reserved)
    assert_identical(apart, joined)
    assert apart[0].pending_ == joined[0].pending_
    assert apart[0].semantic.n_seen_ == joined[0].semantic.n_seen_
    joined[0].check_consistency()


@settings(max_examples=20, deadline=None)
@given(
    **STREAM,
    layers=st.sampled_from(["semantic", "both"]),
    depth=st.integers(0, 3),
    drawn=st.sampled_from([0, 3, 10]),
    drawn_depth=st.sampled_from([-1, 0, 2]),
    budget=st.sampled_from([0, -1, 2]),
    events=EVENTS,
)
def test_the_compiled_replay_queue_is_the_python_queue(seed, n, labelled, layers, depth, drawn, drawn_depth, budget,
                                                       events):
    """`_kernels.queue_owed` (a mini-batch's replay queued in one compiled call, from the kept
    successors by slot) against `_queue_replay`'s Python code (`_replay_starts`,
    `replay_sequences`, `_owe`): the same sequences owed, so the same map, with places moved and
    removed between frames (removal takes successors away). `check_consistency` holds the
    successors by slot to the kept ones."""
    params = MemoryParams(replay_random_layers=layers, replay_depth=depth, replay_random=drawn,
                          replay_random_depth=drawn_depth, replay_budget=budget, batch_size=7)
    frames = wide_stream(seed, n, 12, labelled, 0.3)
    python, compiled = both_ways("queue_compiled", frames, params, seed, events)
    assert_identical(python, compiled)
    assert python[0].pending_ == compiled[0].pending_
    assert python[0].pending_semantic_ == compiled[0].pending_semantic_
    assert python[0].semantic.n_seen_ == compiled[0].semantic.n_seen_
    compiled[0].check_consistency()


def test_position_bound_skips_far_places_and_falls_back_when_all_are_far():
    """On a long corridor most places lie beyond the bound and are not computed; a frame far from
    every place (a jump of 100 m) makes the pass compute them all, and decides as without it."""
    frames = wide_stream(3, 600, 16, 1.0, 0.0)
    walk = np.column_stack((np.arange(600) * 0.1, np.zeros(600)))  # 60 m straight
    frames = (frames[0], walk, frames[2])
    far = (np.concatenate((frames[0], frames[0][:1])), np.vstack((walk, [[160.0, 0.0]])), frames[2] + [None])
    with bound(False):
        plain = run_events(far, MemoryParams(), 0, {})
    with bound(True):
        bounded = run_events(far, MemoryParams(), 0, {})
    assert_identical(plain, bounded)
    ep = bounded[0].episodic
    assert ep.scan_rows_.sum() < 0.5 * ep.scan_slots_.sum()  # most of the corridor is beyond 8.6 m
    # the jump: nothing within the bound, so every block was computed and the winner is the
    # place nearest the jump, as without the bound
    assert bounded[1][600].episodic_node == plain[1][600].episodic_node


def test_bounded_scan_matches_the_full_pass_on_random_layers():
    """The kernel itself, on layers with dead slots, sizes not a multiple of four, K(t-1) mixed
    0 and not, queries near nodes and far from all of them."""
    assert load_kernels()
    k_ = kernels()
    rng = np.random.default_rng(11)
    skipped = 0
    settled = 0  # queries far from every node whose fallback computed only the blocks nearest them
    passed = 0  # queries where the row test (IRKM.row_test) computed fewer rows than the block test
    for trial in range(30):
        nf = int(rng.integers(1, 40))
        ctx = int(rng.choice([0, nf, nf + 2]))
        net = random_layer(rng, int(rng.integers(3, 300)), nf, "numba32", ctx)
        for s in rng.choice(net.live_slots(), size=3, replace=False):
            net.remove(int(s))
        net.kernel_[: net.high_] *= rng.random(net.high_) < 0.5
        p = net.params
        for k in range(20):
            x = net.weights_[int(rng.choice(net.live_slots()))] + rng.normal(0, 0.3, net.dim)
            if k % 5 == 0:
                x[nf:] += 1000.0  # far from every node: the fallback
            elif k % 5 == 1:  # anywhere on the map: often no node near, though blocks and groups span it
                x[nf:nf + 2] = rng.uniform(-200.0, 200.0, 2)
            prev = int(rng.choice(net.live_slots())) if ctx else -1
            out = []
            for on, row_test in ((False, False), (True, False), (True, True)):
                kern = net.kernel_.copy()
                # (every group marked as holding K != 0: the kernel given is another array)
                args = dict(zip(k_.LAYER_FIELDS, net.kernel_args()), kernel=kern, kdirty=np.ones_like(net.kernel_args()[-1]))
                pf = args["pf"]
                consts = (p.beta, pf[k_.P_C_IN], pf[k_.P_C_REC], k_.BOUND_T)
                r = k_.scan(x, prev, tuple(args.values()), net.high_, net.zero, consts, on, row_test, False)
                out.append((r, kern))
            (r0, k0), (r1, k1), (r2, k2) = out
            assert r0[:3] == r1[:3] == r2[:3]
            assert np.array_equal(k0, k1) and np.array_equal(k0, k2)
            skipped += r1[3] < r0[3]
            settled += k % 5 == 0 and r1[3] < r0[3]
            passed += r2[3] < r1[3]
    assert skipped > 100  # positions up to 30 m apart: the bound prunes most queries
    # a query 1000 units from every node has none below the bound: the fallback computes blocks
    # nearest first and stops once the rest lie beyond the second's T, not all of them
    assert settled > 60
    # the slots are in random order of position, so blocks below the bound hold rows beyond it,
    # which the row test passes over
    assert passed > 100


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 300), st.sampled_from(["float32", "float64"]), st.integers(0, 2**31 - 1))
def test_four_rows_anywhere_sum_as_a_block_of_four(width, dtype, seed):
    """`_kernels._dot4_rows` (the row test's dot products, four rows from anywhere) gives each row
    the sum `_dot4` gives it in its own block, in whichever of the four places the row is: the
    row test's exactness rests on it."""
    assert load_kernels()
    k_ = kernels()
    rng = np.random.default_rng(seed)
    low = rng.normal(0, 0.1, (16, width)).astype(dtype)
    q = rng.normal(0, 0.1, width).astype(dtype)
    zero = np.dtype(dtype).type(0.0)
    block = np.concatenate([k_.dot4(low, q, j, zero) for j in range(0, 16, 4)])
    for _ in range(20):
        rows = rng.integers(0, 16, 4)
        assert list(k_.dot4_rows(low, q, *rows, zero)) == [block[j] for j in rows]


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(-3, 3))
def test_the_two_column_block_bound_is_the_general_one(seed, exponent):
    """`_kernels._block_bound2` (the pass's box test where the high columns are the two positions)
    gives the value `_block_bound` gives, bit for bit, for queries inside, beside, on the edge of
    and away from boxes, empty boxes and boxes of one point: the pass skips on it."""
    assert load_kernels()
    k_ = kernels()
    rng = np.random.default_rng(seed)
    scale = 10.0 ** exponent
    box = np.sort(rng.normal(0, scale, (64, 2, 2)), axis=2).transpose(0, 2, 1).reshape(64, 4)  # lo0 lo1 up0 up1
    box[:8] = box[:8, [2, 3, 0, 1]]  # empty boxes: min > max
    box[8:16, 2:] = box[8:16, :2]  # one point
    hi_cols = np.array([5, 6])
    alpha = np.ones(7)
    alpha[5:] = rng.uniform(0.01, 2.0, 2)
    c_in = float(rng.uniform(0.1, 2.0))
    for _ in range(20):
        q = rng.normal(0, 2 * scale, 7)
        if rng.random() < 0.3:  # on an edge of one of the boxes
            b = int(rng.integers(0, 64))
            q[5], q[6] = box[b, int(rng.integers(0, 2)) * 2], box[b, 1 + int(rng.integers(0, 2)) * 2]
        for b in range(64):
            want = k_.block_bound(box, b, q, hi_cols, alpha, c_in)
            got = k_.block_bound2(box, b, q[5], q[6], alpha[5], alpha[6], c_in)
            assert got == want or (np.isinf(got) and np.isinf(want)), (b, got, want)


def test_stale_box_is_caught():
    """A planted bug: a place moved without its box following. The bounded pass then skips it
    where it now lies and picks another place, which the comparison with the full pass shows (so
    the tests above would catch a move that skipped refresh)."""
    rng = np.random.default_rng(5)
    net = random_layer(rng, 200, 8, "numba32", 0)
    j = int(net.live_slots()[10])
    mates = net.hi_[4 * (j // 4): 4 * (j // 4) + 4]
    # a node further than 10 m (in l_p units) from j's block mates; j moves onto its position
    far = [int(s) for s in net.live_slots() if s // 4 != j // 4
           and np.min(np.linalg.norm(mates - net.hi_[s], axis=1)) > 10.0 / 0.15]
    k = far[0]
    target = net.weights_[j].copy()
    target[8:] = net.weights_[k, 8:]
    net.state_[j, : net.dim] = target
    a = dict(zip(kernels().LAYER_FIELDS, net.kernel_args()))
    kernels().refresh(net.state_, np.array([j]), a["alpha"], a["low_cols"], a["hi_cols"], net.sqnorm_,
                      True, net.low_, net.lown_, net.hi_, net.alive_, np.zeros_like(net.box_))  # box not kept
    kernel = net.kernel_.copy()
    stale = net.step(target, learn=False)
    net.refresh_norm(j)  # the box follows now
    net.kernel_[:] = kernel
    fresh = net.step(target, learn=False)
    assert fresh.best == j and stale.best != j


@pytest.mark.needs_data
def test_position_bound_is_bit_exact_on_a_real_run():
    """Saarbrücken seq1 (COLD), its first 400 frames through the simulated camera and the CNN, learned
    with the default parameters with and without the bound: the same maps bit for bit."""
    from itertools import islice

    from conftest import DATA
    from topomem.io.datasets import open_source
    from topomem.eval.metrics import Featurizer

    src = open_source(str(DATA / "cold" / "saarbruecken" / "seq1_cloudy1"))
    frames = list(islice(src.frames(), 400))
    feats = Featurizer("auto", seed=0).batch(frames)
    data = (list(feats), [fr.pose[:2] for fr in frames], [fr.label for fr in frames])
    with bound(False):
        plain = run_events(data, MemoryParams(), 0, {})
    with bound(True):
        bounded = run_events(data, MemoryParams(), 0, {})
    assert_identical(plain, bounded)
    assert bounded[0].episodic.n_nodes > 100


def test_negligible_k_written_as_zero_changes_no_energy_and_a_looser_bound_is_caught(monkeypatch):
    """The compiled pass writes K = 0 from T >= BOUND_T (40) on. Against the pass that keeps every
    K = exp(-T) (a threshold of 746, where exp(-T) is exactly 0.0 in float64), every estimate,
    activity, weight and saved array is the same bit for bit; only those K differ, by less than
    exp(-40). A planted threshold of 20 (K up to 2e-9 dropped) changes the activities: caught."""
    frames = wide_stream(8, 400, 16, 1.0, 0.3)
    params = MemoryParams(position_scale_m=0.05, replay="recent", batch_size=7)
    monkeypatch.setattr(kernels(), "BOUND_T", 746.0)
    with bound(False):
        exact = run_events(frames, params, 0, {})
    monkeypatch.setattr(kernels(), "BOUND_T", 40.0)
    with bound(True):
        bounded = run_events(frames, params, 0, {})
    (me, ee, le), (mb, eb, lb) = exact, bounded
    for x, y in zip(ee + le, eb + lb):
        assert (x.episodic_node, x.semantic_node, x.inserted) == (y.episodic_node, y.semantic_node, y.inserted)
        assert x.activity == y.activity and x.semantic_activity == y.semantic_activity
    se, sb = snapshot(me), snapshot(mb)
    assert se.keys() == sb.keys()
    for k in se:
        if not k.endswith("/kernel"):
            assert np.array_equal(se[k], sb[k]), k
    dropped = 0
    for a, b in ((me.episodic, mb.episodic), (me.semantic, mb.semantic)):
        n = a.high_
        assert np.array_equal(a.state_[:n], b.state_[:n]) and np.array_equal(a.regularity_[:n], b.regularity_[:n])
        diff = np.abs(a.kernel_[:n] - b.kernel_[:n])
        assert diff.max() < np.exp(-40.0)
        dropped += int(np.count_nonzero(diff))
    assert dropped > 0  # the threshold did write some K as 0
    ep = mb.episodic
    assert ep.scan_rows_.sum() < 0.6 * ep.scan_slots_.sum()
    monkeypatch.setattr(kernels(), "BOUND_T", 20.0)
    with bound(True):
        loose = run_events(frames, params, 0, {})
    assert any(x.activity != y.activity for x, y in zip(ee + le, loose[1] + loose[2]))


# ----------------------------------------------------------------- the whole step and replay compiled
# The compiled engines run a layer's step in one call and a replay's inputs in one call, over the
# GWR edges held as arrays. The reference loop (`Memory._feed`) and the compiled one must leave the
# same memory bit for bit, including the region insertions replay makes, inputs of places pruned
# since they were queued, sequences that feed the SMN alone (replay_random_layers), and edge rows
# that fill up and must widen halfway through.

@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**16), n=st.integers(20, 160), labelled=st.floats(0, 1),
       depth=st.integers(1, 6), starts=st.integers(1, 40), dead=st.floats(0, 0.3), alone=st.floats(0, 1))
def test_compiled_replay_feeds_as_the_reference_loop(seed, n, labelled, depth, starts, dead, alone):
    old, irkm_module.INITIAL_DEGREE = irkm_module.INITIAL_DEGREE, 4  # rows fill and widen often
    try:
        _replay_both_ways(seed, n, labelled, depth, starts, dead, alone)
    finally:
        irkm_module.INITIAL_DEGREE = old


def _replay_both_ways(seed, n, labelled, depth, starts, dead, alone):
    import copy

    layer = LayerParams(context="features", rho_r=0.3, tau_b=0.9, sigma2=5.0)
    params = MemoryParams(episodic=layer, semantic=layer, replay="off", batch_size=7)
    frames = wide_stream(seed, n, 8, labelled, 0.3)
    with engine("numba32"):
        mem = Memory(params, seed=seed, paths=CompiledPaths(replay_slots=1))  # the region slots run out
        for f, p, z in zip(*frames):
            mem.observe(f, p, label=z)
    ep = mem.episodic
    assert ep.nbr_.shape[1] >= 4
    rng = np.random.default_rng(seed)
    live = ep.live_slots()
    seqs = [ep.replay_sequence(int(s), depth) for s in rng.choice(live, size=starts)]
    seqs = [[None if rng.random() < dead else u for u in seq] for seq in seqs]
    semantic = [bool(rng.random() < alone) for _ in seqs]
    # the same debt owed as ids (a place gone since it was queued: an id no place holds)
    gone = int(ep.next_id_) + 1000
    owed = [[gone if u is None else int(ep.ids_[u]) for u in seq] for seq in seqs]
    ref, got = copy.deepcopy(mem), copy.deepcopy(mem)
    with ref.recurrence_kept():  # the compiled feed keeps the live recurrence itself
        FrameEngine.feed(ref.episodic, ref.semantic, seqs, semantic, params.replay_semantic_insertion)
    got.set_pending(owed, semantic)
    assert got.replay() == sum(len(seq) - seq.count(None) for seq in seqs)  # (replay "off": nothing else owed)
    assert got.pending_ == []
    assert_same_map(ref, got)
    for a, b in ((ref.episodic, got.episodic), (ref.semantic, got.semantic)):
        k = a.high_
        assert np.array_equal(a.kernel_[:k], b.kernel_[:k]) and a.prev_winner_ == b.prev_winner_
        assert a.n_seen_ == b.n_seen_ and a.free_ == b.free_ and a.id_to_slot_ == b.id_to_slot_
    got.check_consistency()


def test_edge_rows_widen_round_trip_and_refuse_to_overflow():
    from topomem.engine import edges as _edges
    net = IRKM(LayerParams(), 3, 0)
    for k in range(40):
        net.new_node(np.array([k, 0.0, 1.0]), np.zeros(0), 1.0)
    hub = 0
    for k in range(1, 40):  # one node joined to 39: far past the arrays' first width of 8
        net.connect(hub, k)
    net.connect(5, 6)
    assert net.deg_[hub] == 39 and net.nbr_.shape[1] > 39  # a free entry is kept in every row
    assert set(net.edges_[hub]) == set(range(1, 40)) and net.edges_[6] == {0: 0, 5: 0}
    assert net.n_edges == 40 and net.has_edge(5, 6) and not net.has_edge(5, 7)
    for _ in range(3):
        net.age_edges(hub)
    assert all(net.edges_[k][hub] == 3 for k in range(1, 40))
    net.disconnect(hub, 7)
    net.remove(9)
    net.check_consistency()
    arrays, meta = net.get_state()
    back = IRKM(LayerParams(), 3, 0)
    back.set_state(arrays, meta)
    assert back.edges_ == net.edges_ and back.n_edges == 38
    back.check_consistency()
    # a map file listing an edge twice, or to a removed node, is refused with its name
    for bad in (np.vstack([arrays["edges"], arrays["edges"][:1]]), np.vstack([arrays["edges"], [[1, 9, 0]]])):
        with pytest.raises(ValueError, match="edge"):
            IRKM(LayerParams(), 3, 0).set_state({**arrays, "edges": bad}, meta)
    # the arrays never take more entries than a row holds: a full row raises instead of writing
    # into the next row (the compiled step relies on the free entry the layer keeps)
    nbr = np.full((3, 1), -1, dtype=np.int64)
    age = np.zeros((3, 1), dtype=np.int64)
    deg = np.zeros(3, dtype=np.int64)
    _edges.connect(nbr, age, deg, 0, 1)
    with pytest.raises(IndexError):
        _edges.connect(nbr, age, deg, 0, 2)


def test_kept_kernel_arguments_follow_the_arrays_and_a_stale_one_is_caught():
    """`IRKM.kernel_args` is built once and kept: after the layers grow (capacity, edge rows,
    label columns) it holds the new arrays, and an array replaced behind its back (a planted
    bug) fails `check_consistency` instead of letting the compiled step write into the old one."""
    frames = wide_stream(4, 400, 8, 1.0, 0.3)
    with engine("numba32"):
        mem = Memory()
        for f, p, z in zip(*frames):
            mem.observe(f, p, label=z)
    for layer in (mem.episodic, mem.semantic):
        args = layer.kernel_args()
        assert args[6] is layer.state_ and args[16] is layer.nbr_ and args[14] is layer.vcounts_
        layer.check_consistency()
    ep = mem.episodic
    ep.replace_vcounts(_vcounts.widened(ep.vcounts_, 2 * _vcounts.entries(ep.vcounts_)))  # wider label rows: a new array
    assert ep.kernel_args()[14] is ep.vcounts_
    ep.kernel_ = ep.kernel_.copy()  # the planted bug: replaced without dropping the kept tuple
    with pytest.raises(AssertionError, match="stale"):
        ep.check_consistency()


def test_the_kept_frame_object_follows_the_arrays_and_a_stale_one_is_caught():
    """`FrameEngine.frame_ref` (both layers and their pairs in one compiled object) is rebuilt when a
    layer drops its kept arguments or a pair index its compiled object (growth), and holds the
    arrays the layers hold; an array it holds replaced behind its back (a planted bug) fails
    `check_consistency`."""
    frames = wide_stream(5, 300, 8, 1.0, 0.3)
    with engine("numba32"):
        mem = Memory()
        for f, p, z in zip(*frames):
            mem.observe(f, p, label=z)
        mem.check_consistency()
        ep, sm = mem.episodic, mem.semantic
        first = mem.engine.frame_ref(ep, sm)
        ep.ensure_capacity(ep.state_.shape[0] + 1)  # grown: the arguments dropped, so the frame object goes
        assert mem.engine.frame_ref(ep, sm) is not first
        mem.check_consistency()
        kept = mem.engine.frame_ref(ep, sm)
        ep.drives_.keep_room()  # nothing full: nothing replaced, the same object
        assert mem.engine.frame_ref(ep, sm) is kept
        ep.drives_.out = ep.drives_.out.copy()  # the planted bug: replaced without dropping the compiled object
        with pytest.raises(AssertionError, match="kept frame object"):
            mem.check_consistency()


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 30_000), k=st.integers(0, 40),
       live_share=st.floats(0.05, 1.0))
def test_the_replay_draw_takes_distinct_live_slots_deterministically(seed, n, k, live_share):
    """`_draw.draw_live` (the replay's random starts): k distinct slots, every one live, the same
    slots for the same generator state, and a k beyond the live count refused."""
    from topomem.engine.draw import draw_live
    alive = np.random.default_rng(seed ^ 0x5EED).random(n + 3) < live_share
    pop = int(alive[:n].sum())
    k = min(k, pop)
    got = draw_live(np.random.default_rng(seed), alive, n, k)
    assert got.dtype == np.int64 and got.size == k and len(set(got.tolist())) == k
    assert np.all(alive[got]) and np.all(got < n)
    assert draw_live(np.random.default_rng(seed), alive, n, k).tolist() == got.tolist()
    with pytest.raises(ValueError, match="cannot draw"):
        draw_live(np.random.default_rng(seed), alive, n, pop + 1)


def test_the_replay_draw_is_uniform_over_the_live_slots():
    """Every live slot is drawn about equally often (chi-square over 4,000 draws of 3 of 12), and
    a dead slot never: a planted bias (u * j in place of u * (j + 1)) fails this."""
    from topomem.engine.draw import draw_live
    alive = np.ones(16, dtype=bool)
    alive[[2, 5, 11, 14]] = False
    rng = np.random.default_rng(7)
    counts = np.zeros(16)
    for _ in range(4000):
        counts[draw_live(rng, alive, 16, 3)] += 1
    assert counts[~alive].sum() == 0
    expected = 4000 * 3 / 12
    chi2 = float(((counts[alive] - expected) ** 2 / expected).sum())
    assert chi2 < 31.3  # the 0.999 quantile of chi-square with 11 degrees of freedom


def test_a_copied_memory_learns_into_arrays_of_its_own():
    """The compiled calls take each layer's arrays through one kept object (`IRKM.kernel_ref`).
    A deep copy of a memory builds its own: learning on the copy leaves the original's map as it
    was, and the copy learns what the original would have (the original, fed the same frames
    after, ends with the same map)."""
    import copy
    frames = wide_stream(11, 240, 8, 1.0, 0.3)
    with engine("numba32"):
        mem = Memory()
        stream = list(zip(*frames))
        for f, p, z in stream[:120]:
            mem.observe(f, p, label=z)
        twin = copy.deepcopy(mem)
        before = snapshot(mem)
        for f, p, z in stream[120:]:
            twin.observe(f, p, label=z)
        after = snapshot(mem)
        assert before.keys() == after.keys() and all(np.array_equal(before[k], after[k]) for k in before)
        for f, p, z in stream[120:]:
            mem.observe(f, p, label=z)
    assert_same_map(mem, twin)
    twin.check_consistency()


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), rows=st.integers(1, 19), nl=st.integers(1, 40), winner_first=st.booleans())
def test_rows_adapted_side_by_side_are_each_row_adapted_alone(seed, rows, nl, winner_first):
    """`_kernels.adapt` on the float32-mirror layout writes each row's values and norm terms in
    one pass, then sums the norms of up to eight rows side by side (`_adapt_rows`, `_norms8`: a
    group of fewer repeats its last row; 19 rows make three groups). Against Eq. 9
    and 10 done row by row in Python floats, in `adapt`'s original order (the update of each
    column, then the norm of the row and of its mirror, summed column by column): every state
    value, norm, mirror entry, regularity and block box the same, bit for bit."""
    from topomem.engine import kernels as _kernels
    from topomem.model.irkm import empty_boxes
    rng = np.random.default_rng(seed)
    n, width = 32, nl + 2
    state = rng.normal(size=(n, width)) * np.r_[np.ones(nl), [30.0, 30.0]]
    alpha = np.r_[np.full(nl, 0.7), [0.3, 0.3]]
    reg = rng.uniform(0.2, 1.0, n)
    alive = rng.random(n) < 0.8
    slots = rng.choice(np.flatnonzero(alive), size=min(rows, int(alive.sum())), replace=False).astype(np.int64)
    q = rng.normal(size=width) * np.r_[np.ones(nl), [30.0, 30.0]]
    low_cols, hi_cols = np.arange(nl, dtype=np.int64), np.arange(nl, width, dtype=np.int64)
    low, lown, hi = state[:, :nl].astype(np.float32), np.zeros(n), state[:, nl:].copy()
    sqnorm, box = np.zeros(n), empty_boxes(n, 2)
    _kernels.boxes(hi, alive, n, box)
    gb, gn, factor, tb, tn, lam = 0.3, 0.01, 1.0 if winner_first else 0.5, 0.3, 0.1, 1.05
    want = state.copy()
    want_sq, want_lown, want_reg = sqnorm.copy(), lown.copy(), reg.copy()
    for i, j in enumerate(slots.tolist()):  # adapt's loops as they were, in Python floats
        r = float(reg[j])
        rate = (gb if i == 0 else gn) * r * factor
        s = 0.0
        for k in range(width):
            v = float(want[j, k]) + rate * (float(q[k]) - float(want[j, k]))
            want[j, k] = v
            s += float(alpha[k]) * v * v
        want_sq[j] = s
        s = 0.0
        for k in range(nl):
            s += float(alpha[k]) * float(want[j, k]) * float(want[j, k])
        want_lown[j] = s
        want_reg[j] = r + (tb if i == 0 else tn) * (lam * (1.0 - r) - 1.0)
    _kernels.adapt(state, reg, slots, q, gb, gn, factor, tb, tn, lam, alpha, low_cols, hi_cols, sqnorm, True, low,
                   lown, hi, alive, box)
    want_box = empty_boxes(n, 2)
    _kernels.boxes(want[:, nl:].copy(), alive, n, want_box)
    assert np.array_equal(state, want) and np.array_equal(sqnorm, want_sq) and np.array_equal(lown, want_lown)
    assert np.array_equal(reg, want_reg) and np.array_equal(low, want[:, :nl].astype(np.float32))
    assert np.array_equal(hi, want[:, nl:]) and np.array_equal(box, want_box)
