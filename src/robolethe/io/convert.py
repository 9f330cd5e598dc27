"""ROS messages ↔ snapshot fields: one decoder per topic, and message builders for export.

Field layouts (an entity's fields never change, docs/ARCHITECTURE.md §Data model):

=======================  =====================================================================
message                  fields
=======================  =====================================================================
Image, CompressedImage   ``image``: uint8 HxWx3 RGB (rgb8, bgr8, rgba8, bgra8, colour JPEG/PNG),
                         uint8 HxW (mono8, 8UC1), uint16 HxW (16UC1, mono16, 16-bit PNG and
                         compressedDepth), float32 HxW (32FC1; NaN/inf become 0, "no reading")
JointState               ``positions`` float64[n]; ``velocities`` and ``efforts`` float64[n]
                         when the first message has them; joint names go to the entity's
                         metadata, not into every snapshot
PoseStamped, PoseWith-   ``layout = "full"``: ``position`` float64[3], ``orientation``
CovarianceStamped, TF    float64[4] (x, y, z, w); ``layout = "planar"``: ``pose`` float64[3]
pair                     (x, y, yaw) — the simulator's global pose
Odometry                 the pose fields above, plus ``linear`` and ``angular`` float64[3]
                         (full) or ``twist`` float64[3] (vx, vy, ω_z; planar); covariances
                         are not kept
unsupported (raw)        ``raw``: the CDR bytes as base64 text, ``nbytes``: int
=======================  =====================================================================
"""

from __future__ import annotations

import base64
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from robolethe.geometry import IDENTITY, Transform, compose, invert, quaternion_of_yaw
from robolethe.ids import MemoryID
from robolethe.io import sensors
from robolethe.io import types as T
from robolethe.io.sensors import Skip
from robolethe.io.topicmap import FramePair, Route, default_entity, tf_entity

__all__ = ["FrameTracker", "Skip", "TfEdges", "TopicDecoder"]


def stamp_ns(msg: Any) -> int:
    """A message's header stamp in integer ns (0 when it has none)."""
    header = getattr(msg, "header", None)
    if header is None:
        return 0
    stamp = header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def choose_time(source: str, stamp: int, receive_ns: int, max_skew_ns: int | None) -> int:
    """A snapshot's time: the header stamp or the bag's receive time, by ``source``.

    ``"auto"`` trusts a stamp that is set (> 0) and, with ``max_skew_ns``, no farther than
    that from the receive time; otherwise it takes the receive time.
    """
    if source == "receive":
        return receive_ns
    if source == "header":
        return stamp
    if stamp <= 0 or (max_skew_ns is not None and abs(stamp - receive_ns) > max_skew_ns):
        return receive_ns
    return stamp


def yaw_of(qx: float, qy: float, qz: float, qw: float) -> float:
    """Rotation about z of a unit quaternion (ROS order x, y, z, w), in rad."""
    return math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))


def pose_fields(position: Sequence[float], orientation: Sequence[float], layout: str
                ) -> dict[str, np.ndarray]:
    """Snapshot fields of a pose in ``layout`` (``"full"`` or ``"planar"``)."""
    if layout == "planar":
        return {"pose": np.array([position[0], position[1], yaw_of(*orientation)], np.float64)}
    return {"position": np.array(position, np.float64),
            "orientation": np.array(orientation, np.float64)}


def pose_of_fields(fields: dict[str, Any]) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Position (3) and orientation quaternion (x, y, z, w) from either pose layout.

    Raises:
        KeyError: the fields hold no pose.
    """
    if "pose" in fields:
        x, y, yaw = (float(v) for v in np.asarray(fields["pose"]).reshape(-1)[:3])
        return (x, y, 0.0), quaternion_of_yaw(yaw)
    pos = tuple(float(v) for v in np.asarray(fields["position"]).reshape(-1))
    quat = tuple(float(v) for v in np.asarray(fields["orientation"]).reshape(-1))
    return pos, quat


# --- decoding --------------------------------------------------------------------------------

_COLOUR = {"rgb8": (3, False), "bgr8": (3, True), "rgba8": (4, False), "bgra8": (4, True),
           "8UC3": (3, True)}  # OpenCV's 8UC3 is BGR by convention
_MONO8 = ("mono8", "8UC1")
_MONO16 = ("mono16", "16UC1")


def decode_image(msg: Any) -> np.ndarray:
    """Pixels of a sensor_msgs/Image as robolethe stores them (see the module table).

    Raises:
        Skip: unsupported encoding or a data size that does not match height × step.
    """
    h, w, step, enc = int(msg.height), int(msg.width), int(msg.step), str(msg.encoding)
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if h == 0 or w == 0:
        raise Skip("empty image")
    if data.size < h * step:
        raise Skip(f"image data has {data.size} bytes, expected {h}×{step}")
    per_pixel = (_COLOUR[enc][0] if enc in _COLOUR else 1 if enc in _MONO8
                 else 2 if enc in _MONO16 else 4 if enc == "32FC1" else None)
    if per_pixel is not None and step < w * per_pixel:
        raise Skip(f"image step {step} is smaller than width {w} × {per_pixel} bytes per pixel")
    rows = data[:h * step].reshape(h, step)
    if enc in _COLOUR:
        channels, bgr = _COLOUR[enc]
        px = rows[:, :w * channels].reshape(h, w, channels)[:, :, :3]
        return np.ascontiguousarray(px[:, :, ::-1] if bgr else px)
    if enc in _MONO8:
        return np.ascontiguousarray(rows[:, :w])
    if enc in _MONO16:
        dtype = ">u2" if msg.is_bigendian else "<u2"
        return rows[:, :w * 2].copy().view(dtype).reshape(h, w).astype(np.uint16)
    if enc == "32FC1":
        dtype = ">f4" if msg.is_bigendian else "<f4"
        depth = rows[:, :w * 4].copy().view(dtype).reshape(h, w).astype(np.float32)
        # Depth drivers write NaN/inf for "no reading"; the filters need finite numbers,
        # and 0 is what 16UC1 depth uses for the same thing.
        depth[~np.isfinite(depth)] = 0.0
        return depth
    raise Skip(f"image encoding {enc!r} is not supported (rgb8, bgr8, rgba8, bgra8, mono8, "
               "mono16, 16UC1, 32FC1)")


def decode_compressed(msg: Any) -> np.ndarray:
    """Pixels of a sensor_msgs/CompressedImage (JPEG/PNG, also compressedDepth PNG).

    Raises:
        Skip: the data does not decode.
    """
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    fmt = str(msg.format)
    if "compressedDepth" in fmt and data.size > 12:
        # image_transport's compressedDepth prefixes the PNG with a 12-byte config header.
        data = data[12:]
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise Skip(f"compressed image (format {fmt!r}) does not decode")
    if img.ndim == 3:
        if img.shape[2] == 4:
            img = img[:, :, :3]
        if img.shape[2] == 3:
            return np.ascontiguousarray(img[:, :, ::-1])
        return np.ascontiguousarray(img[:, :, 0])
    return img


def image_kind(image: np.ndarray) -> str:
    """``"rgb"``, ``"mono"`` or ``"depth"``: the core segment an image goes to by default."""
    if image.ndim == 3:
        return "rgb"
    return "mono" if image.dtype == np.uint8 else "depth"


def image_encoding(image: np.ndarray) -> str:
    """The sensor_msgs/Image encoding of a stored image."""
    if image.ndim == 3 and image.shape[2] == 3 and image.dtype == np.uint8:
        return "rgb8"
    if image.ndim == 3 and image.shape[2] == 4 and image.dtype == np.uint8:
        return "rgba8"
    if image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 1):
        if image.dtype == np.uint8:
            return "mono8"
        if image.dtype == np.uint16:
            return "16UC1"
        if image.dtype == np.float32:
            return "32FC1"
    raise ValueError(f"no sensor_msgs/Image encoding for {image.dtype} {image.shape}")


@dataclass
class TopicDecoder:
    """Turns one topic's messages into snapshot fields of one entity.

    Args:
        route: the topic's route from the map.
        max_skew_ns: with ``time = "auto"``, header stamps farther than this from the receive
            time are not trusted (``None``: any non-zero stamp is).

    Attributes:
        entity: the entity (known after the first image for default-named image topics).
        meta: what export needs to write the topic back: type, frame, encoding, joint names.
    """

    route: Route
    max_skew_ns: int | None = None
    entity: MemoryID | None = None
    meta: dict[str, Any] = field(default_factory=dict)
    # JointState state: the last message's names, their index into the entity's joint
    # order, and which of positions/velocities/efforts the entity has.
    _names: list[str] | None = field(default=None, init=False, repr=False)
    _index: np.ndarray | None = field(default=None, init=False, repr=False)
    _joint_fields: tuple[str, ...] = field(default=(), init=False, repr=False)
    # CameraInfo: the fields of the last calibration kept (kept on change).
    _last: dict[str, Any] | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        self.entity = self.route.entity
        self.meta = {"topic": self.route.topic, "msgtype": self.route.msgtype}
        if self.route.msgtype in (T.POSE_STAMPED, T.POSE_COV_STAMPED, T.ODOMETRY):
            self.meta["layout"] = self.route.layout

    def time(self, msg: Any, receive_ns: int) -> int:
        """The snapshot time of a message, by the route's ``time`` setting (ns)."""
        if self.route.raw or getattr(msg, "header", None) is None:
            return receive_ns  # no header (std_msgs scalars): the log time
        return choose_time(self.route.time, stamp_ns(msg), receive_ns, self.max_skew_ns)

    def fields(self, msg: Any) -> dict[str, Any]:
        """Snapshot fields of a deserialized message (raw routes: of its CDR bytes).

        Raises:
            Skip: the message does not fit the entity (reason given).
        """
        msgtype = self.route.msgtype
        if self.route.raw:
            raw = bytes(msg)
            return {"raw": base64.b64encode(raw).decode("ascii"), "nbytes": len(raw)}
        if msgtype == T.IMAGE or msgtype == T.COMPRESSED_IMAGE:
            image = decode_image(msg) if msgtype == T.IMAGE else decode_compressed(msg)
            if self.entity is None:
                self.entity = default_entity(self.route.topic, msgtype, image_kind(image))
            if "frame_id" not in self.meta:
                self.meta["frame_id"] = str(msg.header.frame_id)
                self.meta["encoding"] = (str(msg.encoding) if msgtype == T.IMAGE
                                         else image_encoding(image))
            return {"image": image}
        if msgtype == T.JOINT_STATE:
            return self._joints(msg)
        decode = sensors.DECODERS.get(msgtype)
        if decode is not None:
            frame = getattr(getattr(msg, "header", None), "frame_id", None)
            if frame is not None:
                self.meta.setdefault("frame_id", str(frame))
            decoded = decode(msg, self.meta)
            if msgtype == T.CAMERA_INFO:
                # kept on change: one snapshot per distinct calibration
                if self._last is not None and sensors.same_calibration(self._last, decoded):
                    raise Skip("same calibration as the last kept one (CameraInfo is kept on "
                               "change)")
                self._last = decoded
            return decoded
        if msgtype in (T.POSE_STAMPED, T.POSE_COV_STAMPED, T.ODOMETRY):
            pose = msg.pose if msgtype == T.POSE_STAMPED else msg.pose.pose
            p, q = pose.position, pose.orientation
            out: dict[str, Any] = pose_fields((p.x, p.y, p.z), (q.x, q.y, q.z, q.w),
                                              self.route.layout)
            self.meta.setdefault("frame_id", str(msg.header.frame_id))
            if msgtype == T.ODOMETRY:
                self.meta.setdefault("child_frame_id", str(msg.child_frame_id))
                lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
                if self.route.layout == "planar":
                    out["twist"] = np.array([lin.x, lin.y, ang.z], np.float64)
                else:
                    out["linear"] = np.array([lin.x, lin.y, lin.z], np.float64)
                    out["angular"] = np.array([ang.x, ang.y, ang.z], np.float64)
            return out
        raise Skip(f"message type {msgtype} is not supported")  # pragma: no cover

    def _joints(self, msg: Any) -> dict[str, Any]:
        if not self._joint_fields:
            self.prime_joint_fields(msg)
        names = list(msg.name)
        if names != self._names:
            self._index = self._reindex(names)
            self._names = names
        assert self._index is not None
        n = len(names)
        out: dict[str, Any] = {}
        for attr, key in (("position", "positions"), ("velocity", "velocities"),
                          ("effort", "efforts")):
            values = np.asarray(getattr(msg, attr), dtype=np.float64)
            if key not in self._joint_fields:
                continue
            if values.size != n:
                raise Skip(f"JointState lacks {attr} values (the entity's first message had "
                           "them)")
            out[key] = values[self._index]
        return out

    def _reindex(self, names: list[str]) -> np.ndarray:
        """Indices that put this message's joints into the entity's joint order."""
        wanted = self.route.joints
        if self._names is None:
            order = list(wanted) if wanted is not None else names
            if len(set(names)) != len(names):
                raise Skip("JointState names a joint twice")
            self.meta["joint_names"] = order
        else:
            order = self.meta["joint_names"]
        where = {name: i for i, name in enumerate(names)}
        missing = [j for j in order if j not in where]
        if missing:
            raise Skip(f"JointState lacks joint {missing[0]!r}" if wanted is not None else
                       "JointState publishes another joint set than the entity's first message "
                       f"({len(names)} joints, not {len(order)}); map the topic with `joints`")
        if wanted is None and len(names) != len(order):
            raise Skip("JointState publishes another joint set than the entity's first message; "
                       "map the topic with `joints`")
        index = np.array([where[j] for j in order], dtype=np.intp)
        return index

    def prime_joint_fields(self, msg: Any) -> None:
        """Fix which of positions/velocities/efforts the entity has, from its first message.

        Raises:
            Skip: the message has no positions for its joints.
        """
        if self._joint_fields:
            return
        n = len(msg.name)
        present = tuple(key for attr, key in (("position", "positions"),
                                              ("velocity", "velocities"),
                                              ("effort", "efforts"))
                        if n and len(getattr(msg, attr)) == n)
        if "positions" not in present:
            raise Skip("JointState has no positions for its joints")
        self._joint_fields = present


def transform_of(tr: Any) -> Transform:
    """A geometry_msgs/TransformStamped's transform as ``(translation, rotation xyzw)``."""
    t, r = tr.transform.translation, tr.transform.rotation
    return ((float(t.x), float(t.y), float(t.z)),
            (float(r.x), float(r.y), float(r.z), float(r.w)))


def is_static_topic(topic: str) -> bool:
    """Whether a TF topic carries static transforms (``/tf_static``, ``/ns/tf_static``)."""
    return topic.rstrip("/").endswith("tf_static")


class TfEdges:
    """The TF tree as entities: every transform of a TFMessage becomes a snapshot of its
    parent → child pair (``RobotState/TF/<parent>/<child>``, or ``RobotState/TFStatic/…`` on
    ``/tf_static``, where a transform is kept once and again only when it changes).

    Attributes:
        meta: per entity, what export needs (exact frame names, topic, static or not).
    """

    def __init__(self) -> None:
        self.meta: dict[MemoryID, dict[str, Any]] = {}
        self._static: dict[MemoryID, Transform] = {}

    def update(self, msg: Any, topic: str) -> list[tuple[MemoryID, Any, dict[str, Any], int]]:
        """``(entity, transform message, fields, position in the message)`` of each transform
        to keep of one TFMessage. A static transform equal to the one kept before makes
        nothing.
        """
        static = is_static_topic(topic)
        out = []
        for index, tr in enumerate(msg.transforms):
            parent = str(tr.header.frame_id)
            child = str(tr.child_frame_id)
            eid = tf_entity(parent, child, static)
            value = transform_of(tr)
            if static:
                if self._static.get(eid) == value:
                    continue
                self._static[eid] = value
            if eid not in self.meta:
                self.meta[eid] = {"topic": topic, "msgtype": T.TF_MESSAGE, "tree": True,
                                  "parent": parent, "child": child, "static": static}
            out.append((eid, tr, {"translation": np.array(value[0], np.float64),
                                  "rotation": np.array(value[1], np.float64)}, index))
        return out


class FrameTracker:
    """Composes TF transforms into the poses of named frame pairs.

    Each edge of the TF tree keeps its newest transform; a frame pair's pose is recomposed
    whenever a message updates an edge on the path between its two frames. The quaternion
    products are transforms3d's (:mod:`robolethe.geometry`).

    Args:
        pairs: the frame pairs of the map.
        layout: the map's default pose layout.
    """

    def __init__(self, pairs: Sequence[FramePair], layout: str) -> None:
        self.pairs = list(pairs)
        self.layouts = {p.entity: p.layout or layout for p in self.pairs}
        self.topics = {t for p in self.pairs for t in p.topics}
        # child frame -> (parent frame, parent → child transform)
        self._edges: dict[str, tuple[str, Transform]] = {}

    def update(self, msg: Any, topic: str) -> list[tuple[FramePair, int, dict[str, Any]]]:
        """Feed one TFMessage; return ``(pair, header stamp ns, fields)`` for updated pairs."""
        changed: dict[str, int] = {}
        for tr in msg.transforms:
            child = str(tr.child_frame_id).strip("/")
            parent = str(tr.header.frame_id).strip("/")
            self._edges[child] = (parent, transform_of(tr))
            changed[child] = max(changed.get(child, 0), stamp_ns(tr))
        out = []
        for pair in self.pairs:
            if topic not in pair.topics:
                continue
            up_child, up_parent = self._chain(pair.child), self._chain(pair.parent)
            if up_child is None or up_parent is None:
                continue
            on_path = [c for c in up_child[0] + up_parent[0] if c in changed]
            if not on_path or up_child[1] != up_parent[1]:
                continue
            pos, quat = compose(invert(up_parent[2]), up_child[2])
            stamp = max(changed[c] for c in on_path)
            out.append((pair, stamp, pose_fields(pos, quat, self.layouts[pair.entity])))
        return out

    def _chain(self, frame: str) -> tuple[list[str], str, Transform] | None:
        """Frames walked up from ``frame``, the root reached, and root → frame transform."""
        walked: list[str] = []
        acc = IDENTITY
        current = frame
        while current in self._edges:
            if len(walked) > 256 or current in walked:
                return None  # a cycle: not a tree
            walked.append(current)
            parent, edge = self._edges[current]
            acc = compose(edge, acc)  # parent → current, then current → frame
            current = parent
        return walked, current, acc


# --- building messages (export) -------------------------------------------------------------


def header(store: Any, time_ns: int, frame_id: str, seq: int = 0) -> Any:
    """A std_msgs/Header for ``store`` (ROS 1 headers also carry ``seq``)."""
    return sensors.header(store, time_ns, frame_id, seq)


def image_msg(store: Any, time_ns: int, frame_id: str, image: np.ndarray,
              encoding: str | None = None) -> Any:
    """A sensor_msgs/Image of a stored image (``encoding`` bgr8 swaps the channels back)."""
    enc = encoding if encoding in ("rgb8", "bgr8", "mono8", "16UC1", "mono16", "32FC1") else None
    enc = enc or image_encoding(image)
    px = image
    if px.ndim == 3 and px.shape[2] == 1:
        px = px[:, :, 0]
    if enc == "bgr8" and px.ndim == 3:
        px = px[:, :, ::-1]
    elif enc == "bgr8":
        enc = image_encoding(px)
    px = np.ascontiguousarray(px)
    if px.dtype.byteorder == ">":
        px = px.astype(px.dtype.newbyteorder("<"))
    h, w = px.shape[:2]
    data = px.view(np.uint8).reshape(-1)
    return store.types[T.IMAGE](header=header(store, time_ns, frame_id), height=h, width=w,
                                encoding=enc, is_bigendian=0, step=data.size // h, data=data)


def joint_state_msg(store: Any, time_ns: int, names: Sequence[str], fields: dict[str, Any]
                    ) -> Any:
    """A sensor_msgs/JointState of stored joint fields."""
    empty = np.zeros(0, np.float64)

    def arr(key: str) -> np.ndarray:
        value = fields.get(key)
        return empty if value is None else np.asarray(value, np.float64).reshape(-1)

    return store.types[T.JOINT_STATE](header=header(store, time_ns, ""), name=list(names),
                                      position=arr("positions"), velocity=arr("velocities"),
                                      effort=arr("efforts"))


def _pose(store: Any, fields: dict[str, Any]) -> Any:
    (x, y, z), (qx, qy, qz, qw) = pose_of_fields(fields)
    types = store.types
    return types["geometry_msgs/msg/Pose"](
        position=types["geometry_msgs/msg/Point"](x=x, y=y, z=z),
        orientation=types["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw))


def pose_stamped_msg(store: Any, time_ns: int, frame_id: str, fields: dict[str, Any]) -> Any:
    """A geometry_msgs/PoseStamped of stored pose fields (either layout)."""
    return store.types[T.POSE_STAMPED](header=header(store, time_ns, frame_id),
                                       pose=_pose(store, fields))


def odometry_msg(store: Any, time_ns: int, frame_id: str, child_frame_id: str,
                 fields: dict[str, Any]) -> Any:
    """A nav_msgs/Odometry of stored pose and twist fields (either layout)."""
    types = store.types
    vec = types["geometry_msgs/msg/Vector3"]
    if "twist" in fields:
        vx, vy, wz = (float(v) for v in fields["twist"])
        lin, ang = vec(x=vx, y=vy, z=0.0), vec(x=0.0, y=0.0, z=wz)
    else:
        lin = vec(*(float(v) for v in fields.get("linear", (0.0, 0.0, 0.0))))
        ang = vec(*(float(v) for v in fields.get("angular", (0.0, 0.0, 0.0))))
    cov = np.zeros(36, np.float64)
    return types[T.ODOMETRY](
        header=header(store, time_ns, frame_id), child_frame_id=child_frame_id,
        pose=types["geometry_msgs/msg/PoseWithCovariance"](pose=_pose(store, fields),
                                                            covariance=cov),
        twist=types["geometry_msgs/msg/TwistWithCovariance"](
            twist=types["geometry_msgs/msg/Twist"](linear=lin, angular=ang), covariance=cov))


def tf_msg(store: Any, time_ns: int, parent: str, child: str, fields: dict[str, Any]) -> Any:
    """A tf2_msgs/TFMessage with the one transform parent → child of stored pose fields."""
    (x, y, z), (qx, qy, qz, qw) = pose_of_fields(fields)
    types = store.types
    transform = types["geometry_msgs/msg/Transform"](
        translation=types["geometry_msgs/msg/Vector3"](x=x, y=y, z=z),
        rotation=types["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw))
    stamped = types["geometry_msgs/msg/TransformStamped"](
        header=header(store, time_ns, parent), child_frame_id=child, transform=transform)
    return types[T.TF_MESSAGE](transforms=[stamped])


def string_msg(store: Any, text: str) -> Any:
    """A std_msgs/String."""
    return store.types[T.STRING](data=text)
