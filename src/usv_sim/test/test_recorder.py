"""usv_sim.recorder: raw subscriptions -> MCAP bag, stamps, offered QoS, progress, completeness."""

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
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import UInt64
from usv_formation_msgs.msg import QuantizedInput, VesselState

from usv_guidance import ros_common as rc
from usv_sim import bag
from usv_sim.batch import simulate
from usv_sim.recmsgs import messages_from_record
from usv_sim.recorder import Recorder, _Steps, message_class, qos_to_dict, subscription_qos
from usv_sim.scenario import load_scenario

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
    assert subscription_qos("/usv2/state", rc.LOCKSTEP) == rc.data_qos(rc.LOCKSTEP)
    assert subscription_qos("/usv2/state", rc.REALTIME) == rc.data_qos(rc.REALTIME)
    assert subscription_qos(rc.SCENARIO, rc.LOCKSTEP) == rc.latched_qos()
    assert subscription_qos(rc.OBSTACLES, rc.REALTIME) == rc.latched_qos()
    assert subscription_qos(rc.EVENTS, rc.LOCKSTEP) == rc.event_qos()
    clock = subscription_qos(rc.CLOCK, rc.LOCKSTEP)
    assert clock.reliability == ReliabilityPolicy.RELIABLE and clock.durability == DurabilityPolicy.VOLATILE
    for t in (rc.MARKERS, rc.path_topic(1)):
        assert subscription_qos(t, rc.LOCKSTEP).durability == DurabilityPolicy.VOLATILE
    d = qos_to_dict(rc.data_qos(rc.LOCKSTEP))
    assert d == bag.qos_dict(history="keep_last", depth=rc.DATA_DEPTH, reliability="reliable",
                             durability="transient_local", liveliness="system_default")
    q = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.BEST_EFFORT, depth=1)
    assert qos_to_dict(q)["history"] == "keep_all" and qos_to_dict(q)["reliability"] == "best_effort"
    assert message_class(bag.STATE_TYPE) is VesselState


# ---- in-process ROS ------------------------------------------------------------------------------
def _qos_of(topic: str) -> QoSProfile:
    """What PROTOCOL.md has the publisher of ``topic`` offer (lockstep)."""
    if topic in (rc.SCENARIO, rc.OBSTACLES):
        return rc.latched_qos()
    if topic == rc.EVENTS:
        return rc.event_qos()
    if topic == rc.CLOCK:
        return rc.clock_qos()
    return rc.data_qos(rc.LOCKSTEP)


def _spin_until(ex, cond, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > deadline:
            return False
        ex.spin_once(timeout_sec=0.05)
    return True


def test_recorder_records_a_run_exactly(tmp_path: Path, ros_domain: int) -> None:
    """A short run published in-process: every message in the bag with its stamp as log time, the
    publishers' offered QoS, progress = last complete input step, and read_run_record exact."""
    sc = load_scenario("default")
    K = 20
    rec = simulate(sc, steps=K)
    msgs = list(messages_from_record(rec, sc))
    # /clock before each step's states, as the plant does
    dt = round(sc.sim.dt_ctrl * 1e9)
    with_clock = []
    for m in msgs:
        if m[0] == "/usv1/state":
            c = Clock()
            c.clock.sec, c.clock.nanosec = divmod(m[2], 1_000_000_000)
            with_clock.append((rc.CLOCK, bag.CLOCK_TYPE, m[2], serialize_message(c)))
        with_clock.append(m)
    topics = dict(bag.expected_topics(sc))

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    ex = None
    nodes = []
    try:
        recorder = Recorder(bag_dir=tmp_path / "bag", topics=bag.expected_topics(sc), mode=rc.LOCKSTEP,
                            n_vessels=sc.N, context=ctx)
        src = Node("test_publisher", context=ctx)
        nodes = [recorder, src]
        pubs = {t: src.create_publisher(message_class(topics[t]), t, _qos_of(t))
                for t in {m[0] for m in with_clock}}
        progress: list[int] = []
        src.create_subscription(UInt64, rc.RECORDER_PROGRESS, lambda m: progress.append(m.data), rc.event_qos())
        ex = SingleThreadedExecutor(context=ctx)
        for n in nodes:
            ex.add_node(n)
        assert _spin_until(ex, lambda: all(p.get_subscription_count() > 0 for p in pubs.values())
                           and recorder.count_subscribers(rc.RECORDER_PROGRESS) > 0
                           and src.count_publishers(rc.RECORDER_PROGRESS) > 0, 20.0)
        for topic, _, _, data in with_clock:
            pubs[topic].publish(data)
        assert _spin_until(ex, lambda: recorder.complete(K) and progress and progress[-1] == K - 1, 30.0), \
            recorder.counts()
        assert not recorder.complete(K + 1)
        assert recorder.progress == K - 1 and progress == sorted(set(progress))
        counts = recorder.counts()
        assert counts[rc.state_topic(3)] == K + 1 and counts[rc.input_topic(5)] == K
        assert counts[rc.SCENARIO] == 1 and counts[rc.CLOCK] == K + 1 and counts[rc.odom_topic(1)] == 0
        assert sum(counts.values()) == len(with_clock)
        recorder.close()
        recorder.close()  # idempotent
        pubs[rc.state_topic(1)].publish(with_clock[-2][3])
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
        stamp = bag.header_stamp_ns(data) if bag.has_stamp(type_name) else 0  # scenario: before any /clock
        assert t == stamp, topic
    assert sorted((tp, t, d) for tp, _, t, d in got) == sorted((tp, t, d) for tp, _, t, d in with_clock)

    info = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == len(with_clock) and info["custom_data"]["usvf.mode"] == rc.LOCKSTEP
    tm = {x["topic_metadata"]["name"]: x["topic_metadata"] for x in info["topics_with_message_count"]}
    (offered,) = tm[rc.state_topic(2)]["offered_qos_profiles"]
    # offered as discovered through DDS (history and depth are not propagated by discovery)
    assert offered["reliability"] == "reliable" and offered["durability"] == "transient_local"
    assert tm[rc.SCENARIO]["offered_qos_profiles"][0]["durability"] == "transient_local"
    assert tm[rc.EVENTS]["offered_qos_profiles"][0]["durability"] == "transient_local"
    assert tm[rc.state_topic(2)]["type_description_hash"] == bag.type_hash(bag.STATE_TYPE)

    got_rec, got_sc = bag.read_run_record(tmp_path / "bag")
    assert got_sc == sc
    for f in fields(rec):
        assert np.array_equal(getattr(rec, f.name), getattr(got_rec, f.name)), f.name


def test_recorder_throughput(tmp_path: Path, ros_domain: int) -> None:
    """Raw callbacks -> MCAP: messages per second through DDS, and of the callback alone."""
    N, K = 5, 300
    topics = [(rc.state_topic(i), bag.STATE_TYPE) for i in range(1, N + 1)]
    topics += [(rc.input_topic(i), bag.INPUT_TYPE) for i in range(1, N + 1)]
    raw = []
    for k in range(K):
        for i in range(1, N + 1):
            s = VesselState()
            s.header.stamp.sec, s.header.stamp.nanosec = divmod(k * 10_000_000, 1_000_000_000)
            s.header.frame_id, s.vessel_id, s.k = "map", i, k
            q = QuantizedInput()
            q.header.stamp, q.vessel_id, q.k = s.header.stamp, i, k
            raw += [(rc.state_topic(i), serialize_message(s)), (rc.input_topic(i), serialize_message(q))]

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    ex = None
    nodes = []
    try:
        recorder = Recorder(bag_dir=tmp_path / "bag", topics=topics, mode=rc.LOCKSTEP, n_vessels=N, context=ctx)
        src = Node("test_publisher", context=ctx)
        nodes = [recorder, src]
        pubs = {t: src.create_publisher(message_class(ty), t, rc.data_qos(rc.LOCKSTEP)) for t, ty in topics}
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

        # the callback alone (what a message costs the recorder once the executor hands it over)
        cb = recorder._callback(rc.state_topic(1), bag.STATE_TYPE)
        data = raw[0][1]
        n = 20_000
        t1 = time.perf_counter()
        for _ in range(n):
            cb(data)
        cb_rate = n / (time.perf_counter() - t1)
        recorder.close()
    finally:
        if ex is not None:
            ex.shutdown()
        for n_ in nodes:
            n_.destroy_node()
        rclpy.try_shutdown(context=ctx)
    log.warning("recorder throughput: %.0f msg/s through DDS + SingleThreadedExecutor, %.0f msg/s callback only",
                dds_rate, cb_rate)
    assert dds_rate > 500 and cb_rate > 20_000
    assert len(list(bag.BagReader(tmp_path / "bag").messages())) == len(raw) + n
