"""The whole fleet: plant, every vessel's guidance and controller node, the recorder (docs/PROTOCOL.md).

    ros2 launch usv_sim fleet.launch.py scenario:=default mode:=lockstep|realtime [record:=true]
        [out:=DIR] [params_dir:=DIR] [set:="sim.T=20 metrics.ss_window=5"] [step_timeout:=30] [namespace:=/fleet_b]

One process per node, as ``usvf run --isolation process`` starts them: ``/plant_node``,
``/usv<i>/guidance_node`` and ``/usv<i>/controller_node`` for i = 1..N (N from the scenario), each
with the params file ``usvf params`` writes (into ``params_dir``, default ``OUT/params``), and with
``record:=true`` the recorder ``/usvf_recorder`` (``ros2 run usv_tools recorder``) writing the bag
``OUT/bag``, which ``usvf analyze OUT/bag`` turns into the metrics of ``usvf sim``. The launch ends
when the recorder has the whole run (record:=true) or when the plant ends (record:=false).

This file sits at the orchestration layer (like ``usvf run``): it uses usv_tools (params writer,
recorder), which depends on usv_sim, so usv_sim's package.xml cannot name it (a cycle).
"""

from __future__ import annotations

import shlex
import time
from pathlib import Path

import yaml
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, EmitEvent, LogInfo, OpaqueFunction, RegisterEventHandler
from launch.event_handlers import OnProcessExit
from launch.events import Shutdown
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from usv_core import protocol as proto
from usv_core.scenario import load_scenario
from usv_tools.params import write_params

ARGS = {
    "scenario": ("default", "scenario name (default, paper) or YAML file"),
    "mode": (proto.LOCKSTEP, "lockstep | realtime"),
    "record": ("true", "start the recorder (true | false)"),
    "out": ("", "run directory (bag in OUT/bag, params in OUT/params); default bags/launch_<scenario>_<UTC time>"),
    "params_dir": ("", "directory written by `usvf params` (default: written into OUT/params)"),
    "set": ("", "scenario overrides KEY=VALUE, separated by spaces (as usvf --set)"),
    "step_timeout": ("", "lockstep step timeout of every node, s (default: the nodes' 30 s)"),
    "namespace": ("", "fleet namespace: the plant in it, vessel i in NAMESPACE/usv<i> (default /; "
                      "another namespace runs a second fleet beside the first, record:=false)"),
}


def _node_params(path: Path) -> dict:
    """The parameters of a ``usvf params`` file, without its node key (so that a namespace or a
    remapped name still gets them; launch_ros passes them on as a params file of its own)."""
    doc = yaml.safe_load(path.read_text())
    (body,) = doc.values()
    return body["ros__parameters"]


def _truthy(text: str) -> bool:
    if text.lower() in ("true", "1", "yes", "on"):
        return True
    if text.lower() in ("false", "0", "no", "off"):
        return False
    raise ValueError(f"record: true or false, got {text!r}")


def _fleet(context, *_args, **_kw):
    arg = {name: LaunchConfiguration(name).perform(context) for name in ARGS}
    mode = arg["mode"]
    if mode not in proto.MODES:
        raise ValueError(f"mode: one of {', '.join(proto.MODES)}, got {mode!r}")
    record = _truthy(arg["record"])
    fleet_ns = "/" + arg["namespace"].strip("/")
    if record and fleet_ns != "/":
        raise ValueError("record:=true records the names of the default namespace: use namespace:= with record:=false")
    sc = load_scenario(arg["scenario"], shlex.split(arg["set"]))
    out = Path(arg["out"] or f"bags/launch_{sc.name}_{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}").resolve()
    params = Path(arg["params_dir"]).resolve() if arg["params_dir"] else out / "params"
    if not arg["params_dir"]:
        write_params(sc, params)
    common: dict = {"mode": mode}
    if arg["step_timeout"]:
        common["step_timeout"] = float(arg["step_timeout"])
    plant = Node(package="usv_sim", executable="plant_node", name=proto.PLANT_NODE, namespace=fleet_ns, output="screen",
                 parameters=[_node_params(params / "plant.yaml"), {**common, "recorder": record}])
    actions: list = [LogInfo(msg=f"fleet of {sc.N} vessels, scenario {sc.name!r}, {mode}; params {params}"
                              + (f"; bag {out / 'bag'}" if record else ""))]
    actions.append(plant)
    for i in range(1, sc.N + 1):
        for pkg, exe, kind in (("usv_guidance", "guidance_node", "guidance"),
                               ("usv_control", "controller_node", "controller")):
            actions.append(Node(package=pkg, executable=exe, name=exe, namespace=proto.ns(i, fleet_ns),
                                output="screen", parameters=[_node_params(params / f"usv{i}_{kind}.yaml"), common]))
    ender = plant
    if record:
        out.mkdir(parents=True, exist_ok=True)
        ender = Node(package="usv_tools", executable="recorder", output="screen",
                     parameters=[{"out": str(out / "bag"), "scenario_file": str(params / "scenario.yaml"),
                                  "mode": mode}])
        actions.append(ender)
    actions.append(RegisterEventHandler(OnProcessExit(target_action=ender, on_exit=[
        LogInfo(msg="the run is over: shutting the fleet down"), EmitEvent(event=Shutdown(reason="run over"))])))
    return actions


def generate_launch_description() -> LaunchDescription:
    """Arguments and the fleet (built when the arguments are known)."""
    return LaunchDescription([*(DeclareLaunchArgument(n, default_value=d, description=t) for n, (d, t) in ARGS.items()),
                              OpaqueFunction(function=_fleet)])
