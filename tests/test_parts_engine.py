"""The frame engine on its own (topomem.engine.frames.FrameEngine): two layers built by their
factories and a replay queue, stepped frame by frame through the compiled frame kernels (one
call for both layers, with and without the frame's share of the owed replay) against the same
layers on the NumPy reference stepped one by one with the replay fed after each frame.

Tolerance (the determinism policy): the compiled float64 engine ("numba") makes the same
decisions as the reference on every frame (winners, insertions, label columns, what is owed) and
keeps every weight within 1e-9 relative (its sums run in another order than BLAS's)."""

import math

import numpy as np
import pytest

from topomem import MemoryParams
from topomem.engine.frames import FrameEngine
from topomem.model.episodic import EpisodicLayer
from topomem.model.replay import ReplayQueue
from topomem.model.semantic import SemanticLayer


def layers(engine: str, n_features: int, params: MemoryParams):
    ep = EpisodicLayer(params.episodic, n_features, params.position_scale_m, engine=engine)
    sem_dim = n_features + 2
    sem_ctx = {"all": sem_dim, "features": n_features, "none": 0}[params.semantic.context]
    sm = SemanticLayer(params.semantic, sem_dim, sem_ctx, low_dims=n_features, engine=engine)
    for layer in (ep, sm):
        layer.ensure_label_columns(8)
    return ep, sm


def frames(seed: int, n: int, dim: int = 12):
    rng = np.random.default_rng(seed)
    walk = np.cumsum(rng.normal(0, 0.25, (n, 2)), axis=0)
    proj = rng.normal(0, 0.6, (dim, 2))
    feats = np.cos(walk @ proj.T + np.arange(dim))
    labels = [int(p[0] // 2.0) % 5 if rng.random() < 0.7 else -1 for p in walk]
    return feats, walk, labels


def run(engine: str, seed: int, n: int, fold: bool, params: MemoryParams):
    """The frames through both layers: on a compiled engine through `FrameEngine.step_layers` (after
    the two seeding frames, stepped one by one as `Memory` does), on "numpy" one by one; the owed
    replay fed through `FrameEngine.replay_some` after each frame (or, with `fold`, by the frame's
    own call); a mini-batch's replay owed through `ReplayQueue.queue_batch` at its end."""
    feats, walk, labels = frames(seed, n)
    ep, sm = layers(engine, feats.shape[1], params)
    queue, eng = ReplayQueue(), FrameEngine()
    rng = np.random.Generator(np.random.PCG64(seed))
    out = []
    insert = params.replay_semantic_insertion
    for i, (f, p, z) in enumerate(zip(feats, walk, labels)):
        x, y, h, t = float(p[0]), float(p[1]), 0.1 * i, 0.2 * i
        g = np.ascontiguousarray(f)
        norm = math.sqrt(float(g @ g))
        owed = queue.owing()
        if ep.compiled and ep.n_seen_ >= 2 and sm.n_seen_ >= 2:
            odometer = ep.odometer_after(x, y)
            steps = eng.step_layers(ep, sm, queue, (g, norm, np.array([x, y, h]), z, params.label_margin,
                                                    (x, y, h, t, odometer)), fold and owed,
                                    (i + 1, params.batch_size, params.replay_budget, insert))
            res, sres = steps.episodic, steps.semantic
            if res.inserted:
                ep.born(res.winner, i)
            ep.moved(x, y, h, t, odometer)
            owed = owed and not steps.replay_fed
        else:
            prev = ep.prev_winner_
            res = ep.step_checked(ep.encode(g / norm, np.array([x, y])), z)
            ep.see(res.winner, h, i, res.inserted)
            ep.record_motion(prev, res.winner, x, y, h, t)
            sres = sm.step_checked(ep.state_[res.winner, : ep.dim], z)
        queue.recent.append(res.winner)
        if owed and queue.owing():
            eng.replay_some(ep, sm, queue, queue.quota(i + 1, params.batch_size, params.replay_budget), insert)
        if (i + 1) % params.batch_size == 0:
            queue.queue_batch(ep, params, rng)
        out.append((res.winner, res.inserted, sres.winner, sres.inserted, round(res.activity, 6)))
    return ep, sm, queue, out


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("fold", [False, True])
def test_the_frame_engine_makes_the_reference_decisions(seed, fold):
    params = MemoryParams(batch_size=7, replay_random=2)
    ref = run("numpy", seed, 160, fold, params)
    got = run("numba", seed, 160, fold, params)
    assert got[3] == ref[3]  # every frame's winners and insertions (and the activity to 6 places)
    assert got[2].pending() == ref[2].pending() and got[2].pending_semantic() == ref[2].pending_semantic()
    for a, b in ((ref[0], got[0]), (ref[1], got[1])):
        n = a.high_
        assert b.high_ == n and np.array_equal(a.alive_[:n], b.alive_[:n]) and np.array_equal(a.ids_[:n], b.ids_[:n])
        assert np.allclose(a.state_[:n], b.state_[:n], rtol=1e-9, atol=1e-12)
        assert np.array_equal(a.labels_of(a.live_slots()), b.labels_of(b.live_slots()))
        assert a.edges_ == b.edges_
        b.check_consistency()
    assert got[1].n_seen_ > 160  # the replay went through the SMN
    got_engine = FrameEngine()
    got_engine.check_frame_ref(got[0], got[1])  # (no frame object kept by a fresh engine: nothing to check)


def test_the_frames_replay_in_its_own_call_is_the_replay_after_it():
    """On the same compiled layers, the frame's share of the replay folded into its call
    (`frame_replay`) leaves the map the separate calls leave, bit for bit."""
    params = MemoryParams(batch_size=5, replay_random=3)
    apart = run("numba32", 4, 200, False, params)
    joined = run("numba32", 4, 200, True, params)
    assert apart[3] == joined[3]
    for a, b in ((apart[0], joined[0]), (apart[1], joined[1])):
        n = a.high_
        assert np.array_equal(a.state_[:n], b.state_[:n]) and np.array_equal(a.kernel_[:n], b.kernel_[:n])
    assert apart[2].pending() == joined[2].pending()


def test_entry_points_are_kept_per_engine_and_dropped_by_a_copy():
    import copy

    params = MemoryParams(batch_size=5)
    ep, sm, queue, _ = run("numba32", 1, 40, True, params)
    eng = FrameEngine()
    eng.frame_ref(ep, sm)
    assert eng.call("peak_abs", (np.array([1.0, -3.0, 2.0]),)) == 3.0  # (compiled for these types now)
    assert eng.call("peak_abs", (np.array([0.5, -0.25]),)) == 0.5  # through the entry point kept
    assert eng.entry_points() == ["peak_abs"]
    assert eng.entry("peak_abs", (np.ones(3),)) is eng.entry("peak_abs", (np.ones(3),))
    dup = copy.deepcopy(eng)
    assert dup.entry_points() == []
    with pytest.raises(ValueError, match="region_slots"):
        FrameEngine(region_slots=0)
