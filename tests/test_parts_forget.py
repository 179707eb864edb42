"""Forgetting on its own (MemoryParams.forget): a corridor driven there and back, lap after lap,
whose places the robot expects and finds (unchanged, with noisy positions) or expects and misses
(a stretch whose views changed), and a wall met ahead. Through the memory's public methods."""

import dataclasses

import numpy as np
import pytest

from topomem import Memory, MemoryParams
from topomem.params import ForgetParams


def corridor(a=0.0, b=4.0, step=0.1):
    n = int(round(abs(b - a) / step))
    return np.array([[a + (b - a) * k / n, 0.0] for k in range(n + 1)])


def look(x, changed=False):
    k = np.arange(1, 9)
    if changed:  # the stretch was refurbished: it looks like nothing the map holds
        return np.concatenate([np.cos(2.3 * x * k + 0.3), np.sin(1.7 * x * k)])
    return np.concatenate([np.sin(0.9 * x * k), np.cos(0.9 * x * k + 1.0)])


CHANGED = (1.5, 2.5)  # the stretch of corridor that changes


def laps(n, change_from=None, noise=0.0, **forget):
    """Drive the corridor there and back n times; from lap `change_from` on the stretch CHANGED
    looks new. Returns the memory and the place ids after each lap."""
    mem = Memory(dataclasses.replace(MemoryParams(), forget=ForgetParams(enabled=True, **forget)), seed=0)
    rng = np.random.default_rng(4)
    t, after = 0.0, []
    fwd = corridor()
    for lap in range(n):
        for pts in (fwd, fwd[::-1]):
            for p in pts:
                q = p + noise * rng.standard_normal(2)
                changed = change_from is not None and lap >= change_from and CHANGED[0] <= p[0] <= CHANGED[1]
                mem.observe(look(q[0], changed), q, time=t)
                t += 0.2
        after.append(set(mem.place_ids().tolist()))
    return mem, after


@pytest.mark.parametrize("noise", [0.0, 0.03, 0.06])
def test_an_unchanged_corridor_driven_lap_after_lap_forgets_nothing(noise):
    mem, after = laps(12, noise=noise)
    # (a noisy lap may still add places; none is ever taken away)
    assert all(a <= b for a, b in zip(after[:-1], after[1:])), [len(a) for a in after]
    mem.check_consistency()


def test_places_expected_and_missed_are_forgotten_after_their_misses_and_no_sooner():
    """From lap 2 on the changed stretch's old places are expected on every passage and never win
    (new places are made for the new views). Each passage there and back is one miss: after one
    changed lap (2 misses) they are all still there, after the third miss they are gone; the places
    of the unchanged corridor stay."""
    mem, after = laps(5, change_from=1)
    first = after[0]
    old_xy = {}
    m0, _ = laps(1)
    for i in m0.place_ids().tolist():
        old_xy[i] = m0.place_position(i)[0]
    # (the places at the stretch's ends also win frames of the unchanged corridor beside it)
    inside = {i for i, x in old_xy.items() if CHANGED[0] + 0.05 < x < CHANGED[1] - 0.2}
    outside = {i for i, x in old_xy.items() if x < CHANGED[0] - 0.3 or x > CHANGED[1] + 0.3}
    assert inside and outside and set(old_xy) == first
    assert inside <= after[1], "forgotten before the third miss"
    assert not (inside & after[-1]), "a place missed on every passage was kept"
    assert outside <= after[-1], "an unchanged place was forgotten"
    assert len(after[-1] - first) >= len(inside)  # the new views made places of their own
    mem.check_consistency()


def removed_at(misses):
    """The passage (0, 1: the unchanged first lap; the stretch changed from passage 2 on) after
    which the changed stretch's old places were first found removed."""
    mem = Memory(dataclasses.replace(MemoryParams(), forget=ForgetParams(enabled=True, misses=misses)), seed=0)
    m0, _ = laps(1)
    inside = {i for i in m0.place_ids().tolist() if CHANGED[0] + 0.05 < m0.place_position(i)[0] < CHANGED[1] - 0.2}
    t, fwd = 0.0, corridor()
    for passage in range(2 * 6):
        for p in fwd if passage % 2 == 0 else fwd[::-1]:
            changed = passage >= 2 and CHANGED[0] <= p[0] <= CHANGED[1]
            mem.observe(look(p[0], changed), p, time=t)
            t += 0.2
        if inside - set(mem.place_ids().tolist()):
            return passage
    return None


def test_each_miss_allowed_keeps_the_changed_places_one_passage_longer():
    """The old places of the changed stretch are missed on each passage from passage 2 on; the
    miss of a passage is judged as the next one starts (when another place is expected), so with
    `misses` allowed they are found removed after passage misses + 2."""
    at = [removed_at(m) for m in (1, 2, 3, 4)]
    assert at == [3, 4, 5, 6], at


def test_a_wall_met_ahead_blocks_the_ways_through_it_and_forgets_the_places_in_it():
    mem, _ = laps(1)
    # drive to x = 1.0 facing +x, then meet a wall 0.35 m ahead
    for i, x in enumerate(np.arange(0.0, 1.01, 0.1)):
        mem.observe(look(x), np.array([x, 0.0]), heading=0.0, time=100.0 + 0.2 * i)
    out = mem.blocked_ahead(0.35)
    assert out["removed"], out
    ids = set(mem.place_ids().tolist())
    assert not (set(out["removed"]) & ids)
    blocked = mem.blocked_links()
    assert all(a in ids and b in ids for a, b in blocked.tolist())
    assert all(a in ids and b in ids for a, b in out["blocked"])
    mem.check_consistency()
