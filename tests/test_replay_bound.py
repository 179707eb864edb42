"""The region layer's replay bounded as its live step is (CompiledPaths.replay_row_test: each row of a
block its box keeps is bounded by its own position, for replayed inputs too): the same winners,
maps and label counts as the pass that computes every slot, with fewer rows computed."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from topomem import CompiledPaths, Memory, MemoryParams

from test_memory import assert_same_map


def switches(bound: bool, replay_rows: bool) -> CompiledPaths:
    """The engine with the position bound, and the region layer's replay row test, on or off."""
    return CompiledPaths(position_bound=bound, replay_row_test=replay_rows)


def sweep_run(seed: int, n: int, step: float, width: float, rooms: tuple[float, float], replay: str,
              paths: CompiledPaths):
    """A lawnmower sweep labelled by rooms, learned with replay, then a revisit at random points."""
    rng = np.random.default_rng(seed)
    per_row = int(width / step)
    path = np.array([((k * step) if (i // per_row) % 2 == 0 else width - k * step, 0.5 * (i // per_row))
                     for i in range(n) for k in [i % per_row]])
    proj = rng.normal(0, 1.5, (32, 2))
    mem = Memory(MemoryParams(replay=replay), seed=seed, paths=paths)
    ests = []
    revisit = path[rng.integers(0, n, n // 3)] + rng.normal(0, 0.02, (n // 3, 2))
    for p in list(path) + list(revisit):
        ests.append(mem.observe(np.cos(proj @ p + np.arange(32)), p,
                                label=f"r{int(p[0] // rooms[0])}-{int(p[1] // rooms[1])}"))
    return mem, ests


def same(a, b):
    (ma, ea), (mb, eb) = a, b
    for x, y in zip(ea, eb):
        assert (x.episodic_node, x.semantic_node, x.label, x.inserted) == (y.episodic_node, y.semantic_node, y.label,
                                                                          y.inserted)
        assert x.activity == y.activity and x.semantic_activity == y.semantic_activity
    assert_same_map(ma, mb)


@settings(max_examples=6, deadline=None)
@given(seed=st.integers(0, 999), n=st.integers(200, 900), step=st.sampled_from([0.06, 0.2]),
       width=st.sampled_from([6.0, 12.0]), rooms=st.sampled_from([(4.0, 2.0), (2.0, 1.0)]),
       replay=st.sampled_from(["recent", "paper"]))
def test_the_replay_bound_gives_the_same_winners_as_every_slot(seed, n, step, width, rooms, replay):
    full = sweep_run(seed, n, step, width, rooms, replay, switches(False, False))
    bounded = sweep_run(seed, n, step, width, rooms, replay, switches(True, True))
    same(full, bounded)
    bounded[0].check_consistency()


def test_the_replay_bound_computes_fewer_region_rows():
    live_only = sweep_run(3, 3000, 0.06, 12.0, (4.0, 2.0), "recent", switches(True, False))
    bounded = sweep_run(3, 3000, 0.06, 12.0, (4.0, 2.0), "recent", switches(True, True))
    same(live_only, bounded)
    a, b = live_only[0].semantic, bounded[0].semantic
    assert a.scan_slots_[1] == b.scan_slots_[1] > 0  # the same replayed inputs over the same slots
    assert b.scan_rows_[1] < 0.5 * a.scan_rows_[1], (a.scan_rows_, b.scan_rows_)
