"""Run identity and message authentication at the application level (pure: bytes in, bytes out).

Fast DDS in the PyPI wheels has no DDS-Security, so a run authenticates its own messages:
``usvf run`` creates a key file per run (:func:`create_key_file`, mode 0600 in the run
directory, never in the bag) holding a random ``run_id`` and a 256-bit HMAC key; every process
of the run reads it (node parameter ``auth_key_file``).

Where the tag lives: every authenticated message type starts with ``std_msgs/Header``; its
``frame_id`` carries ``"<frame>;<run_id>;<tag>"``. In the CDR bytes of such a message the
frame_id string starts at byte 16 (4 encapsulation + 8 stamp + 4 length), so a receiver finds the
run id and tag without deserializing, and the bag tools that skip the frame_id keep working.

The tag is ``HMAC-SHA256(key, topic || 0x00 || bytes)`` truncated to 128 bits, where ``bytes`` is
the CDR serialization with the tag characters replaced by ``0`` and trailing zero bytes removed
(DDS may append padding to a payload; a receiver deserializes exactly the bytes it verified, so
added zeros change nothing and removed ones make it undecodable); it covers every field,
including the sender (``vessel_id`` / ``node``) and the step ``k``, and the topic (a message moved
to another topic fails). Replays of an older step are refused by :class:`ReplayGuard`.

A run with authentication off (``--insecure``) still has a run id (runs are kept apart), the tag
is empty, and the key file says ``"insecure": true``.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import secrets
import stat
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Final

__all__ = [
    "KEY_FILE_NAME", "RUN_ID_CHARS", "TAG_CHARS", "FRAME_OFFSET", "AuthError", "RunKey",
    "create_key_file", "load_key_file", "new_run_id", "frame_id_span", "read_frame", "Verdict",
    "seal", "verify", "ReplayGuard",
]

#: Name of the key file in the run directory.
KEY_FILE_NAME: Final[str] = "run.key"
#: Length of a run id (hex characters).
RUN_ID_CHARS: Final[int] = 12
#: Length of a tag (hex characters: 128 bits).
TAG_CHARS: Final[int] = 32
#: Offset of the frame_id characters in the CDR bytes of a message starting with a Header.
FRAME_OFFSET: Final[int] = 16
_ZERO_TAG: Final[bytes] = b"0" * TAG_CHARS
_SEP: Final[str] = ";"


class AuthError(ValueError):
    """An unusable key file (missing, malformed, readable by others)."""


@dataclass(frozen=True, slots=True)
class RunKey:
    """A run's identity and key; ``key`` is None for an insecure run (run id only)."""

    run_id: str
    key: bytes | None = field(repr=False)

    @property
    def secure(self) -> bool:
        """Messages carry and need tags."""
        return self.key is not None

    def frame_id(self, frame: str) -> str:
        """The frame_id of a message to be sealed: ``"<frame>;<run_id>;"`` plus a zero tag when secure."""
        return f"{frame}{_SEP}{self.run_id}{_SEP}" + ("0" * TAG_CHARS if self.secure else "")


def new_run_id() -> str:
    """A random run id (RUN_ID_CHARS hex characters)."""
    return secrets.token_hex(RUN_ID_CHARS // 2)


def create_key_file(path: Path, *, insecure: bool = False, run_id: str | None = None) -> RunKey:
    """Write a new key file (mode 0600, never overwriting) and return its key."""
    rk = RunKey(run_id=run_id or new_run_id(), key=None if insecure else secrets.token_bytes(32))
    data = {"run_id": rk.run_id, "insecure": insecure, "key": rk.key.hex() if rk.key else None,
            "mac": "hmac-sha256-128", "note": "usv-formation run key: keep private, never copy into a bag"}
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as fh:
        json.dump(data, fh)
        fh.write("\n")
    return rk


def load_key_file(path: str | Path) -> RunKey:
    """Read a key file written by :func:`create_key_file`.

    Raises:
        AuthError: unreadable, malformed, or readable/writable by group or others.
    """
    p = Path(path)
    try:
        st = p.stat()
        text = p.read_text()
    except OSError as exc:
        raise AuthError(f"key file {p}: cannot read: {exc}") from None
    if st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
        raise AuthError(f"key file {p}: mode {stat.S_IMODE(st.st_mode):o} lets others read it (must be 600)")
    try:
        data = json.loads(text)
        run_id = str(data["run_id"])
        insecure = bool(data.get("insecure", False))
        key = None if insecure else bytes.fromhex(data["key"])
    except (ValueError, KeyError, TypeError) as exc:
        raise AuthError(f"key file {p}: malformed ({type(exc).__name__}: {exc})") from None
    if len(run_id) != RUN_ID_CHARS or any(c not in "0123456789abcdef" for c in run_id):
        raise AuthError(f"key file {p}: run_id must be {RUN_ID_CHARS} hex characters, got {run_id!r}")
    if key is not None and len(key) < 16:
        raise AuthError(f"key file {p}: key shorter than 128 bits")
    return RunKey(run_id=run_id, key=key)


def frame_id_span(data: bytes | bytearray) -> tuple[int, int]:
    """``(start, end)`` of the frame_id characters (without the NUL) in CDR ``data``."""
    if len(data) < FRAME_OFFSET:
        return (FRAME_OFFSET, FRAME_OFFSET)
    little = data[1] == 1  # encapsulation CDR_LE = 00 01
    (n,) = struct.unpack_from("<I" if little else ">I", data, FRAME_OFFSET - 4)
    end = FRAME_OFFSET + max(0, n - 1)
    return (FRAME_OFFSET, min(end, len(data)))


def read_frame(data: bytes | bytearray) -> tuple[str, str | None, str]:
    """``(frame, run_id, tag)`` of the frame_id in ``data``; run_id None when it carries none."""
    a, b = frame_id_span(data)
    text = bytes(data[a:b]).decode("utf-8", "replace")
    parts = text.rsplit(_SEP, 2)
    if len(parts) != 3:
        return (text, None, "")
    return (parts[0], parts[1], parts[2])


def _mac(key: bytes, topic: str, canonical: bytes | bytearray) -> bytes:
    """The tag over ``canonical`` without its trailing zero bytes: DDS may deliver a serialized
    payload with padding appended (it never changes what deserializes from it)."""
    d = hmac.new(key, topic.encode() + b"\0", hashlib.sha256)
    d.update(canonical.rstrip(b"\0"))
    return d.hexdigest()[:TAG_CHARS].encode()


def seal(rk: RunKey, topic: str, data: bytearray) -> bytearray:
    """Write the tag of CDR ``data`` (serialized with ``frame_id = rk.frame_id(frame)``) in place."""
    if rk.key is None:
        return data
    a, b = frame_id_span(data)
    if b - a < TAG_CHARS or data[b - TAG_CHARS:b] != _ZERO_TAG:
        raise ValueError("seal: the message's frame_id must end with the zero tag of RunKey.frame_id")
    data[b - TAG_CHARS:b] = _mac(rk.key, topic, data)
    return data


@dataclass(frozen=True, slots=True)
class Verdict:
    """Outcome of :func:`verify`: ``ok``; else ``foreign`` (another run's id) or a forgery, and why."""

    ok: bool
    foreign: bool = False
    reason: str = ""


_OK: Final[Verdict] = Verdict(ok=True)


def verify(rk: RunKey, topic: str, data: bytes | bytearray) -> Verdict:
    """Check the run id and (secure runs) the tag of CDR ``data`` received on ``topic``."""
    a, b = frame_id_span(data)
    text = bytes(data[a:b])
    parts = text.rsplit(b";", 2)
    if len(parts) != 3:
        return Verdict(ok=False, reason="no run identity (frame_id without run id and tag): not from this run")
    run_id = parts[1].decode("ascii", "replace")
    if run_id != rk.run_id:
        return Verdict(ok=False, foreign=True, reason=f"message of another run (run id {run_id!r})")
    if rk.key is None:
        return _OK
    tag = parts[2]
    if len(tag) != TAG_CHARS:
        return Verdict(ok=False, reason="unauthenticated (no tag)")
    canonical = bytearray(data)
    canonical[b - TAG_CHARS:b] = _ZERO_TAG
    if not hmac.compare_digest(_mac(rk.key, topic, canonical), bytes(tag)):
        return Verdict(ok=False, reason="bad authentication tag (forged or altered)")
    return _OK


class ReplayGuard:
    """Per (topic, sender): a step older than (or equal to) the newest accepted one is a replay."""

    def __init__(self) -> None:
        self._last: dict[tuple[str, str | int], int] = {}

    def fresh(self, topic: str, sender: str | int, k: int, *, allow_equal: bool = False) -> bool:
        """Accept (and remember) step ``k`` of ``sender`` on ``topic`` unless it is a replay."""
        key = (topic, sender)
        last = self._last.get(key)
        if last is not None and (k < last or (k == last and not allow_equal)):
            return False
        self._last[key] = k
        return True
