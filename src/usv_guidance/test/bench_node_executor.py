"""Executor cost of a real guidance node (not collected by pytest): CPU per lockstep step and per input callback.

Run: ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=<yours> .venv/bin/python
src/usv_guidance/test/bench_node_executor.py [STEPS]``. For each executor (EventsExecutor,
SingleThreadedExecutor) a child process hosts ``/usv2/guidance_node`` of the default scenario;
this process plays the plant and the neighbours in lockstep (state, contacts, broadcasts of 1
and 4 for step k; wait for guidance_cmd k). The child reports its own CPU time over the steps:
4 input callbacks, one GuidanceLaw.step and 2 publishes per step.
"""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import time
from pathlib import Path

log = logging.getLogger("bench_node_executor")


def child(executor_kind: str, steps: int) -> None:
    """Host the guidance node on the given executor; print its CPU per step as JSON when DONE."""
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.experimental import EventsExecutor
    from usv_guidance.guidance import GuidanceParams
    from usv_guidance.guidance_node import GuidanceNode
    from usv_runtime.node_runtime import to_parameters
    from usv_tools.params import guidance_node_parameters
    from usv_core.scenario import load_scenario

    ctx = Context()
    rclpy.init(context=ctx)
    node = GuidanceNode(context=ctx, namespace="/usv2", parameter_overrides=to_parameters(
        guidance_node_parameters(load_scenario("default"), 1), [GuidanceParams]))
    ex = EventsExecutor(context=ctx) if executor_kind == "events" else SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    c0 = None
    while node.exit_code is None:
        ex.spin_once(timeout_sec=0.1)
        if c0 is None and node.steps >= 1:
            c0, n0 = time.process_time(), node.steps
    cpu = time.process_time() - c0
    n = node.steps - n0
    print(json.dumps({"executor": executor_kind, "steps": n, "cpu_per_step_us": cpu / n * 1e6,
                      "cpu_per_callback_us": cpu / n / 4 * 1e6}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown(context=ctx)


def drive(executor_kind: str, steps: int) -> dict:
    """Play plant and neighbours for ``steps`` lockstep steps against a child process; its report."""
    import rclpy
    from rclpy.context import Context
    from rclpy.experimental import EventsExecutor
    from rclpy.node import Node
    from usv_formation_msgs.msg import Contacts, GuidanceCommand, NeighborBroadcast, RunEvent, VesselState
    from usv_runtime import ros_common as rc
    from usv_core import protocol as proto

    proc = subprocess.Popen([sys.executable, __file__, "child", executor_kind, str(steps)], stdout=subprocess.PIPE,
                            text=True)
    ctx = Context()
    rclpy.init(context=ctx)
    try:
        n = Node("bench_driver", context=ctx)
        q = rc.data_qos(proto.LOCKSTEP)
        ps = n.create_publisher(VesselState, proto.state_topic(2), q)
        pc = n.create_publisher(Contacts, proto.contacts_topic(2), q)
        pb = {j: n.create_publisher(NeighborBroadcast, proto.broadcast_topic(j), q) for j in (1, 4)}
        pe = n.create_publisher(RunEvent, proto.EVENTS, rc.event_qos())
        got: list[int] = []
        n.create_subscription(GuidanceCommand, proto.command_topic(2), lambda m: got.append(m.k), q)
        ex = EventsExecutor(context=ctx)
        ex.add_node(n)
        t_end = time.monotonic() + 60
        while (pe.get_subscription_count() < 1 or n.count_publishers(proto.command_topic(2)) < 1) \
                and time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.05)
        contacts = Contacts(vessel_id=2, ids=[1, 3, 4, 5], x=[0.0, 20.0, -20.0, 40.0], y=[0.0, 20.0, 0.0, -20.0],
                            obstacle_x=[40.75, 69.25, 79.48], obstacle_y=[41.52, 64.96, 108.72])
        for k in range(steps):
            ps.publish(VesselState(vessel_id=2, k=k, x=-8.0 + 0.01 * k, y=-5.0, psi=0.8, u=1.0, x_dot=0.7, y_dot=0.7))
            contacts.k = k
            pc.publish(contacts)
            for j, pub in pb.items():
                pub.publish(NeighborBroadcast(vessel_id=j, k=k, hand_point=True, x=float(j), y=1.0, x_dot=0.7,
                                              y_dot=0.7))
            t_end = time.monotonic() + 10
            while len(got) <= k and time.monotonic() < t_end:
                ex.spin_once(timeout_sec=0.05)
            if len(got) <= k:
                raise RuntimeError(f"no guidance_cmd {k}")
        pe.publish(RunEvent(level=RunEvent.DONE, node="/bench_driver", k=steps))
        pe.wait_for_all_acked()
        out, _ = proc.communicate(timeout=30)
        return json.loads(out.strip().splitlines()[-1])
    finally:
        if proc.poll() is None:
            proc.kill()
        rclpy.try_shutdown(context=ctx)


def main() -> None:
    """Both executors, twice, alternating."""
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    steps = int(sys.argv[1]) if len(sys.argv) > 1 else 1000
    for _ in range(2):
        for kind in ("events", "single"):
            r = drive(kind, steps)
            log.info("%-6s  %5d steps  %7.1f us CPU per step  %6.1f us per input callback", r["executor"],
                     r["steps"], r["cpu_per_step_us"], r["cpu_per_callback_us"])


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    if len(sys.argv) > 1 and sys.argv[1] == "child":
        child(sys.argv[2], int(sys.argv[3]))
    else:
        main()
