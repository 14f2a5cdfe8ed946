"""Runs of the whole system for the tests: in-process with the real nodes, and ``usvf run`` children.

Every node is the real one (``usv_sim.plant_node.PlantNode``, ``usv_guidance.guidance_node.GuidanceNode``,
``usv_control.controller_node.ControllerNode``); faults are real situations: a node that is not
started, a node that goes away in the middle of a run, bad data published into the running system.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from usv_control.controller_node import ControllerNode
from usv_control.smc import ControllerParams
from usv_formation_msgs.msg import VesselState
from usv_guidance import ros_common as rc
from usv_guidance.guidance import GuidanceParams
from usv_guidance.guidance_node import GuidanceNode
from usv_guidance.node_runtime import to_parameters

from usv_sim import hosts
from usv_sim.params import controller_node_parameters, guidance_node_parameters
from usv_sim.scenario import load_scenario

VENV_BIN = Path(sys.executable).parent
#: How the in-process runs build the guidance and controller nodes.
BUILDS = ("params_files", "overrides")


def vessel_nodes(i: int, params_dir: Path, *, build: str, context: Context, mode: str,
                 step_timeout: float) -> list[Node]:
    """The real GuidanceNode and ControllerNode of vessel i (1-based).

    ``params_files``: ``--params-file`` cli_args as the vessel and single hosts build them
    (``usv_sim.hosts.vessel_nodes``); ``overrides``: ``parameter_overrides`` from
    ``usv_sim.params.*_node_parameters`` via ``usv_guidance.node_runtime.to_parameters``.
    """
    if build == "params_files":
        return hosts.vessel_nodes(i, params_dir, context=context, mode=mode, step_timeout=step_timeout)
    if build != "overrides":
        raise ValueError(f"build: one of {BUILDS}, got {build!r}")
    sc = load_scenario(str(params_dir / "scenario.yaml"))
    node_settings = {"mode": mode, "step_timeout": float(step_timeout)}  # no use_sim_time, as hosts.node_cli_args
    out: list[Node] = []
    for cls, flat, dc in ((GuidanceNode, guidance_node_parameters(sc, i - 1), GuidanceParams),
                          (ControllerNode, controller_node_parameters(sc, i - 1), ControllerParams)):
        # empty arrays (vessel 1 has no neighbours) are left out, as usvf params leaves them out:
        # rclpy's declare_parameter re-infers an override's type from its value, and [] gives
        # BYTE_ARRAY, refused for an INTEGER_ARRAY parameter; undeclared, they decode as empty
        flat = {k: v for k, v in flat.items() if not (isinstance(v, (list, tuple)) and len(v) == 0)}
        out.append(cls(context=context, namespace=rc.ns(i), use_global_arguments=False,
                       parameter_overrides=to_parameters({**flat, **node_settings}, [dc])))
    return out


def run_in_process(params_dir: Path, domain_id: int, *, build: str = "params_files", executor: str = "events",
                   plant_args: tuple[str, ...] = ("-p", "recorder:=false"), step_timeout: float = 20.0,
                   timeout_s: float = 120.0, vessels: Any = None, goes_away: dict[str, int] | None = None,
                   on_spin: Callable[[dict[str, Node], Node], None] | None = None) -> dict[str, Any]:
    """The plant and the real guidance and controller nodes of ``vessels`` (default: all) on a fresh Context.

    ``goes_away``: {fully qualified node name: n}: that node is spun (on an executor of its own)
    until it has computed n steps (k = 0..n-1), then it is destroyed: it leaves the graph
    without answering step n. ``on_spin(nodes, probe)`` is called between spins (``nodes`` by
    fully qualified name, ``probe`` a node of the test on the same Context, e.g. to publish).

    Returns {"code", "reason", "states": {(vessel, k): (x, y, psi, u, v, r)}, "wall", "cpu", "nodes", "gone"}.
    """
    params_dir = Path(params_dir)
    goes_away = dict(goes_away or {})
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
    nodes: list[Node] = []
    try:
        nodes.append(hosts.plant_node(params_dir, plant_args=list(plant_args), context=ctx, mode=rc.LOCKSTEP,
                                      step_timeout=step_timeout))
        N = hosts.num_vessels(params_dir)
        for i in (vessels or range(1, N + 1)):
            nodes += vessel_nodes(i, params_dir, build=build, context=ctx, mode=rc.LOCKSTEP,
                                  step_timeout=step_timeout)
        by_name = {n.get_fully_qualified_name(): n for n in nodes}
        assert set(goes_away) <= set(by_name), (goes_away, sorted(by_name))
        probe = Node("usvf_test_probe", context=ctx, start_parameter_services=False)
        states: dict[tuple[int, int], tuple[float, ...]] = {}

        def keep(m: VesselState) -> None:
            states[(m.vessel_id, m.k)] = (m.x, m.y, m.psi, m.u, m.v, m.r)

        for i in range(1, N + 1):
            probe.create_subscription(VesselState, rc.state_topic(i), keep, rc.data_qos(rc.LOCKSTEP))
        ex = hosts.make_executor(executor, ctx)
        leaving = {f: by_name[f] for f in goes_away}
        main = [n for n in nodes if n not in leaving.values()]
        for n in (*main, probe):
            ex.add_node(n)
        ex_leaving = hosts.make_executor(executor, ctx) if leaving else None
        for n in leaving.values():
            ex_leaving.add_node(n)
        gone: list[str] = []
        t0, c0 = time.monotonic(), time.process_time()

        def stop() -> bool:
            # one executor of their own: a leaving node computes exactly its n steps (nothing of
            # the main executor runs meanwhile, so step n cannot have begun when it is checked)
            for _ in range(20):
                for name in [f for f, n in leaving.items() if n.steps >= goes_away[f]]:
                    n = leaving.pop(name)
                    ex_leaving.remove_node(n)
                    n.destroy_node()
                    gone.append(name)
                if not leaving:
                    break
                ex_leaving.spin_once(timeout_sec=0.0)
            if on_spin is not None:
                on_spin(by_name, probe)
            return time.monotonic() - t0 > timeout_s

        code, reason = hosts.spin_host(ex, main, context=ctx, stop=stop, poll_s=0.02 if leaving else 0.1)
        # let the probe take the last states
        t_end = time.monotonic() + 0.5
        while time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.05)
        return {"code": code, "reason": reason, "states": states, "wall": time.monotonic() - t0,
                "cpu": time.process_time() - c0, "nodes": nodes, "gone": gone}
    finally:
        for n in nodes:
            try:
                n.destroy_node()
            except Exception:  # noqa: BLE001 - already destroyed (a node that went away)
                pass
        rclpy.try_shutdown(context=ctx)


# ---- `usvf run` ---------------------------------------------------------------------------------
def usvf(args: list[str], env: dict, **kw: Any) -> subprocess.Popen:
    """``usvf ARGS`` as a child with pipes."""
    return subprocess.Popen([str(VENV_BIN / "usvf"), *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)


def wait_stepping(out: Path, proc: subprocess.Popen, timeout: float = 90.0) -> None:
    """Until the plant logs that the graph is complete (stepping has begun)."""
    t_end = time.monotonic() + timeout
    logs = out / "logs"
    while time.monotonic() < t_end:
        assert proc.poll() is None, proc.communicate()
        for f in (logs.glob("*.log") if logs.exists() else ()):
            if "graph complete" in f.read_text(errors="replace"):
                return
        time.sleep(0.1)
    raise AssertionError("stepping did not begin")


def children(out: Path) -> list[dict]:
    """The children of a run (DIR/logs/children.json)."""
    return json.loads((out / "logs" / "children.json").read_text())["children"]


class Probe:
    """A test's own node on a fresh Context in the run's domain (to watch and to publish bad data)."""

    def __init__(self, domain_id: int, name: str = "usvf_test_probe") -> None:
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node(name, context=self.ctx, start_parameter_services=False)
        self.ex = hosts.make_executor("events", self.ctx)
        self.ex.add_node(self.node)

    def spin_until(self, pred: Callable[[], bool], timeout: float, proc: subprocess.Popen | None = None) -> None:
        """Spin until ``pred()``; AssertionError after ``timeout`` s or when ``proc`` ended."""
        t_end = time.monotonic() + timeout
        while not pred():
            if proc is not None and proc.poll() is not None:
                raise AssertionError(f"the run ended (exit {proc.returncode}) before the probe was ready: "
                                     + "".join(proc.communicate()))
            if time.monotonic() > t_end:
                raise AssertionError("probe: timed out")
            self.ex.spin_once(timeout_sec=0.05)

    def spin_for(self, seconds: float) -> None:
        """Spin ``seconds``."""
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            self.ex.spin_once(timeout_sec=0.02)

    def close(self) -> None:
        """Destroy the node, shut the Context down."""
        try:
            self.node.destroy_node()
        finally:
            rclpy.try_shutdown(context=self.ctx)
