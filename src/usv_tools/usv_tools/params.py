"""``usvf params``: one ROS 2 ``--params-file`` YAML per node, from a validated scenario."""

from __future__ import annotations

import json
from pathlib import Path

import yaml

from usv_core.paramcodec import encode, nest

from usv_sim import fleet
from usv_core.atomic import write_text
from usv_core.scenario import Scenario, comms_to_dict, dump_scenario


def comms_parameter(sc: Scenario) -> str:
    """§16: the scenario's ``comms`` section as one JSON string parameter ("" = ideal links)."""
    return "" if sc.comms is None else json.dumps(comms_to_dict(sc.comms), sort_keys=True)


def guidance_node_parameters(sc: Scenario, i: int) -> dict:
    """Flat parameters of vessel index i's guidance node (GuidanceParams plus node settings)."""
    # the §15 course slots are empty unless apf.escape = "vortex": left out, a node reads them back as
    # empty (declared without a value); an empty override of them arrives as a BYTE_ARRAY
    flat = {k: v for k, v in encode(fleet.guidance_params(sc, i)).items()
            if not (k.startswith("course_slots.") and v == [])}
    flat["num_vessels"] = sc.N
    flat["sensing_range"] = -1.0 if sc.sensing.range is None else float(sc.sensing.range)
    if sc.comms is not None:
        flat["comms"] = comms_parameter(sc)
    return flat


def controller_node_parameters(sc: Scenario, i: int) -> dict:
    """Flat parameters of vessel index i's controller node (ControllerParams plus node settings)."""
    flat = encode(fleet.controller_params(sc, i))
    flat["num_vessels"] = sc.N
    hp = fleet.hold_params(sc)  # (F2) guidance every guid_every control steps (sim.dt_guid)
    flat["guid_every"] = hp.every
    flat["T_f"] = float(hp.T_f)
    if sc.comms is not None:
        flat["comms"] = comms_parameter(sc)
    return flat


def node_names(sc: Scenario) -> list[tuple[str, str]]:
    """(fully-qualified node name, params file name) of every node of the system."""
    names = [("/plant_node", "plant.yaml")]
    for i in range(sc.N):
        names.append((f"/usv{i + 1}/guidance_node", f"usv{i + 1}_guidance.yaml"))
        names.append((f"/usv{i + 1}/controller_node", f"usv{i + 1}_controller.yaml"))
    return names


def _write_yaml(path: Path, node: str, flat: dict) -> Path:
    # an empty list would load as an unset parameter: leave it out (decodes as empty)
    doc = {node: {"ros__parameters": nest({k: v for k, v in flat.items() if v != []})}}
    return write_text(path, yaml.safe_dump(doc, sort_keys=False, default_flow_style=None))


def write_params(sc: Scenario, out: Path) -> list[Path]:
    """Write scenario.yaml, plant.yaml and usv<i>_{guidance,controller}.yaml into ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    scen_path = out / "scenario.yaml"
    dump_scenario(sc, scen_path)
    paths = [scen_path, _write_yaml(out / "plant.yaml", "/plant_node",
                                    {"scenario_file": str(scen_path.resolve())})]
    for i in range(sc.N):
        paths.append(_write_yaml(out / f"usv{i + 1}_guidance.yaml", f"/usv{i + 1}/guidance_node",
                                 guidance_node_parameters(sc, i)))
        paths.append(_write_yaml(out / f"usv{i + 1}_controller.yaml", f"/usv{i + 1}/controller_node",
                                 controller_node_parameters(sc, i)))
    return paths
