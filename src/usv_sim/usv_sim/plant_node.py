"""``plant_node``: the whole fleet's plant (P1)-(P3), sensing, reference and /clock (docs/PROTOCOL.md).

A thin node around :class:`usv_sim.model.FleetPlant`: it publishes what the guidance and
controller nodes measure, collects every vessel's quantized input and integrates one control
interval with ``Q = n * o`` held.

Lockstep (default) is a state machine driven only by callbacks and steady-clock timers (the
executor is never blocked): ``GRAPH`` (wait until every expected publisher and subscriber is
visible) -> ``RECORDER`` (flow control: recorder progress >= k - RECORDER_WINDOW) -> publish step
k -> ``INPUTS`` (wait for quantized_input k of every vessel) -> advance, k += 1 -> ``RECORDER``
... -> DONE after state K. Realtime: ``GRAPH`` as in lockstep (and every state publisher matched:
realtime data is VOLATILE, so a node or the recorder that is not there yet would miss step 0),
then a wall-clock timer at dt_ctrl publishes step k and integrates with the latest input levels
(zero until the first); late ticks are counted.

Exit codes of :func:`main`: 0 done, 1 unexpected exception in a callback, 2 bad parameters or
scenario, 3 FATAL (timeout, bad data, a FATAL event of another node), 130 interrupted.
"""

from __future__ import annotations

import math
import re
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Sequence

import rclpy
import yaml
from builtin_interfaces.msg import Time
from nav_msgs.msg import Odometry, Path
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import String, UInt64
from usv_formation_msgs.msg import (Contacts, FormationReference, Obstacles, QuantizedInput, RunEvent,
                                    VesselState)
from usv_guidance import ros_common as rc
from usv_guidance.ros_common import ParameterError
from visualization_msgs.msg import MarkerArray

from . import fleet, viz
from .scenario import Scenario, ScenarioError, load_scenario, scenario_to_dict
from .viz import yaw_quaternion  # noqa: F401 - shared with the display paths (and re-exported)

NODE_NAME = "plant_node"
#: Fully qualified name of the recorder node (docs/PROTOCOL.md).
RECORDER_NODE = "/usvf_recorder"
#: Exit codes.
EXIT_OK, EXIT_ERROR, EXIT_PARAMS, EXIT_FATAL, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
#: Period of the graph poll and of the timeout watchdog (steady clock), s.
GRAPH_POLL_S = 0.1
_SYSTEM_NODE = re.compile(r"^/usv\d+/(guidance|controller)_node$|^/plant_node$|^/usvf_recorder$")

# lockstep phases
GRAPH, RECORDER, INPUTS, FINISHED = "graph", "recorder", "inputs", "finished"


def _guarded(fn: Any) -> Any:
    """A callback that never lets an exception escape (the EventsExecutor hangs on one raised in a
    timer callback): the node logs the traceback and finishes with exit code 1."""
    import functools
    import traceback

    @functools.wraps(fn)
    def wrapper(self: PlantNode, *a: Any) -> None:
        try:
            fn(self, *a)
        except Exception:  # noqa: BLE001 - reported, the node ends
            text = f"unexpected exception in {fn.__name__}:\n{traceback.format_exc()}"
            self.get_logger().fatal(text)
            if self.exit_code is None:
                try:
                    self._event(RunEvent.FATAL, text.splitlines()[-1])
                finally:
                    self._finish(EXIT_ERROR, text)
    return wrapper


def guidance_fqn(i: int) -> str:
    """Fully qualified name of vessel i's guidance node."""
    return f"{rc.ns(i)}/guidance_node"


def controller_fqn(i: int) -> str:
    """Fully qualified name of vessel i's controller node."""
    return f"{rc.ns(i)}/controller_node"


@dataclass
class Expectation:
    """The nodes that must publish / subscribe a topic before the run starts (lockstep, k = 0)."""

    topic: str
    publishers: set[str] = field(default_factory=set)
    subscribers: set[str] = field(default_factory=set)


def expected_graph(sc: Scenario, *, plant: str = "/plant_node", recorder: bool = True,
                   viz: bool = True) -> list[Expectation]:
    """Every expected endpoint of docs/PROTOCOL.md's topic table, by fully qualified node name.

    ``viz``: the plant publishes /usv<i>/path and /usvf/markers (viz_rate > 0); their only
    expected subscriber is the recorder (a viewer such as foxglove_bridge is never waited for)."""
    rec = {RECORDER_NODE} if recorder else set()
    N = sc.N
    out = [Expectation(rc.CLOCK, {plant}, set(rec)), Expectation(rc.REFERENCE, {plant}, set(rec)), Expectation(rc.OBSTACLES, {plant}, set(rec)),
           Expectation(rc.SCENARIO, {plant}, set(rec))]
    for i in range(1, N + 1):
        g, c = guidance_fqn(i), controller_fqn(i)
        listeners = {guidance_fqn(j + 1) for j in range(N) if sc.graph.A[j][i - 1] > 0}
        out += [
            Expectation(rc.state_topic(i), {plant}, {g, c} | rec),
            Expectation(rc.contacts_topic(i), {plant}, {g} | rec),
            Expectation(rc.odom_topic(i), {plant}, set(rec)),
            Expectation(rc.broadcast_topic(i), {g}, listeners | rec),
            Expectation(rc.command_topic(i), {g}, {c} | rec),
            Expectation(rc.input_topic(i), {c}, {plant} | rec),
            Expectation(rc.diagnostics_topic(i), {c}, set(rec)),
        ]
    if viz:
        out += [Expectation(rc.path_topic(i), {plant}, set(rec)) for i in range(1, N + 1)]
        out.append(Expectation(rc.MARKERS, {plant}, set(rec)))
    if recorder:
        out.append(Expectation(rc.RECORDER_PROGRESS, {RECORDER_NODE}, {plant}))
    return out


def viz_period(viz_rate: float, dt_ctrl: float) -> int:
    """Control steps between two display updates: round(1/(viz_rate*dt_ctrl)), at least 1; 0 = off."""
    if not viz_rate > 0:
        return 0
    return max(1, round(1.0 / (viz_rate * dt_ctrl)))


def _fqn(namespace: str, name: str) -> str:
    return f"{namespace.rstrip('/')}/{name}"


def stamp_of(k: int, dt_ns: int) -> Time:
    """header.stamp of step k: t_k = k * dt_ctrl, in integer nanoseconds (never accumulated)."""
    t = k * dt_ns
    return Time(sec=t // 1_000_000_000, nanosec=t % 1_000_000_000)


class PlantNode(Node):
    """The fleet plant of docs/PROTOCOL.md; ``exit_code`` is set (not None) when the node is done."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__(NODE_NAME, **node_kwargs)
        self.exit_code: int | None = None
        self.exit_reason: str = ""
        self._declare()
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
        self.plant = fleet.fleet_plant(sc)
        self.ref = fleet.reference_path(sc)
        self.offsets = [fleet.formation_offset(sc, i) for i in range(self.N)]
        self.obstacles = [tuple(map(float, o)) for o in sc.obstacles]
        self.rng = sc.sensing.range
        self.o = (sc.quant.o_u, sc.quant.o_r)
        self.fqn = self.get_fully_qualified_name()
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)

        dq = rc.data_qos(self.mode)
        N = self.N
        self.pub_clock = self.create_publisher(ClockMsg, rc.CLOCK, rc.clock_qos())
        self.pub_ref = self.create_publisher(FormationReference, rc.REFERENCE, dq)
        self.pub_obst = self.create_publisher(Obstacles, rc.OBSTACLES, rc.latched_qos())
        self.pub_scen = self.create_publisher(String, rc.SCENARIO, rc.latched_qos())
        self.pub_event = self.create_publisher(RunEvent, rc.EVENTS, rc.event_qos())
        self.pub_state = [self.create_publisher(VesselState, rc.state_topic(i), dq) for i in range(1, N + 1)]
        self.pub_contacts = [self.create_publisher(Contacts, rc.contacts_topic(i), dq) for i in range(1, N + 1)]
        self.pub_odom = [self.create_publisher(Odometry, rc.odom_topic(i), dq) for i in range(1, N + 1)]
        # display topics at viz_rate Hz of sim time: built only on those steps, refilled in place
        self.viz_every = viz_period(self.viz_rate, self.dt)
        self.pub_path: list[Any] = []
        self.pub_markers: Any = None
        if self.viz_every:
            self.pub_path = [self.create_publisher(Path, rc.path_topic(i), dq) for i in range(1, N + 1)]
            self.pub_markers = self.create_publisher(MarkerArray, rc.MARKERS, dq)
            self.paths = [viz.PathBuffer(self.path_length) for _ in range(N)]
            self.markers = viz.FleetMarkers(sc)
        self.subs = [self.create_subscription(QuantizedInput, rc.input_topic(i),
                                              (lambda m, i=i: self._on_input(i, m)), dq)
                     for i in range(1, N + 1)]
        self.sub_events = self.create_subscription(RunEvent, rc.EVENTS, self._on_event, rc.event_qos())
        self.recorder_progress = -1
        if self.use_recorder:  # lockstep flow control; realtime: only part of the expected graph
            self.sub_progress = self.create_subscription(UInt64, rc.RECORDER_PROGRESS, self._on_progress,
                                                         rc.event_qos())

        # per-step bookkeeping
        self.k = 0
        self.inputs: list[QuantizedInput | None] = [None] * N
        self.n_inputs = 0
        self.levels: list[tuple[int, int]] = [(0, 0)] * N  # realtime: latest levels
        self.levels_o: list[tuple[float, float]] = [self.o] * N
        self.dropped = [0] * N
        self.t_wait = time.monotonic()
        self.t_start = time.monotonic()
        self.missed = 0
        self.worst_late = 0.0
        self.published_latched = False

        # both modes begin with the expected graph (realtime: so that nobody misses step 0)
        self.phase = GRAPH
        self.expectations = expected_graph(sc, plant=self.fqn, recorder=self.use_recorder, viz=self.viz_every > 0)
        self._state_listeners = [len(next(e.subscribers for e in self.expectations if e.topic == rc.state_topic(i)))
                                 for i in range(1, N + 1)]
        self.graph_t0 = time.monotonic()
        self.graph_missing: list[str] = []
        self.graph_warned = False
        self.timer = self.create_timer(GRAPH_POLL_S, self._on_watchdog, clock=self.steady)
        self.get_logger().info(
            f"scenario {sc.name!r} ({self.scenario_file}): N = {N}, K = {self.K}, dt_ctrl = {self.dt} s, "
            f"mode {self.mode}, recorder {'on' if self.use_recorder else 'off'}")

    # ---- parameters ----------------------------------------------------------------------
    def _param(self, name: str, type_name: str, default: Any, description: str, **rng: Any) -> Any:
        desc = rc.descriptor(name, type_name, description, **rng)
        try:
            if default is None:
                p = self.declare_parameter(name, rc._PY_TYPES[type_name], desc)
            else:
                p = self.declare_parameter(name, default, desc)
        except ParameterException as exc:
            raise ParameterError(f"{self.get_fully_qualified_name()}: parameter {name!r}: {exc}") from exc
        if p.type_ == Parameter.Type.NOT_SET:
            raise ParameterError(f"{self.get_fully_qualified_name()}: parameter {name!r} ({type_name}) is "
                                 f"required: {description}")
        return p.value

    def _declare(self) -> None:
        self.scenario_file: str = self._param(
            "scenario_file", "string", None,
            "scenario YAML file (written by `usvf params SCENARIO --out DIR` as DIR/scenario.yaml)")
        if not self.scenario_file:
            raise ParameterError(f"{self.get_fully_qualified_name()}: parameter 'scenario_file' is empty")
        self.mode: str = self._param("mode", "string", rc.LOCKSTEP, f"one of {', '.join(rc.MODES)}")
        if self.mode not in rc.MODES:
            raise ParameterError(f"{self.get_fully_qualified_name()}: parameter 'mode' = {self.mode!r}: "
                                 f"must be one of {', '.join(rc.MODES)}")
        self.step_timeout: float = self._param(
            "step_timeout", "double", 30.0, "s; lockstep: FATAL when an input of a step is missing this long",
            lo=1e-3, hi=1e6)
        self.odom_every: int = self._param("odom_every", "integer", 10,
                                           "publish /usv<i>/odom every this many control steps (10 Hz at dt 0.01)", lo=1, hi=10**9)
        self.use_recorder: bool = self._param(
            "recorder", "bool", True, "lockstep: wait for the recorder (graph, flow control by its progress)")
        self.graph_timeout: float = self._param(
            "expected_graph_timeout", "double", 60.0,
            "s; lockstep: FATAL when an expected publisher/subscriber is not visible this long", lo=1e-3, hi=1e6)
        self.viz_rate: float = self._param(
            "viz_rate", "double", 2.0,
            "Hz of sim time of /usv<i>/path and /usvf/markers (0 = off): every round(1/(viz_rate*dt_ctrl)) "
            "control steps", lo=0.0, hi=100.0)
        self.path_length: int = self._param(
            "path_length", "integer", viz.PATH_LENGTH, "poses kept in each /usv<i>/path (the latest)",
            lo=1, hi=1_000_000)
        # a range check by descriptor happens only for overrides: check the defaults' types too
        for name, val in (("step_timeout", self.step_timeout), ("expected_graph_timeout", self.graph_timeout)):
            if not (math.isfinite(val) and val > 0):
                raise ParameterError(f"{self.get_fully_qualified_name()}: parameter {name!r} = {val!r}: must be > 0")
        if not (math.isfinite(self.viz_rate) and 0.0 <= self.viz_rate <= 100.0):
            raise ParameterError(f"{self.get_fully_qualified_name()}: parameter 'viz_rate' = {self.viz_rate!r}: "
                                 f"must be in [0, 100] Hz (0 = off)")

    # ---- events ------------------------------------------------------------------------------
    def _event(self, level: int, text: str, *, vessel_id: int = 0, k: int | None = None) -> None:
        msg = RunEvent(level=level, node=self.fqn, vessel_id=vessel_id, k=self.k if k is None else k, text=text)
        msg.header.stamp = stamp_of(self.k, self.dt_ns)
        self.pub_event.publish(msg)

    def fatal(self, text: str, *, vessel_id: int = 0, k: int | None = None) -> None:
        """Publish a FATAL RunEvent, log it and finish with exit code 3."""
        if self.exit_code is not None:
            return
        self.get_logger().fatal(text)
        self._event(RunEvent.FATAL, text, vessel_id=vessel_id, k=k)
        self._finish(EXIT_FATAL, text)

    def _finish(self, code: int, reason: str) -> None:
        self.phase = FINISHED
        self.exit_code = code
        self.exit_reason = reason
        self.timer.cancel()

    @_guarded
    def _on_event(self, msg: RunEvent) -> None:
        if msg.level == RunEvent.FATAL and msg.node != self.fqn and self.exit_code is None:
            text = f"run aborted: FATAL from {msg.node} (vessel {msg.vessel_id}, k = {msg.k}): {msg.text}"
            self.get_logger().error(text)
            self._finish(EXIT_FATAL, text)

    @_guarded
    def _on_progress(self, msg: UInt64) -> None:
        self.recorder_progress = max(self.recorder_progress, int(msg.data))
        if self.phase == RECORDER:
            self._try_publish()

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
                    if _SYSTEM_NODE.match(n) and ex.topic != rc.CLOCK:  # use_sim_time nodes take /clock
                        extra.append(f"{kind} {n} on {ex.topic}")
        return missing, extra

    def _check_graph(self) -> None:
        missing, extra = self.graph_status()
        if not missing and self.mode == rc.REALTIME:
            # realtime data is VOLATILE: the endpoints must be matched, not only visible
            missing = [f"matched {self.fqn} on {rc.state_topic(i + 1)}: {n} of {want} subscribers"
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
        if self.mode == rc.REALTIME:
            self.timer.cancel()  # the graph poll (this callback's timer)
            self.phase = INPUTS
            self._publish_step()
            self.t_start = time.monotonic()
            self.timer = self.create_timer(self.dt, self._on_tick, clock=self.steady)
            return
        self.phase = RECORDER
        self.t_start = time.monotonic()
        self._try_publish()

    # ---- lockstep --------------------------------------------------------------------------
    @_guarded
    def _on_watchdog(self) -> None:
        if self.phase == GRAPH:
            self._check_graph()
            return
        waited = time.monotonic() - self.t_wait
        if waited <= self.step_timeout:
            return
        if self.phase == INPUTS:
            late = [i + 1 for i in range(self.N) if self.inputs[i] is None]
            self.fatal(f"step timeout: no quantized_input k = {self.k} after {self.step_timeout:g} s from vessel(s) "
                       f"{', '.join(map(str, late))} (" + ", ".join(f"controller_node of usv{i}" for i in late)
                       + " did not answer)", vessel_id=late[0] if len(late) == 1 else 0)
        elif self.phase == RECORDER:
            self.fatal(f"step timeout: recorder progress {self.recorder_progress} < k - window = "
                       f"{self.k - rc.RECORDER_WINDOW} after {self.step_timeout:g} s ({RECORDER_NODE} did not answer)")

    def _try_publish(self) -> None:
        """RECORDER phase: publish step k once the recorder is close enough behind."""
        if self.use_recorder and self.recorder_progress < self.k - rc.RECORDER_WINDOW:
            return
        self._publish_step()
        if self.k == self.K:
            self._done()
            return
        self.phase = INPUTS
        self.t_wait = time.monotonic()

    def _bad(self, i: int, msg: QuantizedInput) -> str | None:
        if not 1 <= msg.vessel_id <= self.N:
            return f"vessel_id {msg.vessel_id} outside 1..{self.N}"
        if msg.vessel_id != i:
            return f"vessel_id {msg.vessel_id} on {rc.input_topic(i)}"
        if not (math.isfinite(msg.o_u) and math.isfinite(msg.o_r) and msg.o_u > 0 and msg.o_r > 0):
            return f"non-finite or non-positive quantization step (o_u = {msg.o_u!r}, o_r = {msg.o_r!r})"
        Qu, Qr = msg.n_u * msg.o_u, msg.n_r * msg.o_r
        if not (math.isfinite(Qu) and math.isfinite(Qr)):
            return f"non-finite input Q = ({Qu!r}, {Qr!r})"
        return None

    @_guarded
    def _on_input(self, i: int, msg: QuantizedInput) -> None:
        if self.mode == rc.REALTIME:
            self._on_input_realtime(i, msg)
            return
        if self.phase == FINISHED:
            return
        why = self._bad(i, msg)
        if why is None and (self.phase != INPUTS or msg.k != self.k):
            why = f"k = {msg.k} while the plant is at step {self.k}" + ("" if self.phase == INPUTS else
                                                                        f" ({self.phase})")
        if why is not None:
            self.fatal(f"bad quantized_input from {controller_fqn(i)} (vessel {i}) at step {self.k}: {why}",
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
        self.plant.advance([m.n_u * m.o_u for m in ins], [m.n_r * m.o_r for m in ins])  # type: ignore[union-attr]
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
        if self.mode == rc.REALTIME:
            info = (f"realtime: {self.missed} of {self.K} deadlines missed (worst lateness "
                    f"{1e3 * self.worst_late:.1f} ms); dropped inputs per vessel {self.dropped}")
            self.get_logger().info(info)
            self._event(RunEvent.INFO, info)
        self.get_logger().info(text)
        self._event(RunEvent.DONE, text)
        self._finish(EXIT_OK, text)

    # ---- realtime --------------------------------------------------------------------------------
    def _on_input_realtime(self, i: int, msg: QuantizedInput) -> None:
        why = self._bad(i, msg)
        if why is not None:
            self.dropped[i - 1] += 1
            if self.dropped[i - 1] == 1:
                self.get_logger().warning(f"dropped bad quantized_input from {controller_fqn(i)} (k = {msg.k}): "
                                          f"{why} (logged once per sender)")
            return
        self.levels[i - 1] = (msg.n_u, msg.n_r)
        self.levels_o[i - 1] = (msg.o_u, msg.o_r)

    @_guarded
    def _on_tick(self) -> None:
        if self.phase == FINISHED:
            return
        due = self.t_start + (self.k + 1) * self.dt
        late = time.monotonic() - due
        if late > self.dt:
            self.missed += 1
        self.worst_late = max(self.worst_late, late)
        lv, lo = self.levels, self.levels_o
        self.plant.advance([lv[i][0] * lo[i][0] for i in range(self.N)], [lv[i][1] * lo[i][1] for i in range(self.N)])
        self.k += 1
        self._publish_step()
        if self.k >= self.K:
            self._done()

    # ---- publishing ----------------------------------------------------------------------------
    def _publish_latched(self) -> None:
        if self.published_latched:
            return
        self.published_latched = True
        sc = self.scenario
        ob = Obstacles(x=[o[0] for o in self.obstacles], y=[o[1] for o in self.obstacles],
                       ro_lo=float(sc.apf.Ro_lo), ro_hi=float(sc.apf.Ro_hi))
        ob.header.stamp = stamp_of(0, self.dt_ns)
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
        """/clock t_k, /formation_reference k, per vessel state k and contacts k (none at k = K), odom."""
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
        for i in range(N):
            x, y, psi, u, v, r = xs[i]
            st = self._m_state[i]
            st.header.stamp.sec, st.header.stamp.nanosec = sec, nsec
            st.k, st.x, st.y, st.psi, st.u, st.v, st.r = k, x, y, psi, u, v, r
            st.x_dot, st.y_dot = vg[i]
            self.pub_state[i].publish(st)
            if k == self.K:  # the final state closes the run: no step K is computed, so no contacts
                continue
            ids = [j + 1 for j in range(N) if j != i and in_range(x, y, [positions[j]], rng)]
            obst = in_range(x, y, self.obstacles, rng)
            ct = self._m_contacts[i]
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
            self._publish_viz(sec, nsec, xs, (ref.x, ref.y, ref.x_dot, ref.y_dot), ref.slot_x, ref.slot_y)

    def _publish_viz(self, sec: int, nsec: int, xs: Sequence[Sequence[float]], p0: Sequence[float],
                     slot_x: Sequence[float], slot_y: Sequence[float]) -> None:
        """Every /usv<i>/path (pose appended; published as assembled CDR bytes), then /usvf/markers."""
        for i, path in enumerate(self.paths):
            s = xs[i]
            path.append(sec, nsec, s[0], s[1], s[2])
            self.pub_path[i].publish(path.serialized())
        self.pub_markers.publish(self.markers.update(sec, nsec, xs, p0, list(zip(slot_x, slot_y))))

    def wait_acked(self, timeout_s: float = 5.0) -> bool:
        """Block until every reliable publisher's samples are acknowledged (before exiting)."""
        return rc.wait_all_acked((self.pub_clock, self.pub_ref, self.pub_obst, self.pub_scen, self.pub_event,
                                  *self.pub_state, *self.pub_contacts, *self.pub_odom, *self.pub_path,
                                  *([self.pub_markers] if self.pub_markers is not None else [])), timeout_s)


def spin_until_exit(executor: Any, nodes: Sequence[Any], *, context: Any = None, poll_s: float = 0.1,
                    linger_s: float = 0.3) -> tuple[int, Any]:
    """Spin until some node has a non-None ``exit_code`` (or the context is shut down).

    Returns (exit code, the node that finished; None on shutdown). After the first node finishes
    the executor is spun ``linger_s`` longer so that its last events go out.
    """
    while rclpy.ok(context=context):
        for n in nodes:
            if getattr(n, "exit_code", None) is not None:
                t_end = time.monotonic() + linger_s
                while rclpy.ok(context=context) and time.monotonic() < t_end:
                    executor.spin_once(timeout_sec=max(0.0, min(poll_s, t_end - time.monotonic())))
                return int(n.exit_code), n
        executor.spin_once(timeout_sec=poll_s)
    return EXIT_INTERRUPTED, None


def main(args: Sequence[str] | None = None) -> int:
    """Console script ``plant_node`` (``--ros-args --params-file plant.yaml -p mode:=...``)."""
    rclpy.init(args=args if args is not None else sys.argv)
    code = EXIT_FATAL
    node: PlantNode | None = None
    try:
        try:
            node = PlantNode(start_parameter_services=False)
        except ParameterError as exc:
            rclpy.logging.get_logger(NODE_NAME).fatal(str(exc))
            return EXIT_PARAMS
        from rclpy.experimental import EventsExecutor
        ex = EventsExecutor()  # about a third of a SingleThreadedExecutor's CPU per message
        ex.add_node(node)
        code, _ = spin_until_exit(ex, [node])
        if code == EXIT_OK:
            node.wait_acked()
        return code
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    except rclpy.executors.ExternalShutdownException:
        return EXIT_INTERRUPTED
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
