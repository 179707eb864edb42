"""The kernels' inline exp (topomem._exp) against the C library's, value for value."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

_exp = pytest.importorskip("topomem._exp")
from numba import njit  # noqa: E402

# The library this algorithm is (glibc from 2.28 on); elsewhere the library's exp may round
# differently, and only the accuracy test below applies.
_libc, _version = __import__("platform").libc_ver()
_GLIBC = _libc == "glibc" and tuple(int(v) for v in _version.split(".")[:2]) >= (2, 28)
library_exp = pytest.mark.skipif(not _GLIBC, reason="the C library is not glibc >= 2.28, whose exp this is")


@njit(cache=True)
def _library(xs):
    """The C library's exp of each value, as the compiled kernels called it (np.exp in nopython
    code lowers to the library's `exp`)."""
    out = np.empty(xs.size)
    for i in range(xs.size):
        out[i] = np.exp(xs[i])
    return out


@njit(cache=True)
def _inline(xs):
    out = np.empty(xs.size)
    for i in range(xs.size):
        out[i] = _exp.exp(xs[i])
    return out


def _same(xs):
    xs = np.ascontiguousarray(xs, dtype=np.float64)
    a, b = _inline(xs), _library(xs)
    bad = np.flatnonzero(~((a == b) & (np.signbit(a) == np.signbit(b)) | (np.isnan(a) & np.isnan(b))))
    assert bad.size == 0, f"{bad.size} of {xs.size} differ, first at x = {xs[bad[0]]!r}: {a[bad[0]]!r} vs {b[bad[0]]!r}"


@library_exp
def test_the_kernels_range_is_the_librarys_exp_bit_for_bit():
    """K = exp(-T) for T in [0, 40) (kernels.BOUND_T), a million random T, and the winner's K at
    any T: the same bits as the library's exp, and as CPython's math.exp on a sample."""
    rng = np.random.default_rng(7)
    _same(-rng.uniform(0.0, 40.0, 1_000_000))
    _same(-rng.exponential(3.0, 200_000))
    _same(-rng.uniform(40.0, 2000.0, 50_000))  # (the winner's activity; 512 and on: the library's)
    xs = -rng.uniform(0.0, 40.0, 2_000)
    assert _inline(xs).tolist() == [math.exp(x) for x in xs]


@library_exp
def test_every_edge_of_the_reduction_and_the_special_arguments():
    """Arguments next to the points where k = round(x N / ln2) changes (half-way between two
    multiples of ln2 / N, and a few ulps either side), next to 2^-54 (below it exp is 1 + x) and
    512 (the library's special cases), zero of both signs, inf, -inf and NaN."""
    k = np.arange(0, int(600 * 128 / math.log(2)) + 2)
    mid = -(k + 0.5) * math.log(2) / 128
    xs = [mid, np.nextafter(mid, 0.0), np.nextafter(mid, -np.inf), -k * math.log(2) / 128]
    for e in (1e-15, 1e-12, 1e-9):
        xs += [mid * (1 + e), mid * (1 - e)]
    xs = np.concatenate(xs)
    _same(np.concatenate([xs, -xs[np.abs(xs) < 700]]))
    edges = [2.0 ** -54, 512.0, 709.782712893384, 745.1332191019412]
    near = [v * (1 + d * 2.0 ** -52) for v in edges for d in range(-3, 4)]
    _same(np.array(near + [-v for v in near] + [0.0, -0.0, 5e-324, -5e-324, np.inf, -np.inf, np.nan, 1e-300, -1e-300]))
    _same(-np.logspace(-320, 0, 20_000))


@library_exp
@settings(max_examples=200, deadline=None)
@given(st.floats(-745.2, 709.8, allow_nan=False))
def test_any_argument_is_the_librarys_exp(x):
    _same(np.array([x]))


@library_exp
def test_a_wrong_table_entry_or_constant_is_caught(monkeypatch):
    """Planted bugs: one table entry's correction t_j dropped (s_j alone), and the cubic
    coefficient off by one part in 10^9; the comparison above must see each. (An ulp of t_j or of
    a coefficient changes no result: they enter far below the last bit.) Each is `_exp.exp`
    compiled afresh with the module's value replaced (a compiled function takes its globals as
    they are when it compiles)."""
    rng = np.random.default_rng(3)
    xs = -rng.uniform(0.0, 40.0, 200_000)
    want = _library(xs)

    def compiled_with(name, value):
        monkeypatch.setattr(_exp, name, value)
        one = njit(_exp.exp.py_func)

        @njit
        def run(xs):
            out = np.empty(xs.size)
            for i in range(xs.size):
                out[i] = one(xs[i])
            return out

        got = run(xs)
        monkeypatch.undo()
        return got

    assert np.array_equal(compiled_with("_C3", _exp._C3), want)  # compiled afresh, unchanged: the same
    dropped = _exp._TAILS.copy()
    dropped[37] = 0.0
    assert not np.array_equal(compiled_with("_TAILS", dropped), want)
    assert not np.array_equal(compiled_with("_C3", _exp._C3 * (1 + 1e-9)), want)


def test_within_half_an_ulp_and_a_little_of_the_true_value():
    """On any platform: against e^x in 50-digit decimal arithmetic, within 0.51 ulp (the
    algorithm's bound is 0.509), over the kernels' range."""
    from decimal import Decimal, localcontext

    rng = np.random.default_rng(11)
    xs = np.concatenate([-rng.uniform(0.0, 40.0, 3000), rng.uniform(-700.0, 700.0, 1000)])
    got = _inline(xs)
    with localcontext() as ctx:
        ctx.prec = 50
        for x, y in zip(xs.tolist(), got.tolist()):
            true = Decimal(x).exp()
            ulp = Decimal(math.ulp(float(true)))
            assert abs(Decimal(y) - true) <= Decimal("0.51") * ulp, x
