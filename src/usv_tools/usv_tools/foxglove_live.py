"""Live view of a run over the Foxglove WebSocket protocol (``usvf run ... --foxglove [PORT]``).

Node ``usvf_foxglove``: a raw subscription to every topic of the run (the bag's topic list,
:func:`usv_tools.topics.expected_topics`) that forwards the serialized CDR bytes, unchanged, to a
channel of a Foxglove WebSocket server of the official ``foxglove-sdk``. Each channel has the topic's
name, message encoding ``cdr`` and a ``ros2msg`` schema named ``pkg/msg/Type`` whose text is the one
the bag holds (:func:`usv_tools.bag.msg_definition`), so Foxglove decodes the live stream as it
decodes the bag (and the layout of ``foxglove/`` applies). The log time of a message is its header
stamp (sim time; the latest ``/clock`` for messages without a header), and the server advertises
the ``Time`` capability with the ``/clock`` time.

QoS: best effort on the per-step and display topics (a viewer never slows the run down: the
publishers do not resend to it), the publishers' latched profile on ``/obstacles`` and
``/usvf/scenario``, whose last message is sent again to each client that subscribes later, and the
event profile on ``/usvf/events``. The server binds to 127.0.0.1 unless told otherwise.
"""

from __future__ import annotations

import logging
import socket
import threading
from typing import Any, Sequence

import foxglove
from foxglove.websocket import Capability, ChannelView, Client
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from usv_core import protocol as proto
from usv_runtime import ros_common as rc

from .bag import has_stamp, msg_definition
from .cdr import header_stamp_ns
from .recorder import message_class

log = logging.getLogger(__name__)

#: Default port of the Foxglove WebSocket protocol (what the Foxglove app proposes).
DEFAULT_PORT = 8765
DEFAULT_HOST = "127.0.0.1"
NODE_NAME = "usvf_foxglove"
_LATCHED = (proto.OBSTACLES, proto.SCENARIO)


def check_address(host: str, port: int) -> None:
    """The live view can bind ``host:port`` (checked before a run starts; ``port`` 0 = any free port).

    Raises:
        ValueError: a port outside 0..65535, an unknown address, or one that is in use.
    """
    if not 0 <= port <= 65535:
        raise ValueError(f"--foxglove: PORT must be in 0..65535 (0: any free port), got {port}")
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise ValueError(f"--foxglove-host: cannot resolve {host!r}: {exc}") from exc
    family, _, _, _, addr = infos[0]
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(addr)
        except OSError as exc:
            raise ValueError(f"--foxglove: cannot listen on {host}:{port}: {exc.strerror or exc}") from exc


def live_qos(topic: str) -> QoSProfile:
    """The QoS the live view subscribes with (see the module docstring)."""
    if topic in _LATCHED:
        return rc.latched_qos()
    if topic == proto.EVENTS:
        return rc.event_qos()
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


def foxglove_schema(type_name: str) -> foxglove.Schema:
    """The ``ros2msg`` schema of a ROS type, as the bag holds it."""
    return foxglove.Schema(name=type_name, encoding="ros2msg", data=msg_definition(type_name).encode())


class _Listener:
    """Notes which latched channels a client subscribed to (called on the server's threads)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.pending: set[str] = set()

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        with self.lock:
            self.pending.add(channel.topic)

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        return None


class FoxgloveLive(Node):
    """Node ``usvf_foxglove``: forwards ``topics`` to a Foxglove WebSocket server on ``host:port``.

    ``port=0`` picks a free port (:attr:`port` tells which). Raises OSError (naming the address)
    when the server cannot bind."""

    def __init__(self, *, topics: Sequence[tuple[str, str]], host: str = DEFAULT_HOST, port: int = DEFAULT_PORT,
                 context: Any = None, name: str = "usv-formation") -> None:
        super().__init__(NODE_NAME, context=context)
        self._fctx = foxglove.Context()
        self._listener = _Listener()
        try:
            self.server = foxglove.start_server(name=name, host=host, port=int(port), context=self._fctx,
                                                capabilities=[Capability.Time], server_listener=self._listener,
                                                supported_encodings=["cdr"])
        except Exception as exc:  # the SDK raises its own error type
            super().destroy_node()
            raise OSError(f"--foxglove: cannot serve on {host}:{port}: {exc}") from exc
        self.host = host
        self._closed = False
        self._sim_ns = 0
        self._last: dict[str, tuple[bytes, int]] = {}
        self._channels: dict[str, foxglove.Channel] = {}
        self._subs = []
        for topic, type_name in topics:
            if topic in self._channels or topic == proto.RECORDER_PROGRESS:
                continue
            ch = foxglove.Channel(topic, schema=foxglove_schema(type_name), message_encoding="cdr",
                                  context=self._fctx)
            self._channels[topic] = ch
            self._subs.append(self.create_subscription(message_class(type_name), topic,
                                                       self._callback(topic, type_name, ch), live_qos(topic),
                                                       raw=True))
        self._timer = self.create_timer(0.2, self._resend_latched)
        log.info("Foxglove live view on ws://%s:%d (%d topics)", host, self.port, len(self._channels))

    @property
    def port(self) -> int:
        """The port the server listens on."""
        return int(self.server.port)

    def _callback(self, topic: str, type_name: str, ch: foxglove.Channel) -> Any:
        stamped = has_stamp(type_name)
        is_clock = topic == proto.CLOCK
        latched = topic in _LATCHED
        server = self.server

        def cb(data: bytes) -> None:
            if self._closed:
                return
            t = header_stamp_ns(data) if stamped else None
            if t is None:
                t = self._sim_ns
            elif is_clock:
                self._sim_ns = t
                server.broadcast_time(t)
            t = max(t, 0)
            if latched:
                self._last[topic] = (bytes(data), t)
            ch.log(bytes(data), log_time=t)

        return cb

    def _resend_latched(self) -> None:
        """The last latched message again on each channel a client subscribed to since the last tick."""
        with self._listener.lock:
            topics, self._listener.pending = self._listener.pending, set()
        for topic in topics:
            last = self._last.get(topic)
            if last is not None:
                self._channels[topic].log(last[0], log_time=last[1])

    def close(self) -> None:
        """Stop the server (clients are disconnected); idempotent."""
        if self._closed:
            return
        self._closed = True
        self._timer.cancel()
        for ch in self._channels.values():
            ch.close()
        self.server.stop()

    def destroy_node(self) -> None:
        """Stop the server, then destroy the node."""
        self.close()
        super().destroy_node()


def live_factory(sc: Any, *, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT):
    """A factory for :class:`usv_tools.orchestrator.Orchestrator` ``extra_nodes``: ``ctx -> [FoxgloveLive]``."""
    from .topics import expected_topics

    def make(ctx: Any) -> list[Node]:
        return [FoxgloveLive(topics=expected_topics(sc), host=host, port=port, context=ctx)]

    return make
