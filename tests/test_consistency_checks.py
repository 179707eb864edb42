"""IRKM.check_consistency (whole-array operations) catches each kind of planted damage."""

from __future__ import annotations

import copy

import numpy as np
import pytest

from topomem import Memory


def small_map():
    rng = np.random.default_rng(2)
    proj = rng.normal(0, 1.5, (16, 2))
    mem = Memory(seed=2)
    for i in range(400):
        p = np.array([0.06 * (i % 100), 0.5 * (i // 100)])
        mem.observe(np.cos(proj @ p + np.arange(16)), p, label=f"r{int(p[0] // 2)}")
    mem.check_consistency()
    return mem


MAP = small_map()


def with_edge(layer):
    a = int(np.flatnonzero(layer.deg_[: layer.high_] > 1)[0])
    return a, int(layer.nbr_[a, 0]), int(layer.nbr_[a, 1])


def age_one_side(layer):
    a, b, _ = with_edge(layer)
    layer.age_[a, 0] += 1


def neighbour_twice(layer):
    a, b, c = with_edge(layer)
    layer.nbr_[a, 1] = b


def kill(layer, b):
    """Slot b marked removed in its indexes (alive, ids), its own edge row emptied."""
    layer.alive_[b] = False
    layer.deg_[b] = 0
    del layer.id_to_slot_[int(layer.ids_[b])]
    layer.ids_[b] = -1


def edge_to_dead(layer):
    a, b, _ = with_edge(layer)
    kill(layer, b)


def wrong_successor(layer):
    m = int(np.flatnonzero(layer.trans_.deg)[0])
    layer.trans_.best[m] = -1


def pair_missing_from_index(layer):
    n = int(np.flatnonzero(layer.trans_.sdeg)[0])
    layer.trans_.src[n, 0] = (int(layer.trans_.src[n, 0]) + 1) % layer.high_


def box_moved(layer):
    layer.box_[0, 0] -= 1.0


@pytest.mark.parametrize("plant, message", [
    (age_one_side, "asymmetric edge"), (neighbour_twice, "neighbour twice"), (edge_to_dead, "dangling"),
    (wrong_successor, "kept successor"), (pair_missing_from_index, "temporal index"), (box_moved, "box"),
])
@pytest.mark.parametrize("layer", ["episodic", "semantic"])
def test_each_planted_damage_is_caught(plant, message, layer):
    mem = copy.deepcopy(MAP)
    target = getattr(mem, layer)
    if plant is box_moved and not target.use_bound:
        pytest.skip("this engine keeps no boxes")
    plant(target)
    with pytest.raises(AssertionError, match=message):
        target.check_consistency()


def test_a_link_to_a_dead_place_is_caught():
    mem = copy.deepcopy(MAP)
    ep = mem.episodic
    m, n = ep.drives_.pair_arrays()
    for b in ep.neighbours(int(n[0])).tolist():  # its edges go, its link stays
        ep.disconnect(int(n[0]), b)
    kill(ep, int(n[0]))
    with pytest.raises(AssertionError, match="link to a dead node|temporal pair of a dead slot"):
        ep.check_consistency()
