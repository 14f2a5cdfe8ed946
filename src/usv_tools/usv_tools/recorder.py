"""The recorder node: raw subscriptions to every topic of the system, written to a rosbag2 MCAP bag.

Each callback takes the serialized CDR bytes, reads the stamp (and, for the per-step topics, the
step index k) straight from the bytes and appends them to the MCAP writer: no deserialization.
Log time = publish time = the header stamp (sim time); a message without a header gets the
latest /clock stamp (0 before the first). ``/usvf/recorder_progress`` (lockstep flow control,
and the plant's proof that the bag holds the whole run before it sends DONE) is the largest k for
which every recorded per-step topic of every vessel holds all its steps <= k (state 0..k; guidance
command, diagnostics and input 0..min(k, K - 1), as no step K is computed; with sim.dt_guid the
guidance command of the guidance steps k % m == 0 only).
See docs/PROTOCOL.md, section Recording.
"""

from __future__ import annotations

import importlib
from collections import Counter
from pathlib import Path
from typing import Any, Callable, Sequence

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import UInt64

from usv_runtime import ros_common as rc
from usv_core import protocol as proto

from usv_core.auth import RunKey, verify
from .bag import BagWriter, has_stamp, qos_dict, type_hash
from .cdr import header_stamp_ns, step_of

#: Per-vessel topics whose step index k the recorder tracks (completeness, progress).
_STEP_KINDS = ("state", "guidance_cmd", "controller_diag", "quantized_input")


def subscription_qos(topic: str, mode: str) -> QoSProfile:
    """The QoS the recorder subscribes with: compatible with what PROTOCOL.md has each publisher offer."""
    if topic == proto.CLOCK:
        # clock_qos is a reliable publisher: a reliable reader gets every tick; deep history.
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=proto.DATA_DEPTH,
                          reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
    if topic in (proto.OBSTACLES, proto.SCENARIO):
        return rc.latched_qos()
    if topic in (proto.EVENTS, proto.RECORDER_PROGRESS):
        return rc.event_qos()
    if topic == proto.MARKERS or topic.endswith("/path"):
        # display topics of unknown durability: volatile matches any reliable publisher
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=proto.DATA_DEPTH,
                          reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
    return rc.data_qos(mode)


def qos_to_dict(q: QoSProfile) -> dict[str, Any]:
    """An rclpy QoSProfile as an ``offered_qos_profiles`` entry (metadata v9)."""
    return qos_dict(history=q.history.name.lower(), depth=q.depth, reliability=q.reliability.name.lower(),
                    durability=q.durability.name.lower(), deadline_ns=q.deadline.nanoseconds,
                    lifespan_ns=q.lifespan.nanoseconds, liveliness=q.liveliness.name.lower(),
                    lease_ns=q.liveliness_lease_duration.nanoseconds,
                    avoid_ros_namespace_conventions=q.avoid_ros_namespace_conventions)


def message_class(type_name: str) -> type:
    """The generated Python class of "pkg/msg/Type"."""
    pkg, ns, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{ns}"), name)


class _Steps:
    """Received step indices of one topic: ``next`` = length of the complete prefix 0..next-1."""

    __slots__ = ("next", "pending", "stride")

    def __init__(self, stride: int = 1) -> None:
        self.next = 0
        self.pending: set[int] = set()
        #: the topic carries the steps k % stride == 0 only (guidance_cmd with sim.dt_guid): a prefix
        #: 0..next-1 is complete when every such step < next is in
        self.stride = stride

    def add(self, k: int) -> bool:
        """Note step k; True when the complete prefix grew."""
        if k == self.next:
            d = self.stride
            n, p = k + d, self.pending
            while n in p:
                p.discard(n)
                n += d
            self.next = n
            return True
        if k > self.next:
            self.pending.add(k)
        return False


class Recorder(Node):
    """Node ``usvf_recorder``: records ``topics`` into ``bag_dir`` and publishes the recorder progress."""

    def __init__(self, *, bag_dir: Path, topics: Sequence[tuple[str, str]], mode: str, n_vessels: int,
                 steps: int | None = None, context: Any = None, flush_period: float = 1.0,
                 run_key: RunKey | None = None, guid_every: int = 1) -> None:
        super().__init__("usvf_recorder", context=context)
        #: the run's key: messages of the project's types that fail usv_core.auth.verify are not recorded
        self.run_key = run_key
        self.rejected: Counter[str] = Counter()
        if mode not in proto.MODES:
            raise ValueError(f"mode: must be one of {proto.MODES}, got {mode!r}")
        self.mode = mode
        self.n_vessels = int(n_vessels)
        #: K of the run (None: unknown; then the progress stops at K - 1, the last input)
        self.K = None if steps is None else int(steps)
        custom = {"usvf.mode": mode, "usvf.n_vessels": str(n_vessels)}
        if run_key is not None:
            custom["usvf.run_id"] = run_key.run_id
            custom["usvf.auth"] = ("hmac-sha256-128 (messages authenticated)" if run_key.secure
                                   else "off (--insecure): messages were NOT authenticated")
        self._bag = BagWriter(Path(bag_dir), custom_data=custom)
        self._closed = False
        self._sim_ns = 0
        self._progress = -1
        self._written_since_flush = False
        self._types: dict[str, str] = {}
        self._qos: dict[str, QoSProfile] = {}
        self._registered: set[str] = set()
        names = {name for name, _ in topics}
        self._steps: dict[str, dict[int, _Steps]] = {kind: {} for kind in _STEP_KINDS}
        for i in range(1, self.n_vessels + 1):
            for kind in _STEP_KINDS:
                if f"/usv{i}/{kind}" in names:  # only what is recorded is tracked
                    # guidance_cmd at the guidance steps only (k % guid_every == 0, sim.dt_guid)
                    self._steps[kind][i] = _Steps(int(guid_every) if kind == "guidance_cmd" else 1)
        self._tracked = [(kind == "state", s) for kind in _STEP_KINDS for s in self._steps[kind].values()]
        self._progress_pub = self.create_publisher(UInt64, proto.RECORDER_PROGRESS, rc.event_qos())
        self._subs = []
        self._sub_of: dict[str, Any] = {}
        for name, type_name in topics:
            if name == proto.RECORDER_PROGRESS or name in self._types:
                continue
            qos = subscription_qos(name, mode)
            self._types[name] = type_name
            self._qos[name] = qos
            self._subs.append(self.create_subscription(message_class(type_name), name,
                                                       self._callback(name, type_name), qos, raw=True))
            self._sub_of[name] = self._subs[-1]
        self._timer = self.create_timer(flush_period, self._on_timer)

    # ---- hot path -----------------------------------------------------------------------------
    def _callback(self, topic: str, type_name: str) -> Callable[[bytes], None]:
        """The raw callback of one topic: stamp from the bytes, append to the bag, track k."""
        write = self._bag.write
        registered = self._registered
        stamped = has_stamp(type_name)
        # a MarkerArray has no header of its own; its markers' headers carry t_k (CDR: sequence length
        # at offset 4, the first marker's stamp at 8): robust where the /clock time lags behind
        markers = type_name == "visualization_msgs/msg/MarkerArray"
        is_clock = topic == proto.CLOCK
        steps: _Steps | None = None
        parts = topic.split("/")
        if len(parts) == 3 and parts[1].startswith("usv") and parts[1][3:].isdigit() and parts[2] in _STEP_KINDS:
            steps = self._steps[parts[2]].get(int(parts[1][3:]))

        rk = self.run_key if type_name.startswith("usv_formation_msgs/") else None

        def cb(data: bytes) -> None:
            if self._closed:
                return
            if rk is not None and not verify(rk, topic, data).ok:
                self.rejected[topic] += 1  # another run's or a forged message: never into the bag
                return
            t = header_stamp_ns(data) if stamped else None
            if markers and len(data) >= 16 and data[4:8] != b"\0\0\0\0":
                t = header_stamp_ns(data[:4] + data[8:])
            if t is None:
                t = self._sim_ns
            elif is_clock:
                self._sim_ns = t
            if t < 0:
                t = 0
            if topic not in registered:
                self._register(topic)
            write(topic, data, t, t)
            self._written_since_flush = True
            if steps is not None:
                s = step_of(data)
                if s is not None:
                    before = steps.next
                    if steps.add(s[1]) and before - 1 <= self._progress:  # it held the progress back
                        self._update_progress()

        return cb

    def _update_progress(self) -> None:
        """Publish the new progress when every tracked prefix has grown past it."""
        if not self._tracked:
            return
        K = self.K
        k = min((s.next - 1 if is_state or K is None or s.next < K else K) for is_state, s in self._tracked)
        if k > self._progress:
            self._progress = k
            self._progress_pub.publish(UInt64(data=k))

    # ---- registration ---------------------------------------------------------------------------
    def _register(self, topic: str) -> None:
        """Add the topic to the bag with the publishers' offered QoS (else the subscription's)."""
        type_name = self._types[topic]
        infos = [i for i in self.get_publishers_info_by_topic(topic) if i.topic_type == type_name]
        if infos:
            profiles = [qos_to_dict(i.qos_profile) for i in infos]
            th = infos[0].topic_type_hash
            h = str(th) if th.version > 0 else type_hash(type_name)
        else:
            profiles = [qos_to_dict(self._qos[topic])]
            h = type_hash(type_name)
        self._bag.add_topic(topic, type_name, profiles, type_description_hash=h)
        self._registered.add(topic)

    def _on_timer(self) -> None:
        """Write the chunk in progress (bounds what a crash loses) and repeat the progress."""
        if self._closed:
            return
        if self._written_since_flush:
            self._bag.flush()
            self._written_since_flush = False
        if self._progress >= 0:
            self._progress_pub.publish(UInt64(data=self._progress))

    # ---- queries ---------------------------------------------------------------------------
    @property
    def bag_path(self) -> Path:
        """The bag directory."""
        return self._bag.path

    @property
    def progress(self) -> int:
        """Largest k with every tracked per-step topic complete up to k (-1: none yet); K once the
        whole run is in (K given), else at most K - 1."""
        return self._progress

    def counts(self) -> dict[str, int]:
        """Messages recorded per subscribed topic."""
        got = self._bag.counts()
        return {name: got.get(name, 0) for name in self._types}

    def matched_publishers(self) -> dict[str, int]:
        """Subscribed topic -> publishers matched with the recorder (DDS matching, not only discovery:
        only a matched writer delivers its samples, and its transient-local history, to the bag)."""
        return {name: sub.get_publisher_count() for name, sub in self._sub_of.items()}

    def steps_behind(self, k: int) -> list[str]:
        """Per-step topics that do not yet hold every step < k (state: <= k) of their vessel."""
        return [f"/usv{i}/{kind}" for kind in _STEP_KINDS for i, s in self._steps[kind].items()
                if s.next < (k + 1 if kind == "state" else k)]

    def step_counts(self, kind: str) -> dict[int, int]:
        """Vessel id -> complete prefix length of the per-step topic ``kind`` (e.g. "state")."""
        return {i: s.next for i, s in self._steps[kind].items()}

    def complete(self, K: int) -> bool:
        """True when state k = 0..K and command, diagnostics, input k = 0..K-1 of every vessel are in."""
        return (all(s.next >= K + 1 for s in self._steps["state"].values())
                and all(s.next >= K for kind in _STEP_KINDS[1:] for s in self._steps[kind].values()))

    # ---- shutdown -------------------------------------------------------------------------------
    def close(self) -> None:
        """Stop recording and close the bag (summary, footer, metadata.yaml); idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._timer.cancel()
        finally:
            self._bag.close()

    def destroy_node(self) -> None:
        """Close the bag, then destroy the node."""
        self.close()
        super().destroy_node()
