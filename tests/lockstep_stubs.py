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
