"""Several nodes of the system in one process on one executor (``usvf run --isolation vessel|single``).

* ``vessel`` host: the guidance and controller node of one vessel;
* ``single`` host: the plant and every vessel's guidance and controller node.

The nodes are the real ones: ``usv_guidance.guidance_node.GuidanceNode``,
``usv_control.controller_node.ControllerNode`` and ``usv_sim.plant_node.PlantNode``.

Each node is built with its own parameters, exactly as a separate process would get them:
``cli_args = ['--ros-args', '-r', '__ns:=/usv<i>', '--params-file', <its usvf params file>,
'-p', 'mode:=...', ...]``. All nodes share one Context and one executor (EventsExecutor by
default; it costs about a third of a SingleThreadedExecutor's CPU per message here).

The host ends when one of its nodes finishes (``exit_code`` set, or SystemExit raised in a
callback), when the plant reports DONE (the host's watcher sees the RunEvent), or on a FATAL
event. It runs on the node runtime of the nodes (:mod:`usv_runtime.node_runtime`: executor,
spin-until-exit, exit codes :class:`usv_core.protocol.ExitCode`): 0 done or stopped by
SIGINT/SIGTERM, 1 an unexpected exception, 2 bad parameters, 3 FATAL.

Usage::

    python -m usv_tools.hosts vessel --vessel 2 --params DIR [--mode lockstep] [--step-timeout 30]
    python -m usv_tools.hosts single --params DIR [--executor events|single] [--ros-args PLANT_ARGS...]

(``--ros-args`` after the host's own arguments go to the plant only.)
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import rclpy
from rclpy.context import Context
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from usv_control.controller_node import ControllerNode
from usv_core import protocol as proto
from usv_core.protocol import ExitCode
from usv_formation_msgs.msg import RunEvent
from usv_guidance.guidance_node import GuidanceNode
from usv_runtime import ros_common as rc
from usv_runtime.node_runtime import EXECUTORS, RuntimeNode, make_executor, spin_until_exit
from usv_runtime.ros_common import ParameterError
from usv_runtime.secure import KEY_FILE_ENV, AuthMixin
from usv_sim.plant_node import PlantNode

__all__ = ["EXECUTORS", "HostWatcher", "node_cli_args", "num_vessels", "vessel_nodes", "plant_node", "run_host",
           "main"]


def node_cli_args(params_file: Path | str, *, namespace: str | None = None, mode: str = proto.LOCKSTEP,
                  step_timeout: float | None = None, extra: Sequence[str] = (), sim_time: bool = False) -> list[str]:
    """The ``--ros-args`` of one node: its namespace, params file, mode, step timeout, sim time.

    Off by default: the plant is the clock source, every message carries t_k = k dt_ctrl in its
    stamp and no node reads its ROS clock, so ``use_sim_time`` would only add one /clock callback
    per node and step (11 of 42 callbacks per step in a 5-vessel single host).
    """
    args = ["--ros-args"]
    if namespace:
        args += ["-r", f"__ns:={namespace}"]
    args += ["--params-file", str(params_file), "-p", f"mode:={mode}"]
    if step_timeout is not None:
        args += ["-p", f"step_timeout:={float(step_timeout)!r}"]
    if mode == proto.LOCKSTEP and sim_time:
        args += ["-p", "use_sim_time:=true"]
    return args + list(extra)


def num_vessels(params_dir: Path) -> int:
    """N, from the guidance params files usvf params wrote."""
    n = 0
    while (params_dir / f"usv{n + 1}_guidance.yaml").exists():
        n += 1
    if n == 0:
        raise ParameterError(f"{params_dir}: no usv1_guidance.yaml (write it with `usvf params SCENARIO --out DIR`)")
    return n


def vessel_nodes(i: int, params_dir: Path, *, context: Context, mode: str, step_timeout: float | None,
                 **node_kwargs: Any) -> list[Node]:
    """GuidanceNode and ControllerNode of vessel i (1-based), each with its own params file."""
    ns = proto.ns(i)
    extra = ["-p", f"num_vessels:={num_vessels(params_dir)}"]
    return [cls(context=context, use_global_arguments=False, **node_kwargs,
                cli_args=node_cli_args(params_dir / f"usv{i}_{kind}.yaml", namespace=ns, mode=mode,
                                       step_timeout=step_timeout, extra=extra))
            for kind, cls in (("guidance", GuidanceNode), ("controller", ControllerNode))]


def plant_node(params_dir: Path, *, context: Context, mode: str, step_timeout: float | None,
               plant_args: Sequence[str] = (), **node_kwargs: Any) -> PlantNode:
    """The plant, with DIR/plant.yaml."""
    return PlantNode(context=context, use_global_arguments=False, **node_kwargs,
                     cli_args=node_cli_args(params_dir / "plant.yaml", mode=mode, step_timeout=step_timeout,
                                            extra=plant_args, sim_time=False))


class HostWatcher(AuthMixin, RuntimeNode):
    """Ends the host on the plant's DONE or on any FATAL RunEvent (``exit_code``)."""

    def __init__(self, name: str, own: Sequence[str], **kw: Any) -> None:
        """Node ``name``; ``own``: the fully qualified names of the host's nodes (named in a FATAL's reason)."""
        self.own = set(own)
        super().__init__(name, **kw)

    def _configure(self) -> None:
        # with the run's key (USVF_AUTH_KEY_FILE) only authenticated DONE / FATAL events count
        self.setup_auth(os.environ.get(KEY_FILE_ENV, ""))
        self.create_subscription(RunEvent, proto.EVENTS, self.guarded(self._on_event), rc.event_qos())

    def _on_event(self, msg: RunEvent) -> None:
        if msg.level == RunEvent.DONE:
            self.finish(ExitCode.OK, f"DONE from {msg.node}")
        elif msg.level == RunEvent.FATAL:
            who = "own node" if msg.node in self.own else "another node"
            self.finish(ExitCode.FATAL, f"FATAL from {who} {msg.node}: {msg.text}")


def run_host(kind: str, params_dir: Path, *, vessel: int | None = None, mode: str = proto.LOCKSTEP,
             step_timeout: float | None = None, executor: str = "events", plant_args: Sequence[str] = ()) -> int:
    """Build the nodes of one host on a fresh Context and spin them on one executor; the exit code.

    ``plant_args``: extra ROS arguments of the plant (single host), e.g. ``["-p", "recorder:=false"]``.
    """
    params_dir = Path(params_dir)
    interrupted = {"flag": False}

    def _on_signal(signum: int, _frame: Any) -> None:
        interrupted["flag"] = True

    ctx = Context()
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    logger = rclpy.logging.get_logger("usvf_host")
    nodes: list[Node] = []
    try:
        kw: dict[str, Any] = dict(context=ctx, mode=mode, step_timeout=step_timeout)
        try:
            if kind == "vessel":
                if vessel is None:
                    raise ParameterError("vessel host: --vessel is required")
                nodes += vessel_nodes(vessel, params_dir, **kw)
                name = f"usvf_host_usv{vessel}"
            elif kind == "single":
                nodes.append(plant_node(params_dir, plant_args=plant_args, **kw))
                for i in range(1, num_vessels(params_dir) + 1):
                    nodes += vessel_nodes(i, params_dir, **kw)
                name = "usvf_host_single"
            else:
                raise ParameterError(f"host kind: 'vessel' or 'single', got {kind!r}")
        except (ParameterError, ValueError) as exc:
            logger.fatal(str(exc))
            return ExitCode.PARAMS
        except SystemExit as exc:  # a node's constructor ended the process with a code of its own
            logger.fatal(f"a node failed to start (SystemExit({exc.code!r}))")
            return exc.code if isinstance(exc.code, int) else ExitCode.PARAMS
        watcher = HostWatcher(name, [n.get_fully_qualified_name() for n in nodes], context=ctx,
                              start_parameter_services=False)
        ex = make_executor(executor, ctx)
        for n in (*nodes, watcher):
            ex.add_node(n)
        logger.info(f"{kind} host: {', '.join(n.get_fully_qualified_name() for n in nodes)} on a {executor} executor")
        t0, c0 = time.monotonic(), time.process_time()
        try:
            end = spin_until_exit(ex, [*nodes, watcher], context=ctx, until=lambda: interrupted["flag"],
                                  linger_sec=0.3)
        except (KeyboardInterrupt, ExternalShutdownException):
            end = None
        if end is None:  # stopped from outside: a regular end, as of a node (usvf run itself keeps 130)
            code, reason = ExitCode.OK, "stopped by a signal"
        else:
            code, reason = end.code, end.reason
            if code == ExitCode.OK:
                rc.wait_all_acked([pub for n in nodes for pub in n.publishers])
        logger.info(f"{kind} host ends with {code} ({reason}); wall {time.monotonic() - t0:.2f} s, "
                    f"CPU {time.process_time() - c0:.2f} s")
        return code
    finally:
        for n in nodes:
            try:
                n.destroy_node()
            except Exception:  # noqa: BLE001
                pass
        rclpy.try_shutdown(context=ctx)
        for s, h in old.items():
            signal.signal(s, h)


def build_parser() -> argparse.ArgumentParser:
    """Arguments of ``python -m usv_tools.hosts``."""
    p = argparse.ArgumentParser(prog="python -m usv_tools.hosts", description=__doc__.split("\n\n")[0])
    p.add_argument("kind", choices=("vessel", "single"))
    p.add_argument("--params", required=True, type=Path, help="directory written by `usvf params`")
    p.add_argument("--vessel", type=int, help="vessel number i (1-based), vessel host only")
    p.add_argument("--mode", choices=proto.MODES, default=proto.LOCKSTEP)
    p.add_argument("--step-timeout", type=float, default=None)
    p.add_argument("--executor", choices=EXECUTORS, default="events")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point (console script ``usvf_host``)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args: list[str] = []
    if "--ros-args" in argv:
        cut = argv.index("--ros-args")
        argv, ros_args = argv[:cut], argv[cut:]
    a = build_parser().parse_args(argv)
    return run_host(a.kind, a.params, vessel=a.vessel, mode=a.mode, step_timeout=a.step_timeout,
                    executor=a.executor, plant_args=ros_args[1:])


if __name__ == "__main__":
    sys.exit(main())
