"""Run identity and authentication for nodes: a mixin that seals what a node publishes and checks
what it receives (the pure part is :mod:`usv_core.auth`).

:class:`AuthMixin` goes before ``rclpy.node.Node`` in a node's bases. After
:meth:`AuthMixin.setup_auth` (called with the ``auth_key_file`` parameter), ``create_publisher``
and ``create_subscription`` of the project's message types (``usv_formation_msgs``, all with a
Header) are sealed and checked transparently:

* publishing: ``header.frame_id = "<frame>;<run_id>;<tag>"`` (:func:`usv_core.auth.seal`), one
  serialization, published as bytes;
* receiving: a raw subscription; the run id and tag are checked on the bytes, then the message is
  deserialized, then a step older than the newest accepted one of the same sender and topic is a
  replay (the same step again goes on to the node, whose lockstep inbox rejects duplicates);
  only then the node's callback runs. A rejected message goes to :meth:`AuthMixin.on_rejected`
  (counted in ``auth_counts``); the node decides (lockstep FATAL, realtime drop and WARN once).

Without a key file (``auth_key_file`` empty: unit tests, legacy hand-started nodes) nothing
changes: plain publishers and subscriptions, every message accepted.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rclpy.serialization import deserialize_message, serialize_message

from usv_core.auth import ReplayGuard, RunKey, Verdict, load_key_file, seal, verify

__all__ = ["AuthMixin", "SealedPublisher", "sealed_type", "claimed_sender"]

#: The environment variable ``usvf run`` sets for its children: the default of ``auth_key_file``.
KEY_FILE_ENV = "USVF_AUTH_KEY_FILE"


def sealed_type(msg_type: type) -> bool:
    """Messages of this type carry the run id and tag (the project's own messages, all with a Header)."""
    return msg_type.__module__.startswith("usv_formation_msgs.")


def claimed_sender(msg: Any) -> str | int:
    """Who a message says it is from: its ``vessel_id``, or the ``node`` of a RunEvent."""
    node = getattr(msg, "node", None)
    if isinstance(node, str) and node:
        return node
    return int(getattr(msg, "vessel_id", 0))


class SealedPublisher:
    """A publisher whose messages get the run id and tag; the rclpy publisher is ``.pub``."""

    __slots__ = ("pub", "rk", "topic", "frame", "_fids")

    def __init__(self, pub: Any, rk: RunKey) -> None:
        self.pub, self.rk = pub, rk
        self.topic = pub.topic_name
        self._fids: dict[str, str] = {}

    def publish(self, msg: Any) -> None:
        """Seal and publish ``msg`` (its header.frame_id is rewritten; the frame before ';' is kept)."""
        h = msg.header
        frame = h.frame_id
        fid = self._fids.get(frame)
        if fid is None:
            base = frame.split(";", 1)[0]
            fid = self.rk.frame_id(base)
            self._fids[frame] = fid
            self._fids[fid] = fid
        h.frame_id = fid
        data = bytearray(serialize_message(msg))
        self.pub.publish(bytes(seal(self.rk, self.topic, data)))

    def __getattr__(self, name: str) -> Any:
        return getattr(self.pub, name)


class AuthMixin:
    """Mixin for rclpy nodes: sealed publishers, checked subscriptions (see the module docstring)."""

    run_key: RunKey | None = None
    #: refuse older steps of a sender (realtime); lockstep nodes leave it to their inbox, which
    #: reports any step out of order as bad data
    replay_check: bool = True

    def setup_auth(self, key_file: str) -> None:
        """Load the key file ('' = no authentication, no run id). Raises usv_core.auth.AuthError."""
        self.run_key = load_key_file(Path(key_file)) if key_file else None
        self.auth_counts: Counter[str] = Counter()
        self._replay = ReplayGuard()
        self._auth_warned: set[tuple[str, str]] = set()

    def create_publisher(self, msg_type: Any, topic: str, qos: Any, **kw: Any) -> Any:  # noqa: D102
        pub = super().create_publisher(msg_type, topic, qos, **kw)  # type: ignore[misc]
        if self.run_key is not None and sealed_type(msg_type):
            return SealedPublisher(pub, self.run_key)
        return pub

    def create_subscription(self, msg_type: Any, topic: str, callback: Callable[[Any], None], qos: Any,
                            **kw: Any) -> Any:  # noqa: D102
        if self.run_key is None or not sealed_type(msg_type) or kw.get("raw"):
            return super().create_subscription(msg_type, topic, callback, qos, **kw)  # type: ignore[misc]
        holder: list[Any] = []
        rk, replay = self.run_key, self._replay
        has_k = "k" in msg_type.get_fields_and_field_types()

        def on_raw(data: bytes) -> None:
            name = holder[0].topic_name if holder else topic
            v = verify(rk, name, data)
            try:
                msg = deserialize_message(data, msg_type)
            except Exception:  # noqa: BLE001 - undecodable bytes (e.g. a truncated payload)
                self.auth_counts["forged"] += 1
                self.on_rejected(name, 0, 0, Verdict(ok=False, reason="undecodable payload"), "forged")
                return
            if not v.ok:
                self._reject(name, msg, v)
                return
            if has_k and self.replay_check:
                sender = claimed_sender(msg)
                if not replay.fresh(name, sender, int(msg.k), allow_equal=True):
                    self._reject(name, msg, Verdict(ok=False, reason=f"replay of step {msg.k} (a newer step of "
                                                    f"sender {sender} was accepted before)"))
                    return
            callback(msg)

        on_raw.__name__ = getattr(callback, "__name__", "on_raw")
        sub = super().create_subscription(msg_type, topic, on_raw, qos, raw=True, **kw)  # type: ignore[misc]
        holder.append(sub)
        return sub

    def _reject(self, topic: str, msg: Any, v: Verdict) -> None:
        kind = "foreign" if v.foreign else ("replay" if v.reason.startswith("replay") else "forged")
        self.auth_counts[kind] += 1
        self.on_rejected(topic, claimed_sender(msg), int(getattr(msg, "k", 0)), v, kind)

    def warn_once(self, topic: str, kind: str, text: str) -> None:
        """Log ``text`` as a warning the first time for this topic and kind."""
        if (topic, kind) not in self._auth_warned:
            self._auth_warned.add((topic, kind))
            self.get_logger().warning(text + " (logged once per topic)")  # type: ignore[attr-defined]

    def on_rejected(self, topic: str, sender: str | int, k: int, verdict: Verdict, kind: str) -> None:
        """A message failed the checks (``kind``: foreign, forged or replay). Default: drop, WARN once."""
        self.warn_once(topic, kind, f"dropped {kind} message on {topic} claiming sender {sender} at step {k}: "
                       f"{verdict.reason}")


def auth_node(name: str, key_file: str, **node_kwargs: Any) -> Any:
    """A plain rclpy node with :class:`AuthMixin` (e.g. the orchestrator's monitor), key loaded."""
    from rclpy.node import Node

    class _AuthNode(AuthMixin, Node):
        pass

    node = _AuthNode(name, **node_kwargs)
    node.setup_auth(key_file)
    return node
