"""usv_formation_msgs: the generated Python type, its CDR round trip, and its ament index entry."""

from __future__ import annotations

import math

from rclpy.serialization import deserialize_message, serialize_message
from usv_formation_msgs.msg import VesselState
from usv_runtime.install import package_prefix, share_file

FIELDS = {
    "vessel_id": 3,
    "k": 2**40 + 7,
    "x": 12.5,
    "y": -3.25,
    "psi": math.pi / 3,
    "u": 1.2,
    "v": -0.05,
    "r": 0.01,
    "x_dot": 0.71,
    "y_dot": 1.1,
}


def test_vessel_state_round_trip() -> None:
    msg = VesselState()
    msg.header.stamp.sec = 17
    msg.header.stamp.nanosec = 250_000_000
    msg.header.frame_id = "earth"
    for name, value in FIELDS.items():
        setattr(msg, name, value)

    data = serialize_message(msg)
    assert isinstance(data, bytes) and len(data) > 0
    out = deserialize_message(data, VesselState)

    assert out == msg
    assert out.header.stamp.sec == 17
    assert out.header.stamp.nanosec == 250_000_000
    assert out.header.frame_id == "earth"
    for name, value in FIELDS.items():
        assert getattr(out, name) == value, name


def test_vessel_state_field_types() -> None:
    types = VesselState.get_fields_and_field_types()
    assert types == {
        "header": "std_msgs/Header",
        "vessel_id": "uint32",
        "k": "uint64",
        "x": "double",
        "y": "double",
        "psi": "double",
        "u": "double",
        "v": "double",
        "r": "double",
        "x_dot": "double",
        "y_dot": "double",
    }


def test_ament_index_marker_in_prefix() -> None:
    prefix = package_prefix("usv_formation_msgs")  # the ament index names it (venv or colcon install)
    assert (prefix / "share/ament_index/resource_index/packages/usv_formation_msgs").is_file()
    assert share_file("usv_formation_msgs", "msg", "VesselState.msg").is_file()
