"""``recorder``: the recorder as a node of its own, as ``ros2 bag record`` would be started.

    ros2 run usv_tools recorder --ros-args -p out:=BAG_DIR -p scenario_file:=DIR/scenario.yaml [-p mode:=lockstep]

It records every topic of docs/PROTOCOL.md for the scenario's N vessels into the rosbag2 MCAP bag
``out`` (:class:`usv_tools.recorder.Recorder`, node ``/usvf_recorder``; in lockstep the plant paces
itself by the recorder's progress). It ends on its own once the plant reported DONE and every
step of every vessel is in the bag (or ``drain_timeout`` s after DONE), on a FATAL RunEvent, or
when stopped (SIGINT / SIGTERM, e.g. at the end of ``ros2 launch``); the bag is closed (summary,
metadata.yaml) in every case. Exit codes (usv_core.protocol.ExitCode): 0 (DONE and complete, or
stopped), 1 (DONE but incomplete after drain_timeout), 2 (bad parameters), 3 (FATAL event).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Sequence

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from usv_formation_msgs.msg import RunEvent

from usv_core import protocol as proto
from usv_core.protocol import ExitCode
from usv_core.scenario import ScenarioError, load_scenario
from usv_runtime import ros_common as rc
from usv_runtime.node_runtime import RuntimeNode, ignore_stop_signals, init_node_process, make_executor, spin_until_exit
from usv_runtime.ros_common import ParameterError

from .topics import expected_topics
from .recorder import Recorder

__all__ = ["RecorderSettings", "main"]


class RecorderSettings(RuntimeNode):
    """Reads the recorder's parameters (``out``, ``scenario_file``, ``mode``, ``drain_timeout``) and
    then watches the run's events: ``exit_code`` is set on a FATAL event, ``done`` on the plant's DONE."""

    def _configure(self) -> None:
        self.out = Path(self.declare_param("out", "string", "bag directory to write (must not exist)"))
        scenario_file = self.declare_param(
            "scenario_file", "string", "scenario YAML of the run (`usvf params SCENARIO --out DIR` writes DIR/scenario.yaml)")
        self.mode: str = self.declare_param("mode", "string", f"one of {', '.join(proto.MODES)}", proto.LOCKSTEP)
        if self.mode not in proto.MODES:
            raise self.param_error("mode", f"must be one of {', '.join(proto.MODES)} (got {self.mode!r})")
        self.drain_timeout: float = self.declare_param(
            "drain_timeout", "double", "after the plant's DONE, wait this long for the last messages [s]", 30.0,
            lo=0.0, hi=1e6)
        try:
            self.scenario = load_scenario(scenario_file)
        except ScenarioError as exc:
            raise self.param_error("scenario_file", f"{scenario_file!r}: {exc}") from exc
        if self.out.exists() and any(self.out.iterdir()):
            raise self.param_error("out", f"{str(self.out)!r} exists and is not empty")
        self.done_at: float | None = None
        self.create_subscription(RunEvent, proto.EVENTS, self.guarded(self._on_event), rc.event_qos())

    def _on_event(self, msg: RunEvent) -> None:
        if msg.level == RunEvent.DONE and self.done_at is None:
            self.done_at = time.monotonic()
        elif msg.level == RunEvent.FATAL:
            self.finish(ExitCode.FATAL, f"FATAL from {msg.node}: {msg.text}")


def main(args: Sequence[str] | None = None) -> int:
    """Console script ``recorder``."""
    try:
        stopped = init_node_process(args)
    except _rclpy.RCLError as exc:
        print(f"error: bad ROS arguments or params file: {exc}", file=sys.stderr)
        return ExitCode.PARAMS
    settings: RecorderSettings | None = None
    rec: Recorder | None = None
    try:
        try:
            settings = RecorderSettings("usvf_recorder_events")
        except ParameterError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return ExitCode.PARAMS
        sc = settings.scenario
        rec = Recorder(bag_dir=settings.out, topics=expected_topics(sc), mode=settings.mode, n_vessels=sc.N,
                       steps=sc.sim.K, guid_every=sc.sim.guid_every)
        ex = make_executor("events", rec.context)
        for n in (rec, settings):
            ex.add_node(n)
        log = rec.get_logger()
        log.info(f"recording {len(expected_topics(sc))} topics of {sc.name!r} (N = {sc.N}, {settings.mode}) "
                 f"into {settings.out}")

        def finished() -> bool:
            if settings.done_at is None:
                return False
            return rec.complete(sc.sim.K) or time.monotonic() - settings.done_at > settings.drain_timeout

        end = spin_until_exit(ex, [settings], until=lambda: finished() or stopped())
        if stopped():
            log.info("stopped by a signal: closing the bag")
            return ExitCode.OK
        if end is not None:
            log.error(end.reason)
            return int(end.code)
        if not rec.complete(sc.sim.K):
            log.error(f"DONE, but the bag is incomplete after {settings.drain_timeout:g} s: states per vessel "
                      f"{rec.step_counts('state')}")
            return ExitCode.ERROR
        log.info(f"run complete (K = {sc.sim.K}): bag {rec.bag_path}")
        return ExitCode.OK
    except (KeyboardInterrupt, ExternalShutdownException):
        return ExitCode.OK  # stopped from outside: what is recorded is kept (the bag is closed below)
    finally:
        for n in (rec, settings):
            if n is not None:
                try:
                    n.destroy_node()  # the Recorder closes its bag first
                except Exception:  # noqa: BLE001 - the context may already be shut down
                    pass
        rclpy.try_shutdown()
        ignore_stop_signals()


if __name__ == "__main__":
    sys.exit(main())
