"""Tests of the scenario -> ControllerParams factory (dbar of (C2), keys of spec §11)."""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import pytest

from usv_control.factory import controller_params, dbar_surge, dbar_yaw, fleet_controller_params
from usv_control.smc import QuantizedController

SCENARIO: dict[str, Any] = {
    "sim": {"T": 160.0, "dt_plant": 0.005, "dt_ctrl": 0.01},
    "vessels": {"m_u": [12.9, 25.8, 38.7, 51.6, 64.5], "m_r": [1.38, 2.76, 4.14, 5.52, 6.9]},
    "disturbance": {"A_u": 1.0, "A_v": 1.0, "A_r": 1.0},
    "control": {
        "l_u": 1.0, "l_r": 1.0, "b_u": 0.5, "b_r": 0.5, "eta_u": 2.0, "eta_r": 2.0, "use_dbar": True,
        "rho_u": 0.5, "rho_r": 0.5, "gamma1": 3.0, "gamma2": 3.0, "gamma3": 3.0, "gamma4": 3.0,
        "sigma_a": 0.1, "sigma_W": 0.05, "alpha0": 1.0, "alpha_min": 0.2, "alpha_max": 3.0,
        "sign": "sat", "phi_b": 0.1, "I_max": 2.0, "tau_u_max": 300.0, "tau_r_max": 60.0,
    },
    "nn": {"c_u": [-1.0, 0.0, 1.0, 2.0, 3.0], "c_v": [-0.5, 0.0, 0.5], "c_r": [-1.0, 0.0, 1.0], "w_u": 1.0, "w_v": 0.5, "w_r": 1.0},
    "quant": {"o_u": 0.1, "o_r": 0.1},
}
SCENARIO_DIR = Path(__file__).resolve().parents[2] / "usv_sim" / "usv_sim" / "scenarios"


def test_default_like_scenario() -> None:
    """(C2): dbar_u = A_u/m_iu, dbar_r = sqrt(2) A_r/m_ir; gammas map 1,2 -> surge, 3,4 -> yaw."""
    p = controller_params(SCENARIO, 3)
    assert p.vessel_id == 3 and p.dt_ctrl == 0.01
    assert p.surge.m == 38.7 and p.yaw.m == 4.14
    assert p.surge.dbar == 1.0 / 38.7 == dbar_surge(1.0, 38.7)
    assert p.yaw.dbar == math.sqrt(2.0) * 1.0 / 4.14 == dbar_yaw(1.0, 4.14)
    assert (p.surge.tau_max, p.yaw.tau_max, p.surge.o, p.yaw.o) == (300.0, 60.0, 0.1, 0.1)
    assert QuantizedController(p).n_max == (3000, 600)
    assert p.nn.c_u == (-1.0, 0.0, 1.0, 2.0, 3.0) and p.nn.w_v == 0.5
    assert p.surge.sign == "sat" and p.surge.sigma_W == 0.05


def test_gamma_mapping_and_use_dbar_false() -> None:
    """(C5): gamma1/gamma2 (surge W/alpha), gamma3/gamma4 (yaw W/alpha); use_dbar false -> dbar = 0."""
    cfg = copy.deepcopy(SCENARIO)
    cfg["control"].update(gamma1=1.0, gamma2=2.0, gamma3=3.0, gamma4=4.0, use_dbar=False, tau_u_max=None, tau_r_max=None)
    p = controller_params(cfg, 1)
    assert (p.surge.gamma_W, p.surge.gamma_alpha, p.yaw.gamma_W, p.yaw.gamma_alpha) == (1.0, 2.0, 3.0, 4.0)
    assert p.surge.dbar == 0.0 and p.yaw.dbar == 0.0
    assert p.surge.tau_max is None and QuantizedController(p).n_max == (None, None)


def test_fleet_and_errors() -> None:
    """One ControllerParams per vessel; missing keys and bad values are reported with context."""
    fleet = fleet_controller_params(SCENARIO)
    assert [p.vessel_id for p in fleet] == [1, 2, 3, 4, 5]
    with pytest.raises(ValueError, match="no vessel 6"):
        controller_params(SCENARIO, 6)
    with pytest.raises(ValueError, match="no vessel 0"):
        controller_params(SCENARIO, 0)
    cfg = copy.deepcopy(SCENARIO)
    del cfg["control"]["l_r"]
    with pytest.raises(ValueError, match="control.l_r"):
        controller_params(cfg, 1)
    cfg = copy.deepcopy(SCENARIO)
    cfg["control"]["rho_u"] = -1.0
    with pytest.raises(ValueError, match=r"vessel 2, surge channel: ChannelParams\.rho"):
        controller_params(cfg, 2)
    cfg = copy.deepcopy(SCENARIO)
    cfg["control"]["use_dbar"] = "yes"
    with pytest.raises(ValueError, match="use_dbar"):
        controller_params(cfg, 1)


@pytest.mark.parametrize("name", ["paper", "default"])
def test_shipped_scenarios(name: str) -> None:
    """Spec §11: the shipped scenario files give valid controllers for every vessel."""
    yaml = pytest.importorskip("yaml")
    path = SCENARIO_DIR / f"{name}.yaml"
    if not path.exists():
        pytest.skip(f"{path} not present")
    cfg = yaml.safe_load(path.read_text())
    fleet = fleet_controller_params(cfg)
    assert len(fleet) == 5
    limits = QuantizedController(fleet[0]).n_max
    assert limits == ((None, None) if name == "paper" else (3000, 600))
    assert {p.surge.sign for p in fleet} == {"sgn" if name == "paper" else "sat"}
    assert {p.surge.sigma_W for p in fleet} == {0.0 if name == "paper" else 0.05}
