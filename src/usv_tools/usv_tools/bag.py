"""rosbag2 bags with MCAP storage: writing, streaming tolerant reading, closing and reindexing torn bags.

Knows rosbag2 and MCAP only (mcap, yaml; no rclpy, nothing of the simulator): run decoding is
:mod:`usv_tools.rundecode`. The format is what ``ros2 bag record -s mcap`` writes on Jazzy:

* one directory ``NAME/`` with ``NAME_0.mcap`` and, once closed, ``metadata.yaml`` (version 9);
* MCAP profile ``ros2``; one schema per type, encoding ``ros2msg``, holding the .msg text and every
  dependency after a line of 80 ``=`` and ``MSG: pkg/Type`` (rosbag2's LocalMessageDefinitionSource);
* channels with message encoding ``cdr`` and metadata ``offered_qos_profiles`` (YAML list) and
  ``topic_type_hash``; a ``rosbag2`` metadata record with the serialized bag metadata at close.

Writing is chunked (1 MiB, uncompressed) through an unbuffered file descriptor: every finished
chunk is in the file at once, so a killed recorder leaves a bag readable up to its last chunk. A
full disk (ENOSPC, EDQUOT, EFBIG) raises :class:`BagDiskFullError` after the bag was closed with
what fits (the failed write is cut off, summary and footer appended in place, metadata.yaml).

Reading streams: memory is bounded by the chunks overlapping in log time, never the file size.
An intact file is read by the mcap library's own seeking reader (summary, chunk indexes, log-time
order). A file without footer or summary (a killed recorder) is indexed by one sequential pass of
mcap's StreamReader, then read in log-time order chunk by chunk; the complete records of a torn
last chunk are recovered (hand-written: no mcap reader parses a record cut short) and a corrupt
chunk (CRC) is skipped. What could not be read is reported in ``BagReader.lost``.
:func:`reindex_bag` rewrites a torn bag into a closed one (``usvf reindex``).
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import functools
import heapq
import io
import json
import logging
import os
import re
import struct
import sys
import weakref
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Callable, Iterable, Iterator, Mapping, Sequence

import yaml
from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.reader import make_reader
from mcap.records import (Channel, Chunk, ChunkIndex, DataEnd, Footer, Message, MessageIndex, Schema,
                          Statistics)
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer
from mcap_ros2.decoder import DecoderFactory

log = logging.getLogger(__name__)

#: rosbag2 metadata version written (Jazzy).
METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
#: Chunk size of the MCAP writer: a killed recorder loses at most the chunk in progress.
CHUNK_SIZE = 1 << 20
LIBRARY = "usv_tools.bag (python mcap)"
METADATA_FILE = "metadata.yaml"
#: First bytes (and last bytes) of every MCAP file.
MCAP_MAGIC = b"\x89MCAP0\r\n"
#: One message: (topic, type name, log time in ns, CDR bytes).
BagMessage = tuple[str, str, int, bytes]
#: errno values of a full disk, a quota or a file-size limit (RLIMIT_FSIZE).
DISK_FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG})

# ---- message definitions -------------------------------------------------------------------------
#: Line between a type's .msg text and each dependency in a ros2msg schema.
DEFINITION_DELIMITER = "=" * 80 + "\n"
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
                out.append("\n" + DEFINITION_DELIMITER + f"MSG: {dep}\n" + append(dep, depth - 1))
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
class BagDiskFullError(OSError):
    """The disk (or quota, or file-size limit) is full: the bag was closed with what fits.

    ``errno`` is the OS error's; ``bag`` the bag directory; ``closed``: summary, footer and
    metadata.yaml could be written (else the bag is torn: ``usvf reindex`` once there is space).
    """

    def __init__(self, bag: Path, cause: OSError, *, closed: bool = False, kept: int = 0, dropped: int = 0):
        self.bag, self.closed, self.kept, self.dropped = Path(bag), closed, kept, dropped
        what = ("closed with what fit" if closed else "left torn (run `usvf reindex` once there is space)")
        super().__init__(cause.errno, f"disk full while writing bag {bag}: {os.strerror(cause.errno or 0)}; "
                         f"bag {what}: {kept} messages kept, {dropped} dropped")


class _FdSink:
    """Unbuffered write-only file for mcap.Writer: every record it writes is in the file at once.

    mcap.Writer hands over whole records per ``write``; a write that fails for a full disk is cut
    off again (ftruncate), so the file always ends at a record boundary.
    """

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o644)
        self._pos = 0
        self.full: OSError | None = None

    def write(self, data: bytes | bytearray | memoryview) -> int:
        """Write all of ``data``; on a full disk cut the partial write off and raise OSError."""
        if self.full is not None:
            raise self.full
        view = memoryview(data)
        start = self._pos
        try:
            while view:
                n = os.write(self._fd, view)
                view = view[n:]
                self._pos += n
        except OSError as exc:
            if exc.errno in DISK_FULL_ERRNOS:
                self.full = exc
                os.ftruncate(self._fd, start)
                self._pos = start
            raise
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


def _metadata(mcap_name: str, topics: Iterable[_Topic], t_min: int | None, t_max: int,
              custom_data: Mapping[str, str] | None) -> dict[str, Any]:
    """rosbag2_bagfile_information (version 9, yaml.hpp key order)."""
    topics = list(topics)
    total = sum(t.count for t in topics)
    start = t_min if t_min is not None else 0
    duration = t_max - start if t_min is not None else 0
    return {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": total,
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.type, "serialization_format": "cdr",
                                "offered_qos_profiles": t.qos, "type_description_hash": t.hash},
             "message_count": t.count}
            for t in topics],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [mcap_name],
        "files": [{"path": mcap_name, "starting_time": {"nanoseconds_since_epoch": start},
                   "duration": {"nanoseconds": duration}, "message_count": total}],
        "custom_data": dict(custom_data) if custom_data else None,
        "ros_distro": ROS_DISTRO,
    }


def write_metadata_yaml(bag_dir: Path, meta: Mapping[str, Any]) -> None:
    """Write ``metadata.yaml`` (through a temporary file and a rename)."""
    tmp = bag_dir / (METADATA_FILE + ".tmp")
    try:
        tmp.write_text(_dump({"rosbag2_bagfile_information": dict(meta)}), encoding="utf-8")
        tmp.replace(bag_dir / METADATA_FILE)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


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
        self.disk_full: BagDiskFullError | None = None

    def metadata(self) -> dict[str, Any]:
        """rosbag2_bagfile_information of what was written."""
        return _metadata(self.mcap_path.name, self.topics.values(), self.t_min, self.t_max, self.custom_data)

    def close(self) -> None:
        """Finish the MCAP file (summary, footer), then write metadata.yaml; idempotent.

        After a full disk: the file is closed in place with what it holds (:func:`close_in_place`),
        and ``disk_full`` tells what was kept.
        """
        if self.closed:
            return
        self.closed = True
        if self.sink.full is None:
            meta = self.metadata()
            try:
                try:
                    self.writer.add_metadata("rosbag2", {"serialized_metadata": _dump(meta)})
                    self.writer.finish()
                finally:
                    self.sink.close()
            except OSError as exc:
                if exc.errno not in DISK_FULL_ERRNOS:
                    raise
            else:
                write_metadata_yaml(self.path, meta)
                return
        self._close_full()

    def _close_full(self) -> None:
        """The disk filled up: close the file in place with the chunks it holds, then metadata.yaml."""
        cause = self.sink.full or OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        with contextlib.suppress(OSError):
            self.sink.close()
        closed = False
        kept = 0
        try:
            f = close_in_place(self.mcap_path)
            kept = f.message_count
            closed = f.indexed
            write_metadata_yaml(self.path, _metadata(self.mcap_path.name, _topics_of(f, self.topics), f.t_min,
                                                     f.t_max, self.custom_data))
        except OSError as exc:
            log.error("%s: could not close the bag on the full disk (%s)", self.path, exc)
            closed = False
        self.disk_full = BagDiskFullError(self.path, cause, closed=closed, kept=kept, dropped=self.total - kept)
        log.error("%s", self.disk_full)


def _topics_of(f: McapFile, known: Mapping[str, _Topic]) -> list[_Topic]:
    """Per-topic message counts of a file (QoS and hash from the writer's topics, else the channel)."""
    out: dict[str, _Topic] = {}
    for cid, n in sorted(f.channel_counts.items()):
        ch = f.channels.get(cid)
        if ch is None:
            continue
        t = out.get(ch.topic)
        if t is None:
            k = known.get(ch.topic)
            if k is not None:
                t = _Topic(k.name, k.type, k.qos, k.hash, cid)
            else:
                s = f.schemas.get(ch.schema_id)
                qos = yaml.safe_load(ch.metadata.get("offered_qos_profiles", "") or "[]") or []
                t = _Topic(ch.topic, s.name if s else "", qos, ch.metadata.get("topic_type_hash", ""), cid)
            out[ch.topic] = t
        t.count += n
    for name, k in known.items():  # topics registered but without a message in the file
        if name not in out:
            out[name] = _Topic(k.name, k.type, k.qos, k.hash, k.channel)
    return list(out.values())


class BagWriter:
    """Writes a rosbag2 bag directory with one MCAP file (context manager; close is idempotent).

    ``path/`` must not exist or be empty. The file is ``path/<path.name>_0.mcap``; ``close`` (also on
    an exception inside ``with`` and at interpreter exit) finishes it and writes ``metadata.yaml``.
    A full disk raises :class:`BagDiskFullError` from ``write``/``flush``/``close``, the bag closed.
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
        """True once close() ran (also after a full disk)."""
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
        with self._full_disk():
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
        t.seq += 1
        t.count += 1
        s.total += 1
        if s.t_min is None or log_time_ns < s.t_min:
            s.t_min = log_time_ns
        if log_time_ns > s.t_max:
            s.t_max = log_time_ns
        try:
            self._add(t.channel, log_time_ns, data, log_time_ns if publish_time_ns is None else publish_time_ns,
                      t.seq - 1)
        except OSError as exc:
            if exc.errno in DISK_FULL_ERRNOS:
                self._raise_full()
            raise

    def flush(self) -> None:
        """Write the chunk in progress now (bounds what a crash loses; smaller chunks)."""
        if not self._s.closed:
            with self._full_disk():
                self._s.writer.flush()

    def topics(self) -> list[TopicInfo]:
        """The registered topics with their message counts so far."""
        return [TopicInfo(name=t.name, type=t.type, qos=tuple(t.qos), type_hash=t.hash, message_count=t.count)
                for t in self._topics.values()]

    def counts(self) -> dict[str, int]:
        """Messages written per topic."""
        return {t.name: t.count for t in self._topics.values()}

    def close(self) -> None:
        """Finish the MCAP file and write metadata.yaml (idempotent); BagDiskFullError on a full disk."""
        was_closed = self._s.closed
        self._finalizer()
        if not was_closed and self._s.disk_full is not None:
            raise self._s.disk_full

    def _raise_full(self) -> None:
        """Close the bag with what fits and raise its BagDiskFullError."""
        self._finalizer()
        assert self._s.disk_full is not None
        raise self._s.disk_full

    def _full_disk(self) -> _FullDisk:
        return _FullDisk(self)


class _FullDisk:
    """Context manager of BagWriter: an OSError of a full disk closes the bag and raises BagDiskFullError."""

    def __init__(self, w: BagWriter) -> None:
        self.w = w

    def __enter__(self) -> None:
        return None

    def __exit__(self, typ: type | None, exc: BaseException | None, tb: object) -> bool:
        if isinstance(exc, OSError) and not isinstance(exc, BagDiskFullError) and exc.errno in DISK_FULL_ERRNOS:
            self.w._raise_full()
        return False

# ---- reader ------------------------------------------------------------------------------------
_OP_CHUNK, _OP_MESSAGE, _OP_SCHEMA, _OP_CHANNEL = 0x06, 0x05, 0x03, 0x04
_REC = struct.Struct("<BQ")
_CHUNK_HEAD = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, compression length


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


@dataclass(frozen=True, kw_only=True)
class _Block:
    """A block of messages of a file: a chunk, the readable part of a torn chunk, or one unchunked message."""

    kind: str  #: "chunk" | "torn" | "message"
    offset: int  #: of the record (its opcode byte)
    length: int  #: of the record (opcode, length and body), or to the end of the file for "torn"
    start: int  #: first log time
    end: int  #: last log time
    channels: frozenset[int] | None  #: channel ids in it (None: unknown)
    index_offsets: Mapping[int, int] = field(default_factory=dict)  #: MessageIndex offset per channel
    index_length: int = 0
    compression: str = ""
    compressed_size: int = 0  #: of the chunk's records
    uncompressed_size: int = 0


def _crc_reason(exc: BaseException) -> str:
    return f"CRC mismatch ({exc})" if isinstance(exc, CRCValidationError) else f"{type(exc).__name__}: {exc}"


def _torn_records(body: bytes) -> list[Any]:
    """The complete records of a torn uncompressed chunk's body (from its opcode+length on).

    Hand-written: mcap's readers take a chunk as a whole (Chunk.read, then its CRC) and cannot parse
    one cut short. Only the framing (opcode, length) is walked here; each complete record is parsed
    by mcap's own record classes. A compressed torn chunk gives nothing (its stream is cut).
    """
    if len(body) < 9 + _CHUNK_HEAD.size:
        return []
    _, _, _, _, clen = _CHUNK_HEAD.unpack_from(body, 9)
    off = 9 + _CHUNK_HEAD.size + clen + 8
    if off > len(body) or body[9 + _CHUNK_HEAD.size:9 + _CHUNK_HEAD.size + clen]:
        return []
    out: list[Any] = []
    pos, n = off, len(body)
    while pos + 9 <= n:
        op, length = _REC.unpack_from(body, pos)
        end = pos + 9 + length
        if end > n:
            break
        stream = ReadDataStream(io.BytesIO(body[pos + 9:end]))
        if op == _OP_MESSAGE:
            out.append(Message.read(stream, length))
        elif op == _OP_SCHEMA:
            out.append(Schema.read(stream))
        elif op == _OP_CHANNEL:
            out.append(Channel.read(stream))
        pos = end
    return out


class McapFile:
    """One MCAP file, read message by message (memory bounded by the chunks overlapping in time).

    ``indexed``: footer and summary with chunk indexes are intact (the file was closed); then the
    mcap library's SeekingReader reads it. Otherwise one pass of mcap's StreamReader at open finds
    the schemas, channels and chunks up to the first unreadable record (``losses``), and messages
    are read chunk by chunk in log-time order.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.losses: list[BagLoss] = []
        self.blocks: list[_Block] = []
        self.channel_counts: dict[int, int] = {}  #: messages per channel (scanned files only)
        self.t_min: int | None = None
        self.t_max = 0
        self.data_end = 0  #: end of the last complete data-section record (scanned files)
        self.summary_statistics: Statistics | None = None
        self.indexed = self._open_indexed()
        if not self.indexed:
            self._scan()

    @property
    def message_count(self) -> int:
        """Messages in the file (summary statistics, or counted by the scan)."""
        if self.summary_statistics is not None:
            return self.summary_statistics.message_count
        return sum(self.channel_counts.values())

    # ---- opening ---------------------------------------------------------------------------------
    def _open_indexed(self) -> bool:
        """Schemas, channels and chunks from the summary; False when footer or summary is missing/bad."""
        try:
            with self.path.open("rb") as fh:
                summary = make_reader(fh).get_summary()
        except Exception:  # noqa: BLE001 - no magic, no footer, a torn summary: scan instead
            return False
        if summary is None or (not summary.chunk_indexes and summary.statistics is not None
                               and summary.statistics.message_count > 0):
            return False  # no summary, or unchunked messages (no index to read them by)
        self.schemas = dict(summary.schemas)
        self.channels = dict(summary.channels)
        self.summary_statistics = summary.statistics
        st = summary.statistics
        if st is not None:
            self.channel_counts = dict(st.channel_message_counts)
            if st.message_count:
                self.t_min, self.t_max = st.message_start_time, st.message_end_time
        self.blocks = [_Block(kind="chunk", offset=c.chunk_start_offset, length=c.chunk_length,
                              start=c.message_start_time, end=c.message_end_time,
                              channels=frozenset(c.message_index_offsets) or None,
                              index_offsets=dict(c.message_index_offsets), index_length=c.message_index_length,
                              compression=c.compression, compressed_size=c.compressed_size,
                              uncompressed_size=c.uncompressed_size)
                       for c in summary.chunk_indexes]
        return True

    def _note(self, log_time: int, channel_id: int) -> None:
        self.channel_counts[channel_id] = self.channel_counts.get(channel_id, 0) + 1
        if self.t_min is None or log_time < self.t_min:
            self.t_min = log_time
        if log_time > self.t_max:
            self.t_max = log_time

    def _add_records(self, records: Iterable[Any]) -> tuple[set[int], int, int]:
        """Register schemas/channels of records; (channel ids, first, last log time) of their messages."""
        ids: set[int] = set()
        t0, t1 = None, 0
        for r in records:
            if isinstance(r, Message):
                ids.add(r.channel_id)
                self._note(r.log_time, r.channel_id)
                t0 = r.log_time if t0 is None else min(t0, r.log_time)
                t1 = max(t1, r.log_time)
            elif isinstance(r, Schema):
                self.schemas.setdefault(r.id, r)
            elif isinstance(r, Channel):
                self.channels.setdefault(r.id, r)
        return ids, (t0 if t0 is not None else 0), t1

    def _scan(self) -> None:
        """Index a file without a usable summary: mcap's StreamReader over the top-level records."""
        size = self.path.stat().st_size
        with self.path.open("rb") as fh:
            if fh.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                self.losses.append(BagLoss(file=self.path, offset=0, bytes_unread=size, messages_recovered=0,
                                           reason="no MCAP magic"))
                return
            fh.seek(0)
            records = StreamReader(fh, emit_chunks=True, record_size_limit=max(size, 1)).records
            pos = self.data_end = len(MCAP_MAGIC)
            last_chunk: int | None = None
            while True:
                try:
                    rec = next(records)
                except StopIteration:
                    break
                except Exception as exc:  # noqa: BLE001 - a torn or unparsable record ends the data
                    self._tail(fh, pos, size, exc)
                    break
                end = fh.tell()
                if isinstance(rec, (DataEnd, Footer)):
                    break  # the summary repeats schemas and channels only
                if isinstance(rec, Chunk):
                    last_chunk = None
                    try:
                        chunk_records = breakup_chunk(rec, validate_crc=True)
                    except Exception as exc:  # noqa: BLE001 - skip a corrupt chunk, keep the rest
                        self.losses.append(BagLoss(file=self.path, offset=pos, bytes_unread=end - pos,
                                                   messages_recovered=0,
                                                   reason=f"corrupt chunk skipped: {_crc_reason(exc)}"))
                    else:
                        ids, _, _ = self._add_records(chunk_records)
                        if ids:
                            last_chunk = len(self.blocks)
                            self.blocks.append(_Block(kind="chunk", offset=pos, length=end - pos,
                                                      start=rec.message_start_time, end=rec.message_end_time,
                                                      channels=frozenset(ids), compression=rec.compression,
                                                      compressed_size=len(rec.data),
                                                      uncompressed_size=rec.uncompressed_size))
                elif isinstance(rec, MessageIndex):
                    if last_chunk is not None:  # the message indexes of the chunk just before
                        b = self.blocks[last_chunk]
                        self.blocks[last_chunk] = dataclasses.replace(
                            b, index_offsets={**b.index_offsets, rec.channel_id: pos},
                            index_length=b.index_length + end - pos)
                elif isinstance(rec, Message):
                    last_chunk = None
                    self._note(rec.log_time, rec.channel_id)
                    self.blocks.append(_Block(kind="message", offset=pos, length=end - pos, start=rec.log_time,
                                              end=rec.log_time, channels=frozenset({rec.channel_id})))
                else:
                    self._add_records([rec])
                pos = self.data_end = end

    def _tail(self, fh: IO[bytes], pos: int, size: int, exc: BaseException) -> None:
        """Record the unreadable tail from ``pos``; recover the complete records of a torn chunk."""
        fh.seek(pos)
        head = fh.read(9)
        recovered = 0
        if len(head) < 9:
            reason = "file ends inside a record header" if pos < size else "file ends without footer"
        else:
            op, length = _REC.unpack_from(head, 0)
            if pos + 9 + length > size:
                reason = f"record (opcode {op:#04x}) torn at the end of the file"
                if op == _OP_CHUNK and size - pos <= 2 * CHUNK_SIZE + (64 << 20):
                    fh.seek(pos)
                    records = _torn_records(fh.read(size - pos))
                    ids, t0, t1 = self._add_records(records)
                    recovered = sum(isinstance(r, Message) for r in records)
                    if recovered:
                        self.blocks.append(_Block(kind="torn", offset=pos, length=size - pos, start=t0, end=t1,
                                                  channels=frozenset(ids)))
            else:
                reason = f"unreadable record (opcode {op:#04x}): {type(exc).__name__}: {exc}"
        self.losses.append(BagLoss(file=self.path, offset=pos, bytes_unread=size - pos,
                                   messages_recovered=recovered, reason=reason))

    # ---- messages ----------------------------------------------------------------------------------
    def _load(self, fh: IO[bytes], b: _Block) -> list[Any]:
        """The records of one block ([] for a corrupt chunk, recorded in ``losses``)."""
        fh.seek(b.offset)
        if b.kind == "torn":
            return _torn_records(fh.read(b.length))
        try:
            op, length = _REC.unpack(fh.read(9))
            stream = ReadDataStream(fh)
            if b.kind == "message":
                return [Message.read(stream, length)]
            return breakup_chunk(Chunk.read(stream), validate_crc=True)
        except Exception as exc:  # noqa: BLE001 - a corrupt chunk of an indexed file: skip it
            if not any(x.offset == b.offset for x in self.losses):
                self.losses.append(BagLoss(file=self.path, offset=b.offset, bytes_unread=b.length,
                                           messages_recovered=0, reason=f"corrupt chunk skipped: {_crc_reason(exc)}"))
            return []

    def _merged(self, ids: set[int] | None) -> Iterator[Message]:
        """Messages of the channels ``ids`` (None: all) in log-time order, one block loaded at a time.

        The order is mcap's (log time, then chunk offset, then position in the chunk): the block
        of the earliest start is loaded only when its start time is next (mcap's own scheme,
        which mcap's readers apply only with a summary).
        """
        heap: list[tuple[int, int, int, Any]] = [
            (b.start, b.offset, -1, b) for b in self.blocks
            if ids is None or b.channels is None or not b.channels.isdisjoint(ids)]
        heapq.heapify(heap)
        with self.path.open("rb") as fh:
            while heap:
                t, off, idx, item = heapq.heappop(heap)
                if idx >= 0:
                    yield item
                    continue
                for j, r in enumerate(self._load(fh, item)):
                    if isinstance(r, Message) and (ids is None or r.channel_id in ids):
                        heapq.heappush(heap, (r.log_time, off, j, r))

    def messages(self, topics: set[str] | None) -> Iterator[tuple[int, Channel, bytes]]:
        """(log time, channel, data) of the topics (None: all) in log-time order, streamed."""
        ids = None if topics is None else {c.id for c in self.channels.values() if c.topic in topics}
        if ids is not None and not ids:
            return
        ch = self.channels
        last_t, at_last = -1, 0
        if self.indexed:
            try:
                with self.path.open("rb") as fh:
                    reader = make_reader(fh, validate_crcs=True)
                    for _, channel, m in reader.iter_messages(topics=topics,
                                                              log_time_order=True):
                        if m.log_time == last_t:
                            at_last += 1
                        else:
                            last_t, at_last = m.log_time, 1
                        yield m.log_time, channel, m.data
                return
            except Exception as exc:  # noqa: BLE001 - a corrupt chunk: go on with the tolerant reader
                log.warning("%s: %s; skipping the unreadable chunk", self.path, _crc_reason(exc))
        for m in self._merged(ids):
            if m.log_time < last_t:
                continue  # yielded by the seeking reader before it failed (same order)
            if m.log_time == last_t and at_last > 0:
                at_last -= 1
                continue
            c = ch.get(m.channel_id)
            if c is not None:
                yield m.log_time, c, m.data

    def file_order(self) -> Iterator[tuple[Channel, Message]]:
        """Every readable message with its channel in file order (for rewriting a file)."""
        with self.path.open("rb") as fh:
            for b in sorted(self.blocks, key=lambda b: b.offset):
                for r in self._load(fh, b):
                    if isinstance(r, Message) and r.channel_id in self.channels:
                        yield self.channels[r.channel_id], r


class BagReader:
    """Reads a bag directory (with or without metadata.yaml) or one .mcap file, tolerating torn tails.

    ``messages()`` streams (memory independent of the bag's size). ``lost`` lists what could not
    be read (empty when the bag is intact). A file without footer or summary is indexed at open;
    damage inside a file with an intact summary shows up once ``messages()`` has read it.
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
                except (yaml.YAMLError, KeyError, TypeError, AttributeError) as exc:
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
        self._files = [McapFile(f) for f in files]
        self._decoders: dict[str, Callable[[bytes], Any]] = {}
        self._factory = DecoderFactory()

    @property
    def mcap_files(self) -> tuple[McapFile, ...]:
        """The opened MCAP files."""
        return tuple(self._files)

    @property
    def closed(self) -> bool:
        """The bag was closed by its writer: every file has footer and summary, and (for a bag
        directory) metadata.yaml is there. False for a bag left by a killed recorder."""
        return all(f.indexed for f in self._files) and (self.metadata is not None or not self.path.is_dir())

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
        """(topic, type, log time ns, CDR bytes) of every readable message, in log-time order (streamed)."""
        wanted = None if topics is None else set(topics)
        iters = []
        for f in self._files:
            types = {c.id: (f.schemas[c.schema_id].name if c.schema_id in f.schemas else "")
                     for c in f.channels.values()}
            iters.append(((t, ch.topic, types.get(ch.id, ""), d) for t, ch, d in f.messages(wanted)))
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

# ---- closing and reindexing torn files ----------------------------------------------------------
def _summary_bytes(f: McapFile, summary_start: int) -> bytes:
    """DataEnd, summary section (schemas, channels, statistics, chunk indexes) and footer + magic."""
    b = RecordBuilder()
    DataEnd(data_section_crc=0).write(b)
    head = b.end()
    s = RecordBuilder()
    for sc in f.schemas.values():
        sc.write(s)
    for ch in f.channels.values():
        ch.write(s)
    chunks = [x for x in f.blocks if x.kind == "chunk"]
    Statistics(message_count=f.message_count, schema_count=len(f.schemas), channel_count=len(f.channels),
               attachment_count=0, metadata_count=0, chunk_count=len(chunks),
               message_start_time=f.t_min or 0, message_end_time=f.t_max,
               channel_message_counts=dict(f.channel_counts)).write(s)
    for x in chunks:
        ChunkIndex(message_start_time=x.start, message_end_time=x.end, chunk_start_offset=x.offset,
                   chunk_length=x.length, message_index_offsets=dict(x.index_offsets),
                   message_index_length=x.index_length, compression=x.compression,
                   compressed_size=x.compressed_size, uncompressed_size=x.uncompressed_size).write(s)
    Footer(summary_start=summary_start + len(head), summary_offset_start=0, summary_crc=0).write(s)
    return head + s.end() + MCAP_MAGIC


def close_in_place(path: Path) -> McapFile:
    """Close an MCAP file left without footer: cut its torn tail, append summary and footer.

    Used on a full disk (no space for a copy): when the summary does not fit, the last chunks are
    cut off one by one until it does (what fits is kept). Keeps every other complete record; the
    readable part of a torn last chunk is dropped (:func:`reindex_bag` keeps it, by rewriting).
    Returns the file as re-read; raises OSError when not even an empty summary fits.
    """
    f = McapFile(path)
    if f.indexed:
        return f
    if any(x.reason == "no MCAP magic" for x in f.losses):
        raise ValueError(f"{path}: not an MCAP file")
    blocks = sorted((x for x in f.blocks if x.kind != "torn"), key=lambda x: x.offset)
    per_block: list[dict[int, int]] = []
    with path.open("rb") as fh:
        for x in blocks:
            c: dict[int, int] = {}
            for r in f._load(fh, x):
                if isinstance(r, Message):
                    c[r.channel_id] = c.get(r.channel_id, 0) + 1
            per_block.append(c)
    end = f.data_end
    fd = os.open(path, os.O_WRONLY | getattr(os, "O_CLOEXEC", 0))
    try:
        while True:
            f.blocks = blocks
            f.channel_counts = {}
            for c in per_block:
                for cid, n in c.items():
                    f.channel_counts[cid] = f.channel_counts.get(cid, 0) + n
            f.t_min = min((x.start for x in blocks), default=None)
            f.t_max = max((x.end for x in blocks), default=0)
            tail = _summary_bytes(f, end)
            os.ftruncate(fd, end)
            try:
                view = memoryview(tail)
                pos = end
                while view:
                    n = os.pwrite(fd, view, pos)
                    view, pos = view[n:], pos + n
                os.fsync(fd)
                break
            except OSError as exc:
                os.ftruncate(fd, end)
                if exc.errno not in DISK_FULL_ERRNOS or not blocks:
                    raise
                end = blocks[-1].offset  # make room: drop the last chunk (and its message indexes)
                blocks, per_block = blocks[:-1], per_block[:-1]
                log.warning("%s: no room for the summary; dropping the last chunk (from offset %d)", path, end)
    finally:
        os.close(fd)
    return McapFile(path)


@dataclass(frozen=True, kw_only=True)
class ReindexResult:
    """What ``usvf reindex`` did to one bag."""

    bag: Path
    files: tuple[Path, ...]
    was_closed: bool  #: nothing to do: every file had footer and summary, and metadata.yaml was there
    messages: int  #: messages in the reindexed bag
    messages_recovered: int  #: of them, read from torn chunks
    chunks_dropped: int  #: corrupt chunks skipped, plus a torn record that gave no message
    bytes_dropped: int
    lost: tuple[BagLoss, ...]

    def summary(self) -> str:
        """One line for the console."""
        if self.was_closed:
            return f"{self.bag}: already closed (footer, summary and metadata.yaml intact); nothing to do"
        return (f"{self.bag}: reindexed {len(self.files)} file(s): {self.messages} messages kept "
                f"({self.messages_recovered} recovered from a torn chunk); lost {self.bytes_dropped} bytes "
                f"({self.chunks_dropped} chunk(s) or torn record(s))")


def reindex_bag(path: Path | str) -> ReindexResult:
    """Rewrite a torn bag (killed recorder: no footer/summary, torn last chunk, no metadata.yaml) into a
    closed rosbag2 MCAP bag with summary, footer and metadata.yaml, as ``ros2 bag reindex`` does.

    Each file without a usable summary is rewritten (messages in file order, their channels,
    schemas, times and sequence numbers kept) to a temporary file beside it, then renamed over
    it; metadata.yaml is rebuilt from all files. Streams: memory independent of the bag's size.
    """
    bag = Path(path)
    if bag.is_file():
        bag_dir, files = bag.parent, [bag]
    elif bag.is_dir():
        bag_dir, files = bag, sorted(bag.glob("*.mcap"), key=_split_index)
    else:
        raise FileNotFoundError(f"no bag at {bag}")
    if not files:
        raise FileNotFoundError(f"no .mcap file in {bag}")
    opened = [McapFile(f) for f in files]
    for f in opened:
        if any(x.reason == "no MCAP magic" for x in f.losses):
            raise ValueError(f"{f.path}: not an MCAP file (no MCAP magic)")
    was_closed = all(f.indexed for f in opened) and (bag_dir / METADATA_FILE).is_file()
    lost: list[BagLoss] = []
    recovered = 0
    for i, f in enumerate(opened):
        if f.indexed:
            continue
        lost += f.losses
        recovered += sum(x.messages_recovered for x in f.losses)
        opened[i] = _rewrite(f)
    topics: dict[str, _Topic] = {}
    t_min: int | None = None
    t_max = 0
    for f in opened:
        for t in _topics_of(f, {}):
            if t.name in topics:
                topics[t.name].count += t.count
            else:
                topics[t.name] = t
        if f.t_min is not None:
            t_min = f.t_min if t_min is None else min(t_min, f.t_min)
            t_max = max(t_max, f.t_max)
    if not was_closed and bag.is_dir():
        meta = _metadata(opened[0].path.name, topics.values(), t_min, t_max, None)
        meta["relative_file_paths"] = [f.path.name for f in opened]
        meta["files"] = [{"path": f.path.name, "starting_time": {"nanoseconds_since_epoch": f.t_min or 0},
                          "duration": {"nanoseconds": f.t_max - (f.t_min or 0) if f.t_min is not None else 0},
                          "message_count": f.message_count} for f in opened]
        write_metadata_yaml(bag_dir, meta)
    dropped = [x for x in lost if not (x.messages_recovered and "torn" in x.reason)]
    return ReindexResult(bag=bag, files=tuple(f.path for f in opened), was_closed=was_closed,
                         messages=sum(f.message_count for f in opened), messages_recovered=recovered,
                         chunks_dropped=sum(1 for x in dropped if x.bytes_unread > 0),
                         bytes_dropped=sum(x.bytes_unread for x in lost), lost=tuple(lost))


def _rewrite(f: McapFile) -> McapFile:
    """Write the readable messages of ``f`` to a new closed MCAP file and rename it over ``f``."""
    tmp = f.path.with_name(f".{f.path.name}.reindex.tmp")
    tmp.unlink(missing_ok=True)
    sink = _FdSink(tmp)
    try:
        w = Writer(sink, chunk_size=CHUNK_SIZE, compression=CompressionType.NONE, enable_crcs=True)
        w.start(profile="ros2", library=LIBRARY)
        schema_ids: dict[int, int] = {}
        channel_ids: dict[int, int] = {}
        for sid, s in sorted(f.schemas.items()):
            schema_ids[sid] = w.register_schema(name=s.name, encoding=s.encoding, data=s.data)
        for cid, c in sorted(f.channels.items()):
            channel_ids[cid] = w.register_channel(topic=c.topic, message_encoding=c.message_encoding,
                                                  schema_id=schema_ids.get(c.schema_id, 0),
                                                  metadata=dict(c.metadata))
        for c, m in f.file_order():
            w.add_message(channel_ids[c.id], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()
        sink.close()
        os.replace(tmp, f.path)
    except BaseException:
        with contextlib.suppress(OSError):
            sink.close()
        tmp.unlink(missing_ok=True)
        raise
    return McapFile(f.path)

__all__ = [
    "BagDiskFullError", "BagLoss", "BagMessage", "BagReader", "BagWriter", "CHUNK_SIZE", "DEFINITION_DELIMITER",
    "DISK_FULL_ERRNOS", "DefinitionNotFoundError", "INFINITE_TIME", "MCAP_MAGIC", "METADATA_FILE",
    "METADATA_VERSION", "McapFile", "ReindexResult", "TopicInfo", "close_in_place", "has_stamp", "msg_definition",
    "qos_dict", "qos_yaml", "reindex_bag", "share_prefixes", "type_hash", "write_metadata_yaml",
]
