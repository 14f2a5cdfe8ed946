"""Scenario -> law parameters (usv_sim.fleet): the mapping of spec §11 keys."""

from __future__ import annotations

import math

import pytest

from usv_control.smc import QuantizedController
from usv_core.paramcodec import decode, encode
from usv_guidance.guidance import GuidanceParams
from usv_control.smc import ControllerParams
from usv_sim import fleet
from usv_core.scenario import load_scenario


def test_controller_params_default():
    """(C2): dbar_u = A_u/m_iu, dbar_r = sqrt(2) A_r/m_ir; gamma1,2 -> surge W/alpha, 3,4 -> yaw."""
    sc = load_scenario("default")
    p = fleet.controller_params(sc, 2)
    assert p.vessel_id == 3 and p.dt_ctrl == 0.01
    assert p.surge.m == 38.7 and p.yaw.m == 4.14
    assert p.surge.dbar == 1.0 / 38.7
    assert p.yaw.dbar == math.sqrt(2.0) * 1.0 / 4.14
    assert (p.surge.tau_max, p.yaw.tau_max, p.surge.o, p.yaw.o) == (300.0, 60.0, 0.1, 0.1)
    assert QuantizedController(p).n_max == (3000, 600)
    assert p.nn.c_u == (-1.0, 0.0, 1.0, 2.0, 3.0) and p.nn.w_v == 0.5
    assert p.surge.sign == "sat" and p.surge.sigma_W == 0.05


def test_controller_params_overrides():
    sc = load_scenario("default", ["control.gamma1=1.0", "control.gamma2=2.0", "control.gamma3=3.0",
                                   "control.gamma4=4.0", "control.use_dbar=false",
                                   "control.tau_u_max=null", "control.tau_r_max=null"])
    p = fleet.controller_params(sc, 0)
    assert (p.surge.gamma_W, p.surge.gamma_alpha, p.yaw.gamma_W, p.yaw.gamma_alpha) == (1.0, 2.0, 3.0, 4.0)
    assert p.surge.dbar == 0.0 and p.yaw.dbar == 0.0
    assert QuantizedController(p).n_max == (None, None)


def test_paper_controller_and_guidance():
    sc = load_scenario("paper")
    ps = [fleet.controller_params(sc, i) for i in range(sc.N)]
    assert {p.surge.sign for p in ps} == {"sgn"} and {p.surge.sigma_W for p in ps} == {0.0}
    g = fleet.guidance_params(sc, 1)
    assert g.vessel_id == 2 and g.a0 == 0.0
    assert [n.vessel_id for n in g.neighbors] == [1, 4]
    assert g.degree == 2 and not g.degree_normalize


def test_guidance_params_default_neighbours_and_hand_distance():
    sc = load_scenario("default")
    g = fleet.guidance_params(sc, 1)  # USV2 <- USV1, USV4
    assert [(n.vessel_id, n.weight) for n in g.neighbors] == [(1, 1.0), (4, 1.0)]
    # degree_normalize: delta_{0,j} = d_j delta0, so every hand point is delta0 ahead
    assert all(n.ell == pytest.approx(1.5) for n in g.neighbors)
    assert fleet.hand_distance(sc, 1) == pytest.approx(1.5)
    assert g.offset.bx == -10.5 and g.offset.div == 32.0
    cx, cy = g.current_x, g.current_y
    assert math.hypot(cx, cy) == pytest.approx(0.1) and math.atan2(cy, cx) == pytest.approx(math.radians(30))


@pytest.mark.parametrize("name", ["default", "paper"])
def test_params_round_trip_through_ros_parameters(name):
    """What `usvf params` writes decodes back to the very objects the simulator uses."""
    sc = load_scenario(name)
    for i in range(sc.N):
        g = fleet.guidance_params(sc, i)
        c = fleet.controller_params(sc, i)
        assert decode(GuidanceParams, {k: v for k, v in encode(g).items() if v != []}) == g
        assert decode(ControllerParams, encode(c)) == c


def test_initial_state_and_plant():
    sc = load_scenario("default")
    s = fleet.initial_state(sc, 3)
    assert s[:2] == (-19.0, 3.0) and s[2] == pytest.approx(math.atan2(1.12, 1.0)) and s[3:] == (0.0, 0.0, 0.0)
    plant = fleet.fleet_plant(sc)
    assert plant.N == 5 and plant.n_sub == 2
    assert [h.m_v for h in plant.hulls] == [16.9, 33.8, 50.7, 67.6, 84.5]


def test_in_range():
    pts = [(0.0, 0.0), (3.0, 4.0), (10.0, 0.0)]
    assert fleet.in_range(0.0, 0.0, pts, None) == pts
    assert fleet.in_range(0.0, 0.0, pts, 5.0) == [(0.0, 0.0), (3.0, 4.0)]
