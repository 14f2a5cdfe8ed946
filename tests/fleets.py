"""Scenario builders for closed-loop tests with other fleet sizes and graphs (importable by tests)."""

from __future__ import annotations

import copy

import yaml

from usv_core.scenario import Scenario, resolve_scenario, scenario_from_dict


def default_raw() -> dict:
    """The shipped default scenario as a plain dict."""
    return yaml.safe_load(resolve_scenario("default").read_text())


def _resize(raw: dict, n: int) -> None:
    for key in ("m_u", "m_r", "m_v"):
        base = raw["vessels"][key]
        raw["vessels"][key] = [base[min(i, len(base) - 1)] for i in range(n)]


def chain3(T: float = 60.0) -> Scenario:
    """3 vessels, chain graph 0 -> 1 -> 2 -> 3, echelon 10.5 m apart; USV2 and USV3 start swapped
    on one line, so they must pass each other (their pair enters R_hi)."""
    raw = copy.deepcopy(default_raw())
    raw["name"] = "chain3"
    raw["sim"]["T"] = T
    raw["metrics"]["ss_window"] = min(30.0, T)
    _resize(raw, 3)
    raw["formation"] = {"base": [[0.0, 0.0], [-10.5, 0.0], [-21.0, 0.0]],
                        "amp": [[0.0, 0.0], [1.0, 0.0], [1.0, 0.0]], "div": [1.0, 32.0, 16.0], "phase": 30.0}
    raw["init"]["p"] = [[2.0, 3.0], [-19.0, 3.0], [-8.5, 3.0]]
    raw["graph"] = {"A": [[0, 0, 0], [1, 0, 0], [0, 1, 0]], "a0": [1, 0, 0]}
    raw["obstacles"] = [[40.75, 41.52]]
    return scenario_from_dict(raw, source="chain3")


def fleet7(T: float = 60.0) -> Scenario:
    """default plus USV6 <- USV4 and USV7 <- USV5 extending the V (7 vessels)."""
    raw = copy.deepcopy(default_raw())
    raw["name"] = "fleet7"
    raw["sim"]["T"] = T
    raw["metrics"]["ss_window"] = min(30.0, T)
    _resize(raw, 7)
    f = raw["formation"]
    f["base"] += [[-31.5, 0.0], [0.0, -31.5]]
    f["amp"] += [[1.0, 0.0], [0.0, 1.0]]
    f["div"] += [16.0, 16.0]
    raw["init"]["p"] += [[-8.0, -22.0], [-24.0, -6.0]]  # USV6 and USV7 start on the wrong sides: they cross
    A = [row + [0, 0] for row in raw["graph"]["A"]] + [[0] * 7, [0] * 7]
    A[5][3] = 1  # USV6 <- USV4
    A[6][4] = 1  # USV7 <- USV5
    raw["graph"] = {"A": A, "a0": raw["graph"]["a0"] + [0, 0]}
    return scenario_from_dict(raw, source="fleet7")
