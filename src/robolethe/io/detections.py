"""Names for camera frames from a detections topic: the join ``[rule.sightings] detections``
asks ingest for.

A robot's perception publishes what it sees on a topic of its own, stamped with the camera
frame it looked at: ``vision_msgs/Detection2DArray`` or ``Detection3DArray`` (the names are
each detection's top-scoring ``class_id``, the ``labels`` field of docs/guide/streams.md), or a
``std_msgs/String`` of comma-separated names (``"cup,plate"``). A ``[rule.sightings]`` table
(:mod:`robolethe.filters.sightings`) with ``detections`` set takes its camera frames' names
from there::

    [rule.sightings]
    detections = "auto"      # every Detection2D/3DArray topic and every String topic */labels
    tolerance_s = 0.02       # a frame takes the names of the detection stamped within 20 ms

:class:`SightingsJoin` reads those topics of a bag first (their messages only), then gives
each frame of a camera the rule matches the names of the detection message stamped nearest
the frame's snapshot time within ``tolerance_s`` — ``""`` (nothing named) if there is none —
in the rule's sightings field, before the frame is committed: the online sightings override
and the budget's protection then see the names as if the robot had committed them with the
frame. A detection array's time is its header stamp (the stamp of the frame it was made on;
its receive time if the stamp is 0); a String has no header, so its receive time is used and
``tolerance_s`` must cover the detector's latency. With several cameras, a detection whose
``frame_id`` is one camera's is given only to that camera's frames; one whose ``frame_id``
is no camera's (or empty) goes to every camera the rule matches. Messages with the same
stamp (two detectors on one frame) add their names together.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from rosbags.interfaces import Connection

from robolethe.filters.sightings import Sightings, format_labels, labels_of
from robolethe.io import types as T
from robolethe.io.convert import stamp_ns
from robolethe.io.reader import BagReader
from robolethe.io.sensors import top_class_ids
from robolethe.policy import Policy

__all__ = ["DetectionTimes", "SightingsJoin", "detection_names", "is_detections"]

#: The image types whose frames take names.
_CAMERAS = (T.IMAGE, T.COMPRESSED_IMAGE)
#: A ``detections = "auto"`` String topic's last name.
_LABELS_TOPIC = "labels"


def is_detections(topic: str, msgtype: str) -> bool:
    """Whether ``detections = "auto"`` reads the topic: a Detection2DArray or
    Detection3DArray, or a String topic named ``…/labels``."""
    kind = T.normalize_type(msgtype)
    if kind in (T.DETECTION2D_ARRAY, T.DETECTION3D_ARRAY):
        return True
    return kind == T.STRING and topic.rstrip("/").rsplit("/", 1)[-1] == _LABELS_TOPIC


def detection_names(msg: Any, msgtype: str) -> frozenset[str]:
    """The names one message gives: those of its detections entity's ``labels`` field (each
    detection's top-scoring ``class_id``: :func:`robolethe.io.sensors.top_class_ids`), or a
    String's comma-separated names."""
    if T.normalize_type(msgtype) == T.STRING:
        return labels_of(str(msg.data))
    return labels_of(",".join(top_class_ids(msg)))


@dataclass
class DetectionTimes:
    """One rule's detection messages, by time: ``times`` (ns, ascending), and per message
    its names and ``frame_id`` (``""``: none, as for a String)."""

    times: np.ndarray
    names: list[frozenset[str]]
    frames: list[str]

    @classmethod
    def of(cls, found: Iterable[tuple[int, frozenset[str], str]]) -> DetectionTimes:
        rows = sorted(found, key=lambda r: r[0])
        return cls(np.array([r[0] for r in rows], np.int64), [r[1] for r in rows],
                   [r[2] for r in rows])

    def names_at(self, time_ns: int, tolerance_ns: int, frame: str,
                 other_cameras: frozenset[str]) -> frozenset[str] | None:
        """The names of the message(s) stamped nearest ``time_ns`` within ``tolerance_ns``
        that may describe a camera whose ``frame_id`` is ``frame`` (theirs is ``frame``, or
        no camera's in ``other_cameras``); ``None`` if there is none."""
        lo = int(np.searchsorted(self.times, time_ns - tolerance_ns, side="left"))
        hi = int(np.searchsorted(self.times, time_ns + tolerance_ns, side="right"))
        best: int | None = None
        out: set[str] = set()
        for i in range(lo, hi):
            if self.frames[i] != frame and self.frames[i] in other_cameras:
                continue  # another camera's detections
            gap = abs(int(self.times[i]) - time_ns)
            if best is None or gap < best:
                best, out = gap, set(self.names[i])
            elif gap == best:
                out |= self.names[i]
        return None if best is None else frozenset(out)


@dataclass
class SightingsJoin:
    """Names from detections topics for the camera frames of one bag (see the module).

    Build it with :meth:`of_bag`; :meth:`name` fills the sightings field of each camera
    frame a converted message made.

    Attributes:
        named: per camera entity, frames given at least one name.
        unnamed: per camera entity, frames no detection matched (given ``""``).
        warnings: what the user should know (a topic a rule names that the bag lacks).
    """

    policy: Policy
    #: per rule's Sightings: its detection messages
    detections: dict[Sightings, DetectionTimes]
    #: frame_id of each camera topic (its first message's)
    camera_frames: dict[str, str]
    named: Counter[str] = field(default_factory=Counter)
    unnamed: Counter[str] = field(default_factory=Counter)
    warnings: list[str] = field(default_factory=list)

    @classmethod
    def of_bag(cls, bag: BagReader, policy: Policy) -> SightingsJoin | None:
        """The join for ``bag``, its detections read; ``None`` if no rule of ``policy``
        takes names from detections.

        Raises:
            BagError: the bag is truncated or a detection message does not decode.
        """
        wanted = {r.sightings for r in policy.rules
                  if r.sightings is not None and r.sightings.detections is not None}
        if not wanted:
            return None
        conns = bag.connections
        warnings: list[str] = []
        topics: dict[Sightings, list[Connection]] = {}
        for s in wanted:
            chosen = [c for c in conns if _chosen(s, c)]
            if s.detections != "auto":
                present = {c.topic for c in chosen}
                for topic in s.detections or ():
                    if topic not in present:
                        warnings.append(f"[rule.sightings] detections names {topic}, which "
                                        f"{bag.name} has no detections topic of")
            topics[s] = chosen
        read = sorted({c.id: c for cs in topics.values() for c in cs}.values(),
                      key=lambda c: c.id)
        found: dict[int, list[tuple[int, frozenset[str], str]]] = {c.id: [] for c in read}
        for conn, receive_ns, data in bag.messages(read):
            msg = bag.deserialize(data, conn)
            head = getattr(msg, "header", None)
            stamp = stamp_ns(msg)  # 0 without a header
            found[conn.id].append((stamp if stamp > 0 else receive_ns,
                                   detection_names(msg, conn.msgtype),
                                   str(head.frame_id).strip("/") if head is not None else ""))
        detections = {s: DetectionTimes.of(row for c in cs for row in found[c.id])
                      for s, cs in topics.items()}
        return cls(policy, detections, _camera_frames(bag), warnings=warnings)

    def name(self, topic: str, items: Sequence[Any]) -> None:
        """Give the frames of camera topic ``topic`` (``items``: the snapshots one message
        made, with ``entity``, ``time_ns`` and ``fields``) the names their rule's detections
        say, in its sightings field (``""`` for none). Other topics are left alone."""
        frame = self.camera_frames.get(topic)
        if frame is None:
            return
        others = frozenset(self.camera_frames.values())
        for item in items:
            sightings = self.policy.rule_for(item.entity).sightings
            found = self.detections.get(sightings) if sightings is not None else None
            if found is None or sightings is None:
                continue
            names = found.names_at(item.time_ns, round(sightings.tolerance_s * 1e9), frame,
                                   others)
            key = str(item.entity)
            if names:
                self.named[key] += 1
            else:
                self.unnamed[key] += 1
            item.fields[sightings.field] = format_labels(names or ())

    def report(self) -> list[str]:
        """The warnings, and one more if detections were read but no frame matched one (a
        camera nobody detects on is no news; every camera unmatched is a wrong stamp or
        ``tolerance_s``)."""
        out = list(self.warnings)
        if self.unnamed and not self.named and any(d.times.size
                                                   for d in self.detections.values()):
            frames = sum(self.unnamed.values())
            out.append(f"none of the {frames} camera frames ({', '.join(sorted(self.unnamed))}) "
                       "matched a detection within [rule.sightings] tolerance_s: are the "
                       "detections stamped with the frames' header stamps?")
        return out


def _chosen(sightings: Sightings, conn: Connection) -> bool:
    if sightings.detections == "auto":
        return is_detections(conn.topic, conn.msgtype)
    kind = T.normalize_type(conn.msgtype)
    return conn.topic in (sightings.detections or ()) and kind in (
        T.DETECTION2D_ARRAY, T.DETECTION3D_ARRAY, T.STRING)


def _camera_frames(bag: BagReader) -> dict[str, str]:
    """Each camera topic's ``frame_id`` (its first message's header)."""
    out = {}
    for conn in bag.connections:
        if T.normalize_type(conn.msgtype) not in _CAMERAS or conn.topic in out:
            continue
        for _, _, data in bag.messages([conn]):
            out[conn.topic] = str(bag.deserialize(data, conn).header.frame_id).strip("/")
            break
    return out
