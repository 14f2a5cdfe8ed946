"""``plant_node``: the whole fleet's plant (P1)-(P3), sensing, reference and /clock (docs/PROTOCOL.md).

A thin node around :class:`usv_sim.model.FleetPlant`: it publishes what the guidance and
controller nodes measure, collects every vessel's quantized input and integrates one control
interval with ``Q = n * o`` held.

Lockstep (default) is a state machine driven only by callbacks and steady-clock timers (the
executor is never blocked): ``GRAPH`` (wait until every expected publisher and subscriber is
visible) -> ``RECORDER`` (flow control: recorder progress >= k - RECORDER_WINDOW) -> publish step
k -> ``INPUTS`` (wait for quantized_input k of every vessel) -> advance, k += 1 -> ``RECORDER``
... -> state K -> ``DRAIN`` (with the recorder: wait until its progress is K, i.e. the bag holds every
message of the run; the vessel nodes end on DONE, and a writer that ends takes its unsent samples
with it) -> DONE. Realtime: ``GRAPH`` as in lockstep (and every state publisher matched:
realtime data is VOLATILE, so a node or the recorder that is not there yet would miss step 0),
then a wall-clock timer at dt_ctrl publishes step k and integrates with the latest input levels
(zero until the first); late ticks are counted.

The node is a :class:`usv_runtime.node_runtime.RuntimeNode` and :func:`main` is
:func:`usv_runtime.node_runtime.run_main`: exit codes (:class:`usv_core.protocol.ExitCode`) 0 done
or stopped by SIGINT/SIGTERM, 1 unexpected exception in a callback, 2 bad parameters or scenario,
3 FATAL (timeout, bad data, a FATAL event of another node).
"""

from __future__ import annotations

import functools
import json
import math
import os
import re
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import yaml
from nav_msgs.msg import Odometry, Path
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import String, UInt64
from usv_formation_msgs.msg import (Contacts, FormationReference, GuidanceCommand, Obstacles, QuantizedInput, RunEvent,
                                    VesselState)
from usv_runtime import ros_common as rc
from usv_core import protocol as proto
from usv_core.protocol import ExitCode
from usv_runtime.node_runtime import RuntimeNode, run_main, stamp
from usv_runtime.ros_common import ParameterError
from usv_runtime.secure import KEY_FILE_ENV, AuthMixin
from usv_core.auth import AuthError, Verdict
from usv_core.runs import other_run_nodes
from usv_core.health import HEALTH_PREFIX, Liveness, TickDeadlines
from visualization_msgs.msg import MarkerArray

from . import fleet, viz
from .failsafe import InputHold
from usv_guidance.degradation import EdgeClasses
from usv_core.comms import LinkModel, steps_floor
from usv_core.scenario import CommsCfg, Scenario, ScenarioError, load_scenario, scenario_to_dict
from .viz import yaw_quaternion  # noqa: F401 - shared with the display paths (and re-exported)

NODE_NAME = proto.PLANT_NODE
RECORDER_NODE = proto.RECORDER_NODE
#: Period of the graph poll and of the timeout watchdog (steady clock), s.
GRAPH_POLL_S = 0.1
#: Period of the check for another run's nodes on the domain (steady clock), s.
FLEET_CHECK_S = 0.25
_SYSTEM_NODE = re.compile(r"(^|/)usv\d+/(guidance|controller)_node$|(^|/)plant_node$|(^|/)usvf_recorder$")

# lockstep phases
GRAPH, RECORDER, INPUTS, DRAIN, FINISHED = "graph", "recorder", "inputs", "drain", "finished"


def guidance_fqn(i: int, fleet_ns: str = proto.FLEET_NS) -> str:
    """Fully qualified name of vessel i's guidance node."""
    return proto.join(proto.ns(i, fleet_ns), proto.GUIDANCE_NODE)


def controller_fqn(i: int, fleet_ns: str = proto.FLEET_NS) -> str:
    """Fully qualified name of vessel i's controller node."""
    return proto.join(proto.ns(i, fleet_ns), proto.CONTROLLER_NODE)


@dataclass
class Expectation:
    """The nodes that must publish / subscribe a topic before the run starts (lockstep, k = 0)."""

    topic: str
    publishers: set[str] = field(default_factory=set)
    subscribers: set[str] = field(default_factory=set)


def expected_graph(sc: Scenario, *, plant: str = "/plant_node", recorder: bool = True,
                   viz: bool = True, fleet_ns: str = proto.FLEET_NS) -> list[Expectation]:
    """Every expected endpoint of docs/PROTOCOL.md's topic table, by fully qualified node name.

    ``fleet_ns``: the fleet's namespace (the plant's); every name but /clock is in it.
    ``viz``: the plant publishes /usv<i>/path and /usvf/markers (viz_rate > 0); their only
    expected subscriber is the recorder (a viewer such as foxglove_bridge is never waited for)."""
    rec = {proto.join(fleet_ns, proto.RECORDER_NODE)} if recorder else set()
    N = sc.N

    def fleet(rel: str) -> str:
        return proto.join(fleet_ns, rel)

    def vessel(i: int, rel: str) -> str:
        return proto.join(fleet_ns, proto.vessel_rel(i, rel))

    out = [Expectation(proto.CLOCK, {plant}, set(rec)), Expectation(fleet(proto.REFERENCE_REL), {plant}, set(rec)),
           Expectation(fleet(proto.OBSTACLES_REL), {plant}, set(rec)),
           Expectation(fleet(proto.SCENARIO_REL), {plant}, set(rec))]
    for i in range(1, N + 1):
        g, c = guidance_fqn(i, fleet_ns), controller_fqn(i, fleet_ns)
        listeners = {guidance_fqn(j + 1, fleet_ns) for j in range(N) if sc.graph.A[j][i - 1] > 0}
        out += [
            Expectation(vessel(i, proto.STATE), {plant}, {g, c} | rec),
            Expectation(vessel(i, proto.CONTACTS), {plant}, {g} | rec),
            Expectation(vessel(i, proto.ODOM), {plant}, set(rec)),
            Expectation(vessel(i, proto.BROADCAST), {g}, listeners | rec),
            Expectation(vessel(i, proto.GUIDANCE_CMD), {g}, {c} | rec),
            Expectation(vessel(i, proto.QUANTIZED_INPUT), {c}, {plant} | rec),
            Expectation(vessel(i, proto.CONTROLLER_DIAG), {c}, set(rec)),
        ]
    if viz:
        out += [Expectation(vessel(i, proto.PATH), {plant}, set(rec)) for i in range(1, N + 1)]
        out.append(Expectation(fleet(proto.MARKERS_REL), {plant}, set(rec)))
    if recorder:
        out.append(Expectation(fleet(proto.RECORDER_PROGRESS_REL), set(rec), {plant}))
    return out


def viz_period(viz_rate: float, dt_ctrl: float) -> int:
    """Control steps between two display updates: round(1/(viz_rate*dt_ctrl)), at least 1; 0 = off."""
    if not viz_rate > 0:
        return 0
    return max(1, round(1.0 / (viz_rate * dt_ctrl)))


def _fqn(namespace: str, name: str) -> str:
    return f"{namespace.rstrip('/')}/{name}"


class PlantNode(AuthMixin, RuntimeNode):
    """The fleet plant of docs/PROTOCOL.md; ``exit_code`` is set (not None) when the node is done."""

    def __init__(self, **node_kwargs: Any) -> None:
        """Node ``plant_node``; ``node_kwargs`` go to rclpy's Node (context, cli_args, parameter_overrides, ...)."""
        super().__init__(NODE_NAME, **node_kwargs)

    def _configure(self) -> None:
        """Declare and check the parameters, load the scenario, create publishers, subscriptions, timers."""
        self._declare_parameters()
        try:
            self.scenario: Scenario = load_scenario(self.scenario_file)
        except ScenarioError as exc:
            raise ParameterError(f"{self.get_fully_qualified_name()}: parameter 'scenario_file' = "
                                 f"{self.scenario_file!r}: {exc}") from exc
        sc = self.scenario
        self.N = sc.N
        self.K = sc.sim.K
        self.dt = sc.sim.dt_ctrl
        self.dt_ns = round(sc.sim.dt_ctrl * 1e9)
        self.guid_every = sc.sim.guid_every  #: contacts only at the guidance steps k % guid_every == 0
        self.plant = fleet.fleet_plant(sc)
        self.ref = fleet.reference_path(sc)
        self.offsets = [fleet.formation_offset(sc, i) for i in range(self.N)]
        self.obstacles = [tuple(map(float, o)) for o in sc.obstacles]
        self.obstacle_v = fleet.obstacle_velocities(sc)  # §17 moving contacts (None: all fixed)
        self.rng = sc.sensing.range
        self.o = (sc.quant.o_u, sc.quant.o_r)
        self.fqn = self.get_fully_qualified_name()

        dq = rc.data_qos(self.mode)
        N = self.N
        self.pub_clock = self.create_publisher(ClockMsg, proto.CLOCK, rc.clock_qos())
        # names relative to the plant's namespace, the fleet's (docs/PROTOCOL.md); /clock is absolute
        vrel = proto.vessel_rel
        self.fleet_ns = self.get_namespace()
        self.pub_ref = self.create_publisher(FormationReference, proto.REFERENCE_REL, dq)
        self.pub_obst = self.create_publisher(Obstacles, proto.OBSTACLES_REL, rc.latched_qos())
        self.pub_scen = self.create_publisher(String, proto.SCENARIO_REL, rc.latched_qos())
        self.pub_event = self.create_publisher(RunEvent, proto.EVENTS_REL, rc.event_qos())
        self.pub_state = [self.create_publisher(VesselState, vrel(i, proto.STATE), dq) for i in range(1, N + 1)]
        self.pub_contacts = [self.create_publisher(Contacts, vrel(i, proto.CONTACTS), dq) for i in range(1, N + 1)]
        self.pub_odom = [self.create_publisher(Odometry, vrel(i, proto.ODOM), dq) for i in range(1, N + 1)]
        # display topics at viz_rate Hz of sim time: built only on those steps, refilled in place
        self.viz_every = viz_period(self.viz_rate, self.dt)
        self.pub_path: list[Any] = []
        self.pub_markers: Any = None
        if self.viz_every:
            self.pub_path = [self.create_publisher(Path, vrel(i, proto.PATH), dq) for i in range(1, N + 1)]
            self.pub_markers = self.create_publisher(MarkerArray, proto.MARKERS_REL, dq)
            self.paths = [viz.PathBuffer(self.path_length) for _ in range(N)]
            self.markers = viz.FleetMarkers(sc)
        #: §16.2 class of every vessel-to-vessel graph edge for the markers (a comms section only)
        self.edge_classes: EdgeClasses | None = None
        self.subs = [self.create_subscription(QuantizedInput, vrel(i, proto.QUANTIZED_INPUT),
                                              self.guarded(functools.partial(self._on_input, i)), dq)
                     for i in range(1, N + 1)]
        self.sub_events = self.create_subscription(RunEvent, proto.EVENTS_REL, self.guarded(self._on_event),
                                                   rc.event_qos())
        # realtime health: deadlines tick to tick, liveness of every vessel node (its inputs, its commands)
        self.deadlines = TickDeadlines(period=self.dt)
        self.liveness = Liveness(stale_s=self.stale_periods * self.dt)
        if self.mode == proto.REALTIME:
            # raw: a liveness ping only (not deserialized, not authenticated: it is not used as data)
            self.subs_cmd = [self.create_subscription(GuidanceCommand, vrel(i, proto.GUIDANCE_CMD),
                                                      self.guarded(functools.partial(self._on_command_realtime, i)),
                                                      dq, raw=True)
                             for i in range(1, N + 1)]
        self.recorder_progress = -1
        if self.use_recorder:  # lockstep flow control; realtime: only part of the expected graph
            self.sub_progress = self.create_subscription(UInt64, proto.RECORDER_PROGRESS_REL, self.guarded(self._on_progress),
                                                         rc.event_qos())

        # per-step bookkeeping
        self.k = 0
        self.inputs: list[QuantizedInput | None] = [None] * N
        self.n_inputs = 0
        self.levels: list[tuple[int, int]] = [(0, 0)] * N  # realtime: latest levels
        self.levels_o: list[tuple[float, float]] = [self.o] * N
        # §16.1/§16.3: the link model (node faults) and the plant's input hold (zero levels for a silent vessel)
        self.links = LinkModel(sc.comms, n=N, dt=self.dt) if sc.comms is not None else None
        self.input_holds = [InputHold(self.links.cmd_lost_steps) for _ in range(N)] if self.links else []
        if self.viz_every and self.links is not None:
            self.edge_classes = EdgeClasses(self.links, self.markers.link_edges)
        self.k_input = [-1] * N  # realtime: step at which each vessel's newest input arrived
        #: realtime: zero levels after this many steps without an input (§16.3; default cmd_lost_after 1 s)
        self.input_lost_steps = (self.links.cmd_lost_steps if self.links is not None
                                 else steps_floor(CommsCfg().cmd_lost_after, self.dt))
        self.dropped = [0] * N
        self.t_wait = time.monotonic()
        self.t_start = time.monotonic()
        self.missed = 0
        self.worst_late = 0.0
        self.published_latched = False

        # both modes begin with the expected graph (realtime: so that nobody misses step 0)
        self.phase = GRAPH
        self.expectations = expected_graph(sc, plant=self.fqn, recorder=self.use_recorder, viz=self.viz_every > 0,
                                           fleet_ns=self.fleet_ns)
        if self.mode == proto.REALTIME:  # the plant watches the commands for liveness
            for e in self.expectations:
                if e.topic.endswith("/guidance_cmd"):
                    e.subscribers.add(self.fqn)
        self._state_listeners = [len(next(e.subscribers for e in self.expectations
                                          if e.topic == self.pub_state[i - 1].topic_name)) for i in range(1, N + 1)]
        self.graph_t0 = time.monotonic()
        self.graph_missing: list[str] = []
        self.graph_warned = False
        self.timer = self.create_timer(GRAPH_POLL_S, self.guarded(self._on_watchdog), clock=self.steady)
        self.fleet_timer = self.create_timer(FLEET_CHECK_S, self.guarded(self._on_fleet_check), clock=self.steady)
        self.get_logger().info(
            f"scenario {sc.name!r} ({self.scenario_file}): N = {N}, K = {self.K}, dt_ctrl = {self.dt} s, "
            f"mode {self.mode}, recorder {'on' if self.use_recorder else 'off'}")

    # ---- parameters ----------------------------------------------------------------------
    def _declare_parameters(self) -> None:
        """The plant's node parameters (docs/PROTOCOL.md), each with unit, meaning and range."""
        self.scenario_file: str = self.declare_param(
            "scenario_file", "string",
            "scenario YAML file (written by `usvf params SCENARIO --out DIR` as DIR/scenario.yaml)")
        if not self.scenario_file:
            raise ParameterError(f"{self.get_fully_qualified_name()}: parameter 'scenario_file' is empty")
        self.mode: str = self.declare_param("mode", "string", f"one of {', '.join(proto.MODES)}", proto.LOCKSTEP)
        if self.mode not in proto.MODES:
            raise ParameterError(f"{self.get_fully_qualified_name()}: parameter 'mode' = {self.mode!r}: "
                                 f"must be one of {', '.join(proto.MODES)}")
        self.step_timeout: float = self.declare_param(
            "step_timeout", "double", "lockstep: FATAL when an input of a step is missing this long [s]", 30.0,
            lo=1e-3, hi=1e6)
        self.odom_every: int = self.declare_param(
            "odom_every", "integer", "publish /usv<i>/odom every this many control steps (10 Hz at dt 0.01)", 10,
            lo=1, hi=10**9)
        self.use_recorder: bool = self.declare_param(
            "recorder", "bool", "lockstep: wait for the recorder (graph, flow control by its progress)", True)
        self.graph_timeout: float = self.declare_param(
            "expected_graph_timeout", "double",
            "FATAL when an expected publisher/subscriber is not visible this long [s]", 60.0, lo=1e-3, hi=1e6)
        self.viz_rate: float = self.declare_param(
            "viz_rate", "double",
            "rate of /usv<i>/path and /usvf/markers in sim time (0 = off): every round(1/(viz_rate*dt_ctrl)) "
            "control steps [Hz]", 2.0, lo=0.0, hi=100.0)
        self.path_length: int = self.declare_param(
            "path_length", "integer", "poses kept in each /usv<i>/path (the latest)", viz.PATH_LENGTH,
            lo=1, hi=1_000_000)
        self.fleet_check: bool = self.declare_param(
            "fleet_check", "bool", "FATAL when the graph shows a second node of one of this system's names "
            "(another fleet on the domain); off for `usvf run --respawn`, where a restarted node shares its "
            "name with its dead predecessor until DDS drops it (other runs' messages are still refused by run id)",
            True)
        self.stale_periods: int = self.declare_param(
            "stale_periods", "integer", "realtime: a vessel node that publishes nothing for this many "
            "control periods is reported stalled (RunEvent WARN; usvf run exits 5)", 50, lo=1, hi=10**6)
        key_file: str = self.declare_param(
            "auth_key_file", "string",
            "run key file of `usvf run` (RUN_DIR/run.key): messages are sealed and checked; '' = none",
            os.environ.get(KEY_FILE_ENV, ""))
        self.replay_check = self.mode == proto.REALTIME  # lockstep: _on_input wants exactly step k
        try:
            self.setup_auth(key_file)
        except AuthError as exc:
            raise ParameterError(f"{self.get_fully_qualified_name()}: parameter 'auth_key_file': {exc}") from None
        # a range check by descriptor happens only for overrides: check the defaults' types too
        for name, val in (("step_timeout", self.step_timeout), ("expected_graph_timeout", self.graph_timeout)):
            if not (math.isfinite(val) and val > 0):
                raise ParameterError(f"{self.get_fully_qualified_name()}: parameter {name!r} = {val!r}: must be > 0")
        if not (math.isfinite(self.viz_rate) and 0.0 <= self.viz_rate <= 100.0):
            raise ParameterError(f"{self.get_fully_qualified_name()}: parameter 'viz_rate' = {self.viz_rate!r}: "
                                 f"must be in [0, 100] Hz (0 = off)")

    # ---- other runs, unauthenticated messages --------------------------------------------------
    def _another_run(self, what: str) -> None:
        self.fatal(f"another run on domain {self.context.get_domain_id()} ({what}): this run's data would be "
                   f"mixed with it; stop the other run or give this one its own --domain-id")

    def _on_fleet_check(self) -> None:
        """FATAL when the graph holds a second node of one of this system's names (a second fleet)."""
        if self.exit_code is not None or not self.fleet_check:
            return
        others = other_run_nodes(self.get_node_names_and_namespaces(), self.N)
        if others:
            self._another_run("nodes " + ", ".join(others))

    def on_rejected(self, topic: str, sender: str | int, k: int, verdict: Verdict, kind: str) -> None:
        """Another run's message: FATAL; forged or replayed input: lockstep FATAL, realtime drop (WARN
        once); forged event: dropped."""
        if self.exit_code is not None:
            return
        if kind == "foreign":
            self._another_run(f"{verdict.reason} on {topic} claiming sender {sender}")
            return
        text = f"unauthenticated {kind} message on {topic} claiming sender {sender} at step {k}: {verdict.reason}"
        is_event = topic == self.sub_events.topic_name
        if is_event or self.mode == proto.REALTIME:
            if isinstance(sender, int) and 1 <= sender <= self.N and not is_event:
                self.dropped[sender - 1] += 1
            self.warn_once(topic, kind, "dropped " + text)
            return
        self.fatal(text, vessel_id=sender if isinstance(sender, int) and 1 <= sender <= self.N else 0)

    # ---- events ------------------------------------------------------------------------------
    def _event(self, level: int, text: str, *, vessel_id: int = 0, k: int | None = None) -> None:
        msg = RunEvent(level=level, node=self.fqn, vessel_id=vessel_id, k=self.k if k is None else k, text=text)
        msg.header.stamp = stamp(self.k, self.dt_ns)
        self.pub_event.publish(msg)

    def fatal(self, text: str, *, vessel_id: int = 0, k: int | None = None) -> None:
        """Publish a FATAL RunEvent, log it and finish with exit code 3."""
        if self.exit_code is not None:
            return
        self.get_logger().fatal(text)
        self._event(RunEvent.FATAL, text, vessel_id=vessel_id, k=k)
        self.finish(ExitCode.FATAL, text)

    def finish(self, code: int, reason: str, failure: Exception | None = None) -> None:
        """The run is over for the plant: no more steps, no more timer."""
        if self.exit_code is not None:
            return
        self.phase = FINISHED
        self.timer.cancel()
        super().finish(code, reason, failure)

    def crash(self, fn_name: str, exc: Exception) -> None:
        """An unexpected exception in a callback: a FATAL RunEvent naming it (the run ends), exit code 1."""
        try:
            self._event(RunEvent.FATAL, f"unexpected exception in {fn_name}: {type(exc).__name__}: {exc}")
        finally:
            super().crash(fn_name, exc)

    def _on_event(self, msg: RunEvent) -> None:
        if msg.level == RunEvent.FATAL and msg.node != self.fqn and self.exit_code is None:
            text = f"run aborted: FATAL from {msg.node} (vessel {msg.vessel_id}, k = {msg.k}): {msg.text}"
            self.get_logger().error(text)
            self.finish(ExitCode.FATAL, text)

    def _on_progress(self, msg: UInt64) -> None:
        self.recorder_progress = max(self.recorder_progress, int(msg.data))
        if self.phase == RECORDER:
            self._try_publish()
        elif self.phase == DRAIN and self.recorder_progress >= self.K:
            self._done()

    # ---- graph --------------------------------------------------------------------------------
    def graph_status(self) -> tuple[list[str], list[str]]:
        """(missing endpoints, unexpected system endpoints), each as text naming node and topic."""
        missing: list[str] = []
        extra: list[str] = []
        for ex in self.expectations:
            for kind, want, infos in (
                    ("publisher", ex.publishers, self.get_publishers_info_by_topic(ex.topic)),
                    ("subscriber", ex.subscribers, self.get_subscriptions_info_by_topic(ex.topic))):
                have = {_fqn(i.node_namespace, i.node_name) for i in infos}
                for n in sorted(want - have):
                    missing.append(f"{kind} {n} on {ex.topic}")
                for n in sorted(have - want):
                    if _SYSTEM_NODE.match(n) and ex.topic != proto.CLOCK:  # use_sim_time nodes take /clock
                        extra.append(f"{kind} {n} on {ex.topic}")
        return missing, extra

    def _check_graph(self) -> None:
        missing, extra = self.graph_status()
        if not missing and self.mode == proto.REALTIME:
            # realtime data is VOLATILE: the endpoints must be matched, not only visible
            missing = [f"matched {self.fqn} on {pub.topic_name}: {n} of {want} subscribers"
                       for i, (pub, want) in enumerate(zip(self.pub_state, self._state_listeners))
                       if (n := pub.get_subscription_count()) < want]
        self.graph_missing = missing
        if missing:
            waited = time.monotonic() - self.graph_t0
            if waited > self.graph_timeout:
                nodes = sorted({m.split()[1] for m in missing})
                self.fatal(f"graph incomplete after {self.graph_timeout:g} s: missing {len(missing)} endpoint(s) "
                           f"of node(s) {', '.join(nodes)}: " + "; ".join(missing[:20])
                           + (" ..." if len(missing) > 20 else ""), k=0)
            return
        if extra:
            self.get_logger().warning("unexpected endpoints of system nodes: " + "; ".join(extra))
        self.get_logger().info(f"graph complete after {time.monotonic() - self.graph_t0:.2f} s; starting")
        self._publish_latched()
        if self.mode == proto.REALTIME:
            self.timer.cancel()  # the graph poll (this callback's timer)
            self.phase = INPUTS
            self._publish_step()
            self.t_start = time.monotonic()
            self.deadlines.tick(self.t_start)
            self.liveness.start([controller_fqn(i, self.fleet_ns) for i in range(1, self.N + 1)]
                                + [guidance_fqn(i, self.fleet_ns) for i in range(1, self.N + 1)], self.t_start)
            self.timer = self.create_timer(self.dt, self.guarded(self._on_tick), clock=self.steady)
            return
        self.phase = RECORDER
        self.t_start = time.monotonic()
        self._try_publish()

    # ---- lockstep --------------------------------------------------------------------------
    def _on_watchdog(self) -> None:
        if self.phase == GRAPH:
            self._check_graph()
            return
        waited = time.monotonic() - self.t_wait
        if waited <= self.step_timeout:
            return
        if self.phase == DRAIN:
            behind = self.recorder_progress
            self.fatal(f"step timeout: the recorder holds the run only up to step {behind} of {self.K} "
                       f"{self.step_timeout:g} s after the last state ({RECORDER_NODE} did not record the end)")
        elif self.phase == INPUTS:
            late = [i + 1 for i in range(self.N) if self.inputs[i] is None]
            self.fatal(f"step timeout: no quantized_input k = {self.k} after {self.step_timeout:g} s from vessel(s) "
                       f"{', '.join(map(str, late))} (" + ", ".join(f"controller_node of usv{i}" for i in late)
                       + " did not answer)", vessel_id=late[0] if len(late) == 1 else 0)
        elif self.phase == RECORDER:
            self.fatal(f"step timeout: recorder progress {self.recorder_progress} < k - window = "
                       f"{self.k - proto.RECORDER_WINDOW} after {self.step_timeout:g} s ({RECORDER_NODE} did not answer)")

    def _try_publish(self) -> None:
        """RECORDER phase: publish step k once the recorder is close enough behind."""
        if self.use_recorder and self.recorder_progress < self.k - proto.RECORDER_WINDOW:
            return
        self._publish_step()
        if self.k == self.K:
            if self.use_recorder and self.recorder_progress < self.K:
                self.phase = DRAIN  # DONE once the bag holds the whole run (_on_progress)
                self.t_wait = time.monotonic()
            else:
                self._done()
            return
        self.phase = INPUTS
        self.t_wait = time.monotonic()

    def _bad(self, i: int, msg: QuantizedInput) -> str | None:
        if not 1 <= msg.vessel_id <= self.N:
            return f"vessel_id {msg.vessel_id} outside 1..{self.N}"
        if msg.vessel_id != i:
            return f"vessel_id {msg.vessel_id} on {self.subs[i - 1].topic_name}"
        if not (math.isfinite(msg.o_u) and math.isfinite(msg.o_r) and msg.o_u > 0 and msg.o_r > 0):
            return f"non-finite or non-positive quantization step (o_u = {msg.o_u!r}, o_r = {msg.o_r!r})"
        Qu, Qr = msg.n_u * msg.o_u, msg.n_r * msg.o_r
        if not (math.isfinite(Qu) and math.isfinite(Qr)):
            return f"non-finite input Q = ({Qu!r}, {Qr!r})"
        return None

    def _on_input(self, i: int, msg: QuantizedInput) -> None:
        if self.mode == proto.REALTIME:
            self._on_input_realtime(i, msg)
            return
        if self.phase == FINISHED:
            return
        why = self._bad(i, msg)
        if why is None and (self.phase != INPUTS or msg.k != self.k):
            why = f"k = {msg.k} while the plant is at step {self.k}" + ("" if self.phase == INPUTS else
                                                                        f" ({self.phase})")
        if why is not None:
            self.fatal(f"bad quantized_input from {controller_fqn(i, self.fleet_ns)} (vessel {i}) at step {self.k}: {why}",
                       vessel_id=i)
            return
        if self.inputs[i - 1] is not None:
            self.get_logger().warning(f"duplicate quantized_input k = {msg.k} from vessel {i}: ignored")
            return
        self.inputs[i - 1] = msg
        self.n_inputs += 1
        if self.n_inputs == self.N:
            self._advance()

    def _advance(self) -> None:
        ins = self.inputs
        if self.links is None:
            self.plant.advance([m.n_u * m.o_u for m in ins], [m.n_r * m.o_r for m in ins])  # type: ignore[union-attr]
        else:  # §16.3: an input of a stopped controller node is absent; the hold then zero levels
            qs = [self.input_holds[i].input(self.k, None if self.links.node_down(i + 1, "controller", self.k)
                                            else (m.n_u * m.o_u, m.n_r * m.o_r))[0]  # type: ignore[union-attr]
                  for i, m in enumerate(ins)]
            self.plant.advance([q[0] for q in qs], [q[1] for q in qs])
        self.k += 1
        self.inputs = [None] * self.N
        self.n_inputs = 0
        self.phase = RECORDER
        self.t_wait = time.monotonic()
        self._try_publish()

    def _done(self) -> None:
        wall = time.monotonic() - self.t_start
        rtf = self.K * self.dt / wall if wall > 0 else float("inf")
        text = f"done: K = {self.K} steps, t = {self.K * self.dt:g} s in {wall:.2f} s wall ({rtf:.2f}x real time)"
        if self.mode == proto.REALTIME:
            info = (f"realtime: {self.missed} of {self.K} deadlines missed (worst lateness "
                    f"{1e3 * self.worst_late:.1f} ms); dropped inputs per vessel {self.dropped}")
            self.get_logger().info(info)
            self._event(RunEvent.INFO, info)
            health = {"ticks": self.deadlines.ticks, "missed": self.deadlines.missed,
                      "missed_fraction": self.deadlines.missed_fraction,
                      "worst_late_ms": round(1e3 * self.deadlines.worst_late, 3),
                      "p99_late_ms": round(1e3 * self.deadlines.late_quantile(0.99), 3),
                      "stale_s": self.liveness.stale_s, "stalled": self.liveness.stalled_nodes()}
            self._event(RunEvent.INFO, HEALTH_PREFIX + json.dumps(health, sort_keys=True))
        self.get_logger().info(text)
        self._event(RunEvent.DONE, text)
        self.finish(ExitCode.OK, text)

    # ---- realtime --------------------------------------------------------------------------------
    def _on_input_realtime(self, i: int, msg: QuantizedInput) -> None:
        self._seen(controller_fqn(i, self.fleet_ns))
        why = self._bad(i, msg)
        if why is not None:
            self.dropped[i - 1] += 1
            if self.dropped[i - 1] == 1:
                self.get_logger().warning(f"dropped bad quantized_input from {controller_fqn(i, self.fleet_ns)} (k = {msg.k}): "
                                          f"{why} (logged once per sender)")
            return
        self.levels[i - 1] = (msg.n_u, msg.n_r)
        self.levels_o[i - 1] = (msg.o_u, msg.o_r)
        self.k_input[i - 1] = self.k

    def _on_tick(self) -> None:
        if self.phase == FINISHED:
            return
        now = time.monotonic()
        self.deadlines.tick(now)  # lateness relative to the previous tick
        self.missed, self.worst_late = self.deadlines.missed, self.deadlines.worst_late
        for text in self.liveness.check(now):
            self.get_logger().warning(text)
            self._event(RunEvent.WARN, text)
        lv, lo = self.levels, self.levels_o
        lost = self.input_lost_steps  # §16.3: zero levels for a vessel without input for more than cmd_lost_after
        lv = [lv[i] if self.k_input[i] >= 0 and self.k - self.k_input[i] <= lost else (0, 0) for i in range(self.N)]
        self.plant.advance([lv[i][0] * lo[i][0] for i in range(self.N)], [lv[i][1] * lo[i][1] for i in range(self.N)])
        self.k += 1
        self._publish_step()
        if self.k >= self.K:
            self._done()

    def _seen(self, node: str) -> None:
        text = self.liveness.seen(node, time.monotonic())
        if text is not None:
            self.get_logger().info(text)
            self._event(RunEvent.INFO, text)

    def _on_command_realtime(self, i: int, msg: Any) -> None:
        """Realtime liveness of guidance node i (its commands are not used here)."""
        if self.phase != FINISHED:
            self._seen(guidance_fqn(i, self.fleet_ns))

    # ---- publishing ----------------------------------------------------------------------------
    def _publish_latched(self) -> None:
        if self.published_latched:
            return
        self.published_latched = True
        sc = self.scenario
        ob = Obstacles(x=[o[0] for o in self.obstacles], y=[o[1] for o in self.obstacles],
                       ro_lo=float(sc.apf.Ro_lo), ro_hi=float(sc.apf.Ro_hi))
        ob.header.stamp = stamp(0, self.dt_ns)
        ob.header.frame_id = "map"
        self.pub_obst.publish(ob)
        self.pub_scen.publish(String(data=yaml.safe_dump(scenario_to_dict(sc), sort_keys=False)))

    def _messages(self) -> None:
        """Per-vessel message objects, built once and refilled every step (publish serializes them)."""
        self._m_state = []
        self._m_contacts = []
        self._m_odom = []
        for i in range(1, self.N + 1):
            st = VesselState(vessel_id=i)
            st.header.frame_id = "map"
            ct = Contacts(vessel_id=i)
            ct.header.frame_id = "map"
            od = Odometry(child_frame_id=f"usv{i}/base_link")
            od.header.frame_id = "map"
            self._m_state.append(st)
            self._m_contacts.append(ct)
            self._m_odom.append(od)
        self._m_ref = FormationReference()
        self._m_ref.header.frame_id = "map"
        self._m_clock = ClockMsg()

    def _publish_step(self) -> None:
        """/clock t_k, /formation_reference k, per vessel state k and contacts k (none at k = K; with
        sim.dt_guid only at the guidance steps), odom."""
        if not hasattr(self, "_m_state"):
            self._messages()
        k = self.k
        N = self.N
        t_ns = k * self.dt_ns
        sec, nsec = t_ns // 1_000_000_000, t_ns % 1_000_000_000
        t = self.plant.time(k)
        c = self._m_clock.clock
        c.sec, c.nanosec = sec, nsec
        self.pub_clock.publish(self._m_clock)
        p0x, p0y, p0dx, p0dy = self.ref.at(t)[:4]
        ref = self._m_ref
        ref.k, ref.x, ref.y, ref.x_dot, ref.y_dot = k, float(p0x), float(p0y), float(p0dx), float(p0dy)
        slots = [off.at(t)[:2] for off in self.offsets]
        ref.slot_x = [float(p0x + s[0]) for s in slots]
        ref.slot_y = [float(p0y + s[1]) for s in slots]
        ref.header.stamp.sec, ref.header.stamp.nanosec = sec, nsec
        self.pub_ref.publish(ref)
        xs = self.plant.states
        vg = self.plant.ground_velocities()
        positions = [(s[0], s[1]) for s in xs]
        rng = self.rng
        odom = k % self.odom_every == 0
        in_range = fleet.in_range
        vel = self.obstacle_v
        obst_t = self.obstacles if vel is None else fleet.obstacle_positions(self.obstacles, vel, t)  # §17
        for i in range(N):
            x, y, psi, u, v, r = xs[i]
            st = self._m_state[i]
            st.header.stamp.sec, st.header.stamp.nanosec = sec, nsec
            st.k, st.x, st.y, st.psi, st.u, st.v, st.r = k, x, y, psi, u, v, r
            st.x_dot, st.y_dot = vg[i]
            self.pub_state[i].publish(st)
            if k == self.K or k % self.guid_every:  # contacts feed guidance: none at K, none between guidance steps
                continue
            ids = [j + 1 for j in range(N) if j != i and in_range(x, y, [positions[j]], rng)]
            ct = self._m_contacts[i]
            if vel is None:
                obst = in_range(x, y, obst_t, rng)
                ct.obstacle_vx = ct.obstacle_vy = [0.0] * len(obst)
            else:
                seen = fleet.in_range_index(x, y, obst_t, rng)
                obst = [obst_t[b] for b in seen]
                ct.obstacle_vx = [vel[b][0] for b in seen]
                ct.obstacle_vy = [vel[b][1] for b in seen]
            ct.header.stamp.sec, ct.header.stamp.nanosec = sec, nsec
            ct.k = k
            ct.ids = ids
            ct.x = [positions[j - 1][0] for j in ids]
            ct.y = [positions[j - 1][1] for j in ids]
            ct.obstacle_x = [o[0] for o in obst]
            ct.obstacle_y = [o[1] for o in obst]
            self.pub_contacts[i].publish(ct)
        if odom:
            for i in range(N):
                _, _, psi, u, v, r = xs[i]
                od = self._m_odom[i]
                od.header.stamp.sec, od.header.stamp.nanosec = sec, nsec
                p = od.pose.pose
                p.position.x, p.position.y = positions[i]
                q = p.orientation
                q.x, q.y, q.z, q.w = yaw_quaternion(psi)
                tw = od.twist.twist
                tw.linear.x, tw.linear.y, tw.angular.z = u, v, r
                self.pub_odom[i].publish(od)
        if self.viz_every and k % self.viz_every == 0:
            classes = self.edge_classes.step(k) if self.edge_classes is not None else None
            self._publish_viz(sec, nsec, xs, (ref.x, ref.y, ref.x_dot, ref.y_dot), ref.slot_x, ref.slot_y, obst_t,
                              classes)

    def _publish_viz(self, sec: int, nsec: int, xs: Sequence[Sequence[float]], p0: Sequence[float],
                     slot_x: Sequence[float], slot_y: Sequence[float],
                     obstacles: Sequence[Sequence[float]] | None = None,
                     link_classes: Sequence[int] | None = None) -> None:
        """Every /usv<i>/path (pose appended; published as assembled CDR bytes), then /usvf/markers (graph
        edges coloured by ``link_classes``, usv_guidance.degradation.EdgeClasses)."""
        for i, path in enumerate(self.paths):
            s = xs[i]
            path.append(sec, nsec, s[0], s[1], s[2])
            self.pub_path[i].publish(path.serialized())
        self.pub_markers.publish(self.markers.update(sec, nsec, xs, p0, list(zip(slot_x, slot_y)), obstacles,
                                                     link_classes))

    def wait_acked(self, timeout_s: float = 5.0) -> bool:
        """Block until every reliable publisher's samples are acknowledged (before exiting)."""
        return super().wait_acked(timeout_s)


def main(args: Sequence[str] | None = None) -> int:
    """Console script ``plant_node`` (``--ros-args --params-file plant.yaml -p mode:=...``).

    After DONE the executor spins 0.3 s more so that the last events go out."""
    return run_main(PlantNode, args, linger_sec=0.3)


if __name__ == "__main__":
    sys.exit(main())
