"""``controller_node``: :class:`~usv_control.smc.QuantizedController` of vessel i as a ROS 2 node.

A thin adapter (docs/PROTOCOL.md): (C1)-(C5), (Q1) by ``QuantizedController.step`` on the own
state k (u, v, r) and guidance_cmd k (u_dc, u_dc_dot, r_dc, r_dc_dot), exactly as
``usv_sim.batch.step_fleet`` calls it. Subscribes ``/usv<i>/state``, ``/usv<i>/guidance_cmd``;
publishes ``/usv<i>/quantized_input`` (integer levels n_u, n_r and steps o_u, o_r) then
``/usv<i>/controller_diag`` (data_qos(mode)), FATAL RunEvents on ``/usvf/events``.

Run: ``controller_node --ros-args -r __ns:=/usv2 --params-file usv2_controller.yaml``.
Exit codes: see :mod:`usv_runtime.node_runtime`.
"""

from __future__ import annotations

import sys
from typing import Any, Sequence

from usv_formation_msgs.msg import ControllerDiagnostics, GuidanceCommand, QuantizedInput, VesselState
from usv_runtime import ros_common as rc
from usv_core import protocol as proto
from usv_runtime.lockstep import FiniteCheck, LockstepInbox, dt_nanoseconds
from usv_runtime.node_runtime import VesselNode, run_main, set_stamp
from usv_runtime.ros_common import ParamDoc

from usv_core.comms import LinkModel, link_model_from_json, steps_floor
from usv_core.scenario import CommsCfg, ScenarioError

from .failsafe import CommandHold, FailsafeParams
from .hold import GuidanceHold, HoldParams
from .smc import ControlOutput, ControllerParams, QuantizedController

__all__ = ["ControllerNode", "main", "STATE", "COMMAND", "PARAM_DOCS"]

NODE_NAME = "controller_node"
#: Inbox keys.
STATE, COMMAND = "state", "cmd"

_state_nonfinite = FiniteCheck(("x", "y", "psi", "u", "v", "r", "x_dot", "y_dot"))
_command_nonfinite = FiniteCheck(("u_d", "r_d", "u_d_raw", "r_d_raw", "u_dc", "r_dc", "u_dc_dot", "r_dc_dot", "pi"),
                                 ("e", "z", "q", "z_if"))


def _channel_docs(ch: str, force: str, what: str) -> dict[str, ParamDoc]:
    """The ChannelParams of one channel (``ch`` surge | yaw; ``force`` N | N m; ``what`` u | r)."""
    p = f"{ch}."
    return {
        p + "m": ParamDoc(f"known gain m of paper (29), {ch} channel, > 0", "kg" if ch == "surge" else "kg m^2", 0.0),
        p + "l": ParamDoc(f"l of (C2), {ch}, >= 0", "1/s", 0.0),
        p + "b": ParamDoc(f"integral gain b of (C1), {ch}, >= 0", "1/s", 0.0),
        p + "eta": ParamDoc(f"switching gain eta of (C2), {ch}, >= 0", "", 0.0),
        p + "dbar": ParamDoc(f"disturbance bound of (C2), {ch}, >= 0", "", 0.0),
        p + "rho": ParamDoc(f"rho of (C4), {ch}, > 0", "", 0.0),
        p + "gamma_W": ParamDoc(f"NN adaptation gain of (C5), {ch}, >= 0", "", 0.0),
        p + "gamma_alpha": ParamDoc(f"alpha adaptation gain of (C5), {ch}, >= 0", "", 0.0),
        p + "sigma_a": ParamDoc(f"sigma-modification of alpha (R16), {ch}, >= 0", "", 0.0),
        p + "sigma_W": ParamDoc(f"NN leakage (R19, C5), {ch}, >= 0", "", 0.0),
        p + "alpha0": ParamDoc(f"alpha_hat(0), {ch}, in [alpha_min, alpha_max]", "", 0.0),
        p + "alpha_min": ParamDoc(f"projection lower bound of alpha_hat, {ch}, > 0", "", 0.0),
        p + "alpha_max": ParamDoc(f"projection upper bound of alpha_hat, {ch}, >= alpha_min", "", 0.0),
        p + "sign": ParamDoc(f"switching function of (C2), {ch}: sgn (paper) | sat (boundary layer, R20)"),
        p + "phi_b": ParamDoc(f"boundary-layer width Phi_b of sat(s/Phi_b), {ch}, > 0", "rad/s" if ch == "yaw" else "m/s",
                              0.0),
        p + "I_max": ParamDoc(f"clamp |I| <= I_max of the integral of (C1), {ch}, > 0 (inf allowed)",
                              "rad" if ch == "yaw" else "m", 0.0),
        p + "tau_max": ParamDoc(f"actuator limit of {what}, -1 = unlimited, else >= o", force, -1.0),
        p + "o": ParamDoc(f"quantization step o of (Q1), {ch}, > 0", force, 0.0),
    }


#: Meaning, unit and range of every ControllerParams parameter (``ros2 param describe``); the
#: ranges are the closed hulls of what ControllerParams / ChannelParams / RbfParams accept.
PARAM_DOCS: dict[str, ParamDoc] = {
    "vessel_id": ParamDoc("i, this vessel's id, 1..num_vessels (spec §8.1; checked against num_vessels)"),
    "dt_ctrl": ParamDoc("control step, forward Euler of (C1), (C5), > 0", "s", 0.0),
    **_channel_docs("surge", "N", "tau_u"),
    **_channel_docs("yaw", "N m", "tau_r"),
    "nn.c_u": ParamDoc("RBF centres in surge speed u (C5)", "m/s"),
    "nn.c_v": ParamDoc("RBF centres in sway speed v (C5)", "m/s"),
    "nn.c_r": ParamDoc("RBF centres in yaw rate r (C5)", "rad/s"),
    "nn.w_u": ParamDoc("RBF width in u, > 0", "m/s", 0.0),
    "nn.w_v": ParamDoc("RBF width in v, > 0", "m/s", 0.0),
    "nn.w_r": ParamDoc("RBF width in r, > 0", "rad/s", 0.0),
}


class ControllerNode(VesselNode):
    """Eqs. (C1)-(C5), (Q1) of one vessel, lockstep or realtime (docs/PROTOCOL.md)."""

    def __init__(self, **node_kwargs: Any) -> None:
        """Node ``controller_node``; ``node_kwargs`` go to rclpy's Node (namespace, context, cli_args,
        parameter_overrides, ...)."""
        super().__init__(NODE_NAME, **node_kwargs)

    def _configure(self) -> None:
        """Declare and check the parameters, create publishers, subscriptions and timers."""
        self._declare_common(num_vessels_required=False)
        p: ControllerParams = self.declare_dataclass(ControllerParams, PARAM_DOCS)
        self._check_vessel_id(p.vessel_id)
        comms = self.declare_param("comms", "string", "spec §16: the scenario's comms section as JSON (\"\" = ideal "
                              "links): node faults and the command hold / come-to-rest fail-safe", "")
        try:
            self.links: LinkModel | None = link_model_from_json(comms, n=max(self.num_vessels, p.vessel_id),
                                                                dt=p.dt_ctrl)
        except ScenarioError as exc:
            raise self.param_error("comms", str(exc)) from None
        lm = self.links
        # §16.3 hold / come to rest: with a comms section, and always in realtime (the defaults of §16.1)
        cfg = lm.cfg if lm is not None else CommsCfg()
        self.hold = None if (lm is None and self.lockstep) else CommandHold(FailsafeParams(
            dt_ctrl=p.dt_ctrl, stale_steps=steps_floor(cfg.cmd_stale_after, p.dt_ctrl),
            lost_steps=steps_floor(cfg.cmd_lost_after, p.dt_ctrl), stop_time=cfg.stop_time))
        self._k_cmd_used = -1  # realtime: step of the newest command already used
        # (F2) guidance every guid_every control steps (sim.dt_guid): the command continued in between
        every = self.declare_param("guid_every", "integer", "control steps per guidance step, m = sim.dt_guid / "
                                   "dt_ctrl >= 1: guidance_cmd comes at the steps k % m == 0; in between (F2) continues "
                                   "the command filter", 1, lo=1)
        T_f = self.declare_param("T_f", "double", "(F1) command filter time constant of the guidance, for the (F2) "
                                 "continuation (used when guid_every > 1) [s]", 0.2, lo=0.0)
        try:
            hp = HoldParams(dt_ctrl=p.dt_ctrl, every=int(every), T_f=float(T_f))
        except ValueError as exc:
            raise self.param_error("guid_every" if "every" in str(exc) else "T_f", str(exc)) from None
        if hp.every > 1 and lm is not None:
            raise self.param_error("guid_every", "guid_every > 1 is not supported with a comms section "
                                   "(sim.dt_guid with §16 links)")
        self.every = hp.every
        self.ghold: GuidanceHold | None = GuidanceHold(hp) if hp.every > 1 else None
        self.params = p
        self.vessel_id = i = p.vessel_id
        self.controller = QuantizedController(p)
        self.dt_ns = dt_nanoseconds(p.dt_ctrl)
        self._state_topic = self.resolve_topic_name(proto.STATE)  # relative: in the node's namespace
        self._cmd_topic = self.resolve_topic_name(proto.GUIDANCE_CMD)

        q = rc.data_qos(self.mode)
        self._setup_events()
        self._pub_input = self.create_publisher(QuantizedInput, proto.QUANTIZED_INPUT, q)
        self._pub_diag = self.create_publisher(ControllerDiagnostics, proto.CONTROLLER_DIAG, q)
        self._input_msg = QuantizedInput(vessel_id=i, o_u=p.surge.o, o_r=p.yaw.o)
        self._diag_msg = ControllerDiagnostics(vessel_id=i)
        self.steps = 0  #: controller steps computed
        self.warn_unknown_overrides()

        if self.lockstep:
            self.inbox = LockstepInbox((STATE, COMMAND), every={COMMAND: self.every})
            self._start_watchdog(self.inbox, i, self.dt_ns)
        else:
            self._latest_state: VesselState | None = None
            self._latest_cmd: GuidanceCommand | None = None
            self.create_timer(p.dt_ctrl, self.guarded(self._tick), clock=self.steady)
        self.create_subscription(VesselState, proto.STATE, self.guarded(self._on_state), q)
        self.create_subscription(GuidanceCommand, proto.GUIDANCE_CMD, self.guarded(self._on_command), q)
        self.get_logger().info(f"vessel {i}, {self.mode}; o_u = {p.surge.o:g} N, o_r = {p.yaw.o:g} N m")

    # ---- inputs -------------------------------------------------------------------------------
    def _on_state(self, m: VesselState) -> None:
        """Own state k: validate, keep."""
        self._take(STATE, m, self._state_topic, self.own_message_problem(m, "state", _state_nonfinite))

    def _on_command(self, m: GuidanceCommand) -> None:
        """Own guidance_cmd k (G9), (F1): validate, keep."""
        self._take(COMMAND, m, self._cmd_topic, self.own_message_problem(m, "guidance_cmd", _command_nonfinite))

    def _take(self, key: str, m: Any, topic: str, reason: str | None) -> None:
        """Keep a validated input (lockstep: by k, step when complete; realtime: the latest)."""
        if reason is None and self.lockstep:
            reason = self.inbox.reject_reason(key, m.k)
        if reason is not None:
            self.bad_data(sender=m.vessel_id, topic=topic, k=m.k, reason=reason, own_id=self.vessel_id,
                          dt_ns=self.dt_ns)
            return
        if self.lockstep:
            if self.inbox.put(key, m.k, m, self.now_s()):
                inbox = self.inbox
                while inbox.ready() and self.exit_code is None:
                    k, got = inbox.pop(self.now_s())
                    self._step(k, got[STATE], got.get(COMMAND))
        elif key == STATE:
            self._latest_state = m
        else:
            self._latest_cmd = m

    # ---- stepping -----------------------------------------------------------------------------
    def _step(self, k: int, s: VesselState, g: GuidanceCommand | None) -> None:
        """QuantizedController.step, publish quantized_input k then controller_diag k (§16.3: with the
        command hold; g None = no command at k)."""
        lm = self.links
        if self.ghold is not None:
            self._step_held(k, s, g)
            return
        if self.hold is None:
            c = self.controller.step(k=k, u=s.u, v=s.v, r=s.r, u_dc=g.u_dc, u_dc_dot=g.u_dc_dot,  # type: ignore[union-attr]
                                     r_dc=g.r_dc, r_dc_dot=g.r_dc_dot)  # type: ignore[union-attr]
            self.steps += 1
            self._publish(k, c)
            return
        if lm is not None and lm.node_down(self.vessel_id, "controller", k):  # frozen; lockstep: re-send (absent)
            if self.lockstep:
                self._republish(k)
            return
        if g is not None and self.lockstep and lm is not None and lm.node_down(self.vessel_id, "guidance", k):
            g = None  # the guidance node is stopped: its message is absent
        cmd = None if g is None else (g.u_dc, g.u_dc_dot, g.r_dc, g.r_dc_dot)
        (u_dc, u_dc_dot, r_dc, r_dc_dot), _ = self.hold.command(k, cmd)  # type: ignore[union-attr]
        c = self.controller.step(k=k, u=s.u, v=s.v, r=s.r, u_dc=u_dc, u_dc_dot=u_dc_dot, r_dc=r_dc, r_dc_dot=r_dc_dot)
        self.steps += 1
        self._publish(k, c)

    def _step_held(self, k: int, s: VesselState, g: GuidanceCommand | None) -> None:
        """guid_every > 1: (F2) the latest guidance command continued to step k (lockstep: one at every
        k % m == 0); realtime: when it is m or more steps old, the §16.3 hold takes over from the last
        command used (stale / rest), as for a missing command."""
        gh = self.ghold
        if g is not None:
            gh.put(g.k, (g.u_dc, g.u_dc_dot, g.r_dc, g.r_dc_dot))  # type: ignore[union-attr]
        cmd = gh.at(k)  # type: ignore[union-attr]
        if self.hold is not None:  # realtime
            cmd, _ = self.hold.command(k, cmd)
        elif cmd is None:
            raise RuntimeError(f"no guidance command for step {k} (guid_every {self.every})")
        u_dc, u_dc_dot, r_dc, r_dc_dot = cmd
        c = self.controller.step(k=k, u=s.u, v=s.v, r=s.r, u_dc=u_dc, u_dc_dot=u_dc_dot, r_dc=r_dc, r_dc_dot=r_dc_dot)
        self.steps += 1
        self._publish(k, c)

    def _republish(self, k: int) -> None:
        """The previous QuantizedInput and ControllerDiagnostics again with step k."""
        for m in (self._input_msg, self._diag_msg):
            set_stamp(m.header, k, self.dt_ns)
            m.k = k
        self._pub_input.publish(self._input_msg)
        self._pub_diag.publish(self._diag_msg)

    def _tick(self) -> None:
        """Realtime: one step with the latest state and command; zero levels (valid_state false) without both."""
        s, g = self._latest_state, self._latest_cmd
        if self.hold is not None and s is not None:  # §16.3: a command is used once; then held / rest
            if g is not None and g.k <= self._k_cmd_used:
                g = None
            elif g is not None:
                self._k_cmd_used = g.k
            if self._k_cmd_used >= 0:
                self._step(s.k, s, g)
                return
        if s is None or g is None:
            self._publish(0 if s is None else s.k, None)
            return
        self._step(s.k, s, g)

    def _publish(self, k: int, c: ControlOutput | None) -> None:
        """QuantizedInput k (Q1 levels) then ControllerDiagnostics k; c None: zero levels, valid_state false."""
        m = self._input_msg
        set_stamp(m.header, k, self.dt_ns)
        m.k = k
        d = self._diag_msg
        set_stamp(d.header, k, self.dt_ns)
        d.k = k
        d.dropped = self.dropped
        if c is None:
            m.n_u = m.n_r = 0
            d.valid_state = False
            d.tau_u = d.tau_r = d.e_u = d.e_r = d.s_u = d.s_r = d.kappa_u = d.kappa_r = 0.0
            d.alpha_u = d.alpha_r = d.w_norm_u = d.w_norm_r = d.f_hat_u = d.f_hat_r = 0.0
            d.sat_u = d.sat_r = False
        else:
            m.n_u, m.n_r = c.n_u, c.n_r
            d.valid_state = True
            d.tau_u, d.tau_r, d.sat_u, d.sat_r = c.tau_u, c.tau_r, c.sat_u, c.sat_r
            d.e_u, d.e_r, d.s_u, d.s_r = c.e_u, c.e_r, c.s_u, c.s_r
            d.kappa_u, d.kappa_r, d.alpha_u, d.alpha_r = c.kappa_u, c.kappa_r, c.alpha_u, c.alpha_r
            d.w_norm_u, d.w_norm_r, d.f_hat_u, d.f_hat_r = c.W_norm_u, c.W_norm_r, c.Fhat_u, c.Fhat_r
        self._pub_input.publish(m)
        self._pub_diag.publish(d)

    def input_topic(self, key: Any) -> str:
        """Topic of an inbox key: own state or own guidance_cmd."""
        return self._state_topic if key == STATE else self._cmd_topic


def main(args: Sequence[str] | None = None) -> int:
    """Console script ``controller_node``: run one controller node; exit 0, 1, 2 (parameters), 3 (FATAL), 130."""
    return run_main(ControllerNode, args)


if __name__ == "__main__":
    sys.exit(main())
