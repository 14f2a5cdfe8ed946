"""Display messages: path ring buffers, the fleet MarkerArray, the plant's viz topics in a bag, the Foxglove layout.

The builders (usv_sim.viz) are checked on their own and through the wire format (rclpy
serialization); a short lockstep ``usvf run`` checks that every bag holds /usv<i>/path and
/usvf/markers at viz_rate (2 Hz) of sim time, decodable with mcap_ros2.
"""

from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import pytest
from nav_msgs.msg import Path as PathMsg
from rclpy.serialization import deserialize_message, serialize_message
from visualization_msgs.msg import Marker, MarkerArray

from usv_core import protocol as proto
from usv_sim import fleet, viz
from usv_tools.topics import expected_topics
from usv_sim.plant_node import RECORDER_NODE, expected_graph, viz_period
from usv_core.scenario import load_scenario
from usv_runtime.install import executable

ROOT = Path(__file__).resolve().parents[3]
LAYOUT = ROOT / "foxglove" / "usv-formation.json"


def _yaw(q) -> float:
    return 2.0 * math.atan2(q.z, q.w)


def _states(sc, t: float = 0.0) -> list[tuple[float, ...]]:
    """Distinct made-up vessel states (x, y, psi, u, v, r)."""
    return [(3.0 * i + t, -2.0 * i + 0.5 * t, 0.3 * i - 1.0, 1.0, 0.0, 0.0) for i in range(sc.N)]


# ---- paths -----------------------------------------------------------------------------------
def test_path_is_a_bounded_ring_of_the_latest_poses():
    pb = viz.PathBuffer(maxlen=5)
    assert len(pb) == 0 and pb.msg.poses == [] and pb.msg.header.frame_id == "map"
    first = None
    for n in range(12):
        pb.append(n, 500_000_000 * (n % 2), 1.5 * n, -0.5 * n, 0.1 * n - 0.4)
        if n == 0:
            first = pb.msg.poses[0]
        assert len(pb) == len(pb.msg.poses) == min(n + 1, 5)
    msg = pb.msg
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (11, 500_000_000)
    assert [p.header.stamp.sec for p in msg.poses] == [7, 8, 9, 10, 11]  # oldest first
    for p in msg.poses:
        n = p.header.stamp.sec
        assert p.header.frame_id == "map"  # Foxglove: every pose in the path's frame
        assert p.header.stamp.nanosec == 500_000_000 * (n % 2)
        assert (p.pose.position.x, p.pose.position.y, p.pose.position.z) == (1.5 * n, -0.5 * n, 0.0)
        q = p.pose.orientation
        assert q.x == q.y == 0.0 and abs(q.z ** 2 + q.w ** 2 - 1.0) < 1e-15
        assert abs(_yaw(q) - (0.1 * n - 0.4)) < 1e-12
        assert (q.z, q.w) == viz.yaw_quaternion(0.1 * n - 0.4)[2:]
    assert any(p is first for p in msg.poses)  # evicted messages are reused, not reallocated
    with pytest.raises(ValueError):
        viz.PathBuffer(maxlen=0)


@pytest.mark.parametrize("frame_id", ["map", "", "odom_long", "abcdefg"])
def test_path_bytes_decode_to_the_message(frame_id):
    """serialized() (assembled from per-pose CDR) is the message for every length and alignment."""
    pb = viz.PathBuffer(maxlen=6, frame_id=frame_id)
    assert pb._fast  # the assembly is in use (else: plain serialize_message, also correct)
    for n in range(15):
        data = pb.serialized()
        assert deserialize_message(data, PathMsg) == pb.msg, n
        assert len(data) == len(serialize_message(pb.msg))
        pb.append(n, 3 * n, 0.25 * n, -n, 0.01 * n)


def test_path_default_length_is_150_s_at_2_hz():
    assert viz.PATH_LENGTH == 300 and viz.PathBuffer().maxlen == 300


# ---- markers -----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def sc():
    # radii distinct from each other and from the defaults, so that every check names its own
    return load_scenario("default", ["apf.Ro_lo=2.5", "apf.Ro_hi=7.5", "apf.R_lo=4.0", "apf.R_hi=9.0"])


def _by_key(ma: MarkerArray) -> dict[tuple[str, int], Marker]:
    return {(m.ns, m.id): m for m in ma.markers}


def test_marker_namespaces_and_ids_are_stable(sc):
    fm = viz.FleetMarkers(sc)
    N, B = sc.N, sc.B
    p0, slots = viz.reference_at(sc, 0.0)
    ma = fm.update(0, 0, _states(sc), p0, slots)
    keys = [(m.ns, m.id) for m in ma.markers]
    assert len(keys) == len(set(keys))  # ns + id unique
    objs = [id(m) for m in ma.markers]
    p0b, slotsb = viz.reference_at(sc, 7.25)
    ma2 = fm.update(7, 250_000_000, _states(sc, 7.25), p0b, slotsb)
    assert ma2 is ma and [(m.ns, m.id) for m in ma2.markers] == keys and [id(m) for m in ma2.markers] == objs
    wire = deserialize_message(serialize_message(ma2), MarkerArray)
    assert [(m.ns, m.id) for m in wire.markers] == keys
    per_ns: dict[str, list[int]] = {}
    for ns, mid in keys:
        per_ns.setdefault(ns, []).append(mid)
    assert set(per_ns) == set(viz.NAMESPACES)
    assert sorted(per_ns["obstacles"]) == sorted(per_ns["obstacle_influence"]) == list(range(B))
    assert sorted(per_ns["slots"]) == sorted(per_ns["vessels"]) == list(range(1, N + 1))
    assert sorted(per_ns["labels"]) == list(range(0, N + 1))
    assert sorted(per_ns["reference"]) == [0, 1]
    assert sorted(per_ns["avoidance"]) == list(range(2 * N))
    for m in wire.markers:
        assert m.header.frame_id == "map"
        assert (m.header.stamp.sec, m.header.stamp.nanosec) == (7, 250_000_000)  # sim time of the update
        assert (m.lifetime.sec, m.lifetime.nanosec) == (0, 0)
        assert m.action == Marker.ADD and not m.frame_locked
        assert 0.0 < m.color.a <= 1.0
    ms = _by_key(wire)
    assert [ms[("labels", i)].text for i in range(N + 1)] == ["p0"] + [f"usv{i}" for i in range(1, N + 1)]
    # colours: one per vessel, the virtual leader distinct from every vessel
    cols = {i: (m.color.r, m.color.g, m.color.b) for (ns, i), m in ms.items() if ns == "vessels"}
    assert len(set(cols.values())) == N
    lead = ms[("reference", 0)].color
    assert all(abs(lead.r - c[0]) + abs(lead.g - c[1]) + abs(lead.b - c[2]) > 0.3 for c in cols.values())


def test_obstacles_and_avoidance_radii(sc):
    fm = viz.FleetMarkers(sc)
    p0, slots = viz.reference_at(sc, 1.0)
    states = _states(sc, 1.0)
    ms = _by_key(deserialize_message(serialize_message(fm.update(1, 0, states, p0, slots)), MarkerArray))
    a = sc.apf

    def ring_radii(m: Marker) -> list[float]:
        return [math.hypot(p.x, p.y) for p in m.points]  # points relative to the marker's pose

    for b, (ox, oy) in enumerate(sc.obstacles):
        cyl = ms[("obstacles", b)]
        assert cyl.type == Marker.CYLINDER
        assert (cyl.pose.position.x, cyl.pose.position.y) == (ox, oy)
        assert cyl.scale.x == cyl.scale.y == 2.0 * a.Ro_lo == 5.0
        ring = ms[("obstacle_influence", b)]
        assert ring.type == Marker.LINE_STRIP
        assert (ring.pose.position.x, ring.pose.position.y) == (ox, oy)
        assert len(ring.points) == viz.CIRCLE_SEGMENTS + 1 and ring.points[0] == ring.points[-1]  # closed
        assert all(abs(r - a.Ro_hi) < 1e-12 for r in ring_radii(ring)) and a.Ro_hi == 7.5
    for i in range(1, sc.N + 1):
        x, y = states[i - 1][:2]
        for outer, radius in ((False, a.R_lo), (True, a.R_hi)):
            ring = ms[("avoidance", viz.avoidance_marker_id(i, outer))]
            assert ring.type == Marker.LINE_STRIP
            assert (ring.pose.position.x, ring.pose.position.y) == (x, y)
            assert all(abs(r - radius) < 1e-12 for r in ring_radii(ring))


def test_reference_slots_vessels(sc):
    fm = viz.FleetMarkers(sc)
    t = 12.5
    p0, slots = viz.reference_at(sc, t)
    states = _states(sc, t)
    ms = _by_key(fm.update(12, 500_000_000, states, p0, slots))
    ref = fleet.reference_path(sc).at(t)
    sphere = ms[("reference", 0)]
    assert sphere.type == Marker.SPHERE and (sphere.pose.position.x, sphere.pose.position.y) == ref[:2]
    arrow = ms[("reference", 1)]
    assert arrow.type == Marker.ARROW and (arrow.points[0].x, arrow.points[0].y) == ref[:2]
    assert math.isclose(math.atan2(arrow.points[1].y - ref[1], arrow.points[1].x - ref[0]), math.atan2(ref[3], ref[2]))
    for i in range(1, sc.N + 1):
        d = fleet.formation_offset(sc, i - 1).at(t)
        s = ms[("slots", i)]
        assert s.type == Marker.SPHERE
        assert (s.pose.position.x, s.pose.position.y) == (ref[0] + d[0], ref[1] + d[1])  # p_0 + p_id
        v = ms[("vessels", i)]
        x, y, psi = states[i - 1][:3]
        assert v.type == Marker.ARROW and (v.pose.position.x, v.pose.position.y) == (x, y)
        assert (v.pose.orientation.z, v.pose.orientation.w) == viz.yaw_quaternion(psi)[2:]  # as in Odometry
        lab = ms[("labels", i)]
        assert lab.type == Marker.TEXT_VIEW_FACING and (lab.pose.position.x, lab.pose.position.y) == (x, y)


@pytest.mark.parametrize("overrides", [[], ["graph.A=[[0,1,0,0,0],[0,0,1,0,0],[0,0,0,1,0],[0,0,0,0,1],[1,0,0,0,0]]",
                                            "graph.a0=[0,0,1,0,0]"]])
def test_graph_edges_are_the_adjacency(overrides):
    """One arrow per a_ij > 0 from listener i to the vessel j it listens to, and per a_i0 > 0 to p_0."""
    sc = load_scenario("default", overrides)
    N = sc.N
    want = {(i + 1, j + 1) for i in range(N) for j in range(N) if sc.graph.A[i][j] > 0}
    want |= {(i + 1, 0) for i in range(N) if sc.graph.a0[i] > 0}
    assert set(viz.graph_edges(sc)) == want
    fm = viz.FleetMarkers(sc)
    p0, slots = viz.reference_at(sc, 3.0)
    states = _states(sc, 3.0)
    wire = deserialize_message(serialize_message(fm.update(3, 0, states, p0, slots)), MarkerArray)
    where = {(round(s[0], 9), round(s[1], 9)): i + 1 for i, s in enumerate(states)}
    where[(round(p0[0], 9), round(p0[1], 9))] = 0
    got = set()
    for m in wire.markers:
        if m.ns != "graph":
            continue
        assert m.type == Marker.ARROW and len(m.points) == 2
        a, b = ((round(p.x, 9), round(p.y, 9)) for p in m.points)
        edge = (where[a], where[b])  # from the listener to whom it listens to
        assert m.id == viz.graph_marker_id(N, *edge)
        got.add(edge)
    assert got == want
    if not overrides:  # default: 2 <- {1, 4}, 3 <- {1, 5}, 4 <- {2}, 5 <- {3}, 1 <- p_0
        assert got == {(1, 0), (2, 1), (2, 4), (3, 1), (3, 5), (4, 2), (5, 3)}


def test_graph_arrows_take_the_colour_of_their_link_class():
    """§16.2 on the markers: a graph edge keeps the colour of whom it listens to while fresh, and is
    STALE_EDGE_COLOR while stale and LOST_EDGE_COLOR while lost; the leader's edges (p_0) never change."""
    sc = load_scenario("default")
    fm = viz.FleetMarkers(sc)
    assert fm.link_edges == ((2, 1), (2, 4), (3, 1), (3, 5), (4, 2), (5, 3))
    p0, slots = viz.reference_at(sc, 1.0)

    def colours(classes):
        msg = fm.update(1, 0, _states(sc, 1.0), p0, slots, link_classes=classes)
        wire = deserialize_message(serialize_message(msg), MarkerArray)
        return {m.id: (round(m.color.r, 6), round(m.color.g, 6), round(m.color.b, 6)) for m in wire.markers if m.ns == "graph"}

    def rgb(c):
        return tuple(round(x, 6) for x in c)
    nominal = colours(None)
    assert colours([0] * 6) == nominal
    got = colours([0, 1, 2, 0, 2, 1])
    gid = {e: viz.graph_marker_id(sc.N, *e) for e in fm.link_edges}
    assert got[gid[(2, 1)]] == nominal[gid[(2, 1)]] == rgb(viz.vessel_color(1))
    assert got[gid[(2, 4)]] == got[gid[(5, 3)]] == rgb(viz.STALE_EDGE_COLOR)
    assert got[gid[(3, 1)]] == got[gid[(4, 2)]] == rgb(viz.LOST_EDGE_COLOR)
    assert got[viz.graph_marker_id(sc.N, 1, 0)] == rgb(viz.LEADER_COLOR)
    assert colours([0] * 6) == nominal  # back to fresh: the speaker's colour again
    assert len({rgb(viz.STALE_EDGE_COLOR), rgb(viz.LOST_EDGE_COLOR), rgb(viz.LEADER_COLOR), rgb(viz.OBSTACLE_COLOR),
                *(rgb(viz.vessel_color(i)) for i in range(1, 11))}) == 14  # every colour distinct


# ---- plant: rate and expected graph ---------------------------------------------------------------
def test_viz_period():
    assert viz_period(2.0, 0.01) == 50
    assert viz_period(3.0, 0.01) == 33
    assert viz_period(100.0, 0.01) == 1 and viz_period(100.0, 0.05) == 1  # at most every control step
    assert viz_period(0.0, 0.01) == 0  # off
    assert viz_period(0.1, 0.01) == 1000


def test_expected_graph_waits_only_for_the_recorder_on_display_topics():
    sc = load_scenario("default")
    ex = {e.topic: e for e in expected_graph(sc)}
    for t in [proto.MARKERS] + [proto.path_topic(i) for i in range(1, sc.N + 1)]:
        assert ex[t].publishers == {"/plant_node"} and ex[t].subscribers == {RECORDER_NODE}
    no_rec = {e.topic: e for e in expected_graph(sc, recorder=False)}
    assert no_rec[proto.MARKERS].subscribers == set() and no_rec[proto.path_topic(3)].subscribers == set()
    off = {e.topic for e in expected_graph(sc, viz=False)}
    assert proto.MARKERS not in off and not any(t.endswith("/path") for t in off)


# ---- a recorded run ------------------------------------------------------------------------------
def test_lockstep_run_records_paths_and_markers_at_2_hz(tmp_path, ros_env):
    T = 3.0
    out = tmp_path / "run"
    r = subprocess.run([str(executable("usv_tools", "usvf")), "run", "default", "--set", f"sim.T={T}", "--set", "metrics.ss_window=3",  # noqa: E501
                        "--isolation", "single", "--out", str(out), "--no-figures"],
                       env=ros_env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    sc = load_scenario("default", [f"sim.T={T}", "metrics.ss_window=3"])
    N = sc.N
    times: dict[str, list[int]] = {}
    last: dict[str, object] = {}
    with open(out / "bag" / "bag_0.mcap", "rb") as f:
        for schema, ch, msg, dec in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            if ch.topic == proto.MARKERS or ch.topic.endswith("/path"):
                times.setdefault(ch.topic, []).append(msg.log_time)
                last[ch.topic] = dec
                assert schema.name == ("visualization_msgs/msg/MarkerArray" if ch.topic == proto.MARKERS
                                       else "nav_msgs/msg/Path")
    want_t = [k * 500_000_000 for k in range(int(T * 2) + 1)]  # 2 Hz of sim time: T * 2 + 1 messages
    assert sorted(times) == sorted([proto.MARKERS] + [proto.path_topic(i) for i in range(1, N + 1)])
    for i in range(1, N + 1):
        assert times[proto.path_topic(i)] == want_t  # log time = header stamp
        p = last[proto.path_topic(i)]
        assert p.header.frame_id == "map" and (p.header.stamp.sec, p.header.stamp.nanosec) == (3, 0)
        assert [ps.header.stamp.sec * 10**9 + ps.header.stamp.nanosec for ps in p.poses] == want_t
    assert len(times[proto.MARKERS]) == len(want_t)
    assert all(abs(a - b) <= 20_000_000 for a, b in zip(times[proto.MARKERS], want_t))  # no header: the /clock time
    ma = last[proto.MARKERS]
    assert {m.ns for m in ma.markers} == set(viz.NAMESPACES)
    assert all((m.header.stamp.sec, m.header.stamp.nanosec) == (3, 0) for m in ma.markers)
    # the last path pose is the vessel's final state as recorded on /usv<i>/state
    with open(out / "bag" / "bag_0.mcap", "rb") as f:
        final = {}
        for _, _ch, _, dec in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=[proto.state_topic(i) for i in range(1, N + 1)]):
            if dec.k == sc.sim.K:
                final[dec.vessel_id] = (dec.x, dec.y, dec.psi)
    for i in range(1, N + 1):
        pose = last[proto.path_topic(i)].poses[-1].pose
        assert (pose.position.x, pose.position.y) == final[i][:2]
        assert (pose.orientation.z, pose.orientation.w) == viz.yaw_quaternion(final[i][2])[2:]


# ---- the Foxglove layout -------------------------------------------------------------------------
def test_foxglove_layout_is_valid_and_names_the_topics():
    layout = json.loads(LAYOUT.read_text(encoding="utf-8"))
    cfg = layout["configById"]

    def leaves(node) -> list[str]:
        if isinstance(node, str):
            return [node]
        return leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(cfg)  # every panel placed, none dangling
    for key in ("globalVariables", "userNodes", "playbackConfig"):
        assert key in layout
    three = [v for k, v in cfg.items() if k.startswith("3D!")]
    assert len(three) == 1
    three = three[0]
    assert three["followTf"] == "map"
    cam = three["cameraState"]
    assert cam["perspective"] is False and abs(cam["phi"]) < 1.0  # top-down
    for key in ("distance", "target", "targetOffset", "targetOrientation", "thetaOffset", "fovy", "near", "far"):
        assert key in cam
    topics = three["topics"]
    want = [proto.MARKERS] + [t for i in range(1, 6) for t in (proto.path_topic(i), proto.odom_topic(i))]
    for t in want:
        assert topics[t]["visible"] is True, t
    plots = [v for k, v in cfg.items() if k.startswith("Plot!")]
    assert plots and any(p["value"] == "/usv1/guidance_cmd.u_d" for pl in plots for p in pl["paths"])
    raw = [v for k, v in cfg.items() if k.startswith("RawMessages!")]
    assert [r["topicPath"] for r in raw] == [proto.EVENTS]
    # every topic the layout names is one the system records
    recorded = {t for t, _ in expected_topics(load_scenario("default"))}
    named = set(topics) | {p["value"].split(".")[0] for pl in plots for p in pl["paths"]} | {r["topicPath"] for r in raw}
    assert named <= recorded, named - recorded


def test_lockstep_run_with_faults_colours_lost_and_stale_edges(tmp_path, ros_env):
    """The plant's markers of a faulty lockstep run: every recorded graph arrow has the colour of its edge's class
    at that step (usv_guidance.degradation.EdgeClasses, which replays the receivers' monitors: see
    usv_sim/test/test_comms_batch.py), and the run shows fresh, stale and lost edges."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from usv_core.comms import LinkModel
    from usv_guidance.degradation import EdgeClasses
    sets = ["sim.T=2.0", "metrics.ss_window=1.0", "comms.stale_after=0.05", "comms.lost_after=0.2",
            "comms.links=[{from: 1, to: 2, delay: 0.1}]", "comms.outages=[{t0: 0.5, t1: 1.2, vessels: [3]}]"]
    out = tmp_path / "run"
    args = [str(executable("usv_tools", "usvf")), "run", "default", "--isolation", "single", "--out", str(out),
            "--no-figures"]
    for x in sets:
        args += ["--set", x]
    r = subprocess.run(args, env=ros_env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    sc = load_scenario("default", sets)
    fm = viz.FleetMarkers(sc)
    ec = EdgeClasses(LinkModel(sc.comms, n=sc.N, dt=sc.sim.dt_ctrl), fm.link_edges)
    palette = [{e: tuple(round(x, 6) for x in (viz.vessel_color(e[1]), viz.STALE_EDGE_COLOR, viz.LOST_EDGE_COLOR)[c])
                for e in fm.link_edges} for c in range(3)]
    gid = {viz.graph_marker_id(sc.N, *e): e for e in fm.link_edges}
    seen = set()
    n = 0
    with open(out / "bag" / "bag_0.mcap", "rb") as f:
        for _, _ch, _, ma in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=[proto.MARKERS]):
            st = ma.markers[0].header.stamp
            k = round((st.sec + 1e-9 * st.nanosec) / sc.sim.dt_ctrl)
            classes = dict(zip(fm.link_edges, ec.step(k)))
            for m in ma.markers:
                if m.ns == "graph" and m.id in gid:
                    e = gid[m.id]
                    assert (round(m.color.r, 6), round(m.color.g, 6), round(m.color.b, 6)) == palette[classes[e]][e], (k, e)
                    seen.add(classes[e])
            n += 1
    assert n == 5 and seen == {0, 1, 2}
