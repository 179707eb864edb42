"""No slow decay over laps under drift (issue 29 item 13): the lifelong memory maps without loop
closure (`lifelong_params`), so places that have settled are not moved by late closures and the
map's bytes, regions and accuracy stay where they settled.

A short run of a small building at odometry noise 2 (cheap features, seed 0) shows the
difference: with loop closure on (the old lifelong memory) memory_bytes grew 1.13 x from lap 2 to
lap 6, the regions 42 -> 43 and accuracy within 0.1 m over laps 3-6 averaged 0.925; without, 1.06 x,
38 -> 39 and 0.955 (tools/mutants.py plants the old behaviour)."""

import dataclasses

import numpy as np

from topomem.eval.lifelong import Lifelong, lifelong_params
from topomem.params import MemoryParams

WORLD = "sim:building:seed=7:rooms=4"


def test_the_lifelong_memory_maps_without_loop_closure():
    p = lifelong_params(MemoryParams())
    assert p.localizer.loop_closure is False and p.forget.enabled
    assert MemoryParams().localizer.loop_closure is True  # the paper protocol's default stays


def test_six_laps_under_drift_keep_the_map_flat_and_the_accuracy_up():
    run = Lifelong(WORLD, laps=6, odometry_noise=2.0, features="cheap", seed=0)
    rows = run.run()["laps"]
    assert run.memory_.loops.n_closures_ == 0
    assert rows[5]["memory_bytes"] <= 1.1 * rows[1]["memory_bytes"], [r["memory_bytes"] for r in rows]
    assert rows[5]["semantic_nodes"] <= 1.1 * rows[1]["semantic_nodes"]
    later = float(np.mean([r["accuracy_0.1m"] for r in rows[2:6]]))
    assert later >= 0.94, [round(r["accuracy_0.1m"], 3) for r in rows]
    # the map learned grows no pose graph: nothing a late closure could re-solve
    assert len(run.memory_.loops.graph_.factors_) == 0


def test_forget_false_runs_the_given_parameters_as_they_are():
    """`forget=False` keeps the given parameters (how the old lifelong memory is compared)."""
    p = lifelong_params()
    on = dataclasses.replace(p, localizer=dataclasses.replace(p.localizer, loop_closure=True))
    run = Lifelong(WORLD, laps=1, features="cheap", seed=0, params=on, forget=False)
    assert run.params.localizer.loop_closure is True
