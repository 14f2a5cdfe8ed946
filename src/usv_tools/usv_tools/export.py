"""``usvf export``: one CSV file per topic of a bag, every message type, exact values.

Messages are decoded with the ``ros2msg`` schemas stored in the bag itself (no ROS, no installed
message packages needed). Layout of ``DIR/<file>.csv`` (``<file>`` = the topic without its
leading ``/``, other ``/`` as ``_``: ``/usv1/state`` -> ``usv1_state.csv``; a clash gets ``_2``, ...):

* a header row; the first column ``log_time_s`` is the MCAP log time in seconds, written as an
  exact decimal ``SEC.NNNNNNNNN`` (nanoseconds kept: ``Decimal(x) * 10**9`` is the integer log time);
* one column per primitive field, nested fields dotted (``header.stamp.sec``,
  ``pose.pose.position.x``); fixed-size arrays one column per element (``e.0``, ``e.1``;
  ``pose.covariance.35``; arrays of messages ``poses.0.x`` ...);
* variable-length and bounded arrays in one column as JSON (a list of numbers, strings or bools,
  or of objects ``{"field": value, ...}`` for messages; ``uint8``/``byte`` arrays as a list of ints);
* floats as Python ``repr`` (shortest text that parses back to the same double; ``nan``, ``inf``,
  ``-inf``; float32 fields hold the double of the float32 value), integers in decimal, bools
  ``true``/``false``, strings as they are (CSV quoting); constants are not columns.

``DIR/topics.json`` lists every topic with its file, type, message count and columns. The
directory is built beside ``DIR`` and renamed at the end (complete or absent). A torn or
truncated bag exports every readable message; what was lost is in topics.json (``lost``).
"""

from __future__ import annotations

import csv
import json
import math
import re
import struct
from dataclasses import dataclass
from operator import attrgetter
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

from .analysis import atomic_dir, resolve_bag
from .bag import BagReader
from .cdr import FlatLayout
from usv_core.atomic import write_text

#: Name of the first column.
TIME_COLUMN = "log_time_s"
#: File with the per-topic index and the conventions.
INDEX_FILE = "topics.json"


# ---- value formatting ---------------------------------------------------------------------------
def format_float(x: float) -> str:
    """repr of a float: the shortest text that parses back to the same double."""
    return repr(float(x))


def format_scalar(v: Any) -> str:
    """One primitive value as CSV text (see the module docstring)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return format_float(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, (bytes, bytearray, memoryview)):
        return json.dumps(list(bytes(v)))
    return str(v)


def to_jsonable(v: Any) -> Any:
    """A decoded value as JSON data: messages as dicts (field order), byte arrays as int lists."""
    if isinstance(v, (bool, int, float, str)) or v is None:
        return v
    if isinstance(v, (bytes, bytearray, memoryview)):
        return list(bytes(v))
    if isinstance(v, (list, tuple)):
        return [to_jsonable(x) for x in v]
    slots = getattr(type(v), "__slots__", None)
    if slots is not None:
        return {s: to_jsonable(getattr(v, s)) for s in slots}
    return str(v)


def format_json(v: Any) -> str:
    """A variable-length array as compact JSON (floats as repr; NaN/Infinity as Python's json writes them)."""
    return json.dumps(to_jsonable(v), separators=(",", ":"), allow_nan=True)


def time_text(log_time_ns: int) -> str:
    """Exact decimal seconds of a log time in ns."""
    sign = "-" if log_time_ns < 0 else ""
    sec, ns = divmod(abs(int(log_time_ns)), 1_000_000_000)
    return f"{sign}{sec}.{ns:09d}"


# ---- schemas ------------------------------------------------------------------------------------
def message_definitions(type_name: str, schema_text: str) -> dict[str, Any]:
    """MessageSpecification per "pkg/Type" (and the full name) of a ros2msg schema text.

    Parsed with the parser that mcap_ros2's decoder uses, so columns match decoded fields.
    """
    from mcap_ros2._dynamic import TimeDefinition, _for_each_msgdef  # the decoder's own parsing

    defs: dict[str, Any] = {"builtin_interfaces/Time": TimeDefinition, "builtin_interfaces/Duration": TimeDefinition}

    def add(full: str, short: str, msgdef: Any) -> None:
        defs[full] = msgdef
        defs[short] = msgdef

    _for_each_msgdef(type_name, schema_text, add)
    return defs


@dataclass(frozen=True, kw_only=True)
class Column:
    """One CSV column: its name and how to get its text from a decoded message."""

    name: str
    get: Callable[[Any], str]


def _index(getter: Callable[[Any], Any], i: int) -> Callable[[Any], Any]:
    return lambda m: getter(m)[i]


def _compose(outer: Callable[[Any], Any], inner: Callable[[Any], Any]) -> Callable[[Any], Any]:
    return lambda m: inner(outer(m))


def _as_text(getter: Callable[[Any], Any], json_value: bool) -> Callable[[Any], str]:
    if json_value:
        return lambda m: format_json(getter(m))
    return lambda m: format_scalar(getter(m))


def columns_for(type_name: str, defs: Mapping[str, Any]) -> list[Column]:
    """The flattened columns of a message type (after ``log_time_s``)."""
    short = "/".join((type_name.split("/")[0], type_name.split("/")[-1]))
    root = defs.get(type_name) or defs.get(short)
    if root is None:
        raise KeyError(f"no definition of {type_name} in its schema")
    out: list[Column] = []

    def walk(msgdef: Any, prefix: str, getter: Callable[[Any], Any] | None, depth: int) -> None:
        if depth > 50:
            raise RecursionError(f"{type_name}: message definition nests too deeply")
        for field in msgdef.fields:
            ft = field.type
            name = f"{prefix}{field.name}"
            get_f = attrgetter(field.name) if getter is None else _compose(getter, attrgetter(field.name))
            nested = None
            if not ft.is_primitive_type():
                nested = defs.get(f"{ft.pkg_name}/{ft.type}")
                if nested is None:
                    raise KeyError(f"{type_name}: no definition of {ft.pkg_name}/{ft.type} (field {name})")
            if ft.is_array and not ft.is_fixed_size_array():
                out.append(Column(name=name, get=_as_text(get_f, True)))
            elif ft.is_array:
                for i in range(int(ft.array_size)):
                    gi = _index(get_f, i)
                    if nested is None:
                        out.append(Column(name=f"{name}.{i}", get=_as_text(gi, False)))
                    else:
                        walk(nested, f"{name}.{i}.", gi, depth + 1)
            elif nested is not None:
                walk(nested, f"{name}.", get_f, depth + 1)
            else:
                out.append(Column(name=name, get=_as_text(get_f, False)))

    walk(root, "", None, 0)
    return out


# ---- file names ---------------------------------------------------------------------------------
_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]+")


def csv_name(topic: str, taken: set[str]) -> str:
    """``/usv1/state`` -> ``usv1_state.csv`` (unique within ``taken``, which it extends)."""
    base = _UNSAFE.sub("_", topic.strip("/").replace("/", "_")) or "root"
    name, n = f"{base}.csv", 1
    while name in taken:
        n += 1
        name = f"{base}_{n}.csv"
    taken.add(name)
    return name


# ---- export -------------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class TopicExport:
    """One exported topic."""

    topic: str
    type: str
    file: str
    messages: int
    columns: tuple[str, ...]


@dataclass(frozen=True, kw_only=True)
class ExportResult:
    """Outputs of one ``usvf export``."""

    out: Path
    bag: Path
    topics: tuple[TopicExport, ...]
    lost: tuple[Any, ...]


_HEADER_COLUMNS = ("header.stamp.sec", "header.stamp.nanosec", "header.frame_id")
_BOOL_TEXT = {True: "true", False: "false"}
_HEAD = struct.Struct("<iII")


def _fast_formatters(layout: Any, cols: Sequence[Column]) -> list[Callable[[Any], str]] | None:
    """Formatters of the values of ``FlatLayout.unpack`` when they are exactly ``cols`` after the header."""
    names: list[str] = list(_HEADER_COLUMNS)
    fmts: list[Callable[[Any], str]] = []
    for name, prim, count in layout.fields:
        f: Callable[[Any], str] = (repr if prim in ("float32", "float64") else
                                   _BOOL_TEXT.__getitem__ if prim == "bool" else str)
        names += [f"{name}.{i}" for i in range(count)] if count else [name]
        fmts += [f] * (count or 1)
    return fmts if names == [c.name for c in cols] else None


class _TopicWriter:
    """Open CSV file of one topic.

    Flat per-step messages (``Header`` + primitives and fixed arrays, :class:`usv_tools.cdr.FlatLayout`)
    are read with one struct call; every other message through the schema's dynamic decoder.
    """

    def __init__(self, path: Path, topic: str, type_name: str, cols: Sequence[Column],
                 decode: Callable[[bytes], Any], schema_text: str) -> None:
        self.path, self.topic, self.type = path, topic, type_name
        self.cols = list(cols)
        self.getters = [c.get for c in self.cols]
        self.decode = decode
        self.layout = FlatLayout.from_definition(type_name, schema_text)
        self.fast = None if self.layout is None else _fast_formatters(self.layout, self.cols)
        self.fh = path.open("w", encoding="utf-8", newline="")
        self.w = csv.writer(self.fh, lineterminator="\n")
        self.w.writerow([TIME_COLUMN] + [c.name for c in self.cols])
        self.count = 0

    def _fast_row(self, data: bytes) -> list[str] | None:
        vals = self.layout.unpack(data) if self.fast is not None else None
        if vals is None:
            return None
        sec, nsec, n = _HEAD.unpack_from(data, 4)
        frame = bytes(data[16:16 + n - 1]).decode("utf-8") if n else ""
        return [str(sec), str(nsec), frame, *map(lambda f, v: f(v), self.fast, vals)]

    def write(self, log_time_ns: int, data: bytes) -> None:
        row = self._fast_row(data)
        if row is None:
            msg = self.decode(data)
            row = [g(msg) for g in self.getters]
        self.w.writerow([time_text(log_time_ns), *row])
        self.count += 1


def export_bag(bag: Path | str, out: Path | str, *, force: bool = False,
               topics: Iterable[str] | None = None) -> ExportResult:
    """Write one CSV per topic (all, or ``topics``) and topics.json to ``out`` (atomically)."""
    src = resolve_bag(bag)
    out = Path(out)
    if out.exists() and (not out.is_dir() or (any(out.iterdir()) and not force)):
        raise FileExistsError(f"{out} exists and is not empty (use --force to replace it)")
    reader = BagReader(src)
    available = reader.topics()
    wanted = sorted(available) if topics is None else list(dict.fromkeys(topics))
    missing = [t for t in wanted if t not in available]
    if missing:
        raise KeyError(f"{bag}: no topic {', '.join(missing)} (topics: {', '.join(sorted(available))})")
    with atomic_dir(out, force=force) as tmp:
        writers: dict[str, _TopicWriter] = {}
        taken: set[str] = {INDEX_FILE}
        defs_cache: dict[str, dict[str, Any]] = {}
        try:
            for topic in wanted:
                ty = available[topic]
                schema = reader.schema(ty)
                if schema is None:
                    raise KeyError(f"{bag}: no schema for {ty} (topic {topic})")
                if ty not in defs_cache:
                    defs_cache[ty] = message_definitions(ty, schema.data.decode("utf-8"))
                cols = columns_for(ty, defs_cache[ty])
                writers[topic] = _TopicWriter(tmp / csv_name(topic, taken), topic, ty, cols,
                                              lambda data, _ty=ty: reader.decode(_ty, data),
                                              schema.data.decode("utf-8"))
            for topic, _, t, data in reader.messages(wanted):
                writers[topic].write(t, data)
        finally:
            for w in writers.values():
                w.fh.close()
        result = tuple(TopicExport(topic=w.topic, type=w.type, file=w.path.name, messages=w.count,
                                   columns=(TIME_COLUMN, *(c.name for c in w.cols))) for w in writers.values())
        lost = reader.lost
        index = {
            "bag": str(src),
            "format": __doc__.split("\n\n", 1)[1].strip() if __doc__ else "",
            "lost": [str(x) for x in lost],
            "topics": [{"topic": r.topic, "type": r.type, "file": r.file, "messages": r.messages,
                        "columns": list(r.columns)} for r in result],
        }
        write_text(tmp / INDEX_FILE, json.dumps(index, indent=2) + "\n")
    return ExportResult(out=out, bag=src, topics=result, lost=tuple(lost))


# ---- reading back -------------------------------------------------------------------------------
def parse_value(text: str) -> Any:
    """Inverse of the formatting for one cell whose kind is not known: JSON, bool, int, float, else str."""
    if text in ("true", "false"):
        return text == "true"
    if text[:1] in "[{":
        return json.loads(text)
    try:
        return int(text)
    except ValueError:
        pass
    try:
        x = float(text)
    except ValueError:
        return text
    return x if not math.isnan(x) or text.lower() == "nan" else text


__all__ = ["Column", "ExportResult", "INDEX_FILE", "TIME_COLUMN", "TopicExport", "columns_for", "csv_name",
           "export_bag", "format_float", "format_json", "format_scalar", "message_definitions", "parse_value",
           "time_text", "to_jsonable"]
