"""Controller parameters from a scenario mapping (spec §11 keys sim, vessels, disturbance, control, nn, quant)."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from usv_control.rbf import RbfParams
from usv_control.smc import ChannelParams, ControllerParams


def dbar_surge(A_u: float, m_u: float) -> float:
    """Eq. (C2): d_bar_u = A_u / m_iu, the bound of |A_u sin t| / m_iu."""
    return A_u / m_u


def dbar_yaw(A_r: float, m_r: float) -> float:
    """Eq. (C2): d_bar_r = sqrt(2) A_r / m_ir, the bound of |A_r (sin t + cos t)| / m_ir."""
    return math.sqrt(2.0) * A_r / m_r


def _get(cfg: Mapping[str, Any], path: str) -> Any:
    """cfg["a"]["b"] for path "a.b"; ValueError naming the missing key."""
    node: Any = cfg
    for part in path.split("."):
        if not isinstance(node, Mapping) or part not in node:
            raise ValueError(f"scenario key {path}: missing")
        node = node[part]
    return node


def _per_vessel(cfg: Mapping[str, Any], path: str, vessel_id: int) -> Any:
    """Entry vessel_id (1-based) of the per-vessel list at path."""
    seq = _get(cfg, path)
    if isinstance(seq, (str, bytes)) or not isinstance(seq, Sequence):
        raise ValueError(f"scenario key {path}: must be a list with one entry per vessel")
    if not 1 <= vessel_id <= len(seq):
        raise ValueError(f"scenario key {path}: has {len(seq)} entries, no vessel {vessel_id}")
    return seq[vessel_id - 1]


def controller_params(scenario: Mapping[str, Any], vessel_id: int) -> ControllerParams:
    """Eqs. (C1)-(C5), (Q1): ControllerParams of vessel `vessel_id` (1-based) from a parsed scenario."""
    m_u = float(_per_vessel(scenario, "vessels.m_u", vessel_id))
    m_r = float(_per_vessel(scenario, "vessels.m_r", vessel_id))
    use_dbar = _get(scenario, "control.use_dbar")
    if not isinstance(use_dbar, bool):
        raise ValueError(f"scenario key control.use_dbar = {use_dbar!r}: must be true or false")
    A_u = float(_get(scenario, "disturbance.A_u"))
    A_r = float(_get(scenario, "disturbance.A_r"))
    c = "control."
    common = {
        "sigma_a": _get(scenario, c + "sigma_a"),
        "sigma_W": _get(scenario, c + "sigma_W"),
        "alpha0": _get(scenario, c + "alpha0"),
        "alpha_min": _get(scenario, c + "alpha_min"),
        "alpha_max": _get(scenario, c + "alpha_max"),
        "sign": _get(scenario, c + "sign"),
        "phi_b": _get(scenario, c + "phi_b"),
        "I_max": _get(scenario, c + "I_max"),
    }
    try:
        surge = ChannelParams(
            m=m_u,
            l=_get(scenario, c + "l_u"),
            b=_get(scenario, c + "b_u"),
            eta=_get(scenario, c + "eta_u"),
            dbar=dbar_surge(A_u, m_u) if use_dbar else 0.0,
            rho=_get(scenario, c + "rho_u"),
            gamma_W=_get(scenario, c + "gamma1"),
            gamma_alpha=_get(scenario, c + "gamma2"),
            tau_max=_get(scenario, c + "tau_u_max"),
            o=_get(scenario, "quant.o_u"),
            **common,
        )
    except ValueError as exc:
        raise ValueError(f"vessel {vessel_id}, surge channel: {exc}") from exc
    try:
        yaw = ChannelParams(
            m=m_r,
            l=_get(scenario, c + "l_r"),
            b=_get(scenario, c + "b_r"),
            eta=_get(scenario, c + "eta_r"),
            dbar=dbar_yaw(A_r, m_r) if use_dbar else 0.0,
            rho=_get(scenario, c + "rho_r"),
            gamma_W=_get(scenario, c + "gamma3"),
            gamma_alpha=_get(scenario, c + "gamma4"),
            tau_max=_get(scenario, c + "tau_r_max"),
            o=_get(scenario, "quant.o_r"),
            **common,
        )
    except ValueError as exc:
        raise ValueError(f"vessel {vessel_id}, yaw channel: {exc}") from exc
    nn = RbfParams(
        c_u=_get(scenario, "nn.c_u"),
        c_v=_get(scenario, "nn.c_v"),
        c_r=_get(scenario, "nn.c_r"),
        w_u=_get(scenario, "nn.w_u"),
        w_v=_get(scenario, "nn.w_v"),
        w_r=_get(scenario, "nn.w_r"),
    )
    return ControllerParams(
        vessel_id=vessel_id, dt_ctrl=_get(scenario, "sim.dt_ctrl"), surge=surge, yaw=yaw, nn=nn
    )


def fleet_controller_params(scenario: Mapping[str, Any]) -> tuple[ControllerParams, ...]:
    """Eqs. (C1)-(C5), (Q1): ControllerParams of vessels 1..N, N = len(vessels.m_u)."""
    n = len(_get(scenario, "vessels.m_u"))
    return tuple(controller_params(scenario, i) for i in range(1, n + 1))
