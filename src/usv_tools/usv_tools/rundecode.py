"""Decoding a recorded run: the bag's per-step messages into a RunRecord (for ``usvf analyze`` and ``run``).

Reads the bag with :class:`usv_tools.bag.BagReader` (streamed, message by message) and fills
k-indexed float64 arrays per vessel and topic (a few hundred bytes per vessel and step, the size
of the record itself), never the messages. The plant model (hydrodynamics for F_u, F_r) and the
reference path come from :mod:`usv_sim`, as the batch simulator computes them.
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from usv_core import protocol as proto
from usv_core.record import RunRecord
from usv_core.scenario import Scenario, scenario_from_text
from usv_sim import fleet
from usv_sim.batch import reference_series
from usv_control.failsafe import CommandHold, FailsafeParams
from usv_core.comms import LinkModel
from usv_sim.failsafe import InputHold
from usv_sim.model import true_accelerations

from .bag import BagLoss, BagReader
from .cdr import FlatLayout
from .topics import COMMAND_TYPE, DIAG_TYPE, EVENT_DONE, EVENT_WARN, INPUT_TYPE, STATE_TYPE

log = logging.getLogger(__name__)

#: The per-step topics of a vessel that make up a RunRecord, and their types.
KINDS = ("state", "guidance_cmd", "controller_diag", "quantized_input")
_KIND_TYPE = {"state": STATE_TYPE, "guidance_cmd": COMMAND_TYPE, "controller_diag": DIAG_TYPE,
              "quantized_input": INPUT_TYPE}


def _kind_topics(i: int) -> dict[str, str]:
    """Topic -> kind of vessel i's per-step topics (names of usv_core.protocol)."""
    return {proto.state_topic(i): "state", proto.command_topic(i): "guidance_cmd",
            proto.diagnostics_topic(i): "controller_diag", proto.input_topic(i): "quantized_input"}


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
    closed: bool = True  #: the bag was closed by its writer (footer, summary, metadata.yaml)


def scenario_from_bag(reader: BagReader) -> Scenario:
    """The scenario of the bag's ``/usvf/scenario`` message (its YAML text, read as scenario files are)."""
    for _, type_name, _, data in reader.messages([proto.SCENARIO]):
        text = reader.decode(type_name, data).data
        return scenario_from_text(text, source=f"{reader.path}:{proto.SCENARIO}")
    raise LookupError(f"{reader.path}: no {proto.SCENARIO} message; pass the scenario")


class _Rows:
    """The rows of one per-step topic of one vessel: a k-indexed float64 array (first message of a k kept).

    Ints, bools and floats of our messages are exact in float64 (|ints| < 2**53)."""

    __slots__ = ("a", "have")

    def __init__(self, ncols: int) -> None:
        self.a = np.zeros((0, ncols))
        self.have = np.zeros(0, dtype=bool)

    def put(self, k: int, row: Sequence[Any]) -> None:
        if k >= self.have.size:
            n = max(k + 1, 2 * self.have.size, 256)
            a = np.zeros((n, self.a.shape[1]))
            a[:self.have.size] = self.a
            have = np.zeros(n, dtype=bool)
            have[:self.have.size] = self.have
            self.a, self.have = a, have
        if not self.have[k]:
            self.a[k] = row
            self.have[k] = True

    @property
    def any(self) -> bool:
        return bool(self.have.any())

    def prefix(self, stride: int = 1) -> int:
        """Number of consecutive steps 0, 1, ... present; with ``stride`` (a topic of the steps
        k % stride == 0 only): the steps 0..n-1 every such step of which is present."""
        h = self.have[::stride] if stride > 1 else self.have
        if h.all():
            return int(h.size) * stride
        return int(np.argmin(h)) * stride

    def last(self) -> int:
        """The largest step present (-1: none)."""
        ks = np.flatnonzero(self.have)
        return int(ks[-1]) if ks.size else -1

    def missing(self, n: int) -> int:
        """Steps of 0..n-1 without a message."""
        m = min(n, self.have.size)
        return n - int(self.have[:m].sum())

    def table(self, n: int) -> np.ndarray:
        """Rows k = 0..n-1. A step without a message (a realtime node that skipped it) repeats the
        previous step's row, as the receivers hold the latest value; steps before the first message
        take the first one."""
        have = np.zeros(n, dtype=bool)
        m = min(n, self.have.size)
        have[:m] = self.have[:m]
        idx = np.where(have, np.arange(n), -1)
        idx = np.maximum.accumulate(idx) if n else idx
        idx[idx < 0] = int(np.argmax(self.have))
        return self.a[idx]


def _plausible(row: Sequence[Any], lay: FlatLayout, vessel: int) -> bool:
    """A row the nodes would have accepted: every number finite, vessel_id that of its topic."""
    vid = lay.columns.get("vessel_id")
    if vid is not None and int(row[vid]) != vessel:
        return False
    return all(math.isfinite(x) for x in row if isinstance(x, float))


def realtime_bag(reader: BagReader) -> bool:
    """A realtime run's bag: its data topics were offered VOLATILE (lockstep: TRANSIENT_LOCAL)."""
    qos = reader.channel_metadata(proto.state_topic(1)).get("offered_qos_profiles", "")
    return "durability: volatile" in qos


def decode_run(bag: Path, scenario: Scenario | None = None, *, reader: BagReader | None = None) -> DecodedRun:
    """Decode state/command/diagnostics/input of every vessel into a RunRecord (indexed by the message's k)."""
    reader = reader if reader is not None else BagReader(bag)
    sc = scenario if scenario is not None else scenario_from_bag(reader)
    N = sc.N
    k_max = sc.sim.K  # a step beyond the scenario's is no step of this run
    topic_of: dict[str, tuple[str, int]] = {}
    for i in range(1, N + 1):
        topic_of.update({t: (kind, i) for t, kind in _kind_topics(i).items()})
    rows: dict[str, list[_Rows | None]] = {kind: [None] * N for kind in KINDS}
    layouts: dict[str, FlatLayout] = {}
    done_k: int | None = None
    rejected = 0
    warns: list[tuple[int, int, str]] = []
    for topic, type_name, _, data in reader.messages([*topic_of, proto.EVENTS]):
        if topic == proto.EVENTS:
            ev = reader.decode(type_name, data)
            if ev.level == EVENT_DONE:
                done_k = int(ev.k)
            elif ev.level == EVENT_WARN:
                warns.append((int(ev.k), int(ev.vessel_id), str(ev.text)))
            continue
        kind, i = topic_of[topic]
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
        k = int(row[lay.columns["k"]])
        if not _plausible(row, lay, i) or k > k_max:  # bad data on the wire: never propagated, not the run
            rejected += 1
            continue
        r = rows[kind][i - 1]
        if r is None:
            r = rows[kind][i - 1] = _Rows(len(row))
        r.put(k, row)
    empty = _Rows(1)
    filled = {kind: [r if r is not None else empty for r in rows[kind]] for kind in KINDS}

    k_state = min(r.prefix() for r in filled["state"]) - 1
    if k_state < 0:
        raise ValueError(f"{bag}: no complete state k = 0 for every vessel")
    if realtime_bag(reader):
        # realtime: a node steps on its own timer with the latest state, so a step may be skipped
        # (table() repeats the previous message, as its receivers held it; also at the end, where a
        # node may stop on DONE first) or seen twice (the first kept). The plant's states set K: the
        # last step with a state of every vessel. A state missing before it (the recorder fell behind
        # on a busy machine by more than the topics' history) is held from the step before, and said.
        k_state = min(r.last() for r in filled["state"])
        held = sum(r.missing(k_state + 1) for r in filled["state"])
        if held:
            log.warning("%s: %d vessel states missing from the realtime bag before k = %d (the recorder fell "
                        "behind): each held from the step before", bag, held, k_state)
        K = k_state if all(r.any for kind in KINDS[1:] for r in filled[kind]) else 0
    else:  # lockstep: one message per step; a gap means the bag is incomplete from there on
        m = sc.sim.guid_every  # guidance_cmd at the guidance steps k % m == 0 only (sim.dt_guid)
        K = min(k_state, min(r.prefix(m if kind == "guidance_cmd" else 1) for kind in KINDS[1:] for r in filled[kind]))
    k_target = done_k if done_k is not None else sc.sim.K
    by_type = {kind: next((lay for lay in layouts.values() if lay.type_name == _KIND_TYPE[kind]), None)
               for kind in KINDS}
    rec = _assemble(filled, by_type, sc, K)
    if sc.comms is not None and K > 0:
        _comms_fields(rec, filled, by_type, sc, K, warns)
    run = DecodedRun(record=rec, scenario=sc, k_last=K, k_target=k_target, truncated=K < k_target,
                     lost=reader.lost, done=done_k is not None, closed=reader.closed)
    if rejected:
        log.warning("%s: %d message(s) with non-finite fields, a foreign vessel id or a step beyond K ignored",
                    bag, rejected)
    if run.truncated or run.lost or not run.closed:
        log.warning("%s: incomplete bag: %d of %d steps complete for every vessel%s%s%s", bag, K, k_target,
                    "" if run.done else " (no DONE event)",
                    "" if run.closed else "; the bag was not closed (no footer/summary or no metadata.yaml: "
                                          "`usvf reindex` repairs it)",
                    "".join(f"; {x}" for x in run.lost))
    return run


def read_run_record(bag: Path, scenario: Scenario | None = None) -> tuple[RunRecord, Scenario]:
    """The RunRecord of a recorded run and its scenario (from ``/usvf/scenario`` unless given).

    An incomplete bag gives the record of the steps complete for every vessel (logged as a warning;
    :func:`decode_run` tells the details).
    """
    run = decode_run(bag, scenario)
    return run.record, run.scenario


_WARN_RE = re.compile(r"neighbour (\d+) (fresh|stale|lost) -> (fresh|stale|lost) at t = [-\d.]+ s "
                      r"\((?:age (-?\d+) steps[^)]*|never heard)\)")
_CLASSES = ("fresh", "stale", "lost")


def _comms_fields(rec: RunRecord, rows: Mapping[str, list[_Rows]], lay: Mapping[str, FlatLayout | None],
                  sc: Scenario, K: int, warns: Sequence[tuple[int, int, str]]) -> None:
    """§16 fields of a bag's record: link counts and largest age from GuidanceCommand, the transitions
    from the WARN events, the fail-safe states from the link model (node faults are scheduled)."""
    dt = sc.sim.dt_ctrl
    N = sc.N
    c = lay["guidance_cmd"].columns if lay["guidance_cmd"] is not None else {}  # type: ignore[union-attr]
    if "n_fresh" in c:
        counts = np.zeros((K, N, 3), np.int64)
        age = np.full((K, N), -1, np.int64)
        for i in range(N):
            G = rows["guidance_cmd"][i].table(K)
            counts[:, i] = G[:, [c["n_fresh"], c["n_stale"], c["n_lost"]]].astype(np.int64)
            a = G[:, c["max_age"]]
            age[:, i] = np.where(a < 0, -1, np.rint(a / dt)).astype(np.int64)
        rec.link_counts, rec.link_max_age = counts, age
    ev = []
    for k, vid, text in warns:
        m = _WARN_RE.search(text)
        if m is None or k >= K:
            continue
        a = -1 if m.group(4) is None else int(m.group(4))
        ev.append((k, vid, int(m.group(1)), _CLASSES.index(m.group(2)), _CLASSES.index(m.group(3)), a))
    rec.link_events = np.array(sorted(ev), dtype=np.int64).reshape(-1, 6)
    model = LinkModel(sc.comms, n=N, dt=dt)  # type: ignore[arg-type]
    fp = FailsafeParams(dt_ctrl=dt, stale_steps=model.cmd_stale_steps, lost_steps=model.cmd_lost_steps,
                        stop_time=sc.comms.stop_time)  # type: ignore[union-attr]
    fs = np.zeros((K, N, 3), np.int64)
    for i in range(N):
        hold, inp = CommandHold(fp), InputHold(model.cmd_lost_steps)
        for k in range(K):
            g_down = model.node_down(i + 1, "guidance", k)
            c_down = model.node_down(i + 1, "controller", k)
            cstate = -1 if c_down else hold.command(k, None if g_down else (0.0, 0.0, 0.0, 0.0))[1]
            fs[k, i] = (int(g_down), cstate, inp.input(k, None if c_down else (0.0, 0.0))[1])
    rec.fail_state = fs


def _assemble(rows: Mapping[str, list[_Rows]], lay: Mapping[str, FlatLayout | None], sc: Scenario,
              K: int) -> RunRecord:
    """Fill a RunRecord of K steps from the k-indexed rows per vessel."""
    N = sc.N
    rec = RunRecord.empty(K=K, N=N)
    for i in range(N):
        S = rows["state"][i].table(K + 1)
        c = lay["state"].columns  # type: ignore[union-attr]
        rec.X[:, i, :] = S[:, [c[n] for n in ("x", "y", "psi", "u", "v", "r")]]
        rec.pdot[:, i, :] = S[:, [c["x_dot"], c["y_dot"]]]
        if K == 0:
            continue
        G = rows["guidance_cmd"][i].table(K)
        c = lay["guidance_cmd"].columns  # type: ignore[union-attr]
        for f in ("u_d", "r_d", "u_dc", "r_dc", "u_dc_dot", "r_dc_dot"):
            getattr(rec, f)[:, i] = G[:, c[f]]
        rec.ud_sat[:, i], rec.rd_sat[:, i] = G[:, c["u_sat"]] != 0, G[:, c["r_sat"]] != 0
        rec.E[:, i], rec.q[:, i], rec.z_if[:, i] = G[:, c["e"]], G[:, c["q"]], G[:, c["z_if"]]
        D = rows["controller_diag"][i].table(K)
        c = lay["controller_diag"].columns  # type: ignore[union-attr]
        for f, col in (("tau_u", "tau_u"), ("tau_r", "tau_r"), ("s_u", "s_u"), ("s_r", "s_r"),
                       ("alpha_u", "alpha_u"), ("alpha_r", "alpha_r"), ("Fhat_u", "f_hat_u"),
                       ("Fhat_r", "f_hat_r")):
            getattr(rec, f)[:, i] = D[:, c[col]]
        Q = rows["quantized_input"][i].table(K)
        c = lay["quantized_input"].columns  # type: ignore[union-attr]
        n_u = Q[:, c["n_u"]].astype(np.int64)
        n_r = Q[:, c["n_r"]].astype(np.int64)
        rec.n_u[:, i], rec.n_r[:, i] = n_u, n_r
        rec.Q_u[:, i] = n_u * Q[:, c["o_u"]]
        rec.Q_r[:, i] = n_r * Q[:, c["o_r"]]
        hull = fleet.hull_params(sc, i)
        F = [true_accelerations(float(u), float(v), float(r), hull) for u, v, r in rec.X[:K, i, 3:6]]
        rec.F_u[:, i] = [f[0] for f in F]
        rec.F_r[:, i] = [f[2] for f in F]
    rec.t[:] = np.arange(K + 1) * sc.sim.dt_ctrl
    p0, p0dot, pd = reference_series(rec.t, fleet.reference_path(sc),
                                     [fleet.formation_offset(sc, i) for i in range(N)])
    rec.p0[:], rec.p0dot[:], rec.pd[:] = p0, p0dot, pd
    return rec


__all__ = ["DecodedRun", "KINDS", "decode_run", "read_run_record", "realtime_bag", "scenario_from_bag"]
