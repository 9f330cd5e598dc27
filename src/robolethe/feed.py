"""The one replay core: a time-ordered stream of snapshots into a :class:`~robolethe.Memory`,
with the policy's offline pass at fixed stream times.

Every path that turns recorded data into a memory goes through :func:`feed`: ``ingest`` of a
bag (after its topic conversion), ``replay`` of an LTM, the experiment and the evaluation's
policy replays. So a decision depends only on the snapshots, their order and the sleep
times, never on which command produced them::

    with Memory("run.ltm", policy="budget-1pct", capacity=0) as mem:
        report = feed(mem, items, schedule=SleepSchedule.every(60.0, start_ns=t0))

Sleep times (:class:`SleepSchedule`): ``T_k = start + k · every`` for ``k ≥ 1``; the pass
for ``T_k`` runs before the first snapshot newer than ``T_k``, after the working memory is
flushed, with ``now = T_k``. With ``until_ns``, the times up to it that the stream did not
reach still run after the last snapshot; with ``at_end``, one more pass runs at the end
(``now = until_ns``, or the newest snapshot time).
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

from tqdm import tqdm

from robolethe.errors import OutOfOrderError, SnapshotError
from robolethe.ids import IDLike
from robolethe.memory import Memory

if TYPE_CHECKING:
    from robolethe.offline.sleep import Encoders

__all__ = ["FeedReport", "Item", "SleepSchedule", "feed", "refusal_reason"]

#: One snapshot of a stream: (entity, time in ns, fields).
Item = tuple[IDLike, int, Mapping[str, Any]]

_NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class SleepSchedule:
    """When the offline pass runs, in stream time (ns).

    Attributes:
        every_ns: nanoseconds between passes (> 0).
        start_ns: the time the first interval counts from (the first pass is at
            ``start_ns + every_ns``).
        until_ns: the stream's end: periodic passes up to it run even when the stream stops
            earlier (``None``: only those the stream reaches).
        at_end: one more pass after the last snapshot, at ``until_ns`` (or the newest time).
    """

    every_ns: int
    start_ns: int
    until_ns: int | None = None
    at_end: bool = True

    def __post_init__(self) -> None:
        if self.every_ns <= 0:
            raise ValueError(f"the sleep interval must be positive, got {self.every_ns} ns")

    @classmethod
    def every(cls, seconds: float, *, start_ns: int, until_ns: int | None = None,
              at_end: bool = True) -> SleepSchedule:
        """A schedule every ``seconds`` of stream time.

        Raises:
            ValueError: ``seconds`` is not a positive finite number.
        """
        if not (seconds > 0 and math.isfinite(seconds)):
            raise ValueError(f"sleep_every_s must be a positive number, got {seconds!r}")
        return cls(round(seconds * _NS_PER_S), start_ns, until_ns, at_end)


@dataclass
class FeedReport:
    """What :func:`feed` committed.

    Attributes:
        committed: snapshots the memory accepted (kept or forgotten by its filters).
        refused: per (entity, reason), snapshots the memory refused before storing anything
            (counted only with ``on_refused="count"``).
        sleeps: the ``now`` of every offline pass, in order.
        sleep_seconds: what the passes took, summed (as the sleep callable returns it).
    """

    committed: int = 0
    refused: Counter[tuple[str, str]] = field(default_factory=Counter)
    sleeps: list[int] = field(default_factory=list)
    sleep_seconds: float = 0.0

    def refused_by_entity(self) -> dict[str, Counter[str]]:
        """The refusals grouped per entity: entity → reason → count."""
        out: dict[str, Counter[str]] = {}
        for (entity, why), n in self.refused.items():
            out.setdefault(entity, Counter())[why] += n
        return out


def refusal_reason(err: SnapshotError) -> str:
    """A refusal's text without its snapshot's name and time, so equal reasons count
    together."""
    text = str(err)
    return text.split(": ", 1)[1] if ": " in text else text


def default_sleeper(mem: Memory, encoder: Encoders = None) -> Callable[[int], float]:
    """The policy's offline pass on the memory's open writer at ``now`` (no vacuum): returns
    its seconds."""
    from robolethe.offline.sleep import sleep

    def run(now_ns: int) -> float:
        return sleep(mem.store, mem.policy, encoder=encoder, now_ns=now_ns, reclaim=False,
                     progress=False).total_seconds

    return run


def feed(mem: Memory, stream: Iterable[Item], *, schedule: SleepSchedule | None = None,
         sleep: Callable[[int], float] | None = None, encoder: Encoders = None,
         on_refused: Literal["raise", "count"] = "raise",
         refused: Callable[[Item, SnapshotError], None] | None = None,
         progress: bool = False, total: int | None = None, desc: str = "replay") -> FeedReport:
    """Commit ``stream`` into ``mem`` in its order, sleeping on ``schedule``.

    Args:
        mem: an open memory (its policy decides).
        stream: the snapshots, in time order across entities.
        schedule: when the offline pass runs (``None``: never; the caller may sleep after).
        sleep: the offline pass for a time: called after the working memory is flushed,
            returns its seconds (default: :func:`robolethe.offline.sleep.sleep` with the
            memory's policy and ``encoder`` on the open writer).
        encoder: the trained encoder of the default sleep.
        on_refused: a snapshot the memory refuses (:class:`~robolethe.errors.SnapshotError`,
            e.g. NaN in a compared field): ``"raise"`` it, or ``"count"`` it and go on. An
            :class:`~robolethe.errors.OutOfOrderError` always raises (the memory's
            ``on_out_of_order`` says whether it is raised or dropped).
        refused: also called with each counted refusal.
        progress: show a progress bar (``total`` snapshots, titled ``desc``).

    Returns:
        What was committed, refused, and when the memory slept. The working memory is
        flushed at the end.
    """
    report = FeedReport()
    run_sleep = sleep if sleep is not None else default_sleeper(mem, encoder)

    def sleep_at(now_ns: int) -> None:
        mem.flush()
        report.sleep_seconds += run_sleep(now_ns)
        report.sleeps.append(now_ns)

    next_ns = schedule.start_ns + schedule.every_ns if schedule is not None else 0
    newest: int | None = None
    with tqdm(total=total, unit="snap", unit_scale=True, disable=not progress, desc=desc,
              leave=False) as bar:
        for item in stream:
            entity, time_ns, fields = item
            bar.update()
            if schedule is not None:
                while time_ns > next_ns:
                    sleep_at(next_ns)
                    next_ns += schedule.every_ns
            try:
                mem.commit(entity, time_ns, fields)
            except OutOfOrderError:
                raise
            except SnapshotError as err:
                if on_refused == "raise":
                    raise
                report.refused[(str(entity), refusal_reason(err))] += 1
                if refused is not None:
                    refused(item, err)
                continue
            report.committed += 1
            newest = time_ns if newest is None else max(newest, time_ns)
    if schedule is not None:
        if schedule.until_ns is not None:
            while next_ns < schedule.until_ns:
                sleep_at(next_ns)
                next_ns += schedule.every_ns
        if schedule.at_end:
            end = schedule.until_ns if schedule.until_ns is not None else newest
            if end is not None:
                sleep_at(end)
    mem.flush()
    return report
