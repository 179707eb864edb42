"""The localizer's candidates from a spatial index over the places (LocalizerParams.index_min_places,
EpisodicLayer.slots_within) against every place."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from topomem import Memory, MemoryParams


def sweep_map(n_places: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    proj = rng.normal(0, 1.5, (64, 2))
    step, width = 0.06, 6.0
    per_row = int(width / step)
    mem = Memory(MemoryParams(), seed=seed)
    path = []
    i = 0
    while mem.episodic is None or mem.episodic.n_nodes < n_places:
        row, k = divmod(i, per_row)
        p = np.array([k * step if row % 2 == 0 else width - k * step, 0.5 * row])
        mem.observe(np.cos(proj @ p + np.arange(64)), p, label=f"r{int(p[0] // 4)}-{int(p[1] // 2)}")
        path.append(p)
        i += 1
    return mem, np.array(path), proj


MAP = sweep_map(500)


@settings(max_examples=40, deadline=None)
@given(x0=st.floats(-2, 8), y0=st.floats(-2, 12), w=st.floats(0, 6), h=st.floats(0, 6),
       moves=st.integers(0, 3), removes=st.integers(0, 5), seed=st.integers(0, 999))
def test_slots_within_is_every_live_place_in_the_rectangle(x0, y0, w, h, moves, removes, seed):
    """The index (the position bound's boxes) returns exactly the live places a pass over all of
    them finds, after places moved (as loop closure moves them) or removed."""
    mem = copy.deepcopy(MAP[0])
    ep = mem.episodic
    rng = np.random.default_rng(seed)
    for _ in range(moves):
        live = ep.live_slots()
        pick = rng.choice(live, size=min(20, live.size), replace=False)
        ep.move_places(pick, ep.positions(pick) + rng.normal(0, 2.0, (pick.size, 2)))
    for _ in range(removes):
        ep.remove(int(rng.choice(ep.live_slots())))
    assert ep.use_bound  # the default engine keeps the boxes: the index is what is tested
    lo, hi = (x0, y0), (x0 + w, y0 + h)
    got = ep.slots_within(lo, hi)
    live = ep.live_slots()
    xy = ep.positions(live)
    s = ep.position_scale_m
    stored = ep.state_[live, ep.n_features: ep.dim]
    inside = (stored[:, 0] >= x0 / s) & (stored[:, 0] <= (x0 + w) / s) & (stored[:, 1] >= y0 / s) \
        & (stored[:, 1] <= (y0 + h) / s)
    assert np.array_equal(got, live[inside])
    assert xy.shape[0] == live.size


def track(mem, path, proj, index_min_places):
    m = copy.deepcopy(mem)
    lp = dataclasses.replace(m.params.localizer, index_min_places=index_min_places)
    m.params = dataclasses.replace(m.params, localizer=lp)
    m.tracker.localizer_.params = lp
    run = path[50:450]
    d = np.diff(run, axis=0, prepend=run[:1] - (run[1:2] - run[:1]))
    heading = np.arctan2(d[:, 1], d[:, 0])
    odo = run[0] + 1.03 * (run - run[0])  # odometry 3 % long: the belief has work to do
    m.reset_context()
    m.relocalize((run[0, 0], run[0, 1], heading[0]))
    ests = [m.localize(np.cos(proj @ p + np.arange(64)), o, h, odometry=True) for p, o, h in zip(run, odo, heading)]
    return np.array([e.pose for e in ests]), np.array([e.localized for e in ests]), run


def test_indexed_candidates_give_the_same_estimate_as_every_place_on_a_small_map():
    mem, path, proj = MAP
    every, loc_every, run = track(mem, path, proj, -1)
    indexed, loc_indexed, _ = track(mem, path, proj, 0)
    assert np.array_equal(loc_every, loc_indexed)
    # (the index scores appearance in float64 over the rows it keeps, the pass over every place in
    # the compiled engine's float32 copy: the same estimate to far below a millimetre)
    assert np.abs(every - indexed).max() < 1e-4
    err = np.linalg.norm(indexed[:, :2] - run, axis=1)
    assert np.median(err) < 0.1 and loc_indexed.mean() > 0.9  # and it tracks the robot
