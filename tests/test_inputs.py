"""Hostile and clumsy input to Memory and to the readers: refused with a clear error, nothing
learned is lost, and what is accepted is handled right."""

import gzip
import math
import warnings

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from topomem import Memory
from topomem.model.checks import MAX_POSITION_M
from topomem.io.datasets.sources import read_carmen
from topomem.sim.motion import read_places_lst


def trained(n=25):
    mem = Memory()
    for i in range(n):
        mem.observe(np.array([math.sin(i), math.cos(i), 1.0, 0.5]), (0.1 * i, 0.0), label="a", time=0.2 * i)
    return mem


def frozen(mem):
    out = {"frames": mem.n_frames_, "labels": list(mem.labels_.names), "time": mem.last_time_}
    for name, layer in (("e", mem.episodic), ("s", mem.semantic)):
        arr, meta = layer.get_state()
        out.update({f"{name}/{k}": v.tobytes() for k, v in arr.items()})
        out[f"{name}/meta"] = sorted(meta.items())
    return out


@pytest.mark.parametrize("kwargs, message", [
    (dict(position=(1e155, 0.0)), "more than 100000 m"),
    (dict(position=(1e200, 1e200)), "more than"),
    (dict(position=(0.0, -MAX_POSITION_M * 1.01)), "more than"),
    (dict(features=np.array([1, 2, 3, 4], dtype=complex)), "complex"),
    (dict(features=[1.0, 2.0, 3.0, 1j]), "complex"),
    (dict(position=np.array([1.0, 2.0], dtype=complex)), "complex"),
    (dict(heading=np.complex128(1 + 2j)), "heading must be a finite real"),
    (dict(heading=1j), "heading"),
    (dict(time=np.complex64(9)), "time"),
    (dict(label="a\ud800b"), "lone surrogate"),
    (dict(label="x" * 1001), "at most 1000"),
    (dict(time=1.0), "time runs backwards"),
])
def test_bad_frames_are_refused_and_change_nothing(kwargs, message):
    mem = trained()
    before = frozen(mem)
    args = dict(features=np.ones(4), position=(0.0, 0.0), heading=None, label=None, time=None)
    args.update(kwargs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no ComplexWarning: refused, not cast
        with pytest.raises(ValueError, match=message):
            mem.observe(**args)
    assert frozen(mem) == before


def test_localize_refuses_absurd_positions_without_moving_the_context():
    mem = trained()
    k = mem.episodic.kernel_.copy()
    with pytest.raises(ValueError, match="more than"):
        mem.localize(np.ones(4), (0.0, 2e5))
    assert np.array_equal(k, mem.episodic.kernel_)


def test_a_refused_surrogate_label_leaves_the_memory_savable(tmp_path):
    mem = trained()
    with pytest.raises(ValueError):
        mem.observe(np.ones(4), (0.0, 0.0), label="\udcff", time=99.0)
    mem.save(tmp_path / "m.db")
    assert Memory.load(tmp_path / "m.db").n_frames_ == 25


@pytest.mark.parametrize("scale", [1e200, 1e-200, 1e-310, 1e300])
def test_extreme_feature_scales_keep_their_direction(scale):
    f = np.array([3.0, 4.0, 0.0, 0.0])
    a, b = Memory(), Memory()
    a.observe(f, (0.0, 0.0))
    b.observe(f * scale, (0.0, 0.0))
    # the stored weight is the unit-norm feature, exactly as for the unscaled input
    assert np.allclose(b.episodic.weights_[0, :4], [0.6, 0.8, 0.0, 0.0])
    assert np.allclose(a.episodic.weights_[0], b.episodic.weights_[0])


def test_the_position_bound_is_inclusive_and_far_maps_stay_finite():
    mem = Memory()
    edge = MAX_POSITION_M
    for i in range(30):
        mem.observe(np.array([math.sin(i), 1.0, 0.0]), (edge - 0.1 * i, -edge))
    mem.check_consistency()
    assert np.all(np.isfinite(mem.episodic.state_)) and np.all(np.isfinite(mem.semantic.state_))
    e = mem.localize(np.array([math.sin(3), 1.0, 0.0]), (edge - 0.3, -edge))
    assert np.linalg.norm(e.position - (edge - 0.3, -edge)) < 0.2


def test_time_may_repeat_and_restarts_after_reset_context():
    mem = trained()
    mem.observe(np.ones(4), (2.5, 0.0), time=mem.last_time_)  # equal: allowed (a stop)
    mem.reset_context()
    mem.observe(np.ones(4), (2.5, 0.0), time=0.0)  # a new run starts its clock again
    durations = [d["duration_s"] for *_, d in mem.to_networkx().edges(data=True) if "duration_s" in d]
    assert durations and min(durations) >= 0


def test_one_frame_gives_one_place_even_after_replay_and_prune():
    mem = Memory()
    mem.observe(np.ones(3), (0.0, 0.0), label="a")
    assert mem.replay() >= 0
    mem.prune()
    assert mem.episodic.n_nodes == 1 and mem.semantic.n_nodes == 1
    mem.check_consistency()
    # and the next frame still seeds the second node as usual
    e = mem.observe(np.array([1.0, 0.0, 0.0]), (1.0, 0.0), label="a")
    assert e.inserted and mem.episodic.n_nodes == 2


# ------------------------------------------------------------------ readers
def _places(tmp_path, lines):
    p = tmp_path / "places.lst"
    p.write_text("\n".join(lines) + "\n")
    return p


GOOD = "t1000.0_x1.0_y2.0_a0.5.jpeg CR-A"


@pytest.mark.parametrize("line, message", [
    ("t1001.0_x1e6_y2.0_a0.5.jpeg CR-A", "places.lst:2: position"),
    ("t1001.0_x1.0_y-2e9_a0.5.jpeg CR-A", "places.lst:2: position"),
    ("t1001.0_x1.0_y2.0_a1e300.jpeg CR-A", "places.lst:2: heading"),
    ("t1001.0_x1.0_y2.0_a1e999.jpeg CR-A", "places.lst:2: pose or time is not finite"),
    ("t999.0_x1.0_y2.0_a0.5.jpeg CR-A", "places.lst:2: time 999.0 runs backwards"),
    ("t1.0.0_x1.0_y2.0_a0.5.jpeg CR-A", "places.lst:2: bad number"),
])
def test_places_lst_absurd_lines_name_file_and_line(tmp_path, line, message):
    with pytest.raises(ValueError, match=message):
        read_places_lst(_places(tmp_path, [GOOD, line]))


def _carmen_text(extra=None, n=5):
    lines = []
    for i in range(n):
        t = 0.2 * i
        lines.append(f"ODOM {0.1 * i:.3f} 0.0 0.0 0.5 0 0 {t:.3f} host {t:.3f}")
        lines.append(f"FLASER 3 1.0 2.0 3.0 {0.1 * i:.3f} 0.0 0.0 {0.1 * i:.3f} 0.0 0.0 {t:.3f} host {t:.3f}")
    if extra:
        lines.append(extra)
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("extra, message", [
    ("FLASER -3 1.0 2.0 3.0 0 0 0 0 0 0 1.0 host 1.0", "log:11: malformed FLASER"),
    ("FLASER 3 1.0 2.0 3.0 1e7 0 0 0 0 0 1.0 host 1.0", "log:11: position"),
    ("FLASER 3 1.0 nan 3.0 0 0 0 0 0 0 1.0 host 1.0", "log:11: FLASER ranges"),
    ("FLASER 3 1.0 -2 3.0 0 0 0 0 0 0 1.0 host 1.0", "log:11: FLASER ranges"),
    ("ODOM 1e300 0.0 0.0 0.5 0 0 1.0 host 1.0", "log:11: position"),
    ("ODOM 0.0 0.0 inf 0.5 0 0 1.0 host 1.0", "log:11: pose or time is not finite"),
])
def test_carmen_absurd_lines_name_file_and_line(tmp_path, extra, message):
    p = tmp_path / "run.log"
    p.write_text(_carmen_text(extra))
    with pytest.raises(ValueError, match=message):
        read_carmen(p)


def test_carmen_truncated_gzip_is_a_value_error(tmp_path):
    p = tmp_path / "run.log.gz"
    with gzip.open(p, "wt") as fh:
        fh.write(_carmen_text(n=400))
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match="truncated or corrupt gzip"):
        read_carmen(p)


def test_carmen_jittering_clock_never_runs_backwards(tmp_path):
    text = _carmen_text(n=6).replace("FLASER 3 1.0 2.0 3.0 0.300 0.0 0.0 0.300 0.0 0.0 0.600",
                                     "FLASER 3 1.0 2.0 3.0 0.300 0.0 0.0 0.300 0.0 0.0 0.350")
    p = tmp_path / "run.log"
    p.write_text(text)
    t = read_carmen(p)["times"]
    assert np.all(np.diff(t) >= 0) and t[3] == pytest.approx(0.4)


@settings(max_examples=60, deadline=None)
@given(st.text(alphabet="tx_ya.0123456789e-+ jpegCRAnif", min_size=0, max_size=60))
def test_places_lst_fuzz_lines_parse_or_refuse_with_line_number(tmp_path_factory, line):
    d = tmp_path_factory.mktemp("fuzz")
    p = _places(d, [GOOD, line])
    try:
        times, poses, labels, names = read_places_lst(p)
    except ValueError as e:
        assert "places.lst" in str(e)
        return
    assert np.all(np.isfinite(poses)) and np.all(np.abs(poses[:, :2]) <= MAX_POSITION_M)
    assert np.all(np.diff(times) >= 0)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.sampled_from(["1.0", "-2", "1e9", "nan", "inf", "x", "0", "3", "-1", "1e-3"]), min_size=0, max_size=14),
       st.sampled_from(["ODOM", "FLASER"]))
def test_carmen_fuzz_lines_parse_or_refuse_with_line_number(tmp_path_factory, fields, kind):
    d = tmp_path_factory.mktemp("fuzz")
    p = d / "run.log"
    p.write_text(_carmen_text(" ".join([kind] + fields)))
    try:
        out = read_carmen(p)
    except ValueError as e:
        assert "run.log:11" in str(e)
        return
    assert np.all(np.isfinite(out["poses"])) and np.all(np.isfinite(out["ranges"]))
    assert np.all(np.abs(out["poses"][:, :2]) <= MAX_POSITION_M)
