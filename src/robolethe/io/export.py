"""Export: the snapshots an LTM kept, as a bag that standard ROS tools and Foxglove open.

Each entity becomes one topic of a standard message type. Entities that came from a bag go
back to their topic and type (ingest recorded them, see :mod:`robolethe.io.meta`); others
are typed by their fields:

======================================  ==============================================
fields                                  message, topic ``/<provider>/<entity>``
======================================  ==============================================
``image`` (uint8 HxWx3, HxW; uint16 or  sensor_msgs/Image (rgb8, mono8, 16UC1, 32FC1),
float32 HxW)                            frame = the episode's camera link, else the
                                        provider name
``positions`` [+ ``velocities``,        sensor_msgs/JointState; names from the
``efforts``]                            episode's ``episode.json`` (``joint_names``) or
                                        ingest, else ``joint_0`` …
``pose`` [x, y, yaw]                    geometry_msgs/PoseStamped in ``map``, and TF
                                        ``map`` → ``base_footprint`` (the robot in
                                        Foxglove's 3D panel)
``position`` + ``orientation``          geometry_msgs/PoseStamped (with ``linear`` and
                                        ``angular``: nav_msgs/Odometry)
======================================  ==============================================

Snapshots whose image was decoded from a latent (``keep_raw = false`` in the policy, or the
storage tiers' ``latent_after``) are written to ``<topic>/reconstructed``, never mixed with
recorded frames. Frames stored lossy by the storage tiers are written as
sensor_msgs/CompressedImage with their stored JPEG/WebP bytes on ``<topic>/compressed``; a
CompressedImage topic is written back with the bytes it was ingested as. The bag also carries
the topic map that ingests it back into the same entities and fields, as a std_msgs/String
on ``/robolethe/map``.

The other stream types (LaserScan, PointCloud2, CameraInfo, Imu, NavSatFix, vision_msgs
detections, DiagnosticArray, std_msgs scalars: docs/guide/streams.md) go back to their topic
and type from their fields. Each message gets its header stamp, frame, sequence number and log
time as recorded (the snapshot's ``ros`` field; without one, the snapshot time and the
topic's frame, and sequence numbers 1, 2, … per topic). The TF tree ingest kept
(``RobotState/TF/…``, ``RobotState/TFStatic/…``) is written as ``tf2_msgs/TFMessage`` on
``/tf`` and ``/tf_static`` (latched), each message with the transforms it held; a frame pair
composed from that tree is then not written to ``/tf`` again. A CameraInfo topic is written
beside its camera's images (same provider or same frame): one message per exported image,
with the image's stamp and log time, of the calibration in force then.

An episode folder (``raw.ltm`` + ``episode.json``, as the simulator writes them) exports
the same way; this is how an episode is opened in Foxglove or ``ros2 bag``.
"""

from __future__ import annotations

import base64
import bisect
import heapq
import json
import os
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, cast

import cv2
import numpy as np
from rosbags.interfaces import Connection
from tqdm import tqdm

from robolethe.episode import EPISODE_JSON, RAW_LTM
from robolethe.errors import RoboletheError
from robolethe.ids import MemoryID
from robolethe.io import convert as C
from robolethe.io import sensors
from robolethe.io import types as T
from robolethe.io.atomic import refuse_overlap
from robolethe.io.errors import BagError
from robolethe.io.meta import read_topic_meta
from robolethe.io.stream import ROS_FIELD, ros_info
from robolethe.io.topicmap import EMBEDDED_MAP_TOPIC, FramePair, TopicMap, TopicRule
from robolethe.io.writer import BagWriter
from robolethe.recall import open_ltm
from robolethe.snapshot import FieldSpec, Snapshot
from robolethe.store import SQLiteReader

#: The TF child frame of an exported planar global pose.
BASE_FRAME = "base_footprint"


@dataclass
class ExportReport:
    """What an export wrote.

    Attributes:
        out: the bag written.
        topics: topic → (entity, message type, messages written).
        reconstructed: messages written to ``…/reconstructed`` topics.
        compressed: lossy frames of Image topics written to ``…/compressed`` topics.
        skipped: entity → why it was not exported.
        messages: messages written in all; ``bytes``: their serialized bytes.
        seconds: wall time.
    """

    out: Path
    topics: dict[str, tuple[str, str, int]] = field(default_factory=dict)
    reconstructed: int = 0
    compressed: int = 0
    skipped: dict[str, str] = field(default_factory=dict)
    messages: int = 0
    bytes: int = 0
    seconds: float = 0.0

    def summary(self) -> str:
        lines = [f"{self.out}: {self.messages} messages ({self.bytes / 1e6:.1f} MB) in "
                 f"{self.seconds:.1f} s"]
        for topic, (entity, msgtype, n) in sorted(self.topics.items()):
            lines.append(f"  {topic} [{msgtype}] ← {entity}: {n}")
        if self.reconstructed:
            lines.append(f"  ({self.reconstructed} reconstructed images on …/reconstructed)")
        if self.compressed:
            lines.append(f"  ({self.compressed} lossy images as CompressedImage on …/compressed)")
        for entity, why in sorted(self.skipped.items()):
            lines.append(f"  {entity}: not exported: {why}")
        return "\n".join(lines)


@dataclass
class _Plan:
    """How one entity is written."""

    entity: MemoryID
    topic: str
    msgtype: str
    build: Callable[[Any, Snapshot], Any]  # (typestore, snapshot) -> message
    rule: TopicRule | FramePair | None
    raw: dict[str, Any] | None = None
    extra: list[tuple[str, str, Callable[[Any, Snapshot], Any]]] = field(default_factory=list)
    #: An image topic's TF frame (its stored JPEG/PNG/WebP bytes are written unchanged).
    frame: str | None = None
    #: The topic's recorded frame (the header's ``frame_id`` unless ``ros`` says otherwise).
    head_frame: str = ""
    #: ``"tree"``: a TF tree edge (grouped into TFMessages); ``"info"``: a CameraInfo topic.
    kind: str = ""
    meta: dict[str, Any] = field(default_factory=dict)
    #: For an image plan: the CameraInfo plans written beside each of its messages.
    infos: list[_Plan] = field(default_factory=list)


def resolve_source(source: str | os.PathLike[str]) -> tuple[Path, dict[str, Any]]:
    """The LTM of an export source and the episode's ``episode.json`` (empty for an LTM).

    Raises:
        BagError: nothing there, or a folder that is not an episode.
    """
    path = Path(source)
    if path.is_dir():
        ltm = path / RAW_LTM
        if not ltm.is_file():
            raise BagError(f"{path}: a folder, but not an episode (it has no {RAW_LTM})")
        info: dict[str, Any] = {}
        meta = path / EPISODE_JSON
        if meta.is_file():
            try:
                loaded = json.loads(meta.read_text(encoding="utf-8"))
            except (OSError, ValueError) as err:
                raise BagError(f"{meta}: not readable JSON: {err}") from err
            info = loaded if isinstance(loaded, dict) else {}
        return ltm, info
    if not path.exists():
        raise BagError(f"{path}: no such LTM or episode folder")
    return path, {}


def episode_joint_names(info: dict[str, Any]) -> list[str] | None:
    """Joint names from an episode's ``episode.json`` (``joint_names``, top level or one down)."""
    candidates = [info.get("joint_names")] + [v.get("joint_names") for v in info.values()
                                              if isinstance(v, dict)]
    for names in candidates:
        if isinstance(names, list) and names and all(isinstance(n, str) for n in names):
            return names
    return None


def episode_camera_frame(info: dict[str, Any]) -> str | None:
    """The camera's TF frame from an episode's ``episode.json`` (``camera.link``), if any."""
    camera = info.get("camera")
    link = camera.get("link") if isinstance(camera, dict) else None
    return link if isinstance(link, str) and link else None


def export(source: str | os.PathLike[str], out: str | os.PathLike[str], *,
           entities: Sequence[str] | None = None, joint_names: Sequence[str] | None = None,
           tf: bool = True, storage: str = "mcap", overwrite: bool = False,
           progress: bool = False) -> ExportReport:
    """Write every stored snapshot of an LTM (or episode folder) as a bag.

    Args:
        source: an LTM file, or an episode folder holding ``raw.ltm`` and ``episode.json``.
        out: the bag: ``.mcap`` (one ROS 2 MCAP file), ``.bag`` (ROS 1), ``.db3``, or a folder
            name (ROS 2 bag folder, ``storage`` MCAP or SQLite3).
        entities: export only these entities (ID text or prefixes such as ``Vision``).
        joint_names: joint names for JointState when neither ingest nor the episode has them.
        tf: also publish planar global poses as TF ``map`` → ``base_footprint``.
        storage: storage of a ROS 2 bag folder.
        overwrite: replace an existing ``out``.
        progress: show a progress bar.

    Returns:
        What was written.

    Raises:
        BagError: the source or output is unusable; no output is left behind then.
    """
    refuse_overlap(out, [source])
    report = ExportReport(Path(out))
    start = time.perf_counter()
    with BagWriter(out, storage=storage, overwrite=overwrite) as writer:
        write_into(writer, source, report, entities=entities, joint_names=joint_names, tf=tf,
                   progress=progress)
        report.messages, report.bytes = writer.messages, writer.bytes
    report.seconds = time.perf_counter() - start
    return report


def write_into(writer: Any, source: str | os.PathLike[str], report: ExportReport, *,
               entities: Sequence[str] | None = None, joint_names: Sequence[str] | None = None,
               tf: bool = True, progress: bool = False) -> None:
    """Write every stored snapshot of an LTM (or episode folder) as messages into
    ``writer``: a :class:`~robolethe.io.writer.BagWriter`, or anything with its
    ``typestore``, ``path``, ``add_topic``, ``add_defined``, ``write`` and ``write_msg``
    (``robolethe play`` publishes through one). Messages come in time order across topics.

    Raises:
        BagError: the source is unusable or holds nothing to write.
    """
    ltm_path, info = resolve_source(source)
    names = list(joint_names) if joint_names is not None else episode_joint_names(info)
    camera_frame = episode_camera_frame(info)
    try:
        store = open_ltm(ltm_path)
    except RoboletheError as err:
        raise BagError(f"cannot export {source}: {err}") from err
    with store:
        topic_meta = read_topic_meta(ltm_path)
        wanted = [MemoryID.parse(e) for e in entities] if entities else None
        plans: list[_Plan] = []
        used_topics: set[str] = {EMBEDDED_MAP_TOPIC}
        for eid in store.entities():
            if wanted is not None and not any(w.contains(eid) for w in wanted):
                continue
            if store.count(eid) == 0:
                report.skipped[str(eid)] = "no stored snapshot"
                continue
            schema = store.schema(eid)
            try:
                plan = _plan(eid, schema, topic_meta.get(str(eid)), names, tf,
                             used_topics, camera_frame)
            except _NoPlan as why:
                report.skipped[str(eid)] = str(why)
                continue
            if ROS_FIELD not in schema:  # ingested back without one, as it is here
                plan.meta = {**plan.meta, "ros": False}
                if isinstance(plan.rule, TopicRule):
                    plan.rule = replace(plan.rule, ros=False)
            plans.append(plan)
        plans = _pair_up(plans, report)
        if not plans:
            raise BagError(f"{source}: nothing to export"
                           + (f" ({'; '.join(f'{k}: {v}' for k, v in report.skipped.items())})"
                              if report.skipped else ""))
        written = [p for p in plans if p.kind != "beside"]
        total = sum(store.count(p.entity) for p in written)
        first = min(store.info(p.entity).first_ns or 0 for p in plans)
        _write(writer, store, plans, first, total, report, progress)


class _NoPlan(Exception):
    """This entity has no standard message type."""


def _topic_of(eid: MemoryID, used: set[str]) -> str:
    topic = f"/{eid.provider_segment}/{eid.entity}"
    if topic in used:
        topic = "/" + str(eid)
    used.add(topic)
    return topic


def _data(snap: Snapshot) -> dict[str, Any]:
    """The fields of a snapshot read with its data (export reads ``with_data=True``)."""
    assert snap.fields is not None, f"{snap.snapshot_id} was read without data"
    return snap.fields


def _plan(eid: MemoryID, schema: dict[str, FieldSpec], meta: dict[str, Any] | None,
          joint_names: list[str] | None, tf: bool, used: set[str],
          camera_frame: str | None = None) -> _Plan:
    """Decide topic, type and message builder of one entity."""
    meta = meta or {}
    msgtype = meta.get("msgtype")
    if meta.get("raw"):
        topic = meta.get("topic") or _topic_of(eid, used)
        used.add(topic)
        # Ingest records the type of every topic (io.stream); the JSON is untyped.
        raw_type = cast(str, msgtype)
        return _Plan(eid, topic, raw_type, lambda s, snap: None,
                     TopicRule(topic, eid, raw_type), raw=meta)
    if msgtype == T.TF_MESSAGE and meta.get("tree"):
        topic = meta.get("topic") or ("/tf_static" if meta.get("static") else "/tf")
        used.add(topic)
        return _Plan(eid, topic, T.TF_MESSAGE, lambda s, snap: None, None, kind="tree",
                     meta=meta, head_frame=str(meta["parent"]))
    if msgtype in sensors.DECODERS:
        topic = meta.get("topic")
        if topic in used:
            topic = None
        topic = topic or _topic_of(eid, used)
        used.add(topic)
        sensor_type: str = msgtype
        sensor_frame = str(meta.get("frame_id", ""))
        return _Plan(eid, topic, sensor_type,
                     lambda s, snap: sensors.build(s, sensor_type,
                                                   _recorded_header(s, snap, sensor_frame),
                                                   _data(snap), meta),
                     TopicRule(topic, eid, sensor_type, ros=ROS_FIELD in schema),
                     kind="info" if msgtype == T.CAMERA_INFO else "", meta=meta,
                     head_frame=str(meta.get("frame_id", "")))
    if msgtype == T.TF_MESSAGE:
        parent, child = meta["parent"], meta["child"]
        used.add("/tf")  # no second TF source from a planar pose
        return _Plan(eid, "/tf", T.TF_MESSAGE,
                     lambda s, snap: C.tf_msg(s, snap.time_ns, parent, child, _data(snap)),
                     FramePair(parent, child, eid, meta.get("layout"), ("/tf",)))
    topic = meta.get("topic")
    if topic in used:
        topic = None
    topic = topic or _topic_of(eid, used)
    used.add(topic)
    frame = meta.get("frame_id")
    layout = "planar" if "pose" in schema else "full"
    # What was ingested as an image exports as one whatever its size (is_image, PNG storage,
    # needs 8-pixel sides); without the bag's type, a pixel array PNG would store, or depth.
    has_image = "image" in schema and (schema["image"].is_image or (
        schema["image"].kind == "array" and schema["image"].dtype == "<f4"
        and len(schema["image"].shape) == 2) or (
        msgtype in (T.IMAGE, T.COMPRESSED_IMAGE) and schema["image"].is_pixels))
    if has_image and (msgtype in (None, T.IMAGE, T.COMPRESSED_IMAGE)):
        image_frame: str = (frame if frame is not None
                            else (camera_frame or eid.provider_segment or ""))
        if msgtype == T.COMPRESSED_IMAGE:
            return _Plan(eid, topic, T.COMPRESSED_IMAGE,
                         lambda s, snap: _compressed_msg(s, snap.time_ns, image_frame,
                                                         snap["image"]),
                         TopicRule(topic, eid, T.COMPRESSED_IMAGE), frame=image_frame)
        encoding = meta.get("encoding")
        return _Plan(eid, topic, T.IMAGE,
                     lambda s, snap: C.image_msg(s, snap.time_ns, image_frame, snap["image"],
                                                 encoding),
                     TopicRule(topic, eid, T.IMAGE), frame=image_frame)
    if "positions" in schema and (msgtype in (None, T.JOINT_STATE)):
        n = schema["positions"].shape[0] if schema["positions"].shape else 1
        names = meta.get("joint_names") or joint_names
        if names is None or len(names) != n:
            names = [f"joint_{i}" for i in range(n)]
        joints = list(names)
        return _Plan(eid, topic, T.JOINT_STATE,
                     lambda s, snap: C.joint_state_msg(s, snap.time_ns, joints, _data(snap)),
                     TopicRule(topic, eid, T.JOINT_STATE))
    has_pose = ("pose" in schema and schema["pose"].shape == (3,)) or (
        "position" in schema and "orientation" in schema
        and schema["position"].shape == (3,) and schema["orientation"].shape == (4,))
    if has_pose:
        odom = msgtype == T.ODOMETRY or (msgtype is None and (
            "twist" in schema or ("linear" in schema and "angular" in schema)))
        frame = frame if frame is not None else ("odom" if odom else "map")
        if odom:
            child = meta.get("child_frame_id") or BASE_FRAME
            return _Plan(eid, topic, T.ODOMETRY,
                         lambda s, snap: C.odometry_msg(s, snap.time_ns, frame, child,
                                                        _data(snap)),
                         TopicRule(topic, eid, T.ODOMETRY, layout=layout))
        msg_t = T.POSE_COV_STAMPED if msgtype == T.POSE_COV_STAMPED else T.POSE_STAMPED
        build = (_pose_cov_msg if msg_t == T.POSE_COV_STAMPED else C.pose_stamped_msg)
        plan = _Plan(eid, topic, msg_t, lambda s, snap: build(s, snap.time_ns, frame, _data(snap)),
                     TopicRule(topic, eid, msg_t, layout=layout))
        if tf and msgtype is None and layout == "planar" and "/tf" not in used:
            used.add("/tf")
            plan.extra.append(("/tf", T.TF_MESSAGE, lambda s, snap: C.tf_msg(
                s, snap.time_ns, frame, BASE_FRAME, _data(snap))))
        return plan
    fields = ", ".join(f"{k}: {v.describe()}" for k, v in schema.items())
    raise _NoPlan(f"no standard message type fits its fields ({fields})")


def _recorded_header(store: Any, snap: Snapshot, frame: str) -> Any:
    """The header a snapshot's message was recorded with (stamp and frame from ``ros``)."""
    info = ros_info(_data(snap))
    return C.header(store, int(info.get("stamp", snap.time_ns)), str(info.get("frame", frame)))


def _pose_cov_msg(store: Any, time_ns: int, frame: str, fields: dict[str, Any]) -> Any:
    stamped = C.pose_stamped_msg(store, time_ns, frame, fields)
    types = store.types
    return types[T.POSE_COV_STAMPED](
        header=stamped.header,
        pose=types["geometry_msgs/msg/PoseWithCovariance"](pose=stamped.pose,
                                                            covariance=np.zeros(36)))


def _compressed_msg(store: Any, time_ns: int, frame: str, image: np.ndarray) -> Any:
    """A lossless PNG CompressedImage of a stored image."""
    px = image[:, :, ::-1] if image.ndim == 3 else image
    ok, png = cv2.imencode(".png", np.ascontiguousarray(px))
    if not ok:  # pragma: no cover - OpenCV encodes every uint8/uint16 image as PNG
        raise BagError(f"cannot encode a {image.dtype} {image.shape} image as PNG")
    return store.types[T.COMPRESSED_IMAGE](header=C.header(store, time_ns, frame),
                                           format="png", data=png.reshape(-1))


def _pair_up(plans: list[_Plan], report: ExportReport) -> list[_Plan]:
    """Tie CameraInfo topics to their images and frame pairs to the TF tree.

    A CameraInfo plan goes beside every image plan of the same camera (same provider
    segment, or same frame); a frame pair composed from a TF tree that is exported too is
    not written (the tree is), though its rule stays in the embedded map.
    """
    images = [p for p in plans if p.msgtype in (T.IMAGE, T.COMPRESSED_IMAGE)]
    for info in (p for p in plans if p.kind == "info"):
        cams = [p for p in images if p.entity.provider_segment == info.entity.provider_segment]
        cams = cams or [p for p in images if info.head_frame and p.frame == info.head_frame]
        for cam in cams:
            cam.infos.append(info)
        if cams:
            info.kind = "beside"
    if any(p.kind == "tree" for p in plans):
        for p in plans:
            if isinstance(p.rule, FramePair) and p.kind == "":
                p.kind = "composed"
                p.rule = replace(p.rule, topics=("/tf", "/tf_static"))
                report.skipped[str(p.entity)] = ("composed from the TF tree, which is written "
                                                 "whole on /tf and /tf_static")
    return plans


def _snapshots(store: SQLiteReader, plan: _Plan
               ) -> Iterator[tuple[int, int, _Plan, Snapshot, dict[str, Any]]]:
    """An entity's snapshots by log time (as recorded, else the snapshot time), each with
    its parsed ``ros`` field."""
    for i, snap in enumerate(store.iter_forward(plan.entity, with_data=True, page=32)):
        info = ros_info(_data(snap))
        yield int(info.get("log", snap.time_ns)), i, plan, snap, info


class _Calibrations:
    """A CameraInfo entity's kept calibrations; the one in force at a time."""

    def __init__(self, store: SQLiteReader, plan: _Plan) -> None:
        self.plan = plan
        self.snaps = list(store.iter_forward(plan.entity, with_data=True, page=32))
        self.times = [s.time_ns for s in self.snaps]

    def at(self, time_ns: int) -> Snapshot:
        i = bisect.bisect_right(self.times, time_ns) - 1
        return self.snaps[max(i, 0)]


def _write(writer: Any, store: SQLiteReader, plans: list[_Plan], first_ns: int,
           total: int, report: ExportReport, progress: bool) -> None:
    conns: dict[tuple[str, str], Connection] = {}
    counts: dict[tuple[str, str], int] = {}
    sequenced = isinstance(writer, BagWriter)

    def conn_for(topic: str, msgtype: str, raw: dict[str, Any] | None = None) -> Connection:
        key = (topic, msgtype)
        if key not in conns:
            if raw is not None:
                conns[key] = writer.add_defined(topic, msgtype, raw["msgdef"], raw["rihs01"])
            else:
                latched = msgtype == T.TF_MESSAGE and C.is_static_topic(topic)
                conns[key] = writer.add_topic(topic, msgtype, latching=latched)
        return conns[key]

    def emit(topic: str, msgtype: str, log_ns: int, message: Any, seq: int | None) -> None:
        """Write one message; ``seq`` as recorded (None: 1, 2, … per topic)."""
        key = (topic, msgtype)
        counts[key] = counts.get(key, 0) + 1
        number = counts[key] if seq is None else seq
        head = getattr(message, "header", None)
        if head is not None and hasattr(head, "seq"):
            head.seq = number & 0xFFFFFFFF
        conn = conn_for(topic, msgtype)
        if sequenced:
            writer.write_msg(conn, log_ns, message, sequence=number)
        else:
            writer.write_msg(conn, log_ns, message)

    def restamp(message: Any, plan: _Plan, snap: Snapshot, info: dict[str, Any]) -> None:
        """The recorded header stamp and frame on a built message."""
        head = getattr(message, "header", None)
        if head is None:
            return
        frame = info.get("frame", plan.head_frame or str(head.frame_id))
        message.header = C.header(writer.typestore, int(info.get("stamp", snap.time_ns)),
                                  str(frame))

    calibrations = {id(p): _Calibrations(store, p) for p in plans if p.kind == "beside"}
    tmap = TopicMap(topics=tuple(r for p in plans if isinstance(p.rule, TopicRule)
                                 for r in _with_reconstructed(p.rule)) + _tree_rules(plans),
                    frames=tuple(p.rule for p in plans if isinstance(p.rule, FramePair)),
                    defaults=False, time="header", origin="embedded")
    map_conn = writer.add_topic(EMBEDDED_MAP_TOPIC, T.STRING, latching=True)
    writer.write_msg(map_conn, first_ns, C.string_msg(writer.typestore, tmap.to_toml()))
    streams = [_snapshots(store, p) for p in plans if p.kind not in ("beside", "composed")]
    # TF tree edges waiting to be written as one TFMessage:
    # topic -> (log ns, seq, [(position in the message, transform)])
    pending: dict[str, tuple[int, int | None, list[tuple[int, Any]]]] = {}

    def flush(before: int | None, only: str | None = None) -> None:
        """Write the pending TFMessages logged before ``before`` (None: all; or of one topic)."""
        for topic in [t for t, (log, _, _) in pending.items()
                      if (before is None or log < before) and (only is None or t == only)]:
            log, seq, transforms = pending.pop(topic)
            ordered = [tr for _, tr in sorted(transforms, key=lambda x: x[0])]
            emit(topic, T.TF_MESSAGE, log,
                 writer.typestore.types[T.TF_MESSAGE](transforms=ordered), seq)
            _count(report, topic, "the TF tree", T.TF_MESSAGE)

    with tqdm(total=total, unit="msg", unit_scale=True, disable=not progress,
              desc=writer.path.name, leave=False) as bar:
        for log_ns, _, plan, snap, info in heapq.merge(*streams, key=lambda x: (x[0], x[1])):
            bar.update()
            flush(log_ns)
            # As recorded: a snapshot from a bag (it has `ros`) without `seq` had 0; one
            # that never was in a bag (a simulator's) is numbered 1, 2, … per topic.
            seq = info.get("seq", 0 if ROS_FIELD in _data(snap) else None)
            if plan.raw is not None:
                conn = conn_for(plan.topic, plan.msgtype, plan.raw)
                writer.write(conn, log_ns, base64.b64decode(snap["raw"]))
                _count(report, plan.topic, plan.entity, plan.msgtype)
                continue
            if plan.kind == "tree":
                tr = (int(info.get("index", 0)),
                      _transform_msg(writer.typestore, plan, snap, info))
                group = pending.get(plan.topic)
                if group is not None and group[0] == log_ns:
                    group[2].append(tr)
                else:
                    flush(None, plan.topic)
                    pending[plan.topic] = (log_ns, seq, [tr])
                continue
            topic, msgtype = plan.topic, plan.msgtype
            stored = _stored_image(store, plan, snap)
            if snap.reconstructed:
                topic = plan.topic.rstrip("/") + "/reconstructed"
                report.reconstructed += 1
            elif stored is not None and plan.msgtype == T.IMAGE:
                # A lossy frame of an Image topic: its compressed bytes, image_transport's
                # way (CompressedImage on <topic>/compressed), not decoded and re-encoded.
                topic, msgtype = plan.topic.rstrip("/") + "/compressed", T.COMPRESSED_IMAGE
                report.compressed += 1
            if stored is not None and not snap.reconstructed:
                message = _stored_msg(writer.typestore, snap.time_ns, plan.frame or "", stored)
            else:
                message = plan.build(writer.typestore, snap)
            restamp(message, plan, snap, info)
            emit(topic, msgtype, log_ns, message, seq)
            _count(report, topic, plan.entity, msgtype)
            for extra_topic, extra_type, build in plan.extra:
                emit(extra_topic, extra_type, log_ns, build(writer.typestore, snap), seq)
                _count(report, extra_topic, plan.entity, extra_type)
            for beside in plan.infos:
                calib = calibrations[id(beside)].at(snap.time_ns)
                cam_info = beside.build(writer.typestore, calib)
                cam_info.header = C.header(writer.typestore,
                                           int(info.get("stamp", snap.time_ns)),
                                           beside.head_frame or str(message.header.frame_id))
                emit(beside.topic, beside.msgtype, log_ns, cam_info, seq)
                _count(report, beside.topic, beside.entity, beside.msgtype)
        flush(None)


def _transform_msg(store: Any, plan: _Plan, snap: Snapshot, info: dict[str, Any]) -> Any:
    """The geometry_msgs/TransformStamped of a TF tree edge's snapshot."""
    types = store.types
    fields = _data(snap)
    t = [float(v) for v in np.asarray(fields["translation"]).reshape(-1)]
    r = [float(v) for v in np.asarray(fields["rotation"]).reshape(-1)]
    head = C.header(store, int(info.get("stamp", snap.time_ns)),
                    str(info.get("frame", plan.meta["parent"])), int(info.get("seq", 0)))
    return types["geometry_msgs/msg/TransformStamped"](
        header=head, child_frame_id=str(plan.meta["child"]),
        transform=types["geometry_msgs/msg/Transform"](
            translation=types["geometry_msgs/msg/Vector3"](x=t[0], y=t[1], z=t[2]),
            rotation=types["geometry_msgs/msg/Quaternion"](x=r[0], y=r[1], z=r[2], w=r[3])))


def _tree_rules(plans: list[_Plan]) -> tuple[TopicRule, ...]:
    """Embedded-map rules for the TF topics the tree is written on (the tree names its
    entities by frame; ``ros`` as the edges had it)."""
    out: dict[str, TopicRule] = {}
    for p in plans:
        if p.kind == "tree" and p.topic not in out:
            out[p.topic] = TopicRule(p.topic, None, T.TF_MESSAGE, ros=p.meta.get("ros", True))
    return tuple(out.values())


def _stored_image(store: SQLiteReader, plan: _Plan, snap: Snapshot) -> tuple[str, bytes] | None:
    """The stored bytes of a frame to write as they are: every frame of a CompressedImage
    topic stored as JPEG, PNG or lossy WebP, and lossy frames of an Image topic."""
    if plan.frame is None or snap.reconstructed:
        return None
    lossy = snap.fidelity("image") == "lossy"
    if plan.msgtype != T.COMPRESSED_IMAGE and not lossy:
        return None
    blob = store.stored_blob(plan.entity, snap.time_ns, "image")
    if blob is None or blob[0] not in ("jpeg", "png", "webp"):
        return None  # lossless WebP is not a ROS format: re-encoded as PNG by the plan
    return blob


def _stored_msg(typestore: Any, time_ns: int, frame: str, blob: tuple[str, bytes]) -> Any:
    """A CompressedImage of stored JPEG/PNG/WebP bytes, unchanged."""
    codec, data = blob
    return typestore.types[T.COMPRESSED_IMAGE](header=C.header(typestore, time_ns, frame),
                                               format=codec,
                                               data=np.frombuffer(data, np.uint8))


def _with_reconstructed(rule: TopicRule) -> list[TopicRule]:
    """A topic's rule and the rules of its ``…/reconstructed`` (and for an Image topic
    ``…/compressed``) twins, feeding the same entity."""
    twin = replace(rule, topic=rule.topic.rstrip("/") + "/reconstructed")
    if rule.msgtype == T.IMAGE:  # its lossy frames, on <topic>/compressed
        lossy = replace(rule, topic=rule.topic.rstrip("/") + "/compressed",
                        msgtype=T.COMPRESSED_IMAGE)
        return [rule, twin, lossy]
    return [rule, twin] if rule.msgtype == T.COMPRESSED_IMAGE else [rule]


def _count(report: ExportReport, topic: str, entity: MemoryID | str, msgtype: str) -> None:
    e, t, n = report.topics.get(topic, (str(entity), msgtype, 0))
    report.topics[topic] = (e, t, n + 1)
