"""The distributed system in lockstep: parity with the batch simulator, `usvf run`, faults, signals.

Every node is the real one (usv_sim.plant_node, usv_guidance.guidance_node,
usv_control.controller_node), in process (system_runs.run_in_process) or as `usvf run` children.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from rosgraph_msgs.msg import Clock  # noqa: E402
from system_runs import BUILDS, Probe, children, run_in_process, usvf  # noqa: E402

from usv_core import protocol as proto  # noqa: E402
from usv_runtime import ros_common as rc  # noqa: E402
from usv_sim.batch import simulate  # noqa: E402
from usv_tools.params import write_params  # noqa: E402
from usv_core.scenario import load_scenario  # noqa: E402
from usv_runtime.install import executable  # noqa: E402

SHORT = ["sim.T=2.0", "metrics.ss_window=1.0"]


def _sets(extra: list[str] = ()) -> list[str]:
    out: list[str] = []
    for s in [*SHORT, *extra]:
        out += ["--set", s]
    return out


def _positions(states: dict, N: int, K: int) -> np.ndarray:
    return np.array([[states[(i + 1, k)] for i in range(N)] for k in range(K + 1)])


@pytest.fixture(scope="module")
def short():
    sc = load_scenario("default", SHORT)
    return sc, simulate(sc)


# ---- (a) in-process: plant + every node on one executor --------------------------------------
def test_in_process_lockstep_equals_batch_with_vortex(tmp_path, ros_domain):
    """§15 escape on (an obstacle in the leader's influence zone from t = 0, so σ latches in the nodes): the
    real nodes keep the latch as the batch simulator does and reproduce it bitwise."""
    sc = load_scenario("default", [*SHORT, "apf.escape=vortex",
                                   "obstacles=[[8.0, 7.0], [69.25, 64.96], [79.48, 108.72]]"])
    rec = simulate(sc)
    assert rec.sigma is not None and rec.sigma[:, 0, 0].any()  # the leader latched the near obstacle
    write_params(sc, tmp_path)
    res = run_in_process(tmp_path, ros_domain, build=BUILDS[0])
    assert res["code"] == 0, res["reason"]
    X = _positions(res["states"], sc.N, sc.sim.K)
    assert np.array_equal(X, rec.X)



@pytest.mark.parametrize("build", BUILDS)
def test_in_process_lockstep_equals_batch(build, short, tmp_path, ros_domain):
    """The real nodes (from params files, or from parameter_overrides) reproduce usv_sim.batch.simulate bitwise."""
    sc, rec = short
    write_params(sc, tmp_path)
    res = run_in_process(tmp_path, ros_domain, build=build)
    assert res["code"] == 0, res["reason"]
    X = _positions(res["states"], sc.N, sc.sim.K)
    assert X.shape == rec.X.shape
    assert np.abs(X - rec.X).max() <= 1e-9
    assert np.array_equal(X, rec.X)  # bitwise: the same functions on the same floats


def test_in_process_lockstep_equals_batch_with_slow_guidance(tmp_path, ros_domain):
    """sim.dt_guid = 5 dt_ctrl: guidance nodes step at k % 5 == 0 only (contacts and broadcasts then too),
    the controllers continue the command by (F2) in between; the real nodes reproduce the batch bitwise."""
    sc = load_scenario("default", [*SHORT, "sim.dt_guid=0.05"])
    assert sc.sim.guid_every == 5
    rec = simulate(sc)
    base = simulate(load_scenario("default", SHORT))
    assert not np.array_equal(rec.X, base.X)  # a different law: the rate matters
    assert np.array_equal(rec.u_d[0:5], np.repeat(rec.u_d[0:1], 5, axis=0))  # guidance held between its steps
    write_params(sc, tmp_path)
    res = run_in_process(tmp_path, ros_domain, build=BUILDS[0])
    assert res["code"] == 0, res["reason"]
    X = _positions(res["states"], sc.N, sc.sim.K)
    assert np.array_equal(X, rec.X)


# ---- helpers for `usvf run` -------------------------------------------------------------------
def _decode_all(bag: Path) -> tuple[int, int]:
    """Decode every message with mcap + mcap_ros2 and with rosbags; (count, count)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    n1 = 0
    with open(next(bag.glob("*.mcap")), "rb") as f:
        for _ in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            n1 += 1
    ts = get_typestore(Stores.ROS2_JAZZY)
    n2 = 0
    with Reader(bag) as r:
        add: dict = {}
        for c in r.connections:
            parts = c.msgdef.data.split("=" * 80 + "\n")
            add.update(get_types_from_msg(parts[0], c.msgtype))
            for p in parts[1:]:
                head, _, body = p.partition("\n")
                name = head.split("MSG: ")[1].strip()
                if "/msg/" not in name:
                    name = name.replace("/", "/msg/")
                add.update(get_types_from_msg(body, name))
        ts.register(add)
        for c, _, raw in r.messages():
            ts.deserialize_cdr(raw, c.msgtype)
            n2 += 1
    return n1, n2


def _steps_per_topic(bag: Path) -> dict[str, list[int]]:
    """topic -> sorted k of every message that carries one (mcap_ros2 decoding)."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    out: dict[str, list[int]] = {}
    with open(next(bag.glob("*.mcap")), "rb") as f:
        for _, ch, _, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            if hasattr(m, "k") and ch.topic.startswith("/usv") and "/usvf" not in ch.topic:
                out.setdefault(ch.topic, []).append(int(m.k))
    return {t: sorted(v) for t, v in out.items()}


def _probe_broadcast_subscriptions(domain: int, node: str = "guidance_node", ns: str = "/usv2",
                                   timeout: float = 60.0) -> tuple[set[str], set[str]]:
    """(broadcast topics the node subscribes, nodes subscribed to /usv4/broadcast) from a probe node."""
    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
    try:
        probe = rclpy.create_node("usvf_test_graph_probe", context=ctx, start_parameter_services=False)
        t_end = time.monotonic() + timeout
        subs: set[str] = set()
        while time.monotonic() < t_end:
            if (node, ns) in probe.get_node_names_and_namespaces():
                try:
                    subs = {t for t, _ in probe.get_subscriber_names_and_types_by_node(node, ns)
                            if t.endswith("/broadcast")}
                except Exception:  # noqa: BLE001 - node seen but not yet its endpoints
                    subs = set()
                on4 = {f"{i.node_namespace}/{i.node_name}" for i in probe.get_subscriptions_info_by_topic("/usv4/broadcast")}
                # discovery of one node's endpoints arrives piecemeal (under load, seconds apart): wait for
                # at least the two expected, so that a missing or an extra one is a real finding
                if len(subs) >= 2 and {"/usv2/guidance_node"} <= on4:
                    time.sleep(1.0)  # any further (wrong) subscription has time to show too
                    subs = {t for t, _ in probe.get_subscriber_names_and_types_by_node(node, ns)
                            if t.endswith("/broadcast")}
                    return subs, on4
            time.sleep(0.1)
        return subs, set()
    finally:
        rclpy.try_shutdown(context=ctx)


# ---- (b) + (c): `usvf run` in process isolation ---------------------------------------------------
@pytest.mark.slow
def test_usvf_run_process_isolation_matches_sim(short, tmp_path, ros_env, ros_domain):
    sc, rec = short
    out = tmp_path / "run"
    proc = usvf(["run", "default", *_sets(), "--out", str(out), "--no-figures", "--isolation", "process"], ros_env)
    try:
        # (c) the graph honours the adjacency: /usv2/guidance_node listens to 1 and 4 only
        subs, on4 = _probe_broadcast_subscriptions(ros_domain)
        stdout, stderr = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stdout + stderr
    assert subs == {"/usv1/broadcast", "/usv4/broadcast"}
    assert {n for n in on4 if n.endswith("guidance_node")} == {"/usv2/guidance_node"}
    assert len(children(out)) == 2 * sc.N + 1

    from usv_tools import rundecode
    got, sc2 = rundecode.read_run_record(out / "bag")
    assert sc2 == sc
    assert got.X.shape == rec.X.shape
    assert np.abs(got.X - rec.X).max() <= 1e-9
    assert np.array_equal(got.n_u, rec.n_u) and np.array_equal(got.n_r, rec.n_r)

    K = sc.sim.K
    steps = _steps_per_topic(out / "bag")
    for i in range(1, sc.N + 1):
        assert steps[f"/usv{i}/state"] == list(range(K + 1))
        # no contacts for the final state K: no node computes a step K (docs/PROTOCOL.md)
        assert steps[f"/usv{i}/contacts"] == list(range(K))
        for t in ("quantized_input", "guidance_cmd", "controller_diag"):
            assert steps[f"/usv{i}/{t}"] == list(range(K)), t
        ks = steps[f"/usv{i}/broadcast"]  # broadcast K (from state K) may come after the bag closed
        assert ks[:K] == list(range(K)) and len(set(ks)) == len(ks)
    n1, n2 = _decode_all(out / "bag")
    meta = (out / "bag" / "metadata.yaml").read_text()
    assert n1 == n2 > 0 and f"message_count: {n1}" in meta

    m = json.loads((out / "metrics.json").read_text())
    simm = json.loads(_sim_metrics(tmp_path, ros_env))
    for key in ("formation_rms_ss", "min_pair_distance", "min_obstacle_distance", "pass"):
        assert m[key] == simm[key], key
    assert set(simm) <= set(m)
    # usvf analyze of the lockstep bag gives every metric of usvf sim (one metrics implementation)
    an = tmp_path / "analysis"
    r = subprocess.run([str(executable("usv_tools", "usvf")), "analyze", str(out), "--out", str(an), "--no-figures"],
                       env=ros_env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    am = json.loads((an / "metrics.json").read_text())
    for key in set(simm) - {"wall_time_s", "real_time_factor"}:
        assert am[key] == simm[key], key
    assert (an / "report.html").exists()
    summary = json.loads((out / "run.json").read_text())
    assert summary["exit_code"] == 0 and summary["messages_per_step"] > 0


def _sim_metrics(tmp_path: Path, env: dict, extra: list[str] = ()) -> str:
    out = tmp_path / "sim"
    r = subprocess.run([str(executable("usv_tools", "usvf")), "sim", "default", *_sets(extra), "--out", str(out),
                        "--no-figures"],
                       env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return (out / "metrics.json").read_text()


@pytest.mark.slow
def test_usvf_run_hosts_match_sim_and_realtime_runs(short, tmp_path, ros_env):
    """vessel and single isolation reproduce usvf sim; a realtime single-host run ends and counts ticks."""
    sc, rec = short
    from usv_tools import rundecode
    for isolation in ("vessel", "single"):
        out = tmp_path / isolation
        proc = usvf(["run", "default", *_sets(), "--out", str(out), "--no-figures", "--isolation", isolation],
                    ros_env)
        stdout, stderr = proc.communicate(timeout=240)
        assert proc.returncode == 0, stdout + stderr
        assert len(children(out)) == {"vessel": sc.N + 1, "single": 1}[isolation]
        got, _ = rundecode.read_run_record(out / "bag")
        assert np.array_equal(got.X, rec.X), isolation
    out = tmp_path / "realtime"
    proc = usvf(["run", "default", *_sets(), "--out", str(out), "--isolation", "single", "--mode", "realtime",
                 "--no-record", "--max-missed-fraction", "1", "--stale", "100000"], ros_env)
    stdout, stderr = proc.communicate(timeout=240)
    assert proc.returncode == 0, stdout + stderr
    summary = json.loads((out / "run.json").read_text())
    assert summary["steps_done"] == sc.sim.K
    assert summary["realtime_info"] and "deadlines missed" in summary["realtime_info"][0]
    # paced by the wall-clock timer: never faster than real time (slower under load is allowed)
    assert 0 < summary["real_time_factor"] <= 1.05 and summary["wall_steps_clock"] == "plant"
    assert not (out / "bag").exists()


@pytest.mark.slow
def test_usvf_run_slow_guidance_matches_sim(tmp_path, ros_env, ros_domain):
    """sim.dt_guid = 5 dt_ctrl, vessel isolation, recorded: the bag holds guidance_cmd at k % 5 == 0 only, the
    recorder's progress reaches K (DONE), and the decoded run and its metrics equal usvf sim's bit for bit."""
    extra = ["sim.dt_guid=0.05"]
    sc = load_scenario("default", [*SHORT, *extra])
    rec = simulate(sc)
    out = tmp_path / "run"
    proc = usvf(["run", "default", *_sets(extra), "--out", str(out), "--no-figures", "--isolation", "vessel"], ros_env)
    stdout, stderr = proc.communicate(timeout=240)
    assert proc.returncode == 0, stdout + stderr
    from usv_tools import rundecode
    got, sc2 = rundecode.read_run_record(out / "bag")
    assert sc2 == sc
    assert np.array_equal(got.X, rec.X)
    for f in ("n_u", "n_r", "u_dc", "r_dc", "u_dc_dot", "r_dc_dot", "u_d", "tau_u", "Fhat_r"):
        assert np.array_equal(getattr(got, f), getattr(rec, f)), f
    K = sc.sim.K
    steps = _steps_per_topic(out / "bag")
    for i in range(1, sc.N + 1):
        assert steps[f"/usv{i}/guidance_cmd"] == list(range(0, K, 5))
        assert steps[f"/usv{i}/contacts"] == list(range(0, K, 5))
        assert steps[f"/usv{i}/quantized_input"] == list(range(K))
    m = json.loads((out / "metrics.json").read_text())
    simm = json.loads(_sim_metrics(tmp_path, ros_env, extra))
    for key in set(simm) - {"wall_time_s", "real_time_factor"}:
        assert m[key] == simm[key], key


def _clock_k(probe: Probe, dt_ns: int = 10_000_000) -> list[int]:
    """The latest step of the plant's /clock, as a one-element list the probe keeps up to date."""
    k = [-1]

    def on_clock(m: Clock) -> None:
        k[0] = max(k[0], round((m.clock.sec * 1_000_000_000 + m.clock.nanosec) / dt_ns))

    probe.node.create_subscription(Clock, proto.CLOCK, on_clock, rc.clock_qos())
    return k


# ---- (d) a controller process dies ------------------------------------------------------------
@pytest.mark.slow
def test_killed_controller_is_named(tmp_path, ros_env, ros_domain):
    out = tmp_path / "run"
    proc = usvf(["run", "default", "--set", "sim.T=30.0", "--set", "metrics.ss_window=1.0", "--out", str(out),
                 "--no-figures", "--step-timeout", "60"], ros_env)
    probe = Probe(ros_domain, "test_kill_probe")
    try:
        k_now = _clock_k(probe)
        probe.spin_until(lambda: k_now[0] >= 20, 120.0, proc)  # stepping (lockstep: no wall-time guess)
        victim = next(c for c in children(out) if c["name"] == "usv3_controller")
        os.kill(victim["pid"], signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        probe.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode not in (0, None)
    assert "controller_node of usv3" in stderr and "SIGKILL" in stderr, stderr
    for c in children(out):  # nobody left behind
        with pytest.raises(ProcessLookupError):
            os.kill(c["pid"], 0)
    from usv_tools import rundecode
    rec, _ = rundecode.read_run_record(out / "bag")
    assert 0 < rec.K < 3000
    n1, n2 = _decode_all(out / "bag")
    assert n1 == n2 > 0


# ---- (e) Ctrl-C ----------------------------------------------------------------------------------
@pytest.mark.slow
def test_sigint_gives_130_and_a_complete_bag(tmp_path, ros_env, ros_domain):
    """SIGINT in the middle of a run: exit 130, nobody left, and the closed bag holds every step the
    nodes had completed before the signal (the recorder drains before it closes the bag)."""
    out = tmp_path / "run"
    proc = usvf(["run", "default", "--set", "sim.T=30.0", "--set", "metrics.ss_window=1.0", "--out", str(out),
                 "--no-figures", "--isolation", "vessel"], ros_env)
    probe = Probe(ros_domain, "test_sigint_probe")
    try:
        k_now = _clock_k(probe)
        probe.spin_until(lambda: k_now[0] >= 50, 120.0, proc)
        k_signal = k_now[0]  # the plant had every input of steps 0..k_signal-1 when it sent this tick
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        probe.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, stdout + stderr
    for c in children(out):
        with pytest.raises(ProcessLookupError):
            os.kill(c["pid"], 0)
    assert (out / "bag" / "metadata.yaml").exists()
    from usv_tools import rundecode
    reader_rec, _ = rundecode.read_run_record(out / "bag")
    assert k_signal <= reader_rec.K < 3000, (k_signal, reader_rec.K)
    summary = json.loads((out / "run.json").read_text())
    assert summary["exit_code"] == 130 and summary["drain"]["idle"], summary.get("drain")
    n1, n2 = _decode_all(out / "bag")
    assert n1 == n2 > 0
