"""(F2): the guidance command between two guidance steps (usv_control.hold), against the analytic filter."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from usv_control.hold import GuidanceHold, HoldParams
from usv_guidance.guidance import command_filter

DT, TF = 0.01, 0.2


def test_every_one_passes_the_command_through_bit_for_bit():
    h = GuidanceHold(HoldParams(dt_ctrl=DT, every=1, T_f=TF))
    assert h.at(0) is None  # nothing heard yet
    cmd = (1.2345678901234567, -0.1, -0.0, 3.0e-17)
    h.put(7, cmd)
    assert h.at(7) is cmd
    assert h.at(8) is None  # m = 1: the next step needs its own command


@settings(max_examples=200, deadline=None)
@given(xf=st.floats(-3, 3), xc=st.floats(-3, 3), m=st.integers(2, 20))
def test_continuation_is_the_exact_filter_under_a_held_input(xf, xc, m):
    """u_dc[k_g + j] = x_c + (x_f − x_c) e^{−jΔt/T_f} and u̇_dc = (x_c − u_dc)/T_f: the solution of
    T_f ẋ_f = x_c − x_f, from the (F1) output (x_f, (x_c − x_f)/T_f) of the guidance step."""
    h = GuidanceHold(HoldParams(dt_ctrl=DT, every=m, T_f=TF))
    h.put(3 * m, (xf, (xc - xf) / TF, -xf, (xf - xc) / TF))
    for j in range(m):
        u, ud, r, rd = h.at(3 * m + j)
        exact = xc + (xf - xc) * math.exp(-j * DT / TF)
        assert u == pytest.approx(exact, abs=1e-12)
        assert ud == pytest.approx((xc - u) / TF, abs=1e-10)  # the feed-forward is the command's derivative
        assert r == pytest.approx(-exact, abs=1e-12) and rd == pytest.approx(-ud, abs=1e-10)
    assert h.at(4 * m) is None  # the next guidance command is due


@pytest.mark.parametrize("m", [2, 5, 10])
def test_continuation_meets_the_laws_own_filter_update(m):
    """At j = m the continuation reaches the state the law's (F1) update with alpha = 1 − exp(−mΔt/T_f)
    gives: u_dc is continuous across guidance steps while x_c is held."""
    xf, xc = 0.3, 1.7
    h = GuidanceHold(HoldParams(dt_ctrl=DT, every=m, T_f=TF))
    xf_next, xdot = command_filter(xc, xf, 1.0 - math.exp(-(m * DT) / TF), TF)
    h.put(0, (xf, xdot, 0.0, 0.0))
    # one step before the next guidance step, then extrapolated one more step with the last derivative
    beta = math.exp(-m * DT / TF)
    assert xf + TF * (1 - beta) * xdot == pytest.approx(xf_next, abs=1e-15)
    u_last, _, _, _ = h.at(m - 1)
    assert abs(u_last - xf_next) < abs(xf - xf_next)


def test_bad_params_are_named():
    with pytest.raises(ValueError, match="every"):
        HoldParams(dt_ctrl=DT, every=0, T_f=TF)
    with pytest.raises(ValueError, match="T_f"):
        HoldParams(dt_ctrl=DT, every=2, T_f=0.0)
