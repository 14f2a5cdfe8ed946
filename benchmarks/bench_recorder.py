"""Benchmark of the recorder: raw CDR callbacks -> MCAP, in messages per second.

Run: ``ROS_DOMAIN_ID=<yours> .venv/bin/python benchmarks/bench_recorder.py [--steps 400] [--vessels 5]``.
A publisher node and the Recorder share one Context; the publisher sends ``steps`` control steps
of VesselState + QuantizedInput per vessel (serialized once, published as bytes), then the
executor spins until the recorder holds them all. Prints, per executor (single, events), the
rate through DDS and the executor, and the cost of the recorder callback alone. Figures, not
assertions.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import rclpy
from rclpy.node import Node
from rclpy.serialization import serialize_message
from usv_formation_msgs.msg import QuantizedInput, VesselState

from usv_runtime import ros_common as rc
from usv_core import protocol as proto
from usv_tools import topics as systopics
from usv_runtime.node_runtime import make_executor
from usv_tools.recorder import Recorder, message_class


def _messages(steps: int, n: int) -> list[tuple[str, bytes]]:
    out = []
    for k in range(steps):
        for i in range(1, n + 1):
            s = VesselState()
            s.header.stamp.sec, s.header.stamp.nanosec = divmod(k * 10_000_000, 1_000_000_000)
            s.header.frame_id, s.vessel_id, s.k = "map", i, k
            q = QuantizedInput()
            q.header.stamp, q.vessel_id, q.k = s.header.stamp, i, k
            out += [(proto.state_topic(i), serialize_message(s)), (proto.input_topic(i), serialize_message(q))]
    return out


def run(kind: str, steps: int, n: int, domain: int) -> tuple[float, float]:
    """(messages/s through DDS + executor, messages/s of the callback alone)."""
    topics = [(proto.state_topic(i), systopics.STATE_TYPE) for i in range(1, n + 1)]
    topics += [(proto.input_topic(i), systopics.INPUT_TYPE) for i in range(1, n + 1)]
    raw = _messages(steps, n)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    nodes = []
    ex = None
    try:
        with tempfile.TemporaryDirectory() as tmp:
            rec = Recorder(bag_dir=Path(tmp) / "bag", topics=topics, mode=proto.LOCKSTEP, n_vessels=n, context=ctx)
            src = Node("bench_publisher", context=ctx)
            nodes = [rec, src]
            pubs = {t: src.create_publisher(message_class(ty), t, rc.data_qos(proto.LOCKSTEP)) for t, ty in topics}
            ex = make_executor(kind, ctx)
            for nd in nodes:
                ex.add_node(nd)
            deadline = time.monotonic() + 20
            while any(p.get_subscription_count() == 0 for p in pubs.values()) and time.monotonic() < deadline:
                ex.spin_once(timeout_sec=0.05)
            t0 = time.perf_counter()
            for topic, data in raw:
                pubs[topic].publish(data)
            deadline = time.monotonic() + 120
            while sum(rec.counts().values()) < len(raw) and time.monotonic() < deadline:
                ex.spin_once(timeout_sec=0.05)
            dds = sum(rec.counts().values()) / (time.perf_counter() - t0)
            cb = rec._callback(proto.state_topic(1), systopics.STATE_TYPE)
            m = 50_000
            t1 = time.perf_counter()
            for _ in range(m):
                cb(raw[0][1])
            alone = m / (time.perf_counter() - t1)
            rec.close()
    finally:
        if ex is not None:
            ex.shutdown()
        for nd in nodes:
            nd.destroy_node()
        rclpy.try_shutdown(context=ctx)
    return dds, alone


def main() -> None:
    """Print the rates for both executors."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--vessels", type=int, default=5)
    args = ap.parse_args()
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    domain = int(os.environ.get("ROS_DOMAIN_ID", "0"))
    total = 2 * args.steps * args.vessels
    for kind in ("single", "events"):
        dds, alone = run(kind, args.steps, args.vessels, domain)
        print(f"{kind:6s} executor: {total} msgs, {dds:8.0f} msg/s through DDS + executor; "
              f"callback alone {alone:8.0f} msg/s ({1e6 / alone:.1f} us/msg)")


if __name__ == "__main__":
    main()
