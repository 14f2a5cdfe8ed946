"""guidance_node: lockstep protocol, bitwise parity with GuidanceLaw.step, adjacency, bad data, exits.

In-process tests build the node and a driver node on a fresh Context per test (domain from the
``ros_domain`` fixture, discovery on localhost); every spin has a timeout. The inputs are the
states of a short ``usv_sim.batch.simulate`` run of the default scenario.
"""

from __future__ import annotations

import json
import math
import struct
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any, Callable

import pytest
import yaml

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("usv_formation_msgs.msg")

from rclpy.context import Context  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from usv_formation_msgs.msg import Contacts, GuidanceCommand, NeighborBroadcast, RunEvent, VesselState  # noqa: E402

from usv_runtime import ros_common as rc  # noqa: E402
from usv_core import protocol as proto  # noqa: E402
from usv_guidance.guidance import Broadcast, GuidanceLaw, GuidanceOutput, GuidanceParams, broadcast  # noqa: E402
from usv_guidance.guidance_node import GuidanceNode  # noqa: E402
from usv_runtime.lockstep import FiniteCheck, LockstepInbox, nonfinite_fields, stamp_ns  # noqa: E402
from usv_runtime.node_runtime import FatalError, make_executor, spin_until_exit, to_parameters  # noqa: E402

usv_sim = pytest.importorskip("usv_sim")
from usv_sim import fleet  # noqa: E402
from usv_sim.batch import simulate  # noqa: E402
from usv_tools.params import guidance_node_parameters, write_params  # noqa: E402
from usv_core.scenario import load_scenario  # noqa: E402
from usv_runtime.install import executable, package_prefix  # noqa: E402

STEPS = 6
SPIN_TIMEOUT = 60.0  # generous: a loaded CI machine (only a failing test waits this long)


# ---- pure helpers ------------------------------------------------------------------------------
def test_inbox_steps_in_order_and_rejects_past_future_duplicate() -> None:
    """LockstepInbox: a step fires when complete; past, far-future and second copies are refused."""
    box = LockstepInbox(("state", "contacts", 1, 4))
    assert box.reject_reason("state", 0) is None
    assert not box.put("state", 0, "s0", now=10.0)
    assert box.pending() and box.waited(12.5) == 2.5
    assert box.missing() == [1, 4, "contacts"]
    assert "second message" in box.reject_reason("state", 0)
    assert box.reject_reason(4, 1) is None  # one step of slack
    assert "too far ahead" in box.reject_reason(4, 2)
    assert "unexpected" in box.reject_reason(3, 0)
    box.put(4, 1, "b4_1", now=11.0)
    assert not box.put(1, 0, "b1", now=11.0)
    assert not box.put(4, 0, "b4", now=11.0)
    assert box.put("contacts", 0, "c0", now=11.0) and box.ready()
    k, got = box.pop(now=13.0)
    assert k == 0 and got == {"state": "s0", "contacts": "c0", 1: "b1", 4: "b4"}
    assert box.next == 1 and box.waiting_since == 13.0  # b4_1 is pending
    assert "from the past" in box.reject_reason("state", 0)
    with pytest.raises(RuntimeError, match="not complete"):
        box.pop()


def test_inbox_stride_and_sparse_keys() -> None:
    """sim.dt_guid = m dt_ctrl: a guidance inbox steps every m steps (stride), a controller's needs the command
    at k % m == 0 only (every); inputs of other steps are refused, naming the rule."""
    g = LockstepInbox(("state", "contacts"), stride=5)
    assert "not a step of this node" in g.reject_reason("state", 3)
    assert g.reject_reason("state", 5) is None and "too far ahead" in g.reject_reason("state", 10)
    g.put("state", 0, "s0")
    assert g.put("contacts", 0, "c0")
    assert g.pop()[0] == 0 and g.next == 5
    c = LockstepInbox(("state", "cmd"), every={"cmd": 5})
    assert c.put("state", 0, "s0") is False and c.missing() == ["cmd"]
    assert c.put("cmd", 0, "g0") and c.pop() == (0, {"state": "s0", "cmd": "g0"})
    assert "k % 5 == 0 only" in c.reject_reason("cmd", 1)
    assert c.missing() == ["state"]
    assert c.put("state", 1, "s1") and c.pop() == (1, {"state": "s1"})
    with pytest.raises(ValueError, match="every"):
        LockstepInbox(("cmd",), every={"cmd": 5})


def test_nonfinite_fields_and_stamp() -> None:
    """Bad-data detection (FiniteCheck: one sum, then the names) on scalars and arrays; t_k in integer ns from k."""
    m = Contacts(x=[1.0, 2.0], y=[0.0, math.inf], obstacle_x=[], obstacle_y=[])
    assert nonfinite_fields(m, ("x", "y", "obstacle_x")) == ["y"]
    s = VesselState(x=math.nan)
    assert nonfinite_fields(s, ("x", "y")) == ["x"]
    assert stamp_ns(3, 10_000_000) == 30_000_000
    state_check = FiniteCheck(("x", "y", "psi"))
    assert state_check(VesselState(x=1.0, y=2.0)) == []
    assert state_check(VesselState(y=-math.inf, psi=math.nan)) == ["y", "psi"]
    assert state_check(VesselState(x=1e308, y=1e308)) == []  # only the fast-path sum overflowed
    cmd_check = FiniteCheck(("u_d",), ("e", "q"))
    assert cmd_check(GuidanceCommand(u_d=1.0, e=[1.0, 2.0])) == []
    assert cmd_check(GuidanceCommand(q=[0.0, math.nan])) == ["q"]
    assert FiniteCheck((), ("x", "obstacle_y"))(m) == [] and FiniteCheck((), ("y",))(m) == ["y"]


def test_to_parameters_types() -> None:
    """Flat params -> rclpy Parameters with the declared types (empty arrays keep theirs)."""
    flat = guidance_node_parameters(load_scenario("default"), 0)  # vessel 1: no neighbours
    ps = {p.name: p for p in to_parameters(flat, [GuidanceParams])}
    assert ps["neighbors.vessel_id"].type_ == Parameter.Type.INTEGER_ARRAY and ps["neighbors.vessel_id"].value == []
    assert ps["neighbors.ell"].type_ == Parameter.Type.DOUBLE_ARRAY
    assert ps["vessel_id"].type_ == Parameter.Type.INTEGER and ps["dt_ctrl"].type_ == Parameter.Type.DOUBLE
    assert ps["num_vessels"].value == 5 and ps["sway_comp"].type_ == Parameter.Type.STRING


# ---- fixtures and helpers of the ROS tests -----------------------------------------------------
@pytest.fixture(scope="module")
def run() -> tuple[Any, Any]:
    """Default scenario and a short batch run (states and ground velocities of every vessel)."""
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


def assert_command_equals(m: GuidanceCommand, g: GuidanceOutput, dt_ns: int) -> None:
    """Every field of the published command is bitwise the law's output; stamp t_k from k."""
    assert (m.vessel_id, m.k) == (g.vessel_id, g.k)
    for name in ("u_d", "r_d", "u_d_raw", "r_d_raw", "u_dc", "r_dc", "u_dc_dot", "r_dc_dot"):
        assert bits(getattr(m, name)) == bits(getattr(g, name)), name
    for name, (a, b) in {"e": ("ex", "ey"), "z": ("zx", "zy"), "q": ("qx", "qy"), "z_if": ("zifx", "zify")}.items():
        arr = getattr(m, name)
        assert bits(float(arr[0])) == bits(getattr(g, a)) and bits(float(arr[1])) == bits(getattr(g, b)), name
    assert bits(m.pi) == bits(g.Pi)
    assert (m.u_sat, m.r_sat, m.vessel_active, m.obstacle_active) == (g.u_sat, g.r_sat, g.vessel_active,
                                                                     g.obstacle_active)
    assert m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec == g.k * dt_ns
    assert m.header.frame_id == "map" and m.dropped == 0


def make_node(ctx: Context, sc: Any, i: int, **params: Any) -> GuidanceNode:
    """Guidance node of vessel i (1-based) as `usvf run` builds it: the params file `usvf params`
    writes (``--params-file``), the namespace, then ``-p name:=value`` for each override."""
    d = Path(tempfile.mkdtemp(prefix="usvf-params-"))
    write_params(sc, d)
    extra = [a for k, v in params.items() for a in ("-p", f"{k}:={v if isinstance(v, str) else json.dumps(v)}")]
    return GuidanceNode(context=ctx, start_parameter_services=False, use_global_arguments=False,
                        cli_args=["--ros-args", "-r", f"__ns:={proto.ns(i)}", "--params-file",
                                  str(d / f"usv{i}_guidance.yaml"), *extra])


class Driver:
    """Stands in for the plant and the other vessels: publishes inputs, collects outputs."""

    def __init__(self, ctx: Context, sc: Any, rec: Any, mode: str = proto.LOCKSTEP) -> None:
        self.sc, self.rec = sc, rec
        self.node = Node("driver", context=ctx, start_parameter_services=False)
        q = rc.data_qos(mode)
        N = sc.N
        self.pub_state = {i: self.node.create_publisher(VesselState, proto.state_topic(i), q) for i in range(1, N + 1)}
        self.pub_contacts = {i: self.node.create_publisher(Contacts, proto.contacts_topic(i), q) for i in range(1, N + 1)}
        self.pub_bc: dict[int, Any] = {}
        self.cmds: dict[int, list[GuidanceCommand]] = {i: [] for i in range(1, N + 1)}
        self.bcs: dict[int, list[NeighborBroadcast]] = {i: [] for i in range(1, N + 1)}
        self.events: list[RunEvent] = []
        for i in range(1, N + 1):
            self.node.create_subscription(GuidanceCommand, proto.command_topic(i), self.cmds[i].append, q)
        self.node.create_subscription(RunEvent, proto.EVENTS, self.events.append, rc.event_qos())
        self.pub_event = self.node.create_publisher(RunEvent, proto.EVENTS, rc.event_qos())
        self.q = q

    def listen_broadcast(self, i: int) -> None:
        self.node.create_subscription(NeighborBroadcast, proto.broadcast_topic(i), self.bcs[i].append, self.q)

    def bc_publisher(self, j: int) -> Any:
        if j not in self.pub_bc:
            self.pub_bc[j] = self.node.create_publisher(NeighborBroadcast, proto.broadcast_topic(j), self.q)
        return self.pub_bc[j]

    def state_msg(self, i: int, k: int) -> VesselState:
        x, y, psi, u, v, r = (float(a) for a in self.rec.X[k, i - 1])
        xd, yd = (float(a) for a in self.rec.pdot[k, i - 1])
        return VesselState(vessel_id=i, k=k, x=x, y=y, psi=psi, u=u, v=v, r=r, x_dot=xd, y_dot=yd)

    def contacts_msg(self, i: int, k: int) -> Contacts:
        ids = [j for j in range(1, self.sc.N + 1) if j != i]
        return Contacts(vessel_id=i, k=k, ids=ids, x=[float(self.rec.X[k, j - 1, 0]) for j in ids],
                        y=[float(self.rec.X[k, j - 1, 1]) for j in ids],
                        obstacle_x=[float(o[0]) for o in self.sc.obstacles],
                        obstacle_y=[float(o[1]) for o in self.sc.obstacles])

    def broadcast_msg(self, j: int, k: int) -> NeighborBroadcast:
        s = self.state_msg(j, k)
        b = broadcast(vessel_id=j, k=k, x=s.x, y=s.y, psi=s.psi, r=s.r, xdot=s.x_dot, ydot=s.y_dot,
                      ell=fleet.hand_distance(self.sc, j - 1), neighbor_hand=self.sc.guidance.neighbor_hand)
        return NeighborBroadcast(vessel_id=j, k=k, hand_point=self.sc.guidance.neighbor_hand, x=b.hx, y=b.hy,
                                 x_dot=b.hdx, y_dot=b.hdy)

    def law_inputs(self, i: int, k: int) -> dict[str, Any]:
        """What usv_sim.batch.step_fleet gives GuidanceLaw.step of vessel i at step k."""
        s = self.state_msg(i, k)
        c = self.contacts_msg(i, k)
        nbrs = [n.vessel_id for n in fleet.guidance_params(self.sc, i - 1).neighbors]
        nb = {}
        for j in nbrs:
            m = self.broadcast_msg(j, k)
            nb[j] = Broadcast(vessel_id=j, k=k, hx=m.x, hy=m.y, hdx=m.x_dot, hdy=m.y_dot)
        return dict(k=k, x=s.x, y=s.y, psi=s.psi, v=s.v, neighbors=nb, others=list(zip(c.x, c.y)),
                    obstacles=list(zip(c.obstacle_x, c.obstacle_y)))


def spin_until(ex: Any, nodes: list[Node], pred: Callable[[], bool], timeout: float = SPIN_TIMEOUT) -> None:
    """Spin (with timeouts) until pred() holds; fail after ``timeout`` s."""
    spin_until_exit(ex, nodes, until=pred, timeout_sec=timeout, raise_failure=True)
    assert pred(), "timed out"


def broadcast_subscriptions(node: Node) -> set[str]:
    """Broadcast topics the node subscribes to (from the graph)."""
    names = node.get_subscriber_names_and_types_by_node(node.get_name(), node.get_namespace())
    return {t for t, _ in names if t.endswith("/broadcast")}


# ---- in-process ROS tests ------------------------------------------------------------------------
def test_lockstep_vessel2_bitwise_adjacency_and_early_broadcast(ctx, run) -> None:
    """USV2 of default: subscribes /usv1 and /usv4 broadcasts only; broadcast k before neighbours; commands bitwise; DONE ends it."""  # noqa: E501
    sc, rec = run
    node = make_node(ctx, sc, 2)
    drv = Driver(ctx, sc, rec)
    drv.listen_broadcast(2)
    ex = make_executor("events", ctx)
    ex.add_node(node)
    ex.add_node(drv.node)
    try:
        assert broadcast_subscriptions(node) == {"/usv1/broadcast", "/usv4/broadcast"}
        assert node.count_subscribers("/usv3/broadcast") == 0 and node.count_subscribers("/usv5/broadcast") == 0
        assert node.count_subscribers("/usv1/broadcast") == 1 and node.count_subscribers("/usv4/broadcast") == 1
        ref = GuidanceLaw(fleet.guidance_params(sc, 1))
        for k in range(STEPS):
            drv.pub_state[2].publish(drv.state_msg(2, k))
            # own broadcast k comes out before any neighbour's broadcast k is there
            spin_until(ex, [node], lambda: len(drv.bcs[2]) > k)
            b = drv.bcs[2][k]
            exp = drv.broadcast_msg(2, k)
            assert b.k == k and b.vessel_id == 2 and b.hand_point is True
            assert [bits(getattr(b, f)) for f in ("x", "y", "x_dot", "y_dot")] == \
                   [bits(getattr(exp, f)) for f in ("x", "y", "x_dot", "y_dot")]
            assert len(drv.cmds[2]) == k
            drv.pub_contacts[2].publish(drv.contacts_msg(2, k))
            drv.bc_publisher(1).publish(drv.broadcast_msg(1, k))
            spin_until_exit(ex, [node], timeout_sec=0.05, raise_failure=True)
            assert len(drv.cmds[2]) == k  # broadcast of 4 still missing
            drv.bc_publisher(4).publish(drv.broadcast_msg(4, k))
            spin_until(ex, [node], lambda: len(drv.cmds[2]) > k)
            assert_command_equals(drv.cmds[2][k], ref.step(**drv.law_inputs(2, k)), node.dt_ns)
        assert node.steps == STEPS and node.exit_code is None
        drv.pub_event.publish(RunEvent(level=RunEvent.DONE, node="/plant_node", k=STEPS))
        end = spin_until_exit(ex, [node], timeout_sec=SPIN_TIMEOUT, raise_failure=True)
        assert end is not None and end.code == 0
    finally:
        ex.shutdown()
        node.destroy_node()
        drv.node.destroy_node()


def test_lockstep_mutual_neighbours_2_4_do_not_deadlock(ctx, run) -> None:
    """Guidance nodes 2 and 4 listen to each other: both step every k, bitwise equal to the laws."""
    sc, rec = run
    n2, n4 = make_node(ctx, sc, 2), make_node(ctx, sc, 4)
    drv = Driver(ctx, sc, rec)
    ex = make_executor("events", ctx)
    for n in (n2, n4, drv.node):
        ex.add_node(n)
    try:
        assert broadcast_subscriptions(n4) == {"/usv2/broadcast"}
        refs = {2: GuidanceLaw(fleet.guidance_params(sc, 1)), 4: GuidanceLaw(fleet.guidance_params(sc, 3))}
        for k in range(STEPS):
            for i in (4, 2):  # states in any order; 1's broadcast last
                drv.pub_state[i].publish(drv.state_msg(i, k))
                drv.pub_contacts[i].publish(drv.contacts_msg(i, k))
            drv.bc_publisher(1).publish(drv.broadcast_msg(1, k))
            spin_until(ex, [n2, n4], lambda: len(drv.cmds[2]) > k and len(drv.cmds[4]) > k)
            for i in (2, 4):
                assert_command_equals(drv.cmds[i][k], refs[i].step(**drv.law_inputs(i, k)), n2.dt_ns)
    finally:
        ex.shutdown()
        for n in (n2, n4, drv.node):
            n.destroy_node()


def test_lockstep_bad_data_and_timeout_are_fatal(ctx, run) -> None:
    """Lockstep: a NaN state, a broadcast from sender 99, a step timeout: RunEvent FATAL naming sender/topic/step, FatalError."""
    sc, rec = run
    # one vessel per case, so that no case sees another's (transient-local) messages
    cases = [
        (2, lambda d: d.pub_state[2].publish(VesselState(**{**_fields(d.state_msg(2, 0)), "psi": math.nan})),
         ["sender 2", "/usv2/state", "step 0", "psi"]),
        (3, lambda d: d.bc_publisher(5).publish(NeighborBroadcast(vessel_id=99, k=0, hand_point=True)),
         ["sender 99", "/usv5/broadcast", "step 0", "outside the fleet"]),
        (4, lambda d: d.pub_state[4].publish(d.state_msg(4, 0)),
         ["step_timeout", "step 0", "/usv2/broadcast", "/usv4/contacts"]),
    ]
    ex = make_executor("events", ctx)
    drv = Driver(ctx, sc, rec)
    ex.add_node(drv.node)
    try:
        for i, send, words in cases:
            drv.events.clear()
            node = make_node(ctx, sc, i, step_timeout=0.3)
            ex.add_node(node)
            try:
                spin_until(ex, [node], lambda: drv.node.count_publishers(proto.EVENTS) >= 2
                           and node.count_subscribers(proto.EVENTS) >= 2)
                send(drv)
                with pytest.raises(FatalError) as err:
                    spin_until_exit(ex, [node], timeout_sec=SPIN_TIMEOUT, raise_failure=True)
                assert node.exit_code == 3
                spin_until(ex, [drv.node], lambda: any(e.level == RunEvent.FATAL for e in drv.events))
                ev = next(e for e in drv.events if e.level == RunEvent.FATAL)
                assert ev.node == f"/usv{i}/guidance_node" and ev.k == 0
                for w in words:
                    assert w in ev.text and w in str(err.value), (i, w, ev.text)
                assert not drv.cmds[i]
            finally:
                ex.remove_node(node)
                node.destroy_node()
    finally:
        ex.shutdown()
        drv.node.destroy_node()


def _fields(m: VesselState) -> dict[str, Any]:
    return {f: getattr(m, f) for f in ("vessel_id", "k", "x", "y", "psi", "u", "v", "r", "x_dot", "y_dot")}


def test_realtime_waits_for_every_input_then_drops_bad_data(ctx, run) -> None:
    """Realtime: no command until every input was heard; NaN state / sender 99 dropped and counted, never propagated."""
    sc, rec = run
    node = make_node(ctx, sc, 2, mode=proto.REALTIME)
    drv = Driver(ctx, sc, rec, mode=proto.REALTIME)
    ex = make_executor("events", ctx)
    ex.add_node(node)
    ex.add_node(drv.node)
    try:
        pubs = [drv.pub_state[2], drv.pub_contacts[2], drv.bc_publisher(1), drv.bc_publisher(4)]
        spin_until(ex, [node], lambda: all(p.get_subscription_count() >= 1 for p in pubs)
                   and drv.node.count_publishers(proto.command_topic(2)) >= 1)
        drv.pub_state[2].publish(drv.state_msg(2, 0))
        drv.pub_contacts[2].publish(drv.contacts_msg(2, 0))
        drv.bc_publisher(1).publish(drv.broadcast_msg(1, 0))
        spin_until_exit(ex, [node], timeout_sec=0.3, raise_failure=True)
        assert not drv.cmds[2]  # 4 never heard from
        drv.bc_publisher(4).publish(drv.broadcast_msg(4, 0))
        spin_until(ex, [node], lambda: len(drv.cmds[2]) >= 3)
        ref = GuidanceLaw(fleet.guidance_params(sc, 1))
        assert_command_equals(drv.cmds[2][0], ref.step(**drv.law_inputs(2, 0)), node.dt_ns)
        bad_state = VesselState(**{**_fields(drv.state_msg(2, 1)), "x": math.nan})
        drv.pub_state[2].publish(bad_state)
        drv.pub_state[2].publish(bad_state)  # logged once, counted twice
        drv.bc_publisher(1).publish(NeighborBroadcast(vessel_id=99, k=1, hand_point=True, x=1.0))
        spin_until(ex, [node], lambda: node.dropped == 3)
        n0 = len(drv.cmds[2])
        spin_until(ex, [node], lambda: len(drv.cmds[2]) >= n0 + 3)
        assert drv.cmds[2][-1].dropped == 3 and node.exit_code is None
        for m in drv.cmds[2]:
            assert m.k == 0 and all(math.isfinite(v) for v in (m.u_d, m.r_d, m.u_dc, m.r_dc, m.u_dc_dot, m.r_dc_dot,
                                                               *m.e, *m.q, m.pi))
    finally:
        ex.shutdown()
        node.destroy_node()
        drv.node.destroy_node()


# ---- the executable --------------------------------------------------------------------------
def test_executable_refuses_bad_parameters(tmp_path: Path, ros_env: dict[str, str]) -> None:
    """guidance_node exits 2 naming the parameter: vessel_id 0, a params file without dt_ctrl."""
    sc = load_scenario("default")
    write_params(sc, tmp_path)
    exe = str(executable("usv_guidance", "guidance_node"))
    base = [exe, "--ros-args", "-r", "__ns:=/usv2", "--params-file", str(tmp_path / "usv2_guidance.yaml")]
    p = subprocess.run(base + ["-p", "vessel_id:=0"], env=ros_env, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    assert "vessel_id" in p.stderr and "1..5" in p.stderr
    doc = yaml.safe_load((tmp_path / "usv2_guidance.yaml").read_text())
    del doc["/usv2/guidance_node"]["ros__parameters"]["dt_ctrl"]
    (tmp_path / "usv2_guidance.yaml").write_text(yaml.safe_dump(doc))
    p = subprocess.run(base, env=ros_env, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    assert "'dt_ctrl'" in p.stderr and "required" in p.stderr
    lib_exe = package_prefix("usv_guidance") / "lib" / "usv_guidance" / "guidance_node"  # where `ros2 run` looks
    p = subprocess.run([str(lib_exe), "--ros-args", "-p", "mode:=fast"], env=ros_env, capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2 and "num_vessels" in p.stderr, p.stderr


def test_executable_bad_broadcast_is_fatal_exit_3(tmp_path: Path, ros_env: dict[str, str]) -> None:
    """guidance_node process: a broadcast with sender 99 on /usv1/broadcast -> FATAL RunEvent, exit code 3."""
    sc = load_scenario("default")
    write_params(sc, tmp_path)
    proc = subprocess.Popen([str(executable("usv_guidance", "guidance_node")), "--ros-args", "-r", "__ns:=/usv2", "--params-file",
                             str(tmp_path / "usv2_guidance.yaml")], env=ros_env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    c = Context()
    rclpy.init(context=c, domain_id=int(ros_env["ROS_DOMAIN_ID"]))
    try:
        drv = Node("driver", context=c, start_parameter_services=False)
        events: list[RunEvent] = []
        sub = drv.create_subscription(RunEvent, proto.EVENTS, events.append, rc.event_qos())
        pub = drv.create_publisher(NeighborBroadcast, proto.broadcast_topic(1), rc.data_qos(proto.LOCKSTEP))
        ex = make_executor("events", c)
        ex.add_node(drv)
        # the node's events publisher must be matched: a volatile FATAL sent before that is lost
        spin_until(ex, [drv], lambda: sub.get_publisher_count() >= 1 and pub.get_subscription_count() >= 1
                   or proc.poll() is not None, timeout=120.0)
        assert proc.poll() is None, proc.communicate()
        # matched on our side does not mean the node has matched us yet (its reader drops data of a writer
        # it has not discovered): publish again every second until the FATAL arrives or the node exits
        bad = NeighborBroadcast(vessel_id=99, k=0, hand_point=True)
        t_end = time.monotonic() + 120.0  # generous: a loaded CI machine
        while not events and time.monotonic() < t_end:
            pub.publish(bad)
            spin_until_exit(ex, [drv], until=lambda: bool(events), timeout_sec=1.0, raise_failure=False)
        assert events, "no FATAL event within 120 s"
        out, err = proc.communicate(timeout=120.0)
        assert proc.returncode == 3, err
        assert events[0].level == RunEvent.FATAL and events[0].node == "/usv2/guidance_node"
        assert "sender 99" in events[0].text and "/usv1/broadcast" in events[0].text and "step 0" in events[0].text
        assert "sender 99" in err
        ex.shutdown()
        drv.destroy_node()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        rclpy.try_shutdown(context=c)
