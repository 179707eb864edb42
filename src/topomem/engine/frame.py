"""A live frame through both layers in one compiled call (`frame`), with this frame's share of
the owed replay (`frame_replay`); and `direct`, a kernel's entry point for fixed argument types."""

from __future__ import annotations

import numpy as np
from numba import njit

from topomem.engine import rows as _rows
from topomem.engine.learn import P_GAMMA_B, agreed_label, label_of, learn_step
from topomem.engine.refs import borrow, borrowed, pairs_fields
from topomem.engine.replay import owed_end, replay
from topomem.engine.schedule import replay_quota

@njit(cache=True)
def frame(F, f, norm, live, flags):
    """`frame_step` on the layers and arrays that F (a `FrameRef`) holds."""
    return frame_step(f, norm, live, flags, F, borrow(F.x), borrow(F.views), borrow(F.anchor))


@njit(cache=True)
def frame_step(f, norm, live, flags, F, x, view, anchor):
    """A live frame through both layers (E and S: their `LayerRef`s) in one call, as
    `Memory.observe` steps them one after the
    other when nothing moves a place in between (recorded pose, or no loop closure): the EPMN input
    x = [f / norm ; (px, py) / scale] (`EpisodicLayer.encode` of the unit features f / norm, written
    into `x`: the same IEEE division as NumPy's `f / norm`), its step
    (`learn_step`, label, insertion and temporal test on), then the SMN's step on the EPMN winner's
    weight with the same label, then the SMN winner's label (`label_of`) and the EPMN winner's
    agreed label (`agreed_label` with `margin`), which the estimate names; the EPMN winner's
    viewing direction seen at `heading` (`EpisodicLayer.see`'s running mean in `view`, its
    operations; the caller writes a new place's birth); both layers' temporal counts (Eq. 12, in
    ET and ST: their `trans_` as `PairsRef`s, `_rows.count`); and the EPMN's driven link (ED, its
    `drives_`, and `anchor`: `_rows.drive` at the odometry pose (mx, my, mh), time t and the
    odometer reading after this frame). The caller keeps the Python-side indexes of both layers,
    as after each `learn_step` (the temporal count done), and widens the pairs' rows where one
    filled.

    `live` is (px, py, heading, scale, label, margin, e_new, e_prev, e_n, s_new, s_prev, s_n, mx,
    my, mh, t, odometer): the pose, the position scale, the label column and the label margin,
    per layer the new node's slot, the previous winner and the used range, and the motion;
    `flags` (zero, mirror, e_bound, s_bound); `F` the `FrameRef` whose input buffer `x`, viewing
    directions `view` and `anchor` come borrowed.

    Returns (the EPMN step's 7 values, the SMN step's 7, the region's label, the place's, the
    EPMN winner's two stored position columns (for the estimate's position), whether a row of
    pairs filled): `kernels.FrameOut`."""
    px, py, heading, scale, label, margin, e_new, e_prev, e_n, s_new, s_prev, s_n, mx, my, mh, t, odometer = live
    zero, mirror, e_bound, s_bound = flags
    E, S, ET, ST, ED = F.E, F.S, F.ET, F.ST, F.ED
    nf = f.size
    for k in range(nf):
        x[k] = f[k] / norm
    x[nf] = px / scale
    x[nf + 1] = py / scale
    Ef, Sf = borrowed(E), borrowed(S)
    state, dim = Ef[6], Ef[1]
    e = learn_step(x, label, (True, True, True, False, False), e_new, e_prev, e_n, Ef, (zero, mirror, e_bound))
    ew = e[0]
    sm = learn_step(state[ew, :dim], label, (True, True, True, True, False), s_new, s_prev, s_n, Sf, (zero, mirror, s_bound))
    sw = sm[0]
    region = label_of(Sf[14], sw)
    own = agreed_label(Ef[14], ew, margin)
    c = np.cos(heading)
    s = np.sin(heading)
    if e[4]:  # (inserted)
        view[ew, 0] = c
        view[ew, 1] = s
    else:
        g = Ef[0][P_GAMMA_B]
        vx = view[ew, 0]
        vy = view[ew, 1]
        view[ew, 0] = vx + g * (c - vx)
        view[ew, 1] = vy + g * (s - vy)
    filled = _rows.count(*pairs_fields(ET), e_prev, ew)
    filled |= _rows.count(*pairs_fields(ST), s_prev, sw)
    D = pairs_fields(ED)
    filled |= _rows.drive((D[0], D[1], D[2], D[3], D[4]), D[6], anchor, e_prev, ew, (mx, my, mh, t, odometer))
    return e, sm, region, own, state[ew, dim - 2], state[ew, dim - 1], filled


@njit(cache=True)
def frame_replay(F, f, norm, live, flags, owed, head, sched, saved, e_ids, insert, new_slots):
    """`frame`, then this frame's share of the owed replay in the same call, as `Memory.observe`
    feeds it after the frame (`owed_end` from `head` within this frame's quota,
    `schedule.replay_quota` of `sched` = (frames learned with this one, the mini-batch size,
    MemoryParams.replay_budget); then `replay` with `save`, its live recurrence kept in `saved` =
    (saved_e, saved_s, dirty_e, dirty_s)), so that a frame that replays pays one call. `owed` is the replay queue's
    (ids, slots, first, through). `new_slots[0]` is the SMN's new slot: the regions the replay
    makes take the slots after it when the live step made one there. The replay is left to the
    caller (none done: the returned end is `head`) when the live step filled an edge row, which
    must widen first. The EPMN winner's stored position (its two position columns) is read before
    the replay, which may move it, for the frame's estimate.

    Returns (`frame`'s values, (`replay`'s 5 values, from `head` when none was done; the replay's
    end; the slots of `new_slots` the live step used, 0 or 1; whether the replay is done with
    nothing left to the caller: it fed every input to the end, made no region and filled no edge
    row)): `kernels.FrameOut` and `kernels.FoldOut`."""
    out = frame(F, f, norm, live, flags)
    e, sm = out[0], out[1]
    e_new, e_n, s_new, s_n = live[6], live[8], live[9], live[11]
    E, S = F.E, F.S
    ew, sw = e[0], sm[0]
    # the used ranges after the live step (a node made at the next unused slot extends them)
    if e[4] and e_new >= e_n:
        e_n = e_new + 1
    if sm[4] and s_new >= s_n:
        s_n = s_new + 1
    used0 = 1 if sm[4] else 0
    if e[6] or sm[6]:
        return out, ((head, ew, sw, used0, False), head, used0, False)
    frames, batch, cap = sched
    ids, slots, first, _ = owed
    end, _ = owed_end(ids, slots, first, head, replay_quota(frames, batch, ids.size - head, cap), e_ids, E.alive, e_n)
    r = replay(owed, (head, head, end), True, (saved[0], saved[1], e_n, s_n, saved[2], saved[3]), e_ids, insert, new_slots, used0,
               (ew, sw, e_n, s_n), E, S, flags)
    return out, (r, end, used0, r[0] == end and r[3] == used0 and not r[4])


def direct(dispatcher, args: tuple):
    """The machine code that `dispatcher` runs for exactly the types of `args` (its compiled
    entry point), to call in its place where a call site's argument types cannot change from one
    call to the next; the dispatcher itself where it has none compiled for exactly them.

    A dispatcher types every argument on each call before it picks the machine code: for `frame`'s
    19 arguments, two of them `LayerRef`s (typed in Python), that was 3.5 us a call against 1.2 us
    for the entry point with the same arguments. The entry point
    unboxes its arguments as the types it was compiled for and checks none of them: a caller must
    pass the same types each time (`Memory` keeps its arrays' dtypes and layouts, and gives the
    frame kernels a C-contiguous writeable float64 feature vector; `tests/test_realtime.py` checks
    every call of a stream against the kept types)."""
    if not hasattr(dispatcher, "typeof_pyval"):  # (a wrapper put in its place: a benchmark's timer)
        return dispatcher
    sig = tuple(dispatcher.typeof_pyval(a) for a in args)
    compiled = dispatcher.overloads.get(sig)
    return dispatcher if compiled is None else compiled.entry_point
