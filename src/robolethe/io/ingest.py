"""Ingest: put bags through a forgetting policy into an LTM.

Every mapped message becomes a snapshot committed to a :class:`~robolethe.Memory` with the
policy, exactly as a live robot would commit it, so the online filters, the ledger and the
LTM are the same as on the robot. The LTM is written under a temporary name and renamed
when every bag has been read: a truncated bag leaves no half-filled LTM behind (with
``append``, the existing LTM is copied first and replaced only on success).

The target's writer lock is held from start to end: a live :class:`~robolethe.Memory` on it
makes ingest fail before any work, and a write-ahead log a killed writer left beside it is
folded into the file first, so nothing it holds is lost or replayed onto the new file.
"""

from __future__ import annotations

import os
import time
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from robolethe.errors import OutOfOrderError, SnapshotError
from robolethe.feed import Item, feed, refusal_reason
from robolethe.io import types as T
from robolethe.io.atomic import atomic_output, refuse_overlap
from robolethe.io.convert import FrameTracker, Skip
from robolethe.io.detections import SightingsJoin
from robolethe.io.errors import BagError
from robolethe.io.meta import write_topic_meta
from robolethe.io.reader import BagReader
from robolethe.io.stream import ROS_FIELD, SnapshotStream, TopicStats, resolve_map
from robolethe.io.topicmap import TopicMap
from robolethe.memory import Memory, OutOfOrder
from robolethe.policy import Policy, PolicyWarning
from robolethe.store import copy_ltm, exclusive, open_ltm
from robolethe.store.codec import with_original


@dataclass
class IngestReport:
    """What an ingest did.

    Attributes:
        ltm: the LTM written.
        bags: the bags read, in order.
        maps: per bag, where its topic map came from.
        messages: messages read (of the topics ingested).
        bytes: their serialized bytes.
        seconds: wall time of the whole ingest, closing the LTM included.
        topics: per topic, what happened to it (every topic of every bag).
        out_of_order: per entity, snapshots dropped for not being newer than its newest.
        kept: per entity, snapshots the policy kept; ``offered``: snapshots it judged.
        stored: per entity, snapshots the written LTM holds (read back from the file; with
            ``append`` this includes what it held before).
        warnings: what the user should know (a policy rule that matched no entity).
    """

    ltm: Path
    bags: list[str] = field(default_factory=list)
    maps: list[str] = field(default_factory=list)
    messages: int = 0
    bytes: int = 0
    seconds: float = 0.0
    topics: dict[str, TopicStats] = field(default_factory=dict)
    out_of_order: dict[str, int] = field(default_factory=dict)
    kept: dict[str, int] = field(default_factory=dict)
    offered: dict[str, int] = field(default_factory=dict)
    stored: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    def summary(self) -> str:
        """A few lines for people: per topic, where it went and what was kept."""
        rate = self.messages / self.seconds if self.seconds > 0 else 0.0
        mbs = self.bytes / 1e6 / self.seconds if self.seconds > 0 else 0.0
        lines = [f"{self.ltm}: {self.messages} messages ({self.bytes / 1e6:.1f} MB) from "
                 f"{len(self.bags)} bag(s) in {self.seconds:.1f} s ({rate:.0f} msg/s, "
                 f"{mbs:.1f} MB/s)"]
        for topic, st in sorted(self.topics.items()):
            if st.note:
                lines.append(f"  {topic} [{st.msgtype}]: not ingested: {st.note}")
                continue
            entities = [e for e in st.entity.split(", ") if e]
            kept = ", ".join(f"{e}: kept {self.kept.get(e, 0)} of {self.offered.get(e, 0)}"
                             for e in entities) or "no snapshot"
            lines.append(f"  {topic} [{st.msgtype}] → {kept}")
            for why, n in st.skipped.most_common():
                lines.append(f"    skipped {n}: {why}")
        for entity, n in sorted(self.out_of_order.items()):
            lines.append(f"  {entity}: dropped {n} snapshots not newer than the entity's newest")
        lines.append(f"  the LTM now holds {sum(self.stored.values())} snapshots of "
                     f"{len(self.stored)} entities")
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def ingest(bags: Sequence[str | os.PathLike[str]], ltm: str | os.PathLike[str],
           policy: str | Path | Policy = "none", topic_map: TopicMap | str | Path | None = None,
           *, unknown: str | None = None, on_out_of_order: OutOfOrder = "drop",
           append: bool = False, overwrite: bool = False, ledger: bool = True, capacity: int = 0,
           progress: bool = False) -> IngestReport:
    """Read bags, map their topics to entities, and commit every message through ``policy``.

    Args:
        bags: bag paths (ROS 1 .bag, ROS 2 folders, .mcap, .db3), read one after the other;
            give split recordings in time order.
        ltm: the LTM to write.
        policy: a preset name, a policy TOML path or a :class:`Policy`.
        topic_map: a :class:`TopicMap`, a map TOML path, ``"default"``, or ``None`` for the
            map embedded in each bag by robolethe's export, else the default map.
        unknown: override the map's handling of unsupported types: ``"skip"`` or ``"raw"``.
        on_out_of_order: ``"drop"`` (count and ledger them) or ``"raise"`` for snapshots not
            newer than their entity's newest.
        append: add to an existing LTM (it is replaced only when ingest succeeds).
        overwrite: replace an existing LTM.
        ledger: record every forgetting decision.
        capacity: working-memory capacity per entity; decisions do not depend on it, and 0
            keeps RAM flat.
        progress: show a progress bar per bag.

    Returns:
        What was read, kept and skipped.

    Raises:
        BagError: a bag is missing, truncated or corrupt, the map is invalid, or the LTM
            exists (without ``append``/``overwrite``); nothing is written then.
        OutOfOrderError: with ``on_out_of_order="raise"``.
    """
    target = Path(ltm)
    policy = Policy.load(policy)
    if append and overwrite:
        raise BagError("append and overwrite contradict each other: give one")
    if not bags:
        raise BagError("no bag given")
    refuse_overlap(target, bags)
    readers = [BagReader(b) for b in bags]  # checks every path before any work
    if target.exists() and not (append or overwrite):
        raise BagError(f"{target} exists; add to it (--append) or replace it (--overwrite)")
    report = IngestReport(target)
    start = time.perf_counter()
    with exclusive(target):
        _ingest(readers, target, policy, topic_map, report, unknown=unknown,
                on_out_of_order=on_out_of_order, append=append, ledger=ledger,
                capacity=capacity, progress=progress)
    # Report what the file really holds, not what we meant to write.
    with open_ltm(target) as store:
        report.stored = {str(e): store.count(e) for e in store.entities()}
    report.seconds = time.perf_counter() - start
    return report


def _ingest(readers: list[BagReader], target: Path, policy: Policy,
            topic_map: TopicMap | str | Path | None, report: IngestReport, *,
            unknown: str | None, on_out_of_order: OutOfOrder, append: bool, ledger: bool,
            capacity: int, progress: bool) -> None:
    with atomic_output(target, overwrite=True) as tmp:
        if append and target.exists():
            copy_ltm(target, tmp)
        metas: dict[str, dict[str, Any]] = {}
        with warnings.catch_warnings(), Memory(
                tmp, policy=policy, capacity=capacity, ledger=ledger,
                on_out_of_order=on_out_of_order) as mem:
            warnings.simplefilter("ignore", PolicyWarning)  # the report says it (below)
            tracker: FrameTracker | None = None
            # With --append, what the LTM holds already counts: a bag ingested twice has
            # every message dropped as not newer, and the report says so.
            newest = {str(e): t for e, t in mem.store.newest_times().items()}
            # An entity the LTM holds without the `ros` field (ingested before it existed)
            # keeps its fields: its new snapshots come without one too.
            without_ros = {str(e) for e in mem.store.entities()
                           if ROS_FIELD not in mem.store.schema(e)}
            for bag in readers:
                with bag:
                    tmap = resolve_map(bag, topic_map)
                    if unknown is not None:
                        tmap = tmap.with_unknown(unknown)
                    if tracker is None or tracker.pairs != list(tmap.frames):
                        tracker = FrameTracker(tmap.frames, tmap.layout)
                    stream = SnapshotStream(bag, tmap, tracker)
                    # names for the camera frames from the bag's detections topics, if a
                    # [rule.sightings] asks for them (read before the frames are committed)
                    join = SightingsJoin.of_bag(bag, policy)
                    report.bags.append(bag.name)
                    report.maps.append(tmap.origin)
                    _ingest_bag(mem, stream, report, newest, on_out_of_order, progress, join,
                                without_ros)
                    if join is not None:
                        report.warnings += join.report()
                    for entity, meta in stream.entity_meta().items():
                        metas.setdefault(entity, meta)
            mem.flush()
            report.warnings += policy.unmatched_texts(mem.store.entities(),
                                                      ", ".join(report.bags))
            for eid in mem.store.entities():
                info = mem.store.info(eid)
                report.kept[str(eid)] = info.kept_online
                report.offered[str(eid)] = info.offered
        # Last writer to the file: checkpoints the WAL, so the rename carries everything.
        write_topic_meta(tmp, metas)


def _ingest_bag(mem: Memory, stream: SnapshotStream, report: IngestReport,
                newest: dict[str, int], on_out_of_order: OutOfOrder, progress: bool,
                join: SightingsJoin | None = None,
                without_ros: set[str] | frozenset[str] = frozenset()) -> None:
    bag = stream.bag
    total = sum(max(0, c.msgcount) for c in stream.selected)
    topic = ""  # the topic of the snapshot being committed, for errors and counts
    refused = False

    def items(bar: tqdm[Any]) -> Iterator[Item]:
        nonlocal topic, refused
        for conn, receive_ns, data in bag.messages(stream.selected):
            report.messages += 1
            report.bytes += len(data)
            bar.update()
            try:
                converted = stream.convert(conn, receive_ns, data)
            except Skip:
                continue
            if conn.msgtype == T.COMPRESSED_IMAGE:
                _keep_compressed(bag, conn, data, converted)
            if join is not None:
                join.name(conn.topic, converted)
            topic = conn.topic
            for item in converted:
                key = str(item.entity)
                if key in without_ros:
                    item.fields.pop(ROS_FIELD, None)
                if key in newest and item.time_ns <= newest[key]:
                    report.out_of_order[key] = report.out_of_order.get(key, 0) + 1
                refused = False
                yield item.entity, item.time_ns, item.fields
                if not refused:
                    newest[key] = max(newest.get(key, item.time_ns), item.time_ns)

    def count_refused(item: Item, err: SnapshotError) -> None:
        # The memory rejected it before storing anything: count it and go on.
        nonlocal refused
        refused = True
        stream.stats[topic].skipped[refusal_reason(err)] += 1
        stream.stats[topic].snapshots -= 1

    with tqdm(total=total or None, unit="msg", unit_scale=True, disable=not progress,
              desc=Path(bag.paths[0]).name, leave=False) as bar:
        try:
            feed(mem, items(bar), on_refused="count", refused=count_refused)
        except OutOfOrderError as err:
            raise OutOfOrderError(f"{bag.name}, topic {topic}: {err} (pass "
                                  "on_out_of_order='drop' to drop such messages)") from err
    for topic, st in stream.stats.items():
        known = report.topics.get(topic)
        if known is None:
            report.topics[topic] = st
        else:
            known.messages += st.messages
            known.snapshots += st.snapshots
            known.skipped.update(st.skipped)
            known.entity = known.entity or st.entity
            known.note = known.note if st.note else ""


def _keep_compressed(bag: Any, conn: Any, data: bytes, items: list[Any]) -> None:
    """Store a CompressedImage's JPEG/PNG bytes as they came (decoded only to filter): the
    stream does not grow in the LTM, and export writes the same bytes back."""
    msg = bag.deserialize(data, conn)
    for item in items:
        image = item.fields.get("image")
        if image is not None:
            item.fields["image"] = with_original(image, bytes(msg.data))

