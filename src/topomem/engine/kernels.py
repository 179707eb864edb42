"""The compiled engine's kernels (numba, no Python objects inside the loops), gathered from their
modules, and the named records their results are read through from Python.

- `engine.dots`: the pass's arithmetic (dot products, energies, box bounds, ranking);
- `engine.scan`: one step's pass over the slots (`scan`: the query [x ; C(t)], every node's energy
  T_j = d_j / (2 sigma_i^2) + (1 - K_j(t-1)) / sigma^2, K_j(t) = exp(-T_j) written back, 0 where
  T_j >= BOUND_T, the winner and the second) and the norms, mirror and boxes it reads;
- `engine.learn`: a layer's whole step (`learn_step`: the pass, edges, insertion, Eq. 9-10);
- `engine.refs`: a layer's arguments, its pairs and a memory's frame arguments as one object each;
- `engine.replay`: the owed replay through both layers, and the queue of a mini-batch;
- `engine.frame`: a live frame through both layers, with its share of the replay.

`model.irkm.IRKM` keeps the NumPy code of the same equations as the reference that the tests
compare these against.
"""

from __future__ import annotations

from typing import NamedTuple

from topomem.engine.dots import BOUND_T, GROUP, block_bound, block_bound2, dot4, dot4_rows, dots  # noqa: F401
from topomem.engine.frame import direct, frame, frame_replay, frame_step  # noqa: F401
from topomem.engine.learn import (N_PARAMS, P_A_MAX, P_BETA, P_C_IN, P_C_REC, P_GAMMA_B, P_GAMMA_N,  # noqa: F401
                                  P_GLITCH, P_LAM, P_PHI_MINUS, P_PHI_PLUS, P_PSI, P_RHO_A, P_RHO_LABEL, P_RHO_R,
                                  P_ROW_TEST, P_TAU_B, P_TAU_N, P_ZERO_T, adapt, agreed_label, count_label, label_of,
                                  learn_step, peak_abs, prune_scan)
from topomem.engine.refs import (FRAME_FIELDS, LAYER_FIELDS, PAIRS_FIELDS, FrameRef, LayerRef, PairsRef,  # noqa: F401
                                 borrowed, fields, frame_arrays, frame_ref, layer_ref, pairs_arrays, pairs_fields,
                                 pairs_ref)
from topomem.engine.replay import fresh_kernel, owed_end, owed_live, queue_owed, replay, step  # noqa: F401
from topomem.engine.scan import box_block, boxes, refresh, scan  # noqa: F401


class StepOut(NamedTuple):
    """A layer's step (`learn_step`, `step`)."""

    winner: int
    best: int
    second: int
    activity: float
    inserted: bool
    rows: int  # rows the pass computed
    full: bool  # a row of the edge arrays or of the label counts has no free entry left


class FrameOut(NamedTuple):
    """A live frame through both layers (`frame`)."""

    e: tuple  # the EPMN's step, `StepOut`'s fields
    s: tuple  # the SMN's step
    region: int  # the SMN winner's label column (-1: none)
    own: int  # the EPMN winner's agreed label column (-1: none)
    px: float  # the EPMN winner's two stored position columns (metres / position scale)
    py: float
    filled: bool  # a row of the pairs (temporal counts, driven links) filled


class ReplayOut(NamedTuple):
    """One call of the compiled replay (`replay`)."""

    next: int  # the next owed input
    e_prev: int  # the EPMN's previous winner
    s_prev: int  # the SMN's previous winner
    used: int  # the reserved region slots taken so far
    full: bool  # an edge row or label row filled: widen, then call again from `next`


class FoldOut(NamedTuple):
    """The replay part of `frame_replay`."""

    replay: tuple  # `ReplayOut`'s fields (from the head when none was done)
    end: int  # the end of the owed inputs this frame's quota took
    used0: int  # the slots of `new_slots` the live step used (0 or 1)
    done: bool  # the replay fed every input to the end, made no region and filled no edge row
