"""``usvf replay``: republish a rosbag2 MCAP bag with its recorded timing, QoS and a /clock.

Works on any rosbag2 bag with MCAP storage (not only ours): every message is published as its
recorded CDR bytes (``publisher.publish(bytes)``, no decoding) on its original topic, with the
QoS its publishers offered when it was recorded (``offered_qos_profiles`` of the channel, else of
metadata.yaml; metadata v9 policy names and the integer enums of older versions), at wall time
``(t - t0) / rate`` after the start for a message of log time ``t`` (``t0``: bag start + ``start``).

``/clock`` (rosgraph_msgs/Clock) is published from the bag time: on a grid of ``clock_rate`` Hz of
bag time, and with the message's log time right before each message whose time is not on the
grid, so a node with ``use_sim_time`` always sees the time of a message no later than the message.
The bag's own ``/clock`` is never republished (it would run twice). Topics whose message type is
not installed (checked by importing ``<pkg>.msg`` and looking the type up, no rosidl_runtime_py),
or whose encoding is not CDR, are reported once by name and skipped.

Sleeping is on ``threading.Event.wait`` until the next event's wall time (no busy wait); a late
process catches up by coalescing the overdue clock ticks, never by dropping messages.
"""

from __future__ import annotations

import argparse
import importlib
import math
import os
import signal
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Iterable, Iterator, Mapping, Sequence

import yaml

from .bag import BagReader
from .bagpath import resolve_bag

if TYPE_CHECKING:  # rclpy is imported only when a replay runs (the pure parts work without ROS)
    from rclpy.context import Context
    from rclpy.node import Node
    from rclpy.qos import QoSProfile

CLOCK_TOPIC = "/clock"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
NODE_NAME = "usvf_replay"
#: History depth when a bag records none (or KEEP_LAST with depth 0, as older rosbag2 versions did).
DEFAULT_DEPTH = 100
#: Exit codes of ``usvf replay``.
EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130
_NS = 1_000_000_000


class ReplayTerminated(BaseException):
    """Raised by the SIGTERM handler of ``usvf replay`` (a clean stop, exit 0)."""


class ReplayError(RuntimeError):
    """The bag cannot be replayed (nothing to replay, no such bag, ...)."""


# ---- bag paths, types, QoS (pure: no rclpy) ------------------------------------------------------
def split_type_name(type_name: str) -> tuple[str, str, str] | None:
    """("pkg", "msg", "Type") of "pkg/msg/Type" (or "pkg/Type"); None for anything else."""
    parts = type_name.split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(x.isidentifier() for x in parts):
        return None
    return parts[0], parts[1], parts[2]


def message_type(type_name: str) -> type | None:
    """The installed generated Python class of a ROS message type, or None when it is not installed.

    Imports ``<pkg>.<ns>`` and looks the class up (what rosidl_runtime_py's get_message does);
    the class must be a rosidl-generated one (its metaclass imports a type support).
    """
    parts = split_type_name(type_name)
    if parts is None:
        return None
    pkg, ns, name = parts
    try:
        module = importlib.import_module(f"{pkg}.{ns}")
    except Exception:  # noqa: BLE001 - ImportError, or a broken package: not usable either way
        return None
    cls = getattr(module, name, None)
    if not isinstance(cls, type) or not hasattr(type(cls), "__import_type_support__"):
        return None
    return cls


def _policy_name(value: Any, names: Mapping[int, str]) -> str | None:
    """A QoS policy as a lower-case name: metadata v9 strings, or the rmw enum integers of v8 and older."""
    if isinstance(value, bool):
        return None
    if isinstance(value, int):
        return names.get(value)
    if isinstance(value, str):
        v = value.strip().lower()
        if v.isdigit():
            return names.get(int(v))
        return v or None
    return None


# rmw enums (rmw/types.h), as written by rosbag2 metadata version <= 8
_HISTORY = {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"}
_RELIABILITY = {0: "system_default", 1: "reliable", 2: "best_effort", 3: "unknown", 4: "best_available"}
_DURABILITY = {0: "system_default", 1: "transient_local", 2: "volatile", 3: "unknown", 4: "best_available"}


@dataclass(frozen=True, kw_only=True)
class QosSpec:
    """The four policies replay offers for one topic (rclpy-free; :meth:`profile` builds the QoSProfile)."""

    history: str = "keep_last"  #: keep_last | keep_all
    depth: int = DEFAULT_DEPTH
    reliability: str = "reliable"  #: reliable | best_effort | best_available
    durability: str = "volatile"  #: volatile | transient_local | best_available

    def profile(self) -> QoSProfile:
        """The rclpy QoSProfile."""
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        return QoSProfile(history=HistoryPolicy[self.history.upper()], depth=self.depth,
                          reliability=ReliabilityPolicy[self.reliability.upper()],
                          durability=DurabilityPolicy[self.durability.upper()])


def parse_qos_profiles(value: Any) -> list[dict[str, Any]]:
    """The list of offered profiles of a topic from channel metadata or metadata.yaml.

    Accepts the YAML text (MCAP channel metadata; metadata.yaml before version 9), an already
    parsed list (metadata.yaml version 9), or nothing. Unparseable input gives an empty list.
    """
    if value is None:
        return []
    if isinstance(value, (bytes, str)):
        text = value.decode() if isinstance(value, bytes) else value
        if not text.strip():
            return []
        try:
            value = yaml.safe_load(text)
        except yaml.YAMLError:
            return []
    if isinstance(value, Mapping):
        value = [value]
    if not isinstance(value, list):
        return []
    return [dict(p) for p in value if isinstance(p, Mapping)]


def qos_from_profiles(profiles: Sequence[Mapping[str, Any]]) -> QosSpec:
    """The QoS to offer on replay, from the recorded publishers' offers (defaults when absent).

    One profile: its history, depth, reliability and durability (KEEP_LAST with depth 0, or an
    unknown/system-default policy, falls back to the default). Several publishers: reliable if
    any offered reliable (a reliable offer serves every request), transient_local only if all
    did (so late joiners of a volatile topic do not get stale messages), KEEP_ALL if any, the
    largest depth. Deadline, lifespan and liveliness are not replayed (rosbag2 play does not
    either: they refer to the recording's timing).
    """
    hist, depths, rel, dur = [], [], [], []
    for p in profiles:
        hist.append(_policy_name(p.get("history"), _HISTORY))
        try:
            depths.append(int(p.get("depth", 0) or 0))
        except (TypeError, ValueError):
            depths.append(0)
        rel.append(_policy_name(p.get("reliability"), _RELIABILITY))
        dur.append(_policy_name(p.get("durability"), _DURABILITY))
    if not profiles:
        return QosSpec()
    history = "keep_all" if "keep_all" in hist else "keep_last"
    depth = max(depths) if max(depths) > 0 else DEFAULT_DEPTH
    known_rel = [r for r in rel if r in ("reliable", "best_effort", "best_available")]
    if not known_rel or "reliable" in known_rel:
        reliability = "reliable"
    elif all(r == "best_effort" for r in known_rel):
        reliability = "best_effort"
    else:
        reliability = "best_available"
    known_dur = [d for d in dur if d in ("volatile", "transient_local", "best_available")]
    if known_dur and len(known_dur) == len(dur) and all(d == "transient_local" for d in known_dur):
        durability = "transient_local"
    elif known_dur and len(known_dur) == len(dur) and all(d == "best_available" for d in known_dur):
        durability = "best_available"
    else:
        durability = "volatile"
    return QosSpec(history=history, depth=depth, reliability=reliability, durability=durability)


@dataclass(frozen=True, kw_only=True)
class BagTopic:
    """One topic of a bag: type, encoding, recorded QoS profiles, message count (if known)."""

    name: str
    type: str
    encoding: str
    profiles: tuple[Mapping[str, Any], ...]
    message_count: int | None = None


def bag_topics(reader: BagReader) -> dict[str, BagTopic]:
    """Every topic of the bag with its recorded QoS: channel metadata first, then metadata.yaml."""
    meta_topics: dict[str, Mapping[str, Any]] = {}
    counts: dict[str, int] = {}
    for entry in (reader.metadata or {}).get("topics_with_message_count", None) or []:
        tm = entry.get("topic_metadata", {}) if isinstance(entry, Mapping) else {}
        if isinstance(tm, Mapping) and "name" in tm:
            meta_topics[str(tm["name"])] = tm
            if isinstance(entry.get("message_count"), int):
                counts[str(tm["name"])] = entry["message_count"]
    out: dict[str, BagTopic] = {}
    for name, type_name in reader.topics().items():
        tm = meta_topics.get(name, {})
        meta = reader.channel_metadata(name)
        profiles = parse_qos_profiles(meta.get("offered_qos_profiles")) or \
            parse_qos_profiles(tm.get("offered_qos_profiles"))
        out[name] = BagTopic(name=name, type=type_name or str(tm.get("type", "")),
                             encoding=reader.channel_encoding(name) or str(tm.get("serialization_format", "cdr")),
                             profiles=tuple(profiles), message_count=counts.get(name))
    return out


def _normalize_topic(name: str) -> str:
    return name if name.startswith("/") else "/" + name


# ---- options, plan ------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class ReplayOptions:
    """What to replay and how fast (see ``usvf replay --help``)."""

    rate: float = 1.0  #: bag seconds per wall second
    loop: bool = False  #: repeat until stopped (time restarts at every pass)
    topics: tuple[str, ...] | None = None  #: only these topics (None: every topic)
    start: float = 0.0  #: s from the bag start
    duration: float | None = None  #: s of bag time from ``start`` (None: to the end)
    clock_rate: float = 100.0  #: /clock ticks per second of bag time
    wait_for_subscribers: float = 0.0  #: s to wait for a subscriber on every replayed topic first
    ack_timeout: float = 5.0  #: s to wait at the end for reliable subscribers to acknowledge

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate) and self.rate > 0):
            raise ValueError(f"rate must be > 0, got {self.rate}")
        if not (math.isfinite(self.clock_rate) and self.clock_rate > 0):
            raise ValueError(f"clock rate must be > 0 Hz, got {self.clock_rate}")
        if not (math.isfinite(self.start) and self.start >= 0):
            raise ValueError(f"start must be >= 0 s, got {self.start}")
        if self.duration is not None and not (math.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"duration must be > 0 s, got {self.duration}")
        if not (math.isfinite(self.wait_for_subscribers) and self.wait_for_subscribers >= 0):
            raise ValueError(f"wait for subscribers must be >= 0 s, got {self.wait_for_subscribers}")


class PlanMessages:
    """The messages of one pass, (log time ns, topic, CDR bytes) in log-time order, read from the bag
    on each iteration: streamed, so a pass over a long bag never holds it in memory."""

    def __init__(self, reader: BagReader, topics: frozenset[str], t0_ns: int, t1_ns: int, count: int) -> None:
        self.reader, self.topics, self.t0_ns, self.t1_ns, self.count = reader, topics, t0_ns, t1_ns, count

    def __iter__(self) -> Iterator[tuple[int, str, bytes]]:
        if not self.topics:
            return
        for topic, _, t, data in self.reader.messages(self.topics):
            if t > self.t1_ns:
                return
            if t >= self.t0_ns:
                yield t, topic, data

    def __len__(self) -> int:
        return self.count

    def without(self, topics: Iterable[str], counts: Mapping[str, int]) -> PlanMessages:
        """The same window without ``topics`` (``counts``: messages per topic in the window)."""
        drop = set(topics)
        return PlanMessages(self.reader, self.topics - drop, self.t0_ns, self.t1_ns,
                            self.count - sum(counts.get(t, 0) for t in drop))


@dataclass(kw_only=True)
class ReplayPlan:
    """The messages of one pass and what is published where (built from the bag; no rclpy)."""

    bag: Path
    bag_start_ns: int  #: first log time of the bag
    bag_end_ns: int  #: last log time of the bag
    t0_ns: int  #: bag time the replay starts at (bag start + start)
    t_end_ns: int  #: bag time a pass ends at (its last message, or the window's end)
    topics: dict[str, tuple[type, QosSpec]]  #: replayed topic -> (message class, QoS)
    skipped: dict[str, str]  #: topic -> why it is not replayed (type not installed, encoding)
    missing: tuple[str, ...]  #: requested topics that are not in the bag
    messages: PlanMessages  #: (log time ns, topic, CDR bytes), log-time order, streamed from the bag
    counts: dict[str, int] = field(default_factory=dict)  #: messages per replayed topic in a pass


def plan_replay(bag: Path | str, *, options: ReplayOptions,
                type_loader: Callable[[str], type | None] = message_type) -> ReplayPlan:
    """Read the bag and select what a pass publishes (topics filter, installed types, time window).

    Streams the bag (one pass for the span when metadata.yaml is missing, one to count the window);
    the plan keeps no message.
    """
    path = resolve_bag(bag)
    reader = BagReader(path)
    topics = bag_topics(reader)
    wanted = None if options.topics is None else {_normalize_topic(t) for t in options.topics}
    missing = tuple(sorted(t for t in (wanted or ()) if t not in topics and t != CLOCK_TOPIC))
    selected: dict[str, tuple[type, QosSpec]] = {}
    skipped: dict[str, str] = {}
    for name, info in sorted(topics.items()):
        if name == CLOCK_TOPIC or (wanted is not None and name not in wanted):
            continue
        if info.encoding != "cdr":
            skipped[name] = f"encoding {info.encoding or '?'} (not cdr)"
            continue
        cls = type_loader(info.type)
        if cls is None:
            skipped[name] = f"type {info.type or '?'} not installed"
            continue
        selected[name] = (cls, qos_from_profiles(info.profiles))

    meta = reader.metadata or {}
    try:
        start = int(meta["starting_time"]["nanoseconds_since_epoch"])
        end = start + int(meta["duration"]["nanoseconds"])
    except (KeyError, TypeError, ValueError):
        start, end = -1, -1  # no metadata: the span needs every message
        for _, _, t, _ in reader.messages():
            start = t if start < 0 else min(start, t)
            end = max(end, t)
        if start < 0:
            raise ReplayError(f"{path}: the bag holds no readable message") from None
    if start < 0:
        raise ReplayError(f"{path}: empty bag (no starting time)")
    t0 = start + round(options.start * _NS)
    window_end = end if options.duration is None else min(end, t0 + round(options.duration * _NS))
    if t0 > end:
        raise ReplayError(f"{path}: --start {options.start} s is past the bag's end "
                          f"({(end - start) / _NS:.3f} s)")
    msgs = PlanMessages(reader, frozenset(selected), t0, window_end, 0)
    counts: dict[str, int] = {}
    t_last = None
    for t, topic, _ in msgs:
        counts[topic] = counts.get(topic, 0) + 1
        t_last = t
    msgs.count = sum(counts.values())
    t_end = t_last if t_last is not None else window_end
    return ReplayPlan(bag=path, bag_start_ns=start, bag_end_ns=end, t0_ns=t0, t_end_ns=t_end,
                      topics=selected, skipped=skipped, missing=missing, messages=msgs, counts=counts)


# ---- the replayer (rclpy) ---------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class ReplayProgress:
    """Where a replay is, for a progress display."""

    pass_index: int  #: 1-based
    bag_time_s: float  #: bag time from the bag start
    fraction: float  #: of the pass (0..1)
    published: int  #: messages of this pass published so far
    total: int  #: messages of a pass
    done: bool = False  #: the pass is complete


@dataclass(kw_only=True)
class ReplayStats:
    """What a replay did, with its timing accuracy (lateness: publish time minus schedule)."""

    passes: int = 0
    published: int = 0  #: messages (not counting /clock)
    clock_ticks: int = 0
    wall_s: float = 0.0  #: wall time of the passes (from the first pass's start)
    pass_wall_s: list[float] = field(default_factory=list)  #: wall time of each complete pass
    late_mean_ms: float = 0.0
    late_max_ms: float = 0.0
    late_p99_ms: float = 0.0
    interrupted: bool = False
    unacked: tuple[str, ...] = ()  #: reliable topics not acknowledged by every subscriber at the end

    def summary(self, plan: ReplayPlan, rate: float) -> str:
        """One line: messages, passes, wall time vs the schedule, lateness."""
        span = (plan.t_end_ns - plan.t0_ns) / _NS
        ideal = span / rate
        per = f", {self.pass_wall_s[-1]:.3f} s for the last full pass" if self.pass_wall_s else ""
        return (f"published {self.published} messages and {self.clock_ticks} /clock ticks in {self.passes} "
                f"pass(es), {self.wall_s:.3f} s wall{per} (schedule {ideal:.3f} s a pass: {span:.3f} s of "
                f"bag at rate {rate:g}); lateness mean {self.late_mean_ms:.3f} ms, p99 {self.late_p99_ms:.3f} ms, "
                f"max {self.late_max_ms:.3f} ms")


class _Stop(Exception):
    """Internal: the stop event was set."""


class Replayer:
    """Publishes a ReplayPlan on a node: raw publishers with the recorded QoS and a /clock publisher."""

    def __init__(self, *, node: Node, plan: ReplayPlan, options: ReplayOptions,
                 progress: Callable[[ReplayProgress], None] | None = None,
                 progress_period_s: float = 0.1, stop: threading.Event | None = None) -> None:
        from rosgraph_msgs.msg import Clock
        from usv_runtime.ros_common import clock_qos

        self.node = node
        self.plan = plan
        self.options = options
        self.progress = progress
        self.progress_period_s = progress_period_s
        self.stop = stop if stop is not None else threading.Event()
        self._log = node.get_logger()
        self._clock_msg = Clock()
        self.clock_pub = node.create_publisher(Clock, CLOCK_TOPIC, clock_qos())
        self.pubs: dict[str, Any] = {}
        failed: dict[str, str] = {}
        for topic, (cls, spec) in plan.topics.items():
            try:
                self.pubs[topic] = node.create_publisher(cls, topic, spec.profile())
            except Exception as exc:  # noqa: BLE001 - e.g. a type support that does not load
                failed[topic] = f"{type(exc).__name__}: {exc}"
        for topic, why in failed.items():
            plan.skipped[topic] = why
            plan.topics.pop(topic)
        if failed:
            plan.messages = plan.messages.without(failed, plan.counts)
            for t in failed:
                plan.counts.pop(t, None)
        self.stats = ReplayStats()

    def report_skipped(self) -> None:
        """One warning line naming the skipped topics (and one for requested topics not in the bag)."""
        if self.plan.skipped:
            self._log.warning("not replayed (type not installed or unusable): " + ", ".join(
                f"{t} ({why})" for t, why in sorted(self.plan.skipped.items())))
        if self.plan.missing:
            self._log.warning("requested topics not in the bag: " + ", ".join(self.plan.missing))

    # -- waiting ----------------------------------------------------------------------------------
    def _sleep_until(self, wall_ns: int) -> None:
        d = wall_ns - time.monotonic_ns()
        if d > 0 and self.stop.wait(d / _NS):
            raise _Stop
        if self.stop.is_set():
            raise _Stop

    def wait_for_subscribers(self, timeout_s: float) -> list[str]:
        """Wait until every replayed topic has a matched subscription; the topics still without one."""
        deadline = time.monotonic() + timeout_s
        while True:
            lonely = [t for t, p in self.pubs.items() if p.get_subscription_count() == 0]
            if not lonely or time.monotonic() >= deadline:
                return lonely
            if self.stop.wait(0.02):
                raise _Stop

    # -- one pass -----------------------------------------------------------------------------------
    def _publish_clock(self, t_ns: int) -> None:
        c = self._clock_msg.clock
        c.sec, c.nanosec = divmod(t_ns, _NS)
        self.clock_pub.publish(self._clock_msg)
        self.stats.clock_ticks += 1

    def _pass(self, index: int, lateness: list[int]) -> float:
        """Publish one pass; its wall time in s."""
        plan, rate = self.plan, self.options.rate
        t0, t_end = plan.t0_ns, plan.t_end_ns
        period = max(1, round(_NS / self.options.clock_rate))
        total = len(plan.messages)
        wall0 = time.monotonic_ns()
        last_clock = -1
        next_tick = t0
        next_progress = 0
        published = 0
        pubs = self.pubs

        def wall_of(t: int) -> int:
            return wall0 + round((t - t0) / rate)

        def report(t: int, done: bool = False) -> None:
            nonlocal next_progress
            now = time.monotonic_ns()
            if self.progress is None or (now < next_progress and not done):
                return
            next_progress = now + round(self.progress_period_s * _NS)
            span = t_end - t0
            self.progress(ReplayProgress(pass_index=index, bag_time_s=(t - plan.bag_start_ns) / _NS,
                                         fraction=(t - t0) / span if span > 0 else 1.0, published=published,
                                         total=total, done=done))

        def ticks_before(limit: int, inclusive: bool) -> None:
            """The /clock grid ticks before ``limit`` (and at it when inclusive), coalescing overdue ones."""
            nonlocal next_tick, last_clock
            while next_tick < limit or (inclusive and next_tick == limit):
                self._sleep_until(wall_of(next_tick))
                now_bag = t0 + (time.monotonic_ns() - wall0) * rate
                due = t0 + int((now_bag - t0) // period) * period  # latest tick whose time has come
                if due > next_tick:
                    if due > limit or (due == limit and not inclusive):
                        next_tick = due
                        break  # behind even the next event: that event publishes the clock
                    next_tick = due
                self._publish_clock(next_tick)
                last_clock = next_tick
                next_tick += period
                report(last_clock)
            if next_tick <= limit:  # skipped ticks: continue on the grid after ``limit``
                next_tick = t0 + ((limit - t0) // period + 1) * period

        # every pass starts its clock at t0 (with --loop the time goes back to it), however late the
        # pass begins: the tick at t0 is never coalesced away
        self._publish_clock(t0)
        last_clock, next_tick = t0, t0 + period
        for t, topic, data in plan.messages:
            ticks_before(t, inclusive=False)
            self._sleep_until(wall_of(t))
            if last_clock != t:
                self._publish_clock(t)
                last_clock = t
                if next_tick <= t:
                    next_tick = t0 + ((t - t0) // period + 1) * period
            pubs[topic].publish(data)
            lateness.append(time.monotonic_ns() - wall_of(t))
            published += 1
            self.stats.published += 1
            report(t)
        ticks_before(t_end, inclusive=True)
        if last_clock != t_end:
            self._sleep_until(wall_of(t_end))
            self._publish_clock(t_end)
        report(t_end, done=True)
        return (time.monotonic_ns() - wall0) / _NS

    def run(self) -> ReplayStats:
        """Wait for subscribers (if asked), publish pass after pass, wait for acknowledgements.

        ``stop`` (set from another thread) ends the replay early with ``stats.interrupted``;
        KeyboardInterrupt and ReplayTerminated propagate (the caller cleans up).
        """
        lateness: list[int] = []
        wall0 = time.monotonic()
        try:
            if self.options.wait_for_subscribers > 0:
                lonely = self.wait_for_subscribers(self.options.wait_for_subscribers)
                if lonely:
                    self._log.warning(f"no subscriber after {self.options.wait_for_subscribers:g} s on: "
                                      + ", ".join(sorted(lonely)))
            wall0 = time.monotonic()
            while True:
                self.stats.passes += 1
                self.stats.pass_wall_s.append(self._pass(self.stats.passes, lateness))
                if not self.options.loop:
                    break
        except _Stop:
            self.stats.interrupted = True
        finally:
            self.stats.wall_s = time.monotonic() - wall0
            if lateness:
                s = sorted(lateness)
                self.stats.late_mean_ms = sum(s) / len(s) / 1e6
                self.stats.late_max_ms = s[-1] / 1e6
                self.stats.late_p99_ms = s[min(len(s) - 1, int(0.99 * len(s)))] / 1e6
        if not self.stats.interrupted:
            self.stats.unacked = tuple(self.wait_acked(self.options.ack_timeout))
        return self.stats

    def wait_acked(self, timeout_s: float) -> list[str]:
        """Block until reliable subscribers hold every message (at most ``timeout_s``); topics not acked."""
        from rclpy.duration import Duration
        from rclpy.qos import ReliabilityPolicy
        deadline = time.monotonic() + timeout_s
        out = []
        for topic, pub in [(CLOCK_TOPIC, self.clock_pub), *self.pubs.items()]:
            if pub.qos_profile.reliability != ReliabilityPolicy.RELIABLE:
                continue
            left = max(0.0, deadline - time.monotonic())
            if not pub.wait_for_all_acked(Duration(nanoseconds=int(left * _NS))):
                out.append(topic)
        return out


def replay(bag: Path | str, *, options: ReplayOptions, context: Context | None = None,
           domain_id: int | None = None, progress: Callable[[ReplayProgress], None] | None = None,
           stop: threading.Event | None = None,
           on_plan: Callable[[ReplayPlan], None] | None = None) -> tuple[ReplayPlan, ReplayStats]:
    """Replay a bag on a node of its own.

    With ``context`` None a context is initialized here (``domain_id``, no rclpy signal handlers:
    the caller owns SIGINT/SIGTERM) and always shut down (``try_shutdown``) on the way out.
    """
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    plan = plan_replay(bag, options=options)
    own = context is None
    ctx = context
    node = None
    try:
        if own:
            from rclpy.context import Context as _Context
            ctx = _Context()
            rclpy.init(context=ctx, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
        from rclpy.node import Node as _Node
        node = _Node(NODE_NAME, context=ctx, start_parameter_services=False)
        rp = Replayer(node=node, plan=plan, options=options, progress=progress, stop=stop)
        rp.report_skipped()
        clock_only = options.topics is not None and CLOCK_TOPIC in {_normalize_topic(t) for t in options.topics}
        if not plan.topics and not clock_only:
            raise ReplayError(f"{plan.bag}: no topic to replay" + (" (of those requested)" if options.topics else ""))
        if on_plan is not None:
            on_plan(plan)
        return plan, rp.run()
    finally:
        if node is not None:
            node.destroy_node()
        if own:
            rclpy.try_shutdown(context=ctx)


# ---- command line ---------------------------------------------------------------------------------
class _ProgressLine:
    """Progress on stderr: one line redrawn on a terminal, a line every ``period_s`` otherwise."""

    def __init__(self, *, stream: Any = None, period_s: float = 1.0) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.period_s = period_s
        self._next = 0.0
        self._dirty = False

    def __call__(self, p: ReplayProgress) -> None:
        now = time.monotonic()
        if not self.tty and now < self._next and not p.done:
            return
        self._next = now + self.period_s
        line = (f"replay{f' pass {p.pass_index}' if p.pass_index > 1 else ''}: bag time {p.bag_time_s:9.3f} s  "
                f"{100 * p.fraction:5.1f} %  {p.published}/{p.total} messages")
        if self.tty:
            self.stream.write("\r\x1b[K" + line + ("\n" if p.done else ""))
            self._dirty = not p.done
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def end(self) -> None:
        """Finish a redrawn line (before other output)."""
        if self.tty and self._dirty:
            self.stream.write("\n")
            self.stream.flush()
            self._dirty = False


@contextmanager
def _stop_signals() -> Iterator[None]:
    """SIGINT raises KeyboardInterrupt, SIGTERM ReplayTerminated; later signals are ignored during cleanup."""
    def on_term(signum: int, frame: Any) -> None:
        _ignore()
        raise ReplayTerminated

    def on_int(signum: int, frame: Any) -> None:
        _ignore()
        raise KeyboardInterrupt

    def _ignore() -> None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        signal.signal(signal.SIGTERM, signal.SIG_IGN)

    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    signal.signal(signal.SIGINT, on_int)
    signal.signal(signal.SIGTERM, on_term)
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)


def cmd_replay(args: argparse.Namespace) -> int:
    """``usvf replay``: republish a bag (recorded bytes, QoS and timing) with a /clock from the bag time."""
    if not os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE"):
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if args.domain_id is not None:
        if not 0 <= args.domain_id <= 232:
            print(f"usvf replay: --domain-id must be in 0..232, got {args.domain_id}", file=sys.stderr)
            return EXIT_USAGE
        os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)
    try:
        options = ReplayOptions(rate=args.rate, loop=args.loop, topics=tuple(args.topics) if args.topics else None,
                                start=args.start, duration=args.duration, clock_rate=args.clock_rate,
                                wait_for_subscribers=args.wait_for_subscribers)
    except ValueError as exc:
        print(f"usvf replay: {exc}", file=sys.stderr)
        return EXIT_USAGE
    progress = _ProgressLine()
    interrupted_code: int | None = None
    with _stop_signals():
        try:
            plan, stats = replay(args.bag, options=options, domain_id=args.domain_id, progress=progress,
                                 on_plan=lambda p: _print_plan(p, options))
        except KeyboardInterrupt:
            interrupted_code = EXIT_INTERRUPTED
        except ReplayTerminated:
            interrupted_code = EXIT_OK
        except (FileNotFoundError, ReplayError) as exc:
            progress.end()
            print(f"usvf replay: {exc}", file=sys.stderr)
            return EXIT_USAGE if isinstance(exc, FileNotFoundError) else EXIT_ERROR
    progress.end()
    if interrupted_code is not None:
        print("usvf replay: " + ("interrupted" if interrupted_code else "terminated"), file=sys.stderr)
        return interrupted_code
    print("usvf replay: " + stats.summary(plan, options.rate), file=sys.stderr)
    if stats.unacked:
        print("usvf replay: not acknowledged by every subscriber within "
              f"{options.ack_timeout:g} s: {', '.join(stats.unacked)}", file=sys.stderr)
    return EXIT_OK


def _print_plan(plan: ReplayPlan, options: ReplayOptions) -> None:
    span = (plan.t_end_ns - plan.t0_ns) / _NS
    print(f"usvf replay: {plan.bag}: {len(plan.messages)} messages on {len(plan.topics)} topics, "
          f"{span:.3f} s of bag time from {(plan.t0_ns - plan.bag_start_ns) / _NS:.3f} s at rate {options.rate:g}"
          f"{' (loop)' if options.loop else ''}; /clock at {options.clock_rate:g} Hz of bag time",
          file=sys.stderr)


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``usvf replay`` to the ``usvf`` parser."""
    sp = sub.add_parser("replay", help="republish a recorded bag (bytes, QoS, timing) with a /clock",
                        description=cmd_replay.__doc__)
    sp.add_argument("bag", help="a bag directory, a .mcap file, or a run directory holding bag/")
    sp.add_argument("--rate", type=float, default=1.0, help="playback rate (bag s per wall s, default 1)")
    sp.add_argument("--loop", action="store_true", help="repeat until Ctrl-C (time restarts at each pass)")
    sp.add_argument("--topics", nargs="+", metavar="T", help="replay only these topics")
    sp.add_argument("--start", type=float, default=0.0, metavar="S", help="start S seconds after the bag start")
    sp.add_argument("--duration", type=float, default=None, metavar="D", help="replay D seconds of bag time")
    sp.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: the environment's)")
    sp.add_argument("--clock-rate", type=float, default=100.0, metavar="HZ",
                    help="/clock ticks per second of bag time (default 100)")
    sp.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="SECONDS",
                    help="before starting, wait up to SECONDS for a subscriber on every replayed topic")
    sp.set_defaults(fn=cmd_replay)


__all__ = [
    "BagTopic", "QosSpec", "ReplayError", "ReplayOptions", "ReplayPlan", "ReplayProgress", "ReplayStats",
    "ReplayTerminated", "Replayer", "bag_topics", "cmd_replay", "message_type", "parse_qos_profiles",
    "plan_replay", "qos_from_profiles", "register", "replay", "resolve_bag", "split_type_name",
]
