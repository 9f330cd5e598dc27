"""Replay: any recording through a policy into a new LTM, as the robot would have kept it.

A recording (an LTM, a simulator episode folder, or a ROS 1 / ROS 2 / MCAP bag) goes through
the policy's online stage and, if the policy has offline steps or a byte budget, one
``sleep``, into a new LTM::

    report = replay("run.mcap", "run.table1-6.ltm", policy="table1-6")
    print(report.summary())

The code paths are the robot's own: a bag is committed by :func:`robolethe.io.ingest` (its
topic map, its out-of-order handling); an LTM's stored snapshots are committed in time order
to a :class:`~robolethe.Memory` with the policy; the offline pass is
:func:`robolethe.offline.sleep.sleep`. So the output's ledger says why each snapshot is gone, and
``robolethe info`` / ``export`` / ``evaluate`` read it like any LTM.

The input is only read. The output is written under a temporary name and renamed when the
replay (and the sleep) succeeded; an output that would replace the input is refused.
"""

from __future__ import annotations

import os
import time
import warnings
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from robolethe.feed import Item, feed
from robolethe.io.atomic import atomic_output, refuse_overlap
from robolethe.io.errors import BagError
from robolethe.judge.recording import (
    RecordingLike,
    describe_recordings,
    in_time_order,
    open_recording,
    recording_name,
    recording_paths,
)
from robolethe.policy import Policy
from robolethe.store import SQLiteReader, exclusive, open_ltm

if TYPE_CHECKING:
    from robolethe.judge.fidelity import FidelityReport
    from robolethe.offline.sleep import Encoders, SleepReport

__all__ = ["EntityReplay", "ReplayReport", "replay"]


@dataclass
class EntityReplay:
    """What a replay did to one entity.

    Attributes:
        entity: the entity (text).
        recorded: snapshots the recording holds (for a bag read directly: those offered).
        recorded_bytes: their stored bytes (``exact`` False: estimated, see
            :func:`robolethe.offline.evict.raw_bytes_of`).
        offered: snapshots offered to the online filters.
        kept_online: of those, kept by the online filters.
        stored: snapshots the output holds after the sleep.
        stored_bytes: their stored bytes.
        skipped: snapshots the memory refused (reason → count), e.g. NaN in a compared field.
        reconstructed: recorded snapshots whose images were decoded from a latent (the
            input had dropped the raw images); they are replayed as decoded.
    """

    entity: str
    recorded: int = 0
    recorded_bytes: int = 0
    exact: bool = True
    offered: int = 0
    kept_online: int = 0
    stored: int = 0
    stored_bytes: int = 0
    skipped: Counter[str] = field(default_factory=Counter)
    reconstructed: int = 0

    @property
    def kept_share(self) -> float:
        """Stored snapshots over recorded ones."""
        return self.stored / self.recorded if self.recorded else 0.0

    @property
    def bytes_share(self) -> float:
        """Stored bytes over the recording's bytes."""
        return self.stored_bytes / self.recorded_bytes if self.recorded_bytes else 0.0

    def to_json(self) -> dict[str, Any]:
        return {"entity": self.entity, "recorded": self.recorded,
                "recorded_bytes": self.recorded_bytes, "recorded_bytes_exact": self.exact,
                "offered": self.offered, "kept_online": self.kept_online,
                "stored": self.stored, "stored_bytes": self.stored_bytes,
                "kept_share": self.kept_share, "bytes_share": self.bytes_share,
                "skipped": dict(self.skipped), "reconstructed": self.reconstructed}


@dataclass
class ReplayReport:
    """What a replay did: per entity, and the time each stage took (wall seconds)."""

    source: str
    kind: str
    out: Path
    policy: str
    entities: list[EntityReplay] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)
    sleep: SleepReport | None = None
    fidelity: FidelityReport | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def recorded(self) -> int:
        return sum(e.recorded for e in self.entities)

    @property
    def stored(self) -> int:
        return sum(e.stored for e in self.entities)

    @property
    def recorded_bytes(self) -> int:
        return sum(e.recorded_bytes for e in self.entities)

    @property
    def stored_bytes(self) -> int:
        return sum(e.stored_bytes for e in self.entities)

    def to_json(self) -> dict[str, Any]:
        return {"source": self.source, "kind": self.kind, "out": str(self.out),
                "policy": self.policy, "seconds": self.seconds,
                "recorded": self.recorded, "stored": self.stored,
                "recorded_bytes": self.recorded_bytes, "stored_bytes": self.stored_bytes,
                "entities": [e.to_json() for e in self.entities],
                "sleep": self.sleep.to_json() if self.sleep is not None else None,
                "fidelity": self.fidelity.to_json() if self.fidelity is not None else None,
                "notes": self.notes}

    def summary(self) -> str:
        """A table for people: per entity, snapshots and bytes recorded and kept."""
        from robolethe.cli_util import human_bytes

        stages = ", ".join(f"{k} {v:.1f} s" for k, v in self.seconds.items() if k != "total")
        lines = [f"{self.source} ({self.kind}) through policy {self.policy} → {self.out} in "
                 f"{self.seconds.get('total', 0.0):.1f} s ({stages})"]
        offline = self.sleep is not None
        head = ["entity", "recorded", "kept online"] + (["after sleep"] if offline else []) + [
            "kept share", "bytes kept", "bytes share"]
        rows = []
        for e in self.entities:
            approx = "" if e.exact else "≈"
            rows.append([e.entity, str(e.recorded), str(e.kept_online)]
                        + ([str(e.stored)] if offline else [])
                        + [f"{100 * e.kept_share:.1f} %",
                           f"{human_bytes(e.stored_bytes)} of {approx}"
                           f"{human_bytes(e.recorded_bytes)}",
                           f"{100 * e.bytes_share:.1f} %"])
        total_share = self.stored / self.recorded if self.recorded else 0.0
        bytes_share = self.stored_bytes / self.recorded_bytes if self.recorded_bytes else 0.0
        approx = "" if all(e.exact for e in self.entities) else "≈"
        rows.append(["all", str(self.recorded), str(sum(e.kept_online for e in self.entities))]
                    + ([str(self.stored)] if offline else [])
                    + [f"{100 * total_share:.1f} %",
                       f"{human_bytes(self.stored_bytes)} of {approx}"
                       f"{human_bytes(self.recorded_bytes)}", f"{100 * bytes_share:.1f} %"])
        lines += _table(head, rows)
        for e in self.entities:
            for why, n in e.skipped.most_common():
                lines.append(f"  {e.entity}: {n} snapshot(s) refused by the memory: {why}")
        lines += [f"  note: {n}" for n in self.notes]
        if self.fidelity is not None:
            lines += ["", self.fidelity.summary()]
        return "\n".join(lines)


def _table(head: list[str], rows: list[list[str]]) -> list[str]:
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]

    def line(cells: list[str]) -> str:
        return "  " + "  ".join(c.ljust(w) if i == 0 else c.rjust(w)
                                for i, (c, w) in enumerate(zip(cells, widths, strict=True)))

    return [line(head), *(line(r) for r in rows)]


def replay(source: RecordingLike, out: str | os.PathLike[str],
           policy: str | Path | Policy, *, encoder: Encoders = None, overwrite: bool = False,
           ledger: bool = True, fidelity: bool = False, topic_map: str | Path | None = None,
           offline: bool = True, progress: bool = False) -> ReplayReport:
    """Put a recording through ``policy`` (online stage, then a sleep if it has offline work)
    into the new LTM ``out`` (module docstring).

    Args:
        source: an LTM, an episode folder, or a bag (ROS 1 .bag, ROS 2 folder, .mcap, .db3);
            or several bags of one recording split into files, in time order.
        out: the LTM to write.
        policy: a preset name, a policy TOML path or a :class:`Policy`.
        encoder: a trained encoder (or model file) for a policy with an encoding step;
            without one, the newest encoder stored in an LTM recording is used.
        overwrite: replace an existing ``out``.
        ledger: record every forgetting decision in ``out``.
        fidelity: also measure how well ``out`` stands in for the recording
            (:func:`robolethe.judge.fidelity.fidelity`); a bag is then decoded once, into a
            temporary LTM, and replayed from it.
        topic_map: the topic map for a bag.
        offline: run the policy's offline pass (``False``: the online stage only; the
            output can be slept later with :func:`robolethe.offline.sleep.sleep`).
        progress: show progress bars.

    Returns:
        What was recorded, kept online and kept after the sleep, per entity.

    Raises:
        BagError: the input is not a recording, cannot be read, or ``out`` exists (without
            ``overwrite``) or would replace it; nothing is written then.
        PolicyError: a bad policy.
        SleepError: the policy needs an encoder and none is given or stored.
    """
    pol = Policy.load(policy)
    target = Path(out)
    kind, paths = describe_recordings(source, topic_map)
    refuse_overlap(target, [*recording_paths(source), *paths])
    for folder in (p for p in paths if p.is_dir()):
        if folder.resolve() in target.resolve().parents:
            raise BagError(f"the output {target} lies inside the bag folder {folder}, which "
                           "replay only reads; write it elsewhere")
    if target.exists() and not overwrite:
        raise BagError(f"{target} exists already; choose another output, or replace it "
                       "(--overwrite)")
    report = ReplayReport(recording_name(source), kind, target, pol.name)
    start = time.perf_counter()
    with exclusive(target), atomic_output(target, overwrite=True) as tmp, \
            _naming(tmp, target):
        if kind == "bag" and not fidelity:
            _replay_bag(paths, tmp, pol, report, ledger, topic_map, progress)
            if offline and pol.has_offline:
                _sleep(tmp, pol, encoder, report, progress)
            _fill_stored(tmp, report)
        else:
            t0 = time.perf_counter()
            with open_recording(source, progress=progress, topic_map=topic_map,
                                workdir=target.parent) as rec:
                if kind == "bag":
                    report.seconds["decode"] = time.perf_counter() - t0
                with open_ltm(rec.ltm) as store:
                    _replay_ltm(store, tmp, pol, report, ledger, progress)
                    needs_model = offline and any(r.offline.encoding is not None
                                                  for r in pol.rules)
                    model = encoder if encoder is not None or not needs_model else (
                        _stored_encoder(store))
                if offline and pol.has_offline:
                    _sleep(tmp, pol, model, report, progress)
                _fill_stored(tmp, report)
                if fidelity:
                    from robolethe.judge.fidelity import fidelity as measure

                    t0 = time.perf_counter()
                    report.fidelity = measure(rec.ltm, tmp, progress=progress)
                    report.fidelity.original = recording_name(source)
                    report.fidelity.kept = str(target)
                    report.seconds["fidelity"] = time.perf_counter() - t0
    report.seconds["total"] = time.perf_counter() - start
    return report


@contextmanager
def _naming(tmp: Path, target: Path) -> Iterator[None]:
    """Warnings of the memory, ingest and sleep name ``target``, not the temporary file the
    replay writes."""
    caught: list[warnings.WarningMessage] = []
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            yield
    finally:
        seen = set()
        for w in caught:
            text = str(w.message).replace(str(tmp), str(target))
            if (text, w.category) not in seen:
                seen.add((text, w.category))
                warnings.warn_explicit(text, w.category, w.filename, w.lineno)


def _replay_bag(bags: list[Path], tmp: Path, policy: Policy, report: ReplayReport, ledger: bool,
                topic_map: str | Path | None, progress: bool) -> None:
    """A bag straight through ingest with the policy (the robot's own path)."""
    from robolethe.io.ingest import ingest
    from robolethe.offline.evict import raw_bytes_of

    start = time.perf_counter()
    done = ingest(bags, tmp, policy=policy, topic_map=topic_map, ledger=ledger,
                  progress=progress)
    report.seconds["online"] = time.perf_counter() - start
    with open_ltm(tmp) as store:
        if not any(store.info(e).offered for e in store.entities()):
            raise BagError(f"{recording_name(bags)}: no message became a snapshot, nothing "
                           f"to replay ({_topics_said(done)})")
        for eid in store.entities():
            info = store.info(eid)
            e = EntityReplay(str(eid), recorded=info.offered, exact=False,
                             offered=info.offered, kept_online=info.kept_online)
            e.recorded_bytes = raw_bytes_of(info.offered, info.stored, info.stored_nbytes,
                                            info.offered_nbytes, info.sampled,
                                            info.sampled_nbytes)
            report.entities.append(e)
    for topic, st in done.topics.items():
        for why, n in st.skipped.items():
            report.notes.append(f"{topic}: {n} message(s) made no snapshot: {why}")
    for entity, n in done.out_of_order.items():
        report.notes.append(f"{entity}: {n} message(s) not newer than the entity's newest "
                            "were dropped")
    if report.entities:
        report.notes.append("recorded bytes of a bag are estimated (offered snapshots × mean "
                            "stored bytes of the kept ones); --fidelity decodes the bag into "
                            "an LTM first and gives them exactly")


def _topics_said(done: Any) -> str:
    said = [f"{t}: {st.note or 'no snapshot'}" for t, st in sorted(done.topics.items())]
    return "; ".join(said[:4]) + (" …" if len(said) > 4 else "") if said else "no topics"


def _replay_ltm(store: SQLiteReader, tmp: Path, policy: Policy, report: ReplayReport,
                ledger: bool, progress: bool) -> None:
    """An LTM's stored snapshots committed in time order to a Memory with the policy."""
    from robolethe.io.meta import read_topic_meta, write_topic_meta
    from robolethe.memory import Memory

    start = time.perf_counter()
    entities = store.entities()
    per: dict[str, EntityReplay] = {}
    for eid in entities:
        times, sizes = store.sizes(eid)
        per[str(eid)] = EntityReplay(str(eid), recorded=int(times.size),
                                     recorded_bytes=int(sizes.sum()))
    total = sum(e.recorded for e in per.values())
    if not total:
        raise BagError(f"{report.source} holds no snapshot to replay")
    # capacity 0: each snapshot is judged when committed, so RAM stays flat (decisions do
    # not depend on the capacity).
    def items() -> Iterator[Item]:
        for snap in in_time_order(store):
            if snap.reconstructed:
                per[str(snap.id)].reconstructed += 1
            yield snap.id, snap.time_ns, snap.fields or {}

    with Memory(tmp, policy=policy, capacity=0, ledger=ledger) as mem:
        fed = feed(mem, items(), on_refused="count", progress=progress, total=total)
        for entity, reasons in fed.refused_by_entity().items():
            per[entity].skipped.update(reasons)
        for eid in mem.store.entities():
            info = mem.store.info(eid)
            got = per.setdefault(str(eid), EntityReplay(str(eid)))
            got.offered, got.kept_online = info.offered, info.kept_online
    meta = read_topic_meta(store.path)
    if meta:
        write_topic_meta(tmp, meta)  # export writes the entities back to their topics
    report.entities = [per[str(e)] for e in entities]
    earlier = {str(e): store.info(e) for e in entities}
    forgot = {k: i.offered - i.stored for k, i in earlier.items() if i.offered > i.stored}
    if forgot:
        report.notes.append("the recording had forgotten some snapshots already (its own "
                            "policy): " + ", ".join(f"{k} stores {earlier[k].stored} of "
                                                    f"{earlier[k].offered}"
                                                    for k in sorted(forgot))
                            + "; the replay judges what it stores")
    report.seconds["online"] = time.perf_counter() - start
    if any(e.reconstructed for e in report.entities):
        report.notes.append("some recorded images were kept only as latents (keep_raw = "
                            "false) and were replayed as decoded reconstructions")


def _stored_encoder(store: SQLiteReader) -> Any:
    """The newest encoder the recording holds, or ``None``."""
    records = store.encoders()
    if not records:
        return None
    from robolethe.encoders.wae import TrainedEncoder

    return TrainedEncoder.from_bytes(store.encoder_weights(records[-1].id))


def _sleep(tmp: Path, policy: Policy, encoder: Any, report: ReplayReport,
           progress: bool) -> None:
    from robolethe.offline.sleep import sleep

    start = time.perf_counter()
    report.sleep = sleep(tmp, policy, encoder=encoder, progress=progress)
    report.seconds["sleep"] = time.perf_counter() - start


def _fill_stored(tmp: Path, report: ReplayReport) -> None:
    with open_ltm(tmp) as store:
        known = {e.entity: e for e in report.entities}
        for eid in store.entities():
            e = known.get(str(eid))
            if e is None:
                continue
            info = store.info(eid)
            e.stored, e.stored_bytes = info.stored, info.stored_nbytes
