"""Working memory: the newest snapshots of each entity, held in RAM.

Each entity keeps at most ``capacity`` snapshots. When a commit exceeds it, the oldest one
leaves WM and is offered to the entity's online filter chain; kept snapshots wait in
``pending`` until the consolidation thread has written them, so queries never miss them.
Everything here is guarded by the entity's own lock: a 30 Hz camera thread and a 100 Hz
joint-state thread never wait on each other.
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from robolethe.filters import Decision, FilterChain
from robolethe.ids import MemoryID
from robolethe.snapshot import FieldSpec


@dataclass
class EntityState:
    """WM contents, filter state and bookkeeping of one entity.

    Attributes:
        id: the entity.
        capacity: WM capacity in snapshots (0: every snapshot goes straight to the filters).
        chain: the online filter chain with its per-entity state.
        schema: field types fixed so far (from the LTM and this session's commits).
        wm: ``(time_ns, fields)`` oldest first.
        pending: kept snapshots not yet on disk, time → fields, oldest first.
        newest_ns: the newest time committed or stored (commits must be newer).
        block: how many WM snapshots the chain decides at once (1: one at a time); more
            than 1 where the chain decides blocks (:mod:`robolethe.filters.batch`).
        ahead: the verdicts of the oldest ``len(ahead)`` WM snapshots, decided before they
            leave (see ``on_arrival``; else when the first of them leaves).
        on_arrival: snapshots are decided as they enter WM (each one, or a block once
            ``block`` undecided ones are there), not as they leave. Where the chain's verdicts
            depend on nothing but the entity's snapshots in order (no filter learns from
            stored sizes, which arrive from the writer at their own pace), this gives the same
            verdicts: the chain decides every snapshot, oldest first, either way. It is
            cheaper: the commit's data is still in the CPU's cache, where on leaving a
            100-snapshot WM it is not (docs/decisions/004_verdicts_on_arrival.md).
    """

    id: MemoryID
    capacity: int
    chain: FilterChain
    schema: dict[str, FieldSpec]
    newest_ns: int | None
    wm: deque[tuple[int, dict[str, Any]]] = field(default_factory=deque)
    pending: dict[int, dict[str, Any]] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)
    block: int = 1
    on_arrival: bool = False
    ahead: deque[tuple[bool, list[Decision]]] = field(default_factory=deque)
    #: Time spent in this entity's online filters (see ``Memory.filter_seconds``).
    filter_seconds: float = 0.0
    #: Snapshots that left WM in this session (every SAMPLE_EVERY-th is size-sampled).
    offered: int = 0

    def recent(self) -> list[tuple[int, dict[str, Any], str]]:
        """Pending then WM snapshots, ascending in time, tagged with their source.

        Call with ``lock`` held. Everything here is newer than everything already in the LTM.
        """
        out = [(t, f, "pending") for t, f in self.pending.items()]
        out.extend((t, f, "wm") for t, f in self.wm)
        return out
