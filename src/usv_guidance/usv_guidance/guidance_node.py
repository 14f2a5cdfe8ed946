"""``guidance_node``: :class:`~usv_guidance.guidance.GuidanceLaw` of vessel i as a ROS 2 node (docs/PROTOCOL.md).

A thin adapter: (G2) own broadcast from the own state, (G1)-(G5), (G9), (F1) by
``GuidanceLaw.step`` on exactly the inputs ``usv_sim.batch.step_fleet`` gives it (own state,
every communication neighbour's broadcast, the sensed others and obstacles in the plant's order).

Topics (absolute, i = vessel_id): subscribes ``/usv<i>/state``, ``/usv<i>/contacts`` and
``/usv<j>/broadcast`` for the neighbours j (a_ij > 0) only; publishes ``/usv<i>/broadcast``,
``/usv<i>/guidance_cmd`` (data_qos(mode)) and FATAL RunEvents on ``/usvf/events``.

Run: ``guidance_node --ros-args -r __ns:=/usv2 --params-file usv2_guidance.yaml`` (files from
``usvf params SCENARIO --out DIR``). Exit codes: see :mod:`usv_runtime.node_runtime`.
"""

from __future__ import annotations

import sys
from typing import Any, Sequence

from usv_formation_msgs.msg import Contacts, GuidanceCommand, NeighborBroadcast, RunEvent, VesselState

from usv_runtime import ros_common as rc
from usv_core import protocol as proto
from usv_core.comms import LinkModel, link_model_from_json
from usv_core.scenario import ScenarioError
from .degradation import CLASS_NAMES, LinkStatus, NeighborMonitor, guidance_step_with_links
from .guidance import Broadcast, GuidanceLaw, GuidanceOutput, GuidanceParams, broadcast
from usv_runtime.lockstep import FiniteCheck, LockstepInbox, dt_nanoseconds
from usv_runtime.node_runtime import VesselNode, run_main, set_stamp
from usv_runtime.ros_common import ParamDoc

__all__ = ["GuidanceNode", "main", "STATE", "CONTACTS", "PARAM_DOCS"]

NODE_NAME = "guidance_node"
#: Inbox keys besides the neighbour ids (ints).
STATE, CONTACTS = "state", "contacts"
#: Frame of every Earth-frame quantity.
FRAME = "map"

_state_nonfinite = FiniteCheck(("x", "y", "psi", "u", "v", "r", "x_dot", "y_dot"))
_contacts_nonfinite = FiniteCheck((), ("x", "y", "obstacle_x", "obstacle_y", "obstacle_vx", "obstacle_vy"))
_broadcast_nonfinite = FiniteCheck(("x", "y", "x_dot", "y_dot"))

#: (others, obstacles at t_k, other ids, obstacle velocities (§17; None when every sensed obstacle is fixed))
Contact = tuple[list[tuple[float, float]], list[tuple[float, float]], list[int], list[tuple[float, float]] | None]

def _offset_docs(prefix: str, whose: str, array: bool = False) -> dict[str, ParamDoc]:
    """p_d(t) = b + a sin((t + phase)/div) of ``whose`` slot (reference.FormationOffset)."""
    lo0 = None if array else 0.0
    return {f"{prefix}.bx": ParamDoc(f"base offset x of {whose} formation slot", "m"),
            f"{prefix}.by": ParamDoc(f"base offset y of {whose} formation slot", "m"),
            f"{prefix}.ax": ParamDoc(f"amplitude x of {whose} time-varying slot", "m"),
            f"{prefix}.ay": ParamDoc(f"amplitude y of {whose} time-varying slot", "m"),
            f"{prefix}.div": ParamDoc(f"time divisor D of {whose} slot (> 0)", "s", lo0),
            f"{prefix}.phase": ParamDoc(f"phase shift of {whose} slot", "s")}


#: Meaning, unit and range of every GuidanceParams parameter (``ros2 param describe``); the
#: ranges are the closed hulls of what GuidanceParams / ApfParams accept (they check the rest).
PARAM_DOCS: dict[str, ParamDoc] = {
    "vessel_id": ParamDoc("i, this vessel's id, 1..num_vessels (spec §8.1; checked against num_vessels)"),
    "dt_ctrl": ParamDoc("control step Delta t (> 0)", "s", 0.0),
    "a0": ParamDoc("a_i0, weight of the virtual leader (G3), >= 0", "", 0.0),
    "neighbors.vessel_id": ParamDoc("ids j of the communication neighbours (a_ij > 0)"),
    "neighbors.weight": ParamDoc("a_ij of each neighbour (G3), > 0"),
    **_offset_docs("neighbors.offset", "each neighbour's", array=True),
    "neighbors.ell": ParamDoc("ell_j = delta_0/d_j of each neighbour (hand point of its broadcast, G2)", "m"),
    **_offset_docs("offset", "this vessel's"),
    "reference.x0": ParamDoc("virtual leader p_0 x at t = 0", "m"),
    "reference.vx": ParamDoc("virtual leader x rate", "m/s"),
    "reference.y0": ParamDoc("virtual leader p_0 y at t = 0", "m"),
    "reference.vy": ParamDoc("virtual leader y rate", "m/s"),
    "K": ParamDoc("(k_1, k_2) of the saturated error feedback before (G0), each > 0", "m/s"),
    "delta0": ParamDoc("delta_0, hand-point distance before (G0), > 0", "m", 0.0),
    "eps": ParamDoc("eps of the saturation before (G0), > 0", "m", 0.0),
    "u_min": ParamDoc("(G9) lower surge limit (< u_max)", "m/s"),
    "u_max": ParamDoc("(G9) upper surge limit (> u_min)", "m/s"),
    "r_max": ParamDoc("(G9) yaw-rate limit, > 0", "rad/s", 0.0),
    "T_f": ParamDoc("(F1) command filter time constant, > 0", "s", 0.0),
    "degree_normalize": ParamDoc("C1: divide the consensus error by the degree d_i"),
    "neighbor_hand": ParamDoc("C3: neighbours broadcast their hand point (must match the fleet)"),
    "lead_comp": ParamDoc("C4: lead compensation of the reference"),
    "sway_comp": ParamDoc("sway compensation: injection | direct | none | paper"),
    "eps_v": ParamDoc("injection regulariser, > 0", "m", 0.0),
    "m_u": ParamDoc("m_iu, surge mass of (A5), > 0", "kg", 0.0),
    "current_x": ParamDoc("V_c x, Earth frame (used when current_known)", "m/s"),
    "current_y": ParamDoc("V_c y, Earth frame (used when current_known)", "m/s"),
    "current_known": ParamDoc("use - d_i R^T V_c in (G5)"),
    "apf.R_lo": ParamDoc("(A1) inter-vessel lower bound R_, >= 0", "m", 0.0),
    "apf.R_hi": ParamDoc("(A1) inter-vessel upper bound R-bar (> R_lo + eps_b)", "m", 0.0),
    "apf.inside": ParamDoc("(A2) d <= R_lo: zero (paper) | clamp (value at R_lo + eps_b)"),
    "apf.eps_b": ParamDoc("finite-barrier band above R_lo, >= 0", "m", 0.0),
    "apf.Ro_lo": ParamDoc("(A3) obstacle safety radius R_o, >= 0", "m", 0.0),
    "apf.Ro_hi": ParamDoc("(A3) obstacle influence radius R-bar_o (> Ro_lo + rho_min)", "m", 0.0),
    "apf.R_ts": ParamDoc("(A4) inflated radius, used as a gain, >= 0", "m", 0.0),
    "apf.eta_s": ParamDoc("(A4) obstacle field coefficient, >= 0", "", 0.0),
    "apf.rho_min": ParamDoc("(A4) clamp of the clearance rho, > 0", "m", 0.0),
    "apf.dg_floor": ParamDoc("(A5) d_0 in d_g^2 = ||E_i/d_i||^2 + d_0^2, >= 0", "m", 0.0),
    "apf.T_c": ParamDoc("(A5) constant t of 1/(m_i t) for vessels, > 0", "s", 0.0),
    "apf.T_o": ParamDoc("(A5) constant t of 1/(m_i t) for obstacles, > 0", "s", 0.0),
    "apf.escape": ParamDoc("spec §15: none (the paper's fields) | vortex ((E1)-(E5))"),
    "apf.esc_kappa_o": ParamDoc("(E1) tangential/radial ratio, obstacles, >= 0", "", 0.0),
    "apf.esc_ell_b": ParamDoc("(E2) starboard bias, >= 0", "m", 0.0),
    "apf.esc_hyst": ParamDoc("(E4) release band beyond Ro_hi, > 0", "m", 0.0),
    "apf.esc_gate": ParamDoc("(E3) leader gate (a_i0 > 0): course | goal | stall"),
    "apf.esc_gate_follower": ParamDoc("(E3) follower gate: course | goal | stall"),
    "apf.esc_v_stall": ParamDoc("(E3) closing speed at which the stall gate is off, > 0", "m/s", 0.0),
    "apf.esc_ahead_pow": ParamDoc("(E3) exponent p, > 0", "", 0.0),
    "apf.esc_kappa_c": ParamDoc("(E5) pair ratio (0 = pairs unchanged), >= 0", "", 0.0),
    "apf.esc_pair_gate": ParamDoc("(E5) pair gate: headon | ahead"),
    "neighbors.parent": ParamDoc("spec §16.2: parent edge of each neighbour, hop(j) < hop(i) in the nominal graph"),
    **_offset_docs("course_slots", "each course slot's", array=True),
    "guid_every": ParamDoc("control steps per guidance step, m = sim.dt_guid / dt_ctrl >= 1 (guidance at k % m == 0; "
                           "(F1) over m dt_ctrl)", "", 1),
}



class GuidanceNode(VesselNode):
    """Eqs. (G1)-(G5), (G9), (F1) of one vessel, lockstep or realtime (docs/PROTOCOL.md)."""

    def __init__(self, **node_kwargs: Any) -> None:
        """Node ``guidance_node``; ``node_kwargs`` go to rclpy's Node (namespace, context, cli_args, parameter_overrides, ...)."""
        super().__init__(NODE_NAME, **node_kwargs)

    # ---- set-up ---------------------------------------------------------------------------------
    def _configure(self) -> None:
        """Declare and check the parameters, create publishers, subscriptions and timers."""
        self._declare_common(num_vessels_required=True)
        self.sensing_range: float = self.declare_param(
            "sensing_range", "double", "sensor range of the contacts, m (-1 = unlimited); the plant filters the "
            "contacts, the node only reports it", -1.0, lo=-1.0)
        if not (self.sensing_range == -1.0 or self.sensing_range >= 0.0):
            raise self.param_error("sensing_range", f"must be -1 (unlimited) or >= 0 (got {self.sensing_range!r})")
        p: GuidanceParams = self.declare_dataclass(GuidanceParams, PARAM_DOCS)
        self._check_vessel_id(p.vessel_id)
        for n in p.neighbors:
            if not 1 <= n.vessel_id <= self.num_vessels:
                raise self.param_error("neighbors.vessel_id", f"neighbour {n.vessel_id} is not in "
                                        f"1..{self.num_vessels} (num_vessels)")
        comms = self.declare_param("comms", "string", "spec §16: the scenario's comms section as JSON (\"\" = ideal "
                              "links); the node applies the link model at the receiver", "")
        try:
            self.links: LinkModel | None = link_model_from_json(comms, n=self.num_vessels, dt=p.dt_ctrl)
        except ScenarioError as exc:
            raise self.param_error("comms", str(exc)) from None
        self.radio: str = self.declare_param("radio", "string", "spec §16.5: QoS of the broadcasts, reliable (DDS "
                                        "repairs loss) or best_effort (realtime: a lost frame is a lost broadcast)",
                                        "reliable")
        if self.radio not in proto.RADIOS or (self.radio != "reliable" and self.mode == proto.LOCKSTEP):
            raise self.param_error("radio", f"must be one of {', '.join(proto.RADIOS)} (best_effort in realtime "
                                    f"only: lockstep needs every message), got {self.radio!r}")
        self.params = p
        self.vessel_id = i = p.vessel_id
        self.law = GuidanceLaw(p)
        lm = self.links
        self.monitor = NeighborMonitor(vessel_id=i, neighbors=p.neighbors, a0=p.a0, dt=p.dt_ctrl,
                                       stale_steps=20 if lm is None else lm.stale_steps,
                                       lost_steps=100 if lm is None else lm.lost_steps)
        #: §16.1 at the receiver: one link j -> i per neighbour (None: ideal links, every broadcast used at once)
        self.receivers = None if lm is None else {n.vessel_id: lm.receiver(n.vessel_id, i) for n in p.neighbors}
        self.ell = p.ell
        self.neighbor_ids: tuple[int, ...] = tuple(n.vessel_id for n in p.neighbors)
        self.dt_ns = dt_nanoseconds(p.dt_ctrl)
        self.every = p.guid_every  #: guidance at the steps k % every == 0 (sim.dt_guid)
        self._state_topic = self.resolve_topic_name(proto.STATE)  # relative: in the node's namespace
        self._contacts_topic = self.resolve_topic_name(proto.CONTACTS)
        self._neighbor_topics = self._declare_neighbor_topics()

        q = rc.data_qos(self.mode)
        self._setup_events()
        qb = rc.broadcast_qos(self.mode, self.radio)
        self._pub_bc = self.create_publisher(NeighborBroadcast, proto.BROADCAST, qb)
        self._pub_cmd = self.create_publisher(GuidanceCommand, proto.GUIDANCE_CMD, q)
        self._bc_msg = NeighborBroadcast(vessel_id=i, hand_point=p.neighbor_hand)
        self._bc_msg.header.frame_id = FRAME
        self._cmd_msg = GuidanceCommand(vessel_id=i)
        self._cmd_msg.header.frame_id = FRAME
        self._cmd_arrays = (self._cmd_msg.e, self._cmd_msg.z, self._cmd_msg.q, self._cmd_msg.z_if)
        self.steps = 0  #: guidance steps computed
        self.warn_unknown_overrides()

        if self.lockstep:
            self.inbox = LockstepInbox((STATE, CONTACTS, *self.neighbor_ids), stride=self.every)
            self._start_watchdog(self.inbox, i, self.dt_ns)
        else:
            self._latest_state: VesselState | None = None
            self._latest_contacts: Contact | None = None
            self._latest_bc: dict[int, Broadcast] = {}
            self.create_timer(p.dt_ctrl * self.every, self.guarded(self._tick), clock=self.steady)
        # inputs: own state and contacts, and the broadcasts of the communication neighbours only
        self.create_subscription(VesselState, proto.STATE, self.guarded(self._on_state), q)
        self.create_subscription(Contacts, proto.CONTACTS, self.guarded(self._on_contacts), q)
        for j in self.neighbor_ids:
            self.create_subscription(NeighborBroadcast, self._neighbor_topics[j],
                                     self.guarded(self._make_on_broadcast(j)), qb)
        self.get_logger().info(
            f"vessel {i} of {self.num_vessels}, {self.mode}; neighbours "
            f"{list(self.neighbor_ids) or 'none'} (a0 = {p.a0:g}), ell = {self.ell:g} m")

    def _declare_neighbor_topics(self) -> dict[int, str]:
        """Broadcast topic of each neighbour j: ``<its namespace>/broadcast``; the namespaces from the
        parameter ``neighbor_namespaces`` (one per neighbors.vessel_id, in that order), by default
        ``<fleet namespace>/usv<j>``."""
        desc = rc.descriptor("neighbor_namespaces", "string_array",
                             "namespace of each neighbour of neighbors.vessel_id, in that order (its broadcast "
                             "topic is <namespace>/broadcast); not given = <fleet_namespace>/usv<j>")
        given = self.declare_parameter("neighbor_namespaces", rc.PARAMETER_TYPES["string_array"], desc).value
        ids = self.neighbor_ids
        if given is None or len(given) == 0:
            spaces = [proto.ns(j, self.fleet_ns) for j in ids]
        elif len(given) != len(ids):
            raise self.param_error("neighbor_namespaces", f"{len(given)} namespaces for {len(ids)} neighbours "
                                   f"{list(ids)} (neighbors.vessel_id)")
        else:
            spaces = [n if n.startswith("/") else proto.join(self.fleet_ns, n) for n in given]
        return {j: proto.join(n, proto.BROADCAST) for j, n in zip(ids, spaces)}

    # ---- inputs -------------------------------------------------------------------------------
    def _on_state(self, m: VesselState) -> None:
        """Own state k: validate, publish own broadcast k at once (G2), keep it (guidance steps only:
        a state between two guidance steps is the controller's)."""
        if self.every > 1 and m.k % self.every:
            return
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
        """Sensed others and obstacles k (R27): validate, keep as (others, obstacles) point lists; §17 the
        obstacles' velocities (empty arrays: every obstacle fixed)."""
        reason = None
        i = self.vessel_id
        if m.vessel_id != i:
            reason = f"vessel_id {m.vessel_id} on the contacts topic of vessel {i}"
        elif not (len(m.ids) == len(m.x) == len(m.y)) or len(m.obstacle_x) != len(m.obstacle_y) or not (
                len(m.obstacle_vx) == len(m.obstacle_vy) and len(m.obstacle_vx) in (0, len(m.obstacle_x))):
            reason = (f"array lengths differ (ids {len(m.ids)}, x {len(m.x)}, y {len(m.y)}, obstacle_x "
                      f"{len(m.obstacle_x)}, obstacle_y {len(m.obstacle_y)}, obstacle_vx {len(m.obstacle_vx)}, "
                      f"obstacle_vy {len(m.obstacle_vy)})")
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
        vel = list(zip(m.obstacle_vx, m.obstacle_vy))
        moving = any(vx != 0.0 or vy != 0.0 for vx, vy in vel)  # §17: None keeps the fixed-obstacle path exact
        value: Contact = (list(zip(m.x, m.y)), list(zip(m.obstacle_x, m.obstacle_y)), list(m.ids),
                          vel if moving else None)
        if self.lockstep:
            if self.inbox.put(CONTACTS, m.k, value, self.now_s()):
                self._step_ready()
        else:
            self._latest_contacts = value

    def _make_on_broadcast(self, j: int) -> Any:
        """Callback of neighbour j's broadcast topic."""
        topic = self._neighbor_topics[j]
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
                if self.receivers is not None:  # §16.1 on the sender's step count (wall-clock in realtime)
                    self.receivers[j].offer(m.k, b)

        on_broadcast.__name__ = f"on_broadcast_{j}"
        return on_broadcast

    # ---- stepping -----------------------------------------------------------------------------
    def _step_ready(self) -> None:
        """Lockstep: step every complete step (in order), forget it."""
        inbox = self.inbox
        while inbox.ready() and self.exit_code is None:
            k, got = inbox.pop(self.now_s())
            s: VesselState = got[STATE]
            others, obstacles, ids, ovel = got[CONTACTS]
            rcv = self.receivers
            if rcv is None:
                self._step(k, s, {j: got[j] for j in self.neighbor_ids}, others, obstacles, ids, ovel)
                continue
            for j in self.neighbor_ids:  # §16.1: every message flows; the model decides what is usable
                rcv[j].offer(k, got[j])
            if self.links.node_down(self.vessel_id, "guidance", k):  # type: ignore[union-attr]
                self._publish_held_command(k)  # §16.3 frozen: no law step; the controller treats it as absent
                continue
            self._step(k, s, {j: rc.take(k) for j, rc in rcv.items()}, others, obstacles, ids, ovel)

    def _tick(self) -> None:
        """Realtime: one step with the latest inputs (skipped until every input was heard once; with a comms
        section only until the own state and contacts were: a neighbour not heard yet is lost, spec §16.2)."""
        s = self._latest_state
        c = self._latest_contacts
        if s is None or c is None:
            return
        if self.receivers is None:
            if len(self._latest_bc) < len(self.neighbor_ids):
                return
            self._step(s.k, s, self._latest_bc, c[0], c[1], c[2], c[3])
        elif not self.links.node_down(self.vessel_id, "guidance", s.k):  # type: ignore[union-attr]
            self._step(s.k, s, {j: rc.take(s.k) for j, rc in self.receivers.items()}, c[0], c[1], c[2], c[3])

    def _publish_held_command(self, k: int) -> None:
        """Lockstep, node stopped (§16.3): the previous GuidanceCommand again with step k (the protocol needs
        a message; the controller applies the same model and treats it as not received)."""
        m = self._cmd_msg
        set_stamp(m.header, k, self.dt_ns)
        m.k = k
        self._pub_cmd.publish(m)

    def _step(self, k: int, s: VesselState, neighbors: dict[int, Broadcast], others: list, obstacles: list,
              ids: list[int], obstacle_v: list[tuple[float, float]] | None = None) -> None:
        """§16.2 and GuidanceLaw.step on exactly these inputs, publish GuidanceCommand k (WARN per transition)."""
        extra: dict = {}
        if self.params.apf.escape == "vortex":  # (E3)/(E5) read the own ground velocity and the contact ids
            extra = {"xdot": s.x_dot, "ydot": s.y_dot, "other_ids": ids}
            if obstacle_v is not None:
                extra["obstacle_velocities"] = obstacle_v  # §17 (E5): the moving contacts' measured courses
        g, st = guidance_step_with_links(self.law, self.monitor, k=k, x=s.x, y=s.y, psi=s.psi, v=s.v,
                                         usable=neighbors, others=others, obstacles=obstacles, **extra)
        self.steps += 1
        for tr in st.transitions:
            self._warn_transition(tr.k, tr.neighbor, tr.old, tr.new, tr.age)
        self._pub_cmd.publish(self._fill_command(g, st))

    def _warn_transition(self, k: int, j: int, old: int, new: int, age: int) -> None:
        """§16.2: RunEvent WARN once per neighbour-class transition, naming vessel, neighbour and time."""
        t = k * self.params.dt_ctrl
        age_text = "never heard" if age < 0 else f"age {age} steps, {age * self.params.dt_ctrl:.3f} s"
        text = (f"vessel {self.vessel_id}: neighbour {j} {CLASS_NAMES[old]} -> {CLASS_NAMES[new]} at t = {t:.2f} s "
                f"({age_text})")
        ev = RunEvent(level=RunEvent.WARN, node=self.get_fully_qualified_name(), vessel_id=self.vessel_id,
                      k=max(0, int(k)), text=text)
        set_stamp(ev.header, max(0, int(k)), self.dt_ns)
        if self._events_pub is not None:
            self._events_pub.publish(ev)
        self.get_logger().warning(text)

    def _fill_command(self, g: GuidanceOutput, st: LinkStatus) -> GuidanceCommand:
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
        m.n_fresh, m.n_stale, m.n_lost = st.n_fresh, st.n_stale, st.n_lost
        m.max_age = st.max_age * self.params.dt_ctrl if st.max_age >= 0 else -1.0
        return m

    def _publish_broadcast(self, s: VesselState) -> None:
        """Eq. (G2) from the own state k only (measured ground velocity), published at once (realtime: not while
        the node is stopped by a §16 node fault; lockstep: always, the receivers' model drops it)."""
        if (not self.lockstep and self.links is not None
                and self.links.node_down(self.vessel_id, "guidance", s.k)):
            return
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
        return self._neighbor_topics[int(key)]


def main(args: Sequence[str] | None = None) -> int:
    """Console script ``guidance_node``: run one guidance node; exit 0, 1, 2 (parameters), 3 (FATAL), 130."""
    return run_main(GuidanceNode, args)


if __name__ == "__main__":
    sys.exit(main())
