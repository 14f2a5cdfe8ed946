"""usvf export: one CSV per topic; every cell parses back to the message decoded independently (rclpy)."""

from __future__ import annotations

import array
import csv
import importlib
import json
import math
import struct
from decimal import Decimal
from pathlib import Path

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, PoseStamped
from nav_msgs.msg import Odometry, Path as PathMsg
from rosgraph_msgs.msg import Clock
from std_msgs.msg import ColorRGBA
from usv_formation_msgs.msg import Contacts, FormationReference, NeighborBroadcast, Obstacles
from visualization_msgs.msg import Marker, MarkerArray, UVCoordinate
from usv_tools import bag
from usv_sim.batch import simulate
from usv_tools.cli import main
from usv_tools.export import csv_name, export_bag, parse_value, time_text
from usv_tools.recmsgs import messages_from_record
from usv_core.scenario import load_scenario

QOS = [bag.qos_dict(depth=10)]
SPECIAL = [math.nan, math.inf, -math.inf, -0.0, 5e-324, 1.0000000000000002, 0.1, -1e300, 123456789.123456789]


def _stamp(msg, ns: int):
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
    return msg


def _extra_messages(n: int) -> list[tuple[str, str, int, bytes]]:
    """Messages of the other topics of PROTOCOL.md, with awkward values (nested, arrays, NaN, text)."""
    out = []
    for k in range(n):
        t = k * 10_000_000
        c = Clock()
        c.clock = Time(sec=k, nanosec=999_999_999 - k)
        out.append(("/clock", "rosgraph_msgs/msg/Clock", t, serialize_message(c)))
        o = _stamp(Odometry(), t)
        o.header.frame_id = "map, \"quoted\"\nnewline ü"
        o.child_frame_id = "usv1/base_link"
        o.pose.pose.position.x = SPECIAL[k % len(SPECIAL)]
        o.pose.pose.orientation.w = 1.0
        o.pose.covariance = np.arange(36, dtype=float) * (k + 0.1)
        o.twist.twist.angular.z = -0.1 * k
        out.append(("/usv1/odom", "nav_msgs/msg/Odometry", t, serialize_message(o)))
        p = _stamp(PathMsg(), t)
        for j in range(k % 3):
            ps = _stamp(PoseStamped(), t - j)
            ps.pose.position.x, ps.pose.position.y = float(j), SPECIAL[(k + j) % len(SPECIAL)]
            p.poses.append(ps)
        out.append(("/usv1/path", "nav_msgs/msg/Path", t, serialize_message(p)))
        ct = _stamp(Contacts(), t)
        ct.vessel_id, ct.k = 1, k
        ct.ids = array.array("I", list(range(2, 2 + k % 4)))
        ct.x = array.array("d", [0.5 * j for j in range(k % 4)])
        ct.y = array.array("d", [math.nan if j == 1 else -j for j in range(k % 4)])
        out.append(("/usv1/contacts", "usv_formation_msgs/msg/Contacts", t, serialize_message(ct)))
        b = _stamp(NeighborBroadcast(), t)
        b.vessel_id, b.k, b.hand_point, b.x, b.y = 1, k, bool(k % 2), 1.5 * k, SPECIAL[k % len(SPECIAL)]
        out.append(("/usv1/broadcast", "usv_formation_msgs/msg/NeighborBroadcast", t, serialize_message(b)))
        f = _stamp(FormationReference(), t)
        f.k, f.x, f.y = k, 0.01 * k, -0.02 * k
        f.slot_x = array.array("d", [1.0, 2.0])
        f.slot_y = array.array("d", [3.0, 4.0])
        out.append(("/formation_reference", "usv_formation_msgs/msg/FormationReference", t, serialize_message(f)))
        ma = MarkerArray()
        for j in range(1 + k % 2):
            m = _stamp(Marker(), t)
            m.ns, m.id, m.type = "usv", j, Marker.LINE_STRIP
            m.points = [Point(x=float(i), y=-float(i), z=0.25) for i in range(j + 1)]
            m.colors = [ColorRGBA(r=0.1, g=0.2, b=0.3, a=1.0)]
            m.lifetime.sec, m.lifetime.nanosec = -5, 7
            m.uv_coordinates = [UVCoordinate(u=0.5, v=0.25)]
            m.mesh_file.filename = "a,b.stl"
            m.mesh_file.data = bytes([0, 1, 255])
            m.text = "t=" + str(k)
            ma.markers.append(m)
        out.append(("/usvf/markers", "visualization_msgs/msg/MarkerArray", t, serialize_message(ma)))
    ob = _stamp(Obstacles(), 0)
    ob.x, ob.y, ob.ro_lo, ob.ro_hi = array.array("d", [40.75]), array.array("d", [41.52]), 3.0, 10.0
    out.append(("/obstacles", "usv_formation_msgs/msg/Obstacles", 0, serialize_message(ob)))
    return out


@pytest.fixture(scope="module")
def full_bag(tmp_path_factory) -> Path:
    """A bag with every topic type of the system: the run's per-step messages plus the others."""
    sc = load_scenario("default", ["sim.T=0.2", "metrics.ss_window=0.2"])
    rec = simulate(sc)
    msgs = list(messages_from_record(rec, sc)) + _extra_messages(12)
    msgs.sort(key=lambda m: m[2])
    p = tmp_path_factory.mktemp("export") / "bag"
    with bag.BagWriter(p, chunk_size=16 * 1024) as w:
        for topic, type_name, t, data in msgs:
            w.add_topic(topic, type_name, QOS)
            w.write(topic, data, t)
    return p


# ---- an independent decoder: rclpy's generated classes ---------------------------------------------
def _msg_class(type_name: str):
    pkg, _, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def _plain(v):
    """rclpy values as JSON data (messages -> dicts, arrays -> lists, bytes -> ints)."""
    if hasattr(v, "get_fields_and_field_types"):
        return {f: _plain(getattr(v, f)) for f in v.get_fields_and_field_types()}
    if isinstance(v, (bytes, bytearray)):
        return list(v)
    if isinstance(v, (list, tuple, array.array, np.ndarray)):
        return [_plain(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


def _leaves(msg, prefix: str = "") -> dict[str, object]:
    """Column name -> value, from the field types rclpy declares (fixed arrays split, sequences whole)."""
    out: dict[str, object] = {}
    for name, ty in msg.get_fields_and_field_types().items():
        v = getattr(msg, name)
        key = prefix + name
        if ty.startswith("sequence<"):
            out[key] = _plain(v)
        elif ty.endswith("]"):
            for i, x in enumerate(v):
                if hasattr(x, "get_fields_and_field_types"):
                    out.update(_leaves(x, f"{key}.{i}."))
                else:
                    out[f"{key}.{i}"] = _plain(x)
        elif hasattr(v, "get_fields_and_field_types"):
            out.update(_leaves(v, key + "."))
        else:
            out[key] = _plain(v)
    return out


def _same(a, b) -> bool:
    """Equal, floats bit for bit (NaN == NaN, -0.0 != 0.0)."""
    if isinstance(a, float) or isinstance(b, float):
        return isinstance(a, float) and isinstance(b, float) and struct.pack("<d", a) == struct.pack("<d", b)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    return type(a) is type(b) and a == b


def _parse_as(cell: str, like):
    """A CSV cell read back, knowing the kind of value it holds."""
    if isinstance(like, bool):
        assert cell in ("true", "false"), cell
        return cell == "true"
    if isinstance(like, float):
        return float(cell)
    if isinstance(like, int):
        return int(cell)
    if isinstance(like, (list, dict)):
        return json.loads(cell)
    return cell


def test_export_round_trip_every_topic(full_bag: Path, tmp_path: Path) -> None:
    """Every topic has a CSV; header = log_time_s + flattened fields; every cell equals rclpy's decoding."""
    out = tmp_path / "csv"
    assert main(["export", str(full_bag), "--out", str(out)]) == 0
    reader = bag.BagReader(full_bag)
    topics = reader.topics()
    index = json.loads((out / "topics.json").read_text())
    assert {t["topic"] for t in index["topics"]} == set(topics) and index["lost"] == []
    assert sorted(p.name for p in out.iterdir()) == sorted([t["file"] for t in index["topics"]] + ["topics.json"])
    assert len(topics) == 4 * 5 + 3 + 7  # per-step x N; scenario, events, obstacles; 7 other types
    by_topic: dict[str, list] = {t: [] for t in topics}
    for topic, ty, t, data in reader.messages():
        by_topic[topic].append((t, deserialize_message(data, _msg_class(ty))))
    for entry in index["topics"]:
        with (out / entry["file"]).open(newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
        header, body = rows[0], rows[1:]
        assert header == entry["columns"] and header[0] == "log_time_s"
        expected = by_topic[entry["topic"]]
        assert len(body) == len(expected) == entry["messages"] > 0, entry["topic"]
        for row, (t, msg) in zip(body, expected):
            assert int(Decimal(row[0]) * 10**9) == t
            leaves = _leaves(msg)
            assert header[1:] == list(leaves), entry["topic"]  # same columns, same order
            for name, cell in zip(header[1:], row[1:]):
                want = leaves[name]
                got = _parse_as(cell, want)
                assert _same(got, want), (entry["topic"], name, cell, want)
    # spot checks of the conventions
    odom = (out / "usv1_odom.csv").read_text().splitlines()[0].split(",")
    assert "pose.pose.position.x" in odom and "pose.covariance.35" in odom and "header.stamp.sec" in odom
    gc = (out / "usv1_guidance_cmd.csv").read_text().splitlines()[0].split(",")
    assert gc[gc.index("e.0") + 1] == "e.1"


def test_export_one_topic_and_errors(full_bag: Path, tmp_path: Path, capsys) -> None:
    """--topic selects; an unknown topic, a non-bag and a non-empty --out exit 2 and write nothing."""
    out = tmp_path / "one"
    assert main(["export", str(full_bag), "--out", str(out), "--topic", "/usv2/state"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["topics.json", "usv2_state.csv"]
    assert main(["export", str(full_bag), "--out", str(out), "--topic", "/usv2/state"]) == 2  # not empty
    assert "not empty" in capsys.readouterr().err
    assert main(["export", str(full_bag), "--out", str(tmp_path / "x"), "--topic", "/nope"]) == 2
    junk = tmp_path / "junk.mcap"
    junk.write_text("not a bag\n")
    assert main(["export", str(junk), "--out", str(tmp_path / "y")]) == 2
    assert "not an MCAP file" in capsys.readouterr().err
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temporary left


def test_export_cut_bag_exports_what_is_readable(full_bag: Path, tmp_path: Path) -> None:
    """A bag cut inside a chunk, without metadata.yaml: every readable message, the loss in topics.json."""
    src = next(full_bag.glob("*.mcap"))
    cut = tmp_path / "cut"
    cut.mkdir()
    (cut / "cut_0.mcap").write_bytes(src.read_bytes()[: src.stat().st_size // 2])
    res = export_bag(cut, tmp_path / "out")
    index = json.loads((tmp_path / "out" / "topics.json").read_text())
    assert index["lost"] and "torn" in index["lost"][0]
    n = sum(1 for _ in bag.BagReader(cut).messages())
    assert sum(t.messages for t in res.topics) == n > 0


def test_helpers() -> None:
    """File names, exact times, generic cell parsing."""
    taken: set[str] = set()
    assert csv_name("/usv1/state", taken) == "usv1_state.csv"
    assert csv_name("/usv1_state", taken) == "usv1_state_2.csv"
    assert csv_name("/clock", taken) == "clock.csv"
    assert time_text(1_700_000_000_123_456_789) == "1700000000.123456789"
    assert time_text(5) == "0.000000005" and time_text(-5) == "-0.000000005"
    assert parse_value("true") is True and parse_value("12") == 12 and parse_value("[1,2]") == [1, 2]
    assert math.isnan(parse_value("nan")) and parse_value("0.1") == 0.1 and parse_value("map") == "map"
