"""Closed-loop test: the surge channel on a 1-DOF plant m u' = -c u + Q(tau) + sin t."""

from __future__ import annotations

import math

import pytest

from usv_control.rbf import RbfParams
from usv_control.smc import ChannelParams, ControllerParams, QuantizedController

NN = RbfParams(c_u=(-1.0, 0.0, 1.0, 2.0, 3.0), c_v=(-0.5, 0.0, 0.5), c_r=(-1.0, 0.0, 1.0), w_u=1.0, w_v=0.5, w_r=1.0)
DT_CTRL = 0.01  # 100 Hz control, zero-order hold
SUBSTEPS = 5  # RK4 at 500 Hz
U_DC = 1.5


@pytest.mark.parametrize(
    ("m", "c", "sign", "sigma_W", "tau_max"),
    [
        (25.8, 5.0, "sat", 0.05, 300.0),  # default control settings (C5), actuator limit
        (25.8, 5.0, "sgn", 0.0, None),  # paper settings: sgn, no NN leakage, no limit
        (12.9, 0.72, "sat", 0.05, 300.0),  # light hull, CyberShip II linear surge damping only
        (64.5, 10.0, "sat", 0.05, 300.0),  # heavy hull
    ],
)
def test_tracks_constant_speed_with_quantized_input(m: float, c: float, sign: str, sigma_W: float, tau_max: float | None) -> None:
    """(C1)-(C5), (Q1): |u - 1.5| < 0.1 for t >= 20 s; every applied input is on the grid."""
    o = 0.1
    ch = ChannelParams(
        m=m, l=1.0, b=0.5, eta=2.0, dbar=1.0 / m, rho=0.5, gamma_W=3.0, gamma_alpha=3.0, sigma_a=0.1,
        sigma_W=sigma_W, alpha0=1.0, alpha_min=0.2, alpha_max=3.0, sign=sign, phi_b=0.1, I_max=2.0,
        tau_max=tau_max, o=o,
    )
    ctrl = QuantizedController(ControllerParams(vessel_id=1, dt_ctrl=DT_CTRL, surge=ch, yaw=ch, nn=NN))
    n_max = ctrl.n_max[0]

    def f(t: float, u: float, q: float) -> float:
        return (-c * u + q + math.sin(t)) / m

    h = DT_CTRL / SUBSTEPS
    u = 0.0
    err_late = 0.0
    levels = set()
    for k in range(3000):  # 30 s
        t = k * DT_CTRL
        out = ctrl.step(k=k, u=u, v=0.0, r=0.0, u_dc=U_DC, u_dc_dot=0.0, r_dc=0.0, r_dc_dot=0.0)
        q = out.Q_u
        assert type(out.n_u) is int and q == out.n_u * o  # (Q1): on the grid, bitwise
        assert abs(q / o - round(q / o)) < 1e-9  # M5
        if n_max is not None:
            assert abs(out.n_u) <= n_max
        if not out.sat_u:
            assert abs(q - out.tau_u) <= o / 2 + 1e-12
        assert out.Q_r == 0.0  # the idle yaw channel has s = 0
        levels.add(out.n_u)
        if t >= 20.0:
            err_late = max(err_late, abs(u - U_DC))
        for j in range(SUBSTEPS):  # RK4 with the input held
            tj = t + j * h
            k1 = f(tj, u, q)
            k2 = f(tj + h / 2, u + h / 2 * k1, q)
            k3 = f(tj + h / 2, u + h / 2 * k2, q)
            k4 = f(tj + h, u + h * k3, q)
            u += h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    assert err_late < 0.1
    assert len(levels) > 10  # the quantizer really is exercised
