"""CDR layouts of the system's per-step messages: stamps and steps peeked from the bytes, flat layouts.

Pure (struct only). Used by the recorder (stamp and step of each message it writes), by run
decoding (:mod:`usv_tools.rundecode`) and by ``usvf export`` (one struct call per flat message).
Everything here reads XCDR1/XCDR2 bytes as ``rclpy.serialization.serialize_message`` writes them.
"""

from __future__ import annotations

import functools
import re
import struct
from dataclasses import dataclass
from typing import Any, Mapping

from .bag import DEFINITION_DELIMITER

__all__ = ["FlatLayout", "header_stamp_ns", "step_of"]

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
        own = text.split("\n" + DEFINITION_DELIMITER, 1)[0]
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
