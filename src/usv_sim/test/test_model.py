"""Vessel model (P1)-(P3) and RK4 integrator."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from usv_sim.model import (Current, Disturbance, FleetPlant, HullParams, derivative, ground_velocity,
                           hull_constants, rk4_step, true_accelerations, wave_phases)

CS2 = dict(X_uuu=5.87, X_uu=1.33, X_u=0.72, m_23=1.0948, N_rr=0.75, N_r=1.9, N_vr=0.08,
           Y_v=0.8897, Y_vv=36.47, Y_rv=0.805)


def hull(m_u: float = 25.8, m_v: float = 33.8, m_r: float = 2.76, **kw: float) -> HullParams:
    return HullParams(m_u=m_u, m_v=m_v, m_r=m_r, **{**CS2, **kw})


def linear_hull(c: float, m: float) -> HullParams:
    zero = {k: 0.0 for k in CS2}
    return HullParams(m_u=m, m_v=m, m_r=m, **{**zero, "X_u": c})


NO_DIST = Disturbance(A_u=0.0, A_v=0.0, A_r=0.0)


def wave(Q_u: float, Q_r: float, t: float, dist: Disturbance) -> tuple[float, float, float]:
    """(P2)/(P3): held input plus wave force at time t, per channel."""
    return (Q_u + dist.A_u * math.sin(t), dist.A_v * math.cos(t), Q_r + dist.A_r * (math.sin(t) + math.cos(t)))


def f(t, s, Q_u, Q_r, hl, dist, cur):
    """(P1)-(P3) at (t, s) through the running `derivative`."""
    return np.array(derivative(math.cos(s[2]), math.sin(s[2]), s[3], s[4], s[5], *wave(Q_u, Q_r, t, dist),
                               hull_constants(hl, cur)))


def step(s, Q_u, Q_r, t, h, hl, dist, cur):
    """One plant RK4 step over [t, t + h] as FleetPlant runs it."""
    return rk4_step(tuple(s), Q_u, Q_r, h, hull_constants(hl, cur), dist, wave_phases(t, h))


def reference_rk4(s, Q_u, Q_r, t, h, hl, dist, cur):
    """Textbook RK4 written with numpy on top of `derivative` (independent of rk4_step's stages)."""
    s = np.array(s)
    k1 = f(t, s, Q_u, Q_r, hl, dist, cur)
    k2 = f(t + h / 2, s + h / 2 * k1, Q_u, Q_r, hl, dist, cur)
    k3 = f(t + h / 2, s + h / 2 * k2, Q_u, Q_r, hl, dist, cur)
    k4 = f(t + h, s + h * k3, Q_u, Q_r, hl, dist, cur)
    return s + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def test_hydrodynamics_values_as_printed():
    """(P3) as printed (§1), through derivative with no input and no waves: m u' = f_u etc."""
    u, v, r = 1.2, -0.3, 0.4
    h = hull()
    a_u, a_v, a_r = true_accelerations(u, v, r, h)
    assert a_u * h.m_u == pytest.approx(-5.87 * u**3 - 1.33 * abs(u) * u - 0.72 * u + 33.8 * v * r + 1.0948 * r**2)
    assert a_v * h.m_v == pytest.approx(-25.8 * u * r - (0.8897 + 36.47 * abs(v) + 0.805 * abs(r)) * v)
    assert a_r * h.m_r == pytest.approx(-0.75 * abs(r) * r - 1.90 * r + 0.08 * abs(v) * r
                                        + (25.8 - 33.8) * u * v - 1.0948 * u * r)
    # vectorisable: numpy arrays give the same numbers element by element, bit for bit
    arr = true_accelerations(np.array([u, 0.5]), np.array([v, 0.1]), np.array([r, -0.2]), h)
    assert [float(x[0]) for x in arr] == list(true_accelerations(u, v, r, h))
    assert [float(x[1]) for x in arr] == list(true_accelerations(0.5, 0.1, -0.2, h))


def test_kinematics_with_current():
    """(P1): R(psi)[u, v] + V_c and psi' = r; the measured ground velocity is the same function."""
    cur = Current.from_polar(u_c=0.1, phi_c=math.radians(30))
    s = (0.0, 0.0, math.pi / 2, 1.0, 0.5, 0.2)
    d = f(0.0, s, 0.0, 0.0, hull(), NO_DIST, cur)
    assert d[0] == pytest.approx(-0.5 + 0.1 * math.cos(math.radians(30)))
    assert d[1] == pytest.approx(1.0 + 0.1 * math.sin(math.radians(30)))
    assert d[2] == 0.2
    assert ground_velocity(s, hull_constants(hull(), cur)) == (d[0], d[1])


def test_disturbance_enters_each_channel():
    """(P2)/(P3): the wave forces of the stage time enter u, v, r."""
    h = hull()
    s = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    t = 0.7
    d = f(t, s, 2.0, 3.0, h, Disturbance(A_u=1.0, A_v=1.0, A_r=1.0), Current())
    assert d[3] == pytest.approx((2.0 + math.sin(t)) / h.m_u)
    assert d[4] == pytest.approx(math.cos(t) / h.m_v)
    assert d[5] == pytest.approx((3.0 + math.sin(t) + math.cos(t)) / h.m_r)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-2, 2), min_size=6, max_size=6), st.floats(-50, 50), st.floats(-10, 10),
       st.floats(0, 100))
def test_rk4_step_equals_textbook_rk4(s, Q_u, Q_r, t):
    """§8 step 12: rk4_step is the classical RK4 of (P1)-(P3) with the waves at the stage times."""
    cur = Current.from_polar(u_c=0.1, phi_c=0.5)
    dist = Disturbance(A_u=1.0, A_v=1.0, A_r=1.0)
    got = np.array(step(tuple(s), Q_u, Q_r, t, 0.005, hull(), dist, cur))
    ref = reference_rk4(tuple(s), Q_u, Q_r, t, 0.005, hull(), dist, cur)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)


def test_rk4_linear_damping_analytic_and_fourth_order():
    c, m, Q, u0, T = 2.0, 1.0, 3.0, 0.0, 1.0
    exact = Q / c + (u0 - Q / c) * math.exp(-c * T / m)
    errs = []
    for n in (10, 20, 40):
        s = (0.0, 0.0, 0.0, u0, 0.0, 0.0)
        h = T / n
        for k in range(n):
            s = step(s, Q, 0.0, k * h, h, linear_hull(c, m), NO_DIST, Current())
        errs.append(abs(s[3] - exact))
    assert errs[-1] < 1e-7
    orders = [math.log2(errs[i] / errs[i + 1]) for i in range(2)]
    assert all(3.8 < o < 4.2 for o in orders), orders


def test_fleet_plant_substeps_and_time():
    hl = hull()
    init = [(0.0, 0.0, 0.3, 1.0, 0.0, 0.0), (5.0, 5.0, -0.2, 0.5, 0.1, 0.05)]
    dist = Disturbance()
    cur = Current.from_polar(u_c=0.1, phi_c=0.5)
    plant = FleetPlant(hulls=[hl, hl], disturbance=dist, current=cur, dt_ctrl=0.01, dt_plant=0.005,
                       initial=init)
    assert plant.n_sub == 2
    for _ in range(3):
        plant.advance([1.0, -2.0], [0.1, 0.2])
    assert plant.k == 3
    # by hand: step k starts at k*0.01, sub-step m at k*0.01 + m*0.005
    s = init[1]
    for k in range(3):
        for m in range(2):
            s = step(s, -2.0, 0.2, k * 0.01 + m * 0.005, 0.005, hl, dist, cur)
    assert plant.states[1] == s
    plant.reset()
    assert plant.states == [tuple(x) for x in init] and plant.k == 0


def test_fleet_plant_rejects_bad_ratio():
    with pytest.raises(ValueError, match="dt_ctrl/dt_plant"):
        FleetPlant(hulls=[hull()], disturbance=NO_DIST, current=Current(), dt_ctrl=0.01,
                   dt_plant=0.003, initial=[(0.0,) * 6])


def test_hull_rejects_nonpositive_mass():
    with pytest.raises(ValueError, match="m_u"):
        hull(m_u=0.0)
