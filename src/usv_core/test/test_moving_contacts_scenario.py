"""Spec §17 in the scenario schema: ``obstacles`` entries ``{p: [x, y], v: [vx, vy]}`` beside ``[x, y]``,
their validation (named key, allowed range) and their round trip through the file."""

from __future__ import annotations

import copy
from typing import Any

import pytest

from usv_core import limits
from usv_core.scenario import (ScenarioError, apply_overrides, load_raw, load_scenario, scenario_from_dict,
                               scenario_to_dict, shipped_scenarios)


@pytest.fixture()
def raw() -> dict[str, Any]:
    return copy.deepcopy(load_raw("default"))


def test_moving_and_fixed_entries_parse_and_round_trip(raw: dict[str, Any]) -> None:
    raw["obstacles"] = [[40.75, 41.52], {"p": [100.0, 20.0], "v": [-1.5, 1.0]}, {"p": [5, -40], "v": [0, 0]}]
    sc = scenario_from_dict(raw)
    assert sc.obstacles == ((40.75, 41.52), (100.0, 20.0), (5.0, -40.0))  # positions at t = 0
    assert sc.obstacle_v == ((0.0, 0.0), (-1.5, 1.0), (0.0, 0.0)) == sc.obstacle_velocities()
    assert sc.moving and sc.B == 3
    d = scenario_to_dict(sc)
    assert d["obstacles"] == [[40.75, 41.52], {"p": [100.0, 20.0], "v": [-1.5, 1.0]}, [5.0, -40.0]]
    assert scenario_from_dict(d) == sc


def test_fixed_only_scenario_is_unchanged(raw: dict[str, Any]) -> None:
    """A scenario with only [x, y] entries (or contacts at rest) has no velocities: its file is today's."""
    sc = scenario_from_dict(raw)
    assert sc.obstacle_v == () and not sc.moving
    assert sc.obstacle_velocities() == ((0.0, 0.0),) * 3
    assert scenario_to_dict(sc)["obstacles"] == raw["obstacles"]
    rest = copy.deepcopy(raw)
    rest["obstacles"] = [{"p": list(o), "v": [0.0, 0.0]} for o in raw["obstacles"]]
    assert scenario_from_dict(rest) == sc


@pytest.mark.parametrize(("entry", "key", "needle"), [
    ({"p": [100.0, 0.0], "v": [20.1, 0.0]}, "obstacles[0].v", "0..20 m/s"),
    ({"p": [100.0, 0.0], "v": [15.0, 15.0]}, "obstacles[0].v", "21.2132 m/s is above the limit"),
    ({"p": [100.0, 0.0]}, "obstacles[0].v", "missing required key"),
    ({"v": [1.0, 0.0]}, "obstacles[0].p", "missing required key"),
    ({"p": [100.0, 0.0], "v": [1.0, 0.0], "w": 1}, "obstacles[0].w", "unknown key"),
    ({"p": [100.0, 0.0], "v": [1.0]}, "obstacles[0].v", "[x, y] pair"),
    ({"p": [100.0, 0.0], "v": [".nan", 0.0]}, "obstacles[0].v[0]", ""),
    ({"p": [100.0, 0.0], "v": "fast"}, "obstacles[0].v", "[x, y] pair"),
    ({"p": [2.0, 6.5], "v": [1.0, 0.0]}, "obstacles[0].p", "inside apf.R_lo = 5.0 m"),  # 3.5 m from vessel 1
    ([1.0, 2.0, 3.0], "obstacles[0]", "[x, y] pair"),
])
def test_moving_contact_validation_names_key_and_range(raw: dict[str, Any], entry: Any, key: str,
                                                       needle: str) -> None:
    raw["obstacles"] = [entry]
    if isinstance(entry, dict) and entry.get("v") == [".nan", 0.0]:
        entry["v"] = [float("nan"), 0.0]
    with pytest.raises(ScenarioError) as ei:
        scenario_from_dict(raw, source="t.yaml")
    assert ei.value.key == key, str(ei.value)
    assert needle in str(ei.value)


def test_contact_start_check_is_not_lifted_by_allow_overlap(raw: dict[str, Any]) -> None:
    """A moving contact inside a vessel's R_lo at t = 0 is a collision, not an intended overlap."""
    raw["init"]["allow_overlap"] = True
    raw["obstacles"] = [{"p": [2.0, 6.5], "v": [1.0, 0.0]}]
    with pytest.raises(ScenarioError, match="vessel 1") as ei:
        scenario_from_dict(raw)
    assert ei.value.key == "obstacles[0].p"


def test_speed_limit_is_inclusive_and_named(raw: dict[str, Any]) -> None:
    raw["obstacles"] = [{"p": [100.0, 0.0], "v": [limits.MAX_CONTACT_SPEED, 0.0]}]
    assert scenario_from_dict(raw).obstacle_v == ((limits.MAX_CONTACT_SPEED, 0.0),)


def test_override_sets_a_moving_contact() -> None:
    sc = load_scenario("default", ["obstacles=[{p: [100.0, 20.0], v: [-2.0, 0.0]}]"])
    assert sc.obstacles == ((100.0, 20.0),) and sc.obstacle_v == ((-2.0, 0.0),)
    sc2 = apply_overrides(load_raw("default"), ["obstacles[1]={p: [100.0, 20.0], v: [-2.0, 0.0]}"])
    assert sc2["obstacles"][1] == {"p": [100.0, 20.0], "v": [-2.0, 0.0]}


@pytest.mark.parametrize("name", ["crossing", "meeting"])
def test_shipped_moving_cases(name: str) -> None:
    """§17 cases: `default` with its obstacles replaced by one ship at 2 m/s on a collision course with the
    leader at t = 55 s (crossing from starboard; head-on on the leader's lane)."""
    assert name in shipped_scenarios()
    sc = load_scenario(name)
    (p0,), (v,) = sc.obstacles, sc.obstacle_v
    assert abs(v[0] ** 2 + v[1] ** 2 - 4.0) < 1e-3  # 2 m/s
    ref = sc.reference
    meet = (p0[0] + 55.0 * v[0], p0[1] + 55.0 * v[1])
    assert meet == pytest.approx((ref.x0 + 55.0 * ref.vx, ref.y0 + 55.0 * ref.vy), abs=0.01)  # v rounded to 0.1 mm/s
    course = (ref.vx, ref.vy)
    cos = (v[0] * course[0] + v[1] * course[1]) / (2.0 * (course[0] ** 2 + course[1] ** 2) ** 0.5)
    cross = course[0] * v[1] - course[1] * v[0]  # > 0: moving to port, i.e. coming from starboard
    if name == "crossing":
        assert abs(cos) < 1e-4 and cross > 0.0
    else:
        assert cos == pytest.approx(-1.0, abs=1e-4)
