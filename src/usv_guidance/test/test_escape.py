"""Tests of the §15 escape (E1)-(E5): analytic values, orthogonality, latch hysteresis, bit-identity of the
unrotated parts with (A2)/(A4), and the law's latch state."""

from __future__ import annotations

import dataclasses
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from usv_guidance.apf import (
    ApfParams,
    obstacle_coefs,
    obstacle_constants,
    obstacle_gradient_sum,
    pair_gradient_coef,
    vessel_constants,
    vessel_gradient_sum,
)
from usv_guidance.escape import (
    escape_constants,
    escape_gate,
    latch,
    pair_gate,
    turning_direction,
    vortex_obstacle_gradient_sum,
    vortex_vessel_gradient_sum,
)
from usv_guidance.guidance import GuidanceLaw, GuidanceParams
from usv_guidance.reference import FormationOffset, ReferencePath

APF = ApfParams(R_lo=5.0, R_hi=8.0, inside="clamp", eps_b=0.05, Ro_lo=3.0, Ro_hi=10.0, R_ts=5.0, eta_s=100.0,
                rho_min=0.01, dg_floor=1.5, T_c=0.02, T_o=1.0)
VORTEX = dataclasses.replace(APF, escape="vortex")
coord = st.floats(min_value=-20.0, max_value=20.0, allow_nan=False, allow_infinity=False)
angle = st.floats(min_value=-math.pi, max_value=math.pi, allow_nan=False)


# ---------------------------------------------------------------- (E2) turning rule

def test_turning_rule_values() -> None:
    """(E2): ahead and to port -> +1 (starboard), clearly to starboard -> -1, the bias ell_b decides the band."""
    c = (1.0, 0.0)  # desired course +x; port is +y
    assert turning_direction(*c, 10.0, 0.0, 0.5) == 1  # dead ahead: starboard preferred
    assert turning_direction(*c, 10.0, 3.0, 0.5) == 1  # to port
    assert turning_direction(*c, 10.0, -0.5, 0.5) == 1  # inside the bias band
    assert turning_direction(*c, 10.0, -0.51, 0.5) == -1  # clearly to starboard: the short way round
    # a gap: left obstacle +1, right obstacle -1, both circulations point through the gap
    assert (turning_direction(*c, 10.0, 4.5, 0.5), turning_direction(*c, 10.0, -4.5, 0.5)) == (1, -1)


# ---------------------------------------------------------------- (E4) latch

def test_latch_hysteresis() -> None:
    """(E4): set at the first D < Ro_hi, held through Ro_hi .. Ro_hi + hyst, released beyond, set anew."""
    Ro_hi, hyst = 10.0, 1.0
    c, port, stbd = (1.0, 0.0), (5.0, 2.0), (5.0, -2.0)
    sig = 0
    seq = []
    for D, b in ((12.0, port), (9.9, port), (10.5, stbd), (11.0, stbd), (9.0, stbd), (11.01, stbd), (9.5, stbd)):
        sig = latch(sig, D, Ro_hi, hyst, *c, *b, 0.5)
        seq.append(sig)
    # outside: 0; enters with the obstacle to port: +1; held (even though the obstacle is now to
    # starboard) up to and at Ro_hi + hyst; released beyond; re-entry latches the new side
    assert seq == [0, 1, 1, 1, 1, 0, -1]


# ---------------------------------------------------------------- (E3) gates

def test_gate_values() -> None:
    """(E3): course, goal and stall gates by hand."""
    r = (-1.0, 0.0)  # obstacle at +x from the vessel: r_hat points from obstacle to vessel
    c = (1.0, 0.0)
    assert escape_gate(0, *r, *c, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5, 1.0) == 1.0
    assert escape_gate(0, *r, -1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5, 1.0) == 0.0  # behind
    assert escape_gate(0, *r, math.cos(1.0), math.sin(1.0), 0, 0, 0, 0, 0, 0.5, 2.0) == pytest.approx(math.cos(1.0) ** 2)
    # goal: E/d = (-3, 0) (slot beyond the obstacle, at +x), d0 = 4: 3/5
    assert escape_gate(1, *r, *c, -3.0, 0.0, 16.0, 0.0, 0.0, 0.5, 1.0) == pytest.approx(0.6)
    assert escape_gate(1, *r, *c, 3.0, 0.0, 16.0, 0.0, 0.0, 0.5, 1.0) == 0.0  # slot behind the vessel
    # stall: closing at 0.25 m/s towards the obstacle halves it; closing at >= v_s closes it; receding: 1
    assert escape_gate(2, *r, *c, -3.0, 0.0, 16.0, 0.25, 0.0, 0.5, 1.0) == pytest.approx(0.3)
    assert escape_gate(2, *r, *c, -3.0, 0.0, 16.0, 0.6, 0.0, 0.5, 1.0) == 0.0
    assert escape_gate(2, *r, *c, -3.0, 0.0, 16.0, -1.0, 0.0, 0.5, 1.0) == pytest.approx(0.6)


def test_pair_gate_values() -> None:
    """(E5): head-on (j ahead, courses opposing) gates, same course or j behind does not."""
    r = (-1.0, 0.0)  # j at +x
    assert pair_gate(*r, 1.0, 0.0, -1.0, 0.0, True) == 1.0
    assert pair_gate(*r, 1.0, 0.0, 1.0, 0.0, True) == 0.0  # formation: same course
    assert pair_gate(1.0, 0.0, 1.0, 0.0, -1.0, 0.0, True) == 0.0  # j behind
    assert pair_gate(*r, 1.0, 0.0, 1.0, 0.0, False) == 1.0  # "ahead": ungated by the courses
    s = math.sqrt(0.5)
    assert pair_gate(-s, -s, 1.0, 0.0, -s, s, True) == pytest.approx(0.5)


# ---------------------------------------------------------------- (E1) rotated obstacle gradient

@settings(max_examples=200, deadline=None)
@given(x=coord, y=coord, ex=coord, ey=coord, th=angle, vx=coord, vy=coord, sigma=st.sampled_from([-1, 1]))
def test_vortex_obstacle_term_is_A4_plus_an_orthogonal_rotation(
    x: float, y: float, ex: float, ey: float, th: float, vx: float, vy: float, sigma: int
) -> None:
    """(E1): G^o − F_i1 = F_io + kappa σ h S F_io: same radial component as (A4), tangential = kappa σ h |F_io|."""
    oc = obstacle_constants(VORTEX)
    ec = escape_constants(VORTEX, leader=True)
    ob = (x + 6.0 * math.cos(th), y + 6.0 * math.sin(th))  # D = 6 < Ro_hi
    c = (math.cos(th + 0.3), math.sin(th + 0.3))
    sig = [sigma]
    gx, gy, active = vortex_obstacle_gradient_sum(x, y, ex, ey, [ob], sig, oc, ec, *c, vx, vy)
    assert active and sig == [sigma]  # latched (E2 would give its own sign; we preset it)
    dx, dy = x - ob[0], y - ob[1]
    D = math.hypot(dx, dy)
    f_io, f_i1 = obstacle_coefs(D, ex * ex + ey * ey + 1.5**2, oc)
    h = escape_gate(0, dx / D, dy / D, *c, ex, ey, 1.5**2, vx, vy, 0.5, 1.0)
    rx, ry = gx - f_i1 * ex, gy - f_i1 * ey
    Fx, Fy = f_io * dx, f_io * dy
    F = math.hypot(Fx, Fy)
    assert (rx * Fx + ry * Fy) / F == pytest.approx(F, rel=1e-9, abs=1e-9)  # radial part unchanged
    assert (-Fy * rx + Fx * ry) / F == pytest.approx(1.0 * sigma * h * F, rel=1e-9, abs=1e-9)


@settings(max_examples=100, deadline=None)
@given(x=coord, y=coord, ex=coord, ey=coord, obs=st.lists(st.tuples(coord, coord), max_size=4))
def test_vortex_without_rotation_is_A4_bit_for_bit(x: float, y: float, ex: float, ey: float,
                                                      obs: list[tuple[float, float]]) -> None:
    """(E1) with kappa_o = 0 runs exactly the (A4) arithmetic."""
    apf = dataclasses.replace(VORTEX, esc_kappa_o=0.0)
    oc = obstacle_constants(apf)
    got = vortex_obstacle_gradient_sum(x, y, ex, ey, obs, [0] * len(obs), oc, escape_constants(apf, leader=False),
                                       1.0, 0.0, 0.0, 0.0)
    assert got == obstacle_gradient_sum(x, y, ex, ey, obs, oc)


def test_vortex_turns_to_starboard_in_front_of_a_centred_obstacle() -> None:
    """(E1)-(E2): obstacle dead ahead on the course: −z_if has a starboard (right-hand) component."""
    oc = obstacle_constants(VORTEX)
    sig = [0]
    # heading +x, obstacle 7 m ahead, slot 20 m beyond it
    gx, gy, _ = vortex_obstacle_gradient_sum(0.0, 0.0, -20.0, 0.0, [(7.0, 0.0)], sig, oc,
                                             escape_constants(VORTEX, leader=True), 1.0, 0.0, 1.0, 0.0)
    assert sig == [1]
    assert -gy < 0.0  # the target moves by −G: to −y, the starboard side of a vessel heading +x
    assert -gx < 0.0  # and away from the obstacle


# ---------------------------------------------------------------- (E5) head-on pairs

@settings(max_examples=200, deadline=None)
@given(x=coord, y=coord, th=angle, d=st.floats(min_value=5.2, max_value=7.9), cj=angle)
def test_vortex_pair_is_A2_plus_an_orthogonal_rotation(x: float, y: float, th: float, d: float, cj: float) -> None:
    """(E5): radial part equals (A2); the added part is kappa_c h^c S g."""
    vc = vessel_constants(VORTEX)
    o = (x + d * math.cos(th), y + d * math.sin(th))
    c = (1.0, 0.0)
    cjv = (math.cos(cj), math.sin(cj))
    gx, gy, act = vortex_vessel_gradient_sum(x, y, [o], [cjv], vc, 2.0, True, *c)
    ax, ay, act_a = vessel_gradient_sum(x, y, [o], vc)
    assert act == act_a
    dx, dy = x - o[0], y - o[1]
    dd = math.hypot(dx, dy)
    h = pair_gate(dx / dd, dy / dd, *c, *cjv, True)
    assert (gx, gy) == pytest.approx((ax - 2.0 * h * ay, ay + 2.0 * h * ax), rel=1e-12, abs=1e-12)
    g = math.hypot(ax, ay)
    assert (gx * ax + gy * ay) / g == pytest.approx(g, rel=1e-9)


def test_head_on_pair_turns_both_to_starboard() -> None:
    """(E5): two vessels on one line with opposing courses: each target moves to its own starboard side."""
    vc = vessel_constants(VORTEX)
    c = pair_gradient_coef(36.0, vc)
    assert c is not None and c < 0.0
    g1 = vortex_vessel_gradient_sum(0.0, 0.0, [(6.0, 0.0)], [(-1.0, 0.0)], vc, 2.0, True, 1.0, 0.0)
    g2 = vortex_vessel_gradient_sum(6.0, 0.0, [(0.0, 0.0)], [(1.0, 0.0)], vc, 2.0, True, -1.0, 0.0)
    assert -g1[1] < 0.0  # vessel 1 heading +x: starboard is −y
    assert -g2[1] > 0.0  # vessel 2 heading −x: starboard is +y


# ---------------------------------------------------------------- the law's latch state

def _law(apf: ApfParams) -> GuidanceLaw:
    return GuidanceLaw(GuidanceParams(
        vessel_id=1, dt_ctrl=0.01, a0=1.0, neighbors=(), offset=FormationOffset.constant(0.0, 0.0),
        reference=ReferencePath(x0=0.0, vx=1.5, y0=0.0, vy=0.0), K=(2.0, 2.0), delta0=1.5, eps=2.0,
        u_min=-0.5, u_max=2.5, r_max=0.6, T_f=0.2, degree_normalize=True, neighbor_hand=True, lead_comp=True,
        sway_comp="injection", eps_v=0.5, m_u=12.9, current_x=0.0, current_y=0.0, current_known=True, apf=apf,
        course_slots=(FormationOffset.constant(0.0, 0.0), FormationOffset.constant(0.0, 0.0))))


def test_law_latches_per_obstacle_and_resets() -> None:
    """(E4) as guidance state: σ per obstacle survives steps, is released beyond Ro_hi + hyst, reset() clears it."""
    law = _law(VORTEX)
    obstacles = [(8.0, 0.5), (8.0, -30.0)]  # the first ahead and a bit to port, the second far away
    kw = dict(y=0.0, psi=0.0, v=0.0, neighbors={}, others=[])
    out = law.step(k=0, x=0.0, obstacles=obstacles, **kw)
    assert out.sigma == (1, 0) == law.sigma
    out = law.step(k=1, x=-2.5, obstacles=obstacles, **kw)  # D = 10.51: in the hysteresis band, held
    assert out.sigma == (1, 0)
    out = law.step(k=2, x=-3.1, obstacles=obstacles, **kw)  # D > 11: released
    assert out.sigma == (0, 0)
    law.step(k=3, x=0.0, obstacles=obstacles, **kw)
    law.reset()
    assert law.sigma == ()
    with pytest.raises(ValueError, match="obstacle list changed"):
        law.step(k=0, x=0.0, obstacles=obstacles, **kw)
        law.step(k=1, x=0.0, obstacles=obstacles[:1], **kw)


def test_vortex_without_rotation_gives_the_commands_of_escape_none() -> None:
    """With kappa_o = kappa_c = 0 the vortex path computes exactly what escape "none" computes."""
    a = _law(APF)
    b = _law(dataclasses.replace(VORTEX, esc_kappa_o=0.0, esc_kappa_c=0.0))
    for k, x in enumerate((0.0, 1.0, 2.0, 3.0)):
        kw = dict(k=k, x=x, y=0.2, psi=0.1, v=0.05, neighbors={}, others=[(x + 6.0, 0.0)],
                  obstacles=[(x + 7.0, 0.3)])
        ga, gb = a.step(**kw), b.step(**kw, xdot=1.0, ydot=0.0, other_ids=[2])
        assert ga.sigma == () and gb.sigma == (1,)
        assert ga[:-1] == gb[:-1]


@pytest.mark.parametrize("field,value", [
    ("escape", "spiral"), ("esc_gate", "x"), ("esc_gate_follower", None), ("esc_pair_gate", "all"),
    ("esc_kappa_o", -0.1), ("esc_ell_b", -1.0), ("esc_hyst", 0.0), ("esc_v_stall", 0.0),
    ("esc_ahead_pow", 0.0), ("esc_kappa_c", math.nan), ("esc_kappa_o", True),
])
def test_escape_params_validation(field: str, value: object) -> None:
    """§15 keys: invalid values name the field."""
    with pytest.raises(ValueError, match=field):
        dataclasses.replace(VORTEX, **{field: value})
