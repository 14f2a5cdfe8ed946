"""``usvf run``: start the distributed system, record it, end it cleanly, compute its metrics.

Isolation modes (processes started, all with ``--ros-args --params-file <usvf params file>``):

* ``process``: one process per node, 2N + 1 children (``plant_node``, ``guidance_node``,
  ``controller_node`` console scripts);
* ``vessel``: the plant plus one host process per vessel (``python -m usv_tools.hosts vessel``);
* ``single``: one host process with every node (``python -m usv_tools.hosts single``).

The monitor (``/usvf_run``: events and /clock) and the recorder run in this process on one Context
and executor, spun by the main loop with timeouts (never a blocking wait). Both exist before the
first child starts, so the children's first discovery announcements already find them. Children get
their own session (a terminal's Ctrl-C reaches only the orchestrator, which then stops them in
order: SIGINT, SIGTERM, SIGKILL) and die with it (PR_SET_PDEATHSIG). Their stdout/stderr go to
``DIR/logs/<name>.log``.

How a run ends is decided from facts that do not depend on discovery timing:

* a child exits 0 only after the plant's DONE (the plant after its step K, every other node and
  host on the DONE event), so any exit 0 proves the run complete even when the monitor never
  heard the DONE event; a FATAL event or a non-zero exit is a failure (exit 3 is a node's FATAL);
* after the stop (DONE, FATAL, failure or SIGINT/SIGTERM) and once every child has ended, the
  recorder *drains*: the executor is spun until nothing new arrives for ``DRAIN_IDLE_S`` (bounded
  by ``--drain-timeout``), so what the nodes published before the stop, the FATAL event among it,
  is in the bag; ``run.json`` reports the drain (messages, seconds, whether it went idle);
* ``wall_steps_s`` and ``real_time_factor`` are the plant's own clock of the stepping phase (the
  figures of its DONE text, from the event or, when the event was not heard, from its log).
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import logging
import os
import re
import resource
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import yaml

import rclpy
from rclpy.context import Context
from rclpy.signals import SignalHandlerOptions
from rosgraph_msgs.msg import Clock
from usv_formation_msgs.msg import RunEvent

from usv_core import protocol as proto
from usv_core.atomic import write_text
from usv_core.auth import KEY_FILE_NAME, create_key_file
from usv_core.health import liveness_change, realtime_verdict
from usv_core.protocol import ExitCode
from usv_core.scenario import Scenario
from usv_runtime import ros_common as rc
from usv_runtime.node_runtime import make_executor
from usv_runtime.secure import KEY_FILE_ENV, auth_node
from usv_sim.plant_node import expected_graph

from .bag import BagDiskFullError
from .rundecode import read_run_record
from .topics import expected_topics
from .domains import DISCOVERY_WAIT_S, acquire_domain
from .respawn import rejoin_verdict
from .hosts import node_cli_args
from .params import write_params
from .recorder import Recorder
from .results import write_results

log = logging.getLogger("usvf.run")

ISOLATIONS = ("process", "vessel", "single")
EXIT_OK, EXIT_FAILED, EXIT_FATAL, EXIT_INTERRUPTED = 0, 1, 3, 130
EXIT_DISK_FULL = int(ExitCode.DISK_FULL)
#: A realtime run that completed degraded: a node stalled or too many missed deadlines.
EXIT_DEGRADED = int(ExitCode.DEGRADED)
#: Seconds: children's own exit after DONE, then after SIGINT, after SIGTERM (then SIGKILL).
STOP_GRACE = (5.0, 3.0, 2.0)
#: Seconds without a new message (every child ended) after which the recorder counts as drained.
DRAIN_IDLE_S = 0.5
#: Seconds a failed child's FATAL event may take to arrive (only for the message naming the cause).
EVENT_GRACE_S = 5.0
#: Seconds an interrupted run waits, before it stops the nodes, for the recorder to match every
#: publisher still alive (a writer delivers its history only to matched readers).
SETTLE_S = 10.0
#: The plant's DONE text (usv_sim.plant_node.PlantNode._done): steps, sim time, its own wall clock.
DONE_TEXT = re.compile(r"done: K = (?P<K>\d+) steps, t = (?P<t>[-+0-9.eE]+) s in (?P<wall>[-+0-9.eE]+) s wall")
#: The plant's realtime INFO text (deadline statistics), also in its log.
REALTIME_INFO_TEXT = re.compile(r"realtime: \d+ of \d+ deadlines missed.*")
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
    N = sc.N
    hosts = [sys.executable, "-m", "usv_tools.hosts"]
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
        ns = proto.ns(i)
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


def _stopped(c: Child) -> bool:
    """The child is alive and stopped (state T or t in /proc: SIGSTOP, a tracer)."""
    if c.proc is None or c.returncode is not None:
        return False
    try:
        stat = Path(f"/proc/{c.proc.pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2:][:1] in ("T", "t")


def lockstep_no_step_timeout(step_timeout: float | None) -> float:
    """Seconds without a new lockstep step after which ``usvf run`` fails: three node step timeouts
    (default 30 s each), so that a node's own FATAL always comes first."""
    return 3.0 * (step_timeout if step_timeout is not None else 30.0)


class Monitor:
    """The orchestrator's own node: /usvf/events and /clock (progress)."""

    def __init__(self, ctx: Context, dt_ns: int, key_file: str = "", k_max: int | None = None) -> None:
        self.RunEvent = RunEvent
        #: /clock carries no run id (rosgraph_msgs/Clock): a time outside 0..K steps is no clock of this
        #: run's plant (e.g. a replay's wall-clock stamps on a shared domain) and is ignored
        self.k_max = k_max
        # events are checked with the run's key: a forged DONE or FATAL is dropped (and counted)
        self.node = auth_node("usvf_run", key_file, context=ctx, start_parameter_services=False)
        self.dt_ns = dt_ns
        self.k = -1
        self.t_first_clock: float | None = None
        self.t_last_clock: float | None = None
        self.done: Any = None
        self.t_done: float | None = None
        self.fatal: Any = None
        self.infos: list[Any] = []
        self.warns: list[Any] = []
        self.n_events = 0
        self.node.create_subscription(RunEvent, proto.EVENTS, self._on_event, rc.event_qos())
        self.node.create_subscription(Clock, proto.CLOCK, self._on_clock, rc.progress_qos())

    def publisher(self) -> Callable[[int, int, str], None]:
        """A function publishing a WARN RunEvent (vessel, k, text) from this node (--respawn)."""
        from usv_runtime import ros_common as rc
        from usv_core import protocol as proto
        pub = self.node.create_publisher(self.RunEvent, proto.EVENTS, rc.event_qos())
        name = self.node.get_fully_qualified_name()

        def publish(vessel: int, k: int, text: str) -> None:
            ev = self.RunEvent(level=1, node=name, vessel_id=int(vessel), k=max(0, int(k)), text=text)
            ev.header.stamp.sec, ev.header.stamp.nanosec = divmod(max(0, int(k)) * self.dt_ns, 1_000_000_000)
            pub.publish(ev)
        return publish

    def _on_event(self, msg: Any) -> None:
        self.n_events += 1
        if msg.level == RunEvent.DONE and self.done is None:
            self.done, self.t_done = msg, time.monotonic()
        elif msg.level == RunEvent.FATAL and self.fatal is None:
            self.fatal = msg
        elif msg.level == RunEvent.INFO:
            self.infos.append(msg)
        elif msg.level == RunEvent.WARN:
            self.warns.append(msg)

    def _on_clock(self, msg: Any) -> None:
        now = time.monotonic()
        ns = msg.clock.sec * 1_000_000_000 + msg.clock.nanosec
        k = round(ns / self.dt_ns)
        if self.k_max is not None and not 0 <= k <= self.k_max:
            return
        if self.t_first_clock is None:
            self.t_first_clock = now
        self.t_last_clock = now
        self.k = max(self.k, k)


@dataclass
class Drain:
    """What the recorder took in after the stop (every child ended), until nothing more came."""

    messages: int = 0  #: messages recorded during the drain
    seconds: float = 0.0
    idle: bool = True  #: False: the bound ended it while messages were still arriving

    def to_json(self) -> dict:
        """run.json form."""
        return {"messages": self.messages, "seconds": round(self.seconds, 3), "idle": self.idle}


class Orchestrator:
    """One ``usvf run``: children, recorder, progress, shutdown, metrics."""

    def __init__(self, sc: Scenario, out: Path, *, mode: str = "lockstep", isolation: str = "process",
                 domain_id: int | None = None, step_timeout: float | None = None, record: bool = True,
                 figures: bool = True, executor: str = "events", graph_timeout: float | None = None,
                 drain_timeout: float = 60.0, progress: Callable[..., None] | None = None,
                 stream: Any = None, extra_nodes: Callable[[Any], list[Any]] | None = None,
                 hosts: Any = None, supervisor: Any = None, radio: str = "reliable",
                 insecure: bool = False, max_missed_fraction: float = 0.01,
                 stale_periods: int | None = None, discovery_wait: float | None = None) -> None:
        if isolation not in ISOLATIONS:
            raise ValueError(f"isolation: one of {', '.join(ISOLATIONS)}, got {isolation!r}")
        self.sc, self.out, self.mode, self.isolation = sc, Path(out), mode, isolation
        self.domain_id, self.step_timeout, self.record, self.figures = domain_id, step_timeout, record, figures
        self.executor_kind, self.graph_timeout, self.drain_timeout = executor, graph_timeout, drain_timeout
        self.progress = progress
        #: s of discovery before the domain counts as free (None: usv_tools.domains.DISCOVERY_WAIT_S)
        self.discovery_wait = discovery_wait
        self.extra_nodes = extra_nodes  #: ctx -> nodes spun beside the recorder (e.g. the Foxglove live view)
        self.stream = stream if stream is not None else sys.stderr
        self.children: list[Child] = []
        self.interrupted: int | None = None
        self.K = sc.sim.K
        #: ``usvf run --hosts netns``: a usv_tools.netns.NetnsHosts (one network namespace per host)
        self.net = hosts
        #: ``--respawn`` / ``--kill``: a usv_tools.respawn.Supervisor (realtime)
        self.supervisor = supervisor
        self.radio = radio  #: QoS of the broadcasts (usv_core.protocol.RADIOS)
        self._env_cache: dict[str, str] | None = None
        self.insecure = insecure
        self.max_missed_fraction = max_missed_fraction
        self.stale_periods = stale_periods
        self.lease: Any = None  #: usv_tools.domains.DomainLease of the run
        self.run_key: Any = None  #: usv_core.auth.RunKey of the run

    # ---- processes -------------------------------------------------------------------------
    def _env(self) -> dict[str, str]:
        env = dict(os.environ)
        env["PYTHONUNBUFFERED"] = "1"
        env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
        env[KEY_FILE_ENV] = str(self.key_file.resolve())
        return env if self.net is None else self.net.child_env(env)

    def _spawn(self, c: Child, env: dict[str, str], *, append: bool = False) -> None:
        c.log.parent.mkdir(parents=True, exist_ok=True)
        with open(c.log, "ab" if append else "wb") as fh:
            fh.write(("$ " + " ".join(c.argv) + "\n").encode())
            fh.flush()
            c.proc = subprocess.Popen(c.argv, stdin=subprocess.DEVNULL, stdout=fh, stderr=subprocess.STDOUT,
                                      env=env, start_new_session=True, preexec_fn=_pdeathsig(), cwd=self.out)
        c.returncode, c.signalled, c.t_exit = None, False, None

    @property
    def key_file(self) -> Path:
        """The run's key file (mode 0600, beside the bag, never in it)."""
        return self.out / KEY_FILE_NAME

    def _start(self, env: dict[str, str]) -> None:
        self._env_cache = env
        for c in self.children:
            self._spawn(c, env)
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

    def _drain(self, spin: Callable[[float], None], recorder: Recorder, mon: Monitor, bound_s: float) -> Drain:
        """Spin until the recorder has taken in what the (ended) children published: no new message
        for ``DRAIN_IDLE_S`` and at least 5 spins in a row (a descheduled process is no idle one)."""
        t0 = time.monotonic()
        r0 = _total(recorder)
        last = r0 + mon.n_events
        t_last, quiet = t0, 0
        while True:
            spin(0.05)
            now = time.monotonic()
            n = _total(recorder) + mon.n_events
            if n != last:
                last, t_last, quiet = n, now, 0
            else:
                quiet += 1
            idle = now - t_last >= DRAIN_IDLE_S and quiet >= 5
            if idle or now - t0 > bound_s:
                return Drain(messages=_total(recorder) - r0, seconds=now - t0, idle=idle)

    def _settle(self, spin: Callable[[float], None], recorder: Recorder, k_stop: int) -> dict:
        """Interrupted: before any node is stopped, wait until the recorder has matched every publisher
        of the expected graph whose process is alive and holds every step up to ``k_stop`` (the
        plant's step when the signal came) of every vessel; bounded by SETTLE_S. Only a matched
        writer hands its samples (and its transient-local history) to the bag: a node stopped
        before the recorder matched it would take what it had published with it."""
        t0 = time.monotonic()
        want: dict[str, int] = {}
        alive = {n for c in self._alive() for n in c.nodes}
        for ex in expected_graph(self.sc, recorder=True, viz=False):
            n = len(ex.publishers & alive)
            if n and ex.topic in recorder.matched_publishers():
                want[ex.topic] = n
        t_end = t0 + SETTLE_S
        while True:
            have = recorder.matched_publishers()
            missing = sorted(t for t, n in want.items() if have.get(t, 0) < n)
            # (realtime skips steps by design: there only the matching is waited for)
            behind = [] if missing or self.mode == proto.REALTIME else recorder.steps_behind(k_stop)
            if not (missing or behind) or time.monotonic() > t_end or not self._alive():
                break
            spin(0.05)
            self._reap()
        if missing or behind:
            log.warning("recorder after %.0f s: unmatched publishers on %s; steps < %d missing on %s", SETTLE_S,
                        ", ".join(missing[:10]) or "none", k_stop, ", ".join(behind[:10]) or "none")
        return {"seconds": round(time.monotonic() - t0, 3), "k_stop": k_stop, "topics": len(want),
                "unmatched": missing, "behind": behind}

    # ---- the run ---------------------------------------------------------------------------
    def run(self) -> RunResult:
        """Start everything, wait for DONE and a complete bag (or a failure / a signal), clean up."""
        out = self.out
        if (out / "bag").exists():
            raise FileExistsError(f"{out / 'bag'} exists: choose another --out (a run never overwrites a bag)")
        os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
        # one run per domain: a lock held for the run's life, and no system node on it now (DomainBusy)
        # (--hosts netns: the lock only; the graph check would create a participant outside the run's network)
        self.lease = acquire_domain(self.domain_id, check_graph=self.net is None,
                                    wait_s=DISCOVERY_WAIT_S if self.discovery_wait is None else self.discovery_wait)
        try:
            return self._run_on_domain(write_params)
        finally:
            self.lease.release()

    def _run_on_domain(self, write_params: Callable[..., Any]) -> RunResult:
        out = self.out
        os.environ["ROS_DOMAIN_ID"] = str(self.lease.domain_id)
        out.mkdir(parents=True, exist_ok=True)
        if self.key_file.exists():
            self.key_file.unlink()
        self.run_key = create_key_file(self.key_file, insecure=self.insecure)
        if self.insecure:
            print(f"usvf run: --insecure: messages are NOT authenticated (run id {self.run_key.run_id} only)",
                  file=self.stream)
        params = out / "params"
        write_params(self.sc, params)
        if self.radio != "reliable":
            _set_guidance_parameter(params, self.sc.N, "radio", self.radio)
        plant_args: list[str] = []
        if not self.record:
            plant_args += ["-p", "recorder:=false"]
        if self.stale_periods is not None:
            plant_args += ["-p", f"stale_periods:={int(self.stale_periods)}"]
        if self.supervisor is not None:  # a respawned node shares its name with its dead predecessor for a while
            plant_args += ["-p", "fleet_check:=false"]
        if self.graph_timeout is not None:
            plant_args += ["-p", f"expected_graph_timeout:={float(self.graph_timeout)!r}"]
        self.children = plan_children(self.sc, params.resolve(), out / "logs", isolation=self.isolation,
                                      mode=self.mode, step_timeout=self.step_timeout, plant_args=plant_args,
                                      executor=self.executor_kind)
        if self.net is not None:
            for c in self.children:
                c.argv = self.net.wrap(c.name, c.argv)

        def on_signal(signum: int, _frame: Any) -> None:
            if self.interrupted is None:
                self.interrupted = signum

        # SIGHUP (terminal or ssh connection closed) stops the run like SIGTERM: bag closed, run.json
        old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
        try:
            if self.net is not None:
                self.net.up()
            # --hosts netns: the monitor and recorder live in the shore station's namespace
            with self.net.dds_side() if self.net is not None else contextlib.nullcontext():
                return self._supervise(time.monotonic(), time.process_time())
        finally:
            if self.net is not None:
                self.net.down()
            for s, h in old.items():
                signal.signal(s, h)

    def _supervise(self, t0: float, c0: float) -> RunResult:
        ctx = Context()
        rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
        recorder: Recorder | None = None
        mon: Monitor | None = None
        drain: Drain | None = None
        settle: dict | None = None
        extra: list[Any] = []  #: --foxglove: the live view's node(s), spun with the recorder
        try:
            # the monitor and the recorder exist before any child: the children's first discovery
            # announcements find them (a participant created later is found only at the others'
            # next periodic announcement, seconds later)
            mon = Monitor(ctx, round(self.sc.sim.dt_ctrl * 1e9), str(self.key_file), k_max=self.K)
            if self.supervisor is not None:
                self.supervisor.publish = mon.publisher()
            if self.record:
                recorder = Recorder(bag_dir=self.out / "bag", topics=expected_topics(self.sc), mode=self.mode,
                                    n_vessels=self.sc.N, steps=self.K, context=ctx, run_key=self.run_key,
                                    guid_every=self.sc.sim.guid_every)
            if self.extra_nodes is not None:
                extra = list(self.extra_nodes(ctx))
            ex = make_executor(self.executor_kind, ctx)
            for n in (mon.node, *([recorder] if recorder is not None else []), *extra):
                ex.add_node(n)

            disk_full: list[BagDiskFullError] = []

            def spin(t: float) -> None:
                try:
                    ex.spin_once(timeout_sec=t)
                except BagDiskFullError as exc:  # the recorder's bag is closed with what fit
                    disk_full.append(exc)
                    if recorder is not None:
                        recorder.close()

            spin(0.0)
            self._start(self._env())
            failure: str | None = None
            code = EXIT_OK
            finished: list[Child] = []  #: children that exited 0: each proves the plant's DONE
            t_done: float | None = None
            t_poll = 0.0
            t_prog = 0.0
            n_warned = n_info = 0
            stalled: set[str] = set()  # nodes the plant reported stalled and not yet recovered
            self._cpu_steps0 = None
            # lockstep watchdog: every node times out on a step it has begun, but a process that is alive
            # and not scheduled (SIGSTOP, a debugger) starts no step: no progress this long is a failure
            no_step_s = lockstep_no_step_timeout(self.step_timeout)
            while True:
                spin(0.05)
                now = time.monotonic()
                # (lockstep: one /clock per step, so the last one heard is the last step's time)
                if (self.mode == proto.LOCKSTEP and mon.t_last_clock is not None and mon.done is None
                        and not finished and now - mon.t_last_clock > no_step_s):
                    code = EXIT_FAILED
                    failure = (f"no lockstep step for {now - mon.t_last_clock:.0f} s (> {no_step_s:g} s) "
                               f"after k = {mon.k}, yet no process ended: one is alive but not running; stopped: "
                               + (", ".join(c.label for c in self.children if _stopped(c)) or "none seen"))
                    break
                if self._cpu_steps0 is None and mon.t_first_clock is not None:
                    self._cpu_steps0 = self._cpu_so_far(c0)  # the start-up's CPU, left out of cpu_steps_per_step_ms
                if disk_full:
                    code, failure = EXIT_DISK_FULL, str(disk_full[0])
                    break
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
                    if self.supervisor is not None and mon.done is None and mon.fatal is None:
                        ended = self._tend(mon, ended)
                    if self.net is not None and self.mode == "realtime":
                        self.net.tick(max(mon.k, 0) * self.sc.sim.dt_ctrl)  # comms.outages on the wire
                    bad = [c for c in ended if c.returncode != 0]
                    if bad:
                        code, failure = self._failure_of(bad, mon, spin)
                        break
                    zero = [c for c in ended if c.returncode == 0]
                    if zero and not self._done_proven(mon, spin):
                        code, failure = EXIT_FAILED, self._describe_exit(zero[0], mon.k)
                        break
                    finished += zero
                # realtime liveness of the plant (stall: WARN, at once; recovery: INFO) for the progress line
                for ev in mon.warns[n_warned:]:
                    change = liveness_change(ev.text)
                    if change is not None:
                        stalled.add(change[0])
                        print(f"usvf run: WARN: {ev.text} (k = {ev.k})", file=self.stream)
                n_warned = len(mon.warns)
                for ev in mon.infos[n_info:]:
                    change = liveness_change(ev.text)
                    if change is not None and not change[1]:
                        stalled.discard(change[0])
                n_info = len(mon.infos)
                if self.progress is not None and now - t_prog > 0.5 and mon.k >= 0:
                    t_prog = now
                    self.progress(min(mon.k, self.K), self.K,
                                  note="stalled: " + ", ".join(sorted(stalled)) if stalled else "")
                if mon.done is not None or finished:
                    t_done = t_done or mon.t_done or now
                    if recorder is None or self.mode == proto.REALTIME or recorder.complete(self.K):
                        # realtime: nothing is guaranteed complete; the drain below keeps what came
                        break
                    if now - t_done > self.drain_timeout:
                        code = EXIT_FAILED
                        failure = (f"recorder incomplete {self.drain_timeout:g} s after DONE: counts "
                                   f"{_counts_text(recorder)}")
                        break
            if self.progress is not None and failure is None:
                self.progress(self.K, self.K)
            settle: dict | None = None
            if recorder is not None and code == EXIT_INTERRUPTED:
                settle = self._settle(spin, recorder, max(mon.k, 0))
            # after DONE or a FATAL every node ends on its own (and first hands its last messages
            # over); after a crash or a signal the rest are stopped at once
            self._stop_children(spin, own_exit=STOP_GRACE[0] if code in (EXIT_OK, EXIT_FATAL) else 0.0)
            if failure is None:
                late = [c for c in self.children if c.returncode not in (0, None) and not c.signalled]
                if late:
                    code, failure = self._failure_of(late, mon, spin)
            if recorder is not None:
                drain = self._drain(spin, recorder, mon, self.drain_timeout)
                if not drain.idle:
                    log.warning("recorder still receiving %.1f s after the stop: closing the bag", drain.seconds)
            counts = _counts(recorder)
            if recorder is not None:
                try:
                    recorder.close()
                except BagDiskFullError as exc:
                    code, failure = EXIT_DISK_FULL, str(exc)
            summary = self._summary(mon, t0, c0, counts, done=mon.done is not None or bool(finished), t_done=t_done)
            if drain is not None:
                summary["drain"] = drain.to_json()
            if settle is not None:
                summary["settle"] = settle
            health, degraded = realtime_verdict([m.text for m in mon.infos], self.max_missed_fraction)
            if health is not None:
                summary["realtime_health"] = health
                print(f"usvf run: realtime: {health['missed']} of {health['ticks']} deadlines missed (worst "
                      f"lateness {health['worst_late_ms']} ms, p99 {health.get('p99_late_ms')} ms, tick to tick); "
                      f"stalled nodes: "
                      f"{', '.join(health['stalled']) or 'none'}", file=self.stream)
            if degraded is not None and code == EXIT_OK:
                code, failure = EXIT_DEGRADED, degraded
            summary["domain_id"] = self.lease.domain_id
            summary["run_id"] = self.run_key.run_id
            summary["auth"] = {
                "mode": "hmac-sha256-128" if self.run_key.secure else "off (--insecure): NOT authenticated",
                "events_rejected": dict(mon.node.auth_counts),
                "recorder_rejected": dict(getattr(recorder, "rejected", {}) or {}),
            }
        finally:
            for n in (*extra, *([recorder] if recorder is not None else []), *([mon.node] if mon is not None else [])):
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
        run_json = {**summary, "exit_code": code, "failure": failure}
        try:
            _write_json(self.out / "run.json", run_json)
        except OSError as exc:  # a full disk may leave no room even for run.json
            log.error("could not write %s: %s", self.out / "run.json", exc)
        if code in (EXIT_OK, EXIT_DEGRADED) and self.record:
            result.metrics = self._metrics(summary, run_json)
        return result

    def _tend(self, mon: Any, ended: list[Child]) -> list[Child]:
        """--kill and --respawn: due kills, restarts; the ended children that are failures."""
        sup = self.supervisor
        by_name = {c.name: c for c in self.children}
        for kill in sup.due_kills(max(mon.k, 0) * self.sc.sim.dt_ctrl):
            c = by_name.get(kill.name)
            if c is not None and c.proc is not None and c.returncode is None:
                log.info("killing %s at t = %.2f s (--kill)", c.label, max(mon.k, 0) * self.sc.sim.dt_ctrl)
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(c.proc.pid, signal.SIGKILL)
        failures = [c for c in ended if not sup.on_death(c, mon.k, c.describe_exit())]
        for name in sup.due_restarts():
            c = by_name[name]
            self._spawn(c, self._env_cache or self._env(), append=True)
            sup.restarted(c, mon.k)
            log.info("restarted %s (pid %d)", c.label, c.proc.pid)  # type: ignore[union-attr]
        return failures

    def _done_proven(self, mon: Monitor, spin: Callable[[float], None]) -> bool:
        """A child exited 0: the plant's DONE (event, or its "done:" line in the plant's log, written
        before the event is published) proves the run complete. Waited for up to EVENT_GRACE_S."""
        t_end = time.monotonic() + EVENT_GRACE_S
        while True:
            if mon.done is not None or DONE_TEXT.search(self._plant_log()):
                return True
            if time.monotonic() > t_end:
                return False
            for _ in range(4):
                spin(0.05)

    def _failure_of(self, bad: Sequence[Child], mon: Monitor, spin: Callable[[float], None]) -> tuple[int, str]:
        """(exit code, text) of children that ended with a non-zero code: the FATAL event on its way
        names the cause best (waited for up to EVENT_GRACE_S); else exit 3 is a node's FATAL whose
        event did not reach us, and the end of its log names the cause."""
        t_end = time.monotonic() + EVENT_GRACE_S
        while mon.fatal is None and time.monotonic() < t_end:
            spin(0.05)
        if mon.fatal is not None:
            return EXIT_FATAL, self._describe_fatal(mon.fatal)
        fatal = [c for c in bad if c.returncode == EXIT_FATAL]
        return (EXIT_FATAL if fatal else EXIT_FAILED), self._describe_exit((fatal or list(bad))[0], mon.k)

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

    def _plant_log(self) -> str:
        c = self._child_of("/plant_node")
        try:
            return c.log.read_text(errors="replace") if c is not None else ""
        except OSError:
            return ""

    def plant_clock(self, mon: Monitor) -> tuple[float | None, list[str]]:
        """(wall s of the stepping phase by the plant's own clock, realtime INFO texts): from the
        DONE and INFO events, or from the plant's log when the events were not heard."""
        done_text = mon.done.text if mon.done is not None else ""
        infos = [m.text for m in mon.infos]
        log_text = None
        if not DONE_TEXT.search(done_text) or (self.mode == proto.REALTIME and not infos):
            log_text = self._plant_log()
        m = DONE_TEXT.search(done_text) or (DONE_TEXT.search(log_text) if log_text else None)
        if not infos and log_text:
            infos = [x.group(0).strip() for x in REALTIME_INFO_TEXT.finditer(log_text)][:1]
        return (float(m.group("wall")) if m else None), infos

    def _cpu_so_far(self, c0: float) -> float | None:
        """CPU seconds of every running child (from /proc) and of this process since ``c0``; None off Linux."""
        tck = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
        total = time.process_time() - c0
        for c in self._alive():
            try:
                fields = Path(f"/proc/{c.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()  # type: ignore[union-attr]
            except (OSError, IndexError):
                return None
            total += (int(fields[11]) + int(fields[12])) / tck  # utime, stime (fields 14, 15 of stat)
        return total

    def _summary(self, mon: Monitor, t0: float, c0: float, counts: dict | None, *, done: bool,
                 t_done: float | None) -> dict:
        plant_wall, infos = self.plant_clock(mon) if done else (None, [m.text for m in mon.infos])
        k_done = self.K if done else max(mon.k, 0)
        sim_t = k_done * self.sc.sim.dt_ctrl
        if plant_wall is not None and plant_wall > 0:
            wall_steps, clock = plant_wall, "plant"
        else:  # no DONE (failure, interrupt): the orchestrator's view of the /clock ticks
            t_a = mon.t_first_clock or t0
            t_b = t_done or mon.t_last_clock or time.monotonic()
            wall_steps, clock = max(1e-9, t_b - t_a), "orchestrator"
        t_end_steps = t_done or mon.t_last_clock
        startup = (t_end_steps - t0 - wall_steps) if (t_end_steps is not None and clock == "plant") else (
            (mon.t_first_clock - t0) if mon.t_first_clock else None)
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
            "wall_total_s": time.monotonic() - t0, "wall_steps_s": wall_steps, "wall_steps_clock": clock,
            "real_time_factor": sim_t / wall_steps if k_done else None,
            "startup_s": max(0.0, startup) if startup is not None else None,
            "cpu_children_s": cpu_children, "cpu_orchestrator_s": cpu_self,
            "cpu_per_step_ms": 1e3 * (cpu_children + cpu_self) / k_done if k_done else None,
            #: the same without the start-up (CPU from the first /clock tick on): the cost of a step itself
            "cpu_steps_per_step_ms": (1e3 * (cpu_children + cpu_self - self._cpu_steps0) / k_done
                                      if k_done and getattr(self, "_cpu_steps0", None) is not None else None),
            "orchestrator_max_rss_mb": self_ru.ru_maxrss / 1024.0,
            "peak_rss_mb_max_child": max((p["max_rss_mb"] or 0.0) for p in procs.values()) if procs else None,
            "sum_peak_rss_mb": sum((p["max_rss_mb"] or 0.0) for p in procs.values()) + self_ru.ru_maxrss / 1024.0,
            "messages": counts, "messages_per_step": (n_msgs / k_done) if (n_msgs and k_done) else None,
            "done_event_heard": mon.done is not None,
            "realtime_info": infos, "processes": procs,
            **({"network": self.net.report()} if self.net is not None else {}),
            **({"respawn": self.supervisor.log} if self.supervisor is not None else {}),
        }

    def _metrics(self, summary: dict, run_json: dict) -> dict:
        rec, sc = read_run_record(self.out / "bag")
        metrics = write_results(self.out, rec, sc, wall_time_s=summary["wall_steps_s"],
                                real_time_factor=summary["real_time_factor"], figures=self.figures).metrics
        if self.supervisor is not None:
            self._judge_rejoin(rec, sc, run_json)
        return metrics

    def _judge_rejoin(self, rec: Any, sc: Scenario, run_json: dict) -> None:
        """--respawn: no pair below R_lo, each restarted vessel back in its slot in time (added to
        ``run_json``, the content of run.json, which is written again)."""
        verdict = rejoin_verdict(rec, sc, self.supervisor.log)
        if verdict is None:
            return
        for v in verdict["vessels"]:
            back = v["back_in_slot_after_s"]
            print(f"usvf run: vessel {v['vessel']} restarted at t = {v['t_restart']:g} s: "
                  + (f"back in its slot {back:g} s later" if back is not None else
                     "not back in its slot" + ("" if v["judged"] else f" before the record ends "
                                               f"(t = {verdict['record_ends_s']:g} s): not judged"))
                  + f" (limit {verdict['within_s']:g} s); min pair distance {verdict['min_pair_distance']:g} m "
                  f"(R_lo = {verdict['R_lo']:g} m): " + ("PASS" if verdict["pass"] else
                                                        "FAIL" if verdict["judged"] else "not judged"),
                  file=self.stream)
        try:
            _write_json(self.out / "run.json", {**run_json, "rejoin": verdict})
        except OSError as exc:
            log.error("could not add the rejoin verdict to %s: %s", self.out / "run.json", exc)


def _set_guidance_parameter(params: Path, n: int, name: str, value: Any) -> None:
    """Add one parameter to every guidance node's params file (``--radio``)."""
    for i in range(1, n + 1):
        path = params / f"usv{i}_guidance.yaml"
        doc = yaml.safe_load(path.read_text())
        doc[f"/usv{i}/guidance_node"]["ros__parameters"][name] = value
        write_text(path, yaml.safe_dump(doc, sort_keys=False, default_flow_style=None))


def _total(recorder: Recorder) -> int:
    return sum(recorder.counts().values())


def _counts(recorder: Recorder | None) -> dict | None:
    if recorder is None:
        return None
    return {str(k): int(v) for k, v in dict(recorder.counts()).items()}


def _counts_text(recorder: Recorder | None) -> str:
    c = _counts(recorder) or {}
    return ", ".join(f"{k}: {v}" for k, v in sorted(c.items()))


def _write_json(path: Path, data: dict) -> None:
    write_text(path, json.dumps(data, indent=2, default=str) + "\n")
