"""Topic maps: which ROS topic becomes which memory entity, and how its messages are read.

Memory IDs allow only ``[A-Za-z0-9_.-]`` names in four levels, ROS topics are free paths, so
every topic is mapped. A map is a small TOML file; anything it does not list falls to the
default rules (unless ``defaults = false``), so a user can start without writing one::

    time = "auto"          # auto: header stamp if set, else the bag's receive time
    unknown = "skip"       # what to do with unsupported message types: skip | raw
    exclude = ["/rosout*"] # topics never ingested (fnmatch patterns)

    [[topic]]
    topic = "/xtion/rgb/image_raw"
    entity = "Vision/ImageRGB/head_camera/rgb"

    [[topic]]
    topic = "/amcl_pose"
    entity = "RobotState/Localization/tiago/global_pose"
    layout = "planar"      # pose as [x, y, yaw] in field `pose`

    [[topic]]
    topic = "/joint_states"
    joints = ["arm_1_joint", "arm_2_joint"]   # keep these joints, in this order
    ros = false            # no `ros` field (log time, stamp, seq, frame) in its snapshots

    [[tf]]
    parent = "map"
    child = "base_footprint"
    entity = "RobotState/Localization/tf/base_footprint_in_map"

Default rules (a topic ``/a/b/c`` becomes provider ``a_b``, entity ``c``; a one-level topic
``/c`` becomes provider ``ros``):

=============================  ================================================
message type                   entity
=============================  ================================================
Image, CompressedImage         ``Vision/ImageRGB|ImageMono|ImageDepth/…`` by the
                               decoded pixels (3 channels, 8-bit grey, 16-bit or
                               float depth); ``…/compressed`` drops that level
JointState                     ``RobotState/Proprioception/…``
PoseStamped, PoseWith…Stamped  ``RobotState/Localization/…``
Odometry                       ``RobotState/Odometry/…``
Imu                            ``RobotState/Imu/…``
LaserScan, PointCloud2,        ``Sensor/LaserScan|PointCloud|CameraInfo|GNSS|
CameraInfo, NavSatFix,         Diagnostics/…``
DiagnosticArray
Detection2DArray, …3DArray     ``Perception/Detections2D|Detections3D/…``
std_msgs scalars (Float64, …)  ``Signal/<Type>/…``
TF (``/tf``, ``/tf_static``)   the tree: ``RobotState/TF/<parent>/<child>`` per
                               transform (``TFStatic`` on ``/tf_static``), and the
                               frame pair ``map`` → ``base_link``, as
                               ``RobotState/Localization/tf/base_link_in_map``
unknown (``unknown = "raw"``)  ``Raw/<Type>/…``
=============================  ================================================

The fields of each type: docs/guide/streams.md.
"""

from __future__ import annotations

import fnmatch
import re
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, overload

from robolethe.errors import InvalidIDError
from robolethe.ids import MemoryID, entity_id
from robolethe.io import types as T
from robolethe.io.errors import MapError

TIME_SOURCES = ("auto", "header", "receive")
LAYOUTS = ("full", "planar")
UNKNOWN_POLICIES = ("skip", "raw")

#: ``max_skew_s`` becomes integer nanoseconds, which lie below 2**63.
MAX_SKEW_S = 2**63 / 1e9

#: Topics no default map ingests: logging, parameters, and the map robolethe embeds in bags.
DEFAULT_EXCLUDE = ("/rosout", "/rosout_agg", "/parameter_events", "/robolethe/*")

#: The topic on which exported bags carry the map that ingests them back exactly.
EMBEDDED_MAP_TOPIC = "/robolethe/map"

_BAD_CHARS = re.compile(r"[^A-Za-z0-9_.\-]+")

_CORE_BY_TYPE = {
    T.JOINT_STATE: ("RobotState", "Proprioception"),
    T.POSE_STAMPED: ("RobotState", "Localization"),
    T.POSE_COV_STAMPED: ("RobotState", "Localization"),
    T.ODOMETRY: ("RobotState", "Odometry"),
    T.IMU: ("RobotState", "Imu"),
    T.LASER_SCAN: ("Sensor", "LaserScan"),
    T.POINT_CLOUD2: ("Sensor", "PointCloud"),
    T.CAMERA_INFO: ("Sensor", "CameraInfo"),
    T.NAV_SAT_FIX: ("Sensor", "GNSS"),
    T.DIAGNOSTIC_ARRAY: ("Sensor", "Diagnostics"),
    T.DETECTION2D_ARRAY: ("Perception", "Detections2D"),
    T.DETECTION3D_ARRAY: ("Perception", "Detections3D"),
    **{t: ("Signal", t.split("/")[-1]) for t in T.STD_SCALARS},
}


@dataclass(frozen=True)
class TopicRule:
    """How one topic (or every topic matching a pattern) is ingested.

    Attributes:
        topic: topic name, or an fnmatch pattern such as ``/cameras/*``.
        entity: the memory entity; ``None`` names it by the default rules.
        msgtype: the expected message type (checked), ``None`` for any supported type.
        time: ``"auto"``, ``"header"`` or ``"receive"``; ``None`` takes the map's setting.
        layout: ``"full"`` or ``"planar"`` for poses; ``None`` takes the map's setting.
        joints: for JointState, the joints to keep, in this order.
        skip: ignore the topic.
        ros: give each snapshot the ``ros`` field (log time, stamp, sequence number, frame:
            docs/guide/streams.md); export's embedded map turns it off for entities that had
            none, so a bag ingests back into the very snapshots it was written from.
    """

    topic: str
    entity: MemoryID | None = None
    msgtype: str | None = None
    time: str | None = None
    layout: str | None = None
    joints: tuple[str, ...] | None = None
    skip: bool = False
    ros: bool = True

    def matches(self, topic: str) -> bool:
        return self.topic == topic or fnmatch.fnmatchcase(topic, self.topic)

    def to_toml(self) -> str:
        lines = ["[[topic]]", f"topic = {_q(self.topic)}"]
        if self.entity is not None:
            lines.append(f"entity = {_q(str(self.entity))}")
        if self.msgtype is not None:
            lines.append(f"type = {_q(self.msgtype)}")
        if self.time is not None:
            lines.append(f"time = {_q(self.time)}")
        if self.layout is not None:
            lines.append(f"layout = {_q(self.layout)}")
        if self.joints is not None:
            lines.append("joints = [" + ", ".join(_q(j) for j in self.joints) + "]")
        if self.skip:
            lines.append("skip = true")
        if not self.ros:
            lines.append("ros = false")
        return "\n".join(lines)


@dataclass(frozen=True)
class FramePair:
    """A transform between two TF frames, ingested as one entity (TF → pose fields).

    The transform is composed along the TF tree from the newest transform of every edge;
    a snapshot is taken whenever a transform on the path arrives on one of ``topics``.
    """

    parent: str
    child: str
    entity: MemoryID
    layout: str | None = None
    topics: tuple[str, ...] = ("/tf", "/tf_static")

    def to_toml(self) -> str:
        lines = ["[[tf]]", f"parent = {_q(self.parent)}", f"child = {_q(self.child)}",
                 f"entity = {_q(str(self.entity))}"]
        if self.layout is not None:
            lines.append(f"layout = {_q(self.layout)}")
        lines.append("topics = [" + ", ".join(_q(t) for t in self.topics) + "]")
        return "\n".join(lines)


@dataclass(frozen=True)
class Route:
    """What a topic resolved to: the rule's settings with the map's defaults filled in."""

    topic: str
    msgtype: str
    entity: MemoryID | None  # None: named from the first decoded message (images)
    time: str
    layout: str
    joints: tuple[str, ...] | None
    raw: bool = False
    ros: bool = True


@dataclass(frozen=True)
class TopicMap:
    """A whole map: explicit topic rules, TF frame pairs and the settings for the rest.

    Build with :meth:`default`, :meth:`load` or :meth:`from_toml`.
    """

    topics: tuple[TopicRule, ...] = ()
    frames: tuple[FramePair, ...] = ()
    defaults: bool = True
    unknown: str = "skip"
    time: str = "auto"
    layout: str = "full"
    max_skew_s: float | None = None
    exclude: tuple[str, ...] = DEFAULT_EXCLUDE
    origin: str = field(default="default map", compare=False)
    text: str = field(default="", compare=False)

    @classmethod
    def default(cls) -> TopicMap:
        """The default map: default rules for every topic, TF pair ``map`` → ``base_link``."""
        pair = FramePair("map", "base_link",
                         MemoryID("RobotState", "Localization", "tf", "base_link_in_map"))
        return cls(frames=(pair,))

    @classmethod
    def load(cls, source: str | Path | TopicMap | None) -> TopicMap:
        """A map from a TOML file; ``None`` or ``"default"`` gives :meth:`default`.

        Raises:
            MapError: the file cannot be read or is invalid.
        """
        if isinstance(source, TopicMap):
            return source
        if source is None or str(source) == "default":
            return cls.default()
        path = Path(source)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as err:
            raise MapError(f"cannot read topic map {path}: {err}") from err
        except UnicodeDecodeError as err:
            raise MapError(f"topic map {path} is not UTF-8 text: {err}") from err
        return cls.from_toml(text, origin=str(path))

    @classmethod
    def from_toml(cls, text: str, origin: str = "topic map") -> TopicMap:
        """Parse and validate map TOML.

        Raises:
            MapError: naming ``origin`` and the offending key.
        """
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as err:
            raise MapError(f"{origin}: not valid TOML: {err}") from err
        except RecursionError:  # tomllib recurses once per level of nested arrays and tables
            raise MapError(f"{origin}: nested too deeply (arrays or inline tables within each "
                           "other, more levels than the TOML parser can follow)") from None
        except ValueError as err:  # an integer of more digits than int() converts (4300)
            raise MapError(f"{origin}: not valid TOML: {err}") from err
        known = {"time", "unknown", "layout", "defaults", "exclude", "max_skew_s", "topic", "tf"}
        unknown = set(doc) - known
        if unknown:
            raise MapError(f"{origin}: unknown keys {sorted(unknown)} (known: "
                           f"{', '.join(sorted(known))})")
        base = cls.default() if doc.get("defaults", True) else cls(defaults=False)
        time = _choice(doc, "time", TIME_SOURCES, "auto", origin)
        layout = _choice(doc, "layout", LAYOUTS, "full", origin)
        unknown_policy = _choice(doc, "unknown", UNKNOWN_POLICIES, "skip", origin)
        defaults = doc.get("defaults", True)
        if not isinstance(defaults, bool):
            raise MapError(f"{origin}: `defaults` must be true or false")
        exclude = _str_list(doc, "exclude", origin, DEFAULT_EXCLUDE)
        skew = doc.get("max_skew_s")
        if skew is not None and (isinstance(skew, bool) or not isinstance(skew, (int, float))
                                 or not 1e-9 <= skew < MAX_SKEW_S):
            raise MapError(f"{origin}: `max_skew_s` must be a number of seconds from 1e-9 "
                           f"(1 ns) to below {MAX_SKEW_S:.4g} (2**63 ns)")
        topics = tuple(_parse_topic(t, f"{origin}, topic {i + 1}")
                       for i, t in enumerate(_tables(doc, "topic", origin)))
        if "tf" in doc:
            frames = tuple(_parse_tf(t, f"{origin}, tf {i + 1}")
                           for i, t in enumerate(_tables(doc, "tf", origin)))
        else:
            frames = base.frames if defaults else ()
        seen: set[str] = set()
        for rule in topics:
            if rule.topic in seen:
                raise MapError(f"{origin}: topic {rule.topic!r} is listed twice")
            seen.add(rule.topic)
        return cls(topics=topics, frames=frames, defaults=defaults, unknown=unknown_policy,
                   time=time, layout=layout,
                   max_skew_s=None if skew is None else float(skew), exclude=exclude,
                   origin=origin, text=text)

    def to_toml(self) -> str:
        """TOML text that parses back to an equal map."""
        head = [f"time = {_q(self.time)}", f"layout = {_q(self.layout)}",
                f"unknown = {_q(self.unknown)}", f"defaults = {str(self.defaults).lower()}",
                "exclude = [" + ", ".join(_q(e) for e in self.exclude) + "]"]
        if self.max_skew_s is not None:
            head.append(f"max_skew_s = {self.max_skew_s!r}")
        if not self.frames:
            head.append("tf = []")  # an explicit empty list, or the default pair comes back
        blocks = ["\n".join(head)] + [r.to_toml() for r in self.topics]
        blocks += [f.to_toml() for f in self.frames]
        return "\n\n".join(blocks) + "\n"

    def explicit(self, topics: Sequence[tuple[str, str, MemoryID | None]]) -> TopicMap:
        """This map with a ``[[topic]]`` rule for each topic no rule names exactly: the map
        ``ingest --dry-run`` prints, every topic of a bag in it, to edit and use.

        Args:
            topics: ``(topic, message type, entity)`` of a bag's topics; ``entity`` is what
                the topic becomes (for images, from the first message's pixels), ``None`` to
                leave the name to the default rules. Topics of TF frame pairs, excluded ones
                and (with ``defaults = false``) unmapped ones are not listed.

        Returns:
            The map; its exact rules come first (they win over patterns, as before). A
            topic of an unsupported type gets the ``Raw/…`` entity it has with
            ``unknown = "raw"`` (with ``"skip"`` it stays skipped).
        """
        named = {r.topic for r in self.topics}
        added: list[TopicRule] = []
        for topic, msgtype, entity in topics:
            msgtype = T.normalize_type(msgtype)
            if topic in named or msgtype == T.TF_MESSAGE:
                continue  # the tree names its entities by frame (and frame pairs by [[tf]])
            pattern = next((r for r in self.topics if r.matches(topic)), None)
            if pattern is None and (not self.defaults or self.excluded(topic)):
                continue
            if pattern is not None and pattern.skip:
                continue
            if entity is None and msgtype not in (T.IMAGE, T.COMPRESSED_IMAGE):
                entity = default_entity(topic, msgtype)
            added.append(TopicRule(topic, pattern.entity if pattern and pattern.entity
                                   else entity, msgtype,
                                   pattern.time if pattern else None,
                                   pattern.layout if pattern else None,
                                   pattern.joints if pattern else None,
                                   ros=pattern.ros if pattern else True))
            named.add(topic)
        exact = [r for r in self.topics if not _is_pattern(r.topic)]
        patterns = [r for r in self.topics if _is_pattern(r.topic)]
        return replace(self, topics=(*exact, *added, *patterns))

    def with_unknown(self, unknown: str) -> TopicMap:
        """This map with another policy for unsupported message types."""
        if unknown not in UNKNOWN_POLICIES:
            raise MapError(f"unknown must be one of {UNKNOWN_POLICIES}, got {unknown!r}")
        return replace(self, unknown=unknown)

    # --- resolving -------------------------------------------------------------------------

    def excluded(self, topic: str) -> bool:
        return any(topic == p or fnmatch.fnmatchcase(topic, p) for p in self.exclude)

    def tf_topics(self) -> set[str]:
        return {t for f in self.frames for t in f.topics}

    def route(self, topic: str, msgtype: str) -> Route | None:
        """The route of a topic, or ``None`` if it is not ingested.

        Args:
            topic: the topic name.
            msgtype: its message type, ``pkg/msg/Type`` (ROS 1 spelling accepted).

        Raises:
            MapError: a rule names this topic with a different message type.
        """
        msgtype = T.normalize_type(msgtype)
        rule = next((r for r in self.topics if r.topic == topic), None)
        if rule is None:
            rule = next((r for r in self.topics if r.matches(topic)), None)
        if rule is None:
            if not self.defaults or self.excluded(topic):
                return None
            rule = TopicRule(topic)
        if rule.skip:
            return None
        if rule.msgtype is not None and T.normalize_type(rule.msgtype) != msgtype:
            raise MapError(f"{self.origin}: topic {topic} is mapped as {rule.msgtype}, but the "
                           f"bag records it as {msgtype}")
        supported = msgtype in T.SUPPORTED
        if not supported and self.unknown != "raw":
            return None
        entity = rule.entity
        if msgtype == T.TF_MESSAGE:
            entity = None  # one entity per transform's frame pair (tf_entity)
        elif entity is None and msgtype not in (T.IMAGE, T.COMPRESSED_IMAGE):
            entity = default_entity(topic, msgtype)
        return Route(topic, msgtype, entity, rule.time or self.time, rule.layout or self.layout,
                     rule.joints, raw=not supported, ros=rule.ros)


def topic_names(topic: str, msgtype: str = "") -> tuple[str, str]:
    """Provider and entity names for a topic by the default rules.

    ``/head_camera/rgb`` → ``("head_camera", "rgb")``; ``/cam/image/compressed`` (a
    CompressedImage) → ``("cam", "image")``; ``/joint_states`` → ``("ros", "joint_states")``.
    """
    parts = [_BAD_CHARS.sub("_", p) for p in topic.split("/") if p and p != "~"]
    if not parts:
        parts = ["topic"]
    if (T.normalize_type(msgtype) == T.COMPRESSED_IMAGE and len(parts) > 1
            and parts[-1] == "compressed"):
        parts = parts[:-1]
    if len(parts) == 1:
        return "ros", parts[0]
    return "_".join(parts[:-1]), parts[-1]


def default_entity(topic: str, msgtype: str, image_kind: str | None = None) -> MemoryID:
    """The default entity of a topic.

    Args:
        topic: the topic name.
        msgtype: its message type.
        image_kind: for images, ``"rgb"``, ``"mono"`` or ``"depth"`` (from the pixels).
    """
    msgtype = T.normalize_type(msgtype)
    provider, name = topic_names(topic, msgtype)
    if msgtype in (T.IMAGE, T.COMPRESSED_IMAGE):
        core = {"rgb": "ImageRGB", "mono": "ImageMono", "depth": "ImageDepth"}[image_kind or "rgb"]
        return MemoryID("Vision", core, provider, name)
    if msgtype in _CORE_BY_TYPE:
        memory, core = _CORE_BY_TYPE[msgtype]
        return MemoryID(memory, core, provider, name)
    type_name = _BAD_CHARS.sub("_", msgtype.split("/")[-1]) or "Unknown"
    return MemoryID("Raw", type_name, provider, name)


def frame_name(frame: str) -> str:
    """A TF frame's name as one level of a memory ID (``/`` and other characters → ``_``)."""
    return _BAD_CHARS.sub("_", frame.strip("/")) or "_"


def tf_entity(parent: str, child: str, static: bool = False) -> MemoryID:
    """The entity of a TF tree edge: ``RobotState/TF/<parent>/<child>`` (``TFStatic`` for a
    transform of ``/tf_static``)."""
    return MemoryID("RobotState", "TFStatic" if static else "TF", frame_name(parent),
                    frame_name(child))


# --- parsing helpers -------------------------------------------------------------------------


def _is_pattern(topic: str) -> bool:
    return any(c in topic for c in "*?[")


def _q(text: str) -> str:
    """A TOML basic string."""
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


@overload
def _choice(doc: dict[str, Any], key: str, allowed: tuple[str, ...], default: str,
            where: str) -> str: ...
@overload
def _choice(doc: dict[str, Any], key: str, allowed: tuple[str, ...], default: None,
            where: str) -> str | None: ...
def _choice(doc: dict[str, Any], key: str, allowed: tuple[str, ...], default: str | None,
            where: str) -> str | None:
    value = doc.get(key, default)
    if value is None:
        return None
    if value not in allowed:
        raise MapError(f"{where}: `{key}` must be one of {', '.join(allowed)}, got {value!r}")
    assert isinstance(value, str)  # it equals one of the allowed strings
    return value


def _str_list(doc: dict[str, Any], key: str, where: str,
              default: tuple[str, ...] | None) -> tuple[str, ...]:
    value = doc.get(key)
    if value is None:
        return default  # type: ignore[return-value]
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
        raise MapError(f"{where}: `{key}` must be a list of names")
    return tuple(value)


def _tables(doc: dict[str, Any], key: str, where: str) -> list[dict[str, Any]]:
    value = doc.get(key, [])
    if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
        raise MapError(f"{where}: `{key}` must be an array of tables ([[{key}]])")
    return value


def _entity(doc: dict[str, Any], where: str, required: bool) -> MemoryID | None:
    text = doc.get("entity")
    if text is None:
        if required:
            raise MapError(f"{where}: missing `entity`")
        return None
    try:
        return entity_id(text)
    except InvalidIDError as err:
        raise MapError(f"{where}: {err}") from err


def _parse_topic(doc: dict[str, Any], where: str) -> TopicRule:
    allowed = {"topic", "entity", "type", "time", "layout", "joints", "skip", "ros"}
    unknown = set(doc) - allowed
    if unknown:
        raise MapError(f"{where}: unknown keys {sorted(unknown)} (allowed: "
                       f"{', '.join(sorted(allowed))})")
    topic = doc.get("topic")
    if not isinstance(topic, str) or not topic:
        raise MapError(f"{where}: missing `topic`")
    where = f"{where} ({topic})"
    msgtype = doc.get("type")
    if msgtype is not None and (not isinstance(msgtype, str) or msgtype.count("/") not in (1, 2)):
        raise MapError(f"{where}: `type` must be a message type like sensor_msgs/msg/Image")
    skip = doc.get("skip", False)
    if not isinstance(skip, bool):
        raise MapError(f"{where}: `skip` must be true or false")
    ros = doc.get("ros", True)
    if not isinstance(ros, bool):
        raise MapError(f"{where}: `ros` must be true or false")
    joints = doc.get("joints")
    if joints is not None:
        joints = _str_list(doc, "joints", where, None)
        if len(set(joints)) != len(joints):
            raise MapError(f"{where}: `joints` names a joint twice")
    return TopicRule(topic, _entity(doc, where, required=False), msgtype,
                     _choice(doc, "time", TIME_SOURCES, None, where),
                     _choice(doc, "layout", LAYOUTS, None, where), joints, skip, ros)


def _parse_tf(doc: dict[str, Any], where: str) -> FramePair:
    allowed = {"parent", "child", "entity", "layout", "topics"}
    unknown = set(doc) - allowed
    if unknown:
        raise MapError(f"{where}: unknown keys {sorted(unknown)} (allowed: "
                       f"{', '.join(sorted(allowed))})")
    parent, child = doc.get("parent"), doc.get("child")
    if not isinstance(parent, str) or not isinstance(child, str) or not parent or not child:
        raise MapError(f"{where}: a frame pair needs `parent` and `child` frame names")
    if parent.strip("/") == child.strip("/"):
        raise MapError(f"{where}: parent and child are the same frame {parent!r}")
    entity = _entity(doc, where, required=False)
    if entity is None:
        name = _BAD_CHARS.sub("_", f"{child.strip('/')}_in_{parent.strip('/')}")
        entity = MemoryID("RobotState", "Localization", "tf", name)
    topics = _str_list(doc, "topics", where, ("/tf", "/tf_static"))
    return FramePair(parent.strip("/"), child.strip("/"), entity,
                     _choice(doc, "layout", LAYOUTS, None, where), topics)
