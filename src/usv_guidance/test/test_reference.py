"""Tests of (G1): ReferencePath, FormationOffset, lead compensation."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from usv_guidance.reference import (
    COURSE_NORM_FLOOR,
    FormationOffset,
    ReferencePath,
    path_at,
    slot_at,
    slot_constants,
    slot_course,
)

finite = st.floats(min_value=-100.0, max_value=100.0, allow_nan=False, allow_infinity=False)
times = st.floats(min_value=0.0, max_value=200.0, allow_nan=False, allow_infinity=False)

PAPER_PATH = ReferencePath(x0=0.0, vx=1.0, y0=-2.61, vy=1.12)


def test_reference_path_values() -> None:
    """(G1), §1: p_d(t) = [t, 1.12 t − 2.61], p0dot = [1, 1.12]."""
    assert PAPER_PATH.at(0.0) == (0.0, -2.61, 1.0, 1.12)
    p0x, p0y, v0x, v0y = PAPER_PATH.at(10.0)
    assert p0x == 10.0
    assert p0y == pytest.approx(1.12 * 10.0 - 2.61, abs=1e-12)
    assert (v0x, v0y) == (1.0, 1.12)
    assert math.degrees(PAPER_PATH.course()) == pytest.approx(48.24, abs=5e-3)
    assert math.hypot(v0x, v0y) == pytest.approx(1.5014, abs=1e-4)


@settings(deadline=None)
@given(t=st.floats(min_value=1.0, max_value=200.0))
def test_reference_path_rate_is_fd_derivative(t: float) -> None:
    """(G1): the returned rate is the derivative of the returned position."""
    h = 1e-3
    a = PAPER_PATH.at(t + h)
    b = PAPER_PATH.at(t - h)
    v = PAPER_PATH.at(t)
    assert (a[0] - b[0]) / (2 * h) == pytest.approx(v[2], abs=1e-9)
    assert (a[1] - b[1]) / (2 * h) == pytest.approx(v[3], abs=1e-9)


def test_formation_offset_values() -> None:
    """(G1): p_2d = [−3.5 + cos((t+30)/32), 0] and its rate at hand-computed points."""
    off = FormationOffset(bx=-3.5, by=0.0, ax=1.0, ay=0.0, div=32.0, phase=30.0)
    pdx, pdy, vdx, vdy = off.at(2.0)  # (2 + 30)/32 = 1
    assert pdx == pytest.approx(-3.5 + math.cos(1.0), abs=1e-15)
    assert pdy == 0.0
    assert vdx == pytest.approx(-math.sin(1.0) / 32.0, abs=1e-15)
    assert vdy == 0.0
    off_y = FormationOffset(bx=0.0, by=-7.0, ax=0.0, ay=1.0, div=16.0, phase=30.0)
    pdx, pdy, vdx, vdy = off_y.at(-30.0 + 16.0 * math.pi / 2.0)  # argument pi/2
    assert pdx == 0.0
    assert pdy == pytest.approx(-7.0, abs=1e-12)
    assert vdy == pytest.approx(-1.0 / 16.0, abs=1e-15)
    c = FormationOffset.constant(3.0, -4.0)
    assert c.at(17.3) == (3.0, -4.0, 0.0, 0.0)


@settings(max_examples=200, deadline=None)
@given(
    bx=finite, by=finite,
    ax=st.floats(min_value=-5.0, max_value=5.0), ay=st.floats(min_value=-5.0, max_value=5.0),
    div=st.floats(min_value=0.5, max_value=50.0), phase=st.floats(min_value=-50.0, max_value=50.0),
    t=times,
)
def test_formation_offset_rate_is_fd_derivative(
    bx: float, by: float, ax: float, ay: float, div: float, phase: float, t: float
) -> None:
    """(G1): pdot_id equals the central finite difference of p_id."""
    off = FormationOffset(bx=bx, by=by, ax=ax, ay=ay, div=div, phase=phase)
    h = 1e-4 * div
    a = off.at(t + h)
    b = off.at(t - h)
    _, _, vdx, vdy = off.at(t)
    # truncation |a| h²/(6 div³) ~ 1e-8 |a|/div, round-off ~ 1e-16 |b|/h
    tol = 1e-7 * (abs(ax) + abs(ay) + 1.0) / div + 1e-10 * (abs(bx) + abs(by) + 10.0) / h
    assert (a[0] - b[0]) / (2 * h) == pytest.approx(vdx, abs=tol)
    assert (a[1] - b[1]) / (2 * h) == pytest.approx(vdy, abs=tol)


def lead(off: FormationOffset, t: float, v0x: float, v0y: float, ell: float) -> tuple[float, float, float, float]:
    """(G1) with lead compensation, as the guidance law runs it."""
    return slot_at(t, slot_constants(off, lead=True, v0x=v0x, v0y=v0y, ell=ell))


@settings(deadline=None)
@given(bx=finite, by=finite, ax=finite, ay=finite, div=st.floats(min_value=0.5, max_value=50.0),
       phase=finite, t=times, v0x=finite, v0y=finite, ell=st.floats(min_value=0.0, max_value=10.0))
def test_lead_compensation_shifts_along_desired_course(
    bx: float, by: float, ax: float, ay: float, div: float, phase: float, t: float, v0x: float, v0y: float, ell: float
) -> None:
    """(G1), C4: p~_id − p_id = ell (p0dot + pdot_id)/||p0dot + pdot_id||, the rate unchanged."""
    off = FormationOffset(bx=bx, by=by, ax=ax, ay=ay, div=div, phase=phase)
    pdx, pdy, vdx, vdy = off.at(t)
    tx, ty, wx, wy = lead(off, t, v0x, v0y, ell)
    assert (wx, wy) == (vdx, vdy)
    cx, cy = v0x + vdx, v0y + vdy
    n = math.hypot(cx, cy)
    if n >= COURSE_NORM_FLOOR:
        assert math.hypot(tx - pdx, ty - pdy) == pytest.approx(ell, rel=1e-9, abs=1e-9)
        # parallel and same direction, along the course unit vector of slot_course
        ux, uy = slot_course(vdx, vdy, v0x, v0y)
        assert (tx - pdx, ty - pdy) == pytest.approx((ell * ux, ell * uy), rel=1e-9, abs=1e-9)
    assert math.isfinite(tx) and math.isfinite(ty)


def test_lead_compensation_hand_value_and_zero_velocity() -> None:
    """(G1), §8.1: hand value; the 1e-6 floor avoids a division by zero when the slot is at rest."""
    still = FormationOffset.constant(1.0, 2.0)
    assert lead(still, 7.0, 3.0, 4.0, 1.5) == pytest.approx((1.0 + 1.5 * 0.6, 2.0 + 1.5 * 0.8, 0.0, 0.0), abs=1e-15)
    # slot velocity cancels the path velocity: pdot_id = -a sin(arg)/div = (-3, -4) at arg = pi/2
    moving = FormationOffset(bx=1.0, by=2.0, ax=3.0, ay=4.0, div=1.0, phase=math.pi / 2)
    tx, ty, _, _ = lead(moving, 0.0, 3.0, 4.0, 1.5)
    px, py, _, _ = moving.at(0.0)
    assert (tx, ty) == pytest.approx((px, py), abs=1e-12)
    # tiny but nonzero velocity below the floor: shift = ell * |c| / 1e-6 < ell
    assert lead(FormationOffset.constant(0.0, 0.0), 0.0, 5e-7, 0.0, 2.0)[:2] == pytest.approx((1.0, 0.0), abs=1e-12)
    assert lead(still, 3.0, 3.0, 4.0, 0.0) == (1.0, 2.0, 0.0, 0.0)
    assert slot_course(0.0, 0.0, 3.0, 4.0) == pytest.approx((0.6, 0.8), abs=1e-15)
    assert path_at(2.0, PAPER_PATH.coeffs) == PAPER_PATH.at(2.0) == (2.0, 2.24 - 2.61, 1.0, 1.12)


@pytest.mark.parametrize("div", [0.0, -1.0, math.nan, math.inf])
def test_formation_offset_rejects_bad_div(div: float) -> None:
    """(G1): div must be finite and > 0."""
    with pytest.raises(ValueError, match="div"):
        FormationOffset(bx=0.0, by=0.0, ax=1.0, ay=0.0, div=div, phase=0.0)


@pytest.mark.parametrize("field", ["x0", "vx", "y0", "vy"])
def test_reference_path_rejects_non_finite(field: str) -> None:
    """(G1): every coefficient must be finite."""
    kw = {"x0": 0.0, "vx": 1.0, "y0": 0.0, "vy": 1.0, field: math.nan}
    with pytest.raises(ValueError, match=field):
        ReferencePath(**kw)
