"""``controller_node``: :class:`~usv_control.smc.QuantizedController` of vessel i as a ROS 2 node.

A thin adapter (docs/PROTOCOL.md): (C1)-(C5), (Q1) by ``QuantizedController.step`` on the own
state k (u, v, r) and guidance_cmd k (u_dc, u_dc_dot, r_dc, r_dc_dot), exactly as
``usv_sim.batch.step_fleet`` calls it. Subscribes ``/usv<i>/state``, ``/usv<i>/guidance_cmd``;
publishes ``/usv<i>/quantized_input`` (integer levels n_u, n_r and steps o_u, o_r) then
``/usv<i>/controller_diag`` (data_qos(mode)), FATAL RunEvents on ``/usvf/events``.

Run: ``controller_node --ros-args -r __ns:=/usv2 --params-file usv2_controller.yaml``.
Exit codes: see :mod:`usv_guidance.node_runtime`.
"""

from __future__ import annotations

import sys
from typing import Any, Sequence

from usv_formation_msgs.msg import ControllerDiagnostics, GuidanceCommand, QuantizedInput, VesselState
from usv_guidance import ros_common as rc
from usv_guidance.lockstep import FiniteCheck, LockstepInbox, dt_nanoseconds
from usv_guidance.node_runtime import VesselNode, run_main, set_stamp
from usv_guidance.ros_common import ParameterError

from .smc import ControlOutput, ControllerParams, QuantizedController

__all__ = ["ControllerNode", "main", "STATE", "COMMAND"]

NODE_NAME = "controller_node"
#: Inbox keys.
STATE, COMMAND = "state", "cmd"

_state_nonfinite = FiniteCheck(("x", "y", "psi", "u", "v", "r", "x_dot", "y_dot"))
_command_nonfinite = FiniteCheck(("u_d", "r_d", "u_d_raw", "r_d_raw", "u_dc", "r_dc", "u_dc_dot", "r_dc_dot", "pi"),
                                 ("e", "z", "q", "z_if"))


class ControllerNode(VesselNode):
    """Eqs. (C1)-(C5), (Q1) of one vessel, lockstep or realtime (docs/PROTOCOL.md)."""

    def __init__(self, **node_kwargs: Any) -> None:
        """Node ``controller_node``; ``node_kwargs`` go to rclpy's Node (namespace, context, cli_args, parameter_overrides, ...)."""
        super().__init__(NODE_NAME, **node_kwargs)

    def _configure(self) -> None:
        """Declare and check the parameters, create publishers, subscriptions and timers."""
        self._declare_common(num_vessels_required=False)
        p: ControllerParams = self._declare_dataclass(ControllerParams)
        self._check_vessel_id(p.vessel_id)
        self.params = p
        self.vessel_id = i = p.vessel_id
        self.controller = QuantizedController(p)
        self.dt_ns = dt_nanoseconds(p.dt_ctrl)
        self._state_topic = rc.state_topic(i)
        self._cmd_topic = rc.command_topic(i)

        q = rc.data_qos(self.mode)
        self._setup_events()
        self._pub_input = self.create_publisher(QuantizedInput, rc.input_topic(i), q)
        self._pub_diag = self.create_publisher(ControllerDiagnostics, rc.diagnostics_topic(i), q)
        self._input_msg = QuantizedInput(vessel_id=i, o_u=p.surge.o, o_r=p.yaw.o)
        self._diag_msg = ControllerDiagnostics(vessel_id=i)
        self.steps = 0  #: controller steps computed
        self._warn_unknown_overrides()

        if self.lockstep:
            self.inbox = LockstepInbox((STATE, COMMAND))
            self._start_watchdog(self.inbox, i, self.dt_ns)
        else:
            self._latest_state: VesselState | None = None
            self._latest_cmd: GuidanceCommand | None = None
            self.create_timer(p.dt_ctrl, self.guarded(self._tick), clock=self.steady)
        self.create_subscription(VesselState, self._state_topic, self.guarded(self._on_state), q)
        self.create_subscription(GuidanceCommand, self._cmd_topic, self.guarded(self._on_command), q)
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
                    self._step(k, got[STATE], got[COMMAND])
        elif key == STATE:
            self._latest_state = m
        else:
            self._latest_cmd = m

    # ---- stepping -----------------------------------------------------------------------------
    def _step(self, k: int, s: VesselState, g: GuidanceCommand) -> None:
        """QuantizedController.step, publish quantized_input k then controller_diag k."""
        c = self.controller.step(k=k, u=s.u, v=s.v, r=s.r, u_dc=g.u_dc, u_dc_dot=g.u_dc_dot, r_dc=g.r_dc,
                                 r_dc_dot=g.r_dc_dot)
        self.steps += 1
        self._publish(k, c)

    def _tick(self) -> None:
        """Realtime: one step with the latest state and command; zero levels (valid_state false) without both."""
        s, g = self._latest_state, self._latest_cmd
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
