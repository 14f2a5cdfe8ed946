"""Lockstep bookkeeping of a per-vessel node, pure (no rclpy): inputs by step k (docs/PROTOCOL.md).

A guidance node steps k once it holds state k, contacts k and every neighbour's broadcast k; a
controller node once it holds state k and guidance_cmd k. :class:`LockstepInbox` buffers the
inputs by k, says which message is unacceptable (a step from the past, too far ahead, a second
copy) and when the oldest open step is complete. The node measures how long it waits.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Iterable, Mapping, Sequence
from operator import attrgetter
from typing import Any

__all__ = ["MAX_LEAD", "LockstepInbox", "stamp_ns", "dt_nanoseconds", "nonfinite_fields", "FiniteCheck"]

#: How many steps beyond the next open step an input may belong to. Under the protocol it is 0
#: (the plant publishes state k + 1 only after every vessel's input k, which needs this node's
#: output k); one step of slack is accepted, anything further is "far future" bad data.
MAX_LEAD = 1


def dt_nanoseconds(dt_ctrl: float) -> int:
    """dt_ctrl in integer nanoseconds (the unit every header.stamp is computed in)."""
    return round(dt_ctrl * 1e9)


def stamp_ns(k: int, dt_ns: int) -> int:
    """t_k = k * dt_ctrl in integer nanoseconds, from k (never accumulated; spec §8.1)."""
    return k * dt_ns


def nonfinite_fields(msg: Any, names: Iterable[str]) -> list[str]:
    """Names of the float (or float-array) fields of ``msg`` holding a NaN or an infinity."""
    bad: list[str] = []
    isfinite = math.isfinite
    for name in names:
        v = getattr(msg, name)
        if isinstance(v, float):
            if not isfinite(v):
                bad.append(name)
        elif not all(isfinite(x) for x in v):
            bad.append(name)
    return bad


class FiniteCheck:
    """Which float fields of a message are non-finite; one sum on the fast path (every field finite)."""

    __slots__ = ("_names", "_get", "_arrays")

    def __init__(self, scalars: Sequence[str], arrays: Sequence[str] = ()) -> None:
        """``scalars``: float fields; ``arrays``: float-array fields."""
        self._names = (*scalars, *arrays)
        if len(scalars) > 1:
            self._get = attrgetter(*scalars)
        elif scalars:
            self._get = lambda m, _n=scalars[0]: (getattr(m, _n),)
        else:
            self._get = lambda m: ()
        self._arrays = tuple(arrays)

    def __call__(self, msg: Any) -> list[str]:
        """The non-finite fields of ``msg`` (empty when all are finite)."""
        total = sum(self._get(msg))
        for name in self._arrays:
            total += sum(getattr(msg, name))
        if math.isfinite(total):  # a NaN or an infinity anywhere makes the sum non-finite
            return []
        return nonfinite_fields(msg, self._names)  # (empty too when only the sum overflowed)


class LockstepInbox:
    """Inputs of the open steps by k; step ``next`` fires when every key it needs is present.

    ``stride``: the node steps at k = start, start + stride, ... only (a guidance node with
    sim.dt_guid = m·dt_ctrl: stride m). ``every``: {key: p}: that input comes at the steps with
    k % p == 0 only (a controller's guidance_cmd: p = m); by default every key at every step."""

    __slots__ = ("_keys", "_n_keys", "next", "max_lead", "_steps", "waiting_since", "stride", "_every")

    def __init__(self, keys: Iterable[Hashable], *, start: int = 0, max_lead: int = MAX_LEAD, stride: int = 1,
                 every: Mapping[Hashable, int] | None = None) -> None:
        """``keys``: the inputs one step needs (e.g. "state", "contacts", neighbour ids)."""
        self._keys = frozenset(keys)
        if not self._keys:
            raise ValueError("LockstepInbox: keys must not be empty")
        if int(stride) < 1:
            raise ValueError(f"LockstepInbox: stride must be >= 1 (got {stride!r})")
        self._every = {key: int(p) for key, p in (every or {}).items() if int(p) > 1}
        if set(self._every) - self._keys or len(self._every) == len(self._keys):
            raise ValueError("LockstepInbox: every must name some of keys, not all")
        self._n_keys = len(self._keys)
        self.stride = int(stride)
        self.next = int(start)  #: the oldest step not computed yet
        self.max_lead = int(max_lead)
        self._steps: dict[int, dict[Hashable, Any]] = {}
        #: time of the first input of step ``next`` (the node's clock), None when nothing is pending
        self.waiting_since: float | None = None

    @property
    def keys(self) -> frozenset:
        """The inputs one step needs."""
        return self._keys

    def needed(self, k: int) -> int:
        """Number of inputs step k needs."""
        if not self._every:
            return self._n_keys
        return self._n_keys - sum(1 for p in self._every.values() if k % p)

    def reject_reason(self, key: Hashable, k: int) -> str | None:
        """Why an input ``key`` of step ``k`` must not be taken (None: it is acceptable)."""
        if key not in self._keys:
            return f"unexpected input {key!r}"
        if self.stride > 1 and k % self.stride:
            return f"step {k} is not a step of this node (it steps every {self.stride} control steps)"
        p = self._every.get(key)
        if p is not None and k % p:
            return f"unexpected input {key!r} at step {k} (it comes at the steps k % {p} == 0 only)"
        if k < self.next:
            return f"step {k} is from the past (next step is {self.next})"
        if k > self.next + self.max_lead * self.stride:
            return f"step {k} is too far ahead (next step is {self.next})"
        got = self._steps.get(k)
        if got is not None and key in got:
            return f"a second message for step {k}"
        return None

    def put(self, key: Hashable, k: int, value: Any, now: float = 0.0) -> bool:
        """Keep an accepted input; True when step ``next`` is now complete (call :meth:`pop`)."""
        got = self._steps.get(k)
        if got is None:
            got = self._steps[k] = {}
        got[key] = value
        if k == self.next and self.waiting_since is None:
            self.waiting_since = now
        return k == self.next and len(got) == self.needed(k)

    def ready(self) -> bool:
        """Step ``next`` has every input."""
        got = self._steps.get(self.next)
        return got is not None and len(got) == self.needed(self.next)

    def pop(self, now: float = 0.0) -> tuple[int, dict[Hashable, Any]]:
        """(k, inputs) of the complete step ``next``; forget it and open ``next + stride``."""
        k = self.next
        got = self._steps.pop(k)
        if len(got) != self.needed(k):
            self._steps[k] = got
            raise RuntimeError(f"step {k} is not complete: missing {self.missing()}")
        self.next = k + self.stride
        self.waiting_since = now if self._steps.get(self.next) else None
        return k, got

    def missing(self) -> list[Hashable]:
        """Inputs of step ``next`` not there yet (sorted by their text)."""
        got = self._steps.get(self.next, {})
        k, every = self.next, self._every
        return sorted((key for key in self._keys if key not in got and not (key in every and k % every[key])),
                      key=str)

    def pending(self) -> bool:
        """Some input of step ``next`` is there (the node is waiting for the rest)."""
        return bool(self._steps.get(self.next))

    def waited(self, now: float) -> float:
        """Seconds since the first input of step ``next`` (0 when nothing is pending)."""
        return 0.0 if self.waiting_since is None else now - self.waiting_since
