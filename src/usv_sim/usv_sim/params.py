"""``usvf params``: one ROS 2 ``--params-file`` YAML per node, from a validated scenario."""

from __future__ import annotations

from pathlib import Path

import yaml

from usv_guidance.paramcodec import encode, nest

from . import fleet
from .atomic import write_text
from .scenario import Scenario, dump_scenario


def guidance_node_parameters(sc: Scenario, i: int) -> dict:
    """Flat parameters of vessel index i's guidance node (GuidanceParams plus node settings)."""
    flat = encode(fleet.guidance_params(sc, i))
    flat["num_vessels"] = sc.N
    flat["sensing_range"] = -1.0 if sc.sensing.range is None else float(sc.sensing.range)
    return flat


def controller_node_parameters(sc: Scenario, i: int) -> dict:
    """Flat parameters of vessel index i's controller node (ControllerParams plus node settings)."""
    flat = encode(fleet.controller_params(sc, i))
    flat["num_vessels"] = sc.N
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
