"""Hand-derived values that catch planted bugs the rest of the suite let through (issue 8):
the pruning threshold, pruning being called, the Gamma context and its beta, what the SMN is fed,
the sign of recorded turns, and the rho_a insertion gate. `tools/mutants.py` plants each."""

import math

import numpy as np
import pytest

from topomem import Memory, MemoryParams
from topomem.model.episodic import EpisodicLayer
from topomem.model.irkm import IRKM
from topomem.params import LayerParams

PAPER = LayerParams(context="all")


def chain(nodes, params=PAPER, context_dims=None):
    """A layer with the given weights (contexts 0), joined in a chain, past its seeding."""
    nodes = np.asarray(nodes, float)
    cd = nodes.shape[1] if context_dims is None else context_dims
    net = IRKM(params, nodes.shape[1], cd)
    slots = [net.new_node(w, np.zeros(cd), 1.0) for w in nodes]
    for a, b in zip(slots, slots[1:]):
        net.connect(a, b)
    net.n_seen_ = 2
    return net, slots


def test_prune_threshold_is_mean_plus_one_std():
    # six trained places at r = 0.1 and a fresh one at r = 1.0, all in one chain; three isolated
    # nodes at r = 0.1, 0.3, 0.6. Over the ten: mean 2.6 / 10 = 0.26, E[r^2] = 1.52 / 10 = 0.152,
    # std = sqrt(0.152 - 0.0676) = 0.2905; mean + std = 0.5505, mean + 2 std = 0.8410.
    net, linked = chain([[float(i), 0.0] for i in range(7)])
    net.regularity_[linked] = [0.1] * 6 + [1.0]
    lone = [net.new_node(np.array([50.0 + 10 * k, 0.0]), np.zeros(2), 1.0) for k in range(3)]
    net.regularity_[lone] = [0.1, 0.3, 0.6]
    r = net.regularity_[net.live_slots()]
    assert r.mean() == pytest.approx(0.26) and r.std() == pytest.approx(math.sqrt(0.0844))
    ids = [int(net.ids_[s]) for s in lone]
    removed = net.prune()
    # only the isolated node above mean + std goes: not the one above the mean only (0.3), not the
    # well-trained isolated one (0.1), not the fresh one that has edges (1.0)
    assert removed == [ids[2]]
    assert net.alive_[lone[0]] and net.alive_[lone[1]] and all(net.alive_[linked])


def _trained_memory(batch):
    """A memory over a short corridor driven back and forth: few places, all well trained."""
    mem = Memory(MemoryParams(batch_size=batch, replay="off"))
    t = 0.0
    for lap in range(6):
        for i in list(range(10)) + list(range(9, -1, -1)):
            x = 0.1 * i
            mem.observe(np.array([math.cos(3 * x), math.sin(3 * x), 1.0]), (x, 0.0), time=t)
            t += 0.2
    return mem, t


def test_pruning_runs_after_every_mini_batch():
    mem, t = _trained_memory(batch=5)
    ep = mem.episodic
    assert mem.n_frames_ % 5 == 0
    for _ in range(4):  # to the frame before the batch boundary
        mem.observe(np.array([1.0, 0.0, 1.0]), (0.0, 0.0), time=t)
        t += 0.2
    # a spurious place, far off and without an edge, that never fired: r = 1
    spurious = ep.new_node(ep.encode(np.array([0.0, 1.0, 0.0]), np.array([80.0, 0.0])), np.zeros(ep.context_dims), 0.0)
    sid = int(ep.ids_[spurious])
    r = ep.regularity_[ep.live_slots()]
    assert r.mean() + r.std() < 1.0  # so Eq. 11 must remove it at the next boundary
    n_before = ep.n_nodes
    e = mem.observe(np.array([1.0, 0.0, 1.0]), (0.0, 0.0), time=t)  # frame 5 of the batch
    assert mem.n_frames_ % 5 == 0 and not e.inserted
    assert sid not in ep.id_to_slot_ and ep.n_nodes == n_before - 1
    mem.check_consistency()


def test_gamma_context_uses_beta_on_the_weight_and_is_adapted():
    net, (a, b) = chain([[1.0, 0.0], [5.0, 5.0]])
    net.contexts_[a] = [0.0, 2.0]
    net.refresh_norm(np.array([a, b]))
    net.regularity_[a] = 0.5
    net.reset_context()
    net.prev_winner_ = a
    # C = beta w_a + (1 - beta) c_a = 0.7 [1, 0] + 0.3 [0, 2]
    assert np.allclose(net.global_context(), [0.7, 0.6])
    x = np.array([1.0, 0.5])
    res = net.step(x)
    # d_a = 0.5 * 0.25 + 0.5 * (0.49 + 1.96) = 1.35; K_a = exp(-1.35 / 2.2) < rho_a but r_a >= rho_r
    assert res.best == a and not res.inserted
    assert res.activity == pytest.approx(math.exp(-1.35 / 2.2))
    # Eq. 9 with rate gamma_b r_a = 0.1: w toward x, and c toward C
    assert np.allclose(net.weights_[a], [1.0, 0.05])
    assert np.allclose(net.contexts_[a], [0.07, 1.86])
    # the cached norm includes the context term
    assert net.sqnorm_[a] == pytest.approx(0.5 * (1 + 0.05**2) + 0.5 * (0.07**2 + 1.86**2))


def test_smn_learns_from_the_epmn_winner_weight_not_the_input():
    mem = Memory(MemoryParams(replay="off"))
    l_p = mem.params.position_scale_m
    mem.observe(np.array([1.0, 0.0, 0.0]), (0.0, 0.0))  # both layers seed x1 = [1, 0, 0, 0, 0]
    mem.observe(np.array([0.0, 1.0, 0.0]), (1.0, 0.0))  # and x2
    mem.observe(np.array([1.0, 0.0, 0.0]), (0.03, 0.0))  # x3 = [1, 0, 0, 0.03 / l_p, 0]
    u = 0.03 / l_p
    # EPMN: node 0 wins with r = 1 (no insertion): w0 = x1 + 0.2 (x3 - x1) = [1, 0, 0, 0.2 u, 0]
    assert np.allclose(mem.episodic.weights_[0], [1, 0, 0, 0.2 * u, 0])
    # SMN: region 0 wins, fed w0 (not x3): s0 = x1 + 0.2 (w0 - x1) = [1, 0, 0, 0.04 u, 0]
    assert np.allclose(mem.semantic.weights_[0], [1, 0, 0, 0.04 * u, 0])


def test_recorded_turn_is_positive_counter_clockwise():
    ep = EpisodicLayer(PAPER, n_features=1, position_scale_m=1.0)
    s0 = ep.new_node(np.zeros(3), np.zeros(3), 1.0)
    s1 = ep.new_node(np.ones(3), np.zeros(3), 1.0)
    ep.record_motion(-1, s0, 0.0, 0.0, math.pi / 2, 0.0)  # at the origin, facing +y
    # up-left to (-1, 1), turning 0.3 rad to the left (counter-clockwise), 2 s later
    ep.record_motion(s0, s1, -1.0, 1.0, math.pi / 2 + 0.3, 2.0)
    act = ep.link_action(s0, s1)
    assert act["turn_rad"] == pytest.approx(0.3)
    # in the robot frame at s0 (x ahead, y to the left): 1 m ahead, 1 m to the left
    assert act["dx_m"] == pytest.approx(1.0) and act["dy_m"] == pytest.approx(1.0)
    assert act["distance_m"] == pytest.approx(math.sqrt(2)) and act["duration_s"] == pytest.approx(2.0)
    # a left turn of 0.2 rad across the wrap at pi (pi - 0.1 -> -pi + 0.1) is +0.2, not -2 pi + 0.2;
    # the link's mean turn is then the circular mean of 0.3 and 0.2
    ep.record_motion(s1, s0, -1.0, 1.5, math.pi - 0.1, 3.0)
    ep.record_motion(s0, s1, -1.0, 2.0, -math.pi + 0.1, 4.0)
    assert ep.link_action(s0, s1)["turn_rad"] == pytest.approx(0.25)


def test_insertion_is_blocked_at_or_above_rho_a():
    def layer(rho_a):
        params = LayerParams(context="none", rho_a=rho_a)
        net, (a, b) = chain([[0.0, 0.0], [3.0, 0.0]], params, context_dims=0)
        net.regularity_[[a, b]] = 0.05  # below rho_r: only the activity decides
        net.reset_context()
        return net

    x = np.array([1.0, 0.0])
    activity = layer(0.5).step(x, learn=False).activity
    assert activity == pytest.approx(math.exp(-0.5 / 2.2))  # d_a = 0.5 * 1, K_prev = 1
    at = layer(activity).step(x)
    assert not at.inserted and at.winner == 0  # a_b == rho_a: no insertion
    above = layer(activity - 0.01).step(x)
    assert not above.inserted
    below = layer(float(np.nextafter(activity, 1.0))).step(x)
    assert below.inserted and below.winner == 2
