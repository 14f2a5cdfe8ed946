"""Display messages of a run for Foxglove / RViz: per-vessel ``nav_msgs/Path`` and one ``MarkerArray``.

Pure builders (message classes only, no node code): the plant node (``usv_sim.plant_node``) fills
them at ``viz_rate`` Hz of sim time and publishes ``/usv<i>/path`` and ``/usvf/markers``.

* :class:`PathBuffer`: the last ``maxlen`` poses of one vessel (a ring buffer; the evicted
  ``PoseStamped`` is reused), every pose and the path stamped with its sim time, frame ``map``,
  orientation the yaw quaternion as in ``/usv<i>/odom``.
* :class:`FleetMarkers`: one ``MarkerArray`` built once per scenario and refilled in place. Marker
  namespaces (Foxglove and RViz replace a marker by ``ns`` + ``id``; every id is stable across
  updates, lifetime 0 = until replaced):

  ==================== ============================= =============================================
  ns                   id                            marker
  ==================== ============================= =============================================
  obstacles            obstacle index b (0-based)    CYLINDER of radius Ro_lo (safety radius)
  obstacle_influence   b                             LINE_STRIP circle of radius Ro_hi
  obstacle_tracks      b (moving contacts only)      LINE_STRIP of its straight track p_b(0) .. p_b(T) (§17)
  reference            0 / 1                         SPHERE at p_0 / ARROW along p0dot (virtual leader)
  slots                vessel i (1-based)            SPHERE at p_0 + p_id (the formation offsets)
  avoidance            2(i-1) / 2(i-1)+1             LINE_STRIP circles R_lo / R_hi around vessel i
  graph                listener (N+1) + speaker      ARROW from listener i to the vessel j it listens
                                                     to (a_ij > 0); speaker 0 = virtual leader (a_i0 > 0);
                                                     with a ``comms:`` section coloured by the link's
                                                     §16.2 class at i: stale orange, lost magenta
  labels               vessel i; 0 = leader          TEXT_VIEW_FACING "usv<i>" / "p0"
  vessels              vessel i                      ARROW at the vessel's pose (yaw quaternion)
  ==================== ============================= =============================================

Every marker is in frame ``map``, stamped with the sim time t_k of the update. Colours: one
per vessel (:func:`vessel_color`), the virtual leader gold (:data:`LEADER_COLOR`), obstacles red; a graph
edge the colour of whom it listens to while fresh, :data:`STALE_EDGE_COLOR` while stale and
:data:`LOST_EDGE_COLOR` while lost (§16.2; the plant's ``usv_guidance.degradation.EdgeClasses``).
"""

from __future__ import annotations

import math
import struct
from collections import deque
from typing import Sequence

from geometry_msgs.msg import Point, PoseStamped
from nav_msgs.msg import Path
from rclpy.serialization import deserialize_message, serialize_message
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from . import fleet
from usv_core.scenario import Scenario

FRAME_ID = "map"
#: Default length of a vessel's path: 150 s at 2 Hz.
PATH_LENGTH = 300
#: Segments of a circle (LINE_STRIP of CIRCLE_SEGMENTS + 1 points, closed).
CIRCLE_SEGMENTS = 48

NS_OBSTACLES = "obstacles"
NS_OBSTACLE_INFLUENCE = "obstacle_influence"
NS_OBSTACLE_TRACKS = "obstacle_tracks"
NS_REFERENCE = "reference"
NS_SLOTS = "slots"
NS_AVOIDANCE = "avoidance"
NS_GRAPH = "graph"
NS_LABELS = "labels"
NS_VESSELS = "vessels"
NAMESPACES = (NS_OBSTACLES, NS_OBSTACLE_INFLUENCE, NS_REFERENCE, NS_SLOTS, NS_AVOIDANCE, NS_GRAPH,
              NS_LABELS, NS_VESSELS)

#: Virtual leader p_0 (reference sphere and arrow, its label, the graph's leader edges).
LEADER_COLOR = (1.0, 0.78, 0.0)
OBSTACLE_COLOR = (0.80, 0.20, 0.15)
#: §16.2: a graph edge whose newest usable broadcast is stale / lost (0 = fresh keeps the speaker's colour).
STALE_EDGE_COLOR = (1.0, 0.60, 0.0)
LOST_EDGE_COLOR = (1.0, 0.0, 1.0)
#: Vessel colours (cycled for N > 10): Tableau 10 without its gold-like olive.
_PALETTE = ((0.12, 0.47, 0.71), (1.0, 0.50, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
            (0.58, 0.40, 0.74), (0.55, 0.34, 0.29), (0.89, 0.47, 0.76), (0.50, 0.50, 0.50),
            (0.09, 0.75, 0.81), (0.40, 0.76, 0.65))

#: Sizes, m.
OBSTACLE_HEIGHT = 1.0
LINE_WIDTH = 0.2
SLOT_DIAMETER = 1.0
REFERENCE_DIAMETER = 1.6
REFERENCE_ARROW_S = 3.0  #: the reference arrow shows 3 s of p0dot
VESSEL_SIZE = (3.0, 0.8, 0.8)  #: ARROW length, width, height
EDGE_SIZE = (0.15, 0.6, 0.8)  #: ARROW shaft diameter, head diameter, head length
LABEL_HEIGHT = 1.5
LABEL_Z = 2.5


def yaw_quaternion(psi: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by psi about +z."""
    return 0.0, 0.0, math.sin(0.5 * psi), math.cos(0.5 * psi)


def vessel_color(i: int) -> tuple[float, float, float]:
    """RGB of vessel i (1-based)."""
    return _PALETTE[(i - 1) % len(_PALETTE)]


def _rgba(rgb: Sequence[float], a: float = 1.0) -> ColorRGBA:
    return ColorRGBA(r=float(rgb[0]), g=float(rgb[1]), b=float(rgb[2]), a=float(a))


def circle_points(radius: float, segments: int = CIRCLE_SEGMENTS) -> list[Point]:
    """A closed circle about the origin (segments + 1 points, the first repeated last)."""
    out = []
    for s in range(segments + 1):
        a = 2.0 * math.pi * (s % segments) / segments
        out.append(Point(x=radius * math.cos(a), y=radius * math.sin(a), z=0.0))
    return out


def graph_edges(sc: Scenario) -> list[tuple[int, int]]:
    """(listener i, speaker j) of every link: a_ij > 0 (1-based), and (i, 0) for a_i0 > 0 (virtual leader)."""
    out: list[tuple[int, int]] = []
    for i in range(sc.N):
        if sc.graph.a0[i] > 0:
            out.append((i + 1, 0))
        out += [(i + 1, j + 1) for j, _ in sc.graph.neighbors(i)]
    return out


def graph_marker_id(n_vessels: int, listener: int, speaker: int) -> int:
    """Marker id of the graph edge listener -> speaker (speaker 0 = virtual leader)."""
    return listener * (n_vessels + 1) + speaker


def avoidance_marker_id(i: int, outer: bool) -> int:
    """Marker id of vessel i's ring at R_lo (outer False) or R_hi (outer True)."""
    return 2 * (i - 1) + int(outer)


# ---- paths -----------------------------------------------------------------------------------
_ZEROS = bytes(8)


class PathBuffer:
    """``nav_msgs/Path`` of one vessel holding its last ``maxlen`` poses (oldest first).

    ``msg`` is the Path; :meth:`serialized` its CDR bytes, assembled from each pose's bytes
    serialized once at :meth:`append` (a path of 300 poses costs ~1.6 ms to serialize as a
    message, ~30 us assembled). The assembly is used only when it decodes back to the message
    for a probe path (plain CDR, little or big endian); otherwise ``serialize_message`` is.
    """

    def __init__(self, maxlen: int = PATH_LENGTH, frame_id: str = FRAME_ID) -> None:
        if int(maxlen) < 1:
            raise ValueError(f"maxlen: must be >= 1, got {maxlen!r}")
        self.maxlen = int(maxlen)
        self.frame_id = frame_id
        self._poses: deque[PoseStamped] = deque()
        self._cdr: deque[tuple[bytes, bytes]] = deque()  # (stamp + frame_id, pose) of each pose
        self.msg = Path()
        self.msg.header.frame_id = frame_id
        empty = serialize_message(self.msg)
        self._prefix = bytearray(empty[:-4])  # encapsulation + header; the pose count follows
        self._le = bool(empty[1] & 1)
        self._fast = empty[1] in (0, 1) and self._probe()

    def __len__(self) -> int:
        return len(self._poses)

    def append(self, sec: int, nanosec: int, x: float, y: float, psi: float) -> Path:
        """Add the pose at time (sec, nanosec) (the oldest drops out when full); the path, stamped then."""
        if len(self._poses) == self.maxlen:
            ps = self._poses.popleft()  # reuse the evicted message
            self._cdr.popleft()
        else:
            ps = PoseStamped()
            ps.header.frame_id = self.frame_id  # Foxglove: every pose in the path's frame
        st = ps.header.stamp
        st.sec, st.nanosec = int(sec), int(nanosec)
        p = ps.pose
        p.position.x, p.position.y = float(x), float(y)
        q = p.orientation
        q.x, q.y, q.z, q.w = yaw_quaternion(float(psi))
        self._poses.append(ps)
        if self._fast:
            self._cdr.append(self._split(serialize_message(ps)))
        h = self.msg.header.stamp
        h.sec, h.nanosec = int(sec), int(nanosec)
        self.msg.poses = list(self._poses)
        return self.msg

    def serialized(self) -> bytes:
        """CDR bytes of ``msg`` (what ``rclpy.serialization.serialize_message(msg)`` gives)."""
        if not self._fast:
            return serialize_message(self.msg)
        return self._assemble(self.msg.header.stamp.sec, self.msg.header.stamp.nanosec, self._cdr)

    # a standalone PoseStamped: encapsulation, stamp (8), frame_id (4 + len + 1), padding to 8, Pose (56)
    def _split(self, raw: bytes) -> tuple[bytes, bytes]:
        head = 8 + 4 + len(self.frame_id.encode()) + 1
        return raw[4:4 + head], raw[4 + head + (-head % 8):]

    def _assemble(self, sec: int, nanosec: int, parts: Sequence[tuple[bytes, bytes]]) -> bytes:
        pre = self._prefix
        struct.pack_into("<iI" if self._le else ">iI", pre, 4, int(sec), int(nanosec))
        out = [bytes(pre), struct.pack("<I" if self._le else ">I", len(parts))]
        o = len(pre) - 4 + 4  # payload offset (CDR alignment is relative to the payload)
        for head, body in parts:
            o += len(head)
            pad = -o % 8  # the Pose's float64s
            out += (head, _ZEROS[:pad], body)
            o += pad + len(body)
        return b"".join(out)

    def _probe(self) -> bool:
        """True when the assembly decodes to the message for a path of 0..3 poses (both alignments)."""
        try:
            for n in range(4):
                path = Path()
                path.header.frame_id = self.frame_id
                path.header.stamp.sec, path.header.stamp.nanosec = 7, 5
                parts = []
                for j in range(n):
                    ps = PoseStamped()
                    ps.header.frame_id = self.frame_id
                    ps.header.stamp.sec, ps.header.stamp.nanosec = j, 11 * j
                    ps.pose.position.x, ps.pose.position.y = 1.5 * j, -2.25 * j
                    ps.pose.orientation.z, ps.pose.orientation.w = 0.6, 0.8
                    path.poses.append(ps)
                    parts.append(self._split(serialize_message(ps)))
                if deserialize_message(self._assemble(7, 5, parts), Path) != path:
                    return False
            return True
        except Exception:  # noqa: BLE001 - any surprise: the plain serialization
            return False


# ---- markers ---------------------------------------------------------------------------------
class FleetMarkers:
    """The ``MarkerArray`` of a scenario: built once, refilled by :meth:`update` (same objects)."""

    def __init__(self, sc: Scenario, frame_id: str = FRAME_ID) -> None:
        self.N = N = sc.N
        self.edges = graph_edges(sc)
        # one header shared by every marker: a stamp written once per update
        self.header = Header(frame_id=frame_id)
        markers: list[Marker] = []

        def mk(ns: str, mid: int, mtype: int, rgb: Sequence[float], alpha: float = 1.0,
               scale: Sequence[float] = (1.0, 1.0, 1.0)) -> Marker:
            m = Marker(ns=ns, id=int(mid), type=mtype, action=Marker.ADD)
            m.header = self.header
            m.scale.x, m.scale.y, m.scale.z = map(float, scale)
            m.color = _rgba(rgb, alpha)
            m.pose.orientation.w = 1.0
            markers.append(m)
            return m

        a = sc.apf
        for b, (ox, oy) in enumerate(sc.obstacles):
            m = mk(NS_OBSTACLES, b, Marker.CYLINDER, OBSTACLE_COLOR, 0.85,
                   (2.0 * a.Ro_lo, 2.0 * a.Ro_lo, OBSTACLE_HEIGHT))
            m.pose.position.x, m.pose.position.y, m.pose.position.z = float(ox), float(oy), 0.5 * OBSTACLE_HEIGHT
        ring_hi_o = circle_points(a.Ro_hi)
        for b, (ox, oy) in enumerate(sc.obstacles):
            m = mk(NS_OBSTACLE_INFLUENCE, b, Marker.LINE_STRIP, OBSTACLE_COLOR, 0.6, (LINE_WIDTH, 0.0, 0.0))
            m.pose.position.x, m.pose.position.y = float(ox), float(oy)
            m.points = ring_hi_o
        # §17 moving contacts: their markers move with them (update), their straight tracks are drawn
        self.obstacle_markers = [m for m in markers if m.ns in (NS_OBSTACLES, NS_OBSTACLE_INFLUENCE)]
        self.moving = [b for b, (vx, vy) in enumerate(sc.obstacle_velocities()) if vx != 0.0 or vy != 0.0]
        T = float(sc.sim.T)
        for b in self.moving:
            (ox, oy), (vx, vy) = sc.obstacles[b], sc.obstacle_velocities()[b]
            m = mk(NS_OBSTACLE_TRACKS, b, Marker.LINE_STRIP, OBSTACLE_COLOR, 0.5, (LINE_WIDTH, 0.0, 0.0))
            m.points = [Point(x=float(ox), y=float(oy)), Point(x=float(ox + vx * T), y=float(oy + vy * T))]
        self.ref_sphere = mk(NS_REFERENCE, 0, Marker.SPHERE, LEADER_COLOR, 1.0, (REFERENCE_DIAMETER,) * 3)
        self.ref_arrow = mk(NS_REFERENCE, 1, Marker.ARROW, LEADER_COLOR, 1.0, EDGE_SIZE)
        self.ref_arrow.points = [Point(), Point()]
        self.slots = [mk(NS_SLOTS, i, Marker.SPHERE, vessel_color(i), 0.6, (SLOT_DIAMETER,) * 3)
                      for i in range(1, N + 1)]
        ring_lo, ring_hi = circle_points(a.R_lo), circle_points(a.R_hi)
        self.rings: list[tuple[Marker, Marker]] = []
        for i in range(1, N + 1):
            lo = mk(NS_AVOIDANCE, avoidance_marker_id(i, False), Marker.LINE_STRIP, vessel_color(i), 0.9,
                    (LINE_WIDTH, 0.0, 0.0))
            lo.points = ring_lo
            hi = mk(NS_AVOIDANCE, avoidance_marker_id(i, True), Marker.LINE_STRIP, vessel_color(i), 0.35,
                    (LINE_WIDTH, 0.0, 0.0))
            hi.points = ring_hi
            self.rings.append((lo, hi))
        self.edge_markers: list[tuple[int, int, Marker]] = []
        #: per vessel-to-vessel edge (link_edges order): its marker and its colours fresh, stale, lost
        self._link_markers: list[tuple[Marker, tuple[ColorRGBA, ColorRGBA, ColorRGBA]]] = []
        for li, sj in self.edges:
            rgb = LEADER_COLOR if sj == 0 else vessel_color(sj)  # the colour of whom it listens to
            m = mk(NS_GRAPH, graph_marker_id(N, li, sj), Marker.ARROW, rgb, 0.8, EDGE_SIZE)
            m.points = [Point(), Point()]
            self.edge_markers.append((li, sj, m))
            if sj:
                self._link_markers.append((m, (m.color, _rgba(STALE_EDGE_COLOR, 0.9), _rgba(LOST_EDGE_COLOR, 0.9))))
        #: (receiver i, sender j) of every vessel-to-vessel graph edge: the order of update's ``link_classes``
        self.link_edges = tuple((li, sj) for li, sj in self.edges if sj)
        self.ref_label = mk(NS_LABELS, 0, Marker.TEXT_VIEW_FACING, LEADER_COLOR, 1.0, (0.0, 0.0, LABEL_HEIGHT))
        self.ref_label.text = "p0"
        self.labels = []
        for i in range(1, N + 1):
            m = mk(NS_LABELS, i, Marker.TEXT_VIEW_FACING, vessel_color(i), 1.0, (0.0, 0.0, LABEL_HEIGHT))
            m.text = f"usv{i}"
            self.labels.append(m)
        self.vessels = [mk(NS_VESSELS, i, Marker.ARROW, vessel_color(i), 1.0, VESSEL_SIZE) for i in range(1, N + 1)]
        self.msg = MarkerArray(markers=markers)

    def update(self, sec: int, nanosec: int, states: Sequence[Sequence[float]], p0: Sequence[float],
               slots: Sequence[Sequence[float]], obstacles: Sequence[Sequence[float]] | None = None,
               link_classes: Sequence[int] | None = None) -> MarkerArray:
        """Refill for time (sec, nanosec): ``states[i-1]`` = (x, y, psi, ...) of vessel i, ``p0`` = (x, y[, vx, vy])
        of the virtual leader, ``slots[i-1]`` = (x, y) of p_0 + p_id; ``obstacles[b]`` = (x, y) of every
        obstacle at that time (§17; None: where they were built); ``link_classes``: the §16.2 class
        (0 fresh, 1 stale, 2 lost) of every edge of :attr:`link_edges` (None: every edge fresh). Returns the
        (same) MarkerArray."""
        if link_classes is not None:
            for (m, colors), c in zip(self._link_markers, link_classes, strict=True):
                m.color = colors[c]
        st = self.header.stamp
        st.sec, st.nanosec = int(sec), int(nanosec)
        px, py = float(p0[0]), float(p0[1])
        pos = self.ref_sphere.pose.position
        pos.x, pos.y = px, py
        a0, a1 = self.ref_arrow.points
        a0.x, a0.y = px, py
        if len(p0) >= 4:
            a1.x, a1.y = px + REFERENCE_ARROW_S * float(p0[2]), py + REFERENCE_ARROW_S * float(p0[3])
        else:
            a1.x, a1.y = px, py
        lp = self.ref_label.pose.position
        lp.x, lp.y, lp.z = px, py, LABEL_Z
        for i in range(self.N):
            s = self.slots[i].pose.position
            s.x, s.y = float(slots[i][0]), float(slots[i][1])
            x, y, psi = float(states[i][0]), float(states[i][1]), float(states[i][2])
            for ring in self.rings[i]:
                rp = ring.pose.position
                rp.x, rp.y = x, y
            lp = self.labels[i].pose.position
            lp.x, lp.y, lp.z = x, y, LABEL_Z
            vp = self.vessels[i].pose
            vp.position.x, vp.position.y = x, y
            q = vp.orientation
            q.x, q.y, q.z, q.w = yaw_quaternion(psi)
        if obstacles is not None and self.moving:
            B = len(obstacles)
            for b in self.moving:  # the safety cylinder [b] and the influence ring [B + b]
                for m in (self.obstacle_markers[b], self.obstacle_markers[B + b]):
                    m.pose.position.x, m.pose.position.y = float(obstacles[b][0]), float(obstacles[b][1])
        for li, sj, m in self.edge_markers:
            p, q_ = m.points
            p.x, p.y = float(states[li - 1][0]), float(states[li - 1][1])
            if sj == 0:
                q_.x, q_.y = px, py
            else:
                q_.x, q_.y = float(states[sj - 1][0]), float(states[sj - 1][1])
        return self.msg


def reference_at(sc: Scenario, t: float) -> tuple[tuple[float, float, float, float], list[tuple[float, float]]]:
    """((p0x, p0y, v0x, v0y), slots p_0 + p_id of every vessel) at time t, as the plant publishes them."""
    p0 = fleet.reference_path(sc).at(t)
    slots = []
    for i in range(sc.N):
        d = fleet.formation_offset(sc, i).at(t)
        slots.append((float(p0[0] + d[0]), float(p0[1] + d[1])))
    return (float(p0[0]), float(p0[1]), float(p0[2]), float(p0[3])), slots
