"""Tests of the uniform quantizer (Q1) and its level limit."""

from __future__ import annotations

import math

import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from usv_control.quantizer import level_limit, quantize, quantize_sat

EPS = 2.0**-52
taus = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)
steps = st.floats(min_value=1e-3, max_value=10.0, allow_nan=False, allow_infinity=False)


def _on_grid(n: int, q: float, o: float) -> None:
    """Q = n o with an integer n (bitwise), and the M5 check |Q/o - round(Q/o)| < 1e-9.

    Q/o is not an exact integer in float (3 * 0.1 / 0.1 = 3.0000000000000004); the absolute
    1e-9 of M5 holds up to |n| ~ 1e6 levels, beyond that the fraction is a few ulps of n.
    """
    assert type(n) is int
    assert q == n * o
    assert round(q / o) == n
    assert abs(q / o - n) < max(1e-9, 4 * EPS * abs(n))


@settings(deadline=None)  # shared, loaded machine: no per-example deadline
@given(tau=taus, o=steps)
@example(tau=0.15, o=0.1)
@example(tau=1e6, o=1e-3)
def test_output_on_grid_and_within_half_step(tau: float, o: float) -> None:
    """(Q1): every output is an integer multiple of o and |Q - tau| <= o/2 (unsaturated)."""
    n, q = quantize(tau, o)
    _on_grid(n, q, o)
    # o/2 plus the rounding of tau/o, n*o and the subtraction (a few ulps of |tau|).
    assert abs(q - tau) <= o / 2 + 4 * EPS * max(abs(tau), o)


@settings(deadline=None)  # shared, loaded machine: no per-example deadline
@given(tau=taus, o=steps)
def test_odd_symmetry_and_sign(tau: float, o: float) -> None:
    """(Q1): Q(-tau) = -Q(tau); the level never has the opposite sign of tau."""
    n, q = quantize(tau, o)
    n2, q2 = quantize(-tau, o)
    assert (n2, q2) == (-n, -q)
    assert n * tau >= 0
    assert q * tau >= 0


@settings(deadline=None)  # shared, loaded machine: no per-example deadline
@given(tau=taus, o=steps)
def test_equals_literal_formula_where_the_addition_is_exact(tau: float, o: float) -> None:
    """(Q1): n = sgn(tau) floor(|tau|/o + 1/2) whenever |tau|/o + 1/2 is computed without rounding."""
    x = abs(tau) / o
    assume((x + 0.5) - x == 0.5 and (x + 0.5) - 0.5 == x)
    n, _ = quantize(tau, o)
    assert n == int(math.copysign(1, tau) * math.floor(x + 0.5)) if tau != 0 else n == 0


@pytest.mark.parametrize(
    ("tau", "o", "expected"),
    [
        (0.75, 0.5, (2, 1.0)),  # 1.5 levels: half-way, away from zero
        (-0.75, 0.5, (-2, -1.0)),
        (0.25, 0.5, (1, 0.5)),  # 0.5 levels
        (-0.25, 0.5, (-1, -0.5)),
        (1.25, 0.5, (3, 1.5)),  # 2.5 levels (banker's rounding would give 2)
        (-1.25, 0.5, (-3, -1.5)),
        (0.15, 0.1, (1, 0.1)),  # 0.15/0.1 = 1.4999999999999998 in float (spec §8.1)
    ],
)
def test_half_way_rounds_away_from_zero(tau: float, o: float, expected: tuple[int, float]) -> None:
    """(Q1), R14: MATLAB round, half away from zero, on exactly representable halves."""
    assert quantize(tau, o) == expected


def test_just_below_half_rounds_down() -> None:
    """(Q1): MATLAB round(0.49999999999999994) = 0, although floor(x + 1/2) in float gives 1."""
    x = 0.49999999999999994
    assert math.floor(x + 0.5) == 1
    assert quantize(x, 1.0) == (0, 0.0)
    assert quantize(-x, 1.0) == (0, 0.0)


def test_zero() -> None:
    """(Q1): sgn(0) = 0, so Q(0) = Q(-0) = 0."""
    assert quantize(0.0, 0.1) == (0, 0.0)
    assert quantize(-0.0, 0.1) == (0, 0.0)
    assert math.copysign(1.0, quantize(-0.0, 0.1)[1]) == 1.0
    assert quantize_sat(0.0, 0.1, 0) == (0, 0.0, False)


@settings(deadline=None)  # shared, loaded machine: no per-example deadline
@given(tau=taus, o=steps, n_max=st.integers(min_value=0, max_value=10_000))
def test_saturation(tau: float, o: float, n_max: int) -> None:
    """(Q1): levels are clipped to +-n_max; the clipped value stays on the grid; flag iff clipped."""
    n, q, sat = quantize_sat(tau, o, n_max)
    n_free, q_free = quantize(tau, o)
    _on_grid(n, q, o)
    assert abs(n) <= n_max
    assert sat == (abs(n_free) > n_max)
    if sat:
        assert n == int(math.copysign(n_max, tau)) and q == n * o
    else:
        assert (n, q) == (n_free, q_free)
    assert quantize(tau, o, n_max) == (n, q)


def test_saturation_examples_and_infinity() -> None:
    """(Q1): saturation at +-n_max o, also for infinite input; NaN is rejected."""
    assert quantize(500.0, 0.1, 3000) == (3000, 3000 * 0.1)
    assert quantize(-500.0, 0.1, 3000) == (-3000, -3000 * 0.1)
    assert quantize_sat(300.04, 0.1, 3000) == (3000, 3000 * 0.1, False)
    assert quantize_sat(300.06, 0.1, 3000)[2] is True
    assert quantize(math.inf, 0.1, 600) == (600, 600 * 0.1)
    assert quantize(-math.inf, 0.1, 600) == (-600, -600 * 0.1)
    with pytest.raises(ValueError, match="infinite"):
        quantize(math.inf, 0.1)
    with pytest.raises(ValueError, match="not a number"):
        quantize(math.nan, 0.1, 600)


@pytest.mark.parametrize("o", [0.0, -0.1, math.inf, math.nan])
def test_invalid_step(o: float) -> None:
    """(Q1): the step o must be finite and > 0."""
    with pytest.raises(ValueError, match="o ="):
        quantize(1.0, o)
    with pytest.raises(ValueError, match="o ="):
        level_limit(300.0, o)


def test_invalid_n_max() -> None:
    """(Q1): a negative level limit is rejected."""
    with pytest.raises(ValueError, match="n_max"):
        quantize(1.0, 0.1, -1)


def test_level_limit() -> None:
    """(Q1): n_max = floor(tau_max/o), robust to float error; None means no limit."""
    assert level_limit(300.0, 0.1) == 3000
    assert level_limit(60.0, 0.1) == 600
    assert level_limit(0.3, 0.1) == 3  # 0.3/0.1 = 2.9999999999999996 in float
    assert level_limit(0.7, 0.1) == 7  # 0.7/0.1 = 6.999999999999999 in float
    assert level_limit(0.25, 0.1) == 2
    assert level_limit(0.05, 0.1) == 0
    assert level_limit(None, 0.1) is None
    assert type(level_limit(300.0, 0.1)) is int
    for bad in (0.0, -1.0, math.inf, math.nan):
        with pytest.raises(ValueError, match="tau_max"):
            level_limit(bad, 0.1)


@settings(deadline=None)  # shared, loaded machine: no per-example deadline
@given(n=st.integers(min_value=1, max_value=10**7), o=st.sampled_from([0.1, 0.01, 0.05, 0.2, 0.3, 0.7, 1e-3, 2.5]))
def test_level_limit_of_multiples(n: int, o: float) -> None:
    """(Q1): a limit that is a multiple of o (as computed in float) gives exactly that multiple."""
    assert level_limit(n * o, o) == n
    assert level_limit(n * o + o / 3, o) == n
    assert level_limit(n * o - o / 3, o) == n - 1
