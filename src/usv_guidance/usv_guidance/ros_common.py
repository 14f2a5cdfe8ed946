"""What every node of the system shares: topic names, QoS profiles, parameter declaration.

Imported by the nodes of usv_guidance, usv_control and usv_sim (dependency order
usv_guidance <- usv_control <- usv_sim). Imports rclpy; the pure laws never import this module.
See docs/PROTOCOL.md for the protocol these names and profiles implement.
"""

from __future__ import annotations

import math
import time
from typing import Any, Iterable, Mapping

from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.parameter import Parameter
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from .paramcodec import decode, parameter_types

#: Modes of the system (docs/PROTOCOL.md).
LOCKSTEP = "lockstep"
REALTIME = "realtime"
MODES = (LOCKSTEP, REALTIME)

#: History depth of every data topic: covers the recorder's allowed lag (RECORDER_WINDOW steps).
DATA_DEPTH = 1000
#: In lockstep the plant publishes state k only when the recorder holds every input of k - WINDOW.
RECORDER_WINDOW = 200

# ---- topic names -------------------------------------------------------------------------------
CLOCK = "/clock"
REFERENCE = "/formation_reference"
OBSTACLES = "/obstacles"
EVENTS = "/usvf/events"
SCENARIO = "/usvf/scenario"
RECORDER_PROGRESS = "/usvf/recorder_progress"
MARKERS = "/usvf/markers"


def ns(i: int) -> str:
    """Namespace of vessel i (1-based)."""
    return f"/usv{i}"


def state_topic(i: int) -> str:
    """VesselState of vessel i, published by the plant."""
    return f"/usv{i}/state"


def odom_topic(i: int) -> str:
    """nav_msgs/Odometry of vessel i, published by the plant (for ROS tools and Foxglove)."""
    return f"/usv{i}/odom"


def path_topic(i: int) -> str:
    """nav_msgs/Path of vessel i at a low rate, published by the plant."""
    return f"/usv{i}/path"


def contacts_topic(i: int) -> str:
    """Contacts sensed by vessel i, published by the plant."""
    return f"/usv{i}/contacts"


def broadcast_topic(i: int) -> str:
    """NeighborBroadcast of vessel i, published by its guidance node (G2)."""
    return f"/usv{i}/broadcast"


def command_topic(i: int) -> str:
    """GuidanceCommand of vessel i, published by its guidance node."""
    return f"/usv{i}/guidance_cmd"


def input_topic(i: int) -> str:
    """QuantizedInput of vessel i, published by its controller node (Q1)."""
    return f"/usv{i}/quantized_input"


def diagnostics_topic(i: int) -> str:
    """ControllerDiagnostics of vessel i, published by its controller node."""
    return f"/usv{i}/controller_diag"


# ---- QoS -----------------------------------------------------------------------------------------
def data_qos(mode: str) -> QoSProfile:
    """Every per-step data topic: reliable, deep history; transient-local in lockstep (no start-up loss)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=DATA_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if mode == LOCKSTEP else DurabilityPolicy.VOLATILE)


def latched_qos() -> QoSProfile:
    """Published once, kept for late joiners (obstacles, scenario text)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def event_qos() -> QoSProfile:
    """Run events and recorder progress: reliable, transient-local (a FATAL published before a
    subscriber matched, e.g. the orchestrator's monitor, still reaches it)."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def clock_qos() -> QoSProfile:
    """/clock: reliable, deep history (the recorder may lag RECORDER_WINDOW steps); compatible with
    rclpy's best-effort TimeSource subscription."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=DATA_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


# ---- parameters ---------------------------------------------------------------------------------
_ROS_TYPES = {
    "bool": ParameterType.PARAMETER_BOOL, "integer": ParameterType.PARAMETER_INTEGER,
    "double": ParameterType.PARAMETER_DOUBLE, "string": ParameterType.PARAMETER_STRING,
    "bool_array": ParameterType.PARAMETER_BOOL_ARRAY, "integer_array": ParameterType.PARAMETER_INTEGER_ARRAY,
    "double_array": ParameterType.PARAMETER_DOUBLE_ARRAY, "string_array": ParameterType.PARAMETER_STRING_ARRAY,
}
_PY_TYPES = {
    "bool": Parameter.Type.BOOL, "integer": Parameter.Type.INTEGER, "double": Parameter.Type.DOUBLE,
    "string": Parameter.Type.STRING, "bool_array": Parameter.Type.BOOL_ARRAY,
    "integer_array": Parameter.Type.INTEGER_ARRAY, "double_array": Parameter.Type.DOUBLE_ARRAY,
    "string_array": Parameter.Type.STRING_ARRAY,
}


def descriptor(name: str, type_name: str, description: str = "", *, lo: float | None = None,
               hi: float | None = None, read_only: bool = True) -> ParameterDescriptor:
    """A ParameterDescriptor with type, description and (for numbers) the allowed range."""
    d = ParameterDescriptor(name=name, type=_ROS_TYPES[type_name], description=description, read_only=read_only)
    if lo is not None or hi is not None:
        if type_name == "integer":
            d.integer_range = [IntegerRange(from_value=int(lo if lo is not None else -2**63),
                                            to_value=int(hi if hi is not None else 2**63 - 1), step=0)]
        elif type_name == "double":
            d.floating_point_range = [FloatingPointRange(from_value=float(lo if lo is not None else -1e308),
                                                         to_value=float(hi if hi is not None else 1e308),
                                                         step=0.0)]
    return d


class ParameterError(ValueError):
    """A node parameter is missing or out of range; the message names it and the allowed range."""


def declare_dataclass_parameters(node: Node, cls: type, *, prefix: str = "",
                                 descriptions: Mapping[str, str] | None = None) -> dict[str, Any]:
    """Declare one read-only parameter per field of ``cls`` (paramcodec names); return their values.

    Arrays that a params file cannot carry when empty are declared with their type and no value
    and read back as empty. A missing scalar raises :class:`ParameterError` naming it.
    """
    values: dict[str, Any] = {}
    descriptions = descriptions or {}
    for name, tname in parameter_types(cls, prefix).items():
        desc = descriptor(name, tname, descriptions.get(name, f"{cls.__name__} field {name}"))
        param = node.declare_parameter(name, _PY_TYPES[tname], desc)
        if param.type_ == Parameter.Type.NOT_SET:
            if tname.endswith("_array"):
                values[name] = []
                continue
            raise ParameterError(f"{node.get_fully_qualified_name()}: parameter {name!r} ({tname}) is required "
                                 f"(write it with `usvf params SCENARIO --out DIR` and pass --params-file)")
        values[name] = param.value
    return values


def parameters_to_dataclass(node: Node, cls: type, values: Mapping[str, Any]) -> Any:
    """Decode declared values into ``cls``; a ValueError of its validation becomes a ParameterError."""
    try:
        return decode(cls, values)
    except (ValueError, KeyError, TypeError) as exc:
        raise ParameterError(f"{node.get_fully_qualified_name()}: invalid parameters: {exc}") from exc


def all_finite(values: Iterable[float]) -> bool:
    """True when every value is a finite float (bad data on the wire is never propagated)."""
    return all(math.isfinite(v) for v in values)


def wait_all_acked(publishers: Iterable[Any], timeout_s: float = 5.0) -> bool:
    """Block until every reliable publisher's samples are acknowledged (before a process exits).

    One deadline for all of them; a destroyed publisher has nothing to wait for."""
    deadline = time.monotonic() + timeout_s
    ok = True
    for pub in list(publishers):
        left = max(0.0, deadline - time.monotonic())
        try:
            ok = pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))) and ok
        except Exception:  # noqa: BLE001 - a destroyed publisher
            pass
    return ok
