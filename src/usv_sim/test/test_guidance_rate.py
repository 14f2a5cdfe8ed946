"""sim.dt_guid: guidance every m control steps in the batch simulator (spec §6 (F2))."""

from __future__ import annotations

import math

import numpy as np

from usv_control.hold import GuidanceHold
from usv_core.scenario import load_scenario
from usv_sim import fleet
from usv_sim.batch import simulate

SHORT = ["sim.T=3.0", "metrics.ss_window=1.0"]


def _fields(rec) -> dict:
    return {k: v for k, v in vars(rec).items() if isinstance(v, np.ndarray)}


def test_dt_guid_equal_to_dt_ctrl_changes_nothing() -> None:
    """The default (dt_guid omitted) and dt_guid = dt_ctrl give the same record bit for bit."""
    a = simulate(load_scenario("default", SHORT))
    b = simulate(load_scenario("default", [*SHORT, "sim.dt_guid=0.01"]))
    fa, fb = _fields(a), _fields(b)
    assert fa.keys() == fb.keys()
    for k in fa:
        assert np.array_equal(fa[k], fb[k]), k


def test_slow_guidance_holds_the_law_and_continues_the_filter() -> None:
    """m = 10: the guidance outputs change at k % 10 == 0 only (logged again in between); the law's (F1) state
    advances by alpha = 1 − exp(−10Δt/T_f) per guidance step, and a controller fed with the (F2)
    continuation of those commands reproduces the record's control outputs."""
    sc = load_scenario("default", [*SHORT, "sim.dt_guid=0.1"])
    m, K = sc.sim.guid_every, sc.sim.K
    assert m == 10
    rec = simulate(sc)
    for k in range(K):
        kg = k - k % m
        assert np.array_equal(rec.u_d[k], rec.u_d[kg]) and np.array_equal(rec.u_dc_dot[k], rec.u_dc_dot[kg])
    assert not np.array_equal(rec.u_d[0], rec.u_d[m])
    # (F1) at the guidance rate: x_f[k_g + m] = x_f + (1 − exp(−mΔt/T_f)) (x_c − x_f), x_c = u_d
    alpha = 1.0 - math.exp(-(m * sc.sim.dt_ctrl) / sc.guidance.T_f)
    np.testing.assert_allclose(rec.u_dc[m], rec.u_dc[0] + alpha * (rec.u_d[0] - rec.u_dc[0]), rtol=0, atol=1e-12)
    # the controller of vessel 2 replayed on the recorded states with the (F2) command: its levels are the record's
    from usv_control.smc import QuantizedController
    i = 1
    ctl = QuantizedController(fleet.controller_params(sc, i))
    hold = GuidanceHold(fleet.hold_params(sc))
    for k in range(K):
        if k % m == 0:
            hold.put(k, tuple(float(a[k, i]) for a in (rec.u_dc, rec.u_dc_dot, rec.r_dc, rec.r_dc_dot)))
        u_dc, ud, r_dc, rd = hold.at(k)
        _, _, _, u, v, r = rec.X[k, i]
        c = ctl.step(k=k, u=float(u), v=float(v), r=float(r), u_dc=u_dc, u_dc_dot=ud, r_dc=r_dc, r_dc_dot=rd)
        assert (c.n_u, c.n_r) == (rec.n_u[k, i], rec.n_r[k, i]), k
