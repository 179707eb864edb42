"""The compiled replay: the owed inputs a replay feeds (`owed_end`), their steps through both
layers (`replay`), a mini-batch's sequences queued in one call (`queue_owed`), and a layer's step
from Python on its `LayerRef` (`step`)."""

from __future__ import annotations

import numpy as np
from numba import njit

from topomem.engine.learn import label_of, learn_step
from topomem.engine.refs import borrowed

@njit(cache=True)
def step(x, label, mode, new_slot, prev, n, L, flags):
    """`learn_step` on the layer that `L` (a `LayerRef`) holds."""
    return learn_step(x, label, mode, new_slot, prev, n, borrowed(L), flags)


@njit(cache=True)
def fresh_kernel(kernel, alive, lo, hi, kdirty):
    """A fresh recurrent state's K on slots [lo, hi): 1 on live slots, 0 elsewhere
    (IRKM.reset_context); their groups marked as holding K != 0 (`kdirty`)."""
    for j in range(lo, hi):
        kernel[j] = 1.0 if alive[j] else 0.0
    for g in range(lo >> 6, (hi + 63) >> 6):
        kdirty[g] = True


@njit(cache=True)
def keep_live(kernel, kdirty, n, saved, dirty):
    """Keep the live K of slots [0, n) in `saved`, and per group of 64 slots whether it may hold
    K != 0 in `dirty`: only those groups' values are copied (the others' K are all 0)."""
    for g in range((n + 63) >> 6):
        d = kdirty[g]
        dirty[g] = d
        if d:
            for j in range(g << 6, min((g << 6) + 64, n)):
                saved[j] = kernel[j]


@njit(cache=True)
def put_back_live(kernel, kdirty, n, saved, dirty):
    """Put back what `keep_live` kept on slots [0, n): a group that held K != 0 takes its values
    (and may hold K != 0 again), a group whose K were all 0 is written 0 where the replay made it
    hold K != 0; slots from n on (nodes made since) keep theirs."""
    for g in range((n + 63) >> 6):
        lo = g << 6
        hi = min(lo + 64, n)
        if dirty[g]:
            for j in range(lo, hi):
                kernel[j] = saved[j]
            kdirty[g] = True
        elif kdirty[g]:
            for j in range(lo, hi):
                kernel[j] = 0.0
            if lo + 64 <= n:  # (a group that runs past n holds nodes made since: it stays marked)
                kdirty[g] = False


@njit(cache=True)
def owed_live(ids, slots, j, e_ids, e_alive, e_n):
    """Whether owed input j still names a live place: the slot it was queued at holds that id."""
    u = slots[j]
    return u >= 0 and u < e_n and e_alive[u] and e_ids[u] == ids[j]


@njit(cache=True)
def owed_end(ids, slots, first, i, budget, e_ids, e_alive, e_n):
    """The end of the owed inputs a replay from i feeds, as `FrameEngine.replay_some` takes them:
    whole sequences (`first` marks their starts), oldest first, while the live inputs taken stay
    within `budget` (< 0: all), and at least one sequence. Returns (end, live inputs taken)."""
    n = ids.size
    fed = 0
    pos = i
    while pos < n:
        q = pos + 1
        while q < n and not first[q]:
            q += 1
        if budget >= 0 and fed > 0 and fed + (q - pos) > budget:
            break
        for j in range(pos, q):
            if owed_live(ids, slots, j, e_ids, e_alive, e_n):
                fed += 1
        pos = q
    return pos, fed


@njit(cache=True)
def replay(owed, span, save, saved, e_ids, insert, new_slots, used, prevs, E, S, flags):
    """Owed replay inputs i .. end-1 through both layers (E and S: their `LayerRef`s), as
    `Memory._feed` feeds them one by one.
    Input j is EPMN node `ids[j]`, queued at slot `slots[j]`; it is skipped where that slot no
    longer holds it (pruned since). Where `first[j]` a sequence starts (both contexts reset); each
    input is the node's weight, learned by the EPMN without insertion where `through[j]`, and its
    winner's weight (elsewhere the node's own) goes to the SMN with the node's label (insertion as
    `insert`; a new region takes `new_slots[used]`, the next free slot).

    The live recurrence is kept across the replay of inputs start .. end-1: with `save` (the first
    call of a replay, i == start) both layers' K of their first n_e0 and n_s0 slots go into
    `saved_e` and `saved_s`, and once i reaches `end` they are put back (nodes added since keep
    theirs); the EPMN's only where one of those inputs goes through it (else no step writes its K);
    the caller keeps the previous winners.

    Stops after the input that leaves an edge row full, and before an input when every slot of
    `new_slots` has been taken (the caller reserves more, and calls again from the returned i).
    The arguments in groups: `owed` (ids, slots, first, through), `span` (start, i, end), `saved`
    (saved_e, saved_s, n_e0, n_s0, dirty_e, dirty_s: `keep_live`), `prevs` (e_prev, s_prev, e_n, s_n: the previous winners and
    the used ranges), `flags` (zero, mirror, e_bound, s_bound).

    Returns (next i, EPMN previous winner, SMN previous winner, new regions so far, full); the
    steps count themselves (`learn_step`'s `counts`)."""
    ids, slots, first, through = owed
    start, i, end = span
    saved_e, saved_s, n_e0, n_s0, dirty_e, dirty_s = saved
    e_prev, s_prev, e_n, s_n = prevs
    zero, mirror, e_bound, s_bound = flags
    Ef, Sf = borrowed(E), borrowed(S)
    e_kernel, e_alive, e_state, e_labels, e_dim = Ef[11], Ef[10], Ef[6], Ef[14], Ef[1]
    s_kernel, s_alive = Sf[11], Sf[10]
    e_touched = False
    for j in range(start, end):
        if through[j]:
            e_touched = True
            break
    if save:
        if e_touched:
            keep_live(e_kernel, Ef[26], n_e0, saved_e, dirty_e)
        keep_live(s_kernel, Sf[26], n_s0, saved_s, dirty_s)
    full = False
    e_fresh = False
    s_fresh = False
    while i < end and not full and used < new_slots.size:
        if first[i]:
            # a fresh recurrence (K = 1 on every live slot) for the sequence's first step of each
            # layer, written only on the rows that step computes (`scan`'s fresh); a sequence to
            # the SMN alone never reads the EPMN's K: left as it is
            e_fresh = through[i]
            s_fresh = True
            e_prev = -1
            s_prev = -1
        live = owed_live(ids, slots, i, e_ids, e_alive, e_n)
        u = slots[i]
        i += 1
        if not live:
            continue
        z = label_of(e_labels, u)
        w = u
        f1 = False
        if through[i - 1]:
            w, _, _, _, _, _, f1 = learn_step(e_state[u, :e_dim], -1, (True, False, False, False, e_fresh), -1, e_prev, e_n,
                                              Ef, (zero, mirror, e_bound))
            e_prev = w
            e_fresh = False
        slot = new_slots[used]
        r, _, _, _, ins, _, f2 = learn_step(e_state[w, :e_dim], z, (True, insert, False, True, s_fresh), slot, s_prev, s_n,
                                            Sf, (zero, mirror, s_bound))
        if ins:
            used += 1
            if slot >= s_n:
                s_n = slot + 1
        s_prev = r
        s_fresh = False
        full = f1 or f2
    if i >= end:
        # a sequence that started and fed a layer nothing since: its fresh recurrence, which the
        # nodes made during the replay keep (the older ones get the live K back below)
        if e_fresh:
            fresh_kernel(e_kernel, e_alive, n_e0, e_n, Ef[26])
        if s_fresh:
            fresh_kernel(s_kernel, s_alive, n_s0, s_n, Sf[26])
        if e_touched:
            put_back_live(e_kernel, Ef[26], n_e0, saved_e, dirty_e)
        put_back_live(s_kernel, Sf[26], n_s0, saved_s, dirty_s)
    return i, e_prev, s_prev, used, full


@njit(cache=True)
def queue_owed(recent, alive, succ, ids, depth, drawn, drawn_depth, drawn_alone, old_ids, old_slots, old_first,
               old_through, head):
    """`ReplayQueue.queue_batch` on the recent schedule, in one call: the sequences a mini-batch owes,
    after the owed inputs from `head` on. The starts are the batch's winners (`recent`: the live
    ones, each once, in the order of their first win), then the drawn starts `drawn`; each start
    is followed by up to `depth` (drawn: `drawn_depth`) kept successors (`succ`: Eq. 13's argmax
    by slot, -1 for none), as `EpisodicLayer.replay_sequences` walks them. A drawn sequence feeds
    the SMN alone where `drawn_alone`. Returns the owed (ids, slots, first, through) and the
    inputs queued (0: the owed arrays are left as they were)."""
    nr = recent.size
    starts = np.empty(nr + drawn.size, dtype=np.int64)
    ns = 0
    for i in range(nr):
        u = recent[i]
        if not alive[u]:
            continue
        seen = False
        for j in range(ns):
            if starts[j] == u:
                seen = True
                break
        if not seen:
            starts[ns] = u
            ns += 1
    n_recent = ns
    for i in range(drawn.size):
        starts[ns] = drawn[i]
        ns += 1
    keep = max(old_ids.size - head, 0)
    cap = keep + ns * (max(depth, drawn_depth) + 1)
    o_ids = np.empty(cap, dtype=np.int64)
    o_slots = np.empty(cap, dtype=np.int64)
    o_first = np.zeros(cap, dtype=np.bool_)
    o_through = np.empty(cap, dtype=np.bool_)
    for j in range(keep):
        o_ids[j] = old_ids[head + j]
        o_slots[j] = old_slots[head + j]
        o_first[j] = old_first[head + j]
        o_through[j] = old_through[head + j]
    m = keep
    for i in range(ns):
        u = starts[i]
        d = depth if i < n_recent else drawn_depth
        through = i < n_recent or not drawn_alone
        o_first[m] = True
        for step in range(d + 1):
            if step > 0:
                u = succ[u]
                if u < 0:
                    break
            o_slots[m] = u
            o_ids[m] = ids[u]
            o_through[m] = through
            m += 1
    return o_ids[:m].copy(), o_slots[:m].copy(), o_first[:m].copy(), o_through[:m].copy(), m - keep
