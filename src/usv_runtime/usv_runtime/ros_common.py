"""The rclpy side of the protocol: QoS profiles (from :mod:`usv_core.protocol`), parameter declaration.

Imported by the nodes of usv_guidance, usv_control and usv_sim and by the tools; imports rclpy,
the pure laws never import this module. Names of topics, nodes and modes live in
:mod:`usv_core.protocol`; see docs/PROTOCOL.md.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from usv_core import protocol as proto
from usv_core.paramcodec import decode, parameter_types


def qos_profile(spec: proto.QosSpec) -> QoSProfile:
    """The rclpy profile of a protocol :class:`~usv_core.protocol.QosSpec` (KEEP_LAST history)."""
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=spec.depth,
        reliability=ReliabilityPolicy.RELIABLE if spec.reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if spec.transient_local else DurabilityPolicy.VOLATILE)


def data_qos(mode: str) -> QoSProfile:
    """rclpy profile of :func:`usv_core.protocol.data_qos`."""
    return qos_profile(proto.data_qos(mode))


def broadcast_qos(mode: str, radio: str = "reliable") -> QoSProfile:
    """rclpy profile of :func:`usv_core.protocol.broadcast_qos`."""
    return qos_profile(proto.broadcast_qos(mode, radio))


def latched_qos() -> QoSProfile:
    """rclpy profile of :func:`usv_core.protocol.latched_qos`."""
    return qos_profile(proto.latched_qos())


def progress_qos() -> QoSProfile:
    """rclpy profile of :func:`usv_core.protocol.progress_qos`."""
    return qos_profile(proto.progress_qos())


def event_qos() -> QoSProfile:
    """rclpy profile of :func:`usv_core.protocol.event_qos`."""
    return qos_profile(proto.event_qos())


def clock_qos() -> QoSProfile:
    """rclpy profile of :func:`usv_core.protocol.clock_qos`."""
    return qos_profile(proto.clock_qos())


# ---- parameters ---------------------------------------------------------------------------------
_ROS_TYPES = {
    "bool": ParameterType.PARAMETER_BOOL, "integer": ParameterType.PARAMETER_INTEGER,
    "double": ParameterType.PARAMETER_DOUBLE, "string": ParameterType.PARAMETER_STRING,
    "bool_array": ParameterType.PARAMETER_BOOL_ARRAY, "integer_array": ParameterType.PARAMETER_INTEGER_ARRAY,
    "double_array": ParameterType.PARAMETER_DOUBLE_ARRAY, "string_array": ParameterType.PARAMETER_STRING_ARRAY,
}
#: rclpy's Parameter.Type of each paramcodec type name.
PARAMETER_TYPES = {
    "bool": Parameter.Type.BOOL, "integer": Parameter.Type.INTEGER, "double": Parameter.Type.DOUBLE,
    "string": Parameter.Type.STRING, "bool_array": Parameter.Type.BOOL_ARRAY,
    "integer_array": Parameter.Type.INTEGER_ARRAY, "double_array": Parameter.Type.DOUBLE_ARRAY,
    "string_array": Parameter.Type.STRING_ARRAY,
}


@dataclass(frozen=True)
class ParamDoc:
    """What ``ros2 param describe`` shows of a law parameter: meaning, unit, allowed range.

    ``lo``/``hi`` become the descriptor's FloatingPointRange / IntegerRange (scalars only; an
    array parameter gets its unit and meaning). The range is the set the law's dataclass
    accepts, so a range never refuses a value the law takes.
    """

    meaning: str
    unit: str = ""
    lo: float | None = None
    hi: float | None = None

    def text(self) -> str:
        """The descriptor's description: meaning and unit."""
        return f"{self.meaning} [{self.unit}]" if self.unit else self.meaning


def descriptor(name: str, type_name: str, description: str = "", *, lo: float | None = None,
               hi: float | None = None, read_only: bool = True) -> ParameterDescriptor:
    """A ParameterDescriptor with type, description and (for numbers) the allowed range."""
    d = ParameterDescriptor(name=name, type=_ROS_TYPES[type_name], description=description, read_only=read_only)
    if lo is not None or hi is not None:
        if type_name == "integer":
            d.integer_range = [IntegerRange(from_value=int(lo if lo is not None else -2**63),
                                            to_value=int(hi if hi is not None else 2**63 - 1), step=0)]
        elif type_name == "double":
            d.floating_point_range = [FloatingPointRange(from_value=float(lo if lo is not None else -math.inf),
                                                         to_value=float(hi if hi is not None else math.inf),
                                                         step=0.0)]
    return d


class ParameterError(ValueError):
    """A node parameter is missing or out of range; the message names it and the allowed range."""


def missing_text(name: str, type_name: str, description: str) -> str:
    """The one wording of a missing parameter: ``parameter 'NAME' (TYPE) is required: MEANING``."""
    return f"parameter {name!r} ({type_name}) is required: {description}"


def declare_dataclass_parameters(node: Node, cls: type, *, prefix: str = "",
                                 docs: Mapping[str, ParamDoc] | None = None) -> dict[str, Any]:
    """Declare one read-only parameter per field of ``cls`` (paramcodec names); return their values.

    ``docs``: the meaning, unit and range of each parameter (descriptor description and
    FloatingPointRange/IntegerRange). Arrays that a params file cannot carry when empty are
    declared with their type and no value and read back as empty. Every missing scalar and
    every refused value is named in one :class:`ParameterError`.
    """
    values: dict[str, Any] = {}
    docs = docs or {}
    missing: list[str] = []
    refused: list[str] = []
    for name, tname in parameter_types(cls, prefix).items():
        doc = docs.get(name)
        text = doc.text() if doc is not None else f"{cls.__name__} field {name}"
        scalar = not tname.endswith("_array")
        desc = descriptor(name, tname, text, lo=doc.lo if doc is not None and scalar else None,
                          hi=doc.hi if doc is not None and scalar else None)
        try:
            param = node.declare_parameter(name, PARAMETER_TYPES[tname], desc)
        except ParameterException as exc:
            refused.append(f"{name!r}: {exc}")
            continue
        if param.type_ == Parameter.Type.NOT_SET:
            if not scalar:
                values[name] = []
                continue
            missing.append(missing_text(name, tname, text))
            continue
        values[name] = param.value
    problems: list[str] = []
    if missing:
        hint = "write them with `usvf params SCENARIO --out DIR` and pass --params-file"
        problems.append("; ".join(missing) + (f" ({len(missing)} missing; {hint})" if len(missing) > 1 else f" ({hint})"))
    if refused:
        problems.append(f"{len(refused)} parameter(s) refused: " + "; ".join(refused))
    if problems:
        raise ParameterError(f"{node.get_fully_qualified_name()}: " + "; ".join(problems))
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
