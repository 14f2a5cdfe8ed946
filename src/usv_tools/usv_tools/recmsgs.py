"""The messages of a run as the nodes publish them, rebuilt from a RunRecord (test bags, parity tests).

Imports rclpy (serialization) and the generated message types; :mod:`usv_tools.bag` stays pure.
Fields a RunRecord does not keep (u_d_raw, z, Pi, e_u, kappa, |W|, sat flags of the controller,
...) are zero/false here; every field that :func:`usv_tools.rundecode.read_run_record` reads is exact.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterator

import yaml
from rclpy.serialization import serialize_message
from std_msgs.msg import String
from usv_formation_msgs.msg import (ControllerDiagnostics, GuidanceCommand, QuantizedInput, RunEvent,
                                    VesselState)

from .bag import BagMessage, BagWriter, qos_dict
from .topics import (COMMAND_TYPE, DIAG_TYPE, EVENT_DONE, EVENT_TYPE, EVENTS_TOPIC, INPUT_TYPE, SCENARIO_TOPIC,
                     STATE_TYPE, STRING_TYPE)
from usv_core.record import RunRecord
from usv_core.scenario import Scenario, scenario_to_dict

#: header.frame_id of Earth-frame messages (as the plant node sets it).
FRAME_ID = "map"


def dt_ns(sc: Scenario) -> int:
    """Control step in integer nanoseconds."""
    return round(sc.sim.dt_ctrl * 1e9)


def scenario_text(sc: Scenario) -> str:
    """The scenario as YAML text (what ``/usvf/scenario`` carries)."""
    return yaml.safe_dump(scenario_to_dict(sc), sort_keys=False, default_flow_style=None)


def _stamp(msg: Any, ns: int) -> None:
    """header.stamp = ns (sim time)."""
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)


def state_message(rec: RunRecord, k: int, i: int, stamp_ns: int) -> VesselState:
    """VesselState of vessel index i (0-based) at step k."""
    m = VesselState()
    _stamp(m, stamp_ns)
    m.header.frame_id = FRAME_ID
    m.vessel_id, m.k = i + 1, k
    m.x, m.y, m.psi, m.u, m.v, m.r = (float(a) for a in rec.X[k, i])
    m.x_dot, m.y_dot = float(rec.pdot[k, i, 0]), float(rec.pdot[k, i, 1])
    return m


def command_message(rec: RunRecord, k: int, i: int, stamp_ns: int) -> GuidanceCommand:
    """GuidanceCommand of vessel index i at step k (fields the record keeps)."""
    m = GuidanceCommand()
    _stamp(m, stamp_ns)
    m.vessel_id, m.k = i + 1, k
    m.u_d, m.r_d = float(rec.u_d[k, i]), float(rec.r_d[k, i])
    m.u_d_raw, m.r_d_raw = m.u_d, m.r_d
    m.u_sat, m.r_sat = bool(rec.ud_sat[k, i]), bool(rec.rd_sat[k, i])
    m.u_dc, m.r_dc = float(rec.u_dc[k, i]), float(rec.r_dc[k, i])
    m.u_dc_dot, m.r_dc_dot = float(rec.u_dc_dot[k, i]), float(rec.r_dc_dot[k, i])
    m.e = [float(a) for a in rec.E[k, i]]
    m.q = [float(a) for a in rec.q[k, i]]
    m.z_if = [float(a) for a in rec.z_if[k, i]]
    return m


def input_message(rec: RunRecord, sc: Scenario, k: int, i: int, stamp_ns: int) -> QuantizedInput:
    """QuantizedInput (integer levels and steps) of vessel index i at step k."""
    m = QuantizedInput()
    _stamp(m, stamp_ns)
    m.vessel_id, m.k = i + 1, k
    m.n_u, m.n_r = int(rec.n_u[k, i]), int(rec.n_r[k, i])
    m.o_u, m.o_r = float(sc.quant.o_u), float(sc.quant.o_r)
    return m


def diagnostics_message(rec: RunRecord, k: int, i: int, stamp_ns: int) -> ControllerDiagnostics:
    """ControllerDiagnostics of vessel index i at step k (fields the record keeps)."""
    m = ControllerDiagnostics()
    _stamp(m, stamp_ns)
    m.vessel_id, m.k = i + 1, k
    m.valid_state = True
    m.tau_u, m.tau_r = float(rec.tau_u[k, i]), float(rec.tau_r[k, i])
    m.s_u, m.s_r = float(rec.s_u[k, i]), float(rec.s_r[k, i])
    m.alpha_u, m.alpha_r = float(rec.alpha_u[k, i]), float(rec.alpha_r[k, i])
    m.f_hat_u, m.f_hat_r = float(rec.Fhat_u[k, i]), float(rec.Fhat_r[k, i])
    return m


def messages_from_record(rec: RunRecord, sc: Scenario, *, done: bool = True) -> Iterator[BagMessage]:
    """(topic, type, log time, CDR bytes) of a run in publication order: scenario, then per step
    every state, command, input and diagnostics, then the DONE event (log time = header stamp)."""
    step = dt_ns(sc)
    s = String()
    s.data = scenario_text(sc)
    yield SCENARIO_TOPIC, STRING_TYPE, 0, serialize_message(s)
    K, N = rec.K, rec.N
    for k in range(K + 1):
        t = k * step
        for i in range(N):
            yield f"/usv{i + 1}/state", STATE_TYPE, t, serialize_message(state_message(rec, k, i, t))
        if k == K:
            break
        guidance = k % sc.sim.guid_every == 0  # guidance_cmd at the guidance steps only (sim.dt_guid)
        for i in range(N):
            p = f"/usv{i + 1}"
            if guidance:
                yield f"{p}/guidance_cmd", COMMAND_TYPE, t, serialize_message(command_message(rec, k, i, t))
            yield f"{p}/quantized_input", INPUT_TYPE, t, serialize_message(input_message(rec, sc, k, i, t))
            yield f"{p}/controller_diag", DIAG_TYPE, t, serialize_message(diagnostics_message(rec, k, i, t))
    if done:
        ev = RunEvent()
        _stamp(ev, K * step)
        ev.level, ev.node, ev.k, ev.text = EVENT_DONE, "/plant_node", K, "done"
        yield EVENTS_TOPIC, EVENT_TYPE, K * step, serialize_message(ev)


def write_record_bag(path: Path, rec: RunRecord, sc: Scenario, *, done: bool = True) -> Path:
    """Write :func:`messages_from_record` to a bag directory (lockstep QoS); returns ``path``."""
    data = qos_dict(depth=1000, durability="transient_local")
    latched = qos_dict(depth=1, durability="transient_local")
    events = qos_dict(depth=100)
    with BagWriter(path) as w:
        for topic, type_name, t, raw in messages_from_record(rec, sc, done=done):
            qos = latched if topic == SCENARIO_TOPIC else events if topic == EVENTS_TOPIC else data
            w.add_topic(topic, type_name, [qos])
            w.write(topic, raw, t)
    return path
