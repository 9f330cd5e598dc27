"""A bag's messages as snapshots: the part ingest and filter share.

:class:`SnapshotStream` decides, per connection of a bag, whether and how its messages become
snapshots (by the topic map), and converts one message at a time. Ingest commits what it
yields; filter judges it with the policy's online filters and copies the message's bytes.
Both therefore see exactly the same snapshots for the same bag and map.

Every snapshot made from a message (not a frame pair composed from TF, not a raw one) also
carries the string field ``ros`` (:data:`ROS_FIELD`): what the message carried besides its
data — log time, header stamp, sequence number, frame — where it differs from the snapshot
time and the topic's metadata, so that export writes it back as recorded
(docs/guide/streams.md).
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

from rosbags.interfaces import Connection

from robolethe.ids import MemoryID
from robolethe.io import types as T
from robolethe.io.convert import (
    FrameTracker,
    Skip,
    TfEdges,
    TopicDecoder,
    choose_time,
    is_static_topic,
    stamp_ns,
)
from robolethe.io.reader import BagReader, sequence_of
from robolethe.io.topicmap import EMBEDDED_MAP_TOPIC, TopicMap

#: The string field of what a message carried besides its data (docs/guide/streams.md).
ROS_FIELD = "ros"


def ros_text(time_ns: int, receive_ns: int, msg: Any, meta_frame: str | None,
             seq: int = 0, index: int = 0) -> str:
    """The ``ros`` field of a snapshot at ``time_ns`` made from ``msg`` (a message, or a
    TransformStamped of a TFMessage), received at ``receive_ns``.

    Keys only where they say something: ``log`` (receive time, ns) and ``stamp`` (header
    stamp, ns) where they differ from the snapshot time, ``seq`` (ROS 1 ``header.seq``,
    always; else the MCAP sequence ``seq`` where not 0), ``frame`` where it differs from
    ``meta_frame``, ``index`` (a transform's position in its TFMessage) where not 0.
    """
    out: dict[str, Any] = {}
    if receive_ns != time_ns:
        out["log"] = int(receive_ns)
    head = getattr(msg, "header", None)
    if head is not None:
        stamp = stamp_ns(msg)
        if stamp != time_ns:
            out["stamp"] = stamp
        frame = str(head.frame_id)
        if meta_frame is not None and frame != meta_frame:
            out["frame"] = frame
        if hasattr(head, "seq"):  # ROS 1: its header's number, 0 included
            out["seq"] = int(head.seq)
    if seq and "seq" not in out:
        out["seq"] = int(seq)
    if index:
        out["index"] = int(index)
    return json.dumps(out, separators=(",", ":"))


def ros_info(fields: dict[str, Any]) -> dict[str, Any]:
    """The parsed ``ros`` field of a snapshot's fields (empty without one)."""
    text = fields.get(ROS_FIELD)
    if not isinstance(text, str):
        return {}
    try:
        doc = json.loads(text)
    except ValueError:
        return {}
    return doc if isinstance(doc, dict) else {}


class Item(NamedTuple):
    """One snapshot made from one message."""

    entity: MemoryID
    time_ns: int
    fields: dict[str, Any]


@dataclass
class TopicStats:
    """What happened to one topic's messages.

    Attributes:
        topic: the topic.
        msgtype: its message type.
        entity: the entity it feeds (text), or ``""`` if it is not read.
        messages: messages read.
        snapshots: snapshots made (committed or judged).
        skipped: messages that made no snapshot, by reason.
        note: why the topic is not read (unsupported type, excluded), if it is not.
    """

    topic: str
    msgtype: str
    entity: str = ""
    messages: int = 0
    snapshots: int = 0
    skipped: Counter[str] = field(default_factory=Counter)
    note: str = ""


def resolve_map(bag: BagReader, topic_map: TopicMap | str | Path | None) -> TopicMap:
    """The map for a bag: the one given, else the one robolethe embedded in it, else default.

    Raises:
        MapError: the given or the embedded map is invalid.
    """
    if topic_map is not None:
        return TopicMap.load(topic_map)
    text = bag.embedded_map()
    if text is not None:
        return TopicMap.from_toml(text, origin=f"map embedded in {bag.name}")
    return TopicMap.default()


class SnapshotStream:
    """Routes a bag's connections through a topic map and converts messages to snapshots.

    Args:
        bag: the open bag.
        topic_map: the resolved map.
        tracker: TF frame-pair state, shared across the bags of one run (``None``: a new one).
        with_tf: compose TF frame pairs (filter turns this off: /tf passes through whole).
    """

    def __init__(self, bag: BagReader, topic_map: TopicMap, tracker: FrameTracker | None = None,
                 with_tf: bool = True) -> None:
        self.bag = bag
        self.map = topic_map
        skew = topic_map.max_skew_s
        self.max_skew_ns = None if skew is None else int(skew * 1e9)
        self.tracker = tracker if tracker is not None else FrameTracker(topic_map.frames,
                                                                        topic_map.layout)
        self.stats: dict[str, TopicStats] = {}
        self.decoders: dict[str, TopicDecoder] = {}
        self._by_conn: dict[int, TopicDecoder | None] = {}
        self.selected: list[Connection] = []
        self._tf_made: set[MemoryID] = set()
        #: The TF tree's edges (``/tf``, ``/tf_static``: one entity per frame pair).
        self.edges = TfEdges()
        # TF connections: (composes the map's frame pairs, route of the tree or None)
        self._tf: dict[int, tuple[bool, Any]] = {}
        self._tree_made: set[MemoryID] = set()
        # per TF topic, the tree's entities it fed (in order), for its stats
        #: Per TF topic with a tree: the edge entities fed so far (in order) and the names of
        #: the map's frame pairs on it, for the topic's entity line.
        self._tf_names: dict[str, tuple[dict[MemoryID, None], list[str]]] = {}
        tf_topics = self.map.tf_topics() if with_tf else set()
        for conn in bag.connections:
            msgtype = T.normalize_type(conn.msgtype)
            stats = self.stats.setdefault(conn.topic, TopicStats(conn.topic, msgtype))
            if conn.topic == EMBEDDED_MAP_TOPIC:
                stats.note = "robolethe's embedded topic map"
                continue
            if msgtype == T.TF_MESSAGE:
                pairs = conn.topic in tf_topics
                tree = self.map.route(conn.topic, msgtype) if with_tf else None
                if not pairs and tree is None:
                    stats.note = ("passed through whole" if not with_tf
                                  else self._why_not(conn.topic, msgtype))
                    continue
                self._by_conn[conn.id] = None
                self._tf[conn.id] = (pairs, tree)
                self.selected.append(conn)
                names = [str(p.entity) for p in self.map.frames if conn.topic in p.topics]
                if tree is not None:
                    # what the dry run says; the edges' entities replace it as they come
                    core = "TFStatic" if is_static_topic(conn.topic) else "TF"
                    self._tf_names[conn.topic] = ({}, list(names))
                    names.insert(0, f"the TF tree (RobotState/{core}/<parent>/<child>)")
                stats.entity = ", ".join(names)
                continue
            route = self.map.route(conn.topic, msgtype)
            if route is None:
                stats.note = self._why_not(conn.topic, msgtype)
                continue
            decoder = self.decoders.get(conn.topic)
            if decoder is None:
                decoder = TopicDecoder(route, self.max_skew_ns)
                self.decoders[conn.topic] = decoder
                if route.raw:
                    msgdef, digest = bag.ros2_definition(msgtype)
                    decoder.meta.update(raw=True, msgdef=msgdef, rihs01=digest)
            if decoder.entity is not None:
                stats.entity = str(decoder.entity)
            self._by_conn[conn.id] = decoder
            self.selected.append(conn)

    def _why_not(self, topic: str, msgtype: str) -> str:
        rule = next((r for r in self.map.topics if r.matches(topic)), None)
        if rule is not None and rule.skip:
            return "skipped by the map"
        if rule is None and self.map.excluded(topic):
            return "excluded by the map"
        if rule is None and not self.map.defaults:
            return "not in the map (defaults = false)"
        if msgtype not in T.SUPPORTED:
            return (f"unsupported type {msgtype} (skipped; `unknown = \"raw\"` in the map or "
                    "--unknown raw stores it raw)")
        return "not mapped"  # pragma: no cover

    def is_tf(self, conn: Connection) -> bool:
        return self._by_conn.get(conn.id, 1) is None

    def decoder(self, conn: Connection) -> TopicDecoder | None:
        return self._by_conn.get(conn.id)

    def convert(self, conn: Connection, receive_ns: int, data: bytes) -> list[Item]:
        """Snapshots of one message (a TF message may update several frame pairs, or none).

        Raises:
            Skip: the message makes no snapshot (the reason is counted in :attr:`stats`).
            BagError: the message's bytes do not decode.
        """
        stats = self.stats[conn.topic]
        stats.messages += 1
        decoder = self._by_conn[conn.id]
        try:
            if decoder is None:
                msg = self.bag.deserialize(data, conn)
                pairs, tree = self._tf[conn.id]
                items = []
                if pairs:
                    items = [Item(pair.entity,
                                  choose_time(self.map.time, stamp, receive_ns,
                                              self.max_skew_ns), fields)
                             for pair, stamp, fields in self.tracker.update(msg, conn.topic)]
                    self._tf_made.update(item.entity for item in items)
                if tree is not None:
                    sequence = sequence_of(data)
                    for eid, tr, fields, index in self.edges.update(msg, conn.topic):
                        time_ns = choose_time(tree.time, stamp_ns(tr), receive_ns,
                                              self.max_skew_ns)
                        if tree.ros:
                            fields[ROS_FIELD] = ros_text(time_ns, receive_ns, tr,
                                                         self.edges.meta[eid]["parent"],
                                                         sequence, index)
                        items.append(Item(eid, time_ns, fields))
                        self._tree_made.add(eid)
                        fed, pair_names = self._tf_names[conn.topic]
                        if eid not in fed:
                            fed[eid] = None
                            stats.entity = ", ".join([*map(str, fed), *pair_names])
                stats.snapshots += len(items)
                return items
            if decoder.route.raw:
                fields = decoder.fields(self.bag.to_cdr(data, conn))
                time_ns = receive_ns
            else:
                msg = self.bag.deserialize(data, conn)
                fields = decoder.fields(msg)
                time_ns = decoder.time(msg, receive_ns)
                head = getattr(msg, "header", None)
                if head is not None:
                    decoder.meta.setdefault("frame_id", str(head.frame_id))
                if decoder.route.ros:
                    fields[ROS_FIELD] = ros_text(time_ns, receive_ns, msg,
                                                 decoder.meta.get("frame_id"),
                                                 sequence_of(data))
        except Skip as why:
            stats.skipped[str(why)] += 1
            raise
        assert decoder.entity is not None
        if not stats.entity:
            stats.entity = str(decoder.entity)
        stats.snapshots += 1
        return [Item(decoder.entity, time_ns, fields)]

    def entity_meta(self) -> dict[str, dict[str, Any]]:
        """Per entity, what export needs to write its topic back (see :mod:`robolethe.io.meta`)."""
        out: dict[str, dict[str, Any]] = {}
        for topic, decoder in self.decoders.items():
            if decoder.entity is not None and self.stats[topic].snapshots:
                out.setdefault(str(decoder.entity), dict(decoder.meta))
        for eid in self._tree_made:
            out.setdefault(str(eid), dict(self.edges.meta[eid]))
        for pair in self.map.frames:
            if pair.entity in self._tf_made:
                out.setdefault(str(pair.entity), {
                    "topic": "/tf", "msgtype": T.TF_MESSAGE, "parent": pair.parent,
                    "child": pair.child, "layout": pair.layout or self.map.layout})
        return out

