"""Metrics M1-M8, pass criteria (spec §12) and figures, on synthetic records with analytic values."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from usv_tools.metrics import (MetricsConfig, compute_metrics, convergence_times, obstacle_distances,
                             pair_distances, timeseries_extras, write_metrics)
from usv_core.record import RunRecord

DT = 0.01
K = 1000  # T = 10 s
OFFSETS = np.array([[0.0, 0.0], [-10.0, 0.0], [0.0, -10.0]])
V0 = np.array([1.0, 1.12])
T_HAT = V0 / np.linalg.norm(V0)
N_HAT = np.array([-T_HAT[1], T_HAT[0]])


def make_record(err=None, *, N: int = 3, K: int = K, dt: float = DT, offsets=None) -> RunRecord:
    """Straight-line formation: p_i = p0 + pd_i + err_i(t); err (K+1, N, 2) or None (zero).

    Inputs are zero; u = 1.5 m/s, psi = course of p0; n = 0, Q = 0, tau = 0.
    """
    if offsets is None:
        offsets = OFFSETS[:N] if N <= 3 else np.array([[-10.0 * i, 0.0] for i in range(N)])
    t = np.arange(K + 1) * dt
    p0 = np.array([0.0, -2.61]) + t[:, None] * V0
    pd = np.broadcast_to(offsets, (K + 1, N, 2)).copy()
    e = np.zeros((K + 1, N, 2)) if err is None else np.asarray(err, float)
    p = p0[:, None, :] + pd + e
    rec = RunRecord.empty(K=K, N=N)
    rec.t = t
    rec.X = np.zeros((K + 1, N, 6))
    rec.X[:, :, 0:2] = p
    rec.X[:, :, 2] = math.atan2(V0[1], V0[0])
    rec.X[:, :, 3] = 1.5
    rec.pdot = np.broadcast_to(V0, (K + 1, N, 2)).copy()
    rec.p0 = p0
    rec.p0dot = np.broadcast_to(V0, (K + 1, 2)).copy()
    rec.pd = pd
    for name in ("u_d", "r_d", "u_dc", "r_dc", "u_dc_dot", "r_dc_dot", "tau_u", "tau_r", "Q_u",
                 "Q_r", "s_u", "s_r", "alpha_u", "alpha_r", "Fhat_u", "Fhat_r", "F_u", "F_r"):
        setattr(rec, name, np.zeros((K, N)))
    rec.u_dc[:] = 1.5
    rec.u_d[:] = 1.5
    rec.alpha_u[:] = 1.0
    rec.alpha_r[:] = 1.0
    for name in ("q", "z_if", "E"):
        setattr(rec, name, np.zeros((K, N, 2)))
    return rec


def cfg(**kw) -> MetricsConfig:
    base = dict(R_lo=5.0, R_hi=8.0, Ro_lo=2.0, Ro_hi=4.5, o_u=0.1, o_r=0.1, ss_window=3.0,
                conv_thresh=0.5, conv_hold=2.0, name="synthetic")
    base.update(kw)
    return MetricsConfig(**base)


def const_err(vecs, N: int = 3, K: int = K) -> np.ndarray:
    return np.broadcast_to(np.asarray(vecs, float), (K + 1, N, 2)).copy()


def set_quant(rec: RunRecord, c: str, n: np.ndarray, o: float, tau=None) -> None:
    n = np.asarray(n, np.int64)
    setattr(rec, f"n_{c}", n)
    setattr(rec, f"Q_{c}", n * o)
    setattr(rec, f"tau_{c}", n * o if tau is None else np.asarray(tau, float))


# ------------------------------------------------------------------------------------------
# M1 formation error
# ------------------------------------------------------------------------------------------

def test_constant_error_rms_and_pass():
    m = compute_metrics(make_record(const_err([0.3, 0.0])), cfg())
    assert m["formation_rms_ss"] == pytest.approx([0.3] * 3, abs=1e-12)
    assert m["formation_max_ss"] == pytest.approx([0.3] * 3, abs=1e-12)
    assert m["pass"]["formation"] is True
    # same error on everyone: relative to the actual leader it vanishes
    assert m["formation_rms_ss_rel_leader"] == pytest.approx([0.0] * 3, abs=1e-12)


def test_follower_error_0p6_fails_leader_error_ignored():
    e = const_err([[0.0, 0.0], [0.0, 0.6], [0.0, 0.0]])
    m = compute_metrics(make_record(e), cfg())
    assert m["formation_rms_ss"][1] == pytest.approx(0.6)
    assert m["pass"]["formation"] is False
    assert m["pass_all"] is False
    # an error of the leader (vessel 1) alone does not fail the formation criterion
    e = const_err([[0.6, 0.0], [0.0, 0.0], [0.0, 0.0]])
    m = compute_metrics(make_record(e), cfg())
    assert m["formation_rms_ss"][0] == pytest.approx(0.6)
    assert m["pass"]["formation"] is True
    assert m["formation_rms_ss_rel_leader"][1] == pytest.approx(0.6)


def test_rms_only_over_window():
    # error 10 m before the window [7, 10], 0.2 m inside it
    t = np.arange(K + 1) * DT
    e = np.zeros((K + 1, 3, 2))
    e[:, :, 0] = np.where(t[:, None] >= 7.0 - 1e-9, 0.2, 10.0)
    m = compute_metrics(make_record(e), cfg(ss_window=3.0))
    assert m["formation_rms_ss"] == pytest.approx([0.2] * 3)
    assert m["window"] == pytest.approx([7.0, 10.0])


def test_rms_of_sinusoid():
    # ||e|| = |a sin(w t)| with an integer number of periods in the window: RMS = a/sqrt(2)
    t = np.arange(K + 1) * DT
    a, w = 0.4, 2 * math.pi  # period 1 s, window 3 s
    e = np.zeros((K + 1, 3, 2))
    e[:, :, 1] = a * np.sin(w * t)[:, None]
    m = compute_metrics(make_record(e), cfg(ss_window=3.0))
    # 301 samples over exactly 3 periods: mean of sin^2 = (300 * 1/2 + 0) / 301
    assert m["formation_rms_ss"][0] == pytest.approx(a * math.sqrt(150 / 301), rel=1e-9)
    assert m["formation_max_ss"][0] == pytest.approx(a, rel=1e-6)


def test_along_cross_components():
    e = const_err([[*(0.2 * T_HAT - 0.1 * N_HAT)], [*(0.0 * T_HAT + 0.3 * N_HAT)], [0.0, 0.0]])
    m = compute_metrics(make_record(e), cfg())
    assert m["formation_along_ss"] == pytest.approx([0.2, 0.0, 0.0], abs=1e-12)
    assert m["formation_cross_ss"] == pytest.approx([-0.1, 0.3, 0.0], abs=1e-12)
    ex = timeseries_extras(make_record(e), cfg())
    assert ex["e_cross"][:, 1] == pytest.approx(np.full(K + 1, 0.3))


@settings(max_examples=25, deadline=None)
@given(st.floats(-3, 3), st.floats(-3, 3))
def test_constant_error_vector_property(ex, ey):
    m = compute_metrics(make_record(const_err([ex, ey], K=200), K=200), cfg(ss_window=1.0))
    nrm = math.hypot(ex, ey)
    assert m["formation_rms_ss"][2] == pytest.approx(nrm, abs=1e-9)
    along, cross = m["formation_along_ss"][2], m["formation_cross_ss"][2]
    assert math.hypot(along, cross) == pytest.approx(nrm, abs=1e-9)
    assert m["pass"]["formation"] is (nrm < 0.5)


def test_hand_point_error():
    # hand point l ahead along the heading (= path course): error along-track l, no lead comp
    rec = make_record()
    m = compute_metrics(rec, cfg(hand_dist=(1.5, 1.5, 1.5)))
    assert m["formation_rms_ss_hand"] == pytest.approx([1.5] * 3)
    # lead compensation moves the slot ahead by l along the course: zero hand error
    m = compute_metrics(rec, cfg(hand_dist=(1.5, 1.5, 1.5), lead_comp=True))
    assert m["formation_rms_ss_hand"] == pytest.approx([0.0] * 3, abs=1e-9)
    assert compute_metrics(rec, cfg())["formation_rms_ss_hand"] is None


# ------------------------------------------------------------------------------------------
# M7 convergence
# ------------------------------------------------------------------------------------------

def test_exponential_decay_times():
    t = np.arange(K + 1) * DT
    e0 = 2.0
    e = np.zeros((K + 1, 3, 2))
    e[:, :, 0] = e0 * np.exp(-t)[:, None]
    m = compute_metrics(make_record(e), cfg(conv_hold=5.0))
    t_exp = math.log(e0 / 0.5)
    for key in ("t_first_entry", "t_conv", "t_settle_final"):
        for v in m[key]:
            assert t_exp <= v < t_exp + DT + 1e-12, key


def test_conv_with_excursion_and_final_exit():
    t = np.arange(K + 1) * DT
    en = np.where((t >= 1.0 - 1e-9) & (t < 2.0 - 1e-9), 0.1, 1.0)  # below on [1, 2)
    en = np.where(t >= 3.0 - 1e-9, 0.1, en)                         # below from 3 s on
    col2 = np.where(t >= 9.0 - 1e-9, 1.0, en)                        # ... but leaves at 9 s
    col3 = np.where((t >= 4.0 - 1e-9) & (t < 5.5 - 1e-9), 0.1, 1.0)  # below only 1.5 s
    err = np.stack([en, col2, col3], axis=1)
    first, conv, settle = convergence_times(t, err, 0.5, 2.0)
    assert first == pytest.approx([1.0, 1.0, 4.0])
    assert conv[0] == pytest.approx(3.0) and conv[1] == pytest.approx(3.0) and conv[2] is None
    assert settle[0] == pytest.approx(3.0) and settle[1] is None and settle[2] is None


def test_conv_always_below_and_never_below():
    t = np.arange(K + 1) * DT
    err = np.stack([np.full(K + 1, 0.1), np.full(K + 1, 0.9)], axis=1)
    first, conv, settle = convergence_times(t, err, 0.5, 5.0)
    assert first == [0.0, None] and conv == [0.0, None] and settle == [0.0, None]
    # a hold longer than the remaining record cannot be confirmed
    first, conv, settle = convergence_times(t, err, 0.5, 20.0)
    assert conv == [None, None] and settle == [0.0, None]


# ------------------------------------------------------------------------------------------
# M2 pairs, M3 obstacles
# ------------------------------------------------------------------------------------------

def crossing_record(dmin: float = 5.5, t0: float = 4.0, v: float = 2.0) -> RunRecord:
    """Vessels 2 and 3 cross: p3 - p2 = [v (t - t0), dmin] (min distance dmin at t0)."""
    t = np.arange(K + 1) * DT
    rel = np.stack([v * (t - t0), np.full_like(t, dmin)], axis=1)
    off = np.array([[0.0, 0.0], [-20.0, -20.0], [-20.0, -20.0]])
    e = np.zeros((K + 1, 3, 2))
    e[:, 2, :] = rel
    return make_record(e, offsets=off)


def test_pair_crossing_minimum():
    rec = crossing_record(dmin=5.5, t0=4.0, v=2.0)
    d, pairs = pair_distances(rec)
    assert pairs == [(0, 1), (0, 2), (1, 2)] and d.shape == (K + 1, 3)
    m = compute_metrics(rec, cfg(R_lo=5.0, R_hi=8.0))
    assert m["min_pair_distance"] == pytest.approx(5.5)
    assert m["min_pair"] == [2, 3]
    assert m["min_pair_time"] == pytest.approx(4.0)
    assert m["pair_min"]["2-3"] == pytest.approx(5.5)
    assert set(m["pair_min"]) == {"1-2", "1-3", "2-3"}
    # inside R_hi = 8 while (2 (t - 4))^2 + 5.5^2 < 64, i.e. |t - 4| < sqrt(64 - 30.25)/2
    half = math.sqrt(64 - 5.5 ** 2) / 2
    assert m["time_pair_active"] == pytest.approx(2 * half, abs=2 * DT)
    assert m["time_below_R_lo"] == 0.0
    assert m["pass"]["pairs"] is True


def test_pair_below_R_lo_fails_and_time():
    rec = crossing_record(dmin=3.0, t0=5.0, v=1.0)
    m = compute_metrics(rec, cfg(R_lo=5.0))
    assert m["min_pair_distance"] == pytest.approx(3.0)
    assert m["pass"]["pairs"] is False
    half = math.sqrt(25 - 9)  # |t - 5| < 4
    assert m["time_below_R_lo"] == pytest.approx(2 * half, abs=2 * DT)


def test_obstacle_passed_at_known_distance():
    rec = make_record()
    t_star, c = 6.0, 2.7
    k = int(round(t_star / DT))
    obs = rec.X[k, 1, 0:2] + c * N_HAT  # vessel 2 moves along T_HAT: closest approach at t*
    far = rec.X[0, 0, 0:2] + np.array([-100.0, 0.0])
    obstacles = (tuple(far), tuple(obs))
    D = obstacle_distances(rec, obstacles)
    assert D.shape == (K + 1, 3, 2)
    m = compute_metrics(rec, cfg(obstacles=obstacles, Ro_lo=2.0, Ro_hi=4.5))
    assert m["min_obstacle_distance"] == pytest.approx(c)
    assert m["min_obstacle_vessel"] == 2 and m["min_obstacle_index"] == 2
    assert m["min_obstacle_time"] == pytest.approx(t_star)
    assert m["obstacle_min_per_vessel"][1] == pytest.approx(c)
    assert m["vessels_entered_Ro_hi"] == [2]
    assert m["time_below_Ro_lo"] == 0.0
    assert m["pass"]["obstacles"] is True
    m = compute_metrics(rec, cfg(obstacles=obstacles, Ro_lo=3.0, Ro_hi=4.5))
    assert m["pass"]["obstacles"] is False
    # below 3 m while (1.5014 (t - t*))^2 + 2.7^2 < 9
    half = math.sqrt(9 - c ** 2) / np.linalg.norm(V0)
    assert m["time_below_Ro_lo"] == pytest.approx(2 * half, abs=2 * DT)


def test_no_obstacles():
    rec = make_record()
    assert obstacle_distances(rec, ()).shape == (K + 1, 3, 0)
    m = compute_metrics(rec, cfg(obstacles=()))
    assert m["min_obstacle_distance"] is None
    assert m["min_obstacle_vessel"] is None and m["min_obstacle_time"] is None
    assert m["vessels_entered_Ro_hi"] == []
    assert m["pass"]["obstacles"] is True
    assert m["pass_all"] is True


# ------------------------------------------------------------------------------------------
# M4 effort, M5 quantization, M6 levels
# ------------------------------------------------------------------------------------------

def test_quantization_on_grid_exact_and_offgrid():
    rng = np.random.default_rng(1)
    rec = make_record()
    n = rng.integers(-3000, 3001, size=(K, 3))
    set_quant(rec, "u", n, 0.5, tau=n * 0.5 + rng.uniform(-0.25, 0.25, size=(K, 3)))
    set_quant(rec, "r", n, 0.5)
    m = compute_metrics(rec, cfg(o_u=0.5, o_r=0.5))
    assert m["quantization_max_fraction"] == 0.0
    assert m["quantization_max_error_unsat"] <= 0.25
    assert m["pass"]["quantized"] is True
    # o = 0.1 is not exactly representable: on the grid up to rounding
    set_quant(rec, "u", n, 0.1)
    set_quant(rec, "r", n, 0.1)
    m = compute_metrics(rec, cfg())
    assert m["quantization_max_fraction"] < 1e-9 and m["pass"]["quantized"] is True
    # one applied input off the grid by 0.03 o
    rec.Q_r = rec.Q_r.copy()
    rec.Q_r[500, 1] += 0.03 * 0.1
    m = compute_metrics(rec, cfg())
    assert m["quantization_max_fraction"] == pytest.approx(0.03, abs=1e-9)
    assert m["quantization_max_fraction_r"] == pytest.approx(0.03, abs=1e-9)
    assert m["quantization_max_fraction_u"] < 1e-9
    assert m["pass"]["quantized"] is False


def test_quantization_error_unsaturated_only():
    rec = make_record()
    o, lim = 0.1, 1.0  # n_max = 10
    tau = np.full((K, 3), 0.42)
    tau[:100, 0] = 5.0  # saturated: Q = 1.0, |Q - tau| = 4 (excluded)
    n = np.where(tau > lim, 10, 4)
    set_quant(rec, "u", n, o, tau=tau)
    m = compute_metrics(rec, cfg(tau_u_max=lim))
    assert m["n_max_u"] == 10
    assert m["quantization_max_error_unsat_u"] == pytest.approx(0.02)
    assert m["frac_at_limit_u"] == pytest.approx([0.1, 0.0, 0.0])
    assert m["pass"]["quantized"] is True
    # without a limit every sample counts, and |Q - tau| = 4 > o/2 fails
    m = compute_metrics(rec, cfg(tau_u_max=None))
    assert m["quantization_max_error_unsat_u"] == pytest.approx(4.0)
    assert m["frac_at_limit_u"] == [0.0, 0.0, 0.0]
    assert m["pass"]["quantized"] is False
    # an unsaturated sample beyond o/2
    tau2 = tau.copy()
    tau2[700, 2] = 0.4 + 0.06
    set_quant(rec, "u", n, o, tau=tau2)
    m = compute_metrics(rec, cfg(tau_u_max=lim))
    assert m["quantization_max_error_unsat_u"] == pytest.approx(0.06)
    assert m["pass"]["quantized"] is False


def test_effort_chattering_and_levels():
    rec = make_record()
    o, A_lvl = 0.1, 30  # A = 3 N
    A = A_lvl * o
    alt = np.where(np.arange(K) % 2 == 0, A_lvl, -A_lvl)
    n = np.stack([alt, np.full(K, 20), np.arange(K) % 10], axis=1)
    set_quant(rec, "u", n, o)
    m = compute_metrics(rec, cfg())
    T = K * DT
    assert m["chattering_u"][0] == pytest.approx(2 * A * (K - 1) / T)
    assert m["chattering_u"][1] == 0.0
    assert m["rms_Q_u"][0] == pytest.approx(A) and m["max_Q_u"][0] == pytest.approx(A)
    assert m["rms_Q_u"][1] == pytest.approx(2.0)
    assert m["energy_Q_u"][1] == pytest.approx(4.0 * T)
    assert m["energy_Q_u"][0] == pytest.approx(A * A * T)
    assert m["quantization_levels_u"] == [2, 1, 10]
    assert m["quantization_levels_r"] == [1, 1, 1]
    # sawtooth 0..9: per period of 10 samples, 9 steps of 0.1 and one drop of 0.9
    tv = (K // 10) * 9 * o + (K // 10 - 1) * 9 * o
    assert m["chattering_u"][2] == pytest.approx(tv / T)


# ------------------------------------------------------------------------------------------
# M8 and bookkeeping
# ------------------------------------------------------------------------------------------

def test_inner_loop_metrics():
    rec = make_record()
    rec.u_dc = rec.u_dc - 0.1   # u - u_dc = 0.1
    rec.r_dc[:] = -0.02         # r = 0
    rec.alpha_u[-1] = 1.7
    rec.Fhat_u = rec.F_u + 0.3
    rec.ud_sat[:250, 0] = True
    rec.rd_sat[:, 2] = True
    m = compute_metrics(rec, cfg())
    assert m["rms_track_u_ss"] == pytest.approx([0.1] * 3)
    assert m["rms_track_r_ss"] == pytest.approx([0.02] * 3)
    assert m["alpha_u_final"] == pytest.approx([1.7, 1.7, 1.7])
    assert m["alpha_r_final"] == pytest.approx([1.0] * 3)
    assert m["rms_Fhat_err_u_ss"] == pytest.approx([0.3] * 3)
    assert m["rms_Fhat_err_r_ss"] == pytest.approx([0.0] * 3)
    assert m["frac_ud_sat"] == pytest.approx([0.25, 0.0, 0.0])
    assert m["frac_rd_sat"] == pytest.approx([0.0, 0.0, 1.0])
    assert m["T"] == pytest.approx(10.0) and m["K"] == K and m["N"] == 3
    assert m["dt"] == pytest.approx(DT) and m["scenario"] == "synthetic"


def test_input_window_rows():
    # u - u_dc = 1 before the window, 0 in it: window rows k < K with t_k >= T - ss_window
    rec = make_record()
    t = rec.t[:K]
    rec.u_dc = np.where(t[:, None] < 7.0 - 1e-9, 0.5, 1.5) * np.ones((1, 3))
    m = compute_metrics(rec, cfg(ss_window=3.0))
    assert m["rms_track_u_ss"] == [0.0, 0.0, 0.0]


def test_json_serialisable_and_write(tmp_path):
    rec = crossing_record()
    m = compute_metrics(rec, cfg(obstacles=((50.0, 50.0),)))
    json.dumps(m, allow_nan=False)
    # NaN in a record (e.g. a partial bag) becomes None, never NaN
    rec.Fhat_u = rec.Fhat_u.copy()
    rec.Fhat_u[-1, 0] = np.nan
    m2 = compute_metrics(rec, cfg())
    assert m2["rms_Fhat_err_u_ss"][0] is None
    json.dumps(m2, allow_nan=False)
    path = tmp_path / "sub" / "metrics.json"
    write_metrics(m, path)
    assert json.loads(path.read_text()) == json.loads(json.dumps(m))
    assert [p.name for p in path.parent.iterdir()] == ["metrics.json"]
    assert path.read_text().startswith("{\n  ")
    with pytest.raises(ValueError):
        write_metrics({"x": float("nan")}, path)
    assert [p.name for p in path.parent.iterdir()] == ["metrics.json"]


def test_timeseries_extras_shapes():
    rec = crossing_record()
    ex = timeseries_extras(rec, cfg(obstacles=((1.0, 2.0), (3.0, 4.0))))
    assert ex["pair_dist"].shape == (K + 1, 3)
    assert ex["pairs"].tolist() == [[1, 2], [1, 3], [2, 3]]
    assert ex["obst_dist"].shape == (K + 1, 3, 2)
    assert ex["e"].shape == (K + 1, 3, 2) and ex["e_norm"].shape == (K + 1, 3)


def test_single_vessel():
    rec = make_record(N=1, offsets=np.zeros((1, 2)))
    m = compute_metrics(rec, cfg())
    assert m["min_pair_distance"] is None and m["pass"]["pairs"] is True
    assert m["pass"]["formation"] is True
    json.dumps(m, allow_nan=False)


def test_from_scenario_duck_typed():
    sc = SimpleNamespace(
        name="default",
        apf=SimpleNamespace(R_lo=5.0, R_hi=8.0, Ro_lo=3.0, Ro_hi=10.0),
        quant=SimpleNamespace(o_u=0.1, o_r=0.1),
        control=SimpleNamespace(tau_u_max=300.0, tau_r_max=None),
        metrics=SimpleNamespace(ss_window=30.0, conv_thresh=0.5, conv_hold=5.0),
        obstacles=((40.75, 41.52), (69.25, 64.96)),
        graph=SimpleNamespace(A=[[0, 0, 0], [1, 0, 0], [1, 1, 0]], a0=[1, 0, 0]),
        guidance=SimpleNamespace(delta0=1.5, degree_normalize=False, lead_comp=True),
    )
    c = MetricsConfig.from_scenario(sc)
    assert c.Ro_hi == 10.0 and c.tau_u_max == 300.0 and c.tau_r_max is None
    assert c.obstacles == ((40.75, 41.52), (69.25, 64.96)) and c.name == "default"
    assert c.A == ((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (1.0, 1.0, 0.0))
    assert c.hand_dist == pytest.approx((1.5, 1.5, 0.75))  # d = [1, 1, 2] and c.lead_comp is True
    hash(c)  # frozen and hashable
    sc.guidance.degree_normalize = True
    assert MetricsConfig.from_scenario(sc).hand_dist == (1.5, 1.5, 1.5)
    del sc.guidance
    assert MetricsConfig.from_scenario(sc).hand_dist is None


# ------------------------------------------------------------------------------------------
# figures
# ------------------------------------------------------------------------------------------

@pytest.mark.parametrize("obstacles", [(), ((20.0, 18.0), (5.0, 8.0))])
def test_write_figures(tmp_path, obstacles):
    import matplotlib.pyplot as plt

    from usv_tools.figures import FIGURE_NAMES, write_figures

    rng = np.random.default_rng(0)
    rec = crossing_record()
    set_quant(rec, "u", rng.integers(-50, 50, size=(K, 3)), 0.1)
    set_quant(rec, "r", rng.integers(-5, 5, size=(K, 3)), 0.1)
    c = cfg(obstacles=obstacles, tau_u_max=5.0, A=((0, 0, 0), (1, 0, 1), (1, 1, 0)))
    paths = write_figures(rec, c, tmp_path)
    assert sorted(p.name for p in paths) == sorted(FIGURE_NAMES)
    for p in paths:
        data = p.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000, p.name
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(FIGURE_NAMES)  # no temp files
    assert plt.get_fignums() == []
