"""usvf replay: recorded bytes on the recorded topics with the recorded QoS and timing, /clock, filters, signals.

The bag is written here (BagWriter, CDR from rclpy.serialization): VesselState (transient_local),
nav_msgs/Odometry and std_msgs/String over 2 s of bag time, a /clock of the bag's own with values
outside the bag span (so a republished one would show), and a topic of a type that is not installed.
``usvf replay`` runs as a subprocess; live subscribers (raw) in this process check what arrives.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import rclpy
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String
from usv_formation_msgs.msg import VesselState

from usv_tools import bag as bagmod
from usv_tools import topics as systopics
from usv_tools import replay as rp

NS = 1_000_000_000
T0 = 1_700_000_000 * NS  #: bag start (an epoch-like time, as a wall-clock recording has)
STATE, ODOM, CHAT, FAKE = "/usv1/state", "/usv1/odom", "/chatter", "/fake"
FAKE_TYPE = "nosuch_msgs/msg/Foo"
USVF = [sys.executable, "-m", "usv_tools.cli"]


def wire(data: bytes) -> bytes:
    """What a subscriber in another process receives for ``data``: Fast DDS pads every serialized
    payload with zeros to a multiple of 4 bytes on the wire (a recording made over DDS therefore
    always holds 4-aligned payloads; rclpy's serialize_message does not pad)."""
    return data + b"\0" * (-len(data) % 4)


def _stamp(msg, t: int) -> None:
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t, NS)


def write_bag(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    """The test bag; returns topic -> [(log time, CDR bytes)] of the topics that replay."""
    out: dict[str, list[tuple[int, bytes]]] = {STATE: [], ODOM: [], CHAT: []}
    with bagmod.BagWriter(path) as w:
        w.add_topic(STATE, systopics.STATE_TYPE, [bagmod.qos_dict(depth=1000, durability="transient_local")])
        w.add_topic(ODOM, "nav_msgs/msg/Odometry", [bagmod.qos_dict(depth=50)])
        w.add_topic(CHAT, "std_msgs/msg/String", [bagmod.qos_dict(depth=10)])
        w.add_topic(FAKE, FAKE_TYPE, [bagmod.qos_dict()], definition="int32 x\n", type_description_hash="")
        w.add_topic("/clock", systopics.CLOCK_TYPE, [bagmod.qos_dict(depth=1, reliability="best_effort")])
        events = []
        for k in range(51):  # 25 Hz
            t = T0 + k * 40_000_000
            s = VesselState(vessel_id=1, k=k, x=0.1 * k, y=-0.2 * k, psi=0.01 * k, u=1.0)
            _stamp(s, t)
            s.header.frame_id = "map"
            events.append((t, STATE, serialize_message(s)))
            if k % 2 == 0:  # 12.5 Hz
                o = Odometry()
                _stamp(o, t)
                o.header.frame_id, o.child_frame_id = "map", "usv1"
                o.pose.pose.position.x = 0.1 * k
                events.append((t + 3_000_000, ODOM, serialize_message(o)))
            if k % 5 == 0:  # 5 Hz, strings of every length mod 4
                events.append((t + 7_000_000, CHAT, serialize_message(String(data="x" * (k // 5)))))
            if k % 10 == 0:
                events.append((t, FAKE, (k).to_bytes(4, "little").rjust(8, b"\0")))
                c = Clock()
                c.clock.sec = T0 // NS + 1000 + k  # outside the bag span: must never be republished
                events.append((t, "/clock", serialize_message(c)))
        events.sort(key=lambda e: e[0])
        for t, topic, data in events:
            w.write(topic, data, t)
            if topic in out:
                out[topic].append((t, data))
    return out


@pytest.fixture(scope="module")
def bag_and_expected(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, list[tuple[int, bytes]]]]:
    run_dir = tmp_path_factory.mktemp("run")
    exp = write_bag(run_dir / "bag")
    return run_dir, exp


# ---- pure parts ----------------------------------------------------------------------------------
def test_qos_parsing() -> None:
    """v9 names, v8 integer enums (as YAML text), several publishers, defaults."""
    v9 = rp.parse_qos_profiles(bagmod.qos_yaml([bagmod.qos_dict(depth=7, durability="transient_local")]))
    assert rp.qos_from_profiles(v9) == rp.QosSpec(history="keep_last", depth=7, reliability="reliable",
                                                  durability="transient_local")
    v8 = ("- history: 3\n  depth: 0\n  reliability: 2\n  durability: 2\n  deadline:\n    sec: 2147483647\n"
          "    nsec: 4294967295\n  liveliness: 1\n  avoid_ros_namespace_conventions: false\n")
    assert rp.qos_from_profiles(rp.parse_qos_profiles(v8)) == rp.QosSpec(
        history="keep_last", depth=rp.DEFAULT_DEPTH, reliability="best_effort", durability="volatile")
    mixed = [bagmod.qos_dict(depth=5, reliability="best_effort", durability="transient_local"),
             bagmod.qos_dict(depth=20, history="keep_all")]
    assert rp.qos_from_profiles(mixed) == rp.QosSpec(history="keep_all", depth=20, reliability="reliable",
                                                     durability="volatile")
    assert rp.qos_from_profiles(rp.parse_qos_profiles("")) == rp.QosSpec()
    assert rp.qos_from_profiles(rp.parse_qos_profiles("[not: yaml")) == rp.QosSpec()
    p = rp.QosSpec(durability="transient_local", depth=3).profile()
    assert p.durability == DurabilityPolicy.TRANSIENT_LOCAL and p.depth == 3 and p.history == HistoryPolicy.KEEP_LAST


def test_type_loader_and_paths(bag_and_expected, tmp_path: Path) -> None:
    """Installed types load without rosidl_runtime_py; unknown ones give None; bag path forms."""
    run_dir, _ = bag_and_expected
    assert rp.message_type("nav_msgs/msg/Odometry") is Odometry
    assert rp.message_type("std_msgs/String") is String
    for bad in (FAKE_TYPE, "std_msgs/msg/NoSuch", "os/msg/path", "", "a/b/c/d", "x y/msg/Z"):
        assert rp.message_type(bad) is None, bad
    bag_dir = run_dir / "bag"
    assert rp.resolve_bag(run_dir) == bag_dir and rp.resolve_bag(bag_dir) == bag_dir
    mcap = next(bag_dir.glob("*.mcap"))
    assert rp.resolve_bag(mcap) == mcap
    with pytest.raises(FileNotFoundError):
        rp.resolve_bag(tmp_path)
    # the plan from the directory and from the bare .mcap (no metadata.yaml: span from the messages)
    for src in (run_dir, mcap):
        plan = rp.plan_replay(src, options=rp.ReplayOptions())
        assert set(plan.topics) == {STATE, ODOM, CHAT} and set(plan.skipped) == {FAKE}
        assert plan.bag_start_ns == T0 and plan.t0_ns == T0 and plan.counts == {STATE: 51, ODOM: 26, CHAT: 11}
        assert plan.topics[STATE][1].durability == "transient_local" and plan.topics[ODOM][1].depth == 50
    plan = rp.plan_replay(run_dir, options=rp.ReplayOptions(start=0.5, duration=1.0, topics=("usv1/state", "/nope")))
    assert list(plan.topics) == [STATE] and plan.missing == ("/nope",)
    assert [t for t, _, _ in plan.messages] == [T0 + k * 40_000_000 for k in range(13, 38)]


def test_bad_arguments(bag_and_expected, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                       monkeypatch: pytest.MonkeyPatch) -> None:
    """Usage errors exit 2 with a message before any ROS is started (in-process ``usvf`` main)."""
    from usv_tools.cli import main
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    run_dir, _ = bag_and_expected
    for extra in (["--rate", "0"], ["--clock-rate", "-1"], ["--start", "-1"], ["--duration", "0"],
                  ["--domain-id", "999"]):
        assert main(["replay", str(run_dir), *extra]) == 2, extra
        assert "usvf replay:" in capsys.readouterr().err
    assert main(["replay", str(tmp_path / "none")]) == 2
    assert "no bag" in capsys.readouterr().err
    assert main(["replay", str(run_dir), "--start", "100"]) == 1
    assert "past the bag's end" in capsys.readouterr().err


# ---- live replays ----------------------------------------------------------------------------------
class Listener:
    """Raw subscriptions in this process (fresh Context) to the replayed topics and /clock."""

    def __init__(self, domain: int, topics: dict[str, type]) -> None:
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("replay_listener", context=self.ctx,
                                      parameter_overrides=[Parameter("use_sim_time", value=True)])
        self.got: dict[str, list[tuple[float, bytes]]] = {t: [] for t in topics}
        self.clock: list[tuple[float, int]] = []
        for t, cls in topics.items():
            durable = t == STATE  # requests transient_local: matches only a transient_local offer
            qos = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL if durable else DurabilityPolicy.VOLATILE)
            self.node.create_subscription(cls, t, lambda d, t=t: self.got[t].append((time.monotonic(), d)),
                                          qos, raw=True)
        self.node.create_subscription(
            Clock, "/clock", lambda d: self.clock.append((time.monotonic(), self._clock_ns(d))),
            QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE), raw=True)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)

    @staticmethod
    def _clock_ns(data: bytes) -> int:
        c = deserialize_message(data, Clock)
        return c.clock.sec * NS + c.clock.nanosec

    def spin_until(self, cond, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > deadline:
                return False
            self.ex.spin_once(timeout_sec=0.02)
        return True

    def spin_while(self, proc: subprocess.Popen, timeout: float) -> None:
        """Spin until the replay process exits (and a little longer for the last messages)."""
        deadline = time.monotonic() + timeout
        while proc.poll() is None and time.monotonic() < deadline:
            self.ex.spin_once(timeout_sec=0.02)
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            self.ex.spin_once(timeout_sec=0.02)

    def close(self) -> None:
        self.ex.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def _replay(bag: Path, env: dict[str, str], *args: str) -> subprocess.Popen:
    return subprocess.Popen([*USVF, "replay", str(bag), "--wait-for-subscribers", "15", *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _finish(proc: subprocess.Popen) -> tuple[int, str]:
    try:
        _, err = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    return proc.returncode, err


ALL = {STATE: VesselState, ODOM: Odometry, CHAT: String}


@pytest.mark.parametrize("rate", [1.0, 10.0])
def test_replay_all_messages_timing_clock(bag_and_expected, ros_env: dict[str, str], ros_domain: int,
                                          rate: float) -> None:
    """Every message arrives in order, byte-identical, with the recorded QoS; the pass lasts span / rate;
    /clock is monotone inside the bag span (the bag's own /clock is not republished); the topic of a
    type that is not installed is named once and skipped."""
    run_dir, exp = bag_and_expected
    lis = Listener(ros_domain, ALL)
    proc = None
    try:
        proc = _replay(run_dir, ros_env, "--rate", str(rate))
        assert lis.spin_until(lambda: lis.got[STATE] or proc.poll() is not None, 30.0)
        # the replay's publishers offer the recorded QoS
        offered = {t: [i.qos_profile for i in lis.node.get_publishers_info_by_topic(t)] for t in (STATE, ODOM)}
        lis.spin_while(proc, 30.0)
        code, err = _finish(proc)
        assert code == 0, err
        assert "Traceback" not in err
        warn = [ln for ln in err.splitlines() if FAKE in ln]
        assert len(warn) == 1 and FAKE_TYPE in warn[0] and "WARN" in warn[0], err
        for topic, msgs in exp.items():
            assert [d for _, d in lis.got[topic]] == [wire(d) for _, d in msgs], topic
        # state and odometry payloads are 4-aligned: received exactly as recorded
        assert all(wire(d) == d for t in (STATE, ODOM) for _, d in exp[t])
        assert [(q.reliability, q.durability) for q in offered[STATE]] == [
            (ReliabilityPolicy.RELIABLE, DurabilityPolicy.TRANSIENT_LOCAL)]
        assert [(q.reliability, q.durability) for q in offered[ODOM]] == [
            (ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE)]
        # timing: first to last arrival vs the bag's first to last message / rate
        arrivals = sorted(a for t in exp for a, _ in lis.got[t])
        t_first = min(m[0][0] for m in exp.values())
        t_last = max(m[-1][0] for m in exp.values())
        ideal = (t_last - t_first) / NS / rate
        took = arrivals[-1] - arrivals[0]
        print(f"rate {rate}: first->last arrival {took:.3f} s, schedule {ideal:.3f} s; {err.splitlines()[-1]}")
        assert abs(took - ideal) <= 0.5 * ideal + 0.5
        # per message: arrival offset vs schedule offset (all arrivals relative to the first)
        a0 = lis.got[STATE][0][0]
        worst = max(abs((a - a0) - (t - exp[STATE][0][0]) / NS / rate)
                    for (a, _), (t, _) in zip(lis.got[STATE], exp[STATE]))
        print(f"rate {rate}: worst /usv1/state arrival offset error {1e3 * worst:.1f} ms")
        assert worst < 0.5
        # /clock: monotone, inside the bag span, reaches the end, and at least ~clock-rate of bag time
        values = [v for _, v in lis.clock]
        assert values, "no /clock"
        assert all(b >= a for a, b in zip(values, values[1:]))
        assert values[0] == T0 and values[-1] == t_last  # the bag's span: its first to its last message
        # grid ticks (10 ms of bag time) besides the messages' own times; overdue ticks are coalesced
        # (never a burst of stale ones), so a stall of a loaded machine costs ticks: loose bounds
        msg_times = {t for msgs in exp.values() for t, _ in msgs}
        grid = {T0 + j * 10_000_000 for j in range(201)} - msg_times
        ticks = set(values) & grid
        print(f"rate {rate}: {len(ticks)} of {len(grid)} grid-only /clock ticks")
        assert set(values) <= grid | msg_times and len(ticks) >= (0.5 if rate == 1.0 else 0.1) * len(grid)
        # a node with use_sim_time follows it
        assert lis.node.get_clock().now().nanoseconds == t_last
        # every message's time is on /clock (published right before it: test_publish_order)
        assert {t for msgs in exp.values() for t, _ in msgs} <= set(values)
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
        lis.close()


def test_replay_topics_filter_window(bag_and_expected, ros_env: dict[str, str], ros_domain: int) -> None:
    """--topics, --start and --duration select the messages; the clock runs over the window only."""
    run_dir, exp = bag_and_expected
    lis = Listener(ros_domain, ALL)
    proc = None
    try:
        proc = _replay(run_dir / "bag", ros_env, "--rate", "5", "--start", "0.5", "--duration", "1.0",
                       "--topics", CHAT, "usv1/odom")
        # only the selected topics are waited for: /usv1/state has a subscriber but no publisher here
        lis.spin_while(proc, 30.0)
        code, err = _finish(proc)
        assert code == 0 and "Traceback" not in err, err
        assert lis.got[STATE] == []
        lo, hi = T0 + NS // 2, T0 + 3 * NS // 2
        for topic in (CHAT, ODOM):
            want = [wire(d) for t, d in exp[topic] if lo <= t <= hi]
            assert want and [d for _, d in lis.got[topic]] == want, topic
        values = [v for _, v in lis.clock]
        assert values and values[0] >= lo and values[-1] <= hi and values == sorted(values)
        assert FAKE not in err  # not requested: not reported
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
        lis.close()


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 0)])
def test_replay_loop_and_signals(bag_and_expected, ros_env: dict[str, str], ros_domain: int,
                                 sig: int, code: int) -> None:
    """--loop restarts the time; SIGINT (130) and SIGTERM (0) stop it cleanly mid-pass, no traceback."""
    run_dir, exp = bag_and_expected
    lis = Listener(ros_domain, {CHAT: String})
    proc = None
    try:
        proc = _replay(run_dir, ros_env, "--rate", "4", "--loop", "--topics", CHAT)
        n = len(exp[CHAT])
        # into the second pass: the clock went back to the start
        assert lis.spin_until(lambda: len(lis.got[CHAT]) >= n + 3 or proc.poll() is not None, 30.0)
        assert proc.poll() is None
        proc.send_signal(sig)
        lis.spin_while(proc, 10.0)
        rc, err = _finish(proc)
        assert rc == code, err
        assert "Traceback" not in err and ("interrupted" if code else "terminated") in err
        got = [d for _, d in lis.got[CHAT]]
        want = [wire(d) for _, d in exp[CHAT]]
        assert got[:n] == want and got[n:] == want[:len(got) - n]
        values = [v for _, v in lis.clock]
        back = [i for i in range(1, len(values)) if values[i] < values[i - 1]]
        assert back and values[back[0]] == T0
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
        lis.close()


def test_replay_library_stop_event(bag_and_expected, ros_domain: int) -> None:
    """In-process replay on a caller's context; a stop event (set in the third pass) ends a loop."""
    import threading
    run_dir, _ = bag_and_expected
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    stop = threading.Event()
    seen: list[rp.ReplayProgress] = []

    def progress(p: rp.ReplayProgress) -> None:
        seen.append(p)
        if p.pass_index >= 3:
            stop.set()

    try:
        plan, stats = rp.replay(run_dir, options=rp.ReplayOptions(rate=20.0, loop=True), context=ctx,
                                stop=stop, progress=progress)
        assert stats.interrupted and stats.passes == 3 and len(stats.pass_wall_s) == 2
        assert 2 * len(plan.messages) <= stats.published < 3 * len(plan.messages)
        assert seen and all(0.0 <= p.fraction <= 1.0 for p in seen)
        assert [p.pass_index for p in seen if p.done] == [1, 2]
    finally:
        rclpy.try_shutdown(context=ctx)


class _Sink:
    """Stands in for a publisher: notes what is published, in one list shared by all sinks."""

    def __init__(self, name: str, log: list[tuple[str, object]]) -> None:
        self.name, self.log = name, log
        self.qos_profile = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)

    def publish(self, msg: object) -> None:
        if isinstance(msg, Clock):
            self.log.append((self.name, msg.clock.sec * NS + msg.clock.nanosec))
        else:
            self.log.append((self.name, msg))


def test_publish_order(bag_and_expected, ros_domain: int) -> None:
    """The publish sequence: /clock monotone on the grid, each message right after a /clock of its
    own time, messages in log-time order, the pass ending on the last message's time."""
    run_dir, exp = bag_and_expected
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    node = None
    try:
        node = rclpy.create_node("order", context=ctx)
        opts = rp.ReplayOptions(rate=0.5, clock_rate=50.0)  # a grid tick every 40 ms of wall time
        plan = rp.plan_replay(run_dir, options=opts)
        r = rp.Replayer(node=node, plan=plan, options=opts)
        log: list[tuple[str, object]] = []
        r.clock_pub = _Sink("/clock", log)
        r.pubs = {t: _Sink(t, log) for t in r.pubs}
        stats = r.run()
        assert not stats.interrupted and stats.published == len(plan.messages)
        clocks = [v for n, v in log if n == "/clock"]
        assert clocks == sorted(clocks) and clocks[0] == T0 and clocks[-1] == plan.t_end_ns
        assert len(set(clocks)) == len(clocks)
        on_grid = {T0 + j * 20_000_000 for j in range(101)}
        times = {t for t, _, _ in plan.messages}
        assert set(clocks) <= on_grid | times
        # the grid ticks between messages (the pre-message clocks alone would cover the grid points
        # that are message times): most are there, only an overdue tick may be coalesced
        grid_only = on_grid - times
        assert len(grid_only) >= 50
        assert len(grid_only & set(clocks)) >= 0.5 * len(grid_only), sorted(grid_only - set(clocks))[:5]
        sent = [(n, d) for n, d in log if n != "/clock"]
        assert sent == [(topic, d) for _, topic, d in plan.messages]
        last_clock = None
        planned = list(plan.messages)
        for n, v in log:
            if n == "/clock":
                last_clock = v
            else:
                t = next(t for t, topic, d in planned if d == v)
                assert last_clock == t, (n, t, last_clock)
        print(stats.summary(plan, opts.rate))
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)
