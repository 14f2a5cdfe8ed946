"""``guidance_node``: :class:`~usv_guidance.guidance.GuidanceLaw` of vessel i as a ROS 2 node (docs/PROTOCOL.md).

A thin adapter: (G2) own broadcast from the own state, (G1)-(G5), (G9), (F1) by
``GuidanceLaw.step`` on exactly the inputs ``usv_sim.batch.step_fleet`` gives it (own state,
every communication neighbour's broadcast, the sensed others and obstacles in the plant's order).

Topics (absolute, i = vessel_id): subscribes ``/usv<i>/state``, ``/usv<i>/contacts`` and
``/usv<j>/broadcast`` for the neighbours j (a_ij > 0) only; publishes ``/usv<i>/broadcast``,
``/usv<i>/guidance_cmd`` (data_qos(mode)) and FATAL RunEvents on ``/usvf/events``.

Run: ``guidance_node --ros-args -r __ns:=/usv2 --params-file usv2_guidance.yaml`` (files from
``usvf params SCENARIO --out DIR``). Exit codes: see :mod:`usv_guidance.node_runtime`.
"""

from __future__ import annotations

import sys
from typing import Any, Sequence

from usv_formation_msgs.msg import Contacts, GuidanceCommand, NeighborBroadcast, VesselState

from . import ros_common as rc
from .guidance import Broadcast, GuidanceLaw, GuidanceOutput, GuidanceParams, broadcast
from .lockstep import FiniteCheck, LockstepInbox, dt_nanoseconds
from .node_runtime import VesselNode, run_main, set_stamp
from .ros_common import ParameterError

__all__ = ["GuidanceNode", "main", "STATE", "CONTACTS"]

NODE_NAME = "guidance_node"
#: Inbox keys besides the neighbour ids (ints).
STATE, CONTACTS = "state", "contacts"
#: Frame of every Earth-frame quantity.
FRAME = "map"

_state_nonfinite = FiniteCheck(("x", "y", "psi", "u", "v", "r", "x_dot", "y_dot"))
_contacts_nonfinite = FiniteCheck((), ("x", "y", "obstacle_x", "obstacle_y"))
_broadcast_nonfinite = FiniteCheck(("x", "y", "x_dot", "y_dot"))

Contact = tuple[list[tuple[float, float]], list[tuple[float, float]]]


class GuidanceNode(VesselNode):
    """Eqs. (G1)-(G5), (G9), (F1) of one vessel, lockstep or realtime (docs/PROTOCOL.md)."""

    def __init__(self, **node_kwargs: Any) -> None:
        """Node ``guidance_node``; ``node_kwargs`` go to rclpy's Node (namespace, context, cli_args, parameter_overrides, ...)."""
        super().__init__(NODE_NAME, **node_kwargs)

    # ---- set-up ---------------------------------------------------------------------------------
    def _configure(self) -> None:
        """Declare and check the parameters, create publishers, subscriptions and timers."""
        self._declare_common(num_vessels_required=True)
        self.sensing_range: float = self._declare(
            "sensing_range", "double", "sensor range of the contacts, m (-1 = unlimited); the plant filters the "
            "contacts, the node only reports it", -1.0, lo=-1.0)
        if not (self.sensing_range == -1.0 or self.sensing_range >= 0.0):
            raise self._param_error("sensing_range", f"must be -1 (unlimited) or >= 0 (got {self.sensing_range!r})")
        p: GuidanceParams = self._declare_dataclass(GuidanceParams)
        self._check_vessel_id(p.vessel_id)
        for n in p.neighbors:
            if not 1 <= n.vessel_id <= self.num_vessels:
                raise self._param_error("neighbors.vessel_id", f"neighbour {n.vessel_id} is not in "
                                        f"1..{self.num_vessels} (num_vessels)")
        self.params = p
        self.vessel_id = i = p.vessel_id
        self.law = GuidanceLaw(p)
        self.ell = p.ell
        self.neighbor_ids: tuple[int, ...] = tuple(n.vessel_id for n in p.neighbors)
        self.dt_ns = dt_nanoseconds(p.dt_ctrl)
        self._state_topic = rc.state_topic(i)
        self._contacts_topic = rc.contacts_topic(i)

        q = rc.data_qos(self.mode)
        self._setup_events()
        self._pub_bc = self.create_publisher(NeighborBroadcast, rc.broadcast_topic(i), q)
        self._pub_cmd = self.create_publisher(GuidanceCommand, rc.command_topic(i), q)
        self._bc_msg = NeighborBroadcast(vessel_id=i, hand_point=p.neighbor_hand)
        self._bc_msg.header.frame_id = FRAME
        self._cmd_msg = GuidanceCommand(vessel_id=i)
        self._cmd_msg.header.frame_id = FRAME
        self._cmd_arrays = (self._cmd_msg.e, self._cmd_msg.z, self._cmd_msg.q, self._cmd_msg.z_if)
        self.steps = 0  #: guidance steps computed
        self._warn_unknown_overrides()

        if self.lockstep:
            self.inbox = LockstepInbox((STATE, CONTACTS, *self.neighbor_ids))
            self._start_watchdog(self.inbox, i, self.dt_ns)
        else:
            self._latest_state: VesselState | None = None
            self._latest_contacts: Contact | None = None
            self._latest_bc: dict[int, Broadcast] = {}
            self.create_timer(p.dt_ctrl, self.guarded(self._tick), clock=self.steady)
        # inputs: own state and contacts, and the broadcasts of the communication neighbours only
        self.create_subscription(VesselState, self._state_topic, self.guarded(self._on_state), q)
        self.create_subscription(Contacts, self._contacts_topic, self.guarded(self._on_contacts), q)
        for j in self.neighbor_ids:
            self.create_subscription(NeighborBroadcast, rc.broadcast_topic(j), self.guarded(self._make_on_broadcast(j)),
                                     q)
        self.get_logger().info(
            f"vessel {i} of {self.num_vessels}, {self.mode}; neighbours "
            f"{list(self.neighbor_ids) or 'none'} (a0 = {p.a0:g}), ell = {self.ell:g} m")

    # ---- inputs -------------------------------------------------------------------------------
    def _on_state(self, m: VesselState) -> None:
        """Own state k: validate, publish own broadcast k at once (G2), keep it."""
        reason = self.own_message_problem(m, "state", _state_nonfinite)
        if reason is None and self.lockstep:
            reason = self.inbox.reject_reason(STATE, m.k)
        if reason is not None:
            self.bad_data(sender=m.vessel_id, topic=self._state_topic, k=m.k, reason=reason,
                          own_id=self.vessel_id, dt_ns=self.dt_ns)
            return
        self._publish_broadcast(m)
        if self.lockstep:
            if self.inbox.put(STATE, m.k, m, self.now_s()):
                self._step_ready()
        else:
            self._latest_state = m

    def _on_contacts(self, m: Contacts) -> None:
        """Sensed others and obstacles k (R27): validate, keep as (others, obstacles) point lists."""
        reason = None
        i = self.vessel_id
        if m.vessel_id != i:
            reason = f"vessel_id {m.vessel_id} on the contacts topic of vessel {i}"
        elif not (len(m.ids) == len(m.x) == len(m.y)) or len(m.obstacle_x) != len(m.obstacle_y):
            reason = (f"array lengths differ (ids {len(m.ids)}, x {len(m.x)}, y {len(m.y)}, obstacle_x "
                      f"{len(m.obstacle_x)}, obstacle_y {len(m.obstacle_y)})")
        else:
            wrong = [j for j in m.ids if j == i or not self._valid_sender(j)]
            if wrong:
                reason = f"contact id(s) {wrong} outside the other vessels of 1..{self.num_vessels}"
            else:
                bad = _contacts_nonfinite(m)
                if bad:
                    reason = f"non-finite field(s) {', '.join(bad)}"
        if reason is None and self.lockstep:
            reason = self.inbox.reject_reason(CONTACTS, m.k)
        if reason is not None:
            self.bad_data(sender=m.vessel_id, topic=self._contacts_topic, k=m.k, reason=reason,
                          own_id=i, dt_ns=self.dt_ns)
            return
        value: Contact = (list(zip(m.x, m.y)), list(zip(m.obstacle_x, m.obstacle_y)))
        if self.lockstep:
            if self.inbox.put(CONTACTS, m.k, value, self.now_s()):
                self._step_ready()
        else:
            self._latest_contacts = value

    def _make_on_broadcast(self, j: int) -> Any:
        """Callback of neighbour j's broadcast topic."""
        topic = rc.broadcast_topic(j)
        nh = self.params.neighbor_hand

        def on_broadcast(m: NeighborBroadcast) -> None:
            """Neighbour j's (G2) broadcast k: validate, keep as a guidance.Broadcast."""
            reason = None
            if m.vessel_id != j:
                reason = (f"sender id {m.vessel_id} on the broadcast topic of vessel {j}"
                          + ("" if self._valid_sender(m.vessel_id) else f" (outside the fleet 1..{self.num_vessels})"))
            elif m.hand_point != nh:
                reason = f"hand_point = {m.hand_point}, this fleet broadcasts hand_point = {nh} (neighbor_hand)"
            else:
                bad = _broadcast_nonfinite(m)
                if bad:
                    reason = f"non-finite field(s) {', '.join(bad)}"
            if reason is None and self.lockstep:
                reason = self.inbox.reject_reason(j, m.k)
            if reason is not None:
                self.bad_data(sender=m.vessel_id, topic=topic, k=m.k, reason=reason, own_id=self.vessel_id,
                              dt_ns=self.dt_ns)
                return
            b = Broadcast(vessel_id=j, k=m.k, hx=m.x, hy=m.y, hdx=m.x_dot, hdy=m.y_dot)
            if self.lockstep:
                if self.inbox.put(j, m.k, b, self.now_s()):
                    self._step_ready()
            else:
                self._latest_bc[j] = b

        on_broadcast.__name__ = f"on_broadcast_{j}"
        return on_broadcast

    # ---- stepping -----------------------------------------------------------------------------
    def _step_ready(self) -> None:
        """Lockstep: step every complete step (in order), forget it."""
        inbox = self.inbox
        while inbox.ready() and self.exit_code is None:
            k, got = inbox.pop(self.now_s())
            s: VesselState = got[STATE]
            others, obstacles = got[CONTACTS]
            self._step(k, s, {j: got[j] for j in self.neighbor_ids}, others, obstacles)

    def _tick(self) -> None:
        """Realtime: one step with the latest inputs (skipped until every input was heard once)."""
        s = self._latest_state
        c = self._latest_contacts
        if s is None or c is None or len(self._latest_bc) < len(self.neighbor_ids):
            return
        self._step(s.k, s, self._latest_bc, c[0], c[1])

    def _step(self, k: int, s: VesselState, neighbors: dict[int, Broadcast], others: list, obstacles: list) -> None:
        """GuidanceLaw.step on exactly these inputs, publish GuidanceCommand k."""
        g = self.law.step(k=k, x=s.x, y=s.y, psi=s.psi, v=s.v, neighbors=neighbors, others=others,
                          obstacles=obstacles)
        self.steps += 1
        self._pub_cmd.publish(self._fill_command(g))

    def _fill_command(self, g: GuidanceOutput) -> GuidanceCommand:
        """Every field of GuidanceCommand from one GuidanceOutput; header.stamp = t_k."""
        m = self._cmd_msg
        set_stamp(m.header, g.k, self.dt_ns)
        m.k = g.k
        m.u_d, m.r_d, m.u_d_raw, m.r_d_raw = g.u_d, g.r_d, g.u_d_raw, g.r_d_raw
        m.u_sat, m.r_sat = g.u_sat, g.r_sat
        m.u_dc, m.r_dc, m.u_dc_dot, m.r_dc_dot = g.u_dc, g.r_dc, g.u_dc_dot, g.r_dc_dot
        e, z, q, zif = self._cmd_arrays  # float64[2] fields, written in place
        e[0], e[1] = g.ex, g.ey
        z[0], z[1] = g.zx, g.zy
        q[0], q[1] = g.qx, g.qy
        zif[0], zif[1] = g.zifx, g.zify
        m.pi = g.Pi
        m.vessel_active, m.obstacle_active = g.vessel_active, g.obstacle_active
        m.dropped = self.dropped
        return m

    def _publish_broadcast(self, s: VesselState) -> None:
        """Eq. (G2) from the own state k only (measured ground velocity), published at once."""
        p = self.params
        b = broadcast(vessel_id=self.vessel_id, k=s.k, x=s.x, y=s.y, psi=s.psi, r=s.r, xdot=s.x_dot,
                      ydot=s.y_dot, ell=self.ell, neighbor_hand=p.neighbor_hand)
        m = self._bc_msg
        set_stamp(m.header, s.k, self.dt_ns)
        m.k = s.k
        m.x, m.y, m.x_dot, m.y_dot = b.hx, b.hy, b.hdx, b.hdy
        self._pub_bc.publish(m)

    # ---- names --------------------------------------------------------------------------------
    def input_topic(self, key: Any) -> str:
        """Topic of an inbox key: own state, own contacts or neighbour j's broadcast."""
        if key == STATE:
            return self._state_topic
        if key == CONTACTS:
            return self._contacts_topic
        return rc.broadcast_topic(int(key))


def main(args: Sequence[str] | None = None) -> int:
    """Console script ``guidance_node``: run one guidance node; exit 0, 1, 2 (parameters), 3 (FATAL), 130."""
    return run_main(GuidanceNode, args)


if __name__ == "__main__":
    sys.exit(main())
