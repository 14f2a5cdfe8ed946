"""Spec §16 in the distributed system: lockstep with lossy links and node faults equals the batch
simulator bit for bit; realtime with an outage meets the §16.4 criteria (statistically).

Every node is the real one; the receiving nodes apply the link model of usv_core.comms to the lossless
transport (lockstep) or on wall-clock time (realtime)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from system_runs import run_in_process, usvf  # noqa: E402

from usv_sim.batch import simulate  # noqa: E402
from usv_tools.params import write_params  # noqa: E402
from usv_core.scenario import load_scenario  # noqa: E402

#: loss, delay with jitter, an outage, a stopped guidance node and a stopped controller node in 1.5 s
FAULTS = ["sim.T=1.5", "metrics.ss_window=0.5", "comms.seed=7", "comms.loss=0.25", "comms.delay=0.02",
          "comms.jitter=0.03", "comms.stale_after=0.05", "comms.lost_after=0.2", "comms.cmd_stale_after=0.05",
          "comms.cmd_lost_after=0.15", "comms.stop_time=0.3",
          "comms.outages=[{t0: 0.2, t1: 0.6, vessels: [3]}, {t0: 0.5, t1: 0.8, links: [[1, 2]]}]",
          "comms.node_faults=[{t0: 0.4, t1: 1.0, vessel: 4, node: guidance}, "
          "{t0: 0.9, t1: 1.2, vessel: 5, node: controller}]"]


def _positions(states: dict, N: int, K: int) -> np.ndarray:
    return np.array([[states[(i + 1, k)] for i in range(N)] for k in range(K + 1)])


def test_in_process_lockstep_with_faults_equals_batch(tmp_path, ros_domain):
    """§16.1: in lockstep every message flows and the receivers apply the model: bitwise the batch run."""
    sc = load_scenario("default", FAULTS)
    rec = simulate(sc)
    assert len(rec.link_events) > 10 and (rec.fail_state[:, :, 0] == 1).any()  # the faults do act
    assert not np.array_equal(rec.X, simulate(load_scenario("default", FAULTS[:2])).X)
    write_params(sc, tmp_path)
    res = run_in_process(tmp_path, ros_domain, build="params_files", step_timeout=120.0, timeout_s=900.0)
    assert res["code"] == 0, res["reason"]
    X = _positions(res["states"], sc.N, sc.sim.K)
    assert np.array_equal(X, rec.X)


@pytest.mark.slow
def test_realtime_outage_meets_the_section_16_4_criteria(tmp_path, ros_domain):
    """§16.4 outage row in realtime (the real nodes on wall-clock timers, in process): pairs pass and every
    follower is back within conv_thresh of its ideal-link position (held conv_hold) within 30 s after the
    outage (no obstacles: a steady formation). Statistical, not bitwise: the criteria, not the numbers."""
    from usv_core import protocol as proto
    from usv_tools.metrics import hold_start
    base = ["sim.T=45.0", "metrics.ss_window=10.0", "obstacles=[]"]
    sc = load_scenario("default", [*base, "comms.outages=[{t0: 8.0, t1: 13.0, vessels: [3]}]"])
    ideal = simulate(load_scenario("default", base))
    write_params(sc, tmp_path)
    res = run_in_process(tmp_path, ros_domain, build="params_files", mode=proto.REALTIME, timeout_s=900.0)
    assert res["code"] == 0, res["reason"]
    K = sc.sim.K
    X = np.empty((K + 1, sc.N, 6))
    for i in range(sc.N):  # a state the probe missed repeats the previous one
        last = res["states"][(i + 1, 0)]
        for k in range(K + 1):
            last = res["states"].get((i + 1, k), last)
            X[k, i] = last
    t = np.arange(K + 1) * sc.sim.dt_ctrl
    P = X[:, :, :2]
    dmin = min(np.linalg.norm(P[:, i] - P[:, j], axis=1).min() for i in range(sc.N) for j in range(i + 1, sc.N))
    assert dmin >= sc.apf.R_lo
    d = np.linalg.norm(P - ideal.X[:, :, :2], axis=2)
    for i in range(1, sc.N):
        s = hold_start(t, d[:, i] <= sc.metrics.conv_thresh, 13.0, sc.metrics.conv_hold)
        assert s is not None and s - 13.0 <= 30.0, (i + 1, s)


@pytest.mark.slow
def test_usvf_run_with_faults_bag_carries_them(tmp_path, ros_env):
    """§16 item 5: `usvf run` (single isolation, lockstep) of a faulty scenario equals usvf sim; its bag holds
    the scenario with comms and the WARN events, and its metrics (from the bag) have the same comms block."""
    from usv_tools.metrics import MetricsConfig, compute_metrics
    from usv_tools.rundecode import read_run_record
    sc = load_scenario("default", FAULTS)
    rec = simulate(sc)
    want = compute_metrics(rec, MetricsConfig.from_scenario(sc))["comms"]
    out = tmp_path / "run"
    args = ["run", "default", "--out", str(out), "--isolation", "single", "--no-figures", "--step-timeout", "300"]
    for s in FAULTS:
        args += ["--set", s]
    proc = usvf(args, ros_env)
    stdout, stderr = proc.communicate(timeout=1200)
    assert proc.returncode == 0, stdout + stderr
    got, bsc = read_run_record(out / "bag")
    assert bsc.comms == sc.comms
    assert np.array_equal(got.X, rec.X)
    assert np.array_equal(got.link_counts, rec.link_counts) and np.array_equal(got.link_max_age, rec.link_max_age)
    assert np.array_equal(got.link_events, rec.link_events)
    assert np.array_equal(got.fail_state, rec.fail_state)
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["comms"]["transitions"] == want["transitions"]
    assert metrics["comms"]["time_with_lost_neighbor"] == want["time_with_lost_neighbor"]


#: Two short cases for `usvf faults --mode lockstep|realtime` (loss, delay, jitter, an outage; a stopped guidance node).
SHORT_CASES = """cases:
  - {name: lossy, comms: {seed: 7, loss: 0.25, delay: 0.02, jitter: 0.03, stale_after: 0.05, lost_after: 0.2,
                          outages: [{t0: 0.2, t1: 0.6, vessels: [3]}]},
     check: {criteria: [pairs], rejoin_ideal: {t1: 0.6, within: 0.8}}}
  - {name: guidance4, comms: {cmd_stale_after: 0.05, cmd_lost_after: 0.15,
                              node_faults: [{t0: 0.4, t1: 1.0, vessel: 4, node: guidance}]},
     check: {criteria: [pairs], rest: {vessel: 4, t0: 0.4, t1: 1.0}}}
"""


def _faults(args: list[str], env: dict, timeout: float = 1200) -> str:
    proc = usvf(["faults", "default", "--set", "sim.T=1.5", "--set", "metrics.ss_window=0.5", *args], env)
    stdout, stderr = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, stdout + stderr
    return stderr


def test_usvf_faults_lockstep_equals_sim(tmp_path, ros_env):
    """`usvf faults --mode lockstep`: every case a real distributed `usvf run` (its own domain, one after the
    other); the table, every run's metrics (but its wall time) and time series equal --mode sim bit for bit."""
    cases = tmp_path / "cases.yaml"
    cases.write_text(SHORT_CASES)
    _faults(["--cases", str(cases), "--out", str(tmp_path / "sim")], ros_env)
    err = _faults(["--cases", str(cases), "--out", str(tmp_path / "ls"), "--mode", "lockstep", "--isolation", "vessel"],
                  ros_env)
    assert "faults 3/3: guidance4 done" in err and "lossy: 100 % (150/150)" in err  # progress on stderr
    a, b = (json.loads((tmp_path / d / "faults.json").read_text()) for d in ("sim", "ls"))
    assert b["mode"] == "lockstep" and [r["run_code"] for r in b["cases"]] == [0, 0, 0]
    for ra, rb in zip(a["cases"], b["cases"], strict=True):
        rb = {k: v for k, v in rb.items() if k not in ("run_code", "run_message")}
        assert ra == rb
    assert (tmp_path / "ls" / "faults.md").read_text().split("\n", 1)[1] == (
        tmp_path / "sim" / "faults.md").read_text().split("\n", 1)[1]
    for n in ("ideal", "lossy", "guidance4"):
        ma, mb = (json.loads((tmp_path / d / "runs" / n / "metrics.json").read_text()) for d in ("sim", "ls"))
        for m in (ma, mb):
            del m["wall_time_s"], m["real_time_factor"]
        assert ma == mb, n
        with np.load(tmp_path / "sim" / "runs" / n / "timeseries.npz") as A, \
                np.load(tmp_path / "ls" / "runs" / n / "timeseries.npz") as B:
            assert np.array_equal(A["X"], B["X"]) and np.array_equal(A["t"], B["t"])
        assert (tmp_path / "ls" / "runs" / n / "bag").is_dir()  # kept for usvf analyze / compare


@pytest.mark.slow
def test_usvf_faults_realtime_outage_meets_the_criteria(tmp_path, ros_env):
    """`usvf faults --mode realtime` of the outage row (no obstacles, a steady formation): judged by the §16.4
    criteria against the batch simulation of the ideal run, not by exact numbers."""
    cases = tmp_path / "cases.yaml"
    cases.write_text("cases:\n  - {name: outage3, comms: {outages: [{t0: 8.0, t1: 13.0, vessels: [3]}]},\n"
                     "     check: {criteria: [pairs], rejoin_ideal: {t1: 13.0, within: 30.0}}}\n")
    proc = usvf(["faults", "default", "--set", "sim.T=45.0", "--set", "metrics.ss_window=10.0", "--set", "obstacles=[]",
                 "--cases", str(cases), "--out", str(tmp_path / "rt"), "--mode", "realtime", "--isolation", "vessel"],
                ros_env)
    stdout, stderr = proc.communicate(timeout=900)
    assert proc.returncode == 0, stdout + stderr
    rows = {r["name"]: r for r in json.loads((tmp_path / "rt" / "faults.json").read_text())["cases"]}
    row = rows["outage3"]
    assert row["detection_latency_max"] is not None  # the outage was seen
    if row.get("not_judged"):
        # on a busy machine the realtime run itself may be degraded (a node stalled, deadlines missed):
        # the case is then reported, not judged, and says why (the verdict is about the fault handling)
        assert row["run_code"] == 5 and "realtime run degraded" in row["not_judged"] and row["pass"] is None, row
        assert "NOT JUDGED (realtime run degraded)" in (tmp_path / "rt" / "faults.md").read_text()
    else:
        assert row["pass"], row["checks"]
