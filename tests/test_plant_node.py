"""plant_node: parameters, expected graph, contacts, FATAL paths (docs/PROTOCOL.md).

The FATAL paths run the plant with the real guidance and controller nodes (system_runs.py): a
vessel whose nodes were never started, a controller that goes away in the middle of the run,
a non-finite quantized_input published into the running system.
"""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

from system_runs import run_in_process  # noqa: E402
from usv_formation_msgs.msg import QuantizedInput  # noqa: E402
from usv_runtime import ros_common as rc  # noqa: E402
from usv_core import protocol as proto  # noqa: E402

from usv_tools.params import write_params  # noqa: E402
from usv_runtime.node_runtime import stamp as stamp_of  # noqa: E402
from usv_sim.plant_node import (RECORDER_NODE, expected_graph,  # noqa: E402
                                yaw_quaternion)
from usv_core.scenario import load_scenario  # noqa: E402
from usv_runtime.install import executable  # noqa: E402

SHORT = ["sim.T=0.5", "metrics.ss_window=0.5"]


@pytest.fixture(scope="module")
def short_params(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("params")
    write_params(load_scenario("default", SHORT), d)
    return d


def test_expected_graph_follows_the_adjacency():
    sc = load_scenario("default")
    ex = {e.topic: e for e in expected_graph(sc)}
    # A row i lists whom vessel i listens to: 2 <- {1, 4}, 3 <- {1, 5}, 4 <- {2}, 5 <- {3}
    assert ex["/usv1/broadcast"].subscribers == {"/usv2/guidance_node", "/usv3/guidance_node", RECORDER_NODE}
    assert ex["/usv4/broadcast"].subscribers == {"/usv2/guidance_node", RECORDER_NODE}
    assert ex["/usv2/broadcast"].subscribers == {"/usv4/guidance_node", RECORDER_NODE}
    assert ex["/usv2/broadcast"].publishers == {"/usv2/guidance_node"}
    assert ex["/usv3/state"].subscribers == {"/usv3/guidance_node", "/usv3/controller_node", RECORDER_NODE}
    assert ex["/usv3/quantized_input"].subscribers == {"/plant_node", RECORDER_NODE}
    assert ex["/usvf/recorder_progress"].publishers == {RECORDER_NODE}
    no_rec = {e.topic: e for e in expected_graph(sc, recorder=False)}
    assert "/usvf/recorder_progress" not in no_rec
    assert no_rec["/usv1/odom"].subscribers == set()


def test_stamp_and_quaternion():
    assert (stamp_of(0, 10_000_000).sec, stamp_of(0, 10_000_000).nanosec) == (0, 0)
    s = stamp_of(12345, 10_000_000)
    assert (s.sec, s.nanosec) == (123, 450_000_000)
    x, y, z, w = yaw_quaternion(1.0)
    assert x == y == 0.0 and abs(z * z + w * w - 1.0) < 1e-15
    import math
    assert abs(2 * math.atan2(z, w) - 1.0) < 1e-15


def _plant(args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess:
    return subprocess.run([str(executable("usv_sim", "plant_node")), "--ros-args", *args], env=env, capture_output=True,
                          text=True, timeout=60)


BAD_FILE = [
    ([], "'scenario_file' (string) is required"),
    (["-p", "scenario_file:=/nonexistent/scenario.yaml"], "'scenario_file' = '/nonexistent/scenario.yaml'"),
    (["-p", "scenario_file:=''"], "'scenario_file'"),
]
BAD_PARAMS = [
    (["-p", "odom_every:=0"], "'odom_every'"),
    (["-p", "odom_every:=1.5"], "'odom_every'"),
    (["-p", "mode:=fast"], "'mode' = 'fast'"),
    (["-p", "step_timeout:=-1.0"], "'step_timeout'"),
]


def test_plant_rejects_missing_or_invalid_parameters(tmp_path, short_params, ros_env):
    """Missing/unreadable/invalid scenario_file and out-of-range parameters: exit 2 naming them."""
    bad = tmp_path / "bad.yaml"
    bad.write_text((Path(load_scenario.__code__.co_filename).parent / "scenarios" / "default.yaml").read_text()
                   .replace("R_lo: 5.0", "R_lo: 9.0"))
    scen = ["-p", f"scenario_file:={short_params / 'scenario.yaml'}"]
    cases = BAD_FILE + [(["-p", f"scenario_file:={bad}"], "apf.R_lo")] + [(scen + a, n) for a, n in BAD_PARAMS]
    for args, needle in cases:
        r = _plant(args, ros_env)
        assert r.returncode == 2, (args, r.stdout + r.stderr)
        assert needle in r.stdout + r.stderr, (args, r.stdout + r.stderr)


def test_plant_filters_contacts_by_sensing_range(tmp_path, ros_domain):
    """sensing.range = 9 m: the contacts the running plant publishes are exactly the vessels and
    obstacles within 9 m of the published state (distances computed here from the states), the
    filter both keeps and drops contacts during the run, and the run equals usv_sim.batch bitwise."""
    import numpy as np

    from usv_sim.batch import simulate
    rng = 9.0
    sc = load_scenario("default", ["sim.T=4.0", "metrics.ss_window=1.0", f"sensing.range={rng}",
                                   "obstacles=[[12.0, 1.0], [40.0, -3.0]]"])
    write_params(sc, tmp_path)
    res = run_in_process(tmp_path, ros_domain)
    assert res["code"] == 0, res["reason"]
    K, N = sc.sim.K, sc.N
    X = np.array([[res["states"][(i + 1, k)] for i in range(N)] for k in range(K + 1)])
    assert np.array_equal(X, simulate(sc).X)  # the guidance saw what the batch simulator passes
    kept = dropped = kept_obst = dropped_obst = 0
    for k in range(K):
        for i in range(N):
            ids, cx, cy, ox, oy = res["contacts"][(i + 1, k)]
            d = np.hypot(X[k, :, 0] - X[k, i, 0], X[k, :, 1] - X[k, i, 1])
            want = [j + 1 for j in range(N) if j != i and d[j] <= rng]
            assert list(ids) == want, (k, i + 1)
            assert list(cx) == [X[k, j - 1, 0] for j in ids] and list(cy) == [X[k, j - 1, 1] for j in ids]
            do = [math.hypot(o[0] - X[k, i, 0], o[1] - X[k, i, 1]) for o in sc.obstacles]
            want_o = [tuple(o) for o, dd in zip(sc.obstacles, do) if dd <= rng]
            assert list(zip(ox, oy)) == want_o, (k, i + 1)
            kept += len(ids)
            dropped += N - 1 - len(ids)
            kept_obst += len(want_o)
            dropped_obst += len(sc.obstacles) - len(want_o)
    assert kept and dropped and kept_obst and dropped_obst, (kept, dropped, kept_obst, dropped_obst)


def test_graph_timeout_names_the_missing_nodes(short_params, ros_domain):
    """Only vessels 1..4 started: the plant names vessel 5's nodes (FATAL, exit 3)."""
    res = run_in_process(short_params, ros_domain, vessels=[1, 2, 3, 4],
                         plant_args=("-p", "recorder:=false", "-p", "expected_graph_timeout:=1.5"), timeout_s=30)
    assert res["code"] == 3
    assert "graph incomplete" in res["reason"]
    assert "/usv5/guidance_node" in res["reason"] and "/usv5/controller_node" in res["reason"]
    assert "/usv4/" not in res["reason"]


def test_step_timeout_names_the_silent_controller(short_params, ros_domain):
    """usv2's controller goes away after answering k = 0..6: the plant waits at k = 7 and names it."""
    res = run_in_process(short_params, ros_domain, goes_away={"/usv2/controller_node": 7}, step_timeout=1.0,
                         timeout_s=40)
    assert res["gone"] == ["/usv2/controller_node"]
    assert res["code"] == 3
    assert "k = 7" in res["reason"] and "controller_node of usv2 did not answer" in res["reason"]
    assert "usv1" not in res["reason"]


def test_bad_input_is_fatal_naming_sender_and_step(short_params, ros_domain):
    """A non-finite quantized_input of vessel 3 at k = 4, published into the running system, is FATAL."""
    sent: list[int] = []

    def inject(nodes, probe):
        # usv3's controller answered k = 0..3 and left: the plant waits at k = 4 for vessel 3
        if sent or nodes["/plant_node"].k != 4:
            return
        pub = probe.create_publisher(QuantizedInput, proto.input_topic(3), rc.data_qos(proto.LOCKSTEP))
        m = QuantizedInput(vessel_id=3, k=4, n_u=1, n_r=-1, o_u=math.nan, o_r=0.5)
        m.header.stamp.sec, m.header.stamp.nanosec = 0, 40_000_000
        pub.publish(m)
        sent.append(4)

    res = run_in_process(short_params, ros_domain, goes_away={"/usv3/controller_node": 4}, on_spin=inject,
                         timeout_s=40)
    assert sent == [4]
    assert res["code"] == 3, res["reason"]
    assert "/usv3/controller_node" in res["reason"] and "step 4" in res["reason"]
    assert "non-finite" in res["reason"]
