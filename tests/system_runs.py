"""Runs of the whole system for the tests: in-process with the real nodes, and ``usvf run`` children.

Every node is the real one (``usv_sim.plant_node.PlantNode``, ``usv_guidance.guidance_node.GuidanceNode``,
``usv_control.controller_node.ControllerNode``); faults are real situations: a node that is not
started, a node that goes away in the middle of a run, bad data published into the running system.
"""

from __future__ import annotations

import json
import subprocess
import time
from pathlib import Path
from typing import Any, Callable

import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from usv_control.controller_node import ControllerNode
from usv_control.smc import ControllerParams
from usv_formation_msgs.msg import Contacts, VesselState
from usv_runtime import ros_common as rc
from usv_core import protocol as proto
from usv_guidance.guidance import GuidanceParams
from usv_guidance.guidance_node import GuidanceNode
from usv_runtime.node_runtime import make_executor, spin_until_exit, to_parameters

from usv_tools import hosts
from usv_tools.params import controller_node_parameters, guidance_node_parameters
from usv_core.scenario import load_scenario
from usv_runtime.install import executable

#: How the in-process runs build the guidance and controller nodes.
BUILDS = ("params_files", "overrides")


def vessel_nodes(i: int, params_dir: Path, *, build: str, context: Context, mode: str,
                 step_timeout: float) -> list[Node]:
    """The real GuidanceNode and ControllerNode of vessel i (1-based).

    ``params_files``: ``--params-file`` cli_args as the vessel and single hosts build them
    (``usv_tools.hosts.vessel_nodes``); ``overrides``: ``parameter_overrides`` from
    ``usv_tools.params.*_node_parameters`` via ``usv_runtime.node_runtime.to_parameters``.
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
        out.append(cls(context=context, namespace=proto.ns(i), use_global_arguments=False,
                       parameter_overrides=to_parameters({**flat, **node_settings}, [dc])))
    return out


def _stamp_ns(m: Any) -> int:
    """Header stamp of a message in ns (a MarkerArray: of its first marker; -1 when empty)."""
    h = getattr(m, "header", None)
    if h is None:
        h = m.markers[0].header if getattr(m, "markers", None) else None
    return -1 if h is None else h.stamp.sec * 1_000_000_000 + h.stamp.nanosec


def run_in_process(params_dir: Path, domain_id: int, *, build: str = "params_files", executor: str = "events",
                   plant_args: tuple[str, ...] = ("-p", "recorder:=false"), step_timeout: float = 20.0,
                   timeout_s: float = 120.0, vessels: Any = None, goes_away: dict[str, int] | None = None,
                   on_spin: Callable[[dict[str, Node], Node], None] | None = None,
                   mode: str = proto.LOCKSTEP, watch: dict[str, type] | None = None) -> dict[str, Any]:
    """The plant and the real guidance and controller nodes of ``vessels`` (default: all) on a fresh Context
    (``mode``: lockstep, or realtime on wall-clock timers).

    ``goes_away``: {fully qualified node name: n}: that node is spun (on an executor of its own)
    until it has computed n steps (k = 0..n-1), then it is destroyed: it leaves the graph
    without answering step n. ``on_spin(nodes, probe)`` is called between spins (``nodes`` by
    fully qualified name, ``probe`` a node of the test on the same Context, e.g. to publish).

    ``watch``: {topic: message class}: the probe also records the header stamp (ns) of every
    message on those topics (lockstep data QoS) into ``"watched"``.

    Returns {"code", "reason", "states": {(vessel, k): (x, y, psi, u, v, r)}, "watched", "contacts": {(vessel, k):
    (ids, x, y, obstacle_x, obstacle_y)} (what the plant published), "contacts_v": {(vessel, k): (obstacle_vx,
    obstacle_vy)} (§17), "wall", "cpu", "nodes", "gone"}.
    """
    params_dir = Path(params_dir)
    goes_away = dict(goes_away or {})
    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
    nodes: list[Node] = []
    try:
        nodes.append(hosts.plant_node(params_dir, plant_args=list(plant_args), context=ctx, mode=mode,
                                      step_timeout=step_timeout))
        N = hosts.num_vessels(params_dir)
        for i in (vessels or range(1, N + 1)):
            nodes += vessel_nodes(i, params_dir, build=build, context=ctx, mode=mode,
                                  step_timeout=step_timeout)
        by_name = {n.get_fully_qualified_name(): n for n in nodes}
        assert set(goes_away) <= set(by_name), (goes_away, sorted(by_name))
        probe = Node("usvf_test_probe", context=ctx, start_parameter_services=False)
        states: dict[tuple[int, int], tuple[float, ...]] = {}

        contacts: dict[tuple[int, int], tuple[tuple, ...]] = {}

        def keep(m: VesselState) -> None:
            states[(m.vessel_id, m.k)] = (m.x, m.y, m.psi, m.u, m.v, m.r)

        contacts_v: dict[tuple[int, int], tuple[tuple, ...]] = {}

        def keep_contacts(m: Contacts) -> None:
            contacts[(m.vessel_id, m.k)] = (tuple(m.ids), tuple(m.x), tuple(m.y), tuple(m.obstacle_x),
                                            tuple(m.obstacle_y))
            contacts_v[(m.vessel_id, m.k)] = (tuple(m.obstacle_vx), tuple(m.obstacle_vy))

        for i in range(1, N + 1):
            probe.create_subscription(VesselState, proto.state_topic(i), keep, rc.data_qos(mode))
            probe.create_subscription(Contacts, proto.contacts_topic(i), keep_contacts, rc.data_qos(mode))
        watched: dict[str, list[int]] = {t: [] for t in (watch or {})}
        for topic, cls in (watch or {}).items():
            probe.create_subscription(cls, topic, lambda m, t=topic: watched[t].append(_stamp_ns(m)),
                                      rc.data_qos(mode))
        ex = make_executor(executor, ctx)
        leaving = {f: by_name[f] for f in goes_away}
        main = [n for n in nodes if n not in leaving.values()]
        for n in (*main, probe):
            ex.add_node(n)
        ex_leaving = make_executor(executor, ctx) if leaving else None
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

        end = spin_until_exit(ex, main, context=ctx, until=stop, poll_sec=0.02 if leaving else 0.1, linger_sec=0.3)
        code, reason = (130, "stopped by the test (timeout)") if end is None else (end.code, end.reason)
        # let the probe take the last messages: after DONE every vessel's final state K (and its
        # contacts of K - 1) are on their way; then until nothing new came for 0.3 s (no fixed wait)
        K = load_scenario(str(params_dir / "scenario.yaml")).sim.K
        last = [(i, K) for i in (vessels or range(1, N + 1))]
        t_end = time.monotonic() + 30.0
        while code == 0 and not all(key in states for key in last) and time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.05)

        def seen() -> int:
            return len(states) + len(contacts) + sum(len(v) for v in watched.values())

        n, t_quiet = seen(), time.monotonic()
        while time.monotonic() - t_quiet < 0.3 and time.monotonic() < t_end:
            ex.spin_once(timeout_sec=0.05)
            if seen() != n:
                n, t_quiet = seen(), time.monotonic()
        return {"code": code, "reason": reason, "states": states, "contacts": contacts, "contacts_v": contacts_v,
                "watched": watched, "wall": time.monotonic() - t0,  # noqa: E501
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
    return subprocess.Popen([str(executable("usv_tools", "usvf")), *args], env=env, stdout=subprocess.PIPE,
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


def run_key(out: Path, timeout: float = 60.0):
    """The run's key (``usv_core.auth.RunKey`` from DIR/run.key), once `usvf run` has written it."""
    from usv_core.auth import load_key_file
    t_end = time.monotonic() + timeout
    while not (out / "run.key").exists():
        if time.monotonic() > t_end:
            raise AssertionError(f"no {out / 'run.key'}")
        time.sleep(0.05)
    time.sleep(0.1)
    return load_key_file(out / "run.key")


def sealed(pub: Any, out: Path) -> Any:
    """``pub`` wrapped so that it publishes with the run's key (a sender holding the key)."""
    from usv_runtime.secure import SealedPublisher
    return SealedPublisher(pub, run_key(out))


class Probe:
    """A test's own node on a fresh Context in the run's domain (to watch and to publish bad data)."""

    def __init__(self, domain_id: int, name: str = "usvf_test_probe") -> None:
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node(name, context=self.ctx, start_parameter_services=False)
        self.ex = make_executor("events", self.ctx)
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
