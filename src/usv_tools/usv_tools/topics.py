"""The topics of the system with their message types, as the recorder subscribes and analysis reads them.

Names come from :mod:`usv_core.protocol` (the one table of topic names); this module adds the
ROS type of each (docs/PROTOCOL.md). Pure: no rclpy.
"""

from __future__ import annotations

from usv_core import protocol as proto
from usv_core.scenario import Scenario

CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
STATE_TYPE = "usv_formation_msgs/msg/VesselState"
COMMAND_TYPE = "usv_formation_msgs/msg/GuidanceCommand"
INPUT_TYPE = "usv_formation_msgs/msg/QuantizedInput"
DIAG_TYPE = "usv_formation_msgs/msg/ControllerDiagnostics"
EVENT_TYPE = "usv_formation_msgs/msg/RunEvent"
STRING_TYPE = "std_msgs/msg/String"
SCENARIO_TOPIC = proto.SCENARIO
EVENTS_TOPIC = proto.EVENTS
#: RunEvent.level of the plant's end-of-run event (RunEvent.DONE of usv_formation_msgs).
EVENT_DONE = 3
#: RunEvent.level of a §16.2 neighbour-class transition (guidance nodes).
EVENT_WARN = 1


def expected_topics(sc: Scenario) -> list[tuple[str, str]]:
    """Every topic of the system (docs/PROTOCOL.md) with its type, for a scenario of N vessels."""
    out = [
        (proto.CLOCK, CLOCK_TYPE),
        (proto.REFERENCE, "usv_formation_msgs/msg/FormationReference"),
        (proto.OBSTACLES, "usv_formation_msgs/msg/Obstacles"),
        (proto.SCENARIO, STRING_TYPE),
        (proto.EVENTS, EVENT_TYPE),
        (proto.MARKERS, "visualization_msgs/msg/MarkerArray"),
    ]
    for i in range(1, sc.N + 1):
        out += [
            (proto.state_topic(i), STATE_TYPE),
            (proto.odom_topic(i), "nav_msgs/msg/Odometry"),
            (proto.path_topic(i), "nav_msgs/msg/Path"),
            (proto.contacts_topic(i), "usv_formation_msgs/msg/Contacts"),
            (proto.broadcast_topic(i), "usv_formation_msgs/msg/NeighborBroadcast"),
            (proto.command_topic(i), COMMAND_TYPE),
            (proto.input_topic(i), INPUT_TYPE),
            (proto.diagnostics_topic(i), DIAG_TYPE),
        ]
    return out


__all__ = ["CLOCK_TYPE", "COMMAND_TYPE", "DIAG_TYPE", "EVENTS_TOPIC", "EVENT_DONE", "EVENT_WARN", "EVENT_TYPE", "INPUT_TYPE",
           "SCENARIO_TOPIC", "STATE_TYPE", "STRING_TYPE", "expected_topics"]
