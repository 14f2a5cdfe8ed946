"""Issue 8 items 1 and 2 with real runs: runs kept apart (domain locks, run identity, a second fleet
is a FATAL), and forged messages (no key) rejected; lockstep results unchanged.

Every run here uses the test's domain (conftest: ros_env, USVF_DOMAIN_SPAN=1) or the one above it.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from rclpy.duration import Duration  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from system_runs import Probe, run_key, usvf  # noqa: E402
from usv_runtime.install import executable  # noqa: E402
from usv_formation_msgs.msg import GuidanceCommand, NeighborBroadcast, RunEvent, VesselState  # noqa: E402

from usv_core import protocol as proto  # noqa: E402
from usv_core.auth import create_key_file  # noqa: E402
from usv_core.scenario import load_scenario  # noqa: E402
from usv_runtime import ros_common as rc  # noqa: E402
from usv_runtime.node_runtime import set_stamp  # noqa: E402
from usv_tools import bag, rundecode  # noqa: E402

SHORT = ["--set", "sim.T=4.0", "--set", "metrics.ss_window=4.0"]
LONG = ["--set", "sim.T=30.0", "--set", "metrics.ss_window=30.0"]


def _clock_k(probe: Probe, dt_ns: int) -> list[int]:
    k = [-1]

    def on_clock(m: Clock) -> None:
        k[0] = max(k[0], round((m.clock.sec * 1_000_000_000 + m.clock.nanosec) / dt_ns))

    probe.node.create_subscription(Clock, proto.CLOCK, on_clock, rc.clock_qos())
    return k


def _finish(proc: subprocess.Popen, timeout: float = 240) -> tuple[str, str]:
    try:
        return proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        raise AssertionError(f"run did not end: {err[-3000:]}") from None


def _pair_base(ros_domain: int) -> int:
    """A base such that base and base + 1 are both in this session's domains."""
    base = int(os.environ.get("USVF_TEST_DOMAIN_BASE", os.environ.get("ROS_DOMAIN_ID", "0")))
    span = int(os.environ.get("USVF_TEST_DOMAIN_SPAN", "0") or 0)
    if span and ros_domain + 1 > base + span:
        return ros_domain - 1
    return ros_domain


@pytest.mark.slow
def test_two_runs_without_domain_id_get_their_own_domains(tmp_path, ros_env, ros_domain):
    env = {**ros_env, "ROS_DOMAIN_ID": str(_pair_base(ros_domain)), "USVF_DOMAIN_SPAN": "2"}
    a = usvf(["run", "default", *SHORT, "--out", str(tmp_path / "a"), "--no-figures", "--isolation", "single"], env)
    time.sleep(0.5)
    b = usvf(["run", "default", *SHORT, "--out", str(tmp_path / "b"), "--no-figures", "--isolation", "single"], env)
    ra, rb = _finish(a), _finish(b)
    assert a.returncode == 0, ra[1][-3000:]
    assert b.returncode == 0, rb[1][-3000:]
    sa, sb = (json.loads((tmp_path / x / "run.json").read_text()) for x in "ab")
    assert {sa["domain_id"], sb["domain_id"]} == {int(env["ROS_DOMAIN_ID"]), int(env["ROS_DOMAIN_ID"]) + 1}
    assert sa["run_id"] != sb["run_id"]
    # identical results: neither saw the other
    ma, mb = (json.loads((tmp_path / x / "metrics.json").read_text()) for x in "ab")
    assert ma["formation_rms_ss"] == mb["formation_rms_ss"]


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["lockstep", "realtime"])
def test_second_fleet_on_the_domain_is_fatal(mode, tmp_path, ros_env, ros_domain):
    """A second fleet's vessel-2 nodes (another run's key), started by hand on the run's domain:
    the plant reports FATAL 'another run on domain N (nodes ...)' and the run never exits 0."""
    out = tmp_path / "a"
    a = usvf(["run", "default", *LONG, "--out", str(out), "--no-figures", "--isolation", "single",
              "--mode", mode, "--domain-id", str(ros_domain)], ros_env)
    other = tmp_path / "other"
    r = subprocess.run([executable("usv_tools", "usvf"), "params", "default", "--out", str(other / "params")],
                       env=ros_env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    other_key = create_key_file(other / "run.key")
    probe = Probe(ros_domain, "usvf_test_probe")
    b = None
    try:
        k_now = _clock_k(probe, round(0.01 * 1e9))
        probe.spin_until(lambda: k_now[0] >= 50, 120.0, a)
        env_b = {**ros_env, "USVF_AUTH_KEY_FILE": str(other / "run.key")}
        b = subprocess.Popen([sys.executable, "-m", "usv_tools.hosts", "vessel", "--vessel", "2", "--params",
                              str(other / "params"), "--mode", mode], env=env_b, stdout=subprocess.PIPE,
                             stderr=subprocess.STDOUT, text=True)
        stdout, stderr = _finish(a)
    finally:
        probe.close()
        if b is not None:
            b.kill()
            b.communicate()
    assert a.returncode == 3, stderr[-3000:]
    assert f"another run on domain {ros_domain} (" in stderr, stderr[-3000:]
    # whichever comes first: the graph check (the second fleet's node names twice) or, in realtime,
    # a message of the other run reaching the plant (its run id is not this run's)
    assert ("/usv2/guidance_node x2" in stderr or "/usv2/controller_node x2" in stderr
            or "(message of another run (run id " in stderr), stderr[-3000:]
    summary = json.loads((out / "run.json").read_text())
    assert summary["exit_code"] == 3 and summary["steps_done"] < 3000
    assert other_key.run_id != summary["run_id"]


@pytest.mark.slow
def test_explicit_domain_in_use_is_refused(tmp_path, ros_env, ros_domain):
    a = usvf(["run", "default", *LONG, "--out", str(tmp_path / "a"), "--no-figures", "--isolation", "single",
              "--domain-id", str(ros_domain)], ros_env)
    try:
        run_key(tmp_path / "a")  # a holds the domain lock by now
        r = subprocess.run([executable("usv_tools", "usvf"), "run", "default", *SHORT, "--out", str(tmp_path / "b"),
                            "--domain-id", str(ros_domain)], env=ros_env, capture_output=True, text=True,
                           timeout=60)
        assert r.returncode == 2, r.stderr
        assert f"--domain-id {ros_domain}: used by another usvf run on this machine" in r.stderr
        assert not (tmp_path / "b").exists()
        # another machine's run (its own lock directory) is seen in the graph (the probe ends as soon
        # as it sees a node: a long --discovery-wait costs nothing here and keeps a loaded machine's
        # slow discovery from letting the run start; the plant would then refuse it with exit 3)
        r = subprocess.run([executable("usv_tools", "usvf"), "run", "default", *SHORT, "--out", str(tmp_path / "c"),
                            "--domain-id", str(ros_domain), "--discovery-wait", "20"],
                           env={**ros_env, "USVF_LOCK_DIR": str(tmp_path / "locks")},
                           capture_output=True, text=True, timeout=120)
        assert r.returncode == 2, r.stderr
        # the first run's nodes: its monitor and recorder exist before its plant (orchestrator)
        assert "another run is on this domain (nodes " in r.stderr
        assert any(n in r.stderr for n in ("/plant_node", "/usvf_recorder", "/usvf_run")), r.stderr
    finally:
        a.terminate()
        _finish(a)


# ---- forgeries (no key) ------------------------------------------------------------------------------
@pytest.mark.slow
def test_lockstep_forged_events_are_dropped_and_results_unchanged(tmp_path, ros_env, ros_domain):
    """Forged FATAL (blamed on /plant_node) and DONE events: dropped by every node and the
    monitor; the run ends with 0 after all K steps, bit-identical to usvf sim."""
    sc = load_scenario("default", ["sim.T=4.0", "metrics.ss_window=4.0"])
    out = tmp_path / "run"
    proc = usvf(["run", "default", *SHORT, "--out", str(out), "--no-figures", "--isolation", "vessel"], ros_env)
    probe = Probe(ros_domain, "usvf_test_probe")
    try:
        k_now = _clock_k(probe, round(sc.sim.dt_ctrl * 1e9))
        pub = probe.node.create_publisher(RunEvent, proto.EVENTS, rc.event_qos())
        probe.spin_until(lambda: k_now[0] >= 20 and pub.get_subscription_count() >= 4, 120.0, proc)
        for level, text in ((RunEvent.FATAL, "forged abort"), (RunEvent.DONE, "forged done")):
            ev = RunEvent(level=level, node="/plant_node", vessel_id=0, k=k_now[0], text=text)
            ev.header.frame_id = "map"
            pub.publish(ev)
        assert pub.wait_for_all_acked(Duration(seconds=60))
        stdout, stderr = _finish(proc)
    finally:
        probe.close()
    assert proc.returncode == 0, stderr[-3000:]
    summary = json.loads((out / "run.json").read_text())
    assert summary["steps_done"] == sc.sim.K
    assert summary["auth"]["mode"] == "hmac-sha256-128"
    assert summary["auth"]["events_rejected"].get("forged", 0) == 2
    assert summary["auth"]["recorder_rejected"].get(proto.EVENTS, 0) == 2
    assert "dropped forged message on /usvf/events claiming sender /plant_node" in stderr
    # bit-identical to the in-process simulator
    from usv_sim.batch import simulate
    rec = simulate(sc)
    got, _ = rundecode.read_run_record(out / "bag")
    assert np.array_equal(got.X, rec.X) and np.array_equal(got.n_u, rec.n_u) and np.array_equal(got.n_r, rec.n_r)
    events = bag.BagReader(out / "bag")
    texts = [events.decode(t, d).text for _, t, _, d in events.messages([proto.EVENTS])]
    assert not any(t.startswith("forged") for t in texts)
    meta = (out / "bag" / "metadata.yaml").read_text()
    assert "hmac-sha256-128" in meta and summary["run_id"] in meta
    assert "run.key" not in {p.name for p in (out / "bag").iterdir()}
    assert oct((out / "run.key").stat().st_mode & 0o777) == "0o600"


@pytest.mark.slow
def test_foreign_clock_is_no_progress_of_the_run(tmp_path, ros_env, ros_domain):
    """/clock has no run id (rosgraph_msgs/Clock): a foreign one on the domain (a replay's stamps,
    1.7e9 s) is ignored; an interrupted run (no DONE: its steps are the monitor's /clock) reports
    the steps its own plant made, not 1.7e11."""
    import signal
    sc = load_scenario("default", ["sim.T=30.0", "metrics.ss_window=30.0"])
    out = tmp_path / "run"
    proc = usvf(["run", "default", *LONG, "--out", str(out), "--no-figures", "--isolation", "single"], ros_env)
    probe = Probe(ros_domain, "usvf_test_probe")
    try:
        k_now = _clock_k(probe, round(sc.sim.dt_ctrl * 1e9))
        pub = probe.node.create_publisher(Clock, proto.CLOCK, rc.clock_qos())
        probe.spin_until(lambda: k_now[0] >= 20 and pub.get_subscription_count() >= 2, 120.0, proc)
        foreign = Clock()
        foreign.clock.sec = 1_700_000_000
        pub.publish(foreign)
        assert pub.wait_for_all_acked(Duration(seconds=60))
        proc.send_signal(signal.SIGINT)
        stdout, stderr = _finish(proc)
    finally:
        probe.close()
    assert proc.returncode == 130, stderr[-3000:]
    summary = json.loads((out / "run.json").read_text())
    assert 20 <= summary["steps_done"] <= sc.sim.K, summary["steps_done"]


@pytest.mark.slow
def test_lockstep_forged_broadcast_is_fatal_naming_topic_and_sender(tmp_path, ros_env, ros_domain):
    sc = load_scenario("default", ["sim.T=30.0", "metrics.ss_window=30.0"])
    dt_ns = round(sc.sim.dt_ctrl * 1e9)
    out = tmp_path / "run"
    proc = usvf(["run", "default", *LONG, "--out", str(out), "--no-figures", "--isolation", "single"], ros_env)
    probe = Probe(ros_domain, "usvf_test_probe")
    try:
        k_now = _clock_k(probe, dt_ns)
        pub = probe.node.create_publisher(NeighborBroadcast, proto.broadcast_topic(2), rc.data_qos(proto.LOCKSTEP))
        probe.spin_until(lambda: k_now[0] >= 20 and pub.get_subscription_count() >= 2, 120.0, proc)
        k = k_now[0] + 2
        m = NeighborBroadcast(vessel_id=2, k=k, hand_point=True, x=1.0, y=-7.5, x_dot=1.0, y_dot=1.1)
        m.header.frame_id = "map"
        set_stamp(m.header, k, dt_ns)
        pub.publish(m)
        pub.wait_for_all_acked(Duration(seconds=60))
        stdout, stderr = _finish(proc)
    finally:
        probe.close()
    assert proc.returncode == 3, stderr[-3000:]
    assert "unauthenticated forged message on /usv2/broadcast claiming sender 2" in stderr, stderr[-3000:]
    assert "bad authentication tag" in stderr or "no run identity" in stderr


@pytest.mark.slow
def test_realtime_forgeries_and_replays_are_dropped(tmp_path, ros_env, ros_domain):
    """Realtime: forged states (plausible, 1 m off) and broadcasts, and replays of genuine older
    broadcasts, are dropped and counted; none reaches the bag; the run completes."""
    sc = load_scenario("default", ["sim.T=6.0", "metrics.ss_window=6.0"])
    dt_ns = round(sc.sim.dt_ctrl * 1e9)
    out = tmp_path / "run"
    proc = usvf(["run", "default", "--set", "sim.T=6.0", "--set", "metrics.ss_window=6.0", "--out", str(out),
                 "--no-figures", "--isolation", "single", "--mode", "realtime", "--max-missed-fraction", "1", "--stale", "100000"], ros_env)  # noqa: E501
    probe = Probe(ros_domain, "usvf_test_probe")
    genuine: list[bytes] = []
    try:
        k_now = _clock_k(probe, dt_ns)
        q = rc.data_qos(proto.REALTIME)
        probe.node.create_subscription(NeighborBroadcast, proto.broadcast_topic(4), genuine.append, q, raw=True)
        pub_state = probe.node.create_publisher(VesselState, proto.state_topic(3), q)
        pub_bc = probe.node.create_publisher(NeighborBroadcast, proto.broadcast_topic(4), q)
        probe.spin_until(lambda: k_now[0] >= 100 and len(genuine) > 50 and pub_state.get_subscription_count() >= 3
                         and pub_bc.get_subscription_count() >= 2, 120.0, proc)
        for n in range(5):
            k = k_now[0]
            s = VesselState(vessel_id=3, k=k, x=1.0, y=0.0, psi=0.8, u=1.0, v=0.0, r=0.0, x_dot=1.0, y_dot=1.0)
            s.header.frame_id = "map"
            set_stamp(s.header, k, dt_ns)
            pub_state.publish(s)
            b = NeighborBroadcast(vessel_id=4, k=k, hand_point=True, x=-19.0, y=3.0, x_dot=1.0, y_dot=1.1)
            b.header.frame_id = "map"
            set_stamp(b.header, k, dt_ns)
            pub_bc.publish(b)
            pub_bc.publish(genuine[n])  # a genuine, sealed broadcast of an older step: a replay
            probe.spin_for(0.05)
        assert pub_state.wait_for_all_acked(Duration(seconds=60))
        assert pub_bc.wait_for_all_acked(Duration(seconds=60))
        stdout, stderr = _finish(proc)
    finally:
        probe.close()
    assert proc.returncode == 0, stderr[-3000:]
    summary = json.loads((out / "run.json").read_text())
    assert summary["auth"]["recorder_rejected"].get(proto.state_topic(3), 0) == 5
    assert summary["auth"]["recorder_rejected"].get(proto.broadcast_topic(4), 0) >= 5
    reader = bag.BagReader(out / "bag")
    states = [deserialize_message(d, VesselState) for _, _, _, d in reader.messages([proto.state_topic(3)])]
    assert states and not any(s.x == 1.0 and s.psi == 0.8 for s in states)
    cmds = [deserialize_message(d, GuidanceCommand) for _, _, _, d in reader.messages([proto.command_topic(2)])]
    assert max(c.dropped for c in cmds) >= 10  # 5 forged + 5 replayed broadcasts of vessel 4
    cmds3 = [deserialize_message(d, GuidanceCommand) for _, _, _, d in reader.messages([proto.command_topic(3)])]
    assert max(c.dropped for c in cmds3) == 5
    assert all(math.isfinite(c.u_d) for c in cmds)
    log = (out / "logs" / "single_host.log").read_text(errors="replace")
    assert sum(1 for ln in log.splitlines() if "[usv2.guidance_node]" in ln and "dropped forged message on "
               "/usv4/broadcast" in ln) == 1  # WARN once
    assert any("[usv2.guidance_node]" in ln and "dropped replay message on /usv4/broadcast" in ln
               for ln in log.splitlines())


@pytest.mark.slow
def test_insecure_run_says_so_and_bad_key_file_is_exit_2(tmp_path, ros_env):
    out = tmp_path / "run"
    r = subprocess.run([executable("usv_tools", "usvf"), "run", "default", *SHORT, "--out", str(out), "--no-figures",
                        "--isolation", "single", "--insecure"], env=ros_env, capture_output=True, text=True,
                       timeout=240)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "--insecure: messages are NOT authenticated" in r.stderr
    summary = json.loads((out / "run.json").read_text())
    assert summary["auth"]["mode"].startswith("off (--insecure)")
    assert "NOT authenticated" in (out / "bag" / "metadata.yaml").read_text()
    # a node started by hand with an unusable key file: exit 2 naming the parameter
    r = subprocess.run([executable("usv_sim", "plant_node"), "--ros-args", "--params-file", str(out / "params" / "plant.yaml"),
                        "-p", f"auth_key_file:={tmp_path / 'nope.key'}"], env=ros_env, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2 and "auth_key_file" in (r.stdout + r.stderr) and "cannot read" in (r.stdout + r.stderr)


# ---- realtime health (item 4) -------------------------------------------------------------------------
@pytest.mark.slow
def test_realtime_stalled_vessel_is_reported_and_exits_5(tmp_path, ros_env, ros_domain):
    """SIGSTOP of vessel 3's host for 5 s (stale: 200 periods = 2 s): the plant reports both nodes stalled (WARN at once), the
    deadlines are measured tick to tick (no 100 % after one stall), run.json has the health, exit 5."""
    import signal

    from system_runs import children, wait_stepping
    out = tmp_path / "run"
    proc = usvf(["run", "default", "--set", "sim.T=10.0", "--set", "metrics.ss_window=10.0", "--out", str(out),
                 "--no-figures", "--isolation", "vessel", "--mode", "realtime", "--max-missed-fraction", "1",
                 "--stale", "200"],
                ros_env)
    try:
        wait_stepping(out, proc, 120)
        time.sleep(1.0)
        host = next(c for c in children(out) if c["name"] == "usv3_host")
        os.kill(host["pid"], signal.SIGSTOP)
        time.sleep(5.0)
        os.kill(host["pid"], signal.SIGCONT)
        stdout, stderr = _finish(proc)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 5, stderr[-3000:]
    assert "usvf run: WARN: /usv3/controller_node stalled: published nothing for" in stderr, stderr[-3000:]
    # the progress line names the stalled nodes while they are silent
    noted = [ln for ln in stderr.splitlines() if ln.startswith("run default") and "[stalled: " in ln]
    assert noted and "/usv3/controller_node" in noted[0], stderr[-3000:]
    assert "realtime run degraded: stalled node(s)" in stderr and "/usv3/guidance_node" in stderr
    summary = json.loads((out / "run.json").read_text())
    h = summary["realtime_health"]
    assert summary["exit_code"] == 5 and h["ticks"] >= 1000
    assert set(h["stalled"]) >= {"/usv3/controller_node", "/usv3/guidance_node"}
    assert h["stalled"]["/usv3/controller_node"] >= 3.0
    assert h["missed_fraction"] < 0.5  # tick to tick: a stall of other nodes is not a late plant
    assert (out / "metrics.json").exists()  # the degraded run still has its metrics
