"""The protocol of usv-formation as data (no rclpy): modes, topic and node names, QoS, exit codes.

Every module that names a topic, a node, a mode, an exit code or a QoS profile takes it from
here; :mod:`usv_runtime.ros_common` turns the :class:`QosSpec` values into rclpy profiles, and
the bag tools write them into ``metadata.yaml``. See docs/PROTOCOL.md.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

__all__ = [
    "LOCKSTEP", "REALTIME", "MODES", "DATA_DEPTH", "RECORDER_WINDOW",
    "CLOCK", "REFERENCE", "OBSTACLES", "EVENTS", "SCENARIO", "RECORDER_PROGRESS", "MARKERS",
    "GUIDANCE_NODE", "CONTROLLER_NODE", "PLANT_NODE", "RECORDER_NODE",
    "STATE", "CONTACTS", "ODOM", "PATH", "BROADCAST", "GUIDANCE_CMD", "QUANTIZED_INPUT", "CONTROLLER_DIAG",
    "REFERENCE_REL", "OBSTACLES_REL", "EVENTS_REL", "SCENARIO_REL", "RECORDER_PROGRESS_REL", "MARKERS_REL",
    "FLEET_NS", "join", "parent_namespace", "vessel_rel",
    "ns", "state_topic", "odom_topic", "path_topic", "contacts_topic", "broadcast_topic",
    "command_topic", "input_topic", "diagnostics_topic",
    "QosSpec", "data_qos", "RADIOS", "broadcast_qos", "latched_qos", "event_qos", "clock_qos", "progress_qos", "ExitCode",
]

#: Modes of the system (docs/PROTOCOL.md).
LOCKSTEP = "lockstep"
REALTIME = "realtime"
MODES = (LOCKSTEP, REALTIME)

#: History depth of every data topic: covers the recorder's allowed lag (RECORDER_WINDOW steps).
DATA_DEPTH = 1000
#: In lockstep the plant publishes state k only when the recorder holds every input of k - WINDOW.
RECORDER_WINDOW = 200

# ---- fully qualified topic names in the default fleet namespace (recorder, bags, tools) --------------
CLOCK = "/clock"  #: absolute in every namespace (ROS convention; use_sim_time listens to /clock)
REFERENCE = "/formation_reference"
OBSTACLES = "/obstacles"
EVENTS = "/usvf/events"
SCENARIO = "/usvf/scenario"
RECORDER_PROGRESS = "/usvf/recorder_progress"
MARKERS = "/usvf/markers"

# ---- node names ----------------------------------------------------------------------------------
GUIDANCE_NODE = "guidance_node"
CONTROLLER_NODE = "controller_node"
PLANT_NODE = "plant_node"
#: Fully qualified name of the recorder node.
RECORDER_NODE = "/usvf_recorder"


# ---- relative names (ROS convention: resolved in the node's namespace) ----------------------------
#: A vessel node's own topics, relative: in namespace ``/usv2`` ``state`` is ``/usv2/state``.
STATE = "state"
CONTACTS = "contacts"
ODOM = "odom"
PATH = "path"
BROADCAST = "broadcast"
GUIDANCE_CMD = "guidance_cmd"
QUANTIZED_INPUT = "quantized_input"
CONTROLLER_DIAG = "controller_diag"
#: The fleet's topics, relative to the fleet namespace (the plant's; ``/`` by default).
REFERENCE_REL = "formation_reference"
OBSTACLES_REL = "obstacles"
EVENTS_REL = "usvf/events"
SCENARIO_REL = "usvf/scenario"
RECORDER_PROGRESS_REL = "usvf/recorder_progress"
MARKERS_REL = "usvf/markers"
#: Default fleet namespace: every name below is the one in it.
FLEET_NS = "/"


def join(namespace: str, name: str) -> str:
    """``namespace/name`` as a fully qualified name (``join("/", "usv1")`` is ``/usv1``)."""
    return namespace.rstrip("/") + "/" + name.lstrip("/")


def parent_namespace(namespace: str) -> str:
    """The namespace above ``namespace`` (``/fleet_b/usv2`` -> ``/fleet_b``; ``/usv2`` -> ``/``)."""
    head = namespace.rstrip("/").rsplit("/", 1)[0]
    return head or "/"


def vessel_rel(i: int, name: str = "") -> str:
    """Name of vessel i's namespace or topic relative to the fleet namespace (``usv2``, ``usv2/state``)."""
    return f"usv{i}" + (f"/{name}" if name else "")


def ns(i: int, fleet_ns: str = FLEET_NS) -> str:
    """Namespace of vessel i (1-based), fully qualified."""
    return join(fleet_ns, vessel_rel(i))


def state_topic(i: int) -> str:
    """VesselState of vessel i, published by the plant."""
    return f"/usv{i}/state"


def odom_topic(i: int) -> str:
    """nav_msgs/Odometry of vessel i, published by the plant (for ROS tools and Foxglove)."""
    return f"/usv{i}/odom"


def path_topic(i: int) -> str:
    """nav_msgs/Path of vessel i at a low rate, published by the plant."""
    return f"/usv{i}/path"


def contacts_topic(i: int) -> str:
    """Contacts sensed by vessel i, published by the plant."""
    return f"/usv{i}/contacts"


def broadcast_topic(i: int) -> str:
    """NeighborBroadcast of vessel i, published by its guidance node (G2)."""
    return f"/usv{i}/broadcast"


def command_topic(i: int) -> str:
    """GuidanceCommand of vessel i, published by its guidance node."""
    return f"/usv{i}/guidance_cmd"


def input_topic(i: int) -> str:
    """QuantizedInput of vessel i, published by its controller node (Q1)."""
    return f"/usv{i}/quantized_input"


def diagnostics_topic(i: int) -> str:
    """ControllerDiagnostics of vessel i, published by its controller node."""
    return f"/usv{i}/controller_diag"


# ---- QoS as data -----------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True, slots=True)
class QosSpec:
    """A QoS profile as plain data (KEEP_LAST history): what rclpy and metadata.yaml are made from."""

    depth: int
    reliable: bool = True
    transient_local: bool = False


def data_qos(mode: str) -> QosSpec:
    """Every per-step data topic: reliable, deep history; transient-local in lockstep (no start-up loss)."""
    return QosSpec(depth=DATA_DEPTH, transient_local=mode == LOCKSTEP)


#: How the broadcasts travel (spec §16.5): RELIABLE (DDS repairs loss; the protocol's default) or
#: BEST_EFFORT (as a radio link is configured: a lost frame is a lost broadcast, §16.2 applies).
RADIOS = ("reliable", "best_effort")


def broadcast_qos(mode: str, radio: str = "reliable") -> QosSpec:
    """/usv<i>/broadcast: data_qos(mode), best-effort with ``radio="best_effort"`` (realtime only:
    lockstep needs every message)."""
    if radio not in RADIOS:
        raise ValueError(f"radio: one of {', '.join(RADIOS)}, got {radio!r}")
    q = data_qos(mode)
    return q if radio == "reliable" else QosSpec(depth=q.depth, reliable=False, transient_local=False)


def latched_qos() -> QosSpec:
    """Published once, kept for late joiners (obstacles, scenario text)."""
    return QosSpec(depth=1, transient_local=True)


def event_qos() -> QosSpec:
    """Run events and recorder progress: reliable, transient-local (a FATAL published before a
    subscriber matched, e.g. the orchestrator's monitor, still reaches it)."""
    return QosSpec(depth=100, transient_local=True)


def clock_qos() -> QosSpec:
    """/clock: reliable, deep history (the recorder may lag RECORDER_WINDOW steps); compatible with
    rclpy's best-effort TimeSource subscription."""
    return QosSpec(depth=DATA_DEPTH)


def progress_qos() -> QosSpec:
    """A reader of /clock for progress only (``usvf run``'s monitor): best effort, shallow. It wants
    the latest step, not every one; a reliable reader that missed a sample on a starved machine holds
    the later ones back until it is repaired (seen over ``--hosts netns`` at 100 % load: k stuck at 0)."""
    return QosSpec(depth=10, reliable=False)


# ---- exit codes --------------------------------------------------------------------------------------
class ExitCode(enum.IntEnum):
    """Exit codes of every node, host and ``usvf`` command."""

    OK = 0  #: done (the plant's DONE; a command finished)
    ERROR = 1  #: unexpected exception, or a run that failed
    PARAMS = 2  #: bad parameters, options or input (usage)
    FATAL = 3  #: FATAL RunEvent (bad data or a step timeout in lockstep)
    DISK_FULL = 4  #: the disk filled up while recording (the bag closed with what fit)
    DEGRADED = 5  #: a realtime run completed degraded (a node stalled, too many missed deadlines)
    INTERRUPTED = 130  #: SIGINT / SIGTERM
