"""Tests of the potential fields (A1)-(A5): gradients vs finite differences, bounds, clamps, values."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from usv_guidance.apf import (
    ApfParams,
    obstacle_gradient,
    obstacle_potential,
    repulsive_gains,
    repulsive_term,
    vessel_gradient,
    vessel_potential,
)

PAPER = ApfParams(R_lo=5.0, R_hi=8.0, inside="zero", eps_b=0.05, Ro_lo=2.0, Ro_hi=4.5, R_ts=5.0,
                  eta_s=100000.0, rho_min=0.01, dg_floor=0.0, T_c=1.0, T_o=1.0)
DEFAULT = ApfParams(R_lo=5.0, R_hi=8.0, inside="clamp", eps_b=0.05, Ro_lo=3.0, Ro_hi=10.0, R_ts=5.0,
                    eta_s=100.0, rho_min=0.01, dg_floor=1.5, T_c=0.02, T_o=1.0)

coord = st.floats(min_value=-100.0, max_value=100.0, allow_nan=False, allow_infinity=False)
angle = st.floats(min_value=-math.pi, max_value=math.pi)
unit = st.floats(min_value=0.0, max_value=1.0)
small = st.floats(min_value=-5.0, max_value=5.0)


@st.composite
def apf_params(draw: st.DrawFn) -> ApfParams:
    """Random valid ApfParams (both inside modes)."""
    R_lo = draw(st.floats(min_value=0.5, max_value=10.0))
    inside = draw(st.sampled_from(["zero", "clamp"]))
    eps_b = draw(st.floats(min_value=0.0 if inside == "zero" else 1e-3, max_value=0.2))
    R_hi = R_lo + eps_b + draw(st.floats(min_value=0.5, max_value=10.0))
    Ro_lo = draw(st.floats(min_value=0.0, max_value=5.0))
    rho_min = draw(st.floats(min_value=1e-3, max_value=0.1))
    Ro_hi = Ro_lo + rho_min + draw(st.floats(min_value=0.5, max_value=10.0))
    return ApfParams(
        R_lo=R_lo, R_hi=R_hi, inside=inside, eps_b=eps_b,
        Ro_lo=Ro_lo, Ro_hi=Ro_hi, R_ts=draw(st.floats(min_value=0.1, max_value=10.0)),
        eta_s=draw(st.floats(min_value=0.1, max_value=1e5)), rho_min=rho_min,
        dg_floor=draw(st.floats(min_value=0.0, max_value=3.0)), T_c=1.0, T_o=1.0,
    )


def _coef(d: float, apf: ApfParams) -> float:
    """(A2) scalar 4 (R_hi² − R_lo²)(d² − R_hi²)/(d² − R_lo²)³, written independently."""
    return 4.0 * (apf.R_hi**2 - apf.R_lo**2) * (d**2 - apf.R_hi**2) / (d**2 - apf.R_lo**2) ** 3


# ---------------------------------------------------------------- (A1)/(A2) inter-vessel


@settings(max_examples=300, deadline=None)
@given(apf=apf_params(), xj=coord, yj=coord, th=angle, s=unit)
def test_vessel_gradient_is_fd_gradient_of_potential(
    apf: ApfParams, xj: float, yj: float, th: float, s: float
) -> None:
    """(A2) = ∂(A1)/∂p_i by central differences where it is the gradient, R_lo + eps_b < d < R_hi."""
    a = apf.R_lo + apf.eps_b
    d = a + 1e-3 + s * (apf.R_hi - a - 2e-3)
    h = 1e-5 * (d - apf.R_lo)
    assume(d - h > a and d + 2 * h < apf.R_hi)
    xi, yi = xj + d * math.cos(th), yj + d * math.sin(th)
    gx, gy = vessel_gradient(xi, yi, xj, yj, apf)
    fx = (vessel_potential(xi + h, yi, xj, yj, apf) - vessel_potential(xi - h, yi, xj, yj, apf)) / (2 * h)
    fy = (vessel_potential(xi, yi + h, xj, yj, apf) - vessel_potential(xi, yi - h, xj, yj, apf)) / (2 * h)
    scale = math.hypot(gx, gy)
    tol = 1e-5 * scale + 1e-7
    assert fx == pytest.approx(gx, abs=tol)
    assert fy == pytest.approx(gy, abs=tol)


@settings(max_examples=200, deadline=None)
@given(apf=apf_params(), xj=coord, yj=coord, th=angle, s=unit)
def test_vessel_gradient_points_from_i_towards_j(
    apf: ApfParams, xj: float, yj: float, th: float, s: float
) -> None:
    """(A2): for R_lo < d < R_hi (band included) the gradient is parallel to p_j − p_i, same sense."""
    d = apf.R_lo + 1e-6 + s * (apf.R_hi - apf.R_lo - 2e-6)
    xi, yi = xj + d * math.cos(th), yj + d * math.sin(th)
    gx, gy = vessel_gradient(xi, yi, xj, yj, apf)
    tx, ty = xj - xi, yj - yi
    g = math.hypot(gx, gy)
    assume(g > 0.0)
    assert gx * tx + gy * ty > 0.0
    assert abs(gx * ty - gy * tx) <= 1e-9 * g * math.hypot(tx, ty)


def test_vessel_hand_computed_value() -> None:
    """(A1)/(A2) at d = 6 (R_lo = 5, R_hi = 8): phi = (28/11)², grad = −4·39·28/11³ · (6, 0)."""
    assert vessel_potential(6.0, 0.0, 0.0, 0.0, PAPER) == pytest.approx(784.0 / 121.0, rel=1e-14)
    gx, gy = vessel_gradient(6.0, 0.0, 0.0, 0.0, PAPER)
    assert gx == pytest.approx(-4.0 * 39.0 * 28.0 / 1331.0 * 6.0, rel=1e-14)
    assert gy == 0.0
    # translation invariance and antisymmetry
    gx2, gy2 = vessel_gradient(10.0, 7.0, 4.0, 7.0, PAPER)
    assert (gx2, gy2) == pytest.approx((gx, gy), rel=1e-14)
    gx3, _ = vessel_gradient(0.0, 0.0, 6.0, 0.0, PAPER)
    assert gx3 == pytest.approx(-gx, rel=1e-14)


@settings(deadline=None)
@given(apf=apf_params(), xj=coord, yj=coord, th=angle, extra=st.floats(min_value=0.0, max_value=50.0))
def test_vessel_terms_zero_at_and_beyond_R_hi(apf: ApfParams, xj: float, yj: float, th: float, extra: float) -> None:
    """(A1)/(A2): potential and gradient are exactly 0 for d >= R_hi."""
    d = apf.R_hi * (1.0 + 1e-12) + extra
    xi, yi = xj + d * math.cos(th), yj + d * math.sin(th)
    assume(math.hypot(xi - xj, yi - yj) >= apf.R_hi)
    assert vessel_potential(xi, yi, xj, yj, apf) == 0.0
    assert vessel_gradient(xi, yi, xj, yj, apf) == (0.0, 0.0)


def test_vessel_terms_zero_exactly_at_R_hi() -> None:
    """(A1)/(A2): d = R_hi exactly (representable) gives exact zeros."""
    for apf in (PAPER, DEFAULT):
        assert vessel_potential(8.0, 0.0, 0.0, 0.0, apf) == 0.0
        assert vessel_gradient(8.0, 0.0, 0.0, 0.0, apf) == (0.0, 0.0)
        assert vessel_gradient(0.0, -8.0, 0.0, 0.0, apf) == (0.0, 0.0)
    # just inside: non-zero and tiny (C¹ at R_hi)
    gx, _ = vessel_gradient(8.0 - 1e-6, 0.0, 0.0, 0.0, PAPER)
    assert gx < 0.0 and abs(gx) < 1e-4


@settings(max_examples=200, deadline=None)
@given(apf=apf_params(), xj=coord, yj=coord, th=angle, s=st.floats(min_value=1e-6, max_value=1.0))
def test_vessel_finite_barrier_band(apf: ApfParams, xj: float, yj: float, th: float, s: float) -> None:
    """(A2): for R_lo < d < R_lo + eps_b the gradient is the formula at d_e, direction (p_i − p_j)/d."""
    assume(apf.eps_b > 1e-4)
    d = apf.R_lo + s * apf.eps_b * (1.0 - 1e-6)
    xi, yi = xj + d * math.cos(th), yj + d * math.sin(th)
    dd = math.hypot(xi - xj, yi - yj)
    assume(apf.R_lo < dd < apf.R_lo + apf.eps_b)
    d_e = apf.R_lo + apf.eps_b
    mag = _coef(d_e, apf) * d_e
    gx, gy = vessel_gradient(xi, yi, xj, yj, apf)
    assert gx == pytest.approx(mag * (xi - xj) / dd, rel=1e-9, abs=1e-12)
    assert gy == pytest.approx(mag * (yi - yj) / dd, rel=1e-9, abs=1e-12)


def test_vessel_band_is_continuous_at_d_e() -> None:
    """(A2): the band value joins the formula at d = R_lo + eps_b."""
    d_e = PAPER.R_lo + PAPER.eps_b
    below = vessel_gradient(d_e - 1e-9, 0.0, 0.0, 0.0, PAPER)[0]
    above = vessel_gradient(d_e + 1e-9, 0.0, 0.0, 0.0, PAPER)[0]
    assert below == pytest.approx(above, rel=1e-6)
    assert below == pytest.approx(_coef(d_e, PAPER) * d_e, rel=1e-12)
    # and it is finite although the formula itself blows up at R_lo
    assert math.isfinite(vessel_gradient(5.0 + 1e-12, 0.0, 0.0, 0.0, PAPER)[0])


@settings(max_examples=100, deadline=None)
@given(apf=apf_params(), xj=coord, yj=coord, th=angle, s=st.floats(min_value=1e-3, max_value=0.999))
def test_vessel_inside_modes(apf: ApfParams, xj: float, yj: float, th: float, s: float) -> None:
    """(A2), R8: d <= R_lo gives 0 ("zero") or the value at d_e along (p_i − p_j)/d ("clamp"); (A1) is 0."""
    d = s * apf.R_lo
    xi, yi = xj + d * math.cos(th), yj + d * math.sin(th)
    dd = math.hypot(xi - xj, yi - yj)
    assume(0.0 < dd <= apf.R_lo)
    assume(apf.eps_b >= 1e-3)
    zero = dataclasses.replace(apf, inside="zero")
    clamp = dataclasses.replace(apf, inside="clamp")
    assert vessel_gradient(xi, yi, xj, yj, zero) == (0.0, 0.0)
    assert vessel_potential(xi, yi, xj, yj, zero) == 0.0
    assert vessel_potential(xi, yi, xj, yj, clamp) == 0.0  # (A1) itself is literal
    d_e = apf.R_lo + apf.eps_b
    mag = _coef(d_e, apf) * d_e
    gx, gy = vessel_gradient(xi, yi, xj, yj, clamp)
    assert gx == pytest.approx(mag * (xi - xj) / dd, rel=1e-9, abs=1e-12)
    assert gy == pytest.approx(mag * (yi - yj) / dd, rel=1e-9, abs=1e-12)


def test_vessel_inside_exactly_R_lo_and_coincident() -> None:
    """(A2): d = R_lo exactly is "inside"; coincident vessels (no direction) give 0 in both modes."""
    assert vessel_gradient(5.0, 0.0, 0.0, 0.0, PAPER) == (0.0, 0.0)
    gx, gy = vessel_gradient(5.0, 0.0, 0.0, 0.0, DEFAULT)
    assert gx == pytest.approx(_coef(5.05, DEFAULT) * 5.05, rel=1e-12) and gy == 0.0
    assert vessel_gradient(1.0, 2.0, 1.0, 2.0, DEFAULT) == (0.0, 0.0)
    assert vessel_gradient(1.0, 2.0, 1.0, 2.0, PAPER) == (0.0, 0.0)


# ---------------------------------------------------------------- (A3)/(A4) obstacle


def _b(D: float, apf: ApfParams) -> float:
    """(A3) bracket 1/rho − 1/rho_0 with rho clamped, written independently."""
    rho = max(D - apf.Ro_lo, apf.rho_min)
    return 1.0 / rho - 1.0 / (apf.Ro_hi - apf.Ro_lo)


@settings(max_examples=300, deadline=None)
@given(apf=apf_params(), xb=coord, yb=coord, th=angle, s=unit, ex=small, ey=small)
def test_obstacle_gradient_position_term_is_fd_with_E_fixed(
    apf: ApfParams, xb: float, yb: float, th: float, s: float, ex: float, ey: float
) -> None:
    """(A4) F_io term = ∂(A3)/∂p_i with E/d_i held fixed, for Ro_lo + rho_min < D < Ro_hi."""
    a = apf.Ro_lo + apf.rho_min
    D = a + 1e-3 + s * (apf.Ro_hi - a - 2e-3)
    h = 1e-5 * (D - apf.Ro_lo)
    assume(D - h > a and D + 2 * h < apf.Ro_hi)
    xi, yi = xb + D * math.cos(th), yb + D * math.sin(th)
    gx, gy = obstacle_gradient(xi, yi, xb, yb, ex, ey, apf)
    k1 = apf.eta_s * apf.R_ts * _b(math.hypot(xi - xb, yi - yb), apf) ** 2
    px, py = gx - k1 * ex, gy - k1 * ey  # the position (F_io) term alone

    def phi(x: float, y: float) -> float:
        """(A3) as a function of p_i only, E/d_i fixed."""
        return obstacle_potential(x, y, xb, yb, ex, ey, apf)

    fx = (phi(xi + h, yi) - phi(xi - h, yi)) / (2 * h)
    fy = (phi(xi, yi + h) - phi(xi, yi - h)) / (2 * h)
    tol = 1e-5 * math.hypot(px, py) + 1e-6 * (phi(xi, yi) / (D - apf.Ro_lo)) + 1e-9
    assert fx == pytest.approx(px, abs=tol)
    assert fy == pytest.approx(py, abs=tol)


@settings(max_examples=200, deadline=None)
@given(apf=apf_params(), xb=coord, yb=coord, th=angle, s=unit, ex=small, ey=small)
def test_obstacle_gradient_slot_term_is_fd_in_E(
    apf: ApfParams, xb: float, yb: float, th: float, s: float, ex: float, ey: float
) -> None:
    """(A4) F_i1 term: ∂(A3)/∂(E/d) = eta_s R_ts (1/rho − 1/rho_0)² (E/d) by central differences."""
    a = apf.Ro_lo
    D = a + s * (apf.Ro_hi - a) * (1.0 - 1e-9)
    xi, yi = xb + D * math.cos(th), yb + D * math.sin(th)
    assume(1e-9 <= math.hypot(xi - xb, yi - yb) < apf.Ro_hi)
    h = 1e-4
    fx = (obstacle_potential(xi, yi, xb, yb, ex + h, ey, apf)
          - obstacle_potential(xi, yi, xb, yb, ex - h, ey, apf)) / (2 * h)
    fy = (obstacle_potential(xi, yi, xb, yb, ex, ey + h, apf)
          - obstacle_potential(xi, yi, xb, yb, ex, ey - h, apf)) / (2 * h)
    k1 = apf.eta_s * apf.R_ts * _b(math.hypot(xi - xb, yi - yb), apf) ** 2
    tol = 1e-7 * k1 * (abs(ex) + abs(ey) + apf.dg_floor**2 + 1.0) + 1e-9
    assert fx == pytest.approx(k1 * ex, abs=tol)
    assert fy == pytest.approx(k1 * ey, abs=tol)


@settings(max_examples=200, deadline=None)
@given(apf=apf_params(), xb=coord, yb=coord, th=angle, s=unit, cx=small, cy=small)
def test_obstacle_gradient_is_total_derivative_when_E_moves_with_p(
    apf: ApfParams, xb: float, yb: float, th: float, s: float, cx: float, cy: float
) -> None:
    """(A4) whole: with E/d_i = p_i − c (neighbours fixed), (A4) is the total derivative of (A3)."""
    a = apf.Ro_lo + apf.rho_min
    D = a + 1e-3 + s * (apf.Ro_hi - a - 2e-3)
    h = 1e-5 * (D - apf.Ro_lo)
    assume(D - h > a and D + 2 * h < apf.Ro_hi)
    xi, yi = xb + D * math.cos(th), yb + D * math.sin(th)
    ox, oy = xi - cx, yi - cy  # slot c = p_i − E/d

    def phi(x: float, y: float) -> float:
        """(A3) with E/d_i = p_i − c moving with p_i."""
        return obstacle_potential(x, y, xb, yb, x - ox, y - oy, apf)

    gx, gy = obstacle_gradient(xi, yi, xb, yb, cx, cy, apf)
    fx = (phi(xi + h, yi) - phi(xi - h, yi)) / (2 * h)
    fy = (phi(xi, yi + h) - phi(xi, yi - h)) / (2 * h)
    rho = D - apf.Ro_lo
    # O(h²) truncation of the mixed term b(D) b'(D) |E|², relevant when E ≈ 0 and d_0 = 0
    mixed = 10.0 * apf.eta_s * apf.R_ts * abs(_b(D, apf)) / rho**2 * h
    tol = 1e-5 * math.hypot(gx, gy) + 1e-6 * (phi(xi, yi) / rho) + mixed + 1e-9
    assert fx == pytest.approx(gx, abs=tol)
    assert fy == pytest.approx(gy, abs=tol)


def test_obstacle_hand_computed_values() -> None:
    """(A3)/(A4): Ro_lo = 2, Ro_hi = 4.5, D = 3 -> rho = 1, b = 0.6; eta_s R_ts = 500."""
    apf = dataclasses.replace(PAPER, eta_s=100.0, dg_floor=1.5)
    # E/d = (0, 2): d_g² = 4 + 2.25 = 6.25
    assert obstacle_potential(3.0, 0.0, 0.0, 0.0, 0.0, 2.0, apf) == pytest.approx(0.5 * 500 * 0.36 * 6.25, rel=1e-14)
    gx, gy = obstacle_gradient(3.0, 0.0, 0.0, 0.0, 0.0, 2.0, apf)
    assert gx == pytest.approx(-500 * 0.6 * 6.25, rel=1e-14)  # F_io, into the obstacle
    assert gy == pytest.approx(500 * 0.36 * 2.0, rel=1e-14)  # F_i1, away from the slot
    # E/d = (1, 0), no floor: phi = 90, grad_x = −300 + 180
    assert obstacle_potential(3.0, 0.0, 0.0, 0.0, 1.0, 0.0, PAPER) == pytest.approx(0.5 * 5e5 * 0.36, rel=1e-14)
    apf0 = dataclasses.replace(PAPER, eta_s=100.0)
    assert obstacle_potential(3.0, 0.0, 0.0, 0.0, 1.0, 0.0, apf0) == pytest.approx(90.0, rel=1e-14)
    assert obstacle_gradient(3.0, 0.0, 0.0, 0.0, 1.0, 0.0, apf0) == pytest.approx((-120.0, 0.0), rel=1e-14)


@settings(deadline=None)
@given(xb=coord, yb=coord, th=angle, s=st.floats(min_value=0.0, max_value=0.999))
def test_obstacle_position_term_points_into_the_obstacle(xb: float, yb: float, th: float, s: float) -> None:
    """(A4): with E = 0 (vessel in its slot) the gradient is −c (p_i − p_b), c > 0 (guidance moves along −G)."""
    D = DEFAULT.Ro_lo + 0.05 + s * (DEFAULT.Ro_hi - DEFAULT.Ro_lo - 0.05)
    xi, yi = xb + D * math.cos(th), yb + D * math.sin(th)
    gx, gy = obstacle_gradient(xi, yi, xb, yb, 0.0, 0.0, DEFAULT)
    g = math.hypot(gx, gy)
    assume(g > 1e-300)
    assert gx * (xi - xb) + gy * (yi - yb) < 0.0
    assert abs(gx * (yi - yb) - gy * (xi - xb)) <= 1e-9 * g * D


@settings(deadline=None)
@given(apf=apf_params(), xb=coord, yb=coord, th=angle, ex=small, ey=small,
       extra=st.floats(min_value=0.0, max_value=50.0))
def test_obstacle_terms_zero_at_and_beyond_Ro_hi(
    apf: ApfParams, xb: float, yb: float, th: float, ex: float, ey: float, extra: float
) -> None:
    """(A3)/(A4): exactly 0 for D >= Ro_hi."""
    D = apf.Ro_hi * (1.0 + 1e-12) + extra
    xi, yi = xb + D * math.cos(th), yb + D * math.sin(th)
    assume(math.hypot(xi - xb, yi - yb) >= apf.Ro_hi)
    assert obstacle_potential(xi, yi, xb, yb, ex, ey, apf) == 0.0
    assert obstacle_gradient(xi, yi, xb, yb, ex, ey, apf) == (0.0, 0.0)


def test_obstacle_zero_exactly_at_Ro_hi_and_C1() -> None:
    """(A3): phi^o is C¹ at Ro_hi: phi ~ ½ eta_s R_ts d_g² δ²/rho_0⁴ and |grad| -> 0 as D -> Ro_hi⁻."""
    apf = DEFAULT
    ex, ey = 0.3, -0.4
    assert obstacle_potential(10.0, 0.0, 0.0, 0.0, ex, ey, apf) == 0.0
    assert obstacle_gradient(10.0, 0.0, 0.0, 0.0, ex, ey, apf) == (0.0, 0.0)
    dg2 = ex * ex + ey * ey + apf.dg_floor**2
    rho0 = apf.Ro_hi - apf.Ro_lo
    limit = 0.5 * apf.eta_s * apf.R_ts * dg2 / rho0**4
    for delta in (1e-2, 1e-3, 1e-4):
        phi = obstacle_potential(10.0 - delta, 0.0, 0.0, 0.0, ex, ey, apf)
        assert phi / delta**2 == pytest.approx(limit, rel=3 * delta / rho0)
        gx, gy = obstacle_gradient(10.0 - delta, 0.0, 0.0, 0.0, ex, ey, apf)
        # position term ~ eta R_ts d_g² δ/rho0⁴: O(δ)
        assert math.hypot(gx, gy) <= 2.0 * apf.eta_s * apf.R_ts * (dg2 + 1.0) * delta / rho0**4
    # one-sided difference quotient at Ro_hi from inside tends to 0 (the outside derivative)
    h = 1e-6
    q = (obstacle_potential(10.0, 0.0, 0.0, 0.0, ex, ey, apf)
         - obstacle_potential(10.0 - h, 0.0, 0.0, 0.0, ex, ey, apf)) / h
    assert abs(q) < 1e-5


@settings(max_examples=100, deadline=None)
@given(apf=apf_params(), xb=coord, yb=coord, th=angle, s=st.floats(min_value=0.0, max_value=1.0),
       ex=small, ey=small)
def test_obstacle_rho_min_clamp(
    apf: ApfParams, xb: float, yb: float, th: float, s: float, ex: float, ey: float
) -> None:
    """(A3)/(A4), §8.1: D − Ro_lo < rho_min uses rho = rho_min in both terms; the F_io direction is kept."""
    D = 1e-6 + s * (apf.Ro_lo + apf.rho_min - 1e-6) * (1.0 - 1e-9)
    xi, yi = xb + D * math.cos(th), yb + D * math.sin(th)
    DD = math.hypot(xi - xb, yi - yb)
    assume(1e-9 <= DD and DD - apf.Ro_lo < apf.rho_min)
    r = apf.rho_min
    b = 1.0 / r - 1.0 / (apf.Ro_hi - apf.Ro_lo)
    dg2 = ex * ex + ey * ey + apf.dg_floor**2
    k = apf.eta_s * apf.R_ts
    assert obstacle_potential(xi, yi, xb, yb, ex, ey, apf) == pytest.approx(0.5 * k * b * b * dg2, rel=1e-12)
    gx, gy = obstacle_gradient(xi, yi, xb, yb, ex, ey, apf)
    assert gx == pytest.approx(-k * b * dg2 / r**2 * (xi - xb) / DD + k * b * b * ex, rel=1e-9, abs=1e-9)
    assert gy == pytest.approx(-k * b * dg2 / r**2 * (yi - yb) / DD + k * b * b * ey, rel=1e-9, abs=1e-9)


def test_obstacle_coincident_is_skipped() -> None:
    """§8.1: D < 1e-9 -> the obstacle term is skipped (no direction)."""
    assert obstacle_gradient(1.0, 1.0, 1.0, 1.0, 0.5, 0.5, DEFAULT) == (0.0, 0.0)
    assert obstacle_gradient(1.0, 1.0, 1.0 + 5e-10, 1.0, 0.5, 0.5, DEFAULT) == (0.0, 0.0)
    assert obstacle_gradient(1.0, 1.0, 1.0 + 2e-9, 1.0, 0.5, 0.5, DEFAULT) != (0.0, 0.0)


def test_repulsive_term() -> None:
    """(A5): z_if = n_i [G^c/(m_u T_c) + G^o/(m_u T_o)]."""
    kc, ko = repulsive_gains(m_u=2.0, n_i=3.0, apf=DEFAULT)
    zx, zy = repulsive_term(1.0, 2.0, 3.0, 4.0, kc, ko)
    assert zx == pytest.approx(3.0 * (1.0 / (2.0 * 0.02) + 3.0 / 2.0))
    assert zy == pytest.approx(3.0 * (2.0 / (2.0 * 0.02) + 4.0 / 2.0))


# ---------------------------------------------------------------- validation


_GOOD = dataclasses.asdict(DEFAULT)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("inside", "soft"),
        ("R_lo", -1.0),
        ("R_hi", 5.0),
        ("R_hi", 5.04),
        ("eps_b", -0.1),
        ("eps_b", 0.0),  # with inside = "clamp"
        ("Ro_lo", -1.0),
        ("Ro_hi", 3.0),
        ("rho_min", 0.0),
        ("eta_s", -1.0),
        ("R_ts", -1.0),
        ("dg_floor", -0.5),
        ("T_c", 0.0),
        ("T_o", -1.0),
        ("eta_s", math.nan),
        ("R_hi", math.inf),
        ("R_lo", True),
    ],
)
def test_apf_params_validation(field: str, value: object) -> None:
    """(A1)-(A5): out-of-range values raise ValueError naming the field."""
    kw = dict(_GOOD)
    kw[field] = value
    with pytest.raises(ValueError, match=field):
        ApfParams(**kw)
