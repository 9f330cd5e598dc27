"""Filter: content-based bag filtering with a forgetting policy, streaming.

Each message of a judged topic is decoded into the same snapshot fields ingest would commit,
and the policy's online filters for its entity decide (the same
:class:`~robolethe.filters.FilterChain` a :class:`~robolethe.Memory` runs). A kept message is
copied to the output as its original bytes; a forgotten one is left out. Every other topic
(unmapped, unsupported, TF, or not named by ``topics``) passes through untouched, and so does
a message that cannot be judged (it does not decode into its entity's fields): filtering
never loses what it could not look at.

Memory stays bounded whatever the bag's size: one message at a time, the filters' reference
snapshots, and the chunk being read or written. The ledger is written beside the output as
CSV (``OUT.ledger.csv``), one row per decision::

    topic,receive_ns,entity,time_ns,mechanism,score,threshold,kept,note

Output and ledger are written under temporary names and renamed when complete.
"""

from __future__ import annotations

import csv
import fnmatch
import io
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from tqdm import tqdm

from robolethe.errors import SnapshotError
from robolethe.filters import FilterChain
from robolethe.io.atomic import atomic_output, refuse_overlap
from robolethe.io.convert import Skip
from robolethe.io.errors import BagError
from robolethe.io.reader import BagReader, sequence_of
from robolethe.io.stream import SnapshotStream, resolve_map
from robolethe.io.topicmap import TopicMap
from robolethe.io.writer import BagWriter, format_of
from robolethe.policy import Policy
from robolethe.snapshot import FieldSpec, normalise_fields, spec_of

if TYPE_CHECKING:
    from robolethe.memory import OutOfOrder

LEDGER_SUFFIX = ".ledger.csv"
LEDGER_COLUMNS = ("topic", "receive_ns", "entity", "time_ns", "mechanism", "score", "threshold",
                  "kept", "note")


def ledger_path(out: str | os.PathLike[str]) -> Path:
    """Where the ledger of a filtered bag goes: ``OUT.ledger.csv`` beside ``OUT``."""
    out = Path(out)
    return out.with_name(out.name + LEDGER_SUFFIX)


@dataclass
class TopicCounts:
    """Messages of one topic: read, written, and (judged topics) judged and kept."""

    topic: str
    entity: str = ""
    read: int = 0
    written: int = 0
    judged: int = 0
    unjudged: int = 0
    out_of_order: int = 0


@dataclass
class FilterReport:
    """What a filter run did.

    Attributes:
        out: the filtered bag; ``ledger``: its ledger (``None`` if turned off).
        messages_in, messages_out, bytes_in, bytes_out: messages and serialized bytes.
        seconds: wall time.
        topics: per topic counts.
        unjudged: reasons messages of judged topics passed through unjudged, with counts.
        warnings: what the user should know (a policy rule that matched no judged entity).
    """

    out: Path
    ledger: Path | None
    messages_in: int = 0
    messages_out: int = 0
    bytes_in: int = 0
    bytes_out: int = 0
    seconds: float = 0.0
    topics: dict[str, TopicCounts] = field(default_factory=dict)
    unjudged: dict[str, int] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    def summary(self) -> str:
        rate = self.messages_in / self.seconds if self.seconds > 0 else 0.0
        mbs = self.bytes_in / 1e6 / self.seconds if self.seconds > 0 else 0.0
        lines = [f"{self.out}: kept {self.messages_out} of {self.messages_in} messages "
                 f"({self.bytes_out / 1e6:.1f} of {self.bytes_in / 1e6:.1f} MB) in "
                 f"{self.seconds:.1f} s ({rate:.0f} msg/s, {mbs:.1f} MB/s)"]
        for topic, c in sorted(self.topics.items()):
            if c.judged or c.unjudged or c.out_of_order:
                lines.append(f"  {topic} → {c.entity}: kept {c.written} of {c.read}"
                             + (f" ({c.unjudged} passed unjudged)" if c.unjudged else "")
                             + (f" ({c.out_of_order} out of order, dropped)"
                                if c.out_of_order else ""))
            else:
                lines.append(f"  {topic}: passed through ({c.written})")
        for why, n in sorted(self.unjudged.items()):
            lines.append(f"  unjudged {n}: {why}")
        if self.ledger is not None:
            lines.append(f"  ledger: {self.ledger}")
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def filter_bag(source: str | os.PathLike[str], out: str | os.PathLike[str],
               policy: str | Path | Policy, *, topics: Sequence[str] | None = None,
               topic_map: TopicMap | str | Path | None = None, unknown: str | None = None,
               on_out_of_order: OutOfOrder = "drop", ledger: bool = True,
               storage: str | None = None, overwrite: bool = False, progress: bool = False
               ) -> FilterReport:
    """Copy a bag, leaving out the messages the policy's online filters forget.

    Args:
        source: the input bag (ROS 1 .bag, ROS 2 folder, .mcap or .db3).
        out: the output bag, of the input's kind (``.bag`` for ROS 1; ``.mcap``, ``.db3`` or
            a folder for ROS 2; see :mod:`robolethe.io.writer`).
        policy: a preset name, a policy TOML path or a :class:`Policy`.
        topics: judge only these topics (names or fnmatch patterns); the rest pass through.
        topic_map: as for :func:`robolethe.io.ingest`.
        unknown: ``"raw"`` also judges topics of unsupported types (by time only, in
            effect), ``"skip"`` passes them through.
        on_out_of_order: ``"drop"`` or ``"raise"`` for a message not newer than its entity's
            newest (as ingest does).
        ledger: write ``OUT.ledger.csv``.
        storage: storage of a ROS 2 bag folder output (default: the input's).
        overwrite: replace an existing output and ledger.
        progress: show a progress bar.

    Returns:
        What was read, judged and written.

    Raises:
        BagError: the input is missing, truncated or corrupt, a named topic is not in the
            bag, or the output kind cannot hold the input's messages unchanged; no output
            (and no ledger) is left behind then.
    """
    if on_out_of_order not in ("drop", "raise"):
        raise ValueError("on_out_of_order must be 'drop' or 'raise'")
    policy = Policy.load(policy)
    out = Path(out)
    refuse_overlap(out, [source])
    if ledger:
        refuse_overlap(ledger_path(out), [source])
    if not overwrite:
        for path in (out, ledger_path(out)) if ledger else (out,):
            if path.exists():
                raise BagError(f"{path} exists already; choose another output, or "
                               "overwrite it (--overwrite)")
    start = time.perf_counter()
    bag = BagReader(source)
    with bag:
        tmap = resolve_map(bag, topic_map)
        if unknown is not None:
            tmap = tmap.with_unknown(unknown)
        stream = SnapshotStream(bag, tmap, with_tf=False)
        judged = _judged_topics(bag, stream, topics)
        if storage is None and bag.kind == "ros2" and format_of(out) == "ros2":
            storage = bag.storage
        report = FilterReport(out, ledger_path(out) if ledger else None)
        if ledger:
            with atomic_output(ledger_path(out), overwrite=overwrite) as ledger_tmp:
                with ledger_tmp.open("w", newline="", encoding="utf-8") as handle:
                    _run(bag, stream, judged, policy, out, storage or "mcap", overwrite,
                         on_out_of_order, handle, report, progress)
        else:
            _run(bag, stream, judged, policy, out, storage or "mcap", overwrite,
                 on_out_of_order, None, report, progress)
    report.warnings += policy.unmatched_texts(
        sorted({c.entity for c in report.topics.values() if c.entity}), bag.name)
    report.seconds = time.perf_counter() - start
    return report


def _judged_topics(bag: BagReader, stream: SnapshotStream,
                   topics: Sequence[str] | None) -> set[str]:
    routed = set(stream.decoders)
    if not topics:
        return routed
    chosen: set[str] = set()
    present = {c.topic for c in bag.connections}
    for pattern in topics:
        hits = {t for t in present if t == pattern or fnmatch.fnmatchcase(t, pattern)}
        if not hits:
            raise BagError(f"--topics {pattern}: no such topic in {bag.name} (topics: "
                           f"{', '.join(sorted(present))})")
        unusable = sorted(h for h in hits if h not in routed)
        if unusable and not (hits - set(unusable)):
            notes = "; ".join(f"{t}: {stream.stats[t].note or 'TF passes through'}"
                              for t in unusable)
            raise BagError(f"--topics {pattern}: cannot judge {notes}")
        chosen |= hits & routed
    return chosen


def _run(bag: BagReader, stream: SnapshotStream, judged: set[str], policy: Policy, out: Path,
         storage: str, overwrite: bool, on_out_of_order: OutOfOrder, ledger: io.TextIOBase | None,
         report: FilterReport, progress: bool) -> None:
    rows = csv.writer(ledger) if ledger is not None else None
    if rows is not None:
        rows.writerow(LEDGER_COLUMNS)
    chains: dict[str, FilterChain] = {}
    schemas: dict[str, dict[str, FieldSpec | None]] = {}
    newest: dict[str, int] = {}
    with BagWriter(out, storage=storage, overwrite=overwrite) as writer:
        out_conns = {c.id: writer.add_like(c, bag.typestore) for c in bag.connections}
        for c in bag.connections:
            report.topics.setdefault(c.topic, TopicCounts(c.topic))
        with tqdm(total=bag.message_count or None, unit="msg", unit_scale=True,
                  disable=not progress, desc=Path(bag.paths[0]).name, leave=False) as bar:
            for conn, receive_ns, data in bag.messages():
                bar.update()
                counts = report.topics[conn.topic]
                counts.read += 1
                report.messages_in += 1
                report.bytes_in += len(data)
                keep = True
                if conn.topic in judged:
                    keep = _judge(stream, conn, receive_ns, data, policy, chains, schemas,
                                  newest, on_out_of_order, counts, report, rows)
                if keep:
                    writer.write(out_conns[conn.id], receive_ns, data, sequence_of(data))
                    counts.written += 1
        report.messages_out, report.bytes_out = writer.messages, writer.bytes


def _judge(stream: SnapshotStream, conn: Any, receive_ns: int, data: bytes, policy: Policy,
           chains: dict[str, FilterChain], schemas: dict[str, dict[str, FieldSpec | None]],
           newest: dict[str, int], on_out_of_order: OutOfOrder, counts: TopicCounts,
           report: FilterReport, rows: Any) -> bool:
    """Whether to keep one message of a judged topic (and its ledger rows)."""
    try:
        items = stream.convert(conn, receive_ns, data)
    except Skip as why:
        return _unjudged(str(why), conn.topic, receive_ns, counts, report, rows)
    item = items[0]
    key = str(item.entity)
    counts.entity = key
    where = f"{conn.topic}@{receive_ns}"
    try:
        fields = normalise_fields(item.fields, where)
        specs = {k: spec_of(v) for k, v in fields.items()}
        known = schemas.setdefault(key, specs)
        if known != specs:
            # The memory would reject it (an entity's fields never change): do not judge.
            raise SnapshotError(f"{where}: fields differ from the entity's first message "
                                "(size, type or set of fields changed)")
        chain = chains.get(key)
        if chain is None:
            chain = chains[key] = policy.chain_for(item.entity)
        chain.validate(where, fields)
    except SnapshotError as err:
        return _unjudged(str(err).split(": ", 1)[-1], conn.topic, receive_ns, counts, report,
                         rows)
    if key in newest and item.time_ns <= newest[key]:
        if on_out_of_order == "raise":
            raise BagError(f"{where}: snapshot time {item.time_ns} is not newer than "
                           f"{key}'s newest ({newest[key]})")
        counts.out_of_order += 1
        if rows is not None:
            rows.writerow((conn.topic, receive_ns, key, item.time_ns, "out_of_order",
                           item.time_ns, newest[key], 0, ""))
        return False
    counts.judged += 1
    kept, decisions = chain.decide(item.time_ns, fields)
    # As in Memory, "newest" advances on every in-order snapshot, kept or forgotten.
    newest[key] = item.time_ns
    if rows is not None:
        for d in decisions:
            rows.writerow((conn.topic, receive_ns, key, item.time_ns, d.mechanism,
                           "" if d.score is None else repr(d.score),
                           "" if d.threshold is None else repr(d.threshold), int(d.kept), ""))
    return kept


def _unjudged(why: str, topic: str, receive_ns: int, counts: TopicCounts, report: FilterReport,
              rows: Any) -> bool:
    counts.unjudged += 1
    report.unjudged[why] = report.unjudged.get(why, 0) + 1
    if rows is not None:
        rows.writerow((topic, receive_ns, counts.entity, "", "unjudged", "", "", 1, why))
    return True
