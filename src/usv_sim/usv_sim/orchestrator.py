"""``usvf run``: start the distributed system, record it, end it cleanly, compute its metrics.

Isolation modes (processes started, all with ``--ros-args --params-file <usvf params file>``):

* ``process``: one process per node, 2N + 1 children (``plant_node``, ``guidance_node``,
  ``controller_node`` console scripts);
* ``vessel``: the plant plus one host process per vessel (``python -m usv_sim.hosts vessel``);
* ``single``: one host process with every node (``python -m usv_sim.hosts single``).

The recorder runs in this process on its own Context and executor, spun by the main loop with
timeouts (never a blocking wait). Children get their own session (a terminal's Ctrl-C reaches
only the orchestrator, which then stops them in order: SIGINT, SIGTERM, SIGKILL) and die with it
(PR_SET_PDEATHSIG). Their stdout/stderr go to ``DIR/logs/<name>.log``.
"""

from __future__ import annotations

import ctypes
import json
import logging
import os
import resource
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from .scenario import Scenario

log = logging.getLogger("usvf.run")

ISOLATIONS = ("process", "vessel", "single")
EXIT_OK, EXIT_FAILED, EXIT_FATAL, EXIT_INTERRUPTED = 0, 1, 3, 130
#: Seconds: children's own exit after DONE, then after SIGINT, after SIGTERM (then SIGKILL).
STOP_GRACE = (5.0, 3.0, 2.0)
#: Seconds a realtime run waits after DONE for the recorder (nothing is guaranteed complete there).
REALTIME_DRAIN_S = 3.0
_PR_SET_PDEATHSIG = 1


@dataclass
class Child:
    """One child process of the run."""

    name: str  #: log file stem, e.g. usv2_controller
    label: str  #: human-readable, e.g. "controller_node of usv2 (/usv2/controller_node)"
    argv: list[str]
    nodes: tuple[str, ...]  #: fully qualified names of the nodes it hosts
    log: Path
    proc: subprocess.Popen | None = None
    returncode: int | None = None
    rusage: Any = None
    signalled: bool = False  #: we asked it to stop
    t_exit: float | None = None

    def describe_exit(self) -> str:
        """'exit code 3' or 'killed by SIGKILL'."""
        rc = self.returncode
        if rc is None:
            return "still running"
        if rc < 0:
            try:
                return f"killed by {signal.Signals(-rc).name}"
            except ValueError:
                return f"killed by signal {-rc}"
        return f"exit code {rc}"


def tail(path: Path, n: int = 12) -> list[str]:
    """The last ``n`` non-empty lines of a log file."""
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return []
    return [ln for ln in lines if ln.strip()][-n:]


def _pdeathsig() -> Callable[[], None]:
    libc = ctypes.CDLL(None, use_errno=True)

    def pre() -> None:  # runs in the child between fork and exec: only async-signal-safe calls
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
    return pre


def _exe(name: str) -> list[str]:
    """A console script of the venv (beside this interpreter), else ``python -m``."""
    p = Path(sys.executable).parent / name
    if p.exists():
        return [str(p)]
    modules = {"plant_node": "usv_sim.plant_node", "guidance_node": "usv_guidance.guidance_node",
               "controller_node": "usv_control.controller_node"}
    return [sys.executable, "-m", modules[name]]


def plan_children(sc: Scenario, params: Path, logs: Path, *, isolation: str, mode: str,
                  step_timeout: float | None, plant_args: Sequence[str] = (), executor: str = "events"
                  ) -> list[Child]:
    """The processes of one run (not started)."""
    from .hosts import node_cli_args
    from usv_guidance import ros_common as rc

    N = sc.N
    hosts = [sys.executable, "-m", "usv_sim.hosts"]
    tail_args = ["--mode", mode, "--executor", executor] + (
        ["--step-timeout", repr(float(step_timeout))] if step_timeout is not None else [])
    children: list[Child] = []

    def add(name: str, label: str, argv: list[str], nodes: Sequence[str]) -> None:
        children.append(Child(name=name, label=label, argv=argv, nodes=tuple(nodes), log=logs / f"{name}.log"))

    if isolation == "single":
        allnodes = ["/plant_node"] + [f"/usv{i}/{k}_node" for i in range(1, N + 1) for k in ("guidance", "controller")]
        add("single_host", "single host (plant and every vessel's guidance and controller node)",
            hosts + ["single", "--params", str(params)] + tail_args
            + (["--ros-args", *plant_args] if plant_args else []), allnodes)
        return children
    add("plant", "plant_node (/plant_node)",
        _exe("plant_node") + node_cli_args(params / "plant.yaml", mode=mode, step_timeout=step_timeout,
                                           extra=plant_args, sim_time=False), ["/plant_node"])
    for i in range(1, N + 1):
        ns = rc.ns(i)
        if isolation == "vessel":
            add(f"usv{i}_host", f"vessel host of usv{i} (/usv{i}/guidance_node, /usv{i}/controller_node)",
                hosts + ["vessel", "--vessel", str(i), "--params", str(params)] + tail_args,
                [f"{ns}/guidance_node", f"{ns}/controller_node"])
            continue
        for kind in ("guidance", "controller"):
            fqn = f"{ns}/{kind}_node"
            argv = _exe(f"{kind}_node") + node_cli_args(
                params / f"usv{i}_{kind}.yaml", namespace=ns, mode=mode, step_timeout=step_timeout,
                extra=["-p", f"num_vessels:={N}"])
            add(f"usv{i}_{kind}", f"{kind}_node of usv{i} ({fqn})", argv, [fqn])
    return children


@dataclass
class RunResult:
    """Outcome of one ``usvf run``."""

    code: int
    message: str
    out: Path
    summary: dict = field(default_factory=dict)
    metrics: dict | None = None


class _Monitor:
    """The orchestrator's own node: /usvf/events and /clock (progress)."""

    def __init__(self, ctx: Any, dt_ns: int) -> None:
        from rosgraph_msgs.msg import Clock
        from rclpy.node import Node
        from usv_formation_msgs.msg import RunEvent
        from usv_guidance import ros_common as rc

        self.RunEvent = RunEvent
        self.node = Node("usvf_run", context=ctx, start_parameter_services=False)
        self.dt_ns = dt_ns
        self.k = -1
        self.t_first_clock: float | None = None
        self.done: Any = None
        self.t_done: float | None = None
        self.fatal: Any = None
        self.infos: list[Any] = []
        self.node.create_subscription(RunEvent, rc.EVENTS, self._on_event, rc.event_qos())
        self.node.create_subscription(Clock, rc.CLOCK, self._on_clock, rc.clock_qos())

    def _on_event(self, msg: Any) -> None:
        if msg.level == self.RunEvent.DONE and self.done is None:
            self.done, self.t_done = msg, time.monotonic()
        elif msg.level == self.RunEvent.FATAL and self.fatal is None:
            self.fatal = msg
        elif msg.level == self.RunEvent.INFO:
            self.infos.append(msg)

    def _on_clock(self, msg: Any) -> None:
        if self.t_first_clock is None:
            self.t_first_clock = time.monotonic()
        ns = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec
        self.k = max(self.k, round(ns / self.dt_ns))


def _make_recorder(sc: Scenario, bag_dir: Path, mode: str, ctx: Any) -> tuple[Any, list[Any]]:
    """The bag engineer's Recorder and the rclpy nodes to spin for it."""
    from rclpy.node import Node

    from . import bag
    from .recorder import Recorder
    rec = Recorder(bag_dir=bag_dir, topics=bag.expected_topics(sc), mode=mode, n_vessels=sc.N, context=ctx)
    if isinstance(rec, Node):
        return rec, [rec]
    nodes = [getattr(rec, a) for a in ("node",) if isinstance(getattr(rec, a, None), Node)]
    return rec, nodes


class Orchestrator:
    """One ``usvf run``: children, recorder, progress, shutdown, metrics."""

    def __init__(self, sc: Scenario, out: Path, *, mode: str = "lockstep", isolation: str = "process",
                 domain_id: int | None = None, step_timeout: float | None = None, record: bool = True,
                 figures: bool = True, executor: str = "events", graph_timeout: float | None = None,
                 drain_timeout: float = 60.0, progress: Callable[[int, int], None] | None = None,
                 stream: Any = None) -> None:
        if isolation not in ISOLATIONS:
            raise ValueError(f"isolation: one of {', '.join(ISOLATIONS)}, got {isolation!r}")
        self.sc, self.out, self.mode, self.isolation = sc, Path(out), mode, isolation
        self.domain_id, self.step_timeout, self.record, self.figures = domain_id, step_timeout, record, figures
        self.executor_kind, self.graph_timeout, self.drain_timeout = executor, graph_timeout, drain_timeout
        self.progress = progress
        self.stream = stream if stream is not None else sys.stderr
        self.children: list[Child] = []
        self.interrupted: int | None = None
        self.K = sc.sim.K

    # ---- processes -------------------------------------------------------------------------
    def _env(self) -> dict[str, str]:
        env = dict(os.environ)
        env["PYTHONUNBUFFERED"] = "1"
        env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
        return env

    def _start(self, env: dict[str, str]) -> None:
        pre = _pdeathsig()
        for c in self.children:
            c.log.parent.mkdir(parents=True, exist_ok=True)
            with open(c.log, "wb") as fh:
                fh.write(("$ " + " ".join(c.argv) + "\n").encode())
                fh.flush()
                c.proc = subprocess.Popen(c.argv, stdin=subprocess.DEVNULL, stdout=fh, stderr=subprocess.STDOUT,
                                          env=env, start_new_session=True, preexec_fn=pre, cwd=self.out)
        _write_json(self.out / "logs" / "children.json",
                    {"orchestrator_pid": os.getpid(),
                     "children": [{"name": c.name, "label": c.label, "pid": c.proc.pid if c.proc else None,
                                   "nodes": list(c.nodes), "log": str(c.log), "argv": c.argv}
                                  for c in self.children]})

    def _reap(self) -> list[Child]:
        """Collect exited children (with their rusage); the ones that exited now."""
        ended = []
        for c in self.children:
            if c.proc is None or c.returncode is not None:
                continue
            try:
                pid, status, ru = os.wait4(c.proc.pid, os.WNOHANG)
            except ChildProcessError:
                pid, status, ru = c.proc.pid, 0, None
            if pid == 0:
                continue
            c.returncode = os.waitstatus_to_exitcode(status)
            c.proc.returncode = c.returncode
            c.rusage, c.t_exit = ru, time.monotonic()
            ended.append(c)
        return ended

    def _alive(self) -> list[Child]:
        return [c for c in self.children if c.proc is not None and c.returncode is None]

    def _stop_children(self, spin: Callable[[float], None], *, own_exit: float) -> None:
        """Wait ``own_exit`` s for the children to end on their own, then SIGINT, SIGTERM, SIGKILL."""
        for sig, grace in ((None, own_exit), (signal.SIGINT, STOP_GRACE[1]), (signal.SIGTERM, STOP_GRACE[2]),
                           (signal.SIGKILL, 5.0)):
            alive = self._alive()
            if not alive:
                return
            if sig is not None:
                for c in alive:
                    c.signalled = True
                    try:
                        os.killpg(c.proc.pid, sig)  # type: ignore[union-attr]
                    except ProcessLookupError:
                        pass
            t_end = time.monotonic() + grace
            while self._alive() and time.monotonic() < t_end:
                spin(0.05)
                self._reap()

    # ---- the run ---------------------------------------------------------------------------
    def run(self) -> RunResult:
        """Start everything, wait for DONE and a complete bag (or a failure / a signal), clean up."""
        from .params import write_params

        out = self.out
        if (out / "bag").exists():
            raise FileExistsError(f"{out / 'bag'} exists: choose another --out (a run never overwrites a bag)")
        out.mkdir(parents=True, exist_ok=True)
        params = out / "params"
        write_params(self.sc, params)
        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        if self.domain_id is not None:
            os.environ["ROS_DOMAIN_ID"] = str(int(self.domain_id))
        plant_args: list[str] = []
        if not self.record:
            plant_args += ["-p", "recorder:=false"]
        if self.graph_timeout is not None:
            plant_args += ["-p", f"expected_graph_timeout:={float(self.graph_timeout)!r}"]
        self.children = plan_children(self.sc, params.resolve(), out / "logs", isolation=self.isolation,
                                      mode=self.mode, step_timeout=self.step_timeout, plant_args=plant_args,
                                      executor=self.executor_kind)

        def on_signal(signum: int, _frame: Any) -> None:
            if self.interrupted is None:
                self.interrupted = signum

        old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        t0 = time.monotonic()
        c0 = time.process_time()
        try:
            self._start(self._env())
            return self._supervise(t0, c0)
        finally:
            for s, h in old.items():
                signal.signal(s, h)

    def _supervise(self, t0: float, c0: float) -> RunResult:
        import rclpy
        from rclpy.context import Context
        from rclpy.signals import SignalHandlerOptions

        from .hosts import make_executor

        ctx = Context()
        rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
        recorder = None
        rec_nodes: list[Any] = []
        mon = None
        try:
            mon = _Monitor(ctx, round(self.sc.sim.dt_ctrl * 1e9))
            if self.record:
                recorder, rec_nodes = _make_recorder(self.sc, self.out / "bag", self.mode, ctx)
            ex = make_executor(self.executor_kind, ctx)
            for n in (mon.node, *rec_nodes):
                ex.add_node(n)

            def spin(t: float) -> None:
                ex.spin_once(timeout_sec=t)

            failure: str | None = None
            code = EXIT_OK
            t_poll = 0.0
            t_prog = 0.0
            while True:
                spin(0.05)
                now = time.monotonic()
                if self.interrupted is not None:
                    code = EXIT_INTERRUPTED
                    failure = f"interrupted by {signal.Signals(self.interrupted).name}"
                    break
                if mon.fatal is not None:
                    code, failure = EXIT_FATAL, self._describe_fatal(mon.fatal)
                    break
                if now - t_poll > 0.2:
                    t_poll = now
                    ended = self._reap()
                    if ended and mon.done is None:
                        # the DONE or FATAL event on its way names the cause better: give it a moment
                        t_grace = time.monotonic() + 1.0
                        while mon.done is None and mon.fatal is None and time.monotonic() < t_grace:
                            spin(0.05)
                    if ended and mon.fatal is not None:
                        code, failure = EXIT_FATAL, self._describe_fatal(mon.fatal)
                        break
                    bad = [c for c in ended if c.returncode != 0 or mon.done is None]
                    if bad:
                        # exit 3 is a node's FATAL whose event did not reach us (its process may end
                        # before our monitor matched it): the end of its log names the cause
                        fatal = [c for c in bad if c.returncode == EXIT_FATAL]
                        code = EXIT_FATAL if fatal else EXIT_FAILED
                        failure = self._describe_exit((fatal or bad)[0], mon.k)
                        break
                if self.progress is not None and now - t_prog > 0.5 and mon.k >= 0:
                    t_prog = now
                    self.progress(min(mon.k, self.K), self.K)
                if mon.done is not None:
                    if recorder is None or recorder.complete(self.K):
                        break
                    if self.mode == "realtime" and now - (mon.t_done or now) > REALTIME_DRAIN_S:
                        # realtime: messages may be missing by design (late ticks); keep what came
                        log.info("realtime run: recorder holds %s", _counts_text(recorder))
                        break
                    if now - (mon.t_done or now) > self.drain_timeout:
                        code = EXIT_FAILED
                        failure = (f"recorder incomplete {self.drain_timeout:g} s after DONE: counts "
                                   f"{_counts_text(recorder)}")
                        break
            t_end_steps = mon.t_done or time.monotonic()
            if self.progress is not None and mon.done is not None:
                self.progress(self.K, self.K)
            own = STOP_GRACE[0] if (failure is None) else 0.0
            self._stop_children(spin, own_exit=own)
            if failure is None:
                late = [c for c in self.children if c.returncode not in (0, None) and not c.signalled]
                if late:
                    code, failure = EXIT_FAILED, self._describe_exit(late[0], mon.k)
            counts = _counts(recorder)
            if recorder is not None:
                recorder.close()
            summary = self._summary(mon, t0, c0, t_end_steps, counts)
        finally:
            for n in (*rec_nodes, *([mon.node] if mon is not None else [])):
                try:
                    n.destroy_node()
                except Exception:  # noqa: BLE001
                    pass
            rclpy.try_shutdown(context=ctx)
            # never leave a child behind
            for c in self._alive():
                try:
                    os.killpg(c.proc.pid, signal.SIGKILL)  # type: ignore[union-attr]
                except ProcessLookupError:
                    pass
                self._reap()
        result = RunResult(code=code, message=failure or "", out=self.out, summary=summary)
        _write_json(self.out / "run.json", {**summary, "exit_code": code, "failure": failure})
        if code == EXIT_OK and self.record:
            result.metrics = self._metrics(summary)
        return result

    # ---- reporting ---------------------------------------------------------------------------
    def _child_of(self, node: str) -> Child | None:
        for c in self.children:
            if node in c.nodes:
                return c
        return None

    def _describe_fatal(self, ev: Any) -> str:
        c = self._child_of(ev.node)
        where = f"{c.label}, log {c.log}" if c else ev.node
        vessel = f", vessel {ev.vessel_id}" if ev.vessel_id else ""
        text = f"FATAL from {ev.node}{vessel} at k = {ev.k} ({where}): {ev.text}"
        if c is not None:
            text += "\n  last lines of its log:\n    " + "\n    ".join(tail(c.log))
        return text

    def _describe_exit(self, c: Child, k: int) -> str:
        return (f"{c.label} ended early ({c.describe_exit()}) at k ~ {max(k, 0)} while the run was going on; "
                f"log {c.log}\n  last lines of its log:\n    " + "\n    ".join(tail(c.log)))

    def _summary(self, mon: Any, t0: float, c0: float, t_end_steps: float, counts: dict | None) -> dict:
        t_steps0 = mon.t_first_clock or t0
        wall_steps = max(1e-9, t_end_steps - t_steps0)
        k_done = self.K if mon.done is not None else max(mon.k, 0)
        sim_t = k_done * self.sc.sim.dt_ctrl
        procs = {}
        cpu_children = 0.0
        for c in self.children:
            ru = c.rusage
            cpu = (ru.ru_utime + ru.ru_stime) if ru is not None else None
            cpu_children += cpu or 0.0
            procs[c.name] = {"label": c.label, "exit": c.describe_exit(), "cpu_s": cpu,
                             "max_rss_mb": (ru.ru_maxrss / 1024.0) if ru is not None else None}
        self_ru = resource.getrusage(resource.RUSAGE_SELF)
        cpu_self = time.process_time() - c0
        n_msgs = sum(counts.values()) if counts else None
        return {
            "scenario": self.sc.name, "mode": self.mode, "isolation": self.isolation, "N": self.sc.N,
            "K": self.K, "steps_done": k_done, "sim_time_s": sim_t,
            "wall_total_s": time.monotonic() - t0, "wall_steps_s": wall_steps,
            "real_time_factor": sim_t / wall_steps if k_done else None,
            "startup_s": (mon.t_first_clock - t0) if mon.t_first_clock else None,
            "cpu_children_s": cpu_children, "cpu_orchestrator_s": cpu_self,
            "cpu_per_step_ms": 1e3 * (cpu_children + cpu_self) / k_done if k_done else None,
            "orchestrator_max_rss_mb": self_ru.ru_maxrss / 1024.0,
            "peak_rss_mb_max_child": max((p["max_rss_mb"] or 0.0) for p in procs.values()) if procs else None,
            "sum_peak_rss_mb": sum((p["max_rss_mb"] or 0.0) for p in procs.values()) + self_ru.ru_maxrss / 1024.0,
            "messages": counts, "messages_per_step": (n_msgs / k_done) if (n_msgs and k_done) else None,
            "realtime_info": [m.text for m in mon.infos], "processes": procs,
        }

    def _metrics(self, summary: dict) -> dict:
        from . import bag
        from .cli import _save_timeseries
        from .metrics import MetricsConfig, compute_metrics, write_metrics
        rec, sc = bag.read_run_record(self.out / "bag")
        cfg = MetricsConfig.from_scenario(sc)
        metrics = compute_metrics(rec, cfg)
        metrics["wall_time_s"] = summary["wall_steps_s"]
        metrics["real_time_factor"] = summary["real_time_factor"]
        _save_timeseries(rec, cfg, self.out / "timeseries.npz")
        write_metrics(metrics, self.out / "metrics.json")
        if self.figures:
            from .figures import write_figures
            write_figures(rec, cfg, self.out / "figures")
        return metrics


def _counts(recorder: Any) -> dict | None:
    if recorder is None:
        return None
    try:
        c = recorder.counts()
    except Exception:  # noqa: BLE001
        return None
    return {str(k): int(v) for k, v in dict(c).items()}


def _counts_text(recorder: Any) -> str:
    c = _counts(recorder) or {}
    return ", ".join(f"{k}: {v}" for k, v in sorted(c.items()))


def _write_json(path: Path, data: dict) -> None:
    from .atomic import write_text
    write_text(path, json.dumps(data, indent=2, default=str) + "\n")
