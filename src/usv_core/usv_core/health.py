"""Realtime health (pure): deadlines measured tick to tick, and per-node liveness.

* :class:`TickDeadlines`: a tick is late by ``(t - t_previous_tick) - period``; it missed its
  deadline when that exceeds one period. Measured against the previous tick, not the absolute
  schedule, so one stall counts once instead of making every later tick "late".
* :class:`Liveness`: a node that has published nothing for ``stale_s`` is stalled (reported once
  when it stalls and once when it recovers); the longest silence per node is kept.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable

__all__ = ["TickDeadlines", "Liveness", "HEALTH_PREFIX", "liveness_change"]

#: Prefix of the RunEvent INFO text that carries the health summary as JSON.
HEALTH_PREFIX = "health "


_STALLED, _RECOVERED = " stalled: ", " recovered after "


def liveness_change(text: str) -> tuple[str, bool] | None:
    """(node, True when it stalled / False when it recovered) of a :class:`Liveness` text, else None.

    The plant sends these texts as RunEvents (a stall as WARN, a recovery as INFO); ``usvf run``
    keeps the set of stalled nodes from them for its progress line."""
    for marker, stalled in ((_STALLED, True), (_RECOVERED, False)):
        node, sep, _ = text.partition(marker)
        if sep and node.startswith("/") and " " not in node:
            return node, stalled
    return None


@dataclass
class TickDeadlines:
    """Lateness of each tick relative to the previous one."""

    period: float
    ticks: int = 0
    missed: int = 0
    worst_late: float = 0.0
    _t_prev: float | None = None
    #: lateness of every tick (s); 8 bytes a tick (1.3 MB for a 160 s run at 100 Hz)
    lates: list[float] = field(default_factory=list)

    def tick(self, t: float) -> float:
        """Note a tick at time ``t`` (s, monotonic); its lateness (s, <= 0 when on time)."""
        late = 0.0 if self._t_prev is None else (t - self._t_prev) - self.period
        self._t_prev = t
        self.ticks += 1
        self.lates.append(late)
        if late > self.period:
            self.missed += 1
        self.worst_late = max(self.worst_late, late)
        return late

    @property
    def missed_fraction(self) -> float:
        """Missed deadlines per tick."""
        return self.missed / self.ticks if self.ticks else 0.0

    def late_quantile(self, q: float) -> float:
        """The q-quantile (0..1, nearest rank) of the ticks' lateness (s; 0 before any tick)."""
        if not self.lates:
            return 0.0
        xs = sorted(self.lates)
        return xs[min(len(xs) - 1, max(0, int(round(q * len(xs))) - 1))]


@dataclass
class Liveness:
    """Last publication time per node; stalls and recoveries."""

    stale_s: float
    last: dict[str, float] = field(default_factory=dict)
    stalled: set[str] = field(default_factory=set)
    longest: dict[str, float] = field(default_factory=dict)
    stalls: dict[str, int] = field(default_factory=dict)

    def start(self, names: Iterable[str], t: float) -> None:
        """Begin watching ``names`` at time ``t``."""
        for n in names:
            self.last[n] = t
            self.longest.setdefault(n, 0.0)
            self.stalls.setdefault(n, 0)

    def seen(self, name: str, t: float) -> str | None:
        """``name`` published at ``t``; returns a text when this ends a stall."""
        prev = self.last.get(name)
        self.last[name] = t
        if prev is not None:
            self.longest[name] = max(self.longest.get(name, 0.0), t - prev)
        if name in self.stalled:
            self.stalled.discard(name)
            return f"{name}{_RECOVERED}{t - prev:.2f} s of silence" if prev is not None else None
        return None

    def check(self, t: float) -> list[str]:
        """Texts of the nodes that became stalled by time ``t``."""
        out = []
        for n, t_last in self.last.items():
            silent = t - t_last
            self.longest[n] = max(self.longest.get(n, 0.0), silent)
            if silent > self.stale_s and n not in self.stalled:
                self.stalled.add(n)
                self.stalls[n] = self.stalls.get(n, 0) + 1
                out.append(f"{n}{_STALLED}published nothing for {silent:.2f} s (> {self.stale_s:g} s)")
        return out

    def stalled_nodes(self) -> dict[str, float]:
        """Nodes that stalled at least once -> their longest silence, s."""
        return {n: round(self.longest[n], 3) for n, c in self.stalls.items() if c > 0}


def realtime_verdict(texts: Iterable[str], max_missed_fraction: float) -> tuple[dict | None, str | None]:
    """The health summary among a run's RunEvent INFO texts, and why the run is degraded (None: fine).

    Degraded: a node stalled, or more than ``max_missed_fraction`` of the ticks missed their deadline.
    """
    import json

    health = None
    for t in texts:
        if t.startswith(HEALTH_PREFIX):
            try:
                health = json.loads(t[len(HEALTH_PREFIX):])
            except ValueError:
                health = None
    if health is None:
        return None, None
    why = []
    if health.get("stalled"):
        why.append("stalled node(s): " + ", ".join(f"{n} (silent up to {s:.2f} s)"
                                                   for n, s in sorted(health["stalled"].items())))
    frac = float(health.get("missed_fraction", 0.0))
    if frac > max_missed_fraction:
        why.append(f"{health.get('missed')} of {health.get('ticks')} ticks missed their deadline "
                   f"({100 * frac:.2f} % > --max-missed-fraction {100 * max_missed_fraction:g} %; worst lateness "
                   f"{health.get('worst_late_ms')} ms)")
    return health, ("realtime run degraded: " + "; ".join(why)) if why else None
