"""Minimal protocol-conforming guidance and controller nodes for testing the plant on its own.

They follow docs/PROTOCOL.md (lockstep) with the pure laws built from the parameters that
`usvf params` writes (same cli_args / params files as the real nodes), so the plant, the hosts and the orchestrator can be tested before (and
independently of) the real usv_guidance / usv_control nodes.
"""

from __future__ import annotations

from typing import Any

from rclpy.node import Node
from usv_control.smc import ControllerParams, QuantizedController
from usv_formation_msgs.msg import (Contacts, ControllerDiagnostics, GuidanceCommand, NeighborBroadcast,
                                    QuantizedInput, RunEvent, VesselState)
from usv_guidance import ros_common as rc
from usv_guidance.guidance import Broadcast, GuidanceLaw, GuidanceParams, broadcast


class StubGuidance(Node):
    """Guidance node of vessel i (1-based) in lockstep."""

    def __init__(self, **kw: Any) -> None:
        super().__init__("guidance_node", **kw)
        self.exit_code: int | None = None
        for name, default in (("mode", rc.LOCKSTEP), ("step_timeout", 30.0), ("num_vessels", 0),
                              ("sensing_range", -1.0)):
            self.declare_parameter(name, default)
        p = rc.parameters_to_dataclass(self, GuidanceParams, rc.declare_dataclass_parameters(self, GuidanceParams))
        self.i = i = p.vessel_id
        self.law = GuidanceLaw(p)
        self.ell = p.ell
        self.nh = p.neighbor_hand
        self.nbr = [n.vessel_id for n in p.neighbors]
        q = rc.data_qos(rc.LOCKSTEP)
        self.pub_b = self.create_publisher(NeighborBroadcast, rc.broadcast_topic(i), q)
        self.pub_c = self.create_publisher(GuidanceCommand, rc.command_topic(i), q)
        self.create_subscription(VesselState, rc.state_topic(i), self._state, q)
        self.create_subscription(Contacts, rc.contacts_topic(i), self._contacts, q)
        for j in self.nbr:
            self.create_subscription(NeighborBroadcast, rc.broadcast_topic(j), self._bc, q)
        self.create_subscription(RunEvent, rc.EVENTS, self._event, rc.event_qos())
        self.states: dict[int, VesselState] = {}
        self.contacts: dict[int, Contacts] = {}
        self.bcs: dict[int, dict[int, Broadcast]] = {}

    def _event(self, m: RunEvent) -> None:
        if m.level == RunEvent.DONE:
            self.exit_code = 0

    def _state(self, m: VesselState) -> None:
        b = broadcast(vessel_id=self.i, k=m.k, x=m.x, y=m.y, psi=m.psi, r=m.r, xdot=m.x_dot, ydot=m.y_dot,
                      ell=self.ell, neighbor_hand=self.nh)
        out = NeighborBroadcast(vessel_id=self.i, k=m.k, hand_point=self.nh, x=b.hx, y=b.hy, x_dot=b.hdx, y_dot=b.hdy)
        out.header = m.header
        self.pub_b.publish(out)
        self.states[m.k] = m
        self._try(m.k)

    def _contacts(self, m: Contacts) -> None:
        self.contacts[m.k] = m
        self._try(m.k)

    def _bc(self, m: NeighborBroadcast) -> None:
        self.bcs.setdefault(m.k, {})[m.vessel_id] = Broadcast(vessel_id=m.vessel_id, k=m.k, hx=m.x, hy=m.y,
                                                               hdx=m.x_dot, hdy=m.y_dot)
        self._try(m.k)

    def _try(self, k: int) -> None:
        s, c, b = self.states.get(k), self.contacts.get(k), self.bcs.get(k, {})
        if s is None or c is None or len(b) < len(self.nbr):
            return
        g = self.law.step(k=k, x=s.x, y=s.y, psi=s.psi, v=s.v, neighbors={j: b[j] for j in self.nbr},
                          others=list(zip(c.x, c.y)), obstacles=list(zip(c.obstacle_x, c.obstacle_y)))
        out = GuidanceCommand(vessel_id=self.i, k=k, u_d=g.u_d, r_d=g.r_d, u_dc=g.u_dc, r_dc=g.r_dc,
                              u_dc_dot=g.u_dc_dot, r_dc_dot=g.r_dc_dot)
        out.header = s.header
        self.pub_c.publish(out)
        del self.states[k], self.contacts[k]
        self.bcs.pop(k, None)


class StubController(Node):
    """Controller node of vessel i (1-based) in lockstep."""

    def __init__(self, **kw: Any) -> None:
        super().__init__("controller_node", **kw)
        self.exit_code: int | None = None
        for name, default in (("mode", rc.LOCKSTEP), ("step_timeout", 30.0), ("num_vessels", 0)):
            self.declare_parameter(name, default)
        p = rc.parameters_to_dataclass(self, ControllerParams,
                                       rc.declare_dataclass_parameters(self, ControllerParams))
        self.i = i = p.vessel_id
        self.ctl = QuantizedController(p)
        self.o = (p.surge.o, p.yaw.o)
        q = rc.data_qos(rc.LOCKSTEP)
        self.pub_q = self.create_publisher(QuantizedInput, rc.input_topic(i), q)
        self.pub_d = self.create_publisher(ControllerDiagnostics, rc.diagnostics_topic(i), q)
        self.create_subscription(VesselState, rc.state_topic(i), self._state, q)
        self.create_subscription(GuidanceCommand, rc.command_topic(i), self._cmd, q)
        self.create_subscription(RunEvent, rc.EVENTS, self._event, rc.event_qos())
        self.states: dict[int, VesselState] = {}
        self.cmds: dict[int, GuidanceCommand] = {}

    def _event(self, m: RunEvent) -> None:
        if m.level == RunEvent.DONE:
            self.exit_code = 0

    def _state(self, m: VesselState) -> None:
        self.states[m.k] = m
        self._try(m.k)

    def _cmd(self, m: GuidanceCommand) -> None:
        self.cmds[m.k] = m
        self._try(m.k)

    def _try(self, k: int) -> None:
        s, g = self.states.get(k), self.cmds.get(k)
        if s is None or g is None:
            return
        c = self.ctl.step(k=k, u=s.u, v=s.v, r=s.r, u_dc=g.u_dc, u_dc_dot=g.u_dc_dot, r_dc=g.r_dc,
                          r_dc_dot=g.r_dc_dot)
        out = QuantizedInput(vessel_id=self.i, k=k, n_u=c.n_u, n_r=c.n_r, o_u=self.o[0], o_r=self.o[1])
        out.header = s.header
        self.pub_q.publish(out)
        d = ControllerDiagnostics(vessel_id=self.i, k=k, valid_state=True, tau_u=c.tau_u, tau_r=c.tau_r)
        d.header = s.header
        self.pub_d.publish(d)
        del self.states[k], self.cmds[k]


# ---- in-process runs -------------------------------------------------------------------------
def real_factories() -> tuple[type, type] | None:
    """(GuidanceNode, ControllerNode) of usv_guidance / usv_control, or None while they are missing."""
    try:
        from usv_control.controller_node import ControllerNode
        from usv_guidance.guidance_node import GuidanceNode
    except ImportError:
        return None
    return GuidanceNode, ControllerNode


def stub_env() -> dict[str, str]:
    """Environment additions making `usvf run` children use these stubs (hosts.FACTORIES_ENV)."""
    import os
    from pathlib import Path
    here = str(Path(__file__).resolve().parent)
    pp = os.environ.get("PYTHONPATH", "")
    return {"USVF_NODE_FACTORIES": "lockstep_stubs:StubGuidance,lockstep_stubs:StubController",
            "PYTHONPATH": here + (os.pathsep + pp if pp else "")}


def run_in_process(params_dir: Any, domain_id: int, *, factories: tuple[type, type], executor: str = "events",
                   plant_args: tuple[str, ...] = ("-p", "recorder:=false"), step_timeout: float = 20.0,
                   on_spin: Any = None, timeout_s: float = 120.0, vessels: Any = None) -> dict[str, Any]:
    """Plant + every guidance and controller node on one executor with a fresh Context.

    Returns {"code", "reason", "states": {(vessel, k): (x, y, psi, u, v, r)}, "wall", "cpu", "nodes"}.
    ``on_spin(nodes, probe)`` is called between spins (introspection during the run).
    """
    import time
    from pathlib import Path

    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    from usv_sim import hosts

    params_dir = Path(params_dir)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
    nodes: list[Node] = []
    try:
        kw = dict(context=ctx, mode=rc.LOCKSTEP, step_timeout=step_timeout)
        nodes.append(hosts.plant_node(params_dir, plant_args=list(plant_args), **kw))
        for i in (vessels or range(1, hosts.num_vessels(params_dir) + 1)):
            nodes += hosts.vessel_nodes(i, params_dir, factories=factories, **kw)
        probe = Node("usvf_test_probe", context=ctx, start_parameter_services=False)
        states: dict[tuple[int, int], tuple[float, ...]] = {}

        def keep(m: VesselState) -> None:
            states[(m.vessel_id, m.k)] = (m.x, m.y, m.psi, m.u, m.v, m.r)

        for i in range(1, hosts.num_vessels(params_dir) + 1):
            probe.create_subscription(VesselState, rc.state_topic(i), keep, rc.data_qos(rc.LOCKSTEP))
        ex = hosts.make_executor(executor, ctx)
        for n in (*nodes, probe):
            ex.add_node(n)
        t0, c0 = time.monotonic(), time.process_time()

        def stop() -> bool:
            if on_spin is not None:
                on_spin(nodes, probe)
            return time.monotonic() - t0 > timeout_s

        code, reason = hosts.spin_host(ex, nodes, context=ctx, stop=stop)
        # let the probe take the last states
        t_end = time.monotonic() + 0.5
        while time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.05)
        return {"code": code, "reason": reason, "states": states, "wall": time.monotonic() - t0,
                "cpu": time.process_time() - c0, "nodes": nodes}
    finally:
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown(context=ctx)
