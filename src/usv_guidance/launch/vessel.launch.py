"""One vessel's two nodes, as on that vessel's own computer: guidance and controller of vessel i.

    ros2 launch usv_guidance vessel.launch.py vessel:=2 params_dir:=DIR [mode:=lockstep|realtime]
        [namespace:=/usv2] [step_timeout:=30]

``DIR`` is written by ``usvf params SCENARIO --out DIR`` (``usv<i>_guidance.yaml``,
``usv<i>_controller.yaml``). The nodes run in ``namespace`` (default ``/usv<i>``); the plant and
the other vessels run elsewhere (another computer, ``ros2 run usv_sim plant_node``, ``usvf run``).
"""

from __future__ import annotations

from pathlib import Path

import yaml
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from usv_core import protocol as proto

ARGS = {
    "vessel": ("", "vessel number i (1-based)"),
    "params_dir": ("", "directory written by `usvf params SCENARIO --out DIR`"),
    "mode": (proto.LOCKSTEP, "lockstep | realtime"),
    "namespace": ("", "namespace of the two nodes (default /usv<i>)"),
    "step_timeout": ("", "lockstep step timeout, s (default: the nodes' 30 s)"),
}


def _node_params(path: Path) -> dict:
    """The parameters of a ``usvf params`` file, without its node key (so that a namespace or a
    remapped name still gets them; launch_ros passes them on as a params file of its own)."""
    doc = yaml.safe_load(path.read_text())
    (body,) = doc.values()
    return body["ros__parameters"]


def _vessel(context, *_args, **_kw):
    arg = {name: LaunchConfiguration(name).perform(context) for name in ARGS}
    try:
        i = int(arg["vessel"])
    except ValueError:
        raise ValueError(f"vessel: a vessel number >= 1, got {arg['vessel']!r}") from None
    if not arg["params_dir"]:
        raise ValueError("params_dir: required (write it with `usvf params SCENARIO --out DIR`)")
    params = Path(arg["params_dir"]).resolve()
    files = {kind: params / f"usv{i}_{kind}.yaml" for kind in ("guidance", "controller")}
    missing = [str(f) for f in files.values() if not f.is_file()]
    if missing:
        raise ValueError(f"vessel {i}: no {', '.join(missing)} (write them with `usvf params SCENARIO --out DIR`)")
    if arg["mode"] not in proto.MODES:
        raise ValueError(f"mode: one of {', '.join(proto.MODES)}, got {arg['mode']!r}")
    common: dict = {"mode": arg["mode"]}
    if arg["step_timeout"]:
        common["step_timeout"] = float(arg["step_timeout"])
    ns = (arg["namespace"] or proto.ns(i)).lstrip("/")
    return [Node(package=pkg, executable=exe, name=exe, namespace=ns, output="screen",
                 parameters=[_node_params(files[kind]), common])
            for pkg, exe, kind in (("usv_guidance", "guidance_node", "guidance"),
                                   ("usv_control", "controller_node", "controller"))]


def generate_launch_description() -> LaunchDescription:
    """Arguments and the vessel's nodes."""
    return LaunchDescription([*(DeclareLaunchArgument(n, default_value=d, description=t) for n, (d, t) in ARGS.items()),
                              OpaqueFunction(function=_vessel)])
