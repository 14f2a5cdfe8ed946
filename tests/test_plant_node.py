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
from usv_guidance import ros_common as rc  # noqa: E402

from usv_sim import fleet  # noqa: E402
from usv_sim.params import write_params  # noqa: E402
from usv_sim.plant_node import (RECORDER_NODE, expected_graph, stamp_of,  # noqa: E402
                                yaw_quaternion)
from usv_sim.scenario import load_scenario  # noqa: E402

VENV_BIN = Path(sys.executable).parent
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
    return subprocess.run([str(VENV_BIN / "plant_node"), "--ros-args", *args], env=env, capture_output=True,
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


def test_contacts_are_what_batch_passes():
    """The plant's per-point filter equals fleet.in_range on the whole list (order and content)."""
    import random
    rnd = random.Random(3)
    for rng in (None, 0.0, 5.0, 20.0):
        pts = [(rnd.uniform(-20, 20), rnd.uniform(-20, 20)) for _ in range(30)]
        got = [p for p in pts if fleet.in_range(1.0, -2.0, [p], rng)]
        assert got == fleet.in_range(1.0, -2.0, pts, rng)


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
        pub = probe.create_publisher(QuantizedInput, rc.input_topic(3), rc.data_qos(rc.LOCKSTEP))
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
