"""Pruning on a stream with outliers: spurious frames far off the path are removed, and nothing
else (docs/model-choices.md, "pruning")."""

import math

import numpy as np
import pytest

from topomem import LayerParams, Memory, MemoryParams
from topomem.params import EPISODIC_DEFAULTS, SEMANTIC_DEFAULTS


def loop_frame(i, n=400, radius=4.0, phase=0.0):
    a = 2 * math.pi * (i + phase) / n
    p = np.array([radius * math.cos(a), radius * math.sin(a)])
    k = np.arange(1, 9)
    f = np.concatenate([np.sin(p[0] * k), np.cos(p[1] * k), np.sin(p[1] * k + 0.5)])
    return f, p, a + math.pi / 2, ("north" if p[1] > 0 else "south")


def run(prune_glitches, outliers):
    """Four laps of a 4 m circle; in the first two, a frame every 100 that lies 15 m out (eight
    distinct directions) with random features. Returns the memory, the outlier frames' node ids,
    every removed id and the share of a fresh lap localized within 0.1 m."""
    layer = dict(prune_glitches=prune_glitches)
    mem = Memory(MemoryParams(episodic=LayerParams(**EPISODIC_DEFAULTS, **layer),
                              semantic=LayerParams(**SEMANTIC_DEFAULTS, **layer)))
    removed = []
    prune = mem.prune

    def recording_prune():
        e, s = prune()
        removed.extend(e)
        return e, s

    mem.prune = recording_prune
    rng = np.random.default_rng(1)
    spurious, t, k = [], 0.0, 0
    for lap in range(4):
        for i in range(400):
            f, p, h, z = loop_frame(i, phase=0.31 * lap)
            mem.observe(f, p, heading=h, label=z, time=t)
            t += 0.2
            if outliers and lap < 2 and i % 100 == 50:
                a = 2 * math.pi * k / 8
                k += 1
                e = mem.observe(rng.normal(size=f.size), (15 * math.cos(a), 15 * math.sin(a)), heading=h, label=z, time=t)
                t += 0.2
                assert e.inserted  # a frame unlike anything becomes a node at first
                spurious.append(e.episodic_node)
    mem.reset_context()
    hits = []
    for i in range(400):
        f, p, h, _ = loop_frame(i, phase=0.5)
        hits.append(np.linalg.norm(mem.localize(f, p, h).position - p) < 0.1)
    return mem, spurious, removed, float(np.mean(hits))


@pytest.fixture(scope="module")
def runs():
    return {(g, o): run(g, o) for g in (True, False) for o in (True, False)}


def test_outliers_are_removed_and_nothing_else(runs):
    mem, spurious, removed, acc = runs[(True, True)]
    assert len(spurious) == 8
    assert sorted(removed) == sorted(spurious)  # every outlier, and no other place
    ep = mem.episodic
    assert not set(spurious) & set(ep.id_to_slot_)
    # no place stays out there, and the map is the clean run's map
    assert np.all(np.linalg.norm(ep.positions(ep.live_slots()), axis=1) < 6.0)
    clean, _, clean_removed, clean_acc = runs[(True, False)]
    assert clean_removed == []  # a clean stream loses nothing
    assert abs(ep.n_nodes - clean.episodic.n_nodes) <= 3 and acc >= clean_acc - 0.005
    mem.check_consistency()


def test_eq_11_alone_keeps_every_outlier(runs):
    # the reading before the fix (prune_glitches=False): the outliers' neighbours habituate them
    # (tau_n) and replay trains them, so none is isolated with r > mean + std
    mem, spurious, removed, _ = runs[(False, True)]
    assert removed == [] and set(spurious) <= set(mem.episodic.id_to_slot_)
    far = np.linalg.norm(mem.episodic.positions(mem.episodic.live_slots()), axis=1) > 6.0
    assert far.sum() == 8


def test_a_far_frame_the_robot_stays_at_is_a_new_place():
    # the same far-off view for ten frames (the robot really went there): kept, as a place
    mem = Memory()
    t = 0.0
    for i in range(60):
        f, p, h, _ = loop_frame(i)
        mem.observe(f, p, heading=h, time=t)
        t += 0.2
    g = np.concatenate([np.ones(8), np.zeros(16)])
    first = mem.observe(g, (20.0, 0.0), time=t)
    assert first.inserted and first.activity < mem.params.episodic.glitch_activity
    for k in range(1, 40):
        mem.observe(g, (20.0 + 0.02 * k, 0.0), time=t + 0.2 * k)
    assert mem.n_frames_ >= 90  # several prunes have run
    assert first.episodic_node in mem.episodic.id_to_slot_


def test_a_glitch_saved_before_the_next_frame_is_still_judged(tmp_path):
    mem = Memory(MemoryParams(batch_size=50))
    t = 0.0
    for i in range(420):  # a lap and a bit: the places near the glitch are trained
        f, p, h, _ = loop_frame(i)
        mem.observe(f, p, heading=h, time=t)
        t += 0.2
    e = mem.observe(np.ones(24), (15.0, 0.0), time=t)
    assert e.inserted
    mem.save(tmp_path / "m.db")
    back = Memory.load(tmp_path / "m.db")
    for m in (mem, back):
        for i in range(420, 450):
            f, p, h, _ = loop_frame(i)
            m.observe(f, p, heading=h, time=t + 0.2 * (i - 419))
        assert e.episodic_node not in m.episodic.id_to_slot_  # removed at the batch boundary, frame 450
    assert back.episodic.n_nodes == mem.episodic.n_nodes
