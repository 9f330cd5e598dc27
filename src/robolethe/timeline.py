"""The one query interface of a memory: a timeline of snapshots per entity.

:class:`~robolethe.Memory` (working memory and LTM as one), the LTM reader
(:func:`robolethe.open_ltm`) and the network client (:func:`robolethe.connect`) all
implement :class:`Timeline`; the evaluation, the exporters and the CLI ask only this of
whatever memory they are given. Times are integer nanoseconds, the time the data refers to.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Protocol, TypeVar, runtime_checkable

from robolethe.ids import IDLike, MemoryID
from robolethe.snapshot import Snapshot

__all__ = ["Timeline"]

#: A snapshot type (a fleet's snapshots carry their robot).
_S = TypeVar("_S", bound=Snapshot)


@runtime_checkable
class Timeline(Protocol):
    """What can be asked of any memory, per entity, in time."""

    def entities(self) -> list[MemoryID]:
        """Every entity held, in ID order."""
        ...

    def latest(self, entity: IDLike, with_data: bool = True) -> Snapshot | None:
        """The newest snapshot, or ``None`` if the entity has none."""
        ...

    def at_or_before(self, entity: IDLike, time_ns: int,
                     with_data: bool = True) -> Snapshot | None:
        """The newest snapshot at or before ``time_ns``."""
        ...

    def at_or_after(self, entity: IDLike, time_ns: int,
                    with_data: bool = True) -> Snapshot | None:
        """The oldest snapshot at or after ``time_ns``."""
        ...

    def nearest(self, entity: IDLike, time_ns: int, with_data: bool = True) -> Snapshot | None:
        """The snapshot closest in time to ``time_ns`` (the earlier one on a tie)."""
        ...

    def range(self, entity: IDLike, start_ns: int, end_ns: int,
              with_data: bool = True) -> list[Snapshot]:
        """Snapshots with ``start_ns <= t <= end_ns``, ascending."""
        ...

    def iter_backward(self, entity: IDLike, with_data: bool = True) -> Iterator[Snapshot]:
        """Every snapshot, newest first, lazily."""
        ...


def nearest_pick(before: _S | None, after: _S | None, time_ns: int) -> _S | None:
    """Of the snapshots at or before and at or after ``time_ns``, the closer (ties: earlier)."""
    if after is None or (before is not None
                         and time_ns - before.time_ns <= after.time_ns - time_ns):
        return before
    return after


def nearest_of(timeline: Timeline, entity: IDLike, time_ns: int,
               with_data: bool = True) -> Snapshot | None:
    """:meth:`Timeline.nearest` from ``at_or_before`` and ``at_or_after`` (ties: earlier)."""
    pick = nearest_pick(timeline.at_or_before(entity, time_ns, with_data=False),
                        timeline.at_or_after(entity, time_ns, with_data=False), time_ns)
    if pick is None or not with_data:
        return pick
    return timeline.at_or_before(entity, pick.time_ns, with_data=True)
