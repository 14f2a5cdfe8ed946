"""Closed-loop outcomes of the in-process simulator (spec §12 criteria, §13 figures)."""

from __future__ import annotations

import numpy as np
import pytest

from fleets import chain3, fleet7
from usv_sim.batch import simulate
from usv_tools.metrics import MetricsConfig, compute_metrics
from usv_core.scenario import load_scenario


def run(sc):
    rec = simulate(sc)
    return rec, compute_metrics(rec, MetricsConfig.from_scenario(sc))


@pytest.mark.slow
def test_default_full_run_passes_all_criteria_close_to_spec():
    """Spec §13.1: formation, pairs, obstacles and quantization all pass, with the spec's figures."""
    _, m = run(load_scenario("default"))
    assert m["pass"] == {"formation": True, "pairs": True, "obstacles": True, "quantized": True}
    np.testing.assert_allclose(m["formation_rms_ss"], [0.068, 0.081, 0.035, 0.167, 0.039], atol=0.01)
    assert m["min_pair_distance"] == pytest.approx(5.635, abs=0.02) and m["min_pair"] == [2, 3]
    assert m["min_obstacle_distance"] == pytest.approx(4.54, abs=0.05)
    assert m["min_obstacle_vessel"] == 3
    np.testing.assert_allclose(m["obstacle_min_per_vessel"], [5.61, 6.81, 4.54, 5.10, 11.06], atol=0.05)
    assert m["quantization_max_fraction"] < 1e-9
    assert m["quantization_max_error_unsat"] <= 0.05 + 1e-12
    # lead compensation: the leader's along/cross-track errors are small (spec: -0.5 mm, -3.6 cm)
    assert abs(m["formation_along_ss"][0]) < 0.01 and abs(m["formation_cross_ss"][0]) < 0.06


def test_default_first_60_s_pairs_obstacles_quantization():
    """A shortened run covers the 2-3 crossing (t = 5.8 s) and the leader's detour around O1."""
    rec, m = run(load_scenario("default", ["sim.T=60.0"]))
    assert m["pass"]["pairs"] and m["pass"]["obstacles"] and m["pass"]["quantized"]
    assert m["time_pair_active"] > 5.0, "the pair potential must actually be exercised"
    assert 1 in m["vessels_entered_Ro_hi"], "the leader must meet O1"
    # every applied input is n * o with integer n
    o = 0.1
    assert np.array_equal(rec.Q_u, rec.n_u * o) and np.array_equal(rec.Q_r, rec.n_r * o)


@pytest.mark.slow
def test_paper_runs_and_fails_as_spec_describes():
    """Spec §13.2: converges slowly to ~1 m errors, violates R_lo and runs into obstacles."""
    _, m = run(load_scenario("paper"))
    assert m["pass"] == {"formation": False, "pairs": False, "obstacles": False, "quantized": True}
    followers = m["formation_rms_ss"][1:]
    assert 0.5 < max(followers) < 1.5
    assert m["min_pair_distance"] == pytest.approx(1.64, abs=0.1)
    assert m["min_obstacle_distance"] < 0.5
    assert m["chattering_u"][0] > 1000  # sgn + NN drift chatter on the leader


def test_simulation_is_deterministic():
    sc = load_scenario("default", ["sim.T=2.0", "metrics.ss_window=2.0"])
    a, b = simulate(sc), simulate(sc)
    assert np.array_equal(a.X, b.X) and np.array_equal(a.n_u, b.n_u)


def test_three_vessel_chain_no_collision():
    """Chain graph 0 -> 1 -> 2 -> 3; USV2 and USV3 start swapped and must pass each other."""
    sc = chain3(T=40.0)
    _, m = run(sc)
    assert m["time_pair_active"] > 1.0 and m["pair_min"]["2-3"] < sc.apf.R_hi
    assert m["pass"]["pairs"] and m["pass"]["obstacles"] and m["pass"]["quantized"]


def test_seven_vessel_graph_no_collision():
    """7 vessels: the default V extended by USV6 <- USV4, USV7 <- USV5, which start crossed."""
    sc = fleet7(T=30.0)
    assert sc.N == 7
    _, m = run(sc)
    assert m["pair_min"]["6-7"] < sc.apf.R_hi and m["pair_min"]["2-3"] < sc.apf.R_hi
    assert m["pass"]["pairs"] and m["pass"]["quantized"]
