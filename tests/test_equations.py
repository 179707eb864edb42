"""Each equation of SPEC sections 1-4 on tiny hand-checked networks."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from topomem.model.episodic import EpisodicLayer
from topomem.model.irkm import IRKM
from topomem.params import LayerParams
from topomem.model.semantic import SemanticLayer

PAPER = LayerParams(context="all")


@pytest.fixture(autouse=True, params=["numba32", "numba", "numpy"])
def engine(request, monkeypatch):
    """Every equation holds under each engine (the compiled ones and the NumPy reference)."""
    monkeypatch.setenv("TOPOMEM_ENGINE", request.param)
    return request.param


def layer_with(nodes, params=PAPER, context_dims=None, cls=IRKM):
    """A layer whose nodes have the given weights (contexts 0), joined in a chain."""
    nodes = np.asarray(nodes, float)
    dim = nodes.shape[1]
    cd = dim if context_dims is None else context_dims
    net = cls(params, dim, cd)
    slots = [net.new_node(w, np.zeros(cd), 1.0) for w in nodes]
    for a, b in zip(slots, slots[1:]):
        net.connect(a, b)
    net.n_seen_ = 2
    return net, slots


def test_kernel_recursion_values():
    net, (a, b) = layer_with([[0.0, 0.0], [1.0, 0.0]])
    net.kernel_[a], net.kernel_[b] = 1.0, 0.5
    x = np.array([0.0, 1.0])
    k = net.kernel_values(x, np.zeros(2))
    # d_a = 0.5 * 1 + 0, d_b = 0.5 * 2; K = exp(-d / 2.2) * exp((K_prev - 1) / 1.4)
    assert k[a] == pytest.approx(math.exp(-0.5 / 2.2))
    assert k[b] == pytest.approx(math.exp(-1.0 / 2.2) * math.exp(-0.5 / 1.4))
    # context distance counts with alpha2
    k2 = net.kernel_values(x, np.array([2.0, 0.0]))
    assert k2[a] == pytest.approx(math.exp(-(0.5 + 0.5 * 4) / 2.2))


def test_recursion_is_carried_between_steps():
    net, (a, b) = layer_with([[0.0, 0.0], [3.0, 0.0]], context_dims=0)
    net.reset_context()
    far = np.array([10.0, 0.0])
    net.step(far, learn=False)
    k_after_far = net.kernel_[a]
    net.step(np.array([0.0, 0.0]), learn=False)
    # the same exact input scores lower right after a mismatch: the recursion remembers it
    assert net.kernel_[a] == pytest.approx(math.exp((k_after_far - 1) / 1.4), rel=1e-6)
    assert net.kernel_[a] < 1.0


def test_insertion_condition_and_new_node():
    net, (a, b, c) = layer_with([[0.0, 0.0], [1.0, 0.0], [5.0, 5.0]])
    net.regularity_[[a, b, c]] = 0.05
    net.reset_context()
    x = np.array([-2.0, 0.0])
    res = net.step(x)
    assert res.inserted and res.best == a and res.second == b
    n = res.winner
    assert np.allclose(net.weights_[n], (x + net.weights_[a]) / 2)
    assert np.allclose(net.contexts_[n], 0.0)  # (C(0) = 0 + c_b = 0) / 2
    assert net.regularity_[n] == 1.0
    assert net.kernel_[n] == pytest.approx(res.activity)
    assert b in net.edges_[n] and a in net.edges_[n]
    assert b not in net.edges_[a]  # b-s removed
    net.check_consistency()


def test_no_insertion_while_regular_above_threshold():
    net, (a, b) = layer_with([[0.0, 0.0], [1.0, 0.0]])
    net.reset_context()
    res = net.step(np.array([-4.0, 0.0]))  # activity tiny but r_b = 1 >= rho_r
    assert not res.inserted and net.n_nodes == 2


def test_update_increments():
    net, (a, b, c) = layer_with([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    net.regularity_[[a, b, c]] = [0.5, 0.8, 1.0]
    net.reset_context()
    x = np.array([0.0, 1.0])
    wa, wb, wc = net.weights_[a].copy(), net.weights_[b].copy(), net.weights_[c].copy()
    res = net.step(x)
    assert res.best == a and not res.inserted
    assert np.allclose(net.weights_[a], wa + 0.2 * 0.5 * (x - wa))
    assert np.allclose(net.weights_[b], wb + 0.001 * 0.8 * (x - wb))
    assert np.allclose(net.weights_[c], wc)  # not a neighbour of the winner
    assert np.allclose(net.contexts_[a], 0.0)  # C(0) = 0 pulls a zero context nowhere
    # cached norms follow the weights
    p = net.params
    assert net.sqnorm_[a] == pytest.approx(p.alpha1 * net.weights_[a] @ net.weights_[a])


def test_regularity_sequence():
    net, (a, b) = layer_with([[0.0, 0.0], [3.0, 0.0]])
    seq = [net.regularity_[a]]
    for _ in range(4):
        net.reset_context()
        net.step(np.array([0.0, 0.0]))
        seq.append(net.regularity_[a])
    lam, tau = 1.05, 0.5
    expect = [1.0]
    for _ in range(4):
        r = expect[-1]
        expect.append(r + tau * lam * (1 - r) - tau)
    assert np.allclose(seq, expect)
    assert np.allclose(seq[:3], [1.0, 0.5, 0.2625])
    assert seq[3] > 0.1 > seq[4]  # under rho_r after 4 wins
    # the neighbour habituates at tau_n
    assert net.regularity_[b] == pytest.approx(_neighbour_rs(5)[4])


def _neighbour_rs(n, tau=0.1, lam=1.05):
    rs, r = [], 1.0
    for _ in range(n):
        rs.append(r)
        r = r + tau * lam * (1 - r) - tau
    return rs


def test_edge_ageing_and_removal():
    params = LayerParams(context="all", a_max=2)
    net, (a, b, c) = layer_with([[0.0, 0.0], [1.0, 0.0], [9.0, 0.0]], params)
    net.connect(a, c)
    for step in range(3):
        net.reset_context()
        net.step(np.array([0.0, 0.0]))
        # winner a, second b: a-b is refreshed, a-c ages by one per step
        assert net.edges_[a][b] == 0
        if step < 2:
            assert net.edges_[a][c] == step + 1 == net.edges_[c][a]
    assert c not in net.edges_[a]  # aged past a_max = 2 and removed
    # edges of places not visited keep their age
    assert net.edges_[b][c] == 0  # b never won, so b-c never aged
    net.check_consistency()


def test_pruning_by_mean_plus_std_keeps_structures_consistent():
    net, slots = layer_with([[float(i), 0.0] for i in range(6)])
    # two isolated nodes: one seldom fired (r high), one well trained (r low)
    lone_hi = net.new_node(np.array([50.0, 0.0]), np.zeros(2), 1.0)
    lone_lo = net.new_node(np.array([60.0, 0.0]), np.zeros(2), 1.0)
    net.regularity_[slots] = 0.2
    net.regularity_[lone_lo] = 0.1
    net.count_transition(slots[0], lone_hi)
    net.count_transition(lone_hi, slots[1])
    net.labels_[lone_hi, 0] = 1.0
    ids_before = {s: int(net.ids_[s]) for s in slots + [lone_lo]}
    removed = net.prune()
    assert removed == [ids_before.get(lone_hi, 6)]
    assert not net.alive_[lone_hi] and net.alive_[lone_lo]
    for s, i in ids_before.items():
        assert net.ids_[s] == i and net.slot(i) == s  # stable ids
    assert lone_hi not in net.next_.get(slots[0], {})
    assert net.labels_[lone_hi].sum() == 0
    net.check_consistency()
    # the freed slot is reused under a fresh id
    new = net.new_node(np.array([7.0, 0.0]), np.zeros(2), 1.0)
    assert new == lone_hi and net.ids_[new] == 8
    with pytest.raises(KeyError):
        net.slot(6)


def test_temporal_counts_and_successor():
    net, (a, b, c) = layer_with([[0.0, 0.0], [2.0, 0.0], [4.0, 0.0]])
    net.reset_context()
    for x in ([0, 0], [0, 0], [2, 0], [4, 0], [2, 0], [0, 0], [2, 0]):
        net.step(np.array(x, float))
    assert net.next_[a] == {b: 2.0}
    assert net.next_[b] == {c: 1.0, a: 1.0}
    assert net.next_[c] == {b: 1.0}
    assert net.successor(a) == b
    assert net.successor(b) == min(a, c)  # tie -> lowest slot


@settings(max_examples=60, deadline=None)
@given(events=st.lists(st.tuples(st.integers(0, 7), st.integers(0, 7), st.booleans()), min_size=1, max_size=80))
def test_successor_is_the_argmax_of_p_as_counts_grow_and_nodes_go(events):
    """The successor the layer keeps (Eq. 13) equals the argmax of P's row, lowest slot on ties,
    after any mix of counted transitions and removals (which take counts away)."""
    ep = EpisodicLayer(PAPER, n_features=1, position_scale_m=1.0)
    s = [ep.new_node(np.array([float(i), 0, 0]), np.zeros(3), 1.0) for i in range(8)]
    for m, n, gone in events:
        if gone and ep.alive_[s[m]] and ep.n_nodes > 2:
            ep.remove(s[m])
        elif ep.alive_[s[m]] and ep.alive_[s[n]]:
            ep.count_transition(s[m], s[n])
        for slot in ep.live_slots().tolist():
            row = ep.next_.get(slot, {})
            want = min(row, key=lambda k: (-row[k], k)) if row else -1
            assert ep.successor(slot) == want


def test_replay_sequence_follows_argmax_p():
    ep = EpisodicLayer(PAPER, n_features=1, position_scale_m=1.0)
    s = [ep.new_node(np.array([float(i), 0, 0]), np.zeros(3), 1.0) for i in range(5)]
    for m, n, k in [(0, 1, 3), (0, 2, 1), (1, 3, 2), (3, 4, 1), (1, 0, 1)]:
        for _ in range(k):
            ep.count_transition(s[m], s[n])
    assert ep.replay_sequence(s[0], 3) == [s[0], s[1], s[3], s[4]]
    assert ep.replay_sequence(s[0], 2) == [s[0], s[1], s[3]]
    assert ep.replay_sequence(s[4], 3) == [s[4]]  # empty row stops early


def test_label_counts_with_clamp_and_new_label_midstream():
    net, (a, b) = layer_with([[0.0, 0.0], [5.0, 0.0]])
    net.ensure_label_columns(1)
    for _ in range(3):
        net.reset_context()
        net.step(np.array([0.0, 0.0]), label=0)
    assert net.labels_[a, 0] == pytest.approx(3.0)
    net.ensure_label_columns(6)  # a new label appears: its column grows in
    assert net.labels_[a, 0] == pytest.approx(3.0)
    net.reset_context()
    net.step(np.array([0.0, 0.0]), label=5)
    assert net.labels_[a, 0] == pytest.approx(2.9)
    assert net.labels_[a, 5] == pytest.approx(1.0)
    assert np.all(net.labels_[a] >= 0)  # the other columns stayed clamped at 0
    assert net.label_of(a) == 0
    net.reset_context()
    net.step(np.array([0.0, 0.0]))  # unlabelled: V untouched
    assert net.labels_[a, 5] == pytest.approx(1.0)


def test_semantic_gate_and_psi():
    params = LayerParams(context="none")
    sm, (a, b) = layer_with([[0.0, 0.0], [1.0, 0.0]], params, context_dims=0, cls=SemanticLayer)
    sm.ensure_label_columns(2)
    sm.labels_[a, 0] = 1.0
    sm.regularity_[[a, b]] = 0.05
    x = np.array([-3.0, 0.0])
    sm.reset_context()
    res = sm.step(x, label=0)  # far, but the region's label is right: no new region, psi update
    assert not res.inserted
    assert sm.weights_[a][0] == pytest.approx(0.2 * 0.05 * 0.001 * -3.0)
    sm.reset_context()
    res = sm.step(x, label=1)  # label wrong: a new region
    assert res.inserted and sm.labels_[res.winner, 1] == 1.0
    sm.reset_context()
    res = sm.step(np.array([9.0, 9.0]))  # unlabelled input drops the label test
    assert res.inserted


def test_winner_is_the_nearest_even_when_every_kernel_underflows():
    # 40 and 60 units away: both K are exp(-hundreds) = 0.0 in floating point
    net, (a, b) = layer_with([[0.0, 0.0], [100.0, 0.0]], context_dims=0)
    net.reset_context()
    res = net.step(np.array([160.0, 0.0]), learn=False)
    assert net.kernel_[a] == 0.0 and net.kernel_[b] == 0.0
    assert res.best == b and res.second == a
