"""Relative topic names (issue 10 item 3): two fleets in two namespaces on one domain, and remapping.

Every node's own topics are relative (``state``, ``broadcast``, ``guidance_cmd``, ...), resolved in
its namespace; the plant's in the fleet namespace (its own); a guidance node finds its neighbours'
broadcasts in ``<fleet namespace>/usv<j>`` or in the namespaces of its parameter
``neighbor_namespaces``. Two lockstep fleets, one in ``/`` and one in ``/fleet_b``, run side by side
on the same domain and executor without seeing each other, and each equals the other bit for bit.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("usv_formation_msgs.msg")

sys.path.insert(0, str(Path(__file__).resolve().parent))

from rclpy.context import Context  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.signals import SignalHandlerOptions  # noqa: E402
from usv_control.controller_node import ControllerNode  # noqa: E402
from usv_control.smc import ControllerParams  # noqa: E402
from usv_core import protocol as proto  # noqa: E402
from usv_core.scenario import load_scenario  # noqa: E402
from usv_formation_msgs.msg import VesselState  # noqa: E402
from usv_guidance.guidance import GuidanceParams  # noqa: E402
from usv_guidance.guidance_node import GuidanceNode  # noqa: E402
from usv_runtime import ros_common as rc  # noqa: E402
from usv_runtime.node_runtime import make_executor, spin_until_exit, to_parameters  # noqa: E402
from usv_sim.plant_node import PlantNode  # noqa: E402
from usv_tools.params import controller_node_parameters, guidance_node_parameters, write_params  # noqa: E402

SHORT = ["sim.T=0.3", "metrics.ss_window=0.3"]


def _fleet(sc, scenario_file: Path, fleet_ns: str, ctx: Context, extra: dict | None = None) -> list[Node]:
    """Plant in ``fleet_ns`` and every vessel's nodes in ``fleet_ns/usv<i>`` (parameter overrides)."""
    settings = {"mode": proto.LOCKSTEP, "step_timeout": 60.0}
    nodes: list[Node] = [PlantNode(context=ctx, namespace=fleet_ns, use_global_arguments=False,
                                   parameter_overrides=to_parameters({"scenario_file": str(scenario_file),
                                                                      "recorder": False, **settings}))]
    for i in range(1, sc.N + 1):
        for cls, flat, dc in ((GuidanceNode, guidance_node_parameters(sc, i - 1), GuidanceParams),
                              (ControllerNode, controller_node_parameters(sc, i - 1), ControllerParams)):
            flat = {k: v for k, v in flat.items() if not (isinstance(v, (list, tuple)) and len(v) == 0)}
            more = (extra or {}).get((cls, i), {})
            nodes.append(cls(context=ctx, namespace=proto.ns(i, fleet_ns), use_global_arguments=False,
                             parameter_overrides=to_parameters({**flat, **settings, **more}, [dc])))
    return nodes


def test_two_fleets_in_two_namespaces(tmp_path: Path, ros_domain: int) -> None:
    """Fleet A in / and fleet B in /fleet_b, same domain: both reach DONE, topics and node names apart,
    and their states are identical (neither saw the other's messages)."""
    sc = load_scenario("default", SHORT)
    write_params(sc, tmp_path)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=ros_domain, signal_handler_options=SignalHandlerOptions.NO)
    nodes: list[Node] = []
    try:
        a = _fleet(sc, tmp_path / "scenario.yaml", "/", ctx)
        b = _fleet(sc, tmp_path / "scenario.yaml", "/fleet_b", ctx)
        nodes = a + b
        probe = Node("probe", context=ctx, start_parameter_services=False)
        nodes.append(probe)
        states: dict[str, dict[tuple[int, int], tuple]] = {"/": {}, "/fleet_b": {}}
        for ns in states:
            for i in range(1, sc.N + 1):
                probe.create_subscription(
                    VesselState, proto.join(proto.ns(i, ns), proto.STATE),
                    lambda m, ns=ns: states[ns].__setitem__((m.vessel_id, m.k), (m.x, m.y, m.psi, m.u, m.v, m.r)),
                    rc.data_qos(proto.LOCKSTEP))
        assert b[1].get_fully_qualified_name() == "/fleet_b/usv1/guidance_node"
        assert {p.topic_name for p in b[0].pub_state} == {f"/fleet_b/usv{i}/state" for i in range(1, sc.N + 1)}
        assert {p.topic_name for p in a[0].pub_state} == {f"/usv{i}/state" for i in range(1, sc.N + 1)}
        ex = make_executor("events", ctx)
        for n in nodes:
            ex.add_node(n)
        done: list[str] = []
        t_end = time.monotonic() + 300
        plants = [a[0], b[0]]
        while len(done) < 2:
            end = spin_until_exit(ex, [p for p in plants if p.fqn not in done], timeout_sec=5.0)
            if end is not None:
                assert end.code == 0, end.reason
                done.append(end.node.fqn)
            assert time.monotonic() < t_end, "fleets did not finish"
        spin_until_exit(ex, [probe], timeout_sec=1.0)
        K = sc.sim.K
        for ns in states:
            assert len(states[ns]) == sc.N * (K + 1), (ns, len(states[ns]))
        assert states["/"] == states["/fleet_b"]
        ex.shutdown()
    finally:
        for n in nodes:
            try:
                n.destroy_node()
            except Exception:  # noqa: BLE001
                pass
        rclpy.try_shutdown(context=ctx)


def test_neighbor_namespaces_from_parameters(tmp_path: Path, ros_domain: int) -> None:
    """A guidance node subscribes its neighbours' broadcasts in the namespaces it is given; its own
    topics follow its namespace (a remap of its namespace moves all of them)."""
    sc = load_scenario("default", SHORT)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=ros_domain, signal_handler_options=SignalHandlerOptions.NO)
    try:
        flat = {k: v for k, v in guidance_node_parameters(sc, 1).items() if not (isinstance(v, list) and not v)}
        ids = flat["neighbors.vessel_id"]
        spaces = [f"/boats/b{j}" for j in ids]
        node = GuidanceNode(context=ctx, namespace="/boats/b2", use_global_arguments=False,
                            parameter_overrides=to_parameters({**flat, "neighbor_namespaces": spaces},
                                                              [GuidanceParams]))
        try:
            subs = {s.topic_name for s in node.subscriptions}
            pubs = {p.topic_name for p in node.publishers}
            assert {f"/boats/b{j}/broadcast" for j in ids} <= subs
            assert {"/boats/b2/state", "/boats/b2/contacts", "/boats/usvf/events"} <= subs
            assert {"/boats/b2/broadcast", "/boats/b2/guidance_cmd", "/boats/usvf/events"} <= pubs
            assert not any(t.startswith("/usv") for t in subs | pubs)
        finally:
            node.destroy_node()
        with pytest.raises(rc.ParameterError, match="neighbor_namespaces"):
            GuidanceNode(context=ctx, namespace="/boats/b2", use_global_arguments=False,
                         parameter_overrides=to_parameters({**flat, "neighbor_namespaces": ["/x"] * (len(ids) + 1)},
                                                           [GuidanceParams]))
    finally:
        rclpy.try_shutdown(context=ctx)
