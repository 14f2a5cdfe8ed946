"""rosbag2 bags with MCAP storage: writing, tolerant reading, and decoding a run into a RunRecord.

Pure Python (mcap, mcap-ros2-support, yaml, numpy; no rclpy), so that ``usvf analyze`` reads a bag
without ROS. The format is what ``ros2 bag record -s mcap`` writes on Jazzy:

* one directory ``NAME/`` with ``NAME_0.mcap`` and, once closed, ``metadata.yaml`` (version 9);
* MCAP profile ``ros2``; one schema per type, encoding ``ros2msg``, holding the .msg text and every
  dependency after a line of 80 ``=`` and ``MSG: pkg/Type`` (rosbag2's LocalMessageDefinitionSource);
* channels with message encoding ``cdr`` and metadata ``offered_qos_profiles`` (YAML list) and
  ``topic_type_hash``; a ``rosbag2`` metadata record with the serialized bag metadata at close.

Writing is chunked (1 MiB, uncompressed) through an unbuffered file descriptor: every finished
chunk is in the file at once, so a killed recorder leaves a bag readable up to its last chunk.
Reading falls back to a sequential scan when the summary or footer is missing, and recovers the
complete records of a torn last chunk; what could not be read is reported in ``BagReader.lost``.
"""

from __future__ import annotations

import functools
import heapq
import io
import json
import logging
import math
import os
import re
import struct
import sys
import weakref
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Iterator, Mapping, Sequence

import numpy as np
import yaml
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Channel, Schema
from mcap.writer import CompressionType, Writer
from mcap_ros2.decoder import DecoderFactory

from . import fleet
from .batch import reference_series
from .model import hydrodynamics
from .record import RunRecord
from .scenario import Scenario, _yaml_load, scenario_from_dict

log = logging.getLogger(__name__)

#: rosbag2 metadata version written (Jazzy).
METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
#: Chunk size of the MCAP writer: a killed recorder loses at most the chunk in progress.
CHUNK_SIZE = 1 << 20
LIBRARY = "usv_sim.bag (python mcap)"
METADATA_FILE = "metadata.yaml"
#: One message: (topic, type name, log time in ns, CDR bytes).
BagMessage = tuple[str, str, int, bytes]

# ---- topics of the system (the names of usv_guidance.ros_common, which imports rclpy) -----------
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
STATE_TYPE = "usv_formation_msgs/msg/VesselState"
COMMAND_TYPE = "usv_formation_msgs/msg/GuidanceCommand"
INPUT_TYPE = "usv_formation_msgs/msg/QuantizedInput"
DIAG_TYPE = "usv_formation_msgs/msg/ControllerDiagnostics"
EVENT_TYPE = "usv_formation_msgs/msg/RunEvent"
STRING_TYPE = "std_msgs/msg/String"
SCENARIO_TOPIC = "/usvf/scenario"
EVENTS_TOPIC = "/usvf/events"
#: RunEvent.level of the plant's end-of-run event.
EVENT_DONE = 3


def expected_topics(sc: Scenario) -> list[tuple[str, str]]:
    """Every topic of the system (docs/PROTOCOL.md) with its type, for a scenario of N vessels."""
    out = [
        ("/clock", CLOCK_TYPE),
        ("/formation_reference", "usv_formation_msgs/msg/FormationReference"),
        ("/obstacles", "usv_formation_msgs/msg/Obstacles"),
        (SCENARIO_TOPIC, STRING_TYPE),
        (EVENTS_TOPIC, EVENT_TYPE),
        ("/usvf/markers", "visualization_msgs/msg/MarkerArray"),
    ]
    for i in range(1, sc.N + 1):
        out += [
            (f"/usv{i}/state", STATE_TYPE),
            (f"/usv{i}/odom", "nav_msgs/msg/Odometry"),
            (f"/usv{i}/path", "nav_msgs/msg/Path"),
            (f"/usv{i}/contacts", "usv_formation_msgs/msg/Contacts"),
            (f"/usv{i}/broadcast", "usv_formation_msgs/msg/NeighborBroadcast"),
            (f"/usv{i}/guidance_cmd", COMMAND_TYPE),
            (f"/usv{i}/quantized_input", INPUT_TYPE),
            (f"/usv{i}/controller_diag", DIAG_TYPE),
        ]
    return out


# ---- message definitions -------------------------------------------------------------------------
_DELIMITER = "=" * 80 + "\n"
# rosbag2_cpp local_message_definition_source.cpp: the field types of a .msg text.
_MSG_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset({"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16",
                         "uint16", "int32", "uint32", "int64", "uint64", "string"})
_NAME = r"[a-zA-Z][a-zA-Z0-9_]*"
_TYPE_NAME = re.compile(rf"^({_NAME})/(?:({_NAME})/)?({_NAME})$")


class DefinitionNotFoundError(LookupError):
    """No ``share/<pkg>/msg/<Type>.msg`` for a type under the search prefixes."""


def share_prefixes() -> list[Path]:
    """Install prefixes searched for ``share/<pkg>/msg``: AMENT_PREFIX_PATH, then sys.prefix."""
    out: list[Path] = []
    for p in [*os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep), sys.prefix]:
        if p and Path(p) not in out:
            out.append(Path(p))
    return out


def _split_type(type_name: str) -> tuple[str, str, str]:
    """("pkg", "msg", "Type") of "pkg/msg/Type" or "pkg/Type"."""
    m = _TYPE_NAME.match(type_name)
    if m is None:
        raise ValueError(f"invalid message type name {type_name!r} (want pkg/msg/Type)")
    return m.group(1), m.group(2) or "msg", m.group(3)


@functools.lru_cache(maxsize=None)
def _msg_text(type_name: str) -> str:
    """The .msg file text of a type, from the first prefix that has it."""
    pkg, ns, name = _split_type(type_name)
    for prefix in share_prefixes():
        f = prefix / "share" / pkg / ns / f"{name}.msg"
        if f.is_file():
            return f.read_text(encoding="utf-8")
    raise DefinitionNotFoundError(f"no {pkg}/{ns}/{name}.msg under {[str(p) for p in share_prefixes()]}")


def _dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of a .msg text, sorted (rosbag2 keeps them in a std::set)."""
    deps = set()
    for m in _MSG_FIELD_TYPE.finditer(text):
        t = m.group(1)
        if t in _PRIMITIVES:
            continue
        deps.add(t if "/" in t else f"{package}/{t}")
    return sorted(deps)


@functools.lru_cache(maxsize=None)
def msg_definition(type_name: str) -> str:
    """The ``ros2msg`` schema text of "pkg/msg/Type" exactly as rosbag2 writes it (full dependency text)."""
    seen: set[str] = set()

    def append(name: str, depth: int) -> str:
        if depth <= 0:
            raise RecursionError(f"message definition of {type_name} nests too deeply")
        text = _msg_text(name)
        out = [text]
        for dep in _dependencies(text, _split_type(name)[0]):
            if dep not in seen:
                seen.add(dep)
                out.append("\n" + _DELIMITER + f"MSG: {dep}\n" + append(dep, depth - 1))
        return "".join(out)

    return append(type_name, 50)


@functools.lru_cache(maxsize=None)
def type_hash(type_name: str) -> str:
    """RIHS01 type-description hash of a type from its installed .json ("" if none is installed)."""
    pkg, ns, name = _split_type(type_name)
    for prefix in share_prefixes():
        f = prefix / "share" / pkg / ns / f"{name}.json"
        if f.is_file():
            try:
                for h in json.loads(f.read_text(encoding="utf-8")).get("type_hashes", []):
                    if h.get("type_name") == f"{pkg}/{ns}/{name}":
                        return str(h.get("hash_string", ""))
            except (ValueError, OSError):
                return ""
    return ""


@functools.lru_cache(maxsize=None)
def has_stamp(type_name: str) -> bool:
    """True when the first field is a std_msgs/Header or builtin_interfaces/Time (stamp at CDR offset 4)."""
    try:
        text = _msg_text(type_name)
    except (DefinitionNotFoundError, ValueError):
        return False
    pkg = _split_type(type_name)[0]
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line or "=" in line:
            continue  # blank, comment or constant
        t = line.split()[0]
        t = t if "/" in t else f"{pkg}/{t}"
        return t in ("std_msgs/Header", "std_msgs/msg/Header", "builtin_interfaces/Time",
                     "builtin_interfaces/msg/Time")
    return False


# ---- CDR peeking ------------------------------------------------------------------------------
_STAMP_LE = struct.Struct("<iI")
_STAMP_BE = struct.Struct(">iI")
_U32_LE = struct.Struct("<I")
_U32_BE = struct.Struct(">I")


def header_stamp_ns(data: bytes) -> int | None:
    """Stamp (ns) of a message whose first field is a Header or Time: CDR offset 4; None if too short."""
    if len(data) < 12:
        return None
    sec, nsec = (_STAMP_LE if data[1] & 1 else _STAMP_BE).unpack_from(data, 4)
    return sec * 1_000_000_000 + nsec


def step_of(data: bytes, *, vessel_id: bool = True) -> tuple[int, int] | None:
    """(vessel_id, k) of a message that starts ``Header header, [uint32 vessel_id,] uint64 k``.

    Reads the frame_id length and skips the string with CDR alignment (8-byte alignment of k in
    XCDR1, 4 in XCDR2); None for a message too short to hold them. vessel_id is 0 when absent.
    """
    if len(data) < 16:
        return None
    le = bool(data[1] & 1)
    xcdr2 = data[1] >= 6
    n = (_U32_LE if le else _U32_BE).unpack_from(data, 12)[0]
    pos = 12 + 4 + n  # buffer offsets; CDR alignment is relative to offset 4
    vid = 0
    if vessel_id:
        pos = 4 + ((pos - 4 + 3) & ~3)
        if pos + 4 > len(data):
            return None
        vid = (_U32_LE if le else _U32_BE).unpack_from(data, pos)[0]
        pos += 4
    a = 3 if xcdr2 else 7
    pos = 4 + ((pos - 4 + a) & ~a)
    if pos + 8 > len(data):
        return None
    k = struct.unpack_from("<Q" if le else ">Q", data, pos)[0]
    return vid, k


# ---- QoS ---------------------------------------------------------------------------------------
#: rmw's "infinite" duration as rosbag2 writes it.
INFINITE_TIME = {"sec": 9223372036, "nsec": 854775807}


def qos_dict(*, history: str = "keep_last", depth: int = 10, reliability: str = "reliable",
             durability: str = "volatile", deadline_ns: int = 0, lifespan_ns: int = 0,
             liveliness: str = "automatic", lease_ns: int = 0,
             avoid_ros_namespace_conventions: bool = False) -> dict[str, Any]:
    """One entry of ``offered_qos_profiles`` (metadata v9: policy names, durations as sec/nsec)."""
    def dur(ns: int) -> dict[str, int]:
        ns = max(0, int(ns))
        return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}
    return {"history": history, "depth": int(depth), "reliability": reliability,
            "durability": durability, "deadline": dur(deadline_ns), "lifespan": dur(lifespan_ns),
            "liveliness": liveliness, "liveliness_lease_duration": dur(lease_ns),
            "avoid_ros_namespace_conventions": bool(avoid_ros_namespace_conventions)}


class _Dumper(yaml.SafeDumper):
    """yaml-cpp's layout: block style, sequences indented under their key."""

    def increase_indent(self, flow: bool = False, indentless: bool = False) -> Any:
        """Never indentless (``key:\\n  - item``)."""
        return super().increase_indent(flow, False)


def _represent_str(dumper: yaml.SafeDumper, value: str) -> yaml.ScalarNode:
    """Empty strings as ``""`` (yaml-cpp), others as PyYAML chooses."""
    if value == "":
        return dumper.represent_scalar("tag:yaml.org,2002:str", "", style='"')
    return dumper.represent_str(value)


_Dumper.add_representer(str, _represent_str)
_Dumper.add_representer(type(None), lambda d, _: d.represent_scalar("tag:yaml.org,2002:null", "~"))


def _dump(obj: Any) -> str:
    return yaml.dump(obj, Dumper=_Dumper, sort_keys=False, default_flow_style=False, width=1 << 16)


def qos_yaml(profiles: Sequence[Mapping[str, Any]]) -> str:
    """Channel metadata ``offered_qos_profiles``: the YAML text of the profile list."""
    return _dump([dict(p) for p in profiles]) if profiles else "[]\n"


# ---- writer ------------------------------------------------------------------------------------
class _FdSink:
    """Unbuffered write-only file for mcap.Writer: every record it writes is in the file at once."""

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o644)
        self._pos = 0

    def write(self, data: bytes | bytearray | memoryview) -> int:
        """Write all of ``data``."""
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
            self._pos += n
        return len(data)

    def tell(self) -> int:
        """Bytes written so far."""
        return self._pos

    def flush(self) -> None:
        """Nothing is buffered."""

    def close(self) -> None:
        """fsync and close (idempotent)."""
        if self._fd >= 0:
            fd, self._fd = self._fd, -1
            try:
                os.fsync(fd)
            finally:
                os.close(fd)


@dataclass(frozen=True, kw_only=True)
class TopicInfo:
    """One recorded topic: name, type, offered QoS profiles, type hash and message count."""

    name: str
    type: str
    qos: tuple[Mapping[str, Any], ...]
    type_hash: str
    message_count: int


class _Topic:
    """Mutable per-topic state of a BagWriter (slots: written once per message)."""

    __slots__ = ("name", "type", "qos", "hash", "channel", "count", "seq")

    def __init__(self, name: str, type_name: str, qos: list[dict[str, Any]], hash_: str, channel: int):
        self.name, self.type, self.qos, self.hash, self.channel = name, type_name, qos, hash_, channel
        self.count = 0
        self.seq = 0


class _WriterState:
    """Everything BagWriter.close needs, kept apart from the BagWriter for the exit finalizer."""

    def __init__(self, path: Path, mcap_path: Path, chunk_size: int, custom_data: Mapping[str, str]):
        self.path = path
        self.mcap_path = mcap_path
        self.sink = _FdSink(mcap_path)
        self.writer = Writer(self.sink, chunk_size=chunk_size, compression=CompressionType.NONE,
                             enable_crcs=True)
        self.writer.start(profile="ros2", library=LIBRARY)
        self.schemas: dict[str, int] = {}
        self.topics: dict[str, _Topic] = {}
        self.t_min: int | None = None
        self.t_max = 0
        self.total = 0
        self.custom_data = dict(custom_data)
        self.closed = False

    def metadata(self) -> dict[str, Any]:
        """rosbag2_bagfile_information (version 9, yaml.hpp key order)."""
        start = self.t_min if self.t_min is not None else 0
        duration = self.t_max - start if self.t_min is not None else 0
        rel = self.mcap_path.name
        return {
            "version": METADATA_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": self.total,
            "topics_with_message_count": [
                {"topic_metadata": {"name": t.name, "type": t.type, "serialization_format": "cdr",
                                    "offered_qos_profiles": t.qos, "type_description_hash": t.hash},
                 "message_count": t.count}
                for t in self.topics.values()],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [rel],
            "files": [{"path": rel, "starting_time": {"nanoseconds_since_epoch": start},
                       "duration": {"nanoseconds": duration}, "message_count": self.total}],
            "custom_data": self.custom_data or None,
            "ros_distro": ROS_DISTRO,
        }

    def close(self) -> None:
        """Finish the MCAP file (summary, footer), then write metadata.yaml; idempotent."""
        if self.closed:
            return
        self.closed = True
        meta = self.metadata()
        try:
            try:
                self.writer.add_metadata("rosbag2", {"serialized_metadata": _dump(meta)})
                self.writer.finish()
            finally:
                self.sink.close()
        finally:
            tmp = self.path / (METADATA_FILE + ".tmp")
            tmp.write_text(_dump({"rosbag2_bagfile_information": meta}), encoding="utf-8")
            tmp.replace(self.path / METADATA_FILE)


class BagWriter:
    """Writes a rosbag2 bag directory with one MCAP file (context manager; close is idempotent).

    ``path/`` must not exist or be empty. The file is ``path/<path.name>_0.mcap``; ``close`` (also on
    an exception inside ``with`` and at interpreter exit) finishes it and writes ``metadata.yaml``.
    """

    def __init__(self, path: Path, *, chunk_size: int = CHUNK_SIZE,
                 custom_data: Mapping[str, str] | None = None) -> None:
        path = Path(path)
        if path.exists() and (not path.is_dir() or any(path.iterdir())):
            raise FileExistsError(f"bag directory {path} exists and is not empty")
        path.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.mcap_path = path / f"{path.name}_0.mcap"
        self._s = _WriterState(path, self.mcap_path, chunk_size, custom_data or {})
        self._finalizer = weakref.finalize(self, _WriterState.close, self._s)
        self._topics = self._s.topics
        self._add = self._s.writer.add_message

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        """True once close() ran."""
        return self._s.closed

    def add_topic(self, name: str, type_name: str, qos: Sequence[Mapping[str, Any]] | str = (), *,
                  type_description_hash: str | None = None, definition: str | None = None) -> None:
        """Register a topic (schema text from the installed .msg files unless ``definition`` is given).

        ``qos``: the offered profiles (see :func:`qos_dict`) or their YAML text. Registering a topic
        again with the same type is a no-op.
        """
        s = self._s
        if s.closed:
            raise ValueError(f"bag {self.path} is closed")
        if name in s.topics:
            if s.topics[name].type != type_name:
                raise ValueError(f"topic {name} already registered as {s.topics[name].type}, not {type_name}")
            return
        _split_type(type_name)
        if isinstance(qos, str):
            profiles = yaml.safe_load(qos) or []
        else:
            profiles = [dict(p) for p in qos]
        h = type_hash(type_name) if type_description_hash is None else type_description_hash
        sid = s.schemas.get(type_name)
        if sid is None:
            text = msg_definition(type_name) if definition is None else definition
            sid = s.writer.register_schema(name=type_name, encoding="ros2msg", data=text.encode())
            s.schemas[type_name] = sid
        cid = s.writer.register_channel(topic=name, message_encoding="cdr", schema_id=sid,
                                        metadata={"offered_qos_profiles": qos_yaml(profiles),
                                                  "topic_type_hash": h})
        s.topics[name] = _Topic(name, type_name, profiles, h, cid)

    def write(self, topic: str, data: bytes, log_time_ns: int, publish_time_ns: int | None = None) -> None:
        """Append one serialized message (log/publish time in ns; publish time defaults to log time)."""
        t = self._topics.get(topic)
        if t is None or self._s.closed:
            raise ValueError(f"bag {self.path}: closed" if self._s.closed else f"unknown topic {topic!r}: add_topic first")
        s = self._s
        self._add(t.channel, log_time_ns, data, log_time_ns if publish_time_ns is None else publish_time_ns, t.seq)
        t.seq += 1
        t.count += 1
        s.total += 1
        if s.t_min is None or log_time_ns < s.t_min:
            s.t_min = log_time_ns
        if log_time_ns > s.t_max:
            s.t_max = log_time_ns

    def flush(self) -> None:
        """Write the chunk in progress now (bounds what a crash loses; smaller chunks)."""
        if not self._s.closed:
            self._s.writer.flush()

    def topics(self) -> list[TopicInfo]:
        """The registered topics with their message counts so far."""
        return [TopicInfo(name=t.name, type=t.type, qos=tuple(t.qos), type_hash=t.hash, message_count=t.count)
                for t in self._topics.values()]

    def counts(self) -> dict[str, int]:
        """Messages written per topic."""
        return {t.name: t.count for t in self._topics.values()}

    def close(self) -> None:
        """Finish the MCAP file and write metadata.yaml (idempotent)."""
        self._finalizer()


# ---- reader ------------------------------------------------------------------------------------
_MAGIC = b"\x89MCAP0\r\n"
_OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK, _OP_DATA_END = 0x02, 0x03, 0x04, 0x05, 0x06, 0x0F
_REC = struct.Struct("<BQ")
_MSG_HEAD = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQII")


@dataclass(frozen=True, kw_only=True)
class BagLoss:
    """What could not be read from one MCAP file: unread bytes from ``offset`` on, and why."""

    file: Path
    offset: int  #: first byte not read
    bytes_unread: int
    messages_recovered: int  #: messages read from a torn chunk (part of what was yielded)
    reason: str

    def __str__(self) -> str:
        return (f"{self.file.name}: {self.bytes_unread} bytes from offset {self.offset} unreadable "
                f"({self.reason}; {self.messages_recovered} messages recovered from a torn chunk)")


def _decompress(compression: str, data: bytes | memoryview, size: int) -> bytes:
    """Chunk records of a compressed chunk (zstd/lz4 when their modules are installed)."""
    if compression == "":
        return bytes(data)
    if compression == "zstd":
        import zstandard  # noqa: PLC0415 - optional
        return zstandard.ZstdDecompressor().decompress(bytes(data), max_output_size=size)
    if compression == "lz4":
        import lz4.frame  # noqa: PLC0415 - optional
        return lz4.frame.decompress(bytes(data))
    raise ValueError(f"unsupported chunk compression {compression!r}")


class _McapFile:
    """One MCAP file, read by a sequential scan of its records (tolerant of a torn or corrupt tail).

    Schemas and channels come from the summary when footer and summary are intact, else from
    the scan at open. Messages are scanned on each call (filtered by channel) and sorted by log
    time; a torn last chunk still gives its complete records (uncompressed chunks).
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.losses: list[BagLoss] = []
        self.indexed = self._open_indexed()
        if not self.indexed:
            self._scan(set())

    def _open_indexed(self) -> bool:
        """Read schemas and channels from the summary; False when footer or summary is missing/bad."""
        size = self.path.stat().st_size
        if size < 2 * len(_MAGIC) + 9 + 20:
            return False
        with self.path.open("rb") as f:
            f.seek(size - len(_MAGIC) - 29)
            tail = f.read()
        op, length = _REC.unpack_from(tail, 0)
        if op != _OP_FOOTER or length != 20 or tail[-8:] != _MAGIC:
            return False
        if struct.unpack_from("<Q", tail, 9)[0] == 0:
            return False  # no summary section
        try:
            with self.path.open("rb") as f:
                summary = make_reader(f).get_summary()
        except Exception as exc:  # noqa: BLE001 - any parse error means: scan instead
            log.warning("%s: unreadable summary (%s); scanning the file", self.path, exc)
            return False
        if summary is None:
            return False
        self.schemas = dict(summary.schemas)
        self.channels = dict(summary.channels)
        return True

    def _scan(self, ids: set[int] | None) -> list[tuple[int, int, int, bytes]]:
        """Messages (log, order, channel, data) of the channels ``ids`` (None: all), sorted by log time.

        Records every schema and channel met, and sets ``losses``: a corrupt chunk (CRC, compression)
        is skipped, a torn or unparsable tail ends the scan.
        """
        buf = memoryview(self.path.read_bytes())
        n = len(buf)
        msgs: list[tuple[int, int, int, bytes]] = []
        losses: list[BagLoss] = []
        self.losses = losses
        if bytes(buf[:8]) != _MAGIC:
            losses.append(BagLoss(file=self.path, offset=0, bytes_unread=n, messages_recovered=0,
                                  reason="no MCAP magic"))
            return msgs
        pos = 8
        reason = ""
        recovered = 0
        while True:
            if pos + 9 > n:
                reason = "file ends inside a record header" if pos < n else "file ends without footer"
                break
            op, length = _REC.unpack_from(buf, pos)
            body = pos + 9
            end = body + length
            if end > n:
                reason = f"record (opcode {op:#04x}) torn at the end of the file"
                if op == _OP_CHUNK:
                    recovered = self._torn_chunk(buf[body:n], ids, msgs)
                break
            if op == _OP_FOOTER:
                break
            if op == _OP_CHUNK:
                try:
                    self._chunk(buf[body:end], ids, msgs)
                except Exception as exc:  # noqa: BLE001 - skip a corrupt chunk, keep the rest
                    losses.append(BagLoss(file=self.path, offset=pos, bytes_unread=end - pos,
                                          messages_recovered=0, reason=f"corrupt chunk skipped: {exc}"))
            elif op == _OP_DATA_END:
                break  # the summary repeats schemas and channels only
            else:
                self._record(op, buf[body:end], ids, msgs)
            pos = end
        if reason:
            losses.append(BagLoss(file=self.path, offset=pos, bytes_unread=n - pos,
                                  messages_recovered=recovered, reason=reason))
        msgs.sort(key=_log_order)
        return msgs

    def _record(self, op: int, body: memoryview, ids: set[int] | None, msgs: list) -> None:
        """Schema, Channel or Message record body."""
        if op == _OP_MESSAGE:
            cid, _, log_time, _ = _MSG_HEAD.unpack_from(body, 0)
            if ids is None or cid in ids:
                msgs.append((log_time, len(msgs), cid, bytes(body[22:])))
        elif op == _OP_SCHEMA:
            s = Schema.read(ReadDataStream(io.BytesIO(body)))
            self.schemas.setdefault(s.id, s)
        elif op == _OP_CHANNEL:
            c = Channel.read(ReadDataStream(io.BytesIO(body)))
            self.channels.setdefault(c.id, c)

    def _records(self, data: memoryview, ids: set[int] | None, msgs: list) -> int:
        """Complete records of a chunk's record section; returns the messages added."""
        before = len(msgs)
        pos, n = 0, len(data)
        while pos + 9 <= n:
            op, length = _REC.unpack_from(data, pos)
            end = pos + 9 + length
            if end > n:
                break
            self._record(op, data[pos + 9:end], ids, msgs)
            pos = end
        return len(msgs) - before

    @staticmethod
    def _chunk_parts(body: memoryview) -> tuple[str, int, int, int]:
        """(compression, uncompressed size, records offset, records length) of a chunk body."""
        _, _, usize, _, clen = _CHUNK_HEAD.unpack_from(body, 0)
        compression = bytes(body[32:32 + clen]).decode()
        rlen = struct.unpack_from("<Q", body, 32 + clen)[0]
        return compression, usize, 40 + clen, rlen

    def _chunk(self, body: memoryview, ids: set[int] | None, msgs: list) -> None:
        """Records of a complete chunk, after its CRC check (when the writer stored one)."""
        compression, usize, off, rlen = self._chunk_parts(body)
        crc = _CHUNK_HEAD.unpack_from(body, 0)[3]
        data = body[off:off + rlen]
        if compression:
            data = memoryview(_decompress(compression, data, usize))
        if crc and zlib.crc32(data) != crc:
            raise ValueError("CRC mismatch")
        self._records(data, ids, msgs)

    def _torn_chunk(self, body: memoryview, ids: set[int] | None, msgs: list) -> int:
        """Messages of a torn uncompressed chunk up to the cut (none for a compressed one)."""
        if len(body) < 40:
            return 0
        compression, _, off, _ = self._chunk_parts(body)
        if compression or off > len(body):
            return 0
        return self._records(body[off:], ids, msgs)

    def messages(self, ids: set[int] | None) -> Iterator[tuple[int, Channel, bytes]]:
        """(log time, channel, data) in log-time order."""
        scanned = self._scan(ids)
        ch = self.channels
        for log_time, _, cid, data in scanned:
            c = ch.get(cid)
            if c is not None:
                yield log_time, c, data


def _log_order(m: tuple[int, int, int, bytes]) -> tuple[int, int]:
    return m[0], m[1]


class BagReader:
    """Reads a bag directory (with or without metadata.yaml) or one .mcap file, tolerating torn tails.

    ``lost`` lists what could not be read (empty when the bag is intact). A file without footer or
    summary is scanned at open; damage inside a file with an intact summary shows up once
    ``messages()`` has read it.
    """

    def __init__(self, path: Path) -> None:
        path = Path(path)
        self.path = path
        self.metadata: dict[str, Any] | None = None
        if path.is_dir():
            meta = path / METADATA_FILE
            files: list[Path] = []
            if meta.is_file():
                try:
                    self.metadata = yaml.safe_load(meta.read_text(encoding="utf-8"))["rosbag2_bagfile_information"]
                    files = [path / p for p in self.metadata.get("relative_file_paths", [])]
                    files = [f for f in files if f.is_file()]
                except (yaml.YAMLError, KeyError, TypeError) as exc:
                    log.warning("%s: unreadable %s (%s); using the .mcap files", path, METADATA_FILE, exc)
                    self.metadata = None
            if not files:
                files = sorted(path.glob("*.mcap"), key=_split_index)
        elif path.is_file():
            files = [path]
        else:
            raise FileNotFoundError(f"no bag at {path}")
        if not files:
            raise FileNotFoundError(f"no .mcap file in {path}")
        self.files = files
        self._files = [_McapFile(f) for f in files]
        self._decoders: dict[str, Callable[[bytes], Any]] = {}
        self._factory = DecoderFactory()

    @property
    def lost(self) -> tuple[BagLoss, ...]:
        """What could not be read, per file (empty for an intact bag)."""
        return tuple(x for f in self._files for x in f.losses)

    def topics(self) -> dict[str, str]:
        """Topic name -> type name of every channel in the bag."""
        out: dict[str, str] = {}
        for f in self._files:
            for c in f.channels.values():
                s = f.schemas.get(c.schema_id)
                out.setdefault(c.topic, s.name if s is not None else "")
        return out

    def channel_metadata(self, topic: str) -> dict[str, str]:
        """The MCAP channel metadata of a topic (``offered_qos_profiles``, ``topic_type_hash``), {} if absent."""
        for f in self._files:
            for c in f.channels.values():
                if c.topic == topic:
                    return dict(c.metadata)
        return {}

    def channel_encoding(self, topic: str) -> str:
        """The message encoding of a topic's channel (``cdr`` for ROS 2), "" if absent."""
        for f in self._files:
            for c in f.channels.values():
                if c.topic == topic:
                    return c.message_encoding
        return ""

    def schema(self, type_name: str) -> Schema | None:
        """The MCAP schema record of a type (its ros2msg text)."""
        for f in self._files:
            for s in f.schemas.values():
                if s.name == type_name:
                    return s
        return None

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """(topic, type, log time ns, CDR bytes) of every readable message, in log-time order."""
        wanted = None if topics is None else set(topics)
        iters = []
        for f in self._files:
            ids = None if wanted is None else {c.id for c in f.channels.values() if c.topic in wanted}
            if ids is not None and not ids:
                continue
            types = {c.id: (f.schemas[c.schema_id].name if c.schema_id in f.schemas else "")
                     for c in f.channels.values()}
            iters.append(((t, ch.topic, types[ch.id], d) for t, ch, d in f.messages(ids)))
        merged = iters[0] if len(iters) == 1 else heapq.merge(*iters, key=lambda m: m[0])
        for t, topic, type_name, data in merged:
            yield topic, type_name, t, data

    def decode(self, type_name: str, data: bytes) -> Any:
        """Decode CDR bytes with the bag's own schema (mcap_ros2 dynamic decoder; no ROS needed)."""
        dec = self._decoders.get(type_name)
        if dec is None:
            schema = self.schema(type_name)
            if schema is None:
                raise KeyError(f"no schema for {type_name} in {self.path}")
            dec = self._factory.decoder_for("cdr", schema)
            if dec is None:
                raise ValueError(f"schema of {type_name} is not ros2msg")
            self._decoders[type_name] = dec
        return dec(data)


def _split_index(p: Path) -> tuple[int, str]:
    """Sort key of split files NAME_<i>.mcap."""
    m = re.search(r"_(\d+)\.mcap$", p.name)
    return (int(m.group(1)) if m else -1, p.name)


# ---- flat messages -----------------------------------------------------------------------------
_PRIM_FMT = {"bool": "?", "byte": "B", "char": "B", "int8": "b", "uint8": "B", "int16": "h",
             "uint16": "H", "int32": "i", "uint32": "I", "int64": "q", "uint64": "Q", "float32": "f",
             "float64": "d"}
_FIELD_RE = re.compile(r"^([a-zA-Z0-9_/]+)(?:\[(\d+)\])?\s+([a-zA-Z][a-zA-Z0-9_]*)(?:\s.*)?$")


@dataclass(frozen=True, kw_only=True)
class FlatLayout:
    """CDR layout of a message ``Header header`` + primitives and fixed arrays (our per-step types).

    ``unpack`` reads all fields after the header with one struct call (the frame_id length only
    shifts the alignment): 10-20x faster than dynamic decoding. ``columns`` maps a field name to
    its index (or slice, for a fixed array) in the unpacked tuple.
    """

    type_name: str
    fields: tuple[tuple[str, str, int], ...]  #: (name, primitive, count or 0 for a scalar)
    columns: Mapping[str, int | slice]

    @classmethod
    def from_definition(cls, type_name: str, text: str) -> FlatLayout | None:
        """The layout from a ros2msg schema text; None when the type is not of this shape."""
        own = text.split("\n" + _DELIMITER, 1)[0]
        fields: list[tuple[str, str, int]] = []
        header = False
        for line in own.splitlines():
            line = line.split("#", 1)[0].strip()
            if not line or "=" in line:
                continue
            m = _FIELD_RE.match(line)
            if m is None:
                return None
            t, count, name = m.group(1), m.group(2), m.group(3)
            if not header:
                if t not in ("std_msgs/Header", "Header") or name != "header":
                    return None
                header = True
                continue
            if t not in _PRIM_FMT or t == "string":
                return None
            fields.append((name, t, int(count) if count else 0))
        if not header:
            return None
        columns: dict[str, int | slice] = {}
        j = 0
        for name, _, count in fields:
            columns[name] = slice(j, j + count) if count else j
            j += count or 1
        return cls(type_name=type_name, fields=tuple(fields), columns=columns)

    @functools.cached_property
    def _structs(self) -> tuple[struct.Struct, ...]:
        """One little-endian XCDR1 struct per alignment residue (mod 8) of the first field."""
        out = []
        for r in range(8):
            fmt, pos = "<", r
            for _, t, count in self.fields:
                size = struct.calcsize(_PRIM_FMT[t])
                pad = (-pos) % size
                fmt += "x" * pad + _PRIM_FMT[t] * (count or 1)
                pos += pad + size * (count or 1)
            out.append(struct.Struct(fmt))
        return tuple(out)

    def unpack(self, data: bytes) -> tuple | None:
        """The fields after the header, flat; None unless CDR little-endian (XCDR1) and long enough."""
        if len(data) < 16 or data[1] != 1:
            return None
        start = 16 + _U32_LE.unpack_from(data, 12)[0]
        st = self._structs[(start - 4) % 8]
        if start + st.size > len(data):
            return None
        return st.unpack_from(data, start)

    def flatten(self, msg: Any) -> tuple:
        """The same tuple from a decoded message object (any decoder)."""
        out: list[Any] = []
        for name, _, count in self.fields:
            v = getattr(msg, name)
            if count:
                out.extend(v)
            else:
                out.append(v)
        return tuple(out)


# ---- run records -----------------------------------------------------------------------------
_TOPIC_RE = re.compile(r"^/usv(\d+)/(state|guidance_cmd|controller_diag|quantized_input)$")
_KINDS = ("state", "guidance_cmd", "controller_diag", "quantized_input")


@dataclass(frozen=True, kw_only=True)
class DecodedRun:
    """A bag decoded into a RunRecord, with what was complete."""

    record: RunRecord
    scenario: Scenario
    k_last: int  #: number of complete steps K of ``record``
    k_target: int  #: steps of the run (the DONE event's k, else the scenario's K)
    truncated: bool  #: k_last < k_target (incomplete bag)
    lost: tuple[BagLoss, ...]
    done: bool  #: the plant's DONE event is in the bag


def scenario_from_bag(reader: BagReader) -> Scenario:
    """The scenario of the bag's ``/usvf/scenario`` message (its YAML text, read as scenario files are)."""
    for _, type_name, _, data in reader.messages([SCENARIO_TOPIC]):
        text = reader.decode(type_name, data).data
        raw = _yaml_load(text, source=f"{reader.path}:{SCENARIO_TOPIC}")
        return scenario_from_dict(raw, source=f"{reader.path}:{SCENARIO_TOPIC}")
    raise LookupError(f"{reader.path}: no {SCENARIO_TOPIC} message; pass the scenario")


def _prefix(ks: Mapping[int, Any]) -> int:
    """Number of consecutive steps 0, 1, ... present."""
    n = 0
    while n in ks:
        n += 1
    return n


def _plausible(row: Sequence[Any], lay: FlatLayout, vessel: int) -> bool:
    """A row the nodes would have accepted: every number finite, vessel_id that of its topic."""
    vid = lay.columns.get("vessel_id")
    if vid is not None and int(row[vid]) != vessel:
        return False
    return all(math.isfinite(x) for x in row if isinstance(x, float))


def realtime_bag(reader: BagReader) -> bool:
    """A realtime run's bag: its data topics were offered VOLATILE (lockstep: TRANSIENT_LOCAL)."""
    qos = reader.channel_metadata("/usv1/state").get("offered_qos_profiles", "")
    return "durability: volatile" in qos


def decode_run(bag: Path, scenario: Scenario | None = None) -> DecodedRun:
    """Decode state/command/diagnostics/input of every vessel into a RunRecord (indexed by the message's k)."""
    reader = BagReader(bag)
    sc = scenario if scenario is not None else scenario_from_bag(reader)
    N = sc.N
    rows: dict[str, list[dict[int, tuple]]] = {kind: [{} for _ in range(N)] for kind in _KINDS}
    layouts: dict[str, FlatLayout] = {}
    wanted = [f"/usv{i}/{kind}" for i in range(1, N + 1) for kind in _KINDS]
    done_k: int | None = None
    rejected = 0
    for topic, type_name, _, data in reader.messages([*wanted, EVENTS_TOPIC]):
        if topic == EVENTS_TOPIC:
            ev = reader.decode(type_name, data)
            if ev.level == EVENT_DONE:
                done_k = int(ev.k)
            continue
        m = _TOPIC_RE.match(topic)
        if m is None or not 1 <= int(m.group(1)) <= N:
            continue
        lay = layouts.get(type_name)
        if lay is None:
            schema = reader.schema(type_name)
            lay = FlatLayout.from_definition(type_name, schema.data.decode() if schema else "")
            if lay is None or "k" not in lay.columns:
                raise ValueError(f"{bag}: {topic} has type {type_name}, not a flat per-step message")
            layouts[type_name] = lay
        row = lay.unpack(data)
        if row is None:
            row = lay.flatten(reader.decode(type_name, data))
        i = int(m.group(1))
        if not _plausible(row, lay, i):  # bad data on the wire: never propagated, not recorded as the run
            rejected += 1
            continue
        rows[m.group(2)][i - 1].setdefault(int(row[lay.columns["k"]]), row)

    k_state = min(_prefix(d) for d in rows["state"]) - 1
    if k_state < 0:
        raise ValueError(f"{bag}: no complete state k = 0 for every vessel")
    if realtime_bag(reader):
        # realtime: a node steps on its own timer with the latest state, so a step may be skipped
        # (_table repeats the previous message, as its receivers held it; also at the end, where a
        # node may stop on DONE first) or seen twice (the first kept). The plant's states set K.
        K = k_state if all(d for kind in _KINDS[1:] for d in rows[kind]) else 0
    else:  # lockstep: one message per step; a gap means the bag is incomplete from there on
        K = min(k_state, min(_prefix(d) for kind in _KINDS[1:] for d in rows[kind]))
    k_target = done_k if done_k is not None else sc.sim.K
    by_type = {kind: next((lay for lay in layouts.values() if lay.type_name == _KIND_TYPE[kind]), None)
               for kind in _KINDS}
    rec = _assemble(rows, by_type, sc, K)
    run = DecodedRun(record=rec, scenario=sc, k_last=K, k_target=k_target, truncated=K < k_target,
                     lost=reader.lost, done=done_k is not None)
    if rejected:
        log.warning("%s: %d message(s) with non-finite fields or a foreign vessel id ignored", bag, rejected)
    if run.truncated or run.lost:
        log.warning("%s: incomplete bag: %d of %d steps complete for every vessel%s%s", bag, K, k_target,
                    "" if run.done else " (no DONE event)", "".join(f"; {x}" for x in run.lost))
    return run


_KIND_TYPE = {"state": STATE_TYPE, "guidance_cmd": COMMAND_TYPE, "controller_diag": DIAG_TYPE,
              "quantized_input": INPUT_TYPE}


def read_run_record(bag: Path, scenario: Scenario | None = None) -> tuple[RunRecord, Scenario]:
    """The RunRecord of a recorded run and its scenario (from ``/usvf/scenario`` unless given).

    An incomplete bag gives the record of the steps complete for every vessel (logged as a warning;
    :func:`decode_run` tells the details).
    """
    run = decode_run(bag, scenario)
    return run.record, run.scenario


def _table(rows: Mapping[int, tuple], n: int) -> np.ndarray:
    """Rows k = 0..n-1 as a float array (ints, bools and floats are exact in float64 here).

    A step without a message (a realtime node that skipped it) repeats the previous step's row, as
    the receivers hold the latest value; steps before the first message take the first one."""
    if n == 0:
        return np.zeros((0, 0))
    first = rows[min(rows)]
    out, last = [], first
    for k in range(n):
        last = rows.get(k, last)
        out.append(last)
    return np.array(out, dtype=np.float64).reshape(n, -1)


def _assemble(rows: Mapping[str, list[dict[int, tuple]]], lay: Mapping[str, FlatLayout | None],
              sc: Scenario, K: int) -> RunRecord:
    """Fill a RunRecord of K steps from the flat rows (k-indexed per vessel)."""
    N = sc.N
    rec = RunRecord.empty(K=K, N=N)
    for i in range(N):
        S = _table(rows["state"][i], K + 1)
        c = lay["state"].columns  # type: ignore[union-attr]
        rec.X[:, i, :] = S[:, [c[n] for n in ("x", "y", "psi", "u", "v", "r")]]
        rec.pdot[:, i, :] = S[:, [c["x_dot"], c["y_dot"]]]
        if K == 0:
            continue
        G = _table(rows["guidance_cmd"][i], K)
        c = lay["guidance_cmd"].columns  # type: ignore[union-attr]
        for f in ("u_d", "r_d", "u_dc", "r_dc", "u_dc_dot", "r_dc_dot"):
            getattr(rec, f)[:, i] = G[:, c[f]]
        rec.ud_sat[:, i], rec.rd_sat[:, i] = G[:, c["u_sat"]] != 0, G[:, c["r_sat"]] != 0
        rec.E[:, i], rec.q[:, i], rec.z_if[:, i] = G[:, c["e"]], G[:, c["q"]], G[:, c["z_if"]]
        D = _table(rows["controller_diag"][i], K)
        c = lay["controller_diag"].columns  # type: ignore[union-attr]
        for f, col in (("tau_u", "tau_u"), ("tau_r", "tau_r"), ("s_u", "s_u"), ("s_r", "s_r"),
                       ("alpha_u", "alpha_u"), ("alpha_r", "alpha_r"), ("Fhat_u", "f_hat_u"),
                       ("Fhat_r", "f_hat_r")):
            getattr(rec, f)[:, i] = D[:, c[col]]
        c = lay["quantized_input"].columns  # type: ignore[union-attr]
        inp = rows["quantized_input"][i]
        first = inp[min(inp)]
        Q, last = [], first
        for k in range(K):  # forward-filled as in _table, exact integers and steps kept
            last = inp.get(k, last)
            Q.append(last)
        n_u = np.array([q[c["n_u"]] for q in Q], dtype=np.int64)
        n_r = np.array([q[c["n_r"]] for q in Q], dtype=np.int64)
        rec.n_u[:, i], rec.n_r[:, i] = n_u, n_r
        rec.Q_u[:, i] = n_u * np.array([q[c["o_u"]] for q in Q], dtype=np.float64)
        rec.Q_r[:, i] = n_r * np.array([q[c["o_r"]] for q in Q], dtype=np.float64)
        hull = fleet.hull_params(sc, i)
        F = [hydrodynamics(float(u), float(v), float(r), hull) for u, v, r in rec.X[:K, i, 3:6]]
        rec.F_u[:, i] = [f[0] / hull.m_u for f in F]
        rec.F_r[:, i] = [f[2] / hull.m_r for f in F]
    rec.t[:] = np.arange(K + 1) * sc.sim.dt_ctrl
    p0, p0dot, pd = reference_series(rec.t, fleet.reference_path(sc),
                                     [fleet.formation_offset(sc, i) for i in range(N)])
    rec.p0[:], rec.p0dot[:], rec.pd[:] = p0, p0dot, pd
    return rec


__all__ = [
    "BagLoss", "BagMessage", "BagReader", "BagWriter", "CHUNK_SIZE", "DecodedRun", "DefinitionNotFoundError",
    "FlatLayout",
    "INFINITE_TIME", "METADATA_VERSION", "TopicInfo", "decode_run", "expected_topics", "has_stamp",
    "header_stamp_ns", "msg_definition", "qos_dict", "qos_yaml", "read_run_record", "scenario_from_bag",
    "share_prefixes", "step_of", "type_hash",
]
