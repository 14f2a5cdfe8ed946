"""Flat ROS 2 parameters <-> frozen parameter dataclasses (no rclpy import).

``usvf params`` encodes a law's parameter object into dotted parameter names (what a
``--params-file`` YAML nests), and a node decodes its declared parameters back into the same
object, so the nodes need no scenario loader. Encoding rules:

* nested dataclass ``apf: ApfParams`` -> ``apf.R_lo``, ``apf.R_hi``, ...;
* ``tuple[float, ...]`` -> a double array; ``tuple[Dataclass, ...]`` -> one array per leaf field
  (``neighbors.vessel_id``, ``neighbors.offset.bx``, ...), all of the same length;
* ``float | None`` -> a double, with ``-1.0`` meaning None (used for limits that are > 0 when set).

A missing array decodes as empty: ROS 2 parameter files cannot carry an empty list (``[]``
loads as an unset parameter), so writers drop empty arrays.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any, Mapping

#: The encoding of None for ``float | None`` fields.
NONE_FLOAT = -1.0

ParamValue = bool | int | float | str | list


def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _is_optional_float(tp: Any) -> bool:
    args = typing.get_args(tp)
    return (typing.get_origin(tp) in (typing.Union, types.UnionType)
            and set(args) == {float, type(None)})


def _elem_type(tp: Any) -> Any | None:
    """T for ``tuple[T, ...]`` (None otherwise)."""
    if typing.get_origin(tp) is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return args[0]
        if args and all(a is args[0] for a in args):
            return args[0]
    return None


def encode(obj: Any, prefix: str = "") -> dict[str, ParamValue]:
    """Flatten a parameter dataclass into dotted ROS 2 parameter names and values."""
    out: dict[str, ParamValue] = {}
    hints = _hints(type(obj))
    for f in dataclasses.fields(obj):
        name = prefix + f.name
        tp, val = hints[f.name], getattr(obj, f.name)
        elem = _elem_type(tp)
        if dataclasses.is_dataclass(tp):
            out.update(encode(val, name + "."))
        elif elem is not None and dataclasses.is_dataclass(elem):
            leaves: dict[str, list] = {}
            for key in _leaf_names(elem):
                leaves[key] = []
            for item in val:
                for key, v in encode(item).items():
                    leaves[key].append(v)
            for key, arr in leaves.items():
                out[f"{name}.{key}"] = arr
        elif elem is not None:
            out[name] = [elem(v) for v in val]
        elif _is_optional_float(tp):
            out[name] = NONE_FLOAT if val is None else float(val)
        elif tp in (bool, int, float, str):
            out[name] = tp(val)
        else:
            raise TypeError(f"{name}: cannot encode type {tp!r}")
    return out


def _leaf_names(cls: type) -> list[str]:
    names: list[str] = []
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        if dataclasses.is_dataclass(tp):
            names += [f"{f.name}.{n}" for n in _leaf_names(tp)]
        else:
            names.append(f.name)
    return names


def parameter_types(cls: type, prefix: str = "") -> dict[str, str]:
    """Every parameter name of ``cls`` with its ROS 2 type: bool, int, double, string, *_array."""
    out: dict[str, str] = {}
    scalar = {bool: "bool", int: "integer", float: "double", str: "string"}
    hints = _hints(cls)
    for f in dataclasses.fields(cls):
        name, tp = prefix + f.name, hints[f.name]
        elem = _elem_type(tp)
        if dataclasses.is_dataclass(tp):
            out.update(parameter_types(tp, name + "."))
        elif elem is not None and dataclasses.is_dataclass(elem):
            for key, t in parameter_types(elem).items():
                out[f"{name}.{key}"] = t + "_array"
        elif elem is not None:
            out[name] = scalar[elem] + "_array"
        elif _is_optional_float(tp):
            out[name] = "double"
        else:
            out[name] = scalar[tp]
    return out


def decode(cls: type, params: Mapping[str, Any], prefix: str = "") -> Any:
    """Rebuild a parameter dataclass from dotted parameters (missing scalar -> KeyError naming it)."""
    hints = _hints(cls)
    kw: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        name, tp = prefix + f.name, hints[f.name]
        elem = _elem_type(tp)
        if dataclasses.is_dataclass(tp):
            kw[f.name] = decode(tp, params, name + ".")
        elif elem is not None and dataclasses.is_dataclass(elem):
            cols = {key: list(params.get(f"{name}.{key}", ())) for key in _leaf_names(elem)}
            lengths = {len(v) for v in cols.values()}
            if len(lengths) > 1:
                raise ValueError(f"{name}.*: arrays must have equal length, got "
                                 + ", ".join(f"{k}={len(v)}" for k, v in cols.items()))
            n = lengths.pop() if lengths else 0
            kw[f.name] = tuple(decode(elem, {k: v[m] for k, v in cols.items()}) for m in range(n))
        elif elem is not None:
            kw[f.name] = tuple(elem(v) for v in params.get(name, ()))
        elif _is_optional_float(tp):
            v = float(_get(params, name))
            kw[f.name] = None if v < 0 else v
        else:
            kw[f.name] = tp(_get(params, name))
    return cls(**kw)


def _get(params: Mapping[str, Any], name: str) -> Any:
    try:
        return params[name]
    except KeyError:
        raise KeyError(f"parameter {name!r} is missing") from None


def nest(flat: Mapping[str, ParamValue]) -> dict[str, Any]:
    """Dotted names -> nested mapping (the layout of a ``--params-file`` YAML)."""
    root: dict[str, Any] = {}
    for key, val in flat.items():
        node = root
        parts = key.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = val
    return root
