"""Scenario schema, loader and validation (spec §0, §3, §8, §8.1, §11)."""

from __future__ import annotations

import copy
import dataclasses
import math
import pickle
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

from usv_core.scenario import (Scenario, ScenarioError, SensingCfg, apply_overrides, dump_scenario,
                              load_raw, load_scenario, parse_override, resolve_scenario,
                              scenario_from_dict, scenario_to_dict, schema_keys, shipped_scenarios)

SPEC_SCENARIOS = Path(__file__).resolve().parents[4] / "shared" / "spec" / "scenarios"


@pytest.fixture(scope="module")
def default_raw() -> dict[str, Any]:
    """The shipped default scenario as a raw mapping (callers get their own deep copy below)."""
    return load_raw("default")


@pytest.fixture
def raw(default_raw: dict[str, Any]) -> dict[str, Any]:
    """A fresh, mutable copy of the default scenario mapping."""
    return copy.deepcopy(default_raw)


def with_n(raw: dict[str, Any], A: list[list[float]], a0: list[float]) -> dict[str, Any]:
    """The default scenario resized to ``N = len(a0)`` vessels with the given graph."""
    n = len(a0)
    out = copy.deepcopy(raw)
    v = out["vessels"]
    v["m_u"] = [12.9 * (i + 1) for i in range(n)]
    v["m_r"] = [1.38 * (i + 1) for i in range(n)]
    v["m_v"] = [16.9 * (i + 1) for i in range(n)]
    out["formation"]["base"] = [[-10.5 * i, 0.0] for i in range(n)]
    out["formation"]["amp"] = [[0.0, 0.0]] * n
    out["formation"]["div"] = [1.0] * n
    out["init"]["p"] = [[-10.5 * i, 3.0] for i in range(n)]
    out["graph"] = {"A": A, "a0": a0}
    return out


# ------------------------------------------------------------------------------------------------
# Shipped scenarios
# ------------------------------------------------------------------------------------------------

def test_shipped_scenarios_listed() -> None:
    shipped = shipped_scenarios()
    assert {"default", "paper"} <= set(shipped)
    for name, path in shipped.items():
        assert path.is_file() and path.stem == name


@pytest.mark.parametrize("name", ["default", "paper"])
def test_shipped_files_match_spec_copies(name: str) -> None:
    spec = SPEC_SCENARIOS / f"{name}.yaml"
    if not spec.is_file():
        pytest.skip("spec copies not available")
    shipped = shipped_scenarios()[name].read_text().splitlines(keepends=True)
    # the one addition: paper starts its vessels inside R_lo, which a scenario must declare (init.allow_overlap)
    added = [ln for ln in shipped if ln.strip().startswith("allow_overlap: true")]
    assert len(added) == (1 if name == "paper" else 0)
    assert "".join(ln for ln in shipped if ln not in added) == spec.read_text()


@pytest.mark.parametrize(("name", "K", "T", "B"), [("default", 16000, 160.0, 3), ("paper", 15000, 150.0, 2)])
def test_shipped_scenario_loads(name: str, K: int, T: float, B: int) -> None:
    sc = load_scenario(name)
    assert sc.name == name
    assert sc.N == 5 and sc.B == B
    assert sc.sim.T == T and sc.sim.n_sub == 2 and sc.sim.K == K
    assert sc.sim.t(K) == K * 0.01 and sc.sim.t(0) == 0.0
    assert [sc.graph.degree(i) for i in range(sc.N)] == [1, 2, 2, 1, 1]
    assert sc.graph.neighbors(0) == ()
    assert sc.graph.neighbors(1) == ((0, 1.0), (3, 1.0))
    assert sc.graph.neighbors(2) == ((0, 1.0), (4, 1.0))
    assert sc.graph.neighbors(3) == ((1, 1.0),)
    for i in range(sc.N):
        assert sc.init.psi0(i, sc.reference) == pytest.approx(math.atan2(1.12, 1.0), abs=1e-15)
    assert math.degrees(sc.init.psi0(0, sc.reference)) == pytest.approx(48.24, abs=0.01)
    vx, vy = sc.current.velocity
    assert (vx, vy) == pytest.approx((0.1 * math.cos(math.pi / 6), 0.1 * math.sin(math.pi / 6)))
    assert sc.sensing == SensingCfg() and sc.sensing.range is None
    assert isinstance(sc.vessels.m_u, tuple) and isinstance(sc.graph.A[0], tuple)
    assert all(isinstance(x, float) for row in sc.graph.A for x in row)


def test_paper_vs_default_values() -> None:
    d, p = load_scenario("default"), load_scenario("paper")
    assert p.control.tau_u_max is None and p.control.tau_r_max is None
    assert d.control.tau_u_max == 300.0 and d.control.tau_r_max == 60.0
    assert (p.apf.inside, d.apf.inside) == ("zero", "clamp")
    assert (p.control.sign, d.control.sign) == ("sgn", "sat")
    assert p.guidance.K == (0.1, 0.1) and d.guidance.K == (2.0, 2.0)
    assert not p.guidance.degree_normalize and d.guidance.degree_normalize
    assert p.obstacles == ((73.83, 86.99), (110.0, 116.76))


def test_scenario_is_frozen() -> None:
    sc = load_scenario("default")
    with pytest.raises(dataclasses.FrozenInstanceError):
        sc.apf.R_lo = 1.0  # type: ignore[misc]
    hash(sc)  # all-tuple contents: hashable


# ------------------------------------------------------------------------------------------------
# Round trip
# ------------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["default", "paper"])
def test_round_trip_dict(name: str) -> None:
    sc = load_scenario(name)
    d = scenario_to_dict(sc)
    assert list(d) == list(load_raw(name))  # same sections, file order; no `sensing` by default
    assert yaml.safe_load(yaml.safe_dump(d)) == d  # plain YAML-able types only
    assert scenario_from_dict(d) == sc


def test_round_trip_file(tmp_path: Path) -> None:
    sc = load_scenario("default", ["sensing.range=25", "init.psi_deg=[0, 10, 20, 30, 40.5]",
                                   "name=yes", "obstacles=[]"])
    assert sc.name == "yes" and sc.B == 0 and sc.sensing.range == 25.0
    path = tmp_path / "s.yaml"
    dump_scenario(sc, path)
    back = load_scenario(path)
    assert back == sc
    assert yaml.safe_load(path.read_text())["name"] == "yes"  # quoted: a YAML 1.1 reader agrees
    assert scenario_to_dict(back)["sensing"] == {"range": 25.0}


def test_dump_shipped_reloads(tmp_path: Path) -> None:
    for name in ("default", "paper"):
        sc = load_scenario(name)
        dump_scenario(sc, tmp_path / f"{name}.yaml")
        assert load_scenario(tmp_path / f"{name}.yaml") == sc


# ------------------------------------------------------------------------------------------------
# Overrides
# ------------------------------------------------------------------------------------------------

def test_parse_override() -> None:
    assert parse_override("guidance.K=[1,1]") == ("guidance.K", [1, 1])
    assert parse_override("control.tau_u_max=null") == ("control.tau_u_max", None)
    assert parse_override(" apf.eta_s = 1e5") == ("apf.eta_s", 1e5)  # YAML 1.2 float
    assert parse_override("name=a=b") == ("name", "a=b")
    assert parse_override("guidance.lead_comp=yes") == ("guidance.lead_comp", "yes")  # not a bool
    with pytest.raises(ScenarioError, match="KEY=VALUE") as ei:
        parse_override("guidance.K")
    assert ei.value.key == "guidance.K"
    with pytest.raises(ScenarioError, match="empty key"):
        parse_override("=1")
    with pytest.raises(ScenarioError, match="not valid YAML"):
        parse_override("guidance.K=[1,")


def test_overrides_apply(raw: dict[str, Any]) -> None:
    before = copy.deepcopy(raw)
    out = apply_overrides(raw, ["guidance.degree_normalize=false", "control.tau_u_max=null",
                                "graph.A=[[0,0,0,0,0],[1,0,0,0,0],[1,0,0,0,0],[0,1,0,0,0],[0,0,1,0,0]]",
                                "obstacles=[[-1.0, 30.0], [3, 4]]", "guidance.K[1]=0.5",
                                "obstacles[1][0]=7", "sensing.range=20"])
    assert raw == before  # deep copy, input untouched
    sc = scenario_from_dict(out)
    assert sc.guidance.degree_normalize is False
    assert sc.control.tau_u_max is None and sc.control.tau_r_max == 60.0
    assert sc.graph.A[1] == (1.0, 0.0, 0.0, 0.0, 0.0)
    assert [sc.graph.degree(i) for i in range(5)] == [1, 1, 1, 1, 1]
    assert sc.obstacles == ((-1.0, 30.0), (7.0, 4.0))
    assert sc.guidance.K == (2.0, 0.5)
    assert sc.sensing.range == 20.0


def test_overrides_later_wins_and_sections(raw: dict[str, Any]) -> None:
    out = apply_overrides(raw, ["apf.T_c=1", "apf.T_c=2", "sensing={range: null}"])
    sc = scenario_from_dict(out)
    assert sc.apf.T_c == 2.0 and sc.sensing.range is None


def test_load_scenario_with_overrides() -> None:
    sc = load_scenario("paper", ("guidance.K=[2, 2]", "sim.T=10", "metrics.ss_window=5"))
    assert sc.guidance.K == (2.0, 2.0) and sc.sim.K == 1000
    with pytest.raises(ScenarioError) as ei:
        load_scenario("paper", ("sim.T=-1",))
    assert ei.value.key == "sim.T" and ei.value.source == "paper.yaml"


@pytest.mark.parametrize(("override", "key", "fragment"), [
    ("guidance.gain=1", "guidance.gain", "keys of guidance:"),
    ("apf.R_low=1", "apf.R_low", "did you mean 'R_lo'"),
    ("controls.gamma1=1", "controls.gamma1", "did you mean 'control'"),
    ("apf.R_lo.x=1", "apf.R_lo.x", "no sub-keys"),
    ("name.x=1", "name.x", "no sub-keys"),
    ("sim[0]=1", "sim[0]", "is a section"),
    ("obstacles[3]=[1, 2]", "obstacles[3]", "index out of range"),
    ("guidance.K[2]=1", "guidance.K[2]", "index out of range"),
    ("apf.R_lo[0]=1", "apf.R_lo", "must be an existing list"),
    ("apf..R_lo=1", "apf..R_lo", "malformed key"),
])
def test_override_bad_key(raw: dict[str, Any], override: str, key: str, fragment: str) -> None:
    with pytest.raises(ScenarioError) as ei:
        apply_overrides(raw, [override])
    assert ei.value.key == key
    assert fragment in ei.value.message
    assert ei.value.source == "<override>"


def test_unknown_override_key_via_load() -> None:
    with pytest.raises(ScenarioError, match="unknown key") as ei:
        load_scenario("default", ["guidance.k=[1,1]"])
    assert ei.value.key == "guidance.k"


def test_schema_keys_cover_files(default_raw: dict[str, Any]) -> None:
    flat: list[str] = []
    for top, value in default_raw.items():
        flat.extend([f"{top}.{k}" for k in value] if isinstance(value, dict) else [top])
    keys = list(schema_keys())
    assert [k for k in keys if k in flat] == flat  # every key of the file, in file order
    # the rest are the optional keys: §15 escape keys of apf, the sensing and comms (§16) sections, sim.dt_guid
    assert {k for k in keys if k not in flat} >= {"sensing.range", "comms.loss", "comms.outages", "init.allow_overlap"}
    optional = ("apf.esc", "sensing.", "comms.", "init.allow_overlap", "sim.dt_guid")
    assert all(k.startswith(optional) for k in keys if k not in flat)


# ------------------------------------------------------------------------------------------------
# Resolution, files, YAML
# ------------------------------------------------------------------------------------------------

def test_resolve_scenario(tmp_path: Path) -> None:
    assert resolve_scenario("default") == shipped_scenarios()["default"]
    f = tmp_path / "mine.yaml"
    f.write_text(shipped_scenarios()["paper"].read_text())
    assert resolve_scenario(f) == f and resolve_scenario(str(f)) == f
    with pytest.raises(ScenarioError) as ei:
        resolve_scenario("nosuch")
    assert "default" in str(ei.value) and "paper" in str(ei.value)
    with pytest.raises(ScenarioError, match="directory"):
        resolve_scenario(tmp_path)
    sc = load_scenario(f)
    assert sc.name == "paper"


def test_file_errors(tmp_path: Path) -> None:
    dup = tmp_path / "dup.yaml"
    dup.write_text(shipped_scenarios()["paper"].read_text() + "name: \"again\"\n")
    with pytest.raises(ScenarioError, match="duplicate key 'name'") as ei:
        load_scenario(dup)
    assert ei.value.source == str(dup)
    bad = tmp_path / "bad.yaml"
    bad.write_text("sim: [1, 2\n")
    with pytest.raises(ScenarioError, match="invalid YAML"):
        load_scenario(bad)
    lst = tmp_path / "list.yaml"
    lst.write_text("[1, 2]\n")
    with pytest.raises(ScenarioError, match="mapping") as ei:
        load_scenario(lst)
    assert ei.value.key == ""


def test_yaml_12_scalars_and_safe_loader_untouched(tmp_path: Path) -> None:
    f = tmp_path / "s.yaml"
    text = shipped_scenarios()["default"].read_text()
    f.write_text(text.replace("eta_s: 100.0", "eta_s: 1e2").replace("R_ts: 5.0", "R_ts: 05"))
    sc = load_scenario(f)
    assert sc.apf.eta_s == 100.0 and sc.apf.R_ts == 5.0
    assert yaml.safe_load("a: yes\nb: 1e2") == {"a": True, "b": "1e2"}  # stock loader unchanged


def test_error_format_and_pickle() -> None:
    e = ScenarioError("must be < apf.R_hi (8.0), got 9.0", key="apf.R_lo", source="x.yaml")
    assert str(e) == "x.yaml: apf.R_lo: must be < apf.R_hi (8.0), got 9.0"
    assert isinstance(e, ValueError)
    back = pickle.loads(pickle.dumps(e))
    assert (back.key, back.source, back.message, str(back)) == (e.key, e.source, e.message, str(e))
    assert str(ScenarioError("bad", source="f.yaml")) == "f.yaml: bad"


# ------------------------------------------------------------------------------------------------
# Malformed scenarios: one case per rule, each checks .key and the range/shape in the message
# ------------------------------------------------------------------------------------------------

def _delete(section: str | None, key: str) -> Callable[[dict[str, Any]], None]:
    def f(d: dict[str, Any]) -> None:
        del (d if section is None else d[section])[key]
    return f


def _set(section: str | None, key: str, value: Any) -> Callable[[dict[str, Any]], None]:
    def f(d: dict[str, Any]) -> None:
        (d if section is None else d[section])[key] = value
    return f


BAD: list[tuple[str, Any, str, str]] = [
    # id, override string(s) or mutator, expected .key, fragment of the message
    # -- keys
    ("unknown-top", _set(None, "extra", 1), "extra", "unknown key (allowed at the top level"),
    ("unknown-section-key", _set("apf", "R_low", 1.0), "apf.R_low", "did you mean 'R_lo'"),
    ("missing-section", _delete(None, "quant"), "quant", "missing required key"),
    ("missing-key", _delete("control", "gamma1"), "control.gamma1", "missing required key"),
    ("missing-name", _delete(None, "name"), "name", "missing required key"),
    ("unknown-sensing-key", "sensing={radius: 3}", "sensing.radius", "unknown key"),
    ("missing-sensing-range", "sensing={}", "sensing.range", "missing required key"),
    ("section-not-mapping", "sim=[1, 2]", "sim", "must be a mapping with keys T, dt_plant, dt_ctrl"),
    # -- types
    ("name-not-string", "name=3", "name", "non-empty string"),
    ("name-empty", "name=''", "name", "non-empty string"),
    ("number-is-string", "sim.T=abc", "sim.T", "must be a finite number > 0, got 'abc'"),
    ("number-is-bool", "apf.R_hi=true", "apf.R_hi", "finite number > 0, got true (boolean)"),
    ("number-is-null", "reference.vx=null", "reference.vx", "must be a finite number, got null"),
    ("bool-is-yes", "guidance.lead_comp=yes", "guidance.lead_comp", "must be a boolean (true or false)"),
    ("bool-is-int", "current.known=1", "current.known", "must be a boolean (true or false), got 1"),
    ("bool-is-string", "control.use_dbar='true'", "control.use_dbar", "boolean"),
    # -- finiteness
    ("nan", "control.gamma1=.nan", "control.gamma1", "must be a finite number > 0, got nan"),
    ("inf", "apf.eta_s=.inf", "apf.eta_s", "finite number >= 0, got inf"),
    ("nan-unbounded", "reference.vx=.nan", "reference.vx", "must be a finite number, got nan"),
    ("neg-inf-in-list", "vessels.m_r[1]=-.inf", "vessels.m_r[1]", "finite number > 0, got -inf"),
    ("nan-in-pair", "init.p[2][1]=.nan", "init.p[2][1]", "finite number, got nan"),
    ("int-overflow", "sim.T=1" + "0" * 400, "sim.T", "finite number > 0, got inf"),
    ("nan-coefficient", "vessels.X_u=.nan", "vessels.X_u", "finite"),
    # -- lengths for N vessels
    ("m_u-empty", "vessels.m_u=[]", "vessels.m_u", "non-empty list of finite numbers > 0"),
    ("m_u-not-list", "vessels.m_u=12.9", "vessels.m_u", "non-empty list"),
    ("m_r-length", "vessels.m_r=[1, 2, 3, 4]", "vessels.m_r", "list of 5 finite numbers > 0 (N = len(vessels.m_u) = 5), got a list of 4"),  # noqa: E501
    ("m_v-length", "vessels.m_v=[1, 2, 3, 4, 5, 6]", "vessels.m_v", "list of 5"),
    ("base-length", "formation.base=[[0, 0]]", "formation.base", "list of 5 [x, y] pairs (N = len(vessels.m_u) = 5), got a list of 1"),  # noqa: E501
    ("amp-not-pair", "formation.amp[1]=[1, 0, 0]", "formation.amp[1]", "[x, y] pair of finite numbers, got a list of 3"),
    ("amp-not-list", "formation.amp[1]=1", "formation.amp[1]", "[x, y] pair"),
    ("div-length", "formation.div=[1, 32, 32, 16]", "formation.div", "list of 5 finite numbers > 0"),
    ("div-zero", "formation.div[3]=0", "formation.div[3]", "finite number > 0, got 0.0"),
    ("div-negative", "formation.div[1]=-32", "formation.div[1]", "finite number > 0, got -32.0"),
    ("init-p-length", "init.p=[[0, 0], [1, 1]]", "init.p", "list of 5 [x, y] pairs"),
    ("psi-list-length", "init.psi_deg=[1, 2]", "init.psi_deg", "list of 5 finite numbers"),
    ("psi-string", "init.psi_deg=north", "init.psi_deg", "null (course of the reference), a finite number or a list of 5"),
    ("psi-nan", "init.psi_deg=.nan", "init.psi_deg", "finite number, got nan"),
    ("A-cols", "graph.A=[[0,0,0,0],[1,0,0,0],[1,0,0,0],[0,1,0,0],[0,0,1,0]]", "graph.A", "must be 5x5 (N = len(vessels.m_u) = 5), got 5x4"),  # noqa: E501
    ("A-rows", "graph.A=[[0,0,0,0,0]]", "graph.A", "must be 5x5 (N = len(vessels.m_u) = 5), got 1x5"),
    ("A-ragged", "graph.A[2]=[1, 0, 0]", "graph.A", "got 5 rows of lengths [5, 5, 3, 5, 5]"),
    ("A-row-scalar", "graph.A[2]=1", "graph.A[2]", "row of 5 numbers"),
    ("a0-length", "graph.a0=[1, 0]", "graph.a0", "list of 5 finite numbers >= 0"),
    # -- graph entries
    ("A-negative", "graph.A[1][3]=-1", "graph.A[1][3]", "finite number >= 0, got -1.0"),
    ("A-diagonal", "graph.A[1][1]=1", "graph.A[1][1]", "must be 0 (no self-loops"),
    ("a0-negative", "graph.a0[0]=-1", "graph.a0[0]", "finite number >= 0"),
    ("graph-unreachable", "graph.A[3]=[0, 0, 0, 0, 0]", "graph", "unreachable vessel(s) (1-based): 4"),
    ("graph-no-root", "graph.a0=[0, 0, 0, 0, 0]", "graph", "(1-based): 1, 2, 3, 4, 5"),
    # -- APF bounds
    ("R_lo-eq-R_hi", "apf.R_lo=8", "apf.R_lo", "must be < apf.R_hi (8.0), got 8.0"),
    ("R_lo-gt-R_hi", "apf.R_lo=9", "apf.R_lo", "must be < apf.R_hi (8.0), got 9.0"),
    ("R_lo-negative", "apf.R_lo=-1", "apf.R_lo", ">= 0"),
    ("Ro_lo-ge-Ro_hi", "apf.Ro_lo=10", "apf.Ro_lo", "must be < apf.Ro_hi (10.0), got 10.0"),
    ("eps_b-negative", "apf.eps_b=-0.01", "apf.eps_b", "finite number >= 0"),
    ("eps_b-too-big", "apf.eps_b=3", "apf.eps_b", "must be < apf.R_hi - apf.R_lo (3.0)"),
    ("R_ts-negative", "apf.R_ts=-1", "apf.R_ts", ">= 0"),
    ("eta_s-negative", "apf.eta_s=-1", "apf.eta_s", ">= 0"),
    ("rho_min-zero", "apf.rho_min=0", "apf.rho_min", "> 0, got 0.0"),
    # the laws' own conditions (usv_guidance.apf.ApfParams), checked before anything runs
    ("eps_b-zero-clamp", "apf.eps_b=0", "apf.eps_b", "must be > 0 when apf.inside = 'clamp'"),
    ("Ro_lo-within-rho_min", "apf.Ro_lo=9.995", "apf.Ro_lo", "must be < apf.Ro_hi - apf.rho_min (9.99"),
    ("dg_floor-negative", "apf.dg_floor=-1", "apf.dg_floor", ">= 0"),
    ("T_c-zero", "apf.T_c=0", "apf.T_c", "> 0"),
    ("T_o-negative", "apf.T_o=-1", "apf.T_o", "> 0"),
    ("inside-enum", "apf.inside=Clamp", "apf.inside", "must be one of 'zero', 'clamp', got 'Clamp'"),
    # -- masses, sim
    ("m_u-zero", "vessels.m_u[0]=0", "vessels.m_u[0]", "finite number > 0, got 0.0"),
    ("m_r-negative", "vessels.m_r[2]=-1", "vessels.m_r[2]", "> 0"),
    ("m_v-zero", "vessels.m_v[4]=0", "vessels.m_v[4]", "> 0"),
    ("T-zero", "sim.T=0", "sim.T", "finite number > 0, got 0.0"),
    ("dt_plant-negative", "sim.dt_plant=-0.005", "sim.dt_plant", "> 0"),
    ("dt_ctrl-zero", "sim.dt_ctrl=0", "sim.dt_ctrl", "> 0"),
    ("dt-ratio", "sim.dt_ctrl=0.0125", "sim.dt_ctrl", "integer multiple (>= 1) of sim.dt_plant (0.005), got 0.0125"),
    ("dt-ratio-below-one", "sim.dt_ctrl=0.001", "sim.dt_ctrl", "integer multiple (>= 1) of sim.dt_plant"),
    ("T-ratio", "sim.T=160.005", "sim.T", "integer multiple (>= 1) of sim.dt_ctrl (0.01), got 160.005"),
    ("dt_guid-zero", "sim.dt_guid=0", "sim.dt_guid", "> 0"),
    ("dt_guid-ratio", "sim.dt_guid=0.025", "sim.dt_guid", "whole multiple (>= 1) of sim.dt_ctrl (0.01)"),
    ("dt_guid-below-ctrl", "sim.dt_guid=0.005", "sim.dt_guid", "whole multiple (>= 1) of sim.dt_ctrl"),
    ("dt_guid-with-comms", ["sim.dt_guid=0.05", "comms={}"], "sim.dt_guid", "not supported with a comms section"),
    # -- quantizer and actuator limits
    ("o_u-negative", "quant.o_u=-0.1", "quant.o_u", "must be a finite number > 0, got -0.1"),
    ("o_r-zero", "quant.o_r=0", "quant.o_r", "must be a finite number > 0, got 0.0"),
    ("tau_u_max-zero", "control.tau_u_max=0", "control.tau_u_max", "null or a finite number > 0"),
    ("tau_r_max-negative", "control.tau_r_max=-60", "control.tau_r_max", "null or a finite number > 0"),
    ("tau_u_max-off-grid", "control.tau_u_max=300.05", "control.tau_u_max", "multiple of quant.o_u (0.1)"),
    ("tau_r_max-off-grid", ["quant.o_r=0.7"], "control.tau_r_max", "multiple of quant.o_r (0.7)"),
    ("tau_u_max-string", "control.tau_u_max=big", "control.tau_u_max", "null or a finite number > 0"),
    # -- enums
    ("sway-enum", "guidance.sway_comp=inject", "guidance.sway_comp", "'injection', 'direct', 'none', 'paper'"),
    ("sway-not-string", "guidance.sway_comp=1", "guidance.sway_comp", "must be one of"),
    ("sign-enum", "control.sign=sign", "control.sign", "must be one of 'sgn', 'sat'"),
    # -- guidance
    ("u_min-ge-u_max", "guidance.u_min=2.5", "guidance.u_min", "must be < guidance.u_max (2.5), got 2.5"),
    ("r_max-zero", "guidance.r_max=0", "guidance.r_max", "> 0"),
    ("K-entry-zero", "guidance.K[1]=0", "guidance.K[1]", "finite number > 0, got 0.0"),
    ("K-length", "guidance.K=[1]", "guidance.K", "list of 2 finite numbers > 0"),
    ("delta0-zero", "guidance.delta0=0", "guidance.delta0", "> 0"),
    ("eps-negative", "guidance.eps=-1", "guidance.eps", "> 0"),
    ("T_f-zero", "guidance.T_f=0", "guidance.T_f", "> 0"),
    ("eps_v-zero", "guidance.eps_v=0", "guidance.eps_v", "> 0"),
    # -- control
    ("gamma1-zero", "control.gamma1=0", "control.gamma1", "> 0"),
    ("gamma2-negative", "control.gamma2=-3", "control.gamma2", "> 0"),
    ("gamma3-zero", "control.gamma3=0", "control.gamma3", "> 0"),
    ("gamma4-zero", "control.gamma4=0", "control.gamma4", "> 0"),
    ("sigma_a-negative", "control.sigma_a=-0.1", "control.sigma_a", ">= 0"),
    ("sigma_W-negative", "control.sigma_W=-0.1", "control.sigma_W", ">= 0"),
    ("alpha_min-zero", "control.alpha_min=0", "control.alpha_min", "finite number > 0"),
    ("alpha_max-lt-min", "control.alpha_max=0.1", "control.alpha_max", "must be >= control.alpha_min (0.2), got 0.1"),
    ("alpha0-above", "control.alpha0=5", "control.alpha0", "[control.alpha_min, control.alpha_max] = [0.2, 3.0], got 5.0"),
    ("alpha0-below", "control.alpha0=0.1", "control.alpha0", "= [0.2, 3.0], got 0.1"),
    ("phi_b-zero", "control.phi_b=0", "control.phi_b", "> 0"),
    ("I_max-zero", "control.I_max=0", "control.I_max", "> 0"),
    ("rho_u-zero", "control.rho_u=0", "control.rho_u", "> 0"),
    ("rho_r-negative", "control.rho_r=-1", "control.rho_r", "> 0"),
    ("l_u-negative", "control.l_u=-1", "control.l_u", ">= 0"),
    ("b_r-negative", "control.b_r=-0.5", "control.b_r", ">= 0"),
    ("eta_u-negative", "control.eta_u=-2", "control.eta_u", ">= 0"),
    # -- nn
    ("c_v-empty", "nn.c_v=[]", "nn.c_v", "non-empty list of finite numbers, got a list of 0"),
    ("c_r-scalar", "nn.c_r=5", "nn.c_r", "non-empty list"),
    ("c_u-nan", "nn.c_u[2]=.nan", "nn.c_u[2]", "finite"),
    ("w_u-zero", "nn.w_u=0", "nn.w_u", "> 0"),
    ("w_v-negative", "nn.w_v=-0.5", "nn.w_v", "> 0"),
    # -- metrics
    ("ss_window-zero", "metrics.ss_window=0", "metrics.ss_window", "> 0"),
    ("ss_window-gt-T", "metrics.ss_window=200", "metrics.ss_window", "must be <= sim.T (160.0), got 200.0"),
    ("conv_thresh-zero", "metrics.conv_thresh=0", "metrics.conv_thresh", "> 0"),
    ("conv_hold-negative", "metrics.conv_hold=-1", "metrics.conv_hold", "> 0"),
    # -- sensing, obstacles, other sections
    ("sensing-zero", "sensing.range=0", "sensing.range", "null or a finite number > 0, got 0.0"),
    ("sensing-negative", "sensing.range=-5", "sensing.range", "null or a finite number > 0"),
    ("sensing-string", "sensing.range=far", "sensing.range", "null or a finite number > 0"),
    ("obstacles-null", "obstacles=null", "obstacles", "list of [x, y] pairs (use [] for none)"),
    ("obstacles-not-pair", "obstacles=[[1, 2, 3]]", "obstacles[0]", "[x, y] pair"),
    ("obstacles-nan", "obstacles=[[1, .nan]]", "obstacles[0][1]", "finite number, got nan"),
    ("disturbance-negative", "disturbance.A_u=-1", "disturbance.A_u", ">= 0"),
    ("current-negative", "current.u_c=-0.1", "current.u_c", ">= 0"),
]


@pytest.mark.parametrize(("change", "key", "fragment"), [c[1:] for c in BAD], ids=[c[0] for c in BAD])
def test_malformed(raw: dict[str, Any], change: Any, key: str, fragment: str) -> None:
    if callable(change):
        change(raw)
        bad = raw
    else:
        bad = apply_overrides(raw, [change] if isinstance(change, str) else change)
    with pytest.raises(ScenarioError) as ei:
        scenario_from_dict(bad, source="bad.yaml")
    err = ei.value
    assert err.key == key, str(err)
    assert fragment in err.message, str(err)
    assert str(err) == f"bad.yaml: {key}: {err.message}"


def test_bad_cases_are_unique() -> None:
    assert len({c[0] for c in BAD}) == len(BAD)


def test_top_level_not_mapping() -> None:
    with pytest.raises(ScenarioError, match="must be a mapping") as ei:
        scenario_from_dict([1, 2])  # type: ignore[arg-type]
    assert ei.value.key == "" and ei.value.source == "<dict>"


# ------------------------------------------------------------------------------------------------
# Accepted variants
# ------------------------------------------------------------------------------------------------

def _get(sc: Scenario, path: str) -> Any:
    """The value at a dotted path with [i] indices, e.g. ``graph.A[1][3]``, of a Scenario."""
    obj: Any = sc
    for part in path.split("."):
        name, _, rest = part.partition("[")
        obj = getattr(obj, name)
        for idx in filter(None, rest.replace("]", "").split("[")) if rest else ():
            obj = obj[int(idx)]
    return obj


@pytest.mark.parametrize(("override", "path", "value"), [
    ("sensing.range=null", "sensing.range", None), ("sensing=null", "sensing.range", None),
    ("obstacles=[]", "obstacles", ()), ("init.psi_deg=45", "init.psi_deg", 45.0),
    ("init.psi_deg=[0, 1, 2, 3, 4]", "init.psi_deg", (0.0, 1.0, 2.0, 3.0, 4.0)),
    ("control.tau_u_max=300", "control.tau_u_max", 300.0),
    ("apf.inside=zero", "apf.inside", "zero"), ("apf.dg_floor=0", "apf.dg_floor", 0.0),
    ("control.sigma_W=0", "control.sigma_W", 0.0), ("apf.R_lo=0", "apf.R_lo", 0.0),
    ("formation.div[1]=32", "formation.div[1]", 32.0), ("control.alpha0=0.2", "control.alpha0", 0.2),
    ("control.alpha0=3", "control.alpha0", 3.0), ("metrics.ss_window=160", "metrics.ss_window", 160.0),
    ("sim.dt_plant=0.001", "sim.n_sub", 10), ("sim.dt_ctrl=0.005", "sim.dt_ctrl", 0.005),
    ("quant.o_u=0.3", "quant.o_u", 0.3), ("guidance.sway_comp=paper", "guidance.sway_comp", "paper"),
    ("current.known=TRUE", "current.known", True), ("graph.A[1][3]=0.5", "graph.A[1][3]", 0.5),
    ("apf.Ro_lo=9.98", "apf.Ro_lo", 9.98),
])
def test_accepted_variants(raw: dict[str, Any], override: str, path: str, value: Any) -> None:
    """Each accepted override lands, with its value, where the laws read it (and changes nothing else)."""
    base = scenario_from_dict(raw)
    sc = scenario_from_dict(apply_overrides(raw, [override]))
    got = _get(sc, path)
    assert got == value and type(got) is type(value), (override, got)
    assert sc != base or _get(base, path) == value


def test_eps_b_zero_accepted_without_clamp(raw: dict[str, Any]) -> None:
    """eps_b = 0 is refused only with inside = 'clamp' (the laws' condition)."""
    sc = scenario_from_dict(apply_overrides(raw, ["apf.inside=zero", "apf.eps_b=0"]))
    assert (sc.apf.inside, sc.apf.eps_b) == ("zero", 0.0)


def test_step_ratios_rounded() -> None:
    sc = load_scenario("default", ["sim.dt_plant=0.001", "sim.T=0.3", "metrics.ss_window=0.1"])
    assert sc.sim.n_sub == 10  # 0.01/0.001 = 9.999999999999998 in floating point
    assert sc.sim.K == 30  # 0.3/0.01 = 29.999999999999996


def test_psi0_scalar_and_list() -> None:
    sc = load_scenario("default", ["init.psi_deg=90"])
    assert sc.init.psi0(3, sc.reference) == pytest.approx(math.pi / 2)
    sc = load_scenario("default", ["init.psi_deg=[0, 90, 180, -90, 45]"])
    assert [sc.init.psi0(i, sc.reference) for i in range(5)] == pytest.approx(
        [0.0, math.pi / 2, math.pi, -math.pi / 2, math.pi / 4])
    assert sc.init.psi_deg == (0.0, 90.0, 180.0, -90.0, 45.0)


def test_ints_become_floats(raw: dict[str, Any]) -> None:
    sc = scenario_from_dict(apply_overrides(raw, ["sim.T=160", "guidance.K=[2, 2]"]))
    assert type(sc.sim.T) is float and type(sc.guidance.K[0]) is float
    assert type(sc.graph.a0[0]) is float


# ------------------------------------------------------------------------------------------------
# Any N
# ------------------------------------------------------------------------------------------------

def test_three_vessel_chain(raw: dict[str, Any]) -> None:
    # 0 -> 1 -> 2 -> 3 (1-based vessels): vessel i+1 listens to vessel i.
    A = [[0, 0, 0], [1, 0, 0], [0, 1, 0]]
    sc = scenario_from_dict(with_n(raw, A, [1, 0, 0]))
    assert sc.N == 3
    assert [sc.graph.degree(i) for i in range(3)] == [1, 1, 1]
    assert sc.graph.neighbors(2) == ((1, 1.0),)
    assert scenario_from_dict(scenario_to_dict(sc)) == sc


def test_seven_vessel_graph(raw: dict[str, Any]) -> None:
    # Leader 1 <- node 0; 2, 3 <- 1; 4 <-> 2 ... a tree with undirected follower pairs.
    n = 7
    A = [[0.0] * n for _ in range(n)]
    for i, j in [(1, 0), (2, 0), (3, 1), (1, 3), (4, 2), (2, 4), (5, 3), (6, 4), (6, 5)]:
        A[i][j] = 1.0
    A[5][3] = 0.5
    sc = scenario_from_dict(with_n(raw, A, [1, 0, 0, 0, 0, 0, 0]))
    assert sc.N == 7 and len(sc.graph.A) == 7
    assert [sc.graph.degree(i) for i in range(n)] == [1, 2, 2, 1, 1, 0.5, 2]
    assert sc.graph.neighbors(6) == ((4, 1.0), (5, 1.0))


def test_single_vessel(raw: dict[str, Any]) -> None:
    sc = scenario_from_dict(with_n(raw, [[0]], [1]))
    assert sc.N == 1 and sc.graph.degree(0) == 1.0


def test_unreachable_vessel_named(raw: dict[str, Any]) -> None:
    # Vessel 3 listens to no one.
    with pytest.raises(ScenarioError) as ei:
        scenario_from_dict(with_n(raw, [[0, 0, 0], [1, 0, 0], [0, 0, 0]], [1, 0, 0]))
    assert ei.value.key == "graph" and ei.value.message.endswith("(1-based): 3")


def test_unreachable_cycle_named(raw: dict[str, Any]) -> None:
    # Vessels 3 and 4 listen to each other only: both have degree > 0 but no path from node 0.
    A = [[0, 0, 0, 0], [1, 0, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0]]
    with pytest.raises(ScenarioError) as ei:
        scenario_from_dict(with_n(raw, A, [1, 0, 0, 0]))
    assert ei.value.key == "graph" and ei.value.message.endswith("(1-based): 3, 4")


def test_n_mismatch_follows_m_u(raw: dict[str, Any]) -> None:
    out = copy.deepcopy(raw)
    out["vessels"]["m_u"] = [12.9, 25.8, 38.7]
    with pytest.raises(ScenarioError) as ei:
        scenario_from_dict(out)
    assert ei.value.key == "vessels.m_r"
    assert "(N = len(vessels.m_u) = 3), got a list of 5" in ei.value.message


# ------------------------------------------------------------------------------------------------
# §15 escape keys
# ------------------------------------------------------------------------------------------------

def test_escape_keys_optional_and_written_only_when_set(raw: dict[str, Any]) -> None:
    """apf.escape and its keys default to spec §15's table; a default scenario writes none of them."""
    sc = scenario_from_dict(raw)
    assert (sc.apf.escape, sc.apf.esc_kappa_o, sc.apf.esc_gate_follower, sc.apf.esc_kappa_c) == ("none", 1.0, "stall", 2.0)
    assert "escape" not in scenario_to_dict(sc)["apf"]
    raw["apf"].update(escape="vortex", esc_gate_follower=None, esc_kappa_c=0.0)
    sc2 = scenario_from_dict(raw)
    d = scenario_to_dict(sc2)["apf"]
    assert (d["escape"], d["esc_gate_follower"], d["esc_kappa_c"]) == ("vortex", None, 0.0)
    assert scenario_from_dict({**raw, "apf": {**raw["apf"]}}) == sc2


@pytest.mark.parametrize(("key", "value", "match"), [
    ("escape", "spiral", "apf.escape"), ("esc_hyst", 0.0, "apf.esc_hyst"), ("esc_gate", "ahead", "apf.esc_gate"),
    ("esc_pair_gate", "course", "apf.esc_pair_gate"), ("esc_kappa_o", -1.0, "apf.esc_kappa_o"),
])
def test_escape_keys_validated(raw: dict[str, Any], key: str, value: Any, match: str) -> None:
    raw["apf"][key] = value
    with pytest.raises(ScenarioError, match=match):
        scenario_from_dict(raw)


def test_vortex_needs_unlimited_sensing(raw: dict[str, Any]) -> None:
    """The latch is kept per obstacle of the contacts list: a limited range (list changes) is rejected."""
    raw["apf"]["escape"] = "vortex"
    raw["sensing"] = {"range": 30.0}
    with pytest.raises(ScenarioError, match="apf.escape"):
        scenario_from_dict(raw)


def test_dt_guid_default_and_round_trip() -> None:
    """sim.dt_guid: omitted or equal to dt_ctrl is the same scenario (guidance every step); a multiple is
    kept, written back and read again."""
    base = load_scenario("default")
    assert base.sim.dt_guid is None and base.sim.guid_every == 1
    assert load_scenario("default", ["sim.dt_guid=0.01"]) == base
    sc = load_scenario("default", ["sim.dt_guid=0.1"])
    assert sc.sim.guid_every == 10 and sc.sim.dt_guid == 0.1
    d = scenario_to_dict(sc)
    assert d["sim"]["dt_guid"] == 0.1 and "dt_guid" not in scenario_to_dict(base)["sim"]
    assert scenario_from_dict(d) == sc
