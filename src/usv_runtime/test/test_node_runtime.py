"""The one node runtime: every node and host runs on it; exits, parameters, descriptors, SIGINT.

Real nodes (PlantNode, GuidanceNode, ControllerNode) on a fresh Context per test, and the node
executables as processes (exit codes as a user or ``ros2 launch`` sees them).
"""

from __future__ import annotations

import ast
import math
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest
import yaml

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("usv_formation_msgs.msg")

from rclpy.context import Context  # noqa: E402
from rclpy.signals import SignalHandlerOptions  # noqa: E402

from usv_control.controller_node import PARAM_DOCS as CONTROLLER_DOCS  # noqa: E402
from usv_control.controller_node import ControllerNode  # noqa: E402
from usv_control.smc import ControllerParams  # noqa: E402
from usv_core.paramcodec import parameter_types  # noqa: E402
from usv_core.protocol import ExitCode  # noqa: E402
from usv_core.scenario import load_scenario  # noqa: E402
from usv_guidance.guidance import GuidanceParams  # noqa: E402
from usv_guidance.guidance_node import PARAM_DOCS as GUIDANCE_DOCS  # noqa: E402
from usv_guidance.guidance_node import GuidanceNode  # noqa: E402
from usv_runtime.install import executable  # noqa: E402
from usv_runtime.node_runtime import RuntimeNode, make_executor, spin_until_exit  # noqa: E402
from usv_runtime.ros_common import ParameterError  # noqa: E402
from usv_sim.plant_node import PlantNode  # noqa: E402
from usv_tools import hosts  # noqa: E402
from usv_tools.params import write_params  # noqa: E402

SRC = Path(__file__).resolve().parents[2]


@pytest.fixture
def params_dir(tmp_path: Path) -> Path:
    write_params(load_scenario("default", ["sim.T=0.2", "metrics.ss_window=0.2"]), tmp_path)
    return tmp_path


@pytest.fixture
def ctx(ros_domain: int):
    c = Context()
    rclpy.init(context=c, domain_id=ros_domain, signal_handler_options=SignalHandlerOptions.NO)
    yield c
    rclpy.try_shutdown(context=c)


# ---- one runtime -------------------------------------------------------------------------------
def test_every_node_and_host_is_a_runtime_node() -> None:
    """The plant, guidance, controller nodes and the hosts' watcher share one base class."""
    for cls in (PlantNode, GuidanceNode, ControllerNode, hosts.HostWatcher):
        assert issubclass(cls, RuntimeNode), cls


def _defs(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    return {n.name for n in tree.body if isinstance(n, (ast.FunctionDef, ast.ClassDef))} | {
        t.id for n in tree.body if isinstance(n, ast.Assign) for t in n.targets if isinstance(t, ast.Name)}


def test_no_second_runtime_in_the_nodes_and_hosts() -> None:
    """No module but node_runtime defines an executor factory, a spin loop, exit codes, a guard or a stamp helper."""
    runtime_names = {"make_executor", "spin_until_exit", "spin_nodes", "spin_host", "run_main", "stamp", "stamp_of",
                     "_guarded", "EXIT_OK", "EXIT_ERROR", "EXIT_PARAMS", "EXIT_FATAL", "EXIT_INTERRUPTED",
                     "wait_all_acked"}
    for rel in ("usv_sim/usv_sim/plant_node.py", "usv_tools/usv_tools/hosts.py",
                "usv_guidance/usv_guidance/guidance_node.py", "usv_control/usv_control/controller_node.py"):
        dup = _defs(SRC / rel) & runtime_names
        assert not dup, f"{rel} defines {sorted(dup)} (usv_runtime.node_runtime has them)"


def test_no_private_name_used_across_modules() -> None:
    """No module of the packages imports a private name of another module or reads ``module._name``."""
    bad: list[str] = []
    for f in sorted(SRC.glob("*/*/*.py")):
        tree = ast.parse(f.read_text())
        aliases = {a.asname or a.name for n in ast.walk(tree) if isinstance(n, (ast.Import, ast.ImportFrom))
                   for a in n.names if not (isinstance(n, ast.ImportFrom) and n.level == 0
                                            and n.module == "__future__")}
        for n in ast.walk(tree):
            if isinstance(n, ast.ImportFrom) and n.module != "__future__":
                bad += [f"{f.relative_to(SRC)}: from {n.module} import {a.name}" for a in n.names
                        if a.name.startswith("_") and not a.name.startswith("__")]
            elif (isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name) and n.value.id in aliases
                  and n.attr.startswith("_") and not n.attr.startswith("__")
                  and n.value.id not in ("sys", "os", "rclpy", "_rclpy")):
                bad.append(f"{f.relative_to(SRC)}: {n.value.id}.{n.attr}")
    mine = [b for b in bad if b.split(":")[0] in {
        "usv_sim/plant_node.py", "usv_tools/hosts.py", "usv_guidance/guidance_node.py",
        "usv_control/controller_node.py", "usv_runtime/node_runtime.py", "usv_runtime/ros_common.py",
        "usv_runtime/lockstep.py", "usv_runtime/install.py"}]
    assert not mine, mine


def test_spin_until_exit_returns_how_a_node_finished(ctx: Context, params_dir: Path) -> None:
    """A node that finishes (here: the plant's graph timeout, FATAL) ends the spin with its exit code and reason."""
    plant = hosts.plant_node(params_dir, context=ctx, mode="lockstep", step_timeout=None,
                             plant_args=["-p", "expected_graph_timeout:=0.3"])
    ex = make_executor("events", ctx)
    ex.add_node(plant)
    try:
        assert spin_until_exit(ex, [plant], timeout_sec=0.05) is None or plant.exit_code is not None
        end = spin_until_exit(ex, [plant], timeout_sec=30.0)
        assert end is not None and end.code == ExitCode.FATAL and end.node is plant
        assert "graph incomplete" in end.reason and "/usv1/guidance_node" in end.reason
    finally:
        ex.shutdown()
        plant.destroy_node()


# ---- parameters (issue 10 item 6) ---------------------------------------------------------------
@pytest.mark.parametrize("cls, params_cls, docs", [(GuidanceNode, GuidanceParams, GUIDANCE_DOCS),
                                                   (ControllerNode, ControllerParams, CONTROLLER_DOCS)])
def test_law_parameters_have_unit_meaning_and_range(ctx: Context, params_dir: Path, cls, params_cls, docs) -> None:
    """Every law parameter is described (no 'field' placeholder); numbers with a bound carry a range
    that holds the scenario's value; the unit is in the description."""
    kind = "guidance" if cls is GuidanceNode else "controller"
    node = cls(context=ctx, use_global_arguments=False,
               cli_args=hosts.node_cli_args(params_dir / f"usv2_{kind}.yaml", namespace="/usv2",
                                            extra=["-p", "num_vessels:=5"]))
    try:
        names = parameter_types(params_cls)
        assert set(names) == set(docs), set(names) ^ set(docs)
        descs = dict(zip(names, node.describe_parameters(list(names))))
        for name, d in descs.items():
            assert d.description == docs[name].text() and not d.description.endswith(f"field {name}"), name
            if docs[name].unit:
                assert f"[{docs[name].unit}]" in d.description
            if names[name] == "double" and docs[name].lo is not None:
                (rng,) = d.floating_point_range
                value = node.get_parameter(name).value
                assert rng.from_value == docs[name].lo and rng.from_value <= value <= rng.to_value, name
        if cls is GuidanceNode:
            assert "[m/s]" in descs["u_max"].description and "(G9)" in descs["u_max"].description
            (r,) = descs["apf.R_lo"].floating_point_range
            assert r.from_value == 0.0 and math.isinf(r.to_value)
        else:
            (r,) = descs["surge.tau_max"].floating_point_range
            assert r.from_value == -1.0 and "unlimited" in descs["surge.tau_max"].description
    finally:
        node.destroy_node()


def test_every_missing_parameter_is_named_at_once(ctx: Context, params_dir: Path, tmp_path: Path) -> None:
    """A params file without u_max, r_max and apf.R_lo: one ParameterError names all three, in one wording."""
    f = params_dir / "usv2_guidance.yaml"
    doc = yaml.safe_load(f.read_text())
    p = doc["/usv2/guidance_node"]["ros__parameters"]
    del p["u_max"], p["r_max"], p["apf"]["R_lo"]
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(doc))
    with pytest.raises(ParameterError) as err:
        GuidanceNode(context=ctx, use_global_arguments=False,
                     cli_args=hosts.node_cli_args(bad, namespace="/usv2", extra=["-p", "num_vessels:=5"]))
    text = str(err.value)
    for name in ("u_max", "r_max", "apf.R_lo"):
        assert f"parameter {name!r} (double) is required" in text, text
    assert "3 missing" in text


def test_a_refused_value_names_the_parameter_and_range(ctx: Context, params_dir: Path) -> None:
    """An out-of-range law parameter is refused by its descriptor's range, naming it."""
    with pytest.raises(ParameterError) as err:
        ControllerNode(context=ctx, use_global_arguments=False,
                       cli_args=hosts.node_cli_args(params_dir / "usv2_controller.yaml", namespace="/usv2",
                                                    extra=["-p", "surge.o:=-0.5"]))
    assert "'surge.o'" in str(err.value) and "refused" in str(err.value)


# ---- SIGINT (issue 10 item 5) ---------------------------------------------------------------------
@pytest.mark.parametrize("package, exe, args", [
    ("usv_guidance", "guidance_node", ["-r", "__ns:=/usv2", "--params-file", "{d}/usv2_guidance.yaml"]),
    ("usv_control", "controller_node", ["-r", "__ns:=/usv2", "--params-file", "{d}/usv2_controller.yaml"]),
    ("usv_sim", "plant_node", ["--params-file", "{d}/plant.yaml"]),
])
def test_sigint_ends_a_node_with_exit_0(params_dir: Path, ros_env: dict[str, str], package: str, exe: str,
                                        args: list[str]) -> None:
    """A running node stopped by SIGINT (Ctrl-C, ``ros2 launch`` at its end) exits 0, without a traceback."""
    cmd = [str(executable(package, exe)), "--ros-args", *[a.format(d=params_dir) for a in args]]
    proc = subprocess.Popen(cmd, env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True)
    reader.start()
    try:
        # configured and spinning: the node has logged its set-up line (then it waits for inputs / the graph)
        t_end = time.monotonic() + 120
        while not any(" lockstep" in line for line in lines):
            assert proc.poll() is None and time.monotonic() < t_end, "".join(lines)
            time.sleep(0.05)
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
        reader.join(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    out = "".join(lines)
    assert proc.returncode == 0, out
    assert "Traceback" not in out, out
