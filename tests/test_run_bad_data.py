"""Bad data published into a running `usvf run` by a probe node (fresh Context, the run's domain).

* lockstep: a NeighborBroadcast on /usv4/broadcast with a NaN field, or from sender 99 (outside
  the fleet), at the current step: /usv2/guidance_node (vessel 4's only listener) reports FATAL
  naming sender and step, the run ends with 3 and the bag is closed and readable;
* realtime: NaN states on /usv3/state and out-of-fleet broadcasts on /usv4/broadcast are dropped:
  the run completes, the `dropped` counters of the affected nodes count them, no NaN reaches a
  command or an input, each node logs the drop once per sender.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from rclpy.duration import Duration  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from system_runs import Probe, children, sealed, usvf  # noqa: E402
from usv_formation_msgs.msg import (ControllerDiagnostics, GuidanceCommand, NeighborBroadcast,  # noqa: E402
                                    QuantizedInput, RunEvent, VesselState)
from usv_runtime import ros_common as rc  # noqa: E402
from usv_core import protocol as proto  # noqa: E402
from usv_runtime.node_runtime import set_stamp  # noqa: E402

from usv_tools import bag, rundecode
from usv_sim import fleet  # noqa: E402
from usv_core.scenario import load_scenario  # noqa: E402

LOCKSTEP_SHORT = ["sim.T=20.0", "metrics.ss_window=20.0"]
REALTIME_SHORT = ["sim.T=6.0", "metrics.ss_window=6.0"]
#: Bad messages of each kind the realtime probe publishes.
N_BAD = 5


def _sets(sets: list[str]) -> list[str]:
    out: list[str] = []
    for s in sets:
        out += ["--set", s]
    return out


def _clock_k(probe: Probe, dt_ns: int) -> list[int]:
    """The latest step of the plant's /clock, as a one-element list the probe keeps up to date."""
    k = [-1]

    def on_clock(m: Clock) -> None:
        k[0] = max(k[0], round((m.clock.sec * 1_000_000_000 + m.clock.nanosec) / dt_ns))

    probe.node.create_subscription(Clock, proto.CLOCK, on_clock, rc.clock_qos())
    return k


def _stop(proc) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.communicate(timeout=30)
        except Exception:  # noqa: BLE001
            proc.kill()
            proc.communicate()


# ---- lockstep: FATAL ----------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("case, isolation", [("nan_x", "vessel"), ("sender_99", "single")])
def test_lockstep_bad_broadcast_ends_the_run_naming_sender_and_step(case, isolation, tmp_path, ros_env, ros_domain):
    sc = load_scenario("default", LOCKSTEP_SHORT)
    dt_ns = round(sc.sim.dt_ctrl * 1e9)
    hand = fleet.guidance_params(sc, 3).neighbor_hand
    sender = 4 if case == "nan_x" else 99
    out = tmp_path / "run"
    proc = usvf(["run", "default", *_sets(LOCKSTEP_SHORT), "--out", str(out), "--no-figures",
                 "--isolation", isolation], ros_env)
    probe = None
    try:
        probe = Probe(ros_domain, "test_bad_data_probe")
        k_now = _clock_k(probe, dt_ns)
        # bad data from a sender that holds the run's key (authentication passes, validation does not)
        pub = sealed(probe.node.create_publisher(NeighborBroadcast, proto.broadcast_topic(4),
                                                 rc.data_qos(proto.LOCKSTEP)), out)
        # stepping, and the bad broadcast will reach /usv2/guidance_node and the recorder
        probe.spin_until(lambda: k_now[0] >= 20 and pub.get_subscription_count() >= 2, 120.0, proc)
        k = k_now[0]
        m = NeighborBroadcast(vessel_id=sender, k=k, hand_point=hand, x=math.nan if case == "nan_x" else 10.0,
                              y=-3.0, x_dot=1.0, y_dot=0.0)
        m.header.frame_id = "map"
        set_stamp(m.header, k, dt_ns)
        pub.publish(m)
        acked = pub.wait_for_all_acked(Duration(seconds=60))  # by guidance 2 and the recorder
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if probe is not None:
            probe.close()
        _stop(proc)
    assert k < sc.sim.K and acked
    assert proc.returncode == 3, stdout + stderr
    assert "FATAL from /usv2/guidance_node" in stderr, stderr
    assert f"bad data from sender {sender} on /usv4/broadcast at step {k}" in stderr, stderr
    why = "non-finite field(s) x" if case == "nan_x" else "sender id 99 on the broadcast topic of vessel 4 (outside"
    assert why in stderr, stderr
    summary = json.loads((out / "run.json").read_text())
    assert summary["exit_code"] == 3 and f"sender {sender}" in summary["failure"]
    assert 0 < summary["steps_done"] < sc.sim.K
    for c in children(out):  # nobody left behind
        with pytest.raises(ProcessLookupError):
            os.kill(c["pid"], 0)

    # the bag is closed (metadata.yaml written) and every message in it is readable; it holds the
    # bad broadcast and the FATAL event
    assert (out / "bag" / "metadata.yaml").exists()
    reader = bag.BagReader(out / "bag")
    n = sum(1 for _ in reader.messages())
    assert n > 0 and reader.lost == ()
    assert f"message_count: {n}" in (out / "bag" / "metadata.yaml").read_text()
    bcs = [reader.decode(t, d) for _, t, _, d in reader.messages([proto.broadcast_topic(4)])]
    assert any(b.vessel_id == sender and b.k == k and (math.isnan(b.x) if case == "nan_x" else b.x == 10.0)
               for b in bcs)
    events = [reader.decode(t, d) for _, t, _, d in reader.messages([proto.EVENTS])]
    assert [(e.node, e.k) for e in events if e.level == RunEvent.FATAL] == [("/usv2/guidance_node", k)]
    run = rundecode.decode_run(out / "bag")  # state 0 of every vessel is in (else it raises)
    # steps complete for every vessel: as many as had arrived (a recorder that matched a
    # vessel host late gets its history only after the FATAL had ended the run)
    assert not run.done and 0 <= run.k_last < sc.sim.K


# ---- realtime: dropped, counted, logged once -------------------------------------------------------
def _decoded(reader: bag.BagReader, topic: str, cls: type) -> list:
    return [deserialize_message(data, cls) for _, _, _, data in reader.messages([topic])]


def _nonfinite(m) -> list[str]:
    bad = []
    for name, t in m.get_fields_and_field_types().items():
        if t.startswith("double") or t.startswith("float"):
            v = getattr(m, name)
            vals = [float(x) for x in v] if "[" in t or "sequence" in t else [float(v)]
            if not all(math.isfinite(x) for x in vals):
                bad.append(name)
    return bad


@pytest.mark.slow
def test_realtime_run_drops_bad_data_counts_and_logs_it_once(tmp_path, ros_env, ros_domain):
    sc = load_scenario("default", REALTIME_SHORT)
    dt_ns = round(sc.sim.dt_ctrl * 1e9)
    hand = fleet.guidance_params(sc, 3).neighbor_hand
    out = tmp_path / "run"
    proc = usvf(["run", "default", *_sets(REALTIME_SHORT), "--out", str(out), "--no-figures",
                 "--isolation", "single", "--mode", "realtime", "--max-missed-fraction", "1", "--stale", "100000"], ros_env)
    probe = None
    sent_k: list[int] = []
    try:
        probe = Probe(ros_domain, "test_bad_data_probe")
        k_now = _clock_k(probe, dt_ns)
        q = rc.data_qos(proto.REALTIME)
        pub_state = sealed(probe.node.create_publisher(VesselState, proto.state_topic(3), q), out)
        pub_bc = sealed(probe.node.create_publisher(NeighborBroadcast, proto.broadcast_topic(4), q), out)
        # volatile: publish only once guidance 3, controller 3, guidance 2 and the recorder listen
        probe.spin_until(lambda: k_now[0] >= 100 and pub_state.get_subscription_count() >= 3
                         and pub_bc.get_subscription_count() >= 2, 120.0, proc)
        for _ in range(N_BAD):
            k = k_now[0]
            s = VesselState(vessel_id=3, k=k, x=math.nan, y=0.0, psi=0.0, u=1.0, v=0.0, r=0.0, x_dot=1.0,
                            y_dot=0.0)
            s.header.frame_id = "map"
            set_stamp(s.header, k, dt_ns)
            pub_state.publish(s)
            b = NeighborBroadcast(vessel_id=99, k=k, hand_point=hand, x=1.0, y=2.0, x_dot=0.0, y_dot=0.0)
            b.header.frame_id = "map"
            set_stamp(b.header, k, dt_ns)
            pub_bc.publish(b)
            sent_k.append(k)
            probe.spin_for(0.05)
        assert pub_state.wait_for_all_acked(Duration(seconds=60))
        assert pub_bc.wait_for_all_acked(Duration(seconds=60))
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if probe is not None:
            probe.close()
        _stop(proc)
    assert max(sent_k) < sc.sim.K - 100  # the nodes ran on for a second after the last one
    assert proc.returncode == 0, stdout + stderr
    summary = json.loads((out / "run.json").read_text())
    assert summary["exit_code"] == 0 and summary["steps_done"] == sc.sim.K
    # the realtime bag decodes to a record of all K steps (skipped steps filled, not truncated)
    run = rundecode.decode_run(out / "bag")
    assert run.k_last == sc.sim.K and not run.truncated
    assert np.isfinite(run.record.X).all() and np.isfinite(run.record.u_d).all()

    reader = bag.BagReader(out / "bag")
    dropped: dict[str, int] = {}
    for i in range(1, sc.N + 1):
        for kind, cls in (("guidance_cmd", GuidanceCommand), ("controller_diag", ControllerDiagnostics),
                          ("quantized_input", QuantizedInput)):
            msgs = _decoded(reader, f"/usv{i}/{kind}", cls)
            assert len(msgs) > sc.sim.K // 2, (i, kind, len(msgs))
            for m in msgs:  # no NaN got through to a command, a diagnostic or an input
                assert not _nonfinite(m), (i, kind, m.k, _nonfinite(m))
            if kind != "quantized_input":
                dropped[f"/usv{i}/{kind}"] = max(m.dropped for m in msgs)
    affected = {"/usv3/guidance_cmd", "/usv3/controller_diag", "/usv2/guidance_cmd"}
    for topic, d in dropped.items():
        if topic in affected:
            assert 0 < d <= N_BAD, (topic, d, dropped)
        else:
            assert d == 0, (topic, d, dropped)

    # each node logged its drops once per sender (and topic)
    log = (out / "logs" / "single_host.log").read_text(errors="replace")
    lines = [ln for ln in log.splitlines() if "dropped (logged once per sender and topic)" in ln]
    assert len(lines) == 3, lines
    for node, what in (("[usv3.guidance_node]", "bad data from sender 3 on /usv3/state"),
                       ("[usv3.controller_node]", "bad data from sender 3 on /usv3/state"),
                       ("[usv2.guidance_node]", "bad data from sender 99 on /usv4/broadcast")):
        assert sum(1 for ln in lines if node in ln and what in ln) == 1, (node, lines)
