"""The compiled step against the NumPy reference.

Tolerances: the numba engine (float64 throughout) must make the same decisions as the reference on
every frame (winner, second, insertion, edges, labels) and keep every learned array within 1e-9
relative (the sums run in another order than BLAS's). The numba32 engine reads the feature columns
in float32: its energies must agree with the reference within 1e-5 absolute, and where the best two
nodes are further apart than that, it must pick the same winner.
"""

import os
from contextlib import contextmanager

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from topomem import Memory, MemoryParams
from topomem.irkm import IRKM, default_engine
from topomem.params import LayerParams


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
)
def test_numba_engine_matches_the_reference(seed, n, dim, labelled, context, replay):
    layer = LayerParams(context=context, rho_r=0.3, tau_b=0.9, sigma2=5.0)
    params = MemoryParams(episodic=layer, semantic=layer, replay=replay, batch_size=7)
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
        net._new_node(w, w[:context_dims] + rng.normal(0, 0.05, context_dims), 1.0)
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


def test_engine_choice_is_checked(monkeypatch):
    monkeypatch.setenv("TOPOMEM_ENGINE", "fortran")
    with pytest.raises(ValueError, match="TOPOMEM_ENGINE"):
        default_engine()
    monkeypatch.delenv("TOPOMEM_ENGINE")
    assert default_engine() == "numba32"
    with pytest.raises(ValueError, match="engine"):
        IRKM(LayerParams(), 3, 0, engine="cuda")
