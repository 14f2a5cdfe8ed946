"""The link model of spec §16.1: deterministic, counter-based losses, delays, outages and node faults.

Pure code (no rclpy), shared by the batch simulator and the nodes: the delivery of broadcast k of
vessel j to vessel i is decided at the receiver from ``(seed, j, i, k)`` alone, so every isolation
and process layout gives the same deliveries.

* :func:`mix`, :func:`uniform` — SplitMix64 and the draw ``U_c`` exactly as §16.1 writes them;
* :class:`LinkModel` — one scenario's ``comms`` section in control steps (per-link loss, delay,
  jitter; outage and node-fault step ranges);
* :class:`LinkReceiver` — one directed link j -> i at the receiver: drops, delays (FIFO) and keeps
  the newest usable broadcast.
"""

from __future__ import annotations

import json
import math
from collections import deque
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import numpy as np

from .scenario import CommsCfg, ScenarioError, comms_from_dict

__all__ = ["MASK64", "mix", "uniform", "uniform_block", "steps_ceil", "steps_floor", "LinkParams", "LinkModel",
           "LinkReceiver", "DRAW_LOSS", "DRAW_JITTER", "PLAN_BLOCK", "link_model_from_json"]

MASK64 = (1 << 64) - 1
#: purpose c of the draws (§16.1): U_0 decides the loss, U_1 is the jitter fraction.
DRAW_LOSS = 0
DRAW_JITTER = 1
_GOLDEN = 0x9E3779B97F4A7C15
_M1 = 0xBF58476D1CE4E5B9
_M2 = 0x94D049BB133111EB
_TWO_M53 = 2.0 ** -53

T = TypeVar("T")


def mix(z: int) -> int:
    """§16.1 SplitMix64 finaliser, mod 2^64: z += 0x9E37..; z = (z ^ z>>30)·0xBF58..; z = (z ^ z>>27)·0x94D0..; z ^ z>>31."""
    z = (z + _GOLDEN) & MASK64
    z = ((z ^ (z >> 30)) * _M1) & MASK64
    z = ((z ^ (z >> 27)) * _M2) & MASK64
    return z ^ (z >> 31)


_U = np.uint64


def uniform_block(key: int, k0: int, n: int, c: int) -> np.ndarray:
    """§16.1: U_c of the n consecutive sent steps k0 .. k0+n-1 of one link (prefix ``key``, :func:`link_key`),
    vectorised in uint64 (wrapping mod 2^64 like ``& MASK64``): the same doubles as :func:`uniform` bit for bit."""
    z = np.arange(k0, k0 + n, dtype=np.int64).view(np.uint64) ^ _U(key)  # k & MASK64
    for _ in range(2):
        z = z + _U(_GOLDEN)
        z = (z ^ (z >> _U(30))) * _U(_M1)
        z = (z ^ (z >> _U(27))) * _U(_M2)
        z = z ^ (z >> _U(31))
        if _ == 0:
            z = z ^ _U(c)
    return (z >> _U(11)).astype(np.float64) * _TWO_M53


def link_key(seed: int, j: int, i: int) -> int:
    """§16.1: the per-link prefix mix(mix(mix(seed) ^ j) ^ i) of every draw on link j -> i."""
    return mix(mix(mix(seed & MASK64) ^ j) ^ i)


def uniform(seed: int, j: int, i: int, k: int, c: int) -> float:
    """§16.1: U_c = (h >> 11)·2^-53, h = mix(mix(mix(mix(mix(seed) ^ j) ^ i) ^ k) ^ c); j, i 1-based, k the sender's step."""
    return (mix(mix(link_key(seed, j, i) ^ (k & MASK64)) ^ c) >> 11) * _TWO_M53


def steps_ceil(t: float, dt: float) -> int:
    """§16.1: a duration or instant in whole control steps, ceil(t/dt − 1e-9) (0.05 s at 0.01 s is 5)."""
    return int(math.ceil(t / dt - 1e-9))


def steps_floor(t: float, dt: float) -> int:
    """§16.2: a threshold in whole control steps, floor(t/dt + 1e-9) (0.2 s at 0.01 s is 20)."""
    return int(math.floor(t / dt + 1e-9))


#: Sent steps per block of a receiver's precomputed plan (drops and arrival steps, :meth:`LinkReceiver.arrival`).
PLAN_BLOCK = 1024


@dataclass(frozen=True, slots=True)
class LinkParams:
    """§16.1: loss probability, delay (s) and jitter (s) of one directed link."""

    loss: float
    delay: float
    jitter: float


class LinkModel:
    """§16.1: a scenario's ``comms`` section for a fleet of ``n`` vessels at control step ``dt``.

    Every quantity is counted in control steps; vessel ids are 1-based."""

    def __init__(self, cfg: CommsCfg, *, n: int, dt: float) -> None:
        self.cfg = cfg
        self.n = n
        self.dt = float(dt)
        self.seed = int(cfg.seed) & MASK64
        default = LinkParams(cfg.loss, cfg.delay, cfg.jitter)
        self._links: dict[tuple[int, int], LinkParams] = {}
        for e in cfg.links:
            self._links[(e.src, e.dst)] = LinkParams(
                cfg.loss if e.loss is None else e.loss, cfg.delay if e.delay is None else e.delay,
                cfg.jitter if e.jitter is None else e.jitter)
        self._default = default
        # outages: per directed link a list of sent-step ranges [k0, k1)
        self._cut: dict[tuple[int, int], list[tuple[int, int]]] = {}
        for o in cfg.outages:
            k0, k1 = steps_ceil(o.t0, dt), steps_ceil(o.t1, dt)
            pairs = set(o.links)
            for v in o.vessels:
                pairs.update((v, w) for w in range(1, n + 1) if w != v)
                pairs.update((w, v) for w in range(1, n + 1) if w != v)
            for pr in pairs:
                self._cut.setdefault(pr, []).append((k0, k1))
        self._down: dict[tuple[int, str], list[tuple[int, int]]] = {}
        for f in cfg.node_faults:
            self._down.setdefault((f.vessel, f.node), []).append((steps_ceil(f.t0, dt), steps_ceil(f.t1, dt)))
        self.stale_steps = steps_floor(cfg.stale_after, dt)  #: §16.2 fresh if n_ij <= this
        self.lost_steps = steps_floor(cfg.lost_after, dt)  #: §16.2 stale if n_ij <= this, else lost
        self.cmd_stale_steps = steps_floor(cfg.cmd_stale_after, dt)  #: §16.3
        self.cmd_lost_steps = steps_floor(cfg.cmd_lost_after, dt)  #: §16.3

    def link(self, j: int, i: int) -> LinkParams:
        """§16.1: parameters of the directed link j -> i (the per-link entry or the defaults)."""
        return self._links.get((j, i), self._default)

    def cut(self, j: int, i: int, k: int) -> bool:
        """§16.1: broadcast k on j -> i falls into a scheduled outage."""
        for k0, k1 in self._cut.get((j, i), ()):
            if k0 <= k < k1:
                return True
        return False

    def blocked_ranges(self, j: int, i: int) -> tuple[tuple[int, int], ...]:
        """§16.1: sent-step ranges [k0, k1) whose broadcasts on j -> i are removed (outages, j's guidance node stopped)."""
        return tuple(self._cut.get((j, i), ())) + tuple(self._down.get((j, "guidance"), ()))

    def node_down(self, vessel: int, node: str, k: int) -> bool:
        """§16.3: the ``node`` ("guidance" | "controller") of ``vessel`` is stopped at step k."""
        for k0, k1 in self._down.get((vessel, node), ()):
            if k0 <= k < k1:
                return True
        return False

    def has_node_fault(self, vessel: int, node: str) -> bool:
        """§16.3: the ``node`` of ``vessel`` has a scheduled stop (if not, :meth:`node_down` is False at every k)."""
        return bool(self._down.get((vessel, node)))

    def fault_intervals(self) -> list[tuple[float, float, str]]:
        """Every outage and node fault as (t0, t1, label), for reports and figures."""
        out: list[tuple[float, float, str]] = []
        for o in self.cfg.outages:
            what = ", ".join([f"vessel {v}" for v in o.vessels] + [f"{a}->{b}" for a, b in o.links])
            out.append((o.t0, o.t1, f"outage {what}"))
        for f in self.cfg.node_faults:
            out.append((f.t0, f.t1, f"{f.node} node {f.vessel} stopped"))
        return out

    def receiver(self, j: int, i: int) -> LinkReceiver[Any]:
        """A :class:`LinkReceiver` for the directed link j -> i."""
        return LinkReceiver(self, j, i)


class LinkReceiver(Generic[T]):
    """§16.1 at receiver i for sender j: which of j's broadcasts are lost, when each becomes usable (FIFO).

    :meth:`offer` is called with broadcast k of j when the (lossless) transport delivers it; :meth:`take`
    at step k returns the newest broadcast usable at k (kept until a newer one becomes usable).

    The draws are counter-based, so the receiver plans them ahead: per block of :data:`PLAN_BLOCK` sent
    steps, the drop (outage, sender's guidance node stopped, U_0 < loss) and the step k + m_k from which
    a kept broadcast is usable, computed at once with :func:`uniform_block` (the same doubles as
    :func:`uniform`). Any k may be asked in any order (realtime receivers skip and repeat steps)."""

    __slots__ = ("j", "i", "_key", "_loss", "_m", "_dt", "_jitter", "_delay", "_model",
                 "_queue", "_a_prev", "_newest", "_cuts", "_direct", "_b0", "_plan")

    def __init__(self, model: LinkModel, j: int, i: int) -> None:
        self.j = j
        self.i = i
        self._model = model
        p = model.link(j, i)
        self._key = link_key(model.seed, j, i)
        self._loss = float(p.loss)
        self._delay = float(p.delay)
        self._jitter = float(p.jitter)
        self._dt = model.dt
        self._m = steps_ceil(p.delay, model.dt)  # fixed delay in steps (used when jitter == 0)
        self._cuts = model.blocked_ranges(j, i)
        self._queue: deque[tuple[int, T]] = deque()
        self._a_prev = -1
        self._newest: T | None = None
        #: ideal link (no loss, delay, jitter or cut): every broadcast is usable at once
        self._direct = self._loss <= 0.0 and self._m == 0 and self._jitter <= 0.0 and not self._cuts
        self._b0 = -PLAN_BLOCK - 1  # first sent step of the planned block (none yet)
        self._plan: list[int] = []  # per sent step of the block: k + m_k, or -1 if dropped

    @property
    def direct(self) -> bool:
        """An ideal link (no loss, delay, jitter, outage or stopped sender): every broadcast usable at once."""
        return self._direct

    def _fill(self, b0: int) -> None:
        """Plan the block of sent steps b0 .. b0 + PLAN_BLOCK - 1 (§16.1 exactly as dropped / delay_steps)."""
        n = PLAN_BLOCK
        ks = np.arange(b0, b0 + n, dtype=np.int64)
        drop = np.zeros(n, dtype=bool)
        for k0, k1 in self._cuts:
            drop |= (ks >= k0) & (ks < k1)
        if self._loss >= 1.0:
            drop[:] = True
        elif self._loss > 0.0:
            drop |= uniform_block(self._key, b0, n, DRAW_LOSS) < self._loss
        if self._jitter > 0.0:  # m_k = ceil((delay + U_1 jitter)/dt - 1e-9), elementwise as steps_ceil
            u1 = uniform_block(self._key, b0, n, DRAW_JITTER)
            m = np.ceil((self._delay + u1 * self._jitter) / self._dt - 1e-9).astype(np.int64)
        else:
            m = np.full(n, self._m, dtype=np.int64)
        self._plan = np.where(drop, -1, ks + m).tolist()
        self._b0 = b0

    def arrival(self, k: int) -> int:
        """§16.1: the step A'_k = k + m_k from which broadcast k is usable, or -1 if it is removed (before FIFO)."""
        q = k - self._b0
        if not 0 <= q < PLAN_BLOCK:
            self._fill(k - k % PLAN_BLOCK)
            q = k - self._b0
        return self._plan[q]

    def dropped(self, k: int) -> bool:
        """§16.1: broadcast k is removed (outage, sender's guidance node stopped, or U_0 < loss)."""
        return self.arrival(k) < 0

    def delay_steps(self, k: int) -> int:
        """§16.1: m_k = ceil((delay + U_1·jitter)/dt − 1e-9) (the fixed delay's m without jitter); -1 if dropped."""
        a = self.arrival(k)
        return -1 if a < 0 else a - k

    def offer(self, k: int, item: T) -> None:
        """Broadcast k of j reached i's transport: drop it, or queue it usable from A_k = max(k + m_k, A_prev)."""
        if self._direct:
            self._newest = item
            return
        q = k - self._b0
        if not 0 <= q < PLAN_BLOCK:
            self._fill(k - k % PLAN_BLOCK)
            q = k - self._b0
        a = self._plan[q]
        if a < 0:
            return
        if a < self._a_prev:
            a = self._a_prev
        self._a_prev = a
        self._queue.append((a, item))

    def take(self, k: int) -> T | None:
        """The newest broadcast usable at step k (None if none was ever usable)."""
        q = self._queue
        while q and q[0][0] <= k:
            self._newest = q.popleft()[1]
        return self._newest


def link_model_from_json(text: str, *, n: int, dt: float) -> LinkModel | None:
    """§16.1 for a node: its ``comms`` parameter (the section as JSON, "" = ideal links) as a LinkModel.

    Raises ScenarioError (invalid JSON or section) naming the key."""
    if not text:
        return None
    try:
        raw = json.loads(text)
    except ValueError as exc:
        raise ScenarioError(f"not valid JSON: {exc}", key="comms", source="<parameter comms>") from exc
    cfg = comms_from_dict(raw, n=n, source="<parameter comms>")
    return None if cfg is None else LinkModel(cfg, n=n, dt=dt)
