"""usv_tools.recorder: raw subscriptions -> MCAP bag, stamps, offered QoS, progress, completeness."""

from __future__ import annotations

import logging
import time
from dataclasses import fields
from pathlib import Path

import numpy as np
import rclpy
import yaml
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import UInt64
from usv_formation_msgs.msg import QuantizedInput, VesselState

from usv_runtime import ros_common as rc
from usv_core import protocol as proto
from usv_tools import bag
from usv_tools import topics as systopics
from usv_tools import cdr
from usv_tools import rundecode
from usv_sim.batch import simulate
from usv_tools.recmsgs import messages_from_record
from usv_tools.recorder import Recorder, _Steps, message_class, qos_to_dict, subscription_qos
from usv_core.scenario import load_scenario

log = logging.getLogger(__name__)


# ---- pure parts ----------------------------------------------------------------------------------
def test_steps_prefix() -> None:
    """The complete prefix grows only when its next step arrives; duplicates and gaps are handled."""
    s = _Steps()
    assert not s.add(1) and s.next == 0
    assert s.add(0) and s.next == 2
    assert not s.add(0) and not s.add(5) and s.next == 2
    assert s.add(2) and s.next == 3
    assert [s.add(k) for k in (4, 3)] == [False, True] and s.next == 6


def test_qos_mapping() -> None:
    """Subscription QoS per topic kind, and rclpy profiles as metadata v9 entries."""
    assert subscription_qos("/usv2/state", proto.LOCKSTEP) == rc.data_qos(proto.LOCKSTEP)
    assert subscription_qos("/usv2/state", proto.REALTIME) == rc.data_qos(proto.REALTIME)
    assert subscription_qos(proto.SCENARIO, proto.LOCKSTEP) == rc.latched_qos()
    assert subscription_qos(proto.OBSTACLES, proto.REALTIME) == rc.latched_qos()
    assert subscription_qos(proto.EVENTS, proto.LOCKSTEP) == rc.event_qos()
    clock = subscription_qos(proto.CLOCK, proto.LOCKSTEP)
    assert clock.reliability == ReliabilityPolicy.RELIABLE and clock.durability == DurabilityPolicy.VOLATILE
    for t in (proto.MARKERS, proto.path_topic(1)):
        assert subscription_qos(t, proto.LOCKSTEP).durability == DurabilityPolicy.VOLATILE
    d = qos_to_dict(rc.data_qos(proto.LOCKSTEP))
    assert d == bag.qos_dict(history="keep_last", depth=proto.DATA_DEPTH, reliability="reliable",
                             durability="transient_local", liveliness="system_default")
    q = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.BEST_EFFORT, depth=1)
    assert qos_to_dict(q)["history"] == "keep_all" and qos_to_dict(q)["reliability"] == "best_effort"
    assert message_class(systopics.STATE_TYPE) is VesselState


# ---- in-process ROS ------------------------------------------------------------------------------
def _qos_of(topic: str) -> QoSProfile:
    """What PROTOCOL.md has the publisher of ``topic`` offer (lockstep)."""
    if topic in (proto.SCENARIO, proto.OBSTACLES):
        return rc.latched_qos()
    if topic == proto.EVENTS:
        return rc.event_qos()
    if topic == proto.CLOCK:
        return rc.clock_qos()
    return rc.data_qos(proto.LOCKSTEP)


def _spin_until(ex, cond, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            return False
        ex.spin_once(timeout_sec=0.05)
    return True


def test_recorder_records_a_run_exactly(tmp_path: Path, ros_domain: int) -> None:
    """A short run published in-process: every message in the bag with its stamp as log time, the
    publishers' offered QoS, progress = last step complete on every tracked topic (K at the end), and
    read_run_record exact."""
    sc = load_scenario("default")
    K = 20
    rec = simulate(sc, steps=K)
    msgs = list(messages_from_record(rec, sc))
    # /clock before each step's states, as the plant does
    with_clock = []
    for m in msgs:
        if m[0] == "/usv1/state":
            c = Clock()
            c.clock.sec, c.clock.nanosec = divmod(m[2], 1_000_000_000)
            with_clock.append((proto.CLOCK, systopics.CLOCK_TYPE, m[2], serialize_message(c)))
        with_clock.append(m)
    topics = dict(systopics.expected_topics(sc))

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    ex = None
    nodes = []
    try:
        recorder = Recorder(bag_dir=tmp_path / "bag", topics=systopics.expected_topics(sc), mode=proto.LOCKSTEP,
                            n_vessels=sc.N, steps=K, context=ctx)
        src = Node("test_publisher", context=ctx)
        nodes = [recorder, src]
        pubs = {t: src.create_publisher(message_class(topics[t]), t, _qos_of(t))
                for t in {m[0] for m in with_clock}}
        progress: list[int] = []
        src.create_subscription(UInt64, proto.RECORDER_PROGRESS, lambda m: progress.append(m.data), rc.event_qos())
        ex = SingleThreadedExecutor(context=ctx)
        for n in nodes:
            ex.add_node(n)
        assert _spin_until(ex, lambda: all(p.get_subscription_count() > 0 for p in pubs.values())
                           and recorder.count_subscribers(proto.RECORDER_PROGRESS) > 0
                           and src.count_publishers(proto.RECORDER_PROGRESS) > 0, 20.0)
        # the last guidance command of vessel 3 held back: the progress stops at K - 2 (it proves the
        # bag holds every step <= k of every tracked topic, not only the inputs)
        cmd3 = "/" + proto.vessel_rel(3, proto.GUIDANCE_CMD)
        last_cmd3 = max(i for i, m in enumerate(with_clock) if m[0] == cmd3)
        for j, (topic, _, _, data) in enumerate(with_clock):
            if j != last_cmd3:
                pubs[topic].publish(data)
        assert _spin_until(ex, lambda: sum(recorder.counts().values()) == len(with_clock) - 1 and progress
                           and progress[-1] == K - 2, 30.0), (recorder.counts(), progress[-3:])
        assert recorder.progress == K - 2 and not recorder.complete(K)
        pubs[cmd3].publish(with_clock[last_cmd3][3])
        assert _spin_until(ex, lambda: recorder.complete(K) and progress and progress[-1] == K, 30.0), \
            recorder.counts()
        assert not recorder.complete(K + 1)
        # never backwards; the flush timer repeats the latest value (a slow run sees repeats)
        assert recorder.progress == K and progress == sorted(progress)
        counts = recorder.counts()
        assert counts[proto.state_topic(3)] == K + 1 and counts[proto.input_topic(5)] == K
        assert counts[proto.SCENARIO] == 1 and counts[proto.CLOCK] == K + 1 and counts[proto.odom_topic(1)] == 0
        assert sum(counts.values()) == len(with_clock)
        recorder.close()
        recorder.close()  # idempotent
        pubs[proto.state_topic(1)].publish(with_clock[-2][3])
        ex.spin_once(timeout_sec=0.2)  # after close: ignored
    finally:
        if ex is not None:
            ex.shutdown()
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown(context=ctx)

    r = bag.BagReader(tmp_path / "bag")
    assert r.lost == ()
    got = list(r.messages())
    assert len(got) == len(with_clock)
    for topic, type_name, t, data in got:
        stamp = cdr.header_stamp_ns(data) if bag.has_stamp(type_name) else 0  # scenario: before any /clock
        assert t == stamp, topic
    assert sorted((tp, t, d) for tp, _, t, d in got) == sorted((tp, t, d) for tp, _, t, d in with_clock)

    info = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == len(with_clock) and info["custom_data"]["usvf.mode"] == proto.LOCKSTEP
    tm = {x["topic_metadata"]["name"]: x["topic_metadata"] for x in info["topics_with_message_count"]}
    (offered,) = tm[proto.state_topic(2)]["offered_qos_profiles"]
    # offered as discovered through DDS (history and depth are not propagated by discovery)
    assert offered["reliability"] == "reliable" and offered["durability"] == "transient_local"
    assert tm[proto.SCENARIO]["offered_qos_profiles"][0]["durability"] == "transient_local"
    assert tm[proto.EVENTS]["offered_qos_profiles"][0]["durability"] == "transient_local"
    assert tm[proto.state_topic(2)]["type_description_hash"] == bag.type_hash(systopics.STATE_TYPE)

    got_rec, got_sc = rundecode.read_run_record(tmp_path / "bag")
    assert got_sc == sc
    for f in fields(rec):
        assert np.array_equal(getattr(rec, f.name), getattr(got_rec, f.name)), f.name


def test_recorder_throughput(tmp_path: Path, ros_domain: int) -> None:
    """Raw callbacks -> MCAP: messages per second through DDS, and of the callback alone."""
    N, K = 5, 300
    topics = [(proto.state_topic(i), systopics.STATE_TYPE) for i in range(1, N + 1)]
    topics += [(proto.input_topic(i), systopics.INPUT_TYPE) for i in range(1, N + 1)]
    raw = []
    for k in range(K):
        for i in range(1, N + 1):
            s = VesselState()
            s.header.stamp.sec, s.header.stamp.nanosec = divmod(k * 10_000_000, 1_000_000_000)
            s.header.frame_id, s.vessel_id, s.k = "map", i, k
            q = QuantizedInput()
            q.header.stamp, q.vessel_id, q.k = s.header.stamp, i, k
            raw += [(proto.state_topic(i), serialize_message(s)), (proto.input_topic(i), serialize_message(q))]

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    ex = None
    nodes = []
    try:
        recorder = Recorder(bag_dir=tmp_path / "bag", topics=topics, mode=proto.LOCKSTEP, n_vessels=N, context=ctx)
        src = Node("test_publisher", context=ctx)
        nodes = [recorder, src]
        pubs = {t: src.create_publisher(message_class(ty), t, rc.data_qos(proto.LOCKSTEP)) for t, ty in topics}
        ex = SingleThreadedExecutor(context=ctx)
        for n in nodes:
            ex.add_node(n)
        assert _spin_until(ex, lambda: all(p.get_subscription_count() > 0 for p in pubs.values()), 20.0)
        t0 = time.perf_counter()
        for topic, data in raw:
            pubs[topic].publish(data)
        assert _spin_until(ex, lambda: sum(recorder.counts().values()) == len(raw), 60.0)
        dds_rate = len(raw) / (time.perf_counter() - t0)
        assert recorder.progress == K - 1

        # the callback alone (what a message costs the recorder once the executor hands it over),
        # as a ratio to deserializing the same message (what the recorder avoids): blocks of each,
        # interleaved, the fastest block of each counts (load-tolerant: both slow down together)
        cb = recorder._callback(proto.state_topic(1), systopics.STATE_TYPE)
        data = raw[0][1]
        n = 0
        t_cb, t_de = [], []
        for _ in range(7):
            t1 = time.perf_counter()
            for _ in range(2000):
                cb(data)
            t_cb.append(time.perf_counter() - t1)
            t1 = time.perf_counter()
            for _ in range(2000):
                deserialize_message(data, VesselState)
            t_de.append(time.perf_counter() - t1)
            n += 2000
        ratio = min(t_cb) / min(t_de)
        cb_rate = 2000 / min(t_cb)
        recorder.close()
    finally:
        if ex is not None:
            ex.shutdown()
        for n_ in nodes:
            n_.destroy_node()
        rclpy.try_shutdown(context=ctx)
    log.warning("recorder throughput: %.0f msg/s through DDS + SingleThreadedExecutor, %.0f msg/s callback only "
                "(%.2f of a deserialization; speed figures: benchmarks/bench_recorder.py)", dds_rate, cb_rate, ratio)
    assert ratio < 1.0, ratio  # raw bytes to the bag cost less than decoding the message would
    assert len(list(bag.BagReader(tmp_path / "bag").messages())) == len(raw) + n
