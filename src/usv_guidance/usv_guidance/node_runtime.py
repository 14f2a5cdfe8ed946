"""What the per-vessel nodes (guidance, controller) share: node parameters, RunEvents, exits, main().

:class:`VesselNode` declares ``num_vessels``, ``mode``, ``step_timeout`` with descriptors,
reports bad data and timeouts (RunEvent FATAL on /usvf/events in lockstep; dropped and logged
once per sender in realtime), ends on the plant's DONE, and never lets an exception escape a
callback (the EventsExecutor hangs on an exception raised in a timer callback): the node sets
``exit_code`` / ``exit_reason`` instead, which :func:`spin_nodes` (and ``usv_sim.hosts``) look at.

Exit codes of :func:`run_main`: 0 done (the plant's DONE), 1 unexpected exception, 2 bad
parameters, 3 FATAL (bad data or step timeout in lockstep), 130 interrupted (SIGINT/SIGTERM).
"""

from __future__ import annotations

import sys
import time
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

import rclpy
from builtin_interfaces.msg import Time
from rclpy.clock import Clock, ClockType
from rclpy.context import Context
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from usv_formation_msgs.msg import RunEvent

from . import ros_common as rc
from .lockstep import FiniteCheck, LockstepInbox, stamp_ns
from .paramcodec import parameter_types
from .ros_common import ParameterError

__all__ = [
    "EXIT_OK", "EXIT_ERROR", "EXIT_PARAMS", "EXIT_FATAL", "EXIT_INTERRUPTED", "FatalError", "VesselNode",
    "make_executor", "spin_nodes", "run_main", "to_parameters", "stamp", "set_stamp",
]

EXIT_OK, EXIT_ERROR, EXIT_PARAMS, EXIT_FATAL, EXIT_INTERRUPTED = 0, 1, 2, 3, 130
#: Longest period of the lockstep step-timeout watchdog (steady clock), s.
WATCHDOG_PERIOD_S = 0.5
#: How long a finishing node waits for its last samples to be acknowledged, s.
ACK_TIMEOUT_S = 2.0


class FatalError(RuntimeError):
    """Bad data or a step timeout in lockstep; the node has published RunEvent FATAL (exit code 3)."""

    exit_code = EXIT_FATAL


class NodeCrash(RuntimeError):
    """An unexpected exception in a callback of a node (exit code 1); the cause is chained."""

    exit_code = EXIT_ERROR


def stamp(k: int, dt_ns: int) -> Time:
    """header.stamp of step k: t_k = k dt_ctrl in integer nanoseconds (as the plant's)."""
    t = stamp_ns(k, dt_ns)
    return Time(sec=t // 1_000_000_000, nanosec=t % 1_000_000_000)


def set_stamp(header: Any, k: int, dt_ns: int) -> None:
    """Write t_k = k dt_ctrl into ``header.stamp`` in place (no Time object per message)."""
    st = header.stamp
    st.sec, st.nanosec = divmod(stamp_ns(k, dt_ns), 1_000_000_000)


def to_parameters(flat: Mapping[str, Any], classes: Iterable[type] = ()) -> list[Parameter]:
    """Flat values (``usv_sim.params.*_node_parameters``) -> rclpy Parameters for ``parameter_overrides``.

    Fields of ``classes`` get the declared type (an empty array stays an array of that type);
    any other key gets the type of its value.
    """
    types: dict[str, str] = {}
    for cls in classes:
        types.update(parameter_types(cls))
    by_name = {"bool": Parameter.Type.BOOL, "integer": Parameter.Type.INTEGER, "double": Parameter.Type.DOUBLE,
               "string": Parameter.Type.STRING, "bool_array": Parameter.Type.BOOL_ARRAY,
               "integer_array": Parameter.Type.INTEGER_ARRAY, "double_array": Parameter.Type.DOUBLE_ARRAY,
               "string_array": Parameter.Type.STRING_ARRAY}
    out: list[Parameter] = []
    for name, value in flat.items():
        if isinstance(value, tuple):
            value = list(value)
        if name in types:
            t = by_name[types[name]]
            if t == Parameter.Type.DOUBLE:
                value = float(value)
            elif t == Parameter.Type.DOUBLE_ARRAY:
                value = [float(v) for v in value]
            out.append(Parameter(name, t, value))
        else:
            out.append(Parameter(name, value=value))
    return out


class VesselNode(Node):
    """Base of the guidance and controller nodes of one vessel: parameters, events, failures, DONE."""

    def __init__(self, node_name: str, **node_kwargs: Any) -> None:
        """Create the node (``node_kwargs`` as for rclpy's Node: namespace, context, cli_args, ...)."""
        super().__init__(node_name, **node_kwargs)
        #: set when the node is finished: 0 DONE, 1 crash, 3 FATAL (read by spin_nodes / usv_sim.hosts)
        self.exit_code: int | None = None
        self.exit_reason = ""
        #: the error to raise out of spin_nodes (FatalError or NodeCrash), None on DONE
        self.failure: Exception | None = None
        self.dropped = 0
        self._logged_senders: set[tuple[int, str]] = set()
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._events_pub = None
        try:
            self._configure()
        except ParameterError:
            self.destroy_node()
            raise

    def _configure(self) -> None:
        """Declare and check the parameters, create publishers, subscriptions and timers (subclasses)."""
        raise NotImplementedError

    # ---- parameters -------------------------------------------------------------------------
    def _param_error(self, name: str, text: str) -> ParameterError:
        return ParameterError(f"{self.get_fully_qualified_name()}: parameter {name!r}: {text}")

    def _declare(self, name: str, type_name: str, description: str, default: Any = None, *,
                 lo: float | None = None, hi: float | None = None) -> Any:
        """Declare one read-only node parameter (range-checked by rclpy); a missing one without default is an error."""
        desc = rc.descriptor(name, type_name, description, lo=lo, hi=hi)
        ptype = {"integer": Parameter.Type.INTEGER, "double": Parameter.Type.DOUBLE,
                 "string": Parameter.Type.STRING, "bool": Parameter.Type.BOOL}[type_name]
        try:
            param = self.declare_parameter(name, ptype if default is None else default, desc)
        except ParameterException as exc:
            raise self._param_error(name, str(exc)) from None
        if param.type_ == Parameter.Type.NOT_SET:
            raise self._param_error(name, f"({type_name}) is required: {description}")
        return param.value

    def _declare_dataclass(self, cls: type) -> Any:
        """Declare the parameters of a law's dataclass (paramcodec names) and decode them."""
        try:
            values = rc.declare_dataclass_parameters(self, cls)
        except ParameterException as exc:
            raise ParameterError(f"{self.get_fully_qualified_name()}: {exc}") from None
        return rc.parameters_to_dataclass(self, cls, values)

    def _declare_common(self, *, num_vessels_required: bool) -> None:
        """Declare num_vessels, mode, step_timeout (docs/PROTOCOL.md: every node takes mode, step_timeout)."""
        if num_vessels_required:
            self.num_vessels: int = self._declare(
                "num_vessels", "integer", "N, the number of vessels of the fleet (ids 1..N)", lo=1, hi=1000)
        else:
            self.num_vessels = self._declare(
                "num_vessels", "integer", "N, the number of vessels of the fleet (ids 1..N); 0 = not given "
                "(then only the own vessel id is accepted)", 0, lo=0, hi=1000)
        self.mode: str = self._declare("mode", "string", "lockstep | realtime (docs/PROTOCOL.md)", rc.LOCKSTEP)
        if self.mode not in rc.MODES:
            raise self._param_error("mode", f"must be one of {', '.join(rc.MODES)} (got {self.mode!r})")
        self.step_timeout: float = self._declare(
            "step_timeout", "double", "s a lockstep node waits for the rest of a step's inputs before FATAL",
            30.0, lo=1e-3, hi=1e6)
        self.lockstep = self.mode == rc.LOCKSTEP

    def _warn_unknown_overrides(self) -> None:
        """Log the given parameters no declaration took (a typo, or a params file of another node)."""
        given = set(getattr(self, "_parameter_overrides", {}))
        unknown = sorted(given - set(self._parameters))
        if unknown:
            self.get_logger().warning(f"ignoring undeclared parameter(s): {', '.join(unknown)}")

    def _check_vessel_id(self, vessel_id: int) -> None:
        """vessel_id in 1..num_vessels; warn when the namespace is not /usv<vessel_id>."""
        hi = self.num_vessels if self.num_vessels > 0 else None
        if vessel_id < 1 or (hi is not None and vessel_id > hi):
            raise self._param_error("vessel_id", f"= {vessel_id}: must be in 1..{hi if hi else 'N'}"
                                    + (f" (num_vessels = {hi})" if hi else ""))
        if self.get_namespace() != rc.ns(vessel_id):
            self.get_logger().warning(f"namespace {self.get_namespace()!r} is not {rc.ns(vessel_id)!r} "
                                      f"(vessel_id {vessel_id}); topics are absolute, the node name is not")

    def own_message_problem(self, m: Any, topic_name: str, check: FiniteCheck) -> str | None:
        """Why a message on one of this vessel's own topics is bad data (foreign vessel_id, a
        non-finite field), None when it is fine."""
        if m.vessel_id != self.vessel_id:
            return f"vessel_id {m.vessel_id} on the {topic_name} topic of vessel {self.vessel_id}"
        bad = check(m)
        return f"non-finite field(s) {', '.join(bad)}" if bad else None

    def _valid_sender(self, vessel_id: int) -> bool:
        """A vessel id of the fleet (1..num_vessels; any id >= 1 when num_vessels is not given)."""
        return vessel_id >= 1 and (self.num_vessels == 0 or vessel_id <= self.num_vessels)

    # ---- events, failures ---------------------------------------------------------------------
    def _setup_events(self) -> None:
        """Publisher of RunEvents; subscription to them (the plant's DONE ends the node)."""
        self._events_pub = self.create_publisher(RunEvent, rc.EVENTS, rc.event_qos())
        self.create_subscription(RunEvent, rc.EVENTS, self.guarded(self._on_event), rc.event_qos())

    def _on_event(self, msg: RunEvent) -> None:
        """The plant's DONE: the run is over, the node ends with 0."""
        if msg.level == RunEvent.DONE:
            self.exit_code, self.exit_reason = EXIT_OK, f"DONE from {msg.node}"
            self.get_logger().info(f"run done ({msg.node}): ending")

    def guarded(self, fn: Callable[..., None]) -> Callable[..., None]:
        """A callback that does nothing once the node is finished and turns an exception into a crash exit."""
        def callback(*args: Any) -> None:
            if self.exit_code is not None:
                return
            try:
                fn(*args)
            except Exception as exc:  # noqa: BLE001 - a bug: end the node, keep the traceback
                self.get_logger().fatal(f"unexpected exception in {fn.__name__}:\n{traceback.format_exc()}")
                self.failure = NodeCrash(f"{self.get_fully_qualified_name()}: {type(exc).__name__}: {exc}")
                self.failure.__cause__ = exc
                self.exit_code, self.exit_reason = EXIT_ERROR, str(self.failure)

        callback.__name__ = getattr(fn, "__name__", "callback")
        return callback

    def fatal(self, text: str, *, vessel_id: int, k: int, dt_ns: int) -> None:
        """Lockstep: publish RunEvent FATAL, log it, finish with exit code 3."""
        ev = RunEvent(level=RunEvent.FATAL, node=self.get_fully_qualified_name(), vessel_id=max(0, int(vessel_id)),
                      k=max(0, int(k)), text=text)
        ev.header.stamp = stamp(max(0, int(k)), dt_ns)
        if self._events_pub is not None:
            self._events_pub.publish(ev)
        self.get_logger().error(f"FATAL: {text}")
        self.failure = FatalError(f"{self.get_fully_qualified_name()}: {text}")
        self.exit_code, self.exit_reason = EXIT_FATAL, text

    def bad_data(self, *, sender: int, topic: str, k: int, reason: str, own_id: int, dt_ns: int) -> None:
        """Bad input (docs/PROTOCOL.md): lockstep -> FATAL naming sender, topic and step; realtime -> drop."""
        text = f"bad data from sender {sender} on {topic} at step {k}: {reason}"
        if self.lockstep:
            vid = sender if self._valid_sender(sender) else own_id
            self.fatal(text, vessel_id=vid, k=k, dt_ns=dt_ns)
            return
        self.dropped += 1
        key = (sender, topic)
        if key not in self._logged_senders:
            self._logged_senders.add(key)
            self.get_logger().error(f"dropped (logged once per sender and topic): {text}")

    # ---- lockstep step timeout ------------------------------------------------------------------
    #: Steady-clock time, s (waits are measured on it, never on sim time); the steady clock of the timers.
    now_s = staticmethod(time.monotonic)

    def _start_watchdog(self, inbox: LockstepInbox, vessel_id: int, dt_ns: int) -> None:
        """Lockstep: check every <= 0.5 s whether a started step waits longer than step_timeout."""
        self._wd = (inbox, vessel_id, dt_ns)
        self.create_timer(min(WATCHDOG_PERIOD_S, self.step_timeout / 4.0), self.guarded(self._watchdog),
                          clock=self.steady)

    def input_topic(self, key: Any) -> str:
        """Topic of an inbox key (for the timeout message)."""
        return str(key)

    def _watchdog(self) -> None:
        """FATAL naming the missing inputs when a started step waited longer than step_timeout."""
        inbox, vessel_id, dt_ns = self._wd
        waited = inbox.waited(self.now_s())
        if inbox.pending() and waited > self.step_timeout:
            missing = ", ".join(self.input_topic(key) for key in inbox.missing())
            self.fatal(f"step_timeout: waited {waited:.1f} s (> {self.step_timeout:g} s) at step {inbox.next} "
                       f"for {missing}", vessel_id=vessel_id, k=inbox.next, dt_ns=dt_ns)

    def wait_acked(self, timeout_s: float = ACK_TIMEOUT_S) -> bool:
        """Block until every publisher's samples are acknowledged (before the process exits)."""
        return rc.wait_all_acked(self.publishers, timeout_s)


# ---- executors and spinning ------------------------------------------------------------------
def make_executor(context: Context | None = None) -> Any:
    """The executor of the per-vessel nodes: an EventsExecutor (a quarter of a SingleThreadedExecutor's CPU per message)."""
    from rclpy.experimental import EventsExecutor
    return EventsExecutor(context=context)


def spin_nodes(executor: Any, nodes: Sequence[Node], *, context: Context | None = None,
               timeout_sec: float | None = None, until: Callable[[], bool] | None = None,
               poll_sec: float = 0.1) -> int | None:
    """Spin until a node finishes (its exit code), ``until()`` holds or ``timeout_sec`` passed (None).

    A node that failed raises its :class:`FatalError` (or :class:`NodeCrash`) out of here. Every
    spin has a timeout (an EventsExecutor must never spin unbounded).
    """
    t_end = None if timeout_sec is None else time.monotonic() + timeout_sec
    ctx = context if context is not None else (nodes[0].context if nodes else None)
    while ctx is None or ctx.ok():
        for n in nodes:
            code = getattr(n, "exit_code", None)
            if code is not None:
                failure = getattr(n, "failure", None)
                if failure is not None:
                    raise failure
                return int(code)
        if until is not None and until():
            return None
        left = poll_sec if t_end is None else min(poll_sec, t_end - time.monotonic())
        if left <= 0.0:
            return None
        executor.spin_once(timeout_sec=left)
    raise ExternalShutdownException()


def run_main(node_cls: Callable[..., VesselNode], args: Sequence[str] | None = None) -> int:
    """Body of a node's main(): init, build the node, spin, exit code (0, 1, 2, 3 or 130)."""
    try:
        rclpy.init(args=args)
    except _rclpy.RCLError as exc:  # unparsable --ros-args or params file
        print(f"error: bad ROS arguments or params file: {exc}", file=sys.stderr)
        return EXIT_PARAMS
    node: VesselNode | None = None
    code = EXIT_ERROR
    try:
        try:
            node = node_cls()
        except ParameterError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return EXIT_PARAMS
        executor = make_executor(node.context)
        executor.add_node(node)
        try:
            code = spin_nodes(executor, [node]) or EXIT_OK
        except FatalError:
            code = EXIT_FATAL  # published and logged by the node
        except NodeCrash as exc:
            print(f"error: {exc}", file=sys.stderr)
            code = EXIT_ERROR
        except (KeyboardInterrupt, ExternalShutdownException):
            code = EXIT_INTERRUPTED
        if code in (EXIT_OK, EXIT_FATAL) and rclpy.ok(context=node.context):
            node.wait_acked()
        return code
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    finally:
        if node is not None:
            try:
                node.destroy_node()
            except Exception:  # noqa: BLE001 - the context may already be shut down
                pass
        rclpy.try_shutdown()
