"""usv_tools.bag: rosbag2 MCAP writing, tolerant reading, decoding (mcap_ros2 and rosbags), RunRecord."""

from __future__ import annotations

import signal
import struct
import subprocess
import sys
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader as RosbagsReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from builtin_interfaces.msg import Time
from nav_msgs.msg import Odometry
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String
from usv_formation_msgs.msg import (ControllerDiagnostics, GuidanceCommand, QuantizedInput, RunEvent,
                                    VesselState)
from usv_tools import bag
from usv_tools import topics as systopics
from usv_tools import cdr
from usv_tools import rundecode
from usv_runtime.install import package_prefix, share_file
from usv_sim.batch import simulate
from usv_tools.recmsgs import messages_from_record, write_record_bag
from usv_core.scenario import load_scenario

DELIM = "=" * 80 + "\n"


def _share(type_name: str) -> str:
    pkg, ns, name = type_name.split("/")
    return share_file(pkg, ns, f"{name}.msg").read_text()


def _stamp(msg, ns: int):
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(ns, 1_000_000_000)
    return msg


# ---- message definitions ----------------------------------------------------------------------
def test_msg_search_path_has_venv_share() -> None:
    """The bag tools search the prefix of every message package (ament index: venv or colcon install)."""
    prefixes = bag.share_prefixes()
    for pkg in ("std_msgs", "nav_msgs", "usv_formation_msgs", "rosgraph_msgs", "visualization_msgs"):
        assert package_prefix(pkg) in prefixes
        assert share_file(pkg, "msg").is_dir()


def test_msg_definition_nested_odometry() -> None:
    """rosbag2 convention: own text, then each dependency (sorted, depth first, once) after the delimiter."""
    order = ["geometry_msgs/PoseWithCovariance", "geometry_msgs/Pose", "geometry_msgs/Point",
             "geometry_msgs/Quaternion", "geometry_msgs/TwistWithCovariance", "geometry_msgs/Twist",
             "geometry_msgs/Vector3", "std_msgs/Header", "builtin_interfaces/Time"]
    expected = _share("nav_msgs/msg/Odometry") + "".join(
        "\n" + DELIM + f"MSG: {dep}\n" + _share(dep.replace("/", "/msg/")) for dep in order)
    assert bag.msg_definition("nav_msgs/msg/Odometry") == expected
    assert bag.msg_definition("nav_msgs/Odometry") == expected


def test_msg_definition_as_rosbag2_test(tmp_path: Path, monkeypatch) -> None:
    """rosbag2_cpp test_local_message_definition_source can_find_msg_deps, via AMENT_PREFIX_PATH."""
    share = tmp_path / "share" / "usvf_test_msgdefs" / "msg"
    share.mkdir(parents=True)
    (share / "ComplexMsg.msg").write_text("usvf_test_msgdefs/BasicMsg b\n")
    (share / "BasicMsg.msg").write_text("float32 c\n")
    monkeypatch.setenv("AMENT_PREFIX_PATH", str(tmp_path))
    assert bag.share_prefixes()[0] == tmp_path
    assert bag.msg_definition("usvf_test_msgdefs/ComplexMsg") == (
        "usvf_test_msgdefs/BasicMsg b\n"
        "\n"
        "================================================================================\n"
        "MSG: usvf_test_msgdefs/BasicMsg\n"
        "float32 c\n")


def test_msg_definition_own_type_and_errors() -> None:
    """VesselState: its text, Header, Time; unknown types raise."""
    text = bag.msg_definition(systopics.STATE_TYPE)
    assert text.startswith(_share(systopics.STATE_TYPE))
    assert [ln for ln in text.splitlines() if ln.startswith("MSG: ")] == ["MSG: std_msgs/Header",
                                                                           "MSG: builtin_interfaces/Time"]
    assert text.count(DELIM) == 2
    assert bag.msg_definition(systopics.STRING_TYPE) == _share(systopics.STRING_TYPE)  # no dependencies
    with pytest.raises(bag.DefinitionNotFoundError):
        bag.msg_definition("usv_formation_msgs/msg/NoSuchType")
    with pytest.raises(ValueError):
        bag.msg_definition("not a type")


def test_type_hash_and_stamp_detection() -> None:
    """RIHS01 hashes from the installed .json; stamp at offset 4 only for Header/Time-first types."""
    assert bag.type_hash(systopics.STATE_TYPE).startswith("RIHS01_") and len(bag.type_hash(systopics.STATE_TYPE)) == 71
    assert bag.has_stamp(systopics.STATE_TYPE) and bag.has_stamp(systopics.EVENT_TYPE) and bag.has_stamp(systopics.CLOCK_TYPE)
    assert not bag.has_stamp(systopics.STRING_TYPE) and not bag.has_stamp("visualization_msgs/msg/MarkerArray")


# ---- CDR peeking --------------------------------------------------------------------------------
def test_header_stamp_ns() -> None:
    """sec/nanosec at CDR offset 4 (both byte orders); None when too short."""
    m = _stamp(VesselState(), 12_345_678_901)
    assert cdr.header_stamp_ns(serialize_message(m)) == 12_345_678_901
    assert cdr.header_stamp_ns(serialize_message(Clock(clock=Time(sec=3, nanosec=7)))) == 3_000_000_007
    assert cdr.header_stamp_ns(b"\x00\x01\x00\x00" + struct.pack("<iI", 1, 2)) == 1_000_000_002
    assert cdr.header_stamp_ns(b"\x00\x01\x00\x00" + struct.pack("<iI", 1, 2)[:7]) is None
    assert cdr.header_stamp_ns(b"\x00\x00\x00\x00" + struct.pack(">iI", -1, 5) + b"\0" * 4) == -999_999_995


@pytest.mark.parametrize("frame", ["", "e", "ea", "ear", "eart", "earth", "earth1", "earth12", "earth123"])
def test_step_of_any_frame_id_length(frame: str) -> None:
    """(vessel_id, k) behind a frame_id of any length (alignment of uint32/uint64)."""
    for cls in (VesselState, QuantizedInput, GuidanceCommand, ControllerDiagnostics):
        m = cls()
        m.header.frame_id = frame
        m.vessel_id, m.k = 4, 2**40 + 3
        assert cdr.step_of(serialize_message(m)) == (4, 2**40 + 3)
    assert cdr.step_of(b"\x00\x01\x00\x00") is None


# ---- writer / reader round trip ---------------------------------------------------------------
def _sample_messages() -> list[tuple[str, str, int, bytes, object]]:
    """(topic, type, log time, bytes, message) of several types, deliberately not in time order."""
    out = []
    for k in (2, 0, 1):
        t = k * 10_000_000
        s = _stamp(VesselState(), t)
        s.header.frame_id, s.vessel_id, s.k, s.x, s.psi, s.y_dot = "earth", 1, k, 1.5 + k, -0.25, 1e-300
        out.append(("/usv1/state", systopics.STATE_TYPE, t, s))
        g = _stamp(GuidanceCommand(), t)
        g.vessel_id, g.k, g.u_d, g.u_sat, g.e, g.q = 1, k, 0.5, True, [1.0, -2.0], [3.0, 4.0]
        out.append(("/usv1/guidance_cmd", systopics.COMMAND_TYPE, t, g))
        q = _stamp(QuantizedInput(), t)
        q.vessel_id, q.k, q.n_u, q.n_r, q.o_u, q.o_r = 1, k, -3000, 17, 0.1, 0.1
        out.append(("/usv1/quantized_input", systopics.INPUT_TYPE, t, q))
        d = _stamp(ControllerDiagnostics(), t)
        d.vessel_id, d.k, d.valid_state, d.tau_u, d.f_hat_r = 1, k, True, -12.5, 3.25
        out.append(("/usv1/controller_diag", systopics.DIAG_TYPE, t, d))
        out.append(("/clock", systopics.CLOCK_TYPE, t, Clock(clock=Time(sec=0, nanosec=t))))
        o = _stamp(Odometry(), t)
        o.header.frame_id, o.child_frame_id, o.pose.pose.position.x = "earth", "usv1", float(k)
        o.pose.covariance[35] = 0.5
        out.append(("/usv1/odom", "nav_msgs/msg/Odometry", t, o))
    out.append((systopics.SCENARIO_TOPIC, systopics.STRING_TYPE, 0, String(data="name: x\n")))
    ev = _stamp(RunEvent(), 20_000_000)
    ev.level, ev.node, ev.k, ev.text = 3, "/plant_node", 2, "done"
    out.append((systopics.EVENTS_TOPIC, systopics.EVENT_TYPE, 20_000_000, ev))
    return [(tp, ty, t, serialize_message(m), m) for tp, ty, t, m in out]


QOS = [bag.qos_dict(depth=1000, durability="transient_local")]


def _write(path: Path, msgs, **kw) -> Path:
    with bag.BagWriter(path, **kw) as w:
        for topic, type_name, t, data, *_ in msgs:
            w.add_topic(topic, type_name, QOS)
            w.write(topic, data, t)
    return path


def _fields(ros_msg) -> dict:
    """Plain values of a generated ROS message (for comparing decoders)."""
    out = {}
    for name in ros_msg.get_fields_and_field_types():
        v = getattr(ros_msg, name)
        out[name] = _fields(v) if hasattr(v, "get_fields_and_field_types") else (
            [float(x) for x in v] if hasattr(v, "__len__") and not isinstance(v, str) else v)
    return out


def _decoded(obj, like) -> dict:
    """The same view of a decoded message (mcap_ros2 or rosbags) shaped like the ROS message."""
    out = {}
    for name in like.get_fields_and_field_types():
        v, ref = getattr(obj, name), getattr(like, name)
        out[name] = _decoded(v, ref) if hasattr(ref, "get_fields_and_field_types") else (
            [float(x) for x in v] if hasattr(ref, "__len__") and not isinstance(ref, str) else v)
    return out


def test_round_trip_bytes_order_and_topics(tmp_path: Path) -> None:
    """Every message comes back byte-identical, in log-time order, with its topic and type."""
    msgs = _sample_messages()
    p = _write(tmp_path / "bag", msgs)
    r = bag.BagReader(p)
    assert r.lost == () and r.metadata is not None
    assert r.topics() == {tp: ty for tp, ty, *_ in msgs}
    got = list(r.messages())
    assert [t for _, _, t, _ in got] == sorted(t for _, _, t, *_ in msgs)
    assert sorted((tp, ty, t, d) for tp, ty, t, d, _ in msgs) == sorted(got)
    only = list(r.messages(["/usv1/state"]))
    assert [(t, d) for _, _, t, d in only] == sorted((t, d) for tp, _, t, d, _ in msgs if tp == "/usv1/state")
    # the same through the .mcap file directly
    assert sorted(bag.BagReader(p / "bag_0.mcap").messages()) == sorted(got)


def test_every_message_decodes_with_mcap_ros2_and_rosbags(tmp_path: Path) -> None:
    """Two independent decoders read every message back to the published values."""
    msgs = _sample_messages()
    p = _write(tmp_path / "bag", msgs)
    expected = {(tp, t): m for tp, _, t, _, m in msgs}

    r = bag.BagReader(p)
    for tp, ty, t, data in r.messages():
        assert _decoded(r.decode(ty, data), expected[tp, t]) == _fields(expected[tp, t])

    with (p / "bag_0.mcap").open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        n = 0
        for _, channel, message, decoded in reader.iter_decoded_messages():
            ref = expected[channel.topic, message.log_time]
            assert _decoded(decoded, ref) == _fields(ref)
            n += 1
        assert n == len(msgs)

    typestore = get_typestore(Stores.EMPTY)
    with RosbagsReader(p) as rb:
        for c in rb.connections:
            assert c.msgdef.data == bag.msg_definition(c.msgtype)
            typestore.register(get_types_from_msg(c.msgdef.data, c.msgtype))
        n = 0
        for c, t, raw in rb.messages():
            ref = expected[c.topic, t]
            assert _decoded(typestore.deserialize_cdr(raw, c.msgtype), ref) == _fields(ref)
            n += 1
        assert n == len(msgs)
        assert {c.topic: c.digest for c in rb.connections}["/usv1/state"] == bag.type_hash(systopics.STATE_TYPE)


def test_metadata_yaml_v9_and_mcap_conventions(tmp_path: Path) -> None:
    """metadata.yaml v9 fields and counts; MCAP profile, schema/message encodings, channel metadata."""
    msgs = _sample_messages()
    p = _write(tmp_path / "bag", msgs)
    info = yaml.safe_load((p / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap" and info["ros_distro"] == "jazzy"
    assert info["relative_file_paths"] == ["bag_0.mcap"]
    times = [t for _, _, t, *_ in msgs]
    assert info["message_count"] == len(msgs)
    assert info["starting_time"] == {"nanoseconds_since_epoch": min(times)}
    assert info["duration"] == {"nanoseconds": max(times) - min(times)}
    assert info["files"] == [{"path": "bag_0.mcap", "starting_time": info["starting_time"],
                              "duration": info["duration"], "message_count": len(msgs)}]
    assert info["compression_format"] == "" and info["compression_mode"] == "" and info["custom_data"] is None
    counts = {x["topic_metadata"]["name"]: x["message_count"] for x in info["topics_with_message_count"]}
    assert counts == {tp: sum(1 for m in msgs if m[0] == tp) for tp, *_ in msgs}
    for x in info["topics_with_message_count"]:
        tm = x["topic_metadata"]
        assert tm["serialization_format"] == "cdr"
        assert tm["type_description_hash"] == bag.type_hash(tm["type"])
        assert tm["offered_qos_profiles"] == [{
            "history": "keep_last", "depth": 1000, "reliability": "reliable", "durability": "transient_local",
            "deadline": {"sec": 0, "nsec": 0}, "lifespan": {"sec": 0, "nsec": 0}, "liveliness": "automatic",
            "liveliness_lease_duration": {"sec": 0, "nsec": 0}, "avoid_ros_namespace_conventions": False}]

    with (p / "bag_0.mcap").open("rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        assert {s.name: s.data.decode() for s in summary.schemas.values()}[systopics.STATE_TYPE] == \
            bag.msg_definition(systopics.STATE_TYPE)
        for c in summary.channels.values():
            assert c.message_encoding == "cdr"
            assert yaml.safe_load(c.metadata["offered_qos_profiles"]) == QOS
            assert c.metadata["topic_type_hash"].startswith("RIHS01_")
        assert summary.statistics.message_count == len(msgs)
        meta = [m for m in reader.iter_metadata() if m.name == "rosbag2"]
        assert yaml.safe_load(meta[0].metadata["serialized_metadata"]) == info


def test_qos_given_as_yaml_text_and_custom_data(tmp_path: Path) -> None:
    """add_topic accepts the QoS YAML text; custom_data goes to metadata.yaml."""
    msgs = _sample_messages()[:1]
    with bag.BagWriter(tmp_path / "b", custom_data={"usvf.mode": "lockstep"}) as w:
        w.add_topic(msgs[0][0], msgs[0][1], bag.qos_yaml(QOS))
        w.add_topic(msgs[0][0], msgs[0][1], QOS)  # again: no-op
        with pytest.raises(ValueError):
            w.add_topic(msgs[0][0], systopics.STRING_TYPE, QOS)
        with pytest.raises(ValueError):
            w.write("/unknown", b"", 0)
        w.write(msgs[0][0], msgs[0][3], msgs[0][2])
        assert w.counts() == {msgs[0][0]: 1}
    info = yaml.safe_load((tmp_path / "b" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["custom_data"] == {"usvf.mode": "lockstep"}
    assert info["topics_with_message_count"][0]["topic_metadata"]["offered_qos_profiles"] == QOS
    with pytest.raises(FileExistsError):
        bag.BagWriter(tmp_path / "b")


def test_exception_inside_with_leaves_a_complete_bag(tmp_path: Path) -> None:
    """An exception in the with block still finishes the MCAP file and writes metadata.yaml."""
    msgs = _sample_messages()
    w = None
    with pytest.raises(RuntimeError, match="boom"):
        with bag.BagWriter(tmp_path / "bag") as w:
            for topic, type_name, t, data, _ in msgs[:5]:
                w.add_topic(topic, type_name, QOS)
                w.write(topic, data, t)
            raise RuntimeError("boom")
    assert w is not None and w.closed
    w.close()  # idempotent
    r = bag.BagReader(tmp_path / "bag")
    assert r.lost == () and r.mcap_files[0].indexed
    assert len(list(r.messages())) == 5
    info = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["message_count"] == 5


def _many(n: int) -> list[tuple[str, str, int, bytes]]:
    """n VesselState messages at 10 ms steps."""
    out = []
    for k in range(n):
        s = _stamp(VesselState(), k * 10_000_000)
        s.header.frame_id, s.vessel_id, s.k, s.x = "earth", 1 + k % 3, k, k * 0.5
        out.append((f"/usv{1 + k % 3}/state", systopics.STATE_TYPE, k * 10_000_000, serialize_message(s)))
    return out


def test_truncated_mid_chunk_and_missing_metadata(tmp_path: Path) -> None:
    """A bag cut at 60 % (inside a chunk) without metadata.yaml: every complete record is read, loss reported."""
    msgs = _many(6000)
    p = _write(tmp_path / "full", msgs, chunk_size=64 * 1024)
    f = p / "full_0.mcap"
    with f.open("rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    cut = int(f.stat().st_size * 0.6)
    inside = [c for c in chunks if c.chunk_start_offset < cut < c.chunk_start_offset + c.chunk_length]
    assert inside, "the cut must fall inside a chunk"
    cutdir = tmp_path / "cut"
    cutdir.mkdir()
    (cutdir / "cut_0.mcap").write_bytes(f.read_bytes()[:cut])

    r = bag.BagReader(cutdir)
    assert r.metadata is None
    got = list(r.messages())
    assert 0.55 * len(msgs) < len(got) < 0.65 * len(msgs)
    assert [(tp, t, d) for tp, _, t, d in got] == [(tp, t, d) for tp, _, t, d in msgs[:len(got)]]
    (loss,) = r.lost
    torn = inside[0]
    assert loss.offset == torn.chunk_start_offset and loss.bytes_unread == cut - torn.chunk_start_offset
    # complete chunks before the cut, then the torn chunk's complete message records (equal sizes)
    n_before = torn.message_start_time // 10_000_000
    record = 9 + 22 + len(msgs[0][3])
    assert loss.messages_recovered == (cut - torn.chunk_start_offset - 9 - 40) // record > 0
    assert len(got) == n_before + loss.messages_recovered
    assert "torn" in loss.reason and "bytes" in str(loss)
    assert r.topics() == {"/usv1/state": systopics.STATE_TYPE, "/usv2/state": systopics.STATE_TYPE, "/usv3/state": systopics.STATE_TYPE}  # noqa: E501


def test_corrupt_chunk_is_skipped(tmp_path: Path) -> None:
    """A flipped byte inside one chunk: that chunk is skipped (CRC), every other message is read."""
    msgs = _many(3000)
    p = _write(tmp_path / "b", msgs, chunk_size=32 * 1024)
    f = p / "b_0.mcap"
    with f.open("rb") as fh:
        chunks = make_reader(fh).get_summary().chunk_indexes
    bad = chunks[2]
    data = bytearray(f.read_bytes())
    data[bad.chunk_start_offset + bad.chunk_length - 100] ^= 0xFF
    f.write_bytes(bytes(data))
    r = bag.BagReader(p)
    got = [t for _, _, t, _ in r.messages()]
    lost_times = {t for _, _, t, _ in msgs if bad.message_start_time <= t <= bad.message_end_time}
    assert got == [t for _, _, t, _ in msgs if t not in lost_times] and lost_times
    (loss,) = r.lost
    assert loss.offset == bad.chunk_start_offset and loss.bytes_unread == bad.chunk_length
    assert "CRC" in loss.reason


def test_intact_file_without_metadata_yaml(tmp_path: Path) -> None:
    """metadata.yaml missing: the .mcap files of the directory are read, nothing lost."""
    msgs = _many(500)
    p = _write(tmp_path / "b", msgs)
    (p / "metadata.yaml").unlink()
    r = bag.BagReader(p)
    assert r.metadata is None and r.lost == ()
    assert [d for *_, d in r.messages()] == [d for *_, d in msgs]


def test_file_cut_after_the_header_and_garbage(tmp_path: Path) -> None:
    """Cut right after the MCAP header: nothing to read, loss reported; not an MCAP file: all lost."""
    p = _write(tmp_path / "b", _many(10))
    data = (p / "b_0.mcap").read_bytes()
    (tmp_path / "short.mcap").write_bytes(data[:30])
    r = bag.BagReader(tmp_path / "short.mcap")
    assert list(r.messages()) == [] and len(r.lost) == 1
    (tmp_path / "junk.mcap").write_bytes(b"not an mcap file at all")
    r = bag.BagReader(tmp_path / "junk.mcap")
    assert list(r.messages()) == [] and r.lost[0].bytes_unread == 23 and r.lost[0].reason == "no MCAP magic"
    with pytest.raises(FileNotFoundError):
        bag.BagReader(tmp_path / "nothing")


_KILLED_WRITER = """
import os, signal, sys
from pathlib import Path
sys.path[:0] = {paths!r}
from usv_tools import bag
w = bag.BagWriter(Path({path!r}), chunk_size=16 * 1024)
w.add_topic("/x", "std_msgs/msg/String", [])
payload = bytes([0, 1, 0, 0]) + (200).to_bytes(4, "little") + b"a" * 199 + b"\\0"
for k in range(2000):
    w.write("/x", payload, k)
    if k == 1500:
        sys.stdout.write("flushed\\n"); sys.stdout.flush()
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_sigkilled_writer_leaves_a_readable_bag(tmp_path: Path) -> None:
    """A writer killed with SIGKILL: every finished chunk is in the file (no buffering)."""
    paths = [str(Path(bag.__file__).parents[1]), *sys.path]
    code = _KILLED_WRITER.format(paths=paths, path=str(tmp_path / "k"))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=60)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.decode()
    r = bag.BagReader(tmp_path / "k")
    got = [t for _, _, t, _ in r.messages()]
    chunk_msgs = 16 * 1024 // (len("x") + 22 + 9 + 208)
    assert got == list(range(len(got))) and len(got) >= 2000 - 2 * chunk_msgs
    assert r.lost and r.metadata is None


# ---- flat layouts ---------------------------------------------------------------------------------
@pytest.mark.parametrize("frame", ["", "m", "ma", "map", "map1", "map12", "map123", "map1234"])
def test_flat_layout_matches_dynamic_decoding(tmp_path: Path, frame: str) -> None:
    """One struct call per message gives what mcap_ros2 decodes, for any frame_id length."""
    msgs = _sample_messages()
    for *_, m in msgs:
        if hasattr(m, "header"):
            m.header.frame_id = frame
    msgs = [(tp, ty, t, serialize_message(m), m) for tp, ty, t, _, m in msgs]
    r = bag.BagReader(_write(tmp_path / "b", msgs))
    flat = {systopics.STATE_TYPE, systopics.COMMAND_TYPE, systopics.INPUT_TYPE, systopics.DIAG_TYPE}
    for _, ty, _, data in r.messages():
        lay = cdr.FlatLayout.from_definition(ty, r.schema(ty).data.decode())
        assert (lay is not None) == (ty in flat), ty
        if lay is not None:
            row = lay.unpack(data)
            assert row == lay.flatten(r.decode(ty, data))
            assert lay.unpack(data[:1] + b"\x00" + data[2:]) is None  # big-endian: not this fast path
            assert lay.unpack(data[:-8]) is None
    lay = cdr.FlatLayout.from_definition(systopics.COMMAND_TYPE, bag.msg_definition(systopics.COMMAND_TYPE))
    assert lay.columns["e"] == slice(lay.columns["r_dc_dot"] + 1, lay.columns["r_dc_dot"] + 3)
    for t in ("nav_msgs/msg/Odometry", "usv_formation_msgs/msg/Contacts", systopics.EVENT_TYPE, systopics.STRING_TYPE):
        assert cdr.FlatLayout.from_definition(t, bag.msg_definition(t)) is None


# ---- run records ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def default_run():
    """A short in-process run of the default scenario."""
    sc = load_scenario("default")
    return sc, simulate(sc, steps=50)


def _assert_same(a, b) -> None:
    for f in fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if x is None or y is None:  # optional fields (§15 sigma, §16 comms) of a run without them
            assert x is None and y is None, f.name
            continue
        assert x.dtype == y.dtype and x.shape == y.shape, f.name
        assert np.array_equal(x, y), f.name


def test_read_run_record_round_trip_exact(tmp_path: Path, default_run) -> None:
    """simulate -> messages the nodes publish -> bag -> RunRecord: every array bit-identical."""
    sc, rec = default_run
    p = write_record_bag(tmp_path / "run", rec, sc)
    got, sc2 = rundecode.read_run_record(p)
    assert sc2 == sc
    _assert_same(rec, got)
    run = rundecode.decode_run(p, sc)
    assert (run.k_last, run.k_target, run.truncated, run.done, run.lost) == (50, 50, False, True, ())


def test_read_run_record_dynamic_decoding_fallback(tmp_path: Path, default_run, monkeypatch) -> None:
    """Without the struct fast path (e.g. big-endian CDR) the record is the same."""
    sc, rec = default_run
    p = write_record_bag(tmp_path / "run", rec, sc)
    monkeypatch.setattr(cdr.FlatLayout, "unpack", lambda self, data: None)
    got, _ = rundecode.read_run_record(p, sc)
    _assert_same(rec, got)


def test_read_run_record_indexes_by_k_not_arrival(tmp_path: Path, default_run) -> None:
    """Messages shuffled in the file (and duplicated) still land at their own k."""
    sc, rec = default_run
    msgs = list(messages_from_record(rec, sc))
    rng = np.random.default_rng(1)
    order = rng.permutation(len(msgs))
    with bag.BagWriter(tmp_path / "b") as w:
        for j in order:
            topic, type_name, _, data = msgs[j]
            w.add_topic(topic, type_name, QOS)
            w.write(topic, data, 1_000 + int(j) % 7)  # log times unrelated to k
        topic, type_name, _, data = msgs[5]
        w.write(topic, data, 0)
    got, _ = rundecode.read_run_record(tmp_path / "b", sc)
    _assert_same(rec, got)


def test_read_run_record_incomplete_bag_truncates(tmp_path: Path, default_run, caplog) -> None:
    """Vessel 3's input of step 30 missing and no DONE: the record stops at K = 30 and says so."""
    sc, rec = default_run
    with bag.BagWriter(tmp_path / "b") as w:
        for topic, type_name, t, data in messages_from_record(rec, sc, done=False):
            if topic == "/usv3/quantized_input" and t == 30 * 10_000_000:
                continue
            w.add_topic(topic, type_name, QOS)
            w.write(topic, data, t)
    with caplog.at_level("WARNING", logger="usv_tools.bag"):
        got, _ = rundecode.read_run_record(tmp_path / "b")
    _assert_same(rec.truncated(30), got)
    assert "30 of 16000 steps" in caplog.text
    run = rundecode.decode_run(tmp_path / "b")
    assert run.truncated and not run.done and run.k_last == 30 and run.k_target == sc.sim.K


def test_read_run_record_from_a_cut_bag(tmp_path: Path, default_run) -> None:
    """A bag cut inside its data: the complete steps before the cut, exactly."""
    sc, rec = default_run
    p = tmp_path / "b"
    with bag.BagWriter(p, chunk_size=8 * 1024) as w:
        for topic, type_name, t, data in messages_from_record(rec, sc):
            w.add_topic(topic, type_name, QOS)
            w.write(topic, data, t)
    f = p / "b_0.mcap"
    f.write_bytes(f.read_bytes()[: int(f.stat().st_size * 0.6)])
    (p / "metadata.yaml").unlink()
    run = rundecode.decode_run(p)
    assert run.truncated and run.lost and 20 < run.k_last < 35
    _assert_same(rec.truncated(run.k_last), run.record)


def test_expected_topics_match_ros_common() -> None:
    """Names and types of every topic of PROTOCOL.md for N vessels, consistent with ros_common."""
    from usv_core import protocol as proto

    sc = load_scenario("default")
    topics = dict(systopics.expected_topics(sc))
    assert len(topics) == 6 + 8 * sc.N
    assert topics[proto.CLOCK] == "rosgraph_msgs/msg/Clock"
    assert topics[proto.SCENARIO] == "std_msgs/msg/String" and topics[proto.EVENTS] == systopics.EVENT_TYPE
    assert topics[proto.REFERENCE] == "usv_formation_msgs/msg/FormationReference"
    assert topics[proto.OBSTACLES] == "usv_formation_msgs/msg/Obstacles"
    assert topics[proto.MARKERS] == "visualization_msgs/msg/MarkerArray"
    for i in range(1, sc.N + 1):
        assert topics[proto.state_topic(i)] == systopics.STATE_TYPE
        assert topics[proto.odom_topic(i)] == "nav_msgs/msg/Odometry"
        assert topics[proto.path_topic(i)] == "nav_msgs/msg/Path"
        assert topics[proto.contacts_topic(i)] == "usv_formation_msgs/msg/Contacts"
        assert topics[proto.broadcast_topic(i)] == "usv_formation_msgs/msg/NeighborBroadcast"
        assert topics[proto.command_topic(i)] == systopics.COMMAND_TYPE
        assert topics[proto.input_topic(i)] == systopics.INPUT_TYPE
        assert topics[proto.diagnostics_topic(i)] == systopics.DIAG_TYPE
    for type_name in set(topics.values()):
        assert bag.msg_definition(type_name)  # every type's schema is installed


def test_realtime_style_bag_skipped_and_repeated_steps(tmp_path):
    """Realtime nodes step on their own timers: a skipped step repeats the previous message, a
    repeated step keeps the first message computed from that state; the record still has K steps."""
    from usv_tools.bag import BagWriter, qos_dict
    from usv_tools.rundecode import decode_run
    from usv_sim.batch import simulate
    from usv_tools.recmsgs import messages_from_record
    from usv_core.scenario import load_scenario

    sc = load_scenario("default", ["sim.T=0.2", "metrics.ss_window=0.2"])
    rec = simulate(sc)
    K = rec.K
    # vessel 4's state 12 lost: the recorder fell behind by more than the topic's history (busy machine)
    skip = {("/usv2/guidance_cmd", 7), ("/usv2/quantized_input", 7), ("/usv2/controller_diag", 7),
            ("/usv4/state", 12)}
    path = tmp_path / "bag"
    with BagWriter(path) as w:
        for topic, type_name, t, raw in messages_from_record(rec, sc):
            w.add_topic(topic, type_name, [qos_dict(depth=1000, durability="volatile")])
            k = round(t / (sc.sim.dt_ctrl * 1e9))
            if (topic, k) in skip:
                continue
            w.write(topic, raw, t)
            if topic == "/usv3/quantized_input" and k == 4:  # a second, later message for step 4
                w.write(topic, raw, t + 1)
    run = decode_run(path)
    assert run.k_last == K and not run.truncated
    r = run.record
    # vessel 2's step 7 repeats step 6 (what its receivers held), the others are exact
    assert r.n_u[7, 1] == rec.n_u[6, 1] and r.u_d[7, 1] == rec.u_d[6, 1]
    mask = np.ones(K, bool)
    mask[7] = False
    assert np.array_equal(r.n_u[mask], rec.n_u[mask])
    # the lost state is held from step 11 (and said); the record is complete to K, every other state exact
    assert np.array_equal(r.X[12, 3], rec.X[11, 3])
    held = np.ones(r.X.shape[0], bool)
    held[12] = False
    assert np.array_equal(r.X[held], rec.X[held]) and np.array_equal(r.X[12, [0, 1, 2, 4]], rec.X[12, [0, 1, 2, 4]])
