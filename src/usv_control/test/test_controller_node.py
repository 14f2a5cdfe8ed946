"""controller_node: lockstep parity with QuantizedController.step (bitwise), realtime zero levels, bad data, exits.

In-process tests build the node and a driver node on a fresh Context per test (domain from the
``ros_domain`` fixture, discovery on localhost); every spin has a timeout. Inputs: the states
and filtered guidance commands of a short ``usv_sim.batch.simulate`` run of the default scenario.
"""

from __future__ import annotations

import json
import math
import struct
import subprocess
import tempfile
from pathlib import Path
from typing import Any, Callable

import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("usv_formation_msgs.msg")

from rclpy.context import Context  # noqa: E402
from rclpy.node import Node  # noqa: E402
from usv_formation_msgs.msg import (ControllerDiagnostics, GuidanceCommand, QuantizedInput, RunEvent,  # noqa: E402
                                    VesselState)

from usv_control.controller_node import ControllerNode  # noqa: E402
from usv_control.smc import ControlOutput, QuantizedController  # noqa: E402
from usv_runtime import ros_common as rc  # noqa: E402
from usv_core import protocol as proto  # noqa: E402
from usv_runtime.node_runtime import FatalError, make_executor, spin_until_exit  # noqa: E402

pytest.importorskip("usv_sim")
from usv_sim import fleet  # noqa: E402
from usv_sim.batch import simulate  # noqa: E402
from usv_tools.params import write_params  # noqa: E402
from usv_core.scenario import load_scenario  # noqa: E402
from usv_runtime.install import executable, package_prefix  # noqa: E402

STEPS = 8
SPIN_TIMEOUT = 60.0  # generous: a loaded CI machine (only a failing test waits this long)


@pytest.fixture(scope="module")
def run() -> tuple[Any, Any]:
    """Default scenario and a short batch run."""
    sc = load_scenario("default")
    return sc, simulate(sc, steps=STEPS)


@pytest.fixture
def ctx(ros_domain: int):
    """A fresh Context on the test's domain; shut down afterwards."""
    c = Context()
    rclpy.init(context=c, domain_id=ros_domain)
    try:
        yield c
    finally:
        rclpy.try_shutdown(context=c)


def bits(x: float) -> bytes:
    return struct.pack("<d", x)


def make_node(ctx: Context, sc: Any, i: int, **params: Any) -> ControllerNode:
    """Controller node of vessel i (1-based) as `usvf run` builds it: the params file `usvf params`
    writes (``--params-file``), the namespace, then ``-p name:=value`` for each override."""
    d = Path(tempfile.mkdtemp(prefix="usvf-params-"))
    write_params(sc, d)
    extra = [a for k, v in params.items() for a in ("-p", f"{k}:={v if isinstance(v, str) else json.dumps(v)}")]
    return ControllerNode(context=ctx, start_parameter_services=False, use_global_arguments=False,
                          cli_args=["--ros-args", "-r", f"__ns:={proto.ns(i)}", "--params-file",
                                    str(d / f"usv{i}_controller.yaml"), *extra])


class Driver:
    """Publishes own state and guidance command of vessel i; collects inputs, diagnostics, events."""

    def __init__(self, ctx: Context, sc: Any, rec: Any, i: int, mode: str = proto.LOCKSTEP) -> None:
        self.sc, self.rec, self.i = sc, rec, i
        self.node = Node("driver", context=ctx, start_parameter_services=False)
        q = rc.data_qos(mode)
        self.pub_state = self.node.create_publisher(VesselState, proto.state_topic(i), q)
        self.pub_cmd = self.node.create_publisher(GuidanceCommand, proto.command_topic(i), q)
        self.inputs: list[QuantizedInput] = []
        self.diags: list[ControllerDiagnostics] = []
        self.order: list[str] = []
        self.events: list[RunEvent] = []
        self.node.create_subscription(QuantizedInput, proto.input_topic(i), self._on_input, q)
        self.node.create_subscription(ControllerDiagnostics, proto.diagnostics_topic(i), self._on_diag, q)
        self.events_sub = self.node.create_subscription(RunEvent, proto.EVENTS, self.events.append, rc.event_qos())

    def _on_input(self, m: QuantizedInput) -> None:
        self.inputs.append(m)
        self.order.append(f"input {m.k}")

    def _on_diag(self, m: ControllerDiagnostics) -> None:
        self.diags.append(m)
        self.order.append(f"diag {m.k}")

    def state_msg(self, k: int) -> VesselState:
        x, y, psi, u, v, r = (float(a) for a in self.rec.X[k, self.i - 1])
        xd, yd = (float(a) for a in self.rec.pdot[k, self.i - 1])
        return VesselState(vessel_id=self.i, k=k, x=x, y=y, psi=psi, u=u, v=v, r=r, x_dot=xd, y_dot=yd)

    def cmd_msg(self, k: int) -> GuidanceCommand:
        j = self.i - 1
        return GuidanceCommand(vessel_id=self.i, k=k, u_d=float(self.rec.u_d[k, j]), r_d=float(self.rec.r_d[k, j]),
                               u_dc=float(self.rec.u_dc[k, j]), r_dc=float(self.rec.r_dc[k, j]),
                               u_dc_dot=float(self.rec.u_dc_dot[k, j]), r_dc_dot=float(self.rec.r_dc_dot[k, j]))

    def control_inputs(self, k: int) -> dict[str, Any]:
        """What usv_sim.batch.step_fleet gives QuantizedController.step of vessel i at step k."""
        s, g = self.state_msg(k), self.cmd_msg(k)
        return dict(k=k, u=s.u, v=s.v, r=s.r, u_dc=g.u_dc, u_dc_dot=g.u_dc_dot, r_dc=g.r_dc, r_dc_dot=g.r_dc_dot)


def spin_until(ex: Any, nodes: list[Node], pred: Callable[[], bool], timeout: float = SPIN_TIMEOUT) -> None:
    """Spin (with timeouts) until pred() holds; fail after ``timeout`` s."""
    spin_until_exit(ex, nodes, until=pred, timeout_sec=timeout, raise_failure=True)
    assert pred(), "timed out"


def assert_output_equals(m: QuantizedInput, d: ControllerDiagnostics, c: ControlOutput, sc: Any, dt_ns: int) -> None:
    """Published levels and diagnostics are bitwise the controller's output; stamps t_k from k."""
    assert (m.vessel_id, m.k, m.n_u, m.n_r) == (c.vessel_id, c.k, c.n_u, c.n_r)
    assert bits(m.o_u) == bits(sc.quant.o_u) and bits(m.o_r) == bits(sc.quant.o_r)
    assert (d.vessel_id, d.k, d.valid_state, d.sat_u, d.sat_r, d.dropped) == (c.vessel_id, c.k, True, c.sat_u,
                                                                               c.sat_r, 0)
    pairs = {"tau_u": "tau_u", "tau_r": "tau_r", "e_u": "e_u", "e_r": "e_r", "s_u": "s_u", "s_r": "s_r",
             "kappa_u": "kappa_u", "kappa_r": "kappa_r", "alpha_u": "alpha_u", "alpha_r": "alpha_r",
             "w_norm_u": "W_norm_u", "w_norm_r": "W_norm_r", "f_hat_u": "Fhat_u", "f_hat_r": "Fhat_r"}
    for mf, cf in pairs.items():
        assert bits(getattr(d, mf)) == bits(getattr(c, cf)), mf
    for msg in (m, d):
        assert msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec == c.k * dt_ns


# ---- in-process ROS tests ------------------------------------------------------------------------
def test_lockstep_bitwise_equals_quantized_controller(ctx, run) -> None:
    """USV3 of default, k = 0..7: quantized_input then controller_diag k, bitwise the controller's output and the batch's levels."""  # noqa: E501
    sc, rec = run
    i = 3
    node = make_node(ctx, sc, i)
    drv = Driver(ctx, sc, rec, i)
    ex = make_executor("events", ctx)
    ex.add_node(node)
    ex.add_node(drv.node)
    try:
        ref = QuantizedController(fleet.controller_params(sc, i - 1))
        for k in range(STEPS):
            drv.pub_cmd.publish(drv.cmd_msg(k)) if k % 2 else drv.pub_state.publish(drv.state_msg(k))
            spin_until_exit(ex, [node], timeout_sec=0.02, raise_failure=True)
            assert len(drv.inputs) == k  # one of the two inputs is still missing
            drv.pub_state.publish(drv.state_msg(k)) if k % 2 else drv.pub_cmd.publish(drv.cmd_msg(k))
            spin_until(ex, [node], lambda: len(drv.diags) > k)
            c = ref.step(**drv.control_inputs(k))
            assert_output_equals(drv.inputs[k], drv.diags[k], c, sc, node.dt_ns)
            assert (c.n_u, c.n_r) == (int(rec.n_u[k, i - 1]), int(rec.n_r[k, i - 1]))  # = the batch run
        assert drv.order == [f"{kind} {k}" for k in range(STEPS) for kind in ("input", "diag")]
        assert node.steps == STEPS and node.exit_code is None
    finally:
        ex.shutdown()
        node.destroy_node()
        drv.node.destroy_node()


def test_realtime_zero_levels_without_state_then_steps(ctx, run) -> None:
    """Realtime: zero levels with valid_state false until state and command are there; a NaN command is dropped."""
    sc, rec = run
    i = 2
    node = make_node(ctx, sc, i, mode=proto.REALTIME)
    drv = Driver(ctx, sc, rec, i, mode=proto.REALTIME)
    ex = make_executor("events", ctx)
    ex.add_node(node)
    ex.add_node(drv.node)
    try:
        spin_until(ex, [node], lambda: len(drv.diags) >= 3)
        for m, d in zip(drv.inputs, drv.diags):
            assert (m.n_u, m.n_r, m.k, d.valid_state, d.tau_u) == (0, 0, 0, False, 0.0)
        spin_until(ex, [node], lambda: drv.pub_state.get_subscription_count() >= 1
                   and drv.pub_cmd.get_subscription_count() >= 1)
        drv.pub_state.publish(drv.state_msg(0))
        spin_until_exit(ex, [node], timeout_sec=0.1, raise_failure=True)
        assert not any(d.valid_state for d in drv.diags)  # still no command
        drv.pub_cmd.publish(drv.cmd_msg(0))
        spin_until(ex, [node], lambda: any(d.valid_state for d in drv.diags))
        first = next(n for n, d in enumerate(drv.diags) if d.valid_state)
        c = QuantizedController(fleet.controller_params(sc, i - 1)).step(**drv.control_inputs(0))
        assert_output_equals(drv.inputs[first], drv.diags[first], c, sc, node.dt_ns)
        bad = drv.cmd_msg(1)
        bad.u_dc_dot = math.inf
        drv.pub_cmd.publish(bad)
        drv.pub_state.publish(VesselState(vessel_id=99, k=1))
        spin_until(ex, [node], lambda: node.dropped == 2)
        n0 = len(drv.diags)
        spin_until(ex, [node], lambda: len(drv.diags) >= n0 + 3)
        assert drv.diags[-1].dropped == 2 and drv.diags[-1].valid_state and drv.diags[-1].k == 0
        assert all(math.isfinite(d.tau_u) and math.isfinite(d.tau_r) for d in drv.diags)
        assert node.exit_code is None
    finally:
        ex.shutdown()
        node.destroy_node()
        drv.node.destroy_node()


def test_lockstep_bad_command_is_fatal(ctx, run) -> None:
    """Lockstep: a NaN guidance command -> RunEvent FATAL naming sender, topic and step; FatalError (exit 3)."""
    sc, rec = run
    i = 4
    node = make_node(ctx, sc, i)
    drv = Driver(ctx, sc, rec, i)
    ex = make_executor("events", ctx)
    ex.add_node(node)
    ex.add_node(drv.node)
    try:
        spin_until(ex, [node], lambda: drv.events_sub.get_publisher_count() >= 1)
        drv.pub_state.publish(drv.state_msg(0))
        bad = drv.cmd_msg(0)
        bad.r_dc = math.nan
        drv.pub_cmd.publish(bad)
        with pytest.raises(FatalError, match="r_dc"):
            spin_until_exit(ex, [node], timeout_sec=SPIN_TIMEOUT, raise_failure=True)
        assert node.exit_code == 3
        spin_until(ex, [drv.node], lambda: bool(drv.events))
        ev = drv.events[0]
        assert ev.level == RunEvent.FATAL and ev.node == "/usv4/controller_node" and ev.k == 0 and ev.vessel_id == 4
        assert "sender 4" in ev.text and "/usv4/guidance_cmd" in ev.text and "step 0" in ev.text
        assert not drv.inputs
    finally:
        ex.shutdown()
        node.destroy_node()
        drv.node.destroy_node()


# ---- the executable --------------------------------------------------------------------------
def test_executable_refuses_bad_parameters(tmp_path: Path, ros_env: dict[str, str]) -> None:
    """controller_node exits 2 naming the parameter (vessel_id beyond num_vessels, bad mode)."""
    write_params(load_scenario("default"), tmp_path)
    exe = str(executable("usv_control", "controller_node"))
    base = [exe, "--ros-args", "-r", "__ns:=/usv2", "--params-file", str(tmp_path / "usv2_controller.yaml")]
    p = subprocess.run(base + ["-p", "num_vessels:=1"], env=ros_env, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "'vessel_id'" in p.stderr and "num_vessels = 1" in p.stderr, p.stderr
    lib_exe = package_prefix("usv_control") / "lib" / "usv_control" / "controller_node"  # where `ros2 run` looks
    p = subprocess.run([str(lib_exe), *base[1:], "-p", "step_timeout:=0.0"], env=ros_env, capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2 and "'step_timeout'" in p.stderr, p.stderr
