"""Guidance with stale and lost neighbours, spec §16.2 (pure; run by the batch simulator and the nodes).

Per communication neighbour j of vessel i the receiver keeps its newest usable broadcast (the link
model of :mod:`usv_core.comms` decides which) and classifies its age in control steps:

* :func:`classify` — fresh / stale / lost from ``n_ij = k − k_j``;
* :func:`dead_reckon` — ``h_j ← h_j + α_ij ḣ_j`` before (G3);
* :func:`ramp_factor` — ``ρ_ij = min(1, (t_k − t_ret)/1 s)`` of an edge that returns;
* :class:`NeighborMonitor` — the per-vessel state (classes, ramps) giving the effective weights
  ``a_ij`` (0 when lost), the parent-edge pin ``a_i0 = 1 − ρ_i`` and the transitions to report;
* :func:`guidance_step_with_links` — one guidance step of §16.2: monitor, weights, dead reckoning,
  then :meth:`GuidanceLaw.step`;
* :class:`EdgeClasses` — for displays: the class of every communication edge as the receivers'
  monitors have it, replayed from the link model alone (the plant's 3D markers).

With ideal links every edge is fresh at every step, the weights are the nominal ones and every
age is 0, so the step is bit for bit :meth:`GuidanceLaw.step` on the current broadcasts.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from usv_core.comms import LinkModel, LinkReceiver

from .guidance import Broadcast, GuidanceLaw, GuidanceOutput, NeighborSpec

__all__ = ["FRESH", "STALE", "LOST", "CLASS_NAMES", "RAMP_TIME", "classify", "dead_reckon", "ramp_factor",
           "Transition", "LinkStatus", "NeighborMonitor", "guidance_step_with_links", "EdgeClasses"]

FRESH, STALE, LOST = 0, 1, 2
#: builds a Broadcast from one tuple (the fields in order) without NamedTuple's keyword-parsing __new__
_new = tuple.__new__
CLASS_NAMES: tuple[str, str, str] = ("fresh", "stale", "lost")
#: §16.2: an edge that returns is ramped in over this time, s.
RAMP_TIME = 1.0


def classify(age: int | None, stale_steps: int, lost_steps: int) -> int:
    """§16.2: fresh if n_ij <= floor(stale_after/dt + 1e-9), stale if n_ij <= floor(lost_after/dt + 1e-9),
    else lost; a neighbour not heard yet (age None) is lost."""
    if age is None:
        return LOST
    if age <= stale_steps:
        return FRESH
    if age <= lost_steps:
        return STALE
    return LOST


def dead_reckon(b: Broadcast, n_steps: int, dt: float) -> Broadcast:
    """§16.2: the broadcast dead-reckoned to t_k, h_j + α_ij ḣ_j with α_ij = n_ij dt (ḣ_j held);
    the identity (same object) for n_ij = 0."""
    if n_steps == 0:
        return b
    a = n_steps * dt
    vessel_id, k, hx, hy, hdx, hdy = b
    return _new(Broadcast, (vessel_id, k, hx + a * hdx, hy + a * hdy, hdx, hdy))


def ramp_factor(steps_since_return: int, dt: float) -> float:
    """§16.2: ρ_ij = min(1, (t_k − t_ret)/1 s), t_k − t_ret counted in executed steps."""
    r = steps_since_return * dt / RAMP_TIME
    return 1.0 if r >= 1.0 else r


@dataclass(frozen=True, slots=True)
class Transition:
    """§16.2: one class change of neighbour j at vessel i, reported once (RunEvent WARN)."""

    k: int  #: control step of the change
    vessel: int  #: i
    neighbor: int  #: j
    old: int  #: FRESH | STALE | LOST
    new: int
    age: int  #: n_ij at k (steps), -1 if j was never heard


@dataclass(frozen=True, slots=True)
class LinkStatus:
    """§16.2: what one step of the monitor gives: effective weights, counts, largest age, transitions."""

    a0: float  #: effective a_i0 (nominal, or the pin 1 − ρ_i of a follower)
    weights: tuple[float, ...]  #: effective a_ij per nominal neighbour (0 = dropped)
    classes: tuple[int, ...]  #: per nominal neighbour
    ages: tuple[int, ...]  #: n_ij per nominal neighbour (-1 = never heard)
    n_fresh: int
    n_stale: int
    n_lost: int
    max_age: int  #: largest n_ij over the heard neighbours (-1 if none heard / no neighbours)
    transitions: tuple[Transition, ...]


class NeighborMonitor:
    """§16.2 state of vessel i: neighbour classes and ramps; a frozen node simply does not call :meth:`update`."""

    __slots__ = ("vessel_id", "_ids", "_w", "_parent", "_a0", "_pin", "_dt", "_ns", "_nl", "_cls", "_ramp",
                 "_started", "_nominal", "_cache", "_n")

    def __init__(self, *, vessel_id: int, neighbors: Sequence[NeighborSpec], a0: float, dt: float,
                 stale_steps: int, lost_steps: int) -> None:
        if not 0 <= stale_steps <= lost_steps:
            raise ValueError(f"need 0 <= stale_steps <= lost_steps (got {stale_steps}, {lost_steps})")
        self.vessel_id = vessel_id
        self._ids = tuple(n.vessel_id for n in neighbors)
        self._w = tuple(float(n.weight) for n in neighbors)
        self._parent = tuple(bool(n.parent) for n in neighbors)
        self._a0 = float(a0)
        self._pin = self._a0 == 0.0 and any(self._parent)  # a follower with parent edges
        self._dt = float(dt)
        self._ns = int(stale_steps)
        self._nl = int(lost_steps)
        self._cls = [FRESH] * len(self._ids)  # reported class (transitions are reported against it)
        self._ramp: list[int | None] = [None] * len(self._ids)  # executed steps since return, None = full
        self._started = False
        self._n = len(self._ids)
        self._nominal = True  # no neighbour lost and no ramp running (the nominal weights)
        self._cache: dict[int, LinkStatus] = {}  # nominal status by largest age

    def _nominal_status(self, max_age: int) -> LinkStatus:
        """§16.2 fast path: no neighbour lost, no ramp: the nominal weights with the current classes (one
        object per largest age; the cache is cleared when a class changes)."""
        st = self._cache.get(max_age)
        if st is None:
            ns = sum(1 for c in self._cls if c == STALE)
            st = self._cache[max_age] = LinkStatus(
                a0=self._a0, weights=self._w, classes=tuple(self._cls), ages=(), n_fresh=self._n - ns,
                n_stale=ns, n_lost=0, max_age=max_age, transitions=())
        return st

    @property
    def neighbor_ids(self) -> tuple[int, ...]:
        """The nominal neighbours j, in the order of the weights."""
        return self._ids

    def fast_status(self, k: int, usable: Mapping[int, Broadcast | None]) -> LinkStatus | None:
        """§16.2 fast path of :meth:`update` on the newest usable broadcasts themselves (by neighbour id),
        when nothing changes: no neighbour lost, no ramp running, every class as at the previous step (the
        status is then the previous one up to the largest age, cached). None otherwise: call :meth:`update`."""
        if not (self._nominal and self._started):
            return None
        ns_, nl_ = self._ns, self._nl
        oldest = k
        get = usable.get
        for j, old in zip(self._ids, self._cls):
            b = get(j)
            if b is None:
                return None
            kj = b.k
            a = k - kj
            c = FRESH if a <= ns_ else (STALE if a <= nl_ else LOST)
            if c != old or c == LOST:
                return None
            if kj < oldest:
                oldest = kj
        max_age = k - oldest if self._n else -1
        st = self._cache.get(max_age)
        return self._nominal_status(max_age) if st is None else st

    def update(self, k: int, stamps: Sequence[int | None]) -> LinkStatus:
        """§16.2 at step k from the stamps k_j of the newest usable broadcasts (None = never heard).

        (``ages`` of the returned status is empty on the fast path where every neighbour is fresh.)"""
        first = not self._started
        self._started = True
        dt = self._dt
        classes: list[int] = []
        ages: list[int] = []
        weights: list[float] = []
        trans: list[Transition] = []
        nf = ns = nl = 0
        max_age = -1
        rho_parent = 0.0
        for q, kj in enumerate(stamps):
            age = None if kj is None else k - kj
            c = classify(age, self._ns, self._nl)
            old = self._cls[q]
            if c != old:
                trans.append(Transition(k, self.vessel_id, self._ids[q], old, c, -1 if age is None else age))
                self._cls[q] = c
            ramp = self._ramp[q]
            if c == LOST:
                ramp = None
                w = 0.0
                nl += 1
            else:
                if old == LOST and not first:  # returns (after being lost, or heard for the first time)
                    ramp = 0
                if ramp is None:
                    rho = 1.0
                else:
                    rho = ramp_factor(ramp, dt)
                    ramp = None if rho >= 1.0 else ramp + 1
                w = self._w[q] if rho == 1.0 else rho * self._w[q]
                if self._parent[q] and rho > rho_parent:
                    rho_parent = rho
                if c == FRESH:
                    nf += 1
                else:
                    ns += 1
            self._ramp[q] = ramp
            classes.append(c)
            ages.append(-1 if age is None else age)
            weights.append(w)
            if age is not None and age > max_age:
                max_age = age
        a0 = 1.0 - rho_parent if self._pin else self._a0
        if trans:
            self._cache.clear()  # the classes changed
        # steady: nothing lost, no ramp running: the weights are the nominal ones (fast path next step)
        self._nominal = nl == 0 and all(r is None for r in self._ramp)
        if self._nominal and not trans:
            return self._nominal_status(max_age)
        return LinkStatus(a0=a0, weights=tuple(weights), classes=tuple(classes), ages=tuple(ages), n_fresh=nf,
                          n_stale=ns, n_lost=nl, max_age=max_age, transitions=tuple(trans))


def guidance_step_with_links(
    law: GuidanceLaw,
    monitor: NeighborMonitor,
    *,
    k: int,
    x: float,
    y: float,
    psi: float,
    v: float,
    usable: Mapping[int, Broadcast | None],
    others: Sequence[tuple[float, float]],
    obstacles: Sequence[tuple[float, float]],
    **law_kwargs: object,
) -> tuple[GuidanceOutput, LinkStatus]:
    """§16.2 then (G1)-(G5), (G9), (F1): classify the newest usable broadcasts, set the effective
    weights (edge dropped when lost, d_i recomputed, parent-edge pin, ramp), dead-reckon the kept
    broadcasts to t_k and run :meth:`GuidanceLaw.step` on them (``law_kwargs``: its further inputs, e.g.
    the own ground velocity of the §15 escape)."""
    status = monitor.fast_status(k, usable)
    if status is None:
        status = monitor.update(k, [None if b is None else b.k for b in map(usable.get, monitor.neighbor_ids)])
    law.set_weights(status.a0, status.weights)
    if status.max_age == 0 and status.n_lost == 0:  # every kept broadcast is of step k: nothing to dead-reckon
        nb = usable
    else:
        dt = law.params.dt_ctrl
        ids = monitor.neighbor_ids
        nb = {}  # a loop: no comprehension frame per step
        for j, b, w in zip(ids, map(usable.get, ids), status.weights):
            if w > 0.0 and b is not None:
                nb[j] = dead_reckon(b, k - b.k, dt)
    if law_kwargs:
        g = law.step(k=k, x=x, y=y, psi=psi, v=v, neighbors=nb, others=others, obstacles=obstacles,
                     **law_kwargs)  # type: ignore[arg-type]
    else:  # the same call without merging an empty mapping of further inputs
        g = law.step(k=k, x=x, y=y, psi=psi, v=v, neighbors=nb, others=others, obstacles=obstacles)
    return g, status


class EdgeClasses:
    """§16.2 for displays: the class of every communication edge j -> i (receiver i, sender j, 1-based) at
    step k as vessel i's :class:`NeighborMonitor` has it, from the link model alone.

    The newest usable broadcast of j at i is a function of the sent steps only (§16.1 decides drops and
    delays from ``(seed, j, i, k)``), so offering the stamp k of every step to a :class:`LinkReceiver`
    and classifying ``k − k_j`` (:func:`classify`) gives the monitor's class; a stopped guidance node of
    i keeps the classes of its last step (it does not update). In lockstep this is exactly what the
    receiving nodes hold; in realtime it is the model's classes on the plant's step counter (the
    receivers' own, on wall-clock arrival times, agree statistically). :meth:`step` is called with
    increasing k; the steps it skips are replayed first (every broadcast is offered once)."""

    __slots__ = ("edges", "_model", "_rx", "_cls", "_down", "_ns", "_nl", "_next")

    def __init__(self, model: LinkModel, edges: Sequence[tuple[int, int]]) -> None:
        self.edges = tuple((int(i), int(j)) for i, j in edges)
        self._model = model
        self._rx: list[LinkReceiver[int]] = [model.receiver(j, i) for i, j in self.edges]
        self._cls = [FRESH] * len(self.edges)  # a monitor starts with every edge fresh
        self._down = bool(model.cfg.node_faults)
        self._ns, self._nl = model.stale_steps, model.lost_steps
        self._next = 0  # the next step to replay

    def step(self, k: int) -> tuple[int, ...]:
        """Offer broadcasts up to k on every edge and return the class (FRESH | STALE | LOST) of each at step k."""
        if k < self._next - 1:
            raise ValueError(f"EdgeClasses.step: k must not decrease (got {k} after {self._next - 1})")
        model, cls = self._model, self._cls
        for kk in range(self._next, k + 1):
            for q, (i, _) in enumerate(self.edges):
                rx = self._rx[q]
                rx.offer(kk, kk)
                if self._down and model.node_down(i, "guidance", kk):
                    continue  # frozen: keeps its classes
                kj = rx.take(kk)
                cls[q] = classify(None if kj is None else kk - kj, self._ns, self._nl)
        self._next = max(self._next, k + 1)
        return tuple(cls)
