"""What README.md promises, each checked as a user would see it.

* ``usvf run`` writes ``DIR/timeseries.npz`` (equal to ``usvf sim``'s) and ``DIR/figures/``,
  ``DIR/params/`` (the files ``usvf params`` writes), ``run.json`` with CPU and peak RSS per
  process and the plant's own wall clock of the stepping phase, and runs every process in the
  domain of ``--domain-id``;
* ``--step-timeout`` reaches every node: a vessel that stops answering ends the run after it;
* odometry at 10 Hz of sim time, display topics at ``viz_rate`` (0 = off) leaving the run unchanged;
* all 16 ablation verdicts of spec §13.3 match;
* ``./setup.sh`` a second time changes nothing; ``./test.sh`` fails when it collects no test.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.signals import SignalHandlerOptions

sys.path.insert(0, str(Path(__file__).resolve().parent))

from nav_msgs.msg import Odometry, Path as PathMsg  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from system_runs import Probe, children, run_in_process, usvf, wait_stepping  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from usv_core import protocol as proto  # noqa: E402
from usv_core.scenario import load_scenario  # noqa: E402
from usv_runtime import ros_common as rc  # noqa: E402
from usv_sim.batch import simulate  # noqa: E402
from usv_tools import bag, cdr  # noqa: E402
from usv_tools.ablation import ABLATIONS, run_ablation  # noqa: E402
from usv_tools.figures import FIGURE_NAMES  # noqa: E402
from usv_tools.orchestrator import DONE_TEXT, Monitor, Orchestrator, plan_children  # noqa: E402
from usv_tools.params import write_params  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SHORT = ["sim.T=2.0", "metrics.ss_window=1.0"]


def _sets(sets: list[str]) -> list[str]:
    return [a for s in sets for a in ("--set", s)]


def _other_domain(d: int) -> int:
    """Another domain of this test run's range (USVF_TEST_DOMAIN_SPAN), not ``d``."""
    base = int(os.environ.get("USVF_TEST_DOMAIN_BASE", os.environ.get("ROS_DOMAIN_ID", "0")))
    span = int(os.environ.get("USVF_TEST_DOMAIN_SPAN", "9"))
    return base + 1 + ((d - base) % span)


# ---- usvf run: results, params, run.json, --domain-id -----------------------------------------------
@pytest.mark.slow
def test_usvf_run_writes_results_params_and_run_json_in_its_domain(tmp_path, ros_env, ros_domain):
    sc = load_scenario("default", SHORT)
    env = dict(ros_env, ROS_DOMAIN_ID=str(_other_domain(ros_domain)))  # --domain-id must win over this
    out = tmp_path / "run"
    proc = usvf(["run", "default", *_sets(SHORT), "--out", str(out), "--isolation", "single",
                 "--domain-id", str(ros_domain)], env)
    on_run, on_env = Probe(ros_domain, "readme_probe_run"), Probe(int(env["ROS_DOMAIN_ID"]), "readme_probe_env")
    ticks = {"run": 0, "env": 0}
    try:
        for name, pr in (("run", on_run), ("env", on_env)):
            pr.node.create_subscription(Clock, proto.CLOCK, lambda _m, n=name: ticks.__setitem__(n, ticks[n] + 1),
                                        rc.clock_qos())
        while proc.poll() is None:
            on_run.spin_for(0.1)
            on_env.spin_for(0.02)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        on_run.close()
        on_env.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stdout + stderr
    assert ticks["run"] > 0 and ticks["env"] == 0, ticks

    # timeseries.npz equals usvf sim's; every figure
    with np.load(out / "timeseries.npz") as ts:
        assert np.array_equal(ts["X"], simulate(sc).X)
        assert "pair_dist" in ts and "obst_dist" in ts
    assert sorted(p.name for p in (out / "figures").glob("*.png")) == sorted(FIGURE_NAMES)
    assert json.loads((out / "metrics.json").read_text())["K"] == sc.sim.K

    # DIR/params/ is what `usvf params` writes
    ref = tmp_path / "params"
    write_params(sc, ref)
    got = sorted(p.name for p in (out / "params").iterdir())
    assert got == sorted(p.name for p in ref.iterdir())
    for name in got:
        if name != "plant.yaml":  # names its own scenario.yaml by absolute path
            assert (out / "params" / name).read_bytes() == (ref / name).read_bytes(), name
    assert str((out / "params" / "scenario.yaml").resolve()) in (out / "params" / "plant.yaml").read_text()

    # run.json: CPU and peak RSS per process, the plant's own clock of the stepping phase
    s = json.loads((out / "run.json").read_text())
    assert s["exit_code"] == 0 and s["steps_done"] == sc.sim.K
    (p,) = s["processes"].values()
    assert p["cpu_s"] > 0 and 20 < p["max_rss_mb"] < 4096
    assert s["cpu_children_s"] == p["cpu_s"] and s["cpu_per_step_ms"] > 0
    assert s["sum_peak_rss_mb"] > s["peak_rss_mb_max_child"] == p["max_rss_mb"]
    log_text = Path(children(out)[0]["log"]).read_text()
    (wall,) = {float(m.group("wall")) for m in DONE_TEXT.finditer(log_text)}
    assert s["wall_steps_clock"] == "plant" and s["wall_steps_s"] == wall
    assert s["real_time_factor"] == pytest.approx(sc.sim.T / wall)
    assert s["drain"]["idle"] and s["messages_per_step"] > 0

    # the same figure when the DONE event was not heard: from the plant's log (a monitor that heard nothing)
    orch = Orchestrator(sc, out, isolation="single")
    orch.children = plan_children(sc, out / "params", out / "logs", isolation="single", mode="lockstep",
                                  step_timeout=None)
    ctx = Context()
    rclpy.init(context=ctx, domain_id=_other_domain(ros_domain), signal_handler_options=SignalHandlerOptions.NO)
    try:
        deaf = Monitor(ctx, round(sc.sim.dt_ctrl * 1e9))
        assert deaf.done is None and orch.plant_clock(deaf) == (wall, [])
        deaf.node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)

    # odometry at 10 Hz of sim time (every 10th control step), in the bag
    ks = [k for k, _ in _stamps(out / "bag", "/usv1/odom")]
    assert ks == list(range(0, sc.sim.K + 1, 10))


def _stamps(bagdir: Path, topic: str) -> list[tuple[int, int]]:
    """(k, log time) of each message on ``topic``, k = round(stamp / dt)."""
    return [(round(cdr.header_stamp_ns(data) / 10_000_000), log_ns)
            for _, _, log_ns, data in bag.BagReader(bagdir).messages([topic])]


# ---- --step-timeout end to end ------------------------------------------------------------------
def _run_and_stop(tmp_path: Path, ros_env: dict, isolation: str, victim_name: str, settle: float = 0.0):
    """A 60 s lockstep run (--step-timeout 2) whose child ``victim_name`` is stopped (SIGSTOP) once it
    steps: (process, stdout, stderr, out dir); the victim is continued and the run killed if left over."""
    out = tmp_path / "run"
    proc = usvf(["run", "default", "--set", "sim.T=60.0", "--set", "metrics.ss_window=1.0", "--out", str(out),
                 "--no-figures", "--isolation", isolation, "--step-timeout", "2"], ros_env)
    victim = None
    try:
        wait_stepping(out, proc)
        time.sleep(settle)
        victim = next(c for c in children(out) if c["name"] == victim_name)
        os.kill(victim["pid"], signal.SIGSTOP)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if victim is not None:
            try:
                os.kill(victim["pid"], signal.SIGCONT)
            except ProcessLookupError:
                pass
        if proc.poll() is None:
            proc.kill()
    return proc, stdout, stderr, out


@pytest.mark.slow
def test_step_timeout_reaches_the_nodes(tmp_path, ros_env):
    """A vessel host stopped (SIGSTOP) in the middle of the run: FATAL after --step-timeout 2 s."""
    proc, stdout, stderr, out = _run_and_stop(tmp_path, ros_env, "vessel", "usv3_host")
    assert proc.returncode == 3, stdout + stderr
    # whichever node waits first for what vessel 3 no longer sends (the plant for its input, a
    # listener for its broadcast, or a node downstream of that) reports, with the 2 s it was given
    why = re.search(r"after 2 s from vessel\(s\) 3|step_timeout: waited [0-9.]+ s \(> 2 s\) at step \d+", stderr)
    assert why, stderr
    s = json.loads((out / "run.json").read_text())
    assert s["exit_code"] == 3 and s["steps_done"] < 6000  # (the monitor may not have matched /clock: 0)


def test_stopped_plant_fails_the_lockstep_run(tmp_path, ros_env):
    """The plant stopped (SIGSTOP) in the middle of the run: the run ends, failed, naming the cause.
    Stopped between two steps, no node has begun a step, so none times out: `usvf run` fails (exit 1)
    after three step timeouts without a step, naming the stopped process (it used to wait forever).
    Stopped while it published a step, a node waiting for the rest of it reports first (FATAL, exit 3)."""
    proc, stdout, stderr, out = _run_and_stop(tmp_path, ros_env, "process", "plant", settle=1.0)
    assert proc.returncode in (1, 3), stdout + stderr
    if proc.returncode == 1:
        assert re.search(r"no lockstep step for \d+ s \(> 6 s\) after k = \d+", stderr), stderr
        assert "stopped: plant_node" in stderr, stderr
    else:
        assert re.search(r"step_timeout: waited [0-9.]+ s \(> 2 s\) at step \d+", stderr), stderr
    s = json.loads((out / "run.json").read_text())
    assert s["exit_code"] == proc.returncode and s["steps_done"] < 6000


# ---- odometry and display topics of the plant --------------------------------------------------------
@pytest.mark.parametrize("viz_rate", [0.0, 2.0])
def test_odometry_10_hz_and_viz_rate(viz_rate, tmp_path, ros_domain):
    """odom every 10 steps; /usv<i>/path and /usvf/markers every 50 steps at 2 Hz, none at 0; same run."""
    sc = load_scenario("default", SHORT)
    write_params(sc, tmp_path)
    watch = {"/usv1/odom": Odometry, "/usv3/odom": Odometry, "/usv2/path": PathMsg, proto.MARKERS: MarkerArray}
    res = run_in_process(tmp_path, ros_domain, plant_args=("-p", "recorder:=false", "-p", f"viz_rate:={viz_rate}"),
                         watch=watch)
    assert res["code"] == 0, res["reason"]
    K, dt_ns = sc.sim.K, round(sc.sim.dt_ctrl * 1e9)
    w = res["watched"]
    for t in ("/usv1/odom", "/usv3/odom"):
        assert sorted(w[t]) == [k * dt_ns for k in range(0, K + 1, 10)], t
    display = [k * dt_ns for k in range(0, K + 1, 50)] if viz_rate else []
    assert sorted(w["/usv2/path"]) == display and sorted(w[proto.MARKERS]) == display
    X = np.array([[res["states"][(i + 1, k)] for i in range(sc.N)] for k in range(K + 1)])
    assert np.array_equal(X, simulate(sc).X)


# ---- ablation verdicts ----------------------------------------------------------------------------------
@pytest.mark.slow
def test_all_16_ablation_verdicts_match_the_spec(tmp_path):
    import io
    table = run_ablation("default", tmp_path, jobs=2, stream=io.StringIO())
    assert len(table) == len(ABLATIONS) == 16
    assert [r["name"] for r in table if not r["verdict_match"]] == []


# ---- setup.sh and test.sh -----------------------------------------------------------------------------
@pytest.mark.slow
def test_setup_sh_second_run_changes_nothing():
    venv = ROOT / ".venv"
    before = {p: p.stat().st_mtime_ns for p in (venv / ".usvf-setup").iterdir()}
    r = subprocess.run(["./setup.sh"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    text = r.stdout + r.stderr
    for what in ("requirements up to date", "usv_formation_msgs up to date", "editable python packages up to date"):
        assert what in text, text
    assert {p: p.stat().st_mtime_ns for p in (venv / ".usvf-setup").iterdir()} == before


def test_test_sh_fails_when_no_test_is_collected():
    r = subprocess.run(["./test.sh", "tests/test_msgs.py", "-k", "no_such_test_anywhere"], cwd=ROOT,
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "collected no tests" in r.stderr
