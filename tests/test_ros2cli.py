"""The system under the real ROS 2 tools: ros2cli (node/topic/param/interface/run) and ros2 launch.

Needs the bundle ``../shared/ros2-tools`` installed into the venv (``install.sh .venv``, as
.ci/run does); skipped with the reason otherwise, as on a machine with neither a ROS install nor
the bundle. Every ros2 call uses the test's own domain and localhost discovery; the ros2 daemon
of that domain is stopped at the end of each test.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))

from usv_core import protocol as proto  # noqa: E402
from usv_core.scenario import load_scenario  # noqa: E402
from usv_runtime.install import executable, share_file  # noqa: E402
from usv_tools.params import write_params  # noqa: E402

ROS2 = Path(sys.executable).parent / "ros2"
pytestmark = [
    pytest.mark.ros2cli,
    pytest.mark.skipif(not ROS2.exists(), reason=f"ros2cli/launch bundle not installed ({ROS2} missing): run "
                       "../shared/ros2-tools/install.sh .venv (see its README)"),
]
MSGS = ("Contacts", "ControllerDiagnostics", "FormationReference", "GuidanceCommand", "NeighborBroadcast",
        "Obstacles", "QuantizedInput", "RunEvent", "VesselState")
SHORT = ["sim.T=2", "metrics.ss_window=1"]


def ros2(*args: str, env: dict, timeout: float = 120, check: bool = True) -> subprocess.CompletedProcess:
    r = subprocess.run([str(ROS2), *args], env=env, capture_output=True, text=True, timeout=timeout)
    if check:
        assert r.returncode == 0, (args, r.stdout, r.stderr)
    return r


@pytest.fixture
def env(ros_env: dict[str, str]):
    """The test's ROS environment; the ros2 daemon of its domain is stopped afterwards."""
    e = dict(ros_env)
    e.pop("AMENT_PREFIX_PATH", None)  # bin/ros2 defaults it to the venv
    yield e
    subprocess.run([str(ROS2), "daemon", "stop"], env=e, capture_output=True, timeout=60)


def test_interface_show_of_every_message(env: dict) -> None:
    """`ros2 interface show` prints each message's definition (as installed, from the ament index)."""
    listed = ros2("interface", "package", "usv_formation_msgs", env=env).stdout.split()
    assert sorted(listed) == sorted(f"usv_formation_msgs/msg/{m}" for m in MSGS)
    for m in MSGS:
        out = ros2("interface", "show", f"usv_formation_msgs/msg/{m}", env=env).stdout
        text = share_file("usv_formation_msgs", "msg", f"{m}.msg").read_text()
        fields = [line.split()[1] for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")
                  and len(line.split()) >= 2 and "=" not in line]
        for f in fields:
            assert f in out, (m, f, out)


def test_ros2_run_of_every_executable(env: dict, tmp_path: Path) -> None:
    """`ros2 pkg executables` lists each executable; `ros2 run` starts it (help, or exit 2 naming a missing parameter)."""
    expected = {"usv_guidance": ["guidance_node"], "usv_control": ["controller_node"], "usv_sim": ["plant_node"],
                "usv_tools": ["recorder", "usvf", "usvf_host"]}
    for pkg, exes in expected.items():
        listed = ros2("pkg", "executables", pkg, env=env).stdout.split()
        assert sorted(listed[1::2]) == sorted(exes), (pkg, listed)
    r = ros2("run", "usv_tools", "usvf", "--help", env=env)
    assert "sim" in r.stdout and "run" in r.stdout
    r = ros2("run", "usv_tools", "usvf_host", "--help", env=env)
    assert "vessel" in r.stdout
    for pkg, exe, needle in (("usv_guidance", "guidance_node", "num_vessels"),
                             ("usv_control", "controller_node", "vessel_id"),
                             ("usv_sim", "plant_node", "scenario_file"),
                             ("usv_tools", "recorder", "out")):
        r = ros2("run", pkg, exe, env=env, check=False, timeout=60)
        assert r.returncode == 2 and f"parameter {needle!r}" in r.stderr and "is required" in r.stderr, (exe, r.stderr)


@pytest.fixture
def live_fleet(env: dict, tmp_path: Path):
    """A realtime fleet (`usvf run --isolation process`, long enough to inspect) and its scenario."""
    sc = load_scenario("default", ["sim.T=600"])
    out = tmp_path / "run"
    proc = subprocess.Popen([str(executable("usv_tools", "usvf")), "run", "default", "--set", "sim.T=600",
                             "--mode", "realtime", "--isolation", "process", "--no-record", "--out", str(out)],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t_end = time.monotonic() + 120
        while not any("graph complete" in f.read_text(errors="replace") for f in (out / "logs").glob("*.log")):
            assert proc.poll() is None and time.monotonic() < t_end, proc.communicate()
            time.sleep(0.2)
        yield sc
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()


def test_node_topic_param_list_of_a_live_fleet(env: dict, live_fleet) -> None:
    """`ros2 node list`, `topic list -t`, `param list` against a running fleet: every node, topic and type."""
    sc = live_fleet
    want_nodes = {"/plant_node"} | {f"/usv{i}/{k}_node" for i in range(1, sc.N + 1) for k in ("guidance", "controller")}
    nodes = set(ros2("node", "list", "--no-daemon", "--spin-time", "5", env=env).stdout.split())
    assert want_nodes <= nodes, want_nodes - nodes
    topics = {}
    for line in ros2("topic", "list", "-t", "--no-daemon", "--spin-time", "5", env=env).stdout.splitlines():
        name, _, typ = line.partition(" ")
        topics[name] = typ.strip("[]")
    for i in range(1, sc.N + 1):
        for topic, typ in ((proto.state_topic(i), "usv_formation_msgs/msg/VesselState"),
                           (proto.contacts_topic(i), "usv_formation_msgs/msg/Contacts"),
                           (proto.odom_topic(i), "nav_msgs/msg/Odometry"),
                           (proto.broadcast_topic(i), "usv_formation_msgs/msg/NeighborBroadcast"),
                           (proto.command_topic(i), "usv_formation_msgs/msg/GuidanceCommand"),
                           (proto.input_topic(i), "usv_formation_msgs/msg/QuantizedInput"),
                           (proto.diagnostics_topic(i), "usv_formation_msgs/msg/ControllerDiagnostics")):
            assert topics.get(topic) == typ, (topic, topics.get(topic))
    for topic, typ in ((proto.CLOCK, "rosgraph_msgs/msg/Clock"),
                       (proto.REFERENCE, "usv_formation_msgs/msg/FormationReference"),
                       (proto.OBSTACLES, "usv_formation_msgs/msg/Obstacles"),
                       (proto.EVENTS, "usv_formation_msgs/msg/RunEvent")):
        assert topics.get(topic) == typ, (topic, topics.get(topic))
    # parameter services of every node, the plant's included (issue 10 item 4)
    plant = ros2("param", "list", "/plant_node", "--no-daemon", "--spin-time", "5", env=env, timeout=120).stdout
    for p in ("scenario_file", "mode", "step_timeout", "viz_rate"):
        assert p in plant.split(), plant
    g = ros2("param", "list", "/usv2/guidance_node", "--no-daemon", "--spin-time", "5", env=env).stdout.split()
    assert {"u_max", "apf.R_lo", "neighbors.vessel_id", "num_vessels"} <= set(g)
    d = ros2("param", "describe", "/usv2/guidance_node", "u_max", "apf.R_lo", "--no-daemon", "--spin-time", "5",
             env=env).stdout
    assert "[m/s]" in d and "(G9)" in d and "Min value: 0.0" in d, d


def test_launch_vessel(env: dict, tmp_path: Path) -> None:
    """`ros2 launch usv_guidance vessel.launch.py vessel:=2 params_dir:=DIR`: both nodes of vessel 2
    come up in /usv2 (they wait for the plant); Ctrl-C ends them cleanly (exit 0, no 'has died')."""
    write_params(load_scenario("default"), tmp_path / "params")
    proc = subprocess.Popen([str(ROS2), "launch", "usv_guidance", "vessel.launch.py", "vessel:=2",
                             f"params_dir:={tmp_path / 'params'}"], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        t_end = time.monotonic() + 120
        nodes: set[str] = set()
        while not {"/usv2/guidance_node", "/usv2/controller_node"} <= nodes:
            assert proc.poll() is None and time.monotonic() < t_end, proc.communicate()
            nodes = set(ros2("node", "list", "--no-daemon", "--spin-time", "3", env=env).stdout.split())
        params = ros2("param", "get", "/usv2/guidance_node", "vessel_id", "--no-daemon", "--spin-time", "5",
                      env=env).stdout
        assert "2" in params
        os.killpg(proc.pid, signal.SIGINT)
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.communicate()
    assert "has died" not in out, out
    assert out.count("process has finished cleanly") == 2, out


def test_launch_fleet_lockstep_to_its_end_equals_usvf_sim(env: dict, tmp_path: Path) -> None:
    """`ros2 launch usv_sim fleet.launch.py scenario:=default mode:=lockstep record:=true` runs to
    the end by itself; `usvf analyze` of its bag gives the metrics of `usvf sim` exactly."""
    out = tmp_path / "launch"
    r = subprocess.run([str(ROS2), "launch", "usv_sim", "fleet.launch.py", "scenario:=default", "mode:=lockstep",
                        "record:=true", f"out:={out}", f"set:={' '.join(SHORT)}"], env=env, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stdout + r.stderr
    log = r.stdout + r.stderr
    assert "has died" not in log, log
    assert log.count("process has finished cleanly") == 1 + 2 * 5 + 1, log
    usvf = str(executable("usv_tools", "usvf"))
    a = subprocess.run([usvf, "analyze", str(out / "bag"), "--out", str(tmp_path / "an"), "--no-figures"],
                       env=env, capture_output=True, text=True, timeout=300)
    assert a.returncode == 0, a.stderr
    s = subprocess.run([usvf, "sim", "default", *sum((["--set", x] for x in SHORT), []), "--out",
                        str(tmp_path / "sim"), "--no-figures"], env=env, capture_output=True, text=True, timeout=300)
    assert s.returncode == 0, s.stderr
    got = json.loads((tmp_path / "an" / "metrics.json").read_text())
    want = json.loads((tmp_path / "sim" / "metrics.json").read_text())
    for key in set(want) - {"wall_time_s", "real_time_factor"}:
        assert got[key] == want[key], key
    assert yaml.safe_load((out / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]["message_count"] > 0
