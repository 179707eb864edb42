"""`_rows`: the temporal counts and driven links as arrays, against the dicts they replaced (a
model kept beside them over random streams of edits), and the driven link against its values
derived by hand."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from topomem import Memory, MemoryParams
from topomem.engine import rows as _rows
from topomem.slam.geometry import relative_pose_values, wrap_angle

SLOTS = 7  # few slots, so that rows and sources fill past the initial width (4) and pairs repeat

EDIT = st.one_of(
    st.tuples(st.just("count"), st.integers(-1, SLOTS - 1), st.integers(0, SLOTS - 1)),
    st.tuples(st.just("pop"), st.integers(0, SLOTS - 1), st.integers(0, SLOTS - 1)),
    st.tuples(st.just("add"), st.integers(0, SLOTS - 1), st.integers(0, SLOTS - 1)),
    st.tuples(st.just("remove"), st.integers(0, SLOTS - 1), st.just(0)),
)


def model_argmax(row: dict) -> int:
    return max(row.items(), key=lambda kv: (kv[1], -kv[0]))[0] if row else -1


def check_against(p: _rows.Pairs, model: dict) -> None:
    view = _rows.RowView(p)
    assert dict(view) == {m: row for m, row in model.items() if row}
    for m in range(SLOTS):
        assert p.best[m] == model_argmax(model.get(m, {})), f"kept argmax of row {m}"
        assert set(p.sources(m)) == {a for a, row in model.items() if m in row}, f"sources of {m}"
    assert len(p) == sum(len(r) for r in model.values()) == int(p.sdeg.sum())
    assert all(p.deg < p.out.shape[1]) and all(p.sdeg < p.src.shape[1]), "a full row left without room"


@settings(max_examples=150, deadline=None)
@given(edits=st.lists(EDIT, min_size=10, max_size=150))
def test_counts_pops_and_removals_keep_the_rows_the_dicts_and_their_argmax(edits):
    """Every edit a layer makes (Eq. 12's count, a pair taken away or added to on a hand-over, a
    node removed) leaves the arrays reading as the dict-of-dicts of counts, with each row's
    kept argmax (Eq. 13, lowest slot on ties) and the index of sources; full rows widen."""
    p = _rows.Pairs(SLOTS, 1, best=True)
    model: dict[int, dict[int, float]] = {}
    for op, m, n in edits:
        if op == "count":
            if _rows.count(*p.fields(), m, n):
                p.keep_room()
            if m >= 0 and m != n:
                model.setdefault(m, {})[n] = model.get(m, {}).get(n, 0.0) + 1.0
        elif op == "pop":
            got = p.pop(m, n)
            want = model.get(m, {}).pop(n, None)
            assert (got is None) == (want is None) and (got is None or got[0] == want)
        elif op == "add":
            p.add(m, n, [0.5])
            model.setdefault(m, {})[n] = model.get(m, {}).get(n, 0.0) + 0.5
        else:  # a node removed: its row and its column
            for k in p.targets(m):
                p.pop(m, k)
            for k in p.sources(m):
                p.pop(k, m)
            model.pop(m, None)
            for row in model.values():
                row.pop(m, None)
        check_against(p, model)
    # the saved form (pairs and sums) loads back to the same rows, argmax and sources
    q = _rows.Pairs(SLOTS, 1, best=True)
    pairs = p.pairs()
    q.load([m for m, _ in pairs], [n for _, n in pairs], [p.get(m, n)[0] for m, n in pairs])
    check_against(q, model)


def test_a_pair_listed_twice_loads_as_its_last_listing():
    p = _rows.Pairs(4, 1, best=True)
    p.load([0, 1, 0], [1, 2, 1], [3.0, 1.0, 5.0])
    assert dict(_rows.RowView(p)) == {0: {1: 5.0}, 1: {2: 1.0}}
    assert p.sources(1) == [0] and p.best[0] == 1


def test_a_tie_goes_to_the_lower_slot_whichever_came_first():
    p = _rows.Pairs(8, 1, best=True)
    for cur in (5, 3):
        _rows.count(*p.fields(), 0, cur)
    assert p.best[0] == 3  # 5 came first, 3 ties it from a lower slot
    _rows.count(*p.fields(), 0, 5)
    assert p.best[0] == 5  # and 5 passes it


def test_the_driven_link_sums_what_was_driven_since_the_place_was_entered():
    """`drive` anchors at the frame that entered a place: the link m -> n then holds the motion
    from there to the first frame at n (relative to the anchor's pose), not from the last frame at m."""
    d = _rows.Pairs(4, 7)
    anchor = np.zeros(len(_rows.ANCHOR_FIELDS))
    out, vals, deg, src, sdeg, _, inc = d.fields()
    # frames at place 0: entered at (0, 0) facing +y, then moving within it; then place 1
    _rows.drive((out, vals, deg, src, sdeg), inc, anchor, -1, 0, (0.0, 0.0, math.pi / 2, 10.0, 0.2))
    _rows.drive((out, vals, deg, src, sdeg), inc, anchor, 0, 0, (0.0, 0.5, math.pi / 2, 11.0, 0.7))
    _rows.drive((out, vals, deg, src, sdeg), inc, anchor, 0, 1, (-1.0, 1.0, math.pi / 2 + 0.3, 12.0, 1.7))
    count, dur, dist, dx, dy, s, c = d.get(0, 1)
    rx, ry, turn = relative_pose_values((0.0, 0.0, math.pi / 2), (-1.0, 1.0, math.pi / 2 + 0.3))
    assert (count, dur, dist) == (1.0, 12.0 - 10.0, 1.7 - 0.2)
    assert (dx, dy) == (rx, ry) == pytest.approx((1.0, 1.0))
    assert (s, c) == (math.sin(turn), math.cos(turn)) and turn == pytest.approx(0.3)
    assert anchor.tolist() == [-1.0, 1.0, math.pi / 2 + 0.3, 12.0, 1.7, 1.0]  # place 1's entering frame
    assert len(d) == 1 and d.sources(1) == [0]


@settings(max_examples=200, deadline=None)
@given(ax=st.floats(-50, 50), ay=st.floats(-50, 50), ah=st.floats(-10, 10), bx=st.floats(-50, 50),
       by=st.floats(-50, 50), bh=st.floats(-10, 10))
def test_the_compiled_driven_link_takes_the_geometry_helpers_values_bit_for_bit(ax, ay, ah, bx, by, bh):
    """The compiled frame's link (`drive`, numba) against the Python helpers it shares with the rest
    of the library (`relative_pose_values`, the sine and cosine of the turn): the same bits."""
    d = _rows.Pairs(2, 7)
    anchor = np.array([ax, ay, ah, 0.0, 0.0, 1.0])
    out, vals, deg, src, sdeg, _, inc = d.fields()
    _rows.drive((out, vals, deg, src, sdeg), inc, anchor, 0, 1, (bx, by, bh, 1.0, 2.0))
    rx, ry, turn = relative_pose_values((ax, ay, ah), (bx, by, bh))
    assert turn == wrap_angle(float(bh - ah))
    assert d.get(0, 1).tolist() == [1.0, 1.0, 2.0, rx, ry, math.sin(turn), math.cos(turn)]


def test_a_memory_copied_and_pickled_keeps_its_counts_and_links():
    import copy
    import pickle

    rng = np.random.default_rng(3)
    mem = Memory(MemoryParams(replay="off"))
    for k in range(80):
        mem.observe(rng.normal(size=16), np.array([0.05 * k, 0.0]))
    for other in (copy.deepcopy(mem), pickle.loads(pickle.dumps(mem))):
        assert dict(other.episodic.next_) == dict(mem.episodic.next_)
        assert {k: v.tolist() for k, v in other.episodic.links_.items()} == \
            {k: v.tolist() for k, v in mem.episodic.links_.items()}
        other.observe(rng.normal(size=16), np.array([4.0, 0.0]))  # and learns on, in its own arrays
        assert other.episodic.drives_.out is not mem.episodic.drives_.out
        other.check_consistency()
