"""The scene and the predicted path as standard messages: ``visualization_msgs/MarkerArray``, ``nav_msgs/Path``.

Needs the generated message classes (ROS), not rclpy. The geometry comes from the ROS-free core
(:mod:`gn_robot.scene`); this module only maps it onto markers that Foxglove and RViz draw:

- namespace ``geoms``: one marker per MuJoCo geom, id = geom id, pose = the geom's pose (centre and
  orientation), scale = its full size: sphere/ellipsoid ``SPHERE``, box ``CUBE``, cylinder ``CYLINDER``,
  capsule ``CYLINDER`` (the shaft), plane a thin ``CUBE`` (0 = infinite: 200 m), and the bounding box
  (``CUBE``) of shapes a viewer cannot draw (mesh, height field);
- namespace ``geom_caps``: the end spheres of the capsules, one ``SPHERE_LIST`` per capsule radius (id: 0, 1,
  ... in order of first appearance), points in the world frame, each point in its capsule's colour (one
  marker of 2 points per capsule would double the message: a Marker costs about 250 bytes however small);
- namespaces ``fault_joints`` / ``fault_wrenches`` (+ ``fault_labels``): a sphere at each weakened joint,
  red for strength 0, and an arrow from the body's centre of mass along the force of each wrench (1 m per
  300 N, within [0.15, 1.5] m), each with a text label; deleted when the fault is over.

A full update starts with a ``DELETEALL`` marker (a new world drops the old one).

Cheap to publish: rclpy's conversion of a MarkerArray to C costs about 30 us per marker (Marker has
nested images, meshes and sequences), more than the physics of a control step. So
:class:`SceneMarkers` serializes each geom's marker once per world (CDR, for both alignments it
can start at) and a scene message is those bytes with the stamps and poses written in
(:meth:`SceneMarkers.serialize`, published with ``publish(bytes)``): about 1 us per marker.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, PoseStamped
from nav_msgs.msg import Path
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from gn_robot.scene import FaultMark, GeomShape, SceneUpdate
from gn_ros.cdr import ENCAPSULATION, CdrWriter
from gn_ros.messages import time_msg

FRAME_ID = "world"
GEOMS_NAMESPACE = "geoms"
CAPS_NAMESPACE = "geom_caps"
FAULT_JOINTS_NAMESPACE = "fault_joints"
FAULT_WRENCHES_NAMESPACE = "fault_wrenches"
FAULT_LABELS_NAMESPACE = "fault_labels"
PLANE_THICKNESS = 0.002
"""m: a plane is drawn as a box this thin, centred on the plane (1 mm above and below)."""
INFINITE_PLANE_HALF_SIZE = 100.0
"""m: half-size drawn for a MuJoCo plane of size 0 (infinite)."""
JOINT_MARK_DIAMETER = 0.12
"""m: diameter of the sphere at a weakened joint."""
ARROW_METRES_PER_NEWTON = 1.0 / 300.0
"""Length of a wrench arrow per newton of force, clipped to [0.15, 1.5] m."""
LABEL_HEIGHT = 0.08
"""m: height of the fault labels' text."""
_LABEL_OFFSET = np.array([0.0, 0.0, 0.25])  # labels float above their mark
_LABEL_ID_OFFSET = 1000  # fault_labels ids: joint index, or 1000 + body index


_STAMP = struct.Struct("<iI")
_POSE = struct.Struct("<7d")  # position x, y, z; orientation x, y, z, w


def _encode_marker(marker: Marker, start: int) -> tuple[bytes, int, int]:
    """CDR of ``marker`` starting at body offset ``start`` (a multiple of 4), and the offsets of its pose and of
    its first point in those bytes."""
    writer = CdrWriter(start)
    writer.header(marker.header)
    writer.string(marker.ns)
    writer.pack("iii", marker.id, marker.type, marker.action, size=4)
    writer.align(8)
    pose_offset = len(writer.data)
    p, q = marker.pose.position, marker.pose.orientation
    writer.pack("7d", p.x, p.y, p.z, q.x, q.y, q.z, q.w, size=8)
    writer.pack("3d", marker.scale.x, marker.scale.y, marker.scale.z, size=8)
    c = marker.color
    writer.pack("4f", c.r, c.g, c.b, c.a, size=4)
    writer.pack("iI", marker.lifetime.sec, marker.lifetime.nanosec, size=4)
    writer.pack("?", marker.frame_locked, size=1)
    writer.pack("I", len(marker.points), size=4)
    if marker.points:  # the padding before the first double exists only if there is one
        writer.align(8)
    points_offset = len(writer.data)
    for point in marker.points:
        writer.pack("3d", point.x, point.y, point.z, size=8)
    writer.pack("I", len(marker.colors), size=4)
    for color in marker.colors:
        writer.pack("4f", color.r, color.g, color.b, color.a, size=4)
    writer.string(marker.texture_resource)
    writer.header(marker.texture.header)
    writer.string(marker.texture.format)
    writer.octets(marker.texture.data)
    writer.pack("I", len(marker.uv_coordinates), size=4)
    for uv in marker.uv_coordinates:
        writer.pack("2f", uv.u, uv.v, size=4)
    writer.string(marker.text)
    writer.string(marker.mesh_resource)
    writer.string(marker.mesh_file.filename)
    writer.octets(marker.mesh_file.data)
    writer.pack("?", marker.mesh_use_embedded_materials, size=1)
    return bytes(writer.data), pose_offset, points_offset


class _MarkerBytes:
    """One marker serialized for both alignments a marker can start at (body offset 0 or 4 modulo 8)."""

    def __init__(self, marker: Marker) -> None:
        self.variants = {start: _encode_marker(marker, start) for start in (0, 4)}

    def append_to(
        self, body: bytearray, stamp: Time, pose: Sequence[float] | None, points: np.ndarray | None = None
    ) -> None:
        """Append to a message ``body`` (encapsulation included), with ``stamp`` and, if given, ``pose`` and the
        ``points [P, 3]`` (as many as the marker was made with)."""
        body += bytes(-(len(body) - 4) % 4)  # a Marker starts 4-aligned (its header's int32)
        base = len(body)
        data, pose_offset, points_offset = self.variants[(base - 4) % 8]
        body += data
        _STAMP.pack_into(body, base, stamp.sec, stamp.nanosec)
        if pose is not None:
            _POSE.pack_into(body, base + pose_offset, *pose)
        if points is not None:
            flat = np.ascontiguousarray(points, dtype="<f8").reshape(-1)
            body[base + points_offset : base + points_offset + 8 * flat.size] = flat.tobytes()


def serialize_markers(markers: Sequence[Marker]) -> bytes:
    """A MarkerArray of ``markers`` as CDR bytes (what ``publish(bytes)`` and a bag hold), stamps as they are."""
    body = bytearray(ENCAPSULATION) + struct.pack("<I", len(markers))
    for marker in markers:
        _MarkerBytes(marker).append_to(body, marker.header.stamp, None)
    return bytes(body)


def _color(rgba: Sequence[float]) -> ColorRGBA:
    return ColorRGBA(r=float(rgba[0]), g=float(rgba[1]), b=float(rgba[2]), a=float(rgba[3]))


def geom_marker(geom: GeomShape, frame_id: str = FRAME_ID) -> Marker:
    """The ``geoms`` marker of one geom, pose not yet set."""
    marker = Marker()
    marker.header.frame_id = frame_id
    marker.ns, marker.id, marker.action = GEOMS_NAMESPACE, geom.geom_id, Marker.ADD
    marker.color = _color(geom.rgba)
    size = geom.size
    if geom.shape == "sphere":
        marker.type, scale = Marker.SPHERE, (2 * size[0],) * 3
    elif geom.shape == "ellipsoid":
        marker.type, scale = Marker.SPHERE, tuple(2 * s for s in size)
    elif geom.shape == "box":
        marker.type, scale = Marker.CUBE, tuple(2 * s for s in size)
    elif geom.shape in ("cylinder", "capsule"):  # a capsule's ends: the geom_caps markers
        marker.type, scale = Marker.CYLINDER, (2 * size[0], 2 * size[0], 2 * size[1])
    elif geom.shape == "plane":
        half_x = size[0] or INFINITE_PLANE_HALF_SIZE
        half_y = size[1] or INFINITE_PLANE_HALF_SIZE
        marker.type, scale = Marker.CUBE, (2 * half_x, 2 * half_y, PLANE_THICKNESS)
    else:  # mesh, height field, sdf: their bounding box
        marker.type, scale = Marker.CUBE, tuple(2 * s for s in geom.extent)
    marker.scale.x, marker.scale.y, marker.scale.z = (float(s) for s in scale)
    return marker


def caps_markers(capsules: Sequence[GeomShape], frame_id: str = FRAME_ID) -> list[tuple[Marker, np.ndarray]]:
    """The ``geom_caps`` markers of a world's capsules (in :attr:`SceneTracker.capsules` order), one per radius,
    points not yet set, each with the indices of its capsules."""
    groups: dict[float, list[int]] = {}
    for index, capsule in enumerate(capsules):
        groups.setdefault(round(capsule.size[0], 9), []).append(index)
    markers = []
    for marker_id, (radius, members) in enumerate(groups.items()):
        marker = Marker()
        marker.header.frame_id = frame_id
        marker.ns, marker.id, marker.action, marker.type = CAPS_NAMESPACE, marker_id, Marker.ADD, Marker.SPHERE_LIST
        marker.pose.orientation.w = 1.0
        marker.scale.x = marker.scale.y = marker.scale.z = 2 * radius
        marker.color = _color(capsules[members[0]].rgba)
        marker.points = [Point() for _ in range(2 * len(members))]
        marker.colors = [_color(capsules[i].rgba) for i in members for _ in range(2)]
        markers.append((marker, np.array(members, dtype=int)))
    return markers


class SceneMarkers:
    """The markers of one world; :meth:`serialize` turns a :class:`gn_robot.scene.SceneUpdate` into a MarkerArray."""

    def __init__(self, geoms: Sequence[GeomShape], frame_id: str = FRAME_ID) -> None:
        self.frame_id = frame_id
        self._by_geom = {geom.geom_id: _MarkerBytes(geom_marker(geom, frame_id)) for geom in geoms}
        capsules = [geom for geom in geoms if geom.shape == "capsule"]
        self._caps = [(_MarkerBytes(marker), members) for marker, members in caps_markers(capsules, frame_id)]
        clear = Marker()
        clear.header.frame_id = frame_id
        clear.action = Marker.DELETEALL  # empty ns: every marker of the topic
        self._clear = _MarkerBytes(clear)
        self._shown_faults: set[tuple[str, int]] = set()
        self._fault_bytes: dict[tuple, list[_MarkerBytes]] = {}

    def serialize(self, update: SceneUpdate, marks: Sequence[FaultMark], stamp: float | Time) -> bytes:
        """The geoms of ``update`` at their poses and the fault marks, all stamped ``stamp`` (sim time), as the
        CDR bytes of a ``visualization_msgs/msg/MarkerArray``."""
        stamp = stamp if isinstance(stamp, Time) else time_msg(stamp)
        ended = self._fault_changes(update.full, marks, stamp)
        caps = self._caps if update.capsule_ends is not None else []
        count = int(update.full) + len(update.geom_ids) + len(caps) + 2 * len(marks) + len(ended)
        body = bytearray(ENCAPSULATION) + struct.pack("<I", count)
        if update.full:
            self._clear.append_to(body, stamp, None)
        # geometry_msgs order: position, then orientation (x, y, z, w); gn_robot's quaternions are (w, x, y, z).
        poses = np.concatenate([update.positions, update.quaternions[:, 1:], update.quaternions[:, :1]], axis=1)
        for geom_id, pose in zip(update.geom_ids.tolist(), poses.tolist()):
            self._by_geom[geom_id].append_to(body, stamp, pose)
        for marker, members in caps:
            marker.append_to(body, stamp, None, update.capsule_ends[members])
        for mark in marks:
            self._append_fault(body, mark, stamp)
        for marker in ended:
            _MarkerBytes(marker).append_to(body, stamp, None)
        return bytes(body)

    def message(self, update: SceneUpdate, marks: Sequence[FaultMark], stamp: float | Time) -> MarkerArray:
        """The same as :meth:`serialize`, as a message object (slow: for tests and tools)."""
        from rclpy.serialization import deserialize_message  # rclpy only where a message object is wanted

        return deserialize_message(self.serialize(update, marks, stamp), MarkerArray)

    def _fault_changes(self, full: bool, marks: Sequence[FaultMark], stamp: Time) -> list[Marker]:
        """DELETE markers for the fault marks shown before that are over (all gone after a DELETEALL)."""
        if full:
            self._shown_faults.clear()
        shown = {(ns, marker_id) for mark in marks for ns, marker_id in _fault_ids(mark)}
        markers = []
        for ns, marker_id in sorted(self._shown_faults - shown):
            gone = Marker()
            gone.header.frame_id, gone.header.stamp = self.frame_id, stamp
            gone.ns, gone.id, gone.action = ns, marker_id, Marker.DELETE
            markers.append(gone)
        self._shown_faults = shown
        return markers

    def _append_fault(self, body: bytearray, mark: FaultMark, stamp: Time) -> None:
        """The mark's marker and label; their bytes are cached by what they show (a fault lasts many messages)."""
        if mark.kind == "joint":
            key: tuple = ("joint", mark.index, mark.label, round(mark.strength, 3))
            mark_pose = (*mark.position, 0.0, 0.0, 0.0, 1.0)
        else:
            vector = np.asarray(mark.vector, dtype=float)
            peak = float(np.max(np.abs(vector))) if vector.size else 0.0
            direction = vector / peak if peak > 0 else vector  # a huge (finite) force must not overflow
            force = min(float(np.linalg.norm(direction)) * peak, 1e18)  # what the arrow and its key show
            length = round(float(np.clip(force * ARROW_METRES_PER_NEWTON, 0.15, 1.5)), 2)
            key = ("wrench", mark.index, mark.label, round(force), length)
            x, y, z, w = _rotation_from_x(direction)
            mark_pose = (*mark.position, x, y, z, w)
        cached = self._fault_bytes.get(key)
        if cached is None:
            if len(self._fault_bytes) > 256:  # many different wrenches in a long run: start the cache again
                self._fault_bytes.clear()
            cached = self._fault_bytes[key] = [_MarkerBytes(m) for m in _fault_markers(mark, key, self.frame_id)]
        label_pose = (*(mark.position + _LABEL_OFFSET), 0.0, 0.0, 0.0, 1.0)
        cached[0].append_to(body, stamp, mark_pose)
        cached[1].append_to(body, stamp, label_pose)


def _fault_ids(mark: FaultMark) -> tuple[tuple[str, int], tuple[str, int]]:
    """(namespace, id) of a fault mark's marker and of its label."""
    if mark.kind == "joint":
        return (FAULT_JOINTS_NAMESPACE, mark.index), (FAULT_LABELS_NAMESPACE, mark.index)
    return (FAULT_WRENCHES_NAMESPACE, mark.index), (FAULT_LABELS_NAMESPACE, _LABEL_ID_OFFSET + mark.index)


def _fault_markers(mark: FaultMark, key: tuple, frame_id: str) -> list[Marker]:
    """The marker and the label of a fault mark, poses left at the origin (written in per message)."""
    (ns, marker_id), (label_ns, label_id) = _fault_ids(mark)
    marker, label = Marker(), Marker()
    for item, item_ns, item_id in ((marker, ns, marker_id), (label, label_ns, label_id)):
        item.header.frame_id = frame_id
        item.ns, item.id, item.action = item_ns, item_id, Marker.ADD
    label.type, label.scale.z = Marker.TEXT_VIEW_FACING, LABEL_HEIGHT
    label.color = ColorRGBA(r=1.0, g=1.0, b=1.0, a=1.0)
    if mark.kind == "joint":
        marker.type = Marker.SPHERE
        marker.scale.x = marker.scale.y = marker.scale.z = JOINT_MARK_DIAMETER
        marker.color = ColorRGBA(r=1.0, g=0.8 * float(mark.strength), b=0.0, a=0.8)  # red at 0, amber near 1
        label.text = f"{mark.label} {mark.strength:.0%}"
    else:
        force, length = key[3], key[4]
        marker.type = Marker.ARROW  # no points: from the pose along its x axis, scale = length, width, height
        marker.scale.x, marker.scale.y, marker.scale.z = length, 0.05, 0.05
        marker.color = ColorRGBA(r=1.0, g=0.45, b=0.0, a=0.9)
        label.text = f"{mark.label} {force} N"
    return [marker, label]


def _rotation_from_x(direction: np.ndarray) -> tuple[float, float, float, float]:
    """Quaternion (x, y, z, w) turning the x axis onto ``direction`` (x itself for a zero vector)."""
    norm = float(np.linalg.norm(direction))
    if norm == 0.0:
        return 0.0, 0.0, 0.0, 1.0
    d = np.asarray(direction, dtype=float) / norm
    w = 1.0 + d[0]
    if w < 1e-9:  # opposite to x: half a turn about z
        return 0.0, 0.0, 1.0, 0.0
    q = np.array([0.0, -d[2], d[1], w])  # (x cross d, 1 + x.d), then normalised
    q /= np.linalg.norm(q)
    return float(q[0]), float(q[1]), float(q[2]), float(q[3])


def path_msg(
    positions: np.ndarray, quaternions: np.ndarray, start_time: float, dt: float, frame_id: str = FRAME_ID
) -> Path:
    """A predicted trajectory as a Path: ``positions [K, 3]`` (m), ``quaternions [K, 4]`` (w, x, y, z); pose k
    is stamped ``start_time + k * dt`` (s, the sim time it is predicted for), the path ``start_time``."""
    path = Path()
    path.header.frame_id = frame_id
    path.header.stamp = time_msg(start_time)
    poses = []
    for k, (position, quaternion) in enumerate(zip(positions, quaternions)):
        pose = PoseStamped()
        pose.header.frame_id = frame_id
        pose.header.stamp = time_msg(start_time + k * dt)
        point, orientation = pose.pose.position, pose.pose.orientation
        point.x, point.y, point.z = float(position[0]), float(position[1]), float(position[2])
        orientation.w, orientation.x = float(quaternion[0]), float(quaternion[1])
        orientation.y, orientation.z = float(quaternion[2]), float(quaternion[3])
        poses.append(pose)
    path.poses = poses
    return path
