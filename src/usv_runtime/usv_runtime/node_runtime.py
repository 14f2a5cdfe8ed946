"""The one node runtime of usv-formation: base node, parameters, exit codes, spinning, ``main``.

:class:`RuntimeNode` is the base of every node of the system (plant, guidance, controller): it
declares parameters with descriptors (:meth:`RuntimeNode.declare_param`,
:meth:`RuntimeNode.declare_dataclass`), never lets an exception escape a callback
(:meth:`RuntimeNode.guarded`; the EventsExecutor hangs on an exception raised in a timer
callback) and records how it finished in ``exit_code`` / ``exit_reason`` / ``failure``
(:meth:`RuntimeNode.finish`), which :func:`spin_until_exit` looks at. :class:`VesselNode` adds
what the per-vessel nodes share: ``num_vessels``, ``mode``, ``step_timeout``, RunEvents, bad
data, the lockstep watchdog, the end on the plant's DONE.

:func:`run_main` is the body of every node's console script, and the hosts of ``usvf run
--isolation vessel|single`` (``usv_tools.hosts``) spin their nodes with :func:`make_executor` and
:func:`spin_until_exit`. Exit codes are :class:`usv_core.protocol.ExitCode`: 0 done (the plant's
DONE) or stopped by SIGINT/SIGTERM (rclpy's ExternalShutdownException, as ROS tools expect of a
node), 1 unexpected exception, 2 bad parameters, 3 FATAL (bad data or a step timeout in lockstep).
"""

from __future__ import annotations

import signal
import os
import sys
import time
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import rclpy
from builtin_interfaces.msg import Time
from rclpy.clock import Clock, ClockType
from rclpy.context import Context
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from usv_formation_msgs.msg import RunEvent

from usv_core import protocol as proto
from usv_core.auth import AuthError, Verdict
from usv_core.paramcodec import parameter_types
from usv_core.protocol import ExitCode

from . import ros_common as rc
from .lockstep import FiniteCheck, LockstepInbox, stamp_ns
from .ros_common import ParamDoc, ParameterError
from .secure import KEY_FILE_ENV, AuthMixin

__all__ = [
    "ExitCode", "FatalError", "NodeCrash", "RuntimeNode", "VesselNode", "Exit", "EXECUTORS",
    "make_executor", "spin_until_exit", "run_main", "init_node_process", "ignore_stop_signals", "to_parameters",
    "stamp", "set_stamp",
]

#: Longest period of the lockstep step-timeout watchdog (steady clock), s.
WATCHDOG_PERIOD_S = 0.5
#: How long a finishing node waits for its last samples to be acknowledged, s.
ACK_TIMEOUT_S = 2.0
#: Executors of :func:`make_executor`.
EXECUTORS = ("events", "single")


class FatalError(RuntimeError):
    """Bad data or a step timeout in lockstep; the node has published RunEvent FATAL (exit code 3)."""

    exit_code = ExitCode.FATAL


class NodeCrash(RuntimeError):
    """An unexpected exception in a callback of a node (exit code 1); the cause is chained."""

    exit_code = ExitCode.ERROR


def stamp(k: int, dt_ns: int) -> Time:
    """header.stamp of step k: t_k = k dt_ctrl in integer nanoseconds (never accumulated)."""
    t = stamp_ns(k, dt_ns)
    return Time(sec=t // 1_000_000_000, nanosec=t % 1_000_000_000)


def set_stamp(header: Any, k: int, dt_ns: int) -> None:
    """Write t_k = k dt_ctrl into ``header.stamp`` in place (no Time object per message)."""
    st = header.stamp
    st.sec, st.nanosec = divmod(stamp_ns(k, dt_ns), 1_000_000_000)


def to_parameters(flat: Mapping[str, Any], classes: Iterable[type] = ()) -> list[Parameter]:
    """Flat values (``usv_tools.params.*_node_parameters``) -> rclpy Parameters for ``parameter_overrides``.

    Fields of ``classes`` get the declared type (an empty array stays an array of that type);
    any other key gets the type of its value.
    """
    types: dict[str, str] = {}
    for cls in classes:
        types.update(parameter_types(cls))
    out: list[Parameter] = []
    for name, value in flat.items():
        if isinstance(value, tuple):
            value = list(value)
        if name in types:
            t = rc.PARAMETER_TYPES[types[name]]
            if t == Parameter.Type.DOUBLE:
                value = float(value)
            elif t == Parameter.Type.DOUBLE_ARRAY:
                value = [float(v) for v in value]
            out.append(Parameter(name, t, value))
        else:
            out.append(Parameter(name, value=value))
    return out


class RuntimeNode(Node):
    """Base of every node of the system: parameters, guarded callbacks, how it finished."""

    def __init__(self, node_name: str, **node_kwargs: Any) -> None:
        """Create the node (``node_kwargs`` as for rclpy's Node: namespace, context, cli_args, ...)
        and configure it (:meth:`_configure`); a node with bad parameters is destroyed again and
        the :class:`ParameterError` raised."""
        super().__init__(node_name, **node_kwargs)
        #: set when the node is finished: 0 done, 1 crash, 3 FATAL (read by spin_until_exit)
        self.exit_code: int | None = None
        self.exit_reason = ""
        #: the error a caller may raise (FatalError or NodeCrash), None on a regular end
        self.failure: Exception | None = None
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        try:
            self._configure()
        except ParameterError:
            self.destroy_node()
            raise

    def _configure(self) -> None:
        """Declare and check the parameters, create publishers, subscriptions and timers (subclasses)."""
        raise NotImplementedError

    # ---- parameters -------------------------------------------------------------------------
    def param_error(self, name: str, text: str) -> ParameterError:
        """A ParameterError naming this node and the parameter."""
        return ParameterError(f"{self.get_fully_qualified_name()}: parameter {name!r}: {text}")

    def declare_param(self, name: str, type_name: str, description: str, default: Any = None, *,
                      lo: float | None = None, hi: float | None = None) -> Any:
        """Declare one read-only node parameter (range-checked by rclpy); a missing one without default is an error."""
        desc = rc.descriptor(name, type_name, description, lo=lo, hi=hi)
        try:
            param = self.declare_parameter(name, rc.PARAMETER_TYPES[type_name] if default is None else default, desc)
        except ParameterException as exc:
            raise self.param_error(name, str(exc)) from None
        if param.type_ == Parameter.Type.NOT_SET:
            raise ParameterError(f"{self.get_fully_qualified_name()}: {rc.missing_text(name, type_name, description)}")
        return param.value

    def declare_dataclass(self, cls: type, docs: Mapping[str, ParamDoc] | None = None) -> Any:
        """Declare the parameters of a law's dataclass (paramcodec names, ``docs``: unit, meaning,
        range of each) and decode them; every missing or out-of-range one is named at once."""
        values = rc.declare_dataclass_parameters(self, cls, docs=docs)
        return rc.parameters_to_dataclass(self, cls, values)

    def warn_unknown_overrides(self) -> None:
        """Log the given parameters no declaration took (a typo, or a params file of another node)."""
        given = set(getattr(self, "_parameter_overrides", {}))
        unknown = sorted(given - set(self._parameters))
        if unknown:
            self.get_logger().warning(f"ignoring undeclared parameter(s): {', '.join(unknown)}")

    # ---- finishing ------------------------------------------------------------------------------
    def finish(self, code: int, reason: str, failure: Exception | None = None) -> None:
        """The node is done: record how (the first call counts)."""
        if self.exit_code is not None:
            return
        self.exit_code, self.exit_reason, self.failure = int(code), reason, failure

    def crash(self, fn_name: str, exc: Exception) -> None:
        """An unexpected exception in callback ``fn_name``: log the traceback, finish with exit code 1."""
        self.get_logger().fatal(f"unexpected exception in {fn_name}:\n{traceback.format_exc()}")
        failure = NodeCrash(f"{self.get_fully_qualified_name()}: {type(exc).__name__}: {exc}")
        failure.__cause__ = exc
        self.finish(ExitCode.ERROR, str(failure), failure)

    def guarded(self, fn: Callable[..., None]) -> Callable[..., None]:
        """A callback that does nothing once the node is finished and turns an exception into a crash exit."""
        name = getattr(fn, "__name__", None) or getattr(getattr(fn, "func", None), "__name__", "callback")

        def callback(*args: Any) -> None:
            if self.exit_code is not None:
                return
            try:
                fn(*args)
            except Exception as exc:  # noqa: BLE001 - a bug: end the node, keep the traceback
                self.crash(name, exc)

        callback.__name__ = name
        return callback

    def wait_acked(self, timeout_s: float = ACK_TIMEOUT_S) -> bool:
        """Block until every publisher's samples are acknowledged (before the process exits)."""
        return rc.wait_all_acked(self.publishers, timeout_s)


class VesselNode(AuthMixin, RuntimeNode):
    """Base of the guidance and controller nodes of one vessel: common parameters, events, bad data, DONE."""

    def __init__(self, node_name: str, **node_kwargs: Any) -> None:
        """Create the node (``node_kwargs`` as for rclpy's Node: namespace, context, cli_args, ...)."""
        self.dropped = 0
        self._logged_senders: set[tuple[int, str]] = set()
        self._events_pub = None
        super().__init__(node_name, **node_kwargs)

    # ---- parameters -------------------------------------------------------------------------
    def _declare_common(self, *, num_vessels_required: bool) -> None:
        """Declare num_vessels, mode, step_timeout (docs/PROTOCOL.md: every node takes mode, step_timeout)."""
        if num_vessels_required:
            self.num_vessels: int = self.declare_param(
                "num_vessels", "integer", "N, the number of vessels of the fleet (ids 1..N)", lo=1, hi=1000)
        else:
            self.num_vessels = self.declare_param(
                "num_vessels", "integer", "N, the number of vessels of the fleet (ids 1..N); 0 = not given "
                "(then only the own vessel id is accepted)", 0, lo=0, hi=1000)
        self.mode: str = self.declare_param("mode", "string", "lockstep | realtime (docs/PROTOCOL.md)", proto.LOCKSTEP)
        if self.mode not in proto.MODES:
            raise self.param_error("mode", f"must be one of {', '.join(proto.MODES)} (got {self.mode!r})")
        self.step_timeout: float = self.declare_param(
            "step_timeout", "double", "s a lockstep node waits for the rest of a step's inputs before FATAL",
            30.0, lo=1e-3, hi=1e6)
        self.lockstep = self.mode == proto.LOCKSTEP
        self.replay_check = not self.lockstep
        key_file = self.declare_param("auth_key_file", "string", "run key file of `usvf run` (RUN_DIR/run.key): "
                                      "messages are sealed and checked with it; '' = no authentication",
                                      os.environ.get(KEY_FILE_ENV, ""))
        try:
            self.setup_auth(key_file)
        except AuthError as exc:
            raise self.param_error("auth_key_file", str(exc)) from None
        fleet = self.declare_param(
            "fleet_namespace", "string", "namespace of the fleet (the plant's; its usvf/events topic and, by default, "
            "the neighbours' namespaces <fleet>/usv<j>); empty = the namespace above this node's", "")
        self.fleet_ns: str = fleet if fleet else proto.parent_namespace(self.get_namespace())
        if not self.fleet_ns.startswith("/"):
            raise self.param_error("fleet_namespace", f"must be absolute (start with '/'), got {fleet!r}")

    def _check_vessel_id(self, vessel_id: int) -> None:
        """vessel_id in 1..num_vessels; warn when the namespace is not /usv<vessel_id>."""
        hi = self.num_vessels if self.num_vessels > 0 else None
        if vessel_id < 1 or (hi is not None and vessel_id > hi):
            raise self.param_error("vessel_id", f"= {vessel_id}: must be in 1..{hi if hi else 'N'}"
                                    + (f" (num_vessels = {hi})" if hi else ""))
        if self.get_namespace() != proto.ns(vessel_id, self.fleet_ns):
            self.get_logger().warning(
                f"namespace {self.get_namespace()!r} is not {proto.ns(vessel_id, self.fleet_ns)!r} (vessel_id "
                f"{vessel_id}, fleet {self.fleet_ns!r}): the own topics are relative to the node's namespace, the "
                f"others' are found in the fleet namespace (or from parameters)")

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
        events = proto.join(self.fleet_ns, proto.EVENTS_REL)
        self._events_pub = self.create_publisher(RunEvent, events, rc.event_qos())
        self.create_subscription(RunEvent, events, self.guarded(self._on_event), rc.event_qos())

    def _on_event(self, msg: RunEvent) -> None:
        """The plant's DONE: the run is over, the node ends with 0."""
        if msg.level == RunEvent.DONE:
            self.finish(ExitCode.OK, f"DONE from {msg.node}")
            self.get_logger().info(f"run done ({msg.node}): ending")

    def fatal(self, text: str, *, vessel_id: int, k: int, dt_ns: int) -> None:
        """Lockstep: publish RunEvent FATAL, log it, finish with exit code 3."""
        ev = RunEvent(level=RunEvent.FATAL, node=self.get_fully_qualified_name(), vessel_id=max(0, int(vessel_id)),
                      k=max(0, int(k)), text=text)
        ev.header.stamp = stamp(max(0, int(k)), dt_ns)
        if self._events_pub is not None:
            self._events_pub.publish(ev)
        self.get_logger().error(f"FATAL: {text}")
        self.finish(ExitCode.FATAL, text, FatalError(f"{self.get_fully_qualified_name()}: {text}"))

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

    def on_rejected(self, topic: str, sender: str | int, k: int, verdict: Verdict, kind: str) -> None:
        """A message that failed authentication: another run's is dropped; a forged or replayed data
        message is a FATAL in lockstep, dropped (counted, WARN once) in realtime; events are dropped."""
        text = f"{kind} message on {topic} claiming sender {sender} at step {k}: {verdict.reason}"
        if kind == "foreign" or topic == proto.EVENTS or not self.lockstep or self.exit_code is not None:
            if kind != "foreign":
                self.dropped += 1
            self.warn_once(topic, kind, f"dropped {text}")
            return
        own = int(getattr(self, "vessel_id", 0))
        vid = sender if isinstance(sender, int) and self._valid_sender(sender) else own
        self.fatal(f"unauthenticated {text}", vessel_id=vid, k=k, dt_ns=int(getattr(self, "dt_ns", 0)))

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


# ---- executors and spinning ------------------------------------------------------------------
def make_executor(kind: str = "events", context: Context | None = None) -> Any:
    """The executor of the nodes: an EventsExecutor (``events``: about a third of a
    SingleThreadedExecutor's CPU per message) or a SingleThreadedExecutor (``single``)."""
    if kind == "events":
        return EventsExecutor(context=context)
    if kind == "single":
        return SingleThreadedExecutor(context=context)
    raise ValueError(f"executor: one of {', '.join(EXECUTORS)}, got {kind!r}")


@dataclass(frozen=True)
class Exit:
    """How a spin ended: a node finished (its exit code and reason), or a callback raised."""

    code: int
    reason: str
    node: Node | None = None
    failure: Exception | None = None


def spin_until_exit(executor: Any, nodes: Sequence[Node], *, context: Context | None = None,
                    until: Callable[[], bool] | None = None, timeout_sec: float | None = None,
                    poll_sec: float = 0.1, linger_sec: float = 0.0, raise_failure: bool = False) -> Exit | None:
    """Spin until a node of ``nodes`` finishes (``exit_code`` set), ``until()`` holds or
    ``timeout_sec`` passed (then None).

    After a node finished the executor is spun ``linger_sec`` longer so that its last events go
    out. An exception escaping a callback ends the spin with exit code 1 (SystemExit with its
    code); ``raise_failure``: a node's :class:`FatalError` / :class:`NodeCrash` is raised instead
    of returned. Every spin has a timeout (an EventsExecutor must never spin unbounded). A shut
    down context raises rclpy's ExternalShutdownException (SIGINT, SIGTERM).
    """
    t_end = None if timeout_sec is None else time.monotonic() + timeout_sec
    ctx = context if context is not None else (nodes[0].context if nodes else None)
    done: Exit | None = None
    while done is None:
        if ctx is not None and not ctx.ok():
            raise ExternalShutdownException()
        for n in nodes:
            code = getattr(n, "exit_code", None)
            if code is not None:
                done = Exit(int(code), getattr(n, "exit_reason", "") or n.get_fully_qualified_name(), n,
                            getattr(n, "failure", None))
                break
        if done is not None:
            break
        if until is not None and until():
            return None
        left = poll_sec if t_end is None else min(poll_sec, t_end - time.monotonic())
        if left <= 0.0:
            return None
        try:
            executor.spin_once(timeout_sec=left)
        except SystemExit as exc:
            done = Exit(exc.code if isinstance(exc.code, int) else ExitCode.ERROR,
                        f"SystemExit({exc.code!r}) in a callback")
        except (KeyboardInterrupt, ExternalShutdownException):
            raise
        except Exception as exc:  # noqa: BLE001 - a callback that is not guarded: report it, end with 1
            rclpy.logging.get_logger("usvf_runtime").fatal(
                "unexpected exception in a callback:\n" + traceback.format_exc())
            done = Exit(ExitCode.ERROR, f"exception in a callback: {type(exc).__name__}: {exc}", failure=exc)
    if raise_failure and done.failure is not None:
        raise done.failure
    t_linger = time.monotonic() + linger_sec
    try:
        while (ctx is None or ctx.ok()) and time.monotonic() < t_linger:
            executor.spin_once(timeout_sec=max(0.0, min(poll_sec, t_linger - time.monotonic())))
    except Exception:  # noqa: BLE001 - already ending
        pass
    return done


def init_node_process(args: Sequence[str] | None = None) -> Callable[[], bool]:
    """rclpy.init of a node's process with SIGINT / SIGTERM as a request to stop; returns ``stopped()``.

    The process's own handlers only set a flag, which :func:`spin_until_exit` looks at between two
    spins (``until=stopped``): the node then ends as after DONE, destroyed in order, exit code 0.
    rclpy's handlers (chained to Python's default raising KeyboardInterrupt anywhere, even inside an
    rclpy destructor: ``terminate called after throwing ... KeyboardInterrupt``, exit -6; after
    ``rclpy.shutdown`` the signal's default action, exit -2: both seen under ``ros2 launch``, which
    sends SIGINT twice) are not installed.
    """
    requested: list[int] = []

    def on_signal(signum: int, _frame: Any) -> None:
        requested.append(signum)

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, on_signal)
    rclpy.init(args=args if args is not None else sys.argv, signal_handler_options=SignalHandlerOptions.NO)
    return lambda: bool(requested)


def ignore_stop_signals() -> None:
    """The process is ending: SIGINT / SIGTERM from now on are ignored (a launcher's signal that
    arrives during interpreter shutdown would otherwise kill it with -2 / -15, "process has died")."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_IGN)


def run_main(node_cls: Callable[..., RuntimeNode], args: Sequence[str] | None = None, *,
             linger_sec: float = 0.0) -> int:
    """Body of a node's main(): init, build the node, spin until it finishes; the exit code.

    0 done or stopped by SIGINT/SIGTERM, 1 unexpected exception, 2 bad ROS arguments or
    parameters, 3 FATAL (published and logged by the node).
    """
    try:
        stopped = init_node_process(args)
    except _rclpy.RCLError as exc:  # unparsable --ros-args or params file
        print(f"error: bad ROS arguments or params file: {exc}", file=sys.stderr)
        return ExitCode.PARAMS
    node: RuntimeNode | None = None
    try:
        try:
            node = node_cls()
        except ParameterError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return ExitCode.PARAMS
        executor = make_executor("events", node.context)
        executor.add_node(node)
        end = spin_until_exit(executor, [node], until=stopped, linger_sec=linger_sec)
        if end is None:  # SIGINT / SIGTERM (Ctrl-C, the end of ros2 launch): a regular end of a node
            node.get_logger().info("stopped by a signal")
            return ExitCode.OK
        if isinstance(end.failure, NodeCrash) or (end.code == ExitCode.ERROR and end.failure is not None):
            print(f"error: {end.failure}", file=sys.stderr)
        if end.code in (ExitCode.OK, ExitCode.FATAL) and rclpy.ok(context=node.context):
            node.wait_acked()
        return int(end.code)
    except (KeyboardInterrupt, ExternalShutdownException):
        return ExitCode.OK  # stopped from outside (ros2 launch, Ctrl-C): a regular end of a node
    finally:
        if node is not None:
            try:
                node.destroy_node()
            except Exception:  # noqa: BLE001 - the context may already be shut down
                pass
        rclpy.try_shutdown()
        ignore_stop_signals()
