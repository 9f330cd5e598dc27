"""`Memory`: working memory, online forgetting and the long-term memory behind one interface.

Commits write, queries read; nothing else crosses the boundary::

    with Memory("robot.ltm", policy="table1-6") as mem:
        mem.commit("Vision/ImageRGB/head_camera/rgb", t_ns, {"image": rgb})
        snap = mem.at_or_before("RobotState/Localization/tiago/global_pose", t_ns)

A commit validates the snapshot, puts it into WM and, if WM is over capacity, the oldest
snapshot leaves through the online filters (their verdict is computed as a snapshot arrives
where it cannot differ, see ``EntityState.on_arrival``, and applied as it leaves). Kept
snapshots are written to the SQLite LTM by a background consolidation thread, so a commit
never waits on disk (unless the writer falls more than ``max_pending`` snapshots behind, when
commits wait for it rather than grow RAM without bound). ``flush()`` offers everything left
in WM and returns once all of it is on disk.
"""

from __future__ import annotations

import bisect
import itertools
import queue
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, get_args

import numpy as np

from robolethe.errors import OutOfOrderError, SnapshotError, StoreError, UnknownEntityError
from robolethe.filters.base import Decision
from robolethe.ids import IDLike, MemoryID, entity_id
from robolethe.policy import Policy
from robolethe.snapshot import Snapshot, check_time, normalise_fields, spec_of
from robolethe.store import LedgerRow, PendingWrite, SQLiteWriter
from robolethe.store.schema import SAMPLE_EVERY
from robolethe.store.writer import Synchronous, lower_thread_priority, thread_niceness
from robolethe.timeline import nearest_of
from robolethe.working import EntityState

__all__ = ["Memory", "OutOfOrder"]

#: What a commit older than the entity's newest does: raise OutOfOrderError, or be dropped.
OutOfOrder = Literal["raise", "drop"]
_OUT_OF_ORDER = get_args(OutOfOrder)
#: How long the writer lets snapshots gather after the first one arrives, in seconds, so it
#: writes them in one transaction: waking up for every offered snapshot costs the committing
#: thread the GIL, and the online filters with it (docs/decisions/007). ``flush()`` cuts it
#: short.
_LINGER_S = 0.02

#: Snapshots decided at once by a chain that can (:mod:`robolethe.filters.batch`: frequency and
#: similarity on a pose or joint vector), once this many have arrived in WM undecided.
FILTER_BLOCK = 64
#: Default ``background_niceness`` of :class:`Memory` (bench_core.py part 3 measures it).
BACKGROUND_NICENESS = 10


@dataclass
class _Offer:
    """One snapshot that left WM: its verdict, on its way to the writer."""

    state: EntityState
    time_ns: int
    fields: dict[str, Any] | None  # None: forgotten and not size-sampled
    decisions: list[Decision]
    nbytes: int
    sampled: bool = False  # in the size sample (store/schema.py SAMPLE_EVERY)
    kept: bool = False  # forgotten: ``fields`` is then only there for the size sample


class Memory:
    """An episodic memory: WM + online filters + LTM in one SQLite file.

    Args:
        path: the LTM file; created if missing, continued if it exists.
        policy: a preset name, a TOML path or a :class:`Policy`; ``"none"`` keeps everything.
        capacity: WM capacity per entity, in snapshots.
        capacities: capacity per part of the hierarchy, e.g. ``{"Vision/ImageRGB": 30}``;
            the most specific ID prefix wins over ``capacity``.
        ledger: record every forgetting decision (docs/ARCHITECTURE.md §Storage).
        background: consolidate in a background thread (``False``: in the committing thread).
        on_out_of_order: what to do with a snapshot not newer than its entity's newest:
            ``"raise"`` (default) raises :class:`OutOfOrderError`; ``"drop"`` forgets it and
            records that in the ledger.
        max_pending: kept snapshots allowed to wait for the writer before commits block.
        synchronous: SQLite durability, ``"NORMAL"`` (survives a killed process) or
            ``"FULL"`` (also a power cut).
        max_bytes: cap on the LTM file's size. Reaching it (like a full disk) stops
            consolidation with a :class:`StoreError` from the next ``commit``/``flush``; what
            was stored stays intact, and the unstored snapshots stay queryable in RAM.
        background_niceness: the nice value the consolidation thread and its image encoders
            run at (Linux, where a thread has its own; ignored elsewhere): writing to disk
            yields the CPU to the threads that commit, so a frame's comparison is not held up
            by the encoding of earlier frames. 0 keeps the committing thread's priority.
    """

    def __init__(self, path: str | Path, policy: str | Path | Policy = "none", *,
                 capacity: int = 100, capacities: Mapping[str, int] | None = None,
                 ledger: bool = True, background: bool = True,
                 on_out_of_order: OutOfOrder = "raise", max_pending: int = 1024,
                 synchronous: Synchronous = "NORMAL", max_bytes: int | None = None,
                 background_niceness: int = BACKGROUND_NICENESS) -> None:
        if on_out_of_order not in _OUT_OF_ORDER:
            raise ValueError(f"on_out_of_order must be one of {_OUT_OF_ORDER}")
        self.policy = Policy.load(policy)
        self._capacity = _check_capacity(capacity, "capacity")
        self._capacities = [(MemoryID.parse(k), _check_capacity(v, k))
                            for k, v in (capacities or {}).items()]
        self._ledger = ledger
        self._on_out_of_order = on_out_of_order
        if isinstance(background_niceness, bool) or not isinstance(background_niceness, int) \
                or not 0 <= background_niceness <= 19:
            raise ValueError("background_niceness must be an integer from 0 to 19, got "
                             f"{background_niceness!r}")
        self._niceness = background_niceness
        from robolethe.encoders import load_decoder  # cheap: torch loads on the first recall

        #: The LTM's writer; this memory holds the file's writer lock until :meth:`close`.
        self.store = SQLiteWriter(path, synchronous=synchronous, max_bytes=max_bytes,
                                  decoder=load_decoder)
        self._states: dict[MemoryID, EntityState] = {}
        self._ids: dict[str, MemoryID] = {}
        self._states_lock = threading.Lock()
        self._error: BaseException | None = None
        # Snapshots the store refused one by one (the rest of their batch is stored); the next
        # flush() reports them.
        self._failed: list[tuple[MemoryID, int, BaseException]] = []
        self._closed = False
        self._background = background
        self._queue: queue.Queue[_Offer | None] = queue.Queue(maxsize=max(1, max_pending))
        self._writer: threading.Thread | None = None
        self._hurry = threading.Event()  # set by flush(): write what is queued now
        #: Wall seconds spent in the online filters (the "online time added" of Table I).
        #: Wall time, as the paper measured: reading a thread's CPU clock is a system call
        #: that can cost more than a filter (docs/decisions/003).
        self.filter_seconds = 0.0
        #: The clock :attr:`filter_seconds` is read with (``time.thread_time`` gives the CPU
        #: time of the committing threads instead, without the waits for a core).
        self.clock: Callable[[], float] = time.perf_counter
        if background:
            self._writer = threading.Thread(target=self._write_loop, name="robolethe-consolidate",
                                            daemon=True)
            self._writer.start()

    # --- committing ----------------------------------------------------------------------

    def commit(self, entity: IDLike, time_ns: int, fields: Mapping[str, Any]) -> None:
        """Commit one snapshot of ``entity`` at ``time_ns`` (integer ns) to working memory.

        Arrays are kept by reference until they reach the LTM: do not modify them afterwards.

        Raises:
            InvalidIDError: ``entity`` is malformed or not an entity ID.
            SnapshotError: bad fields (type, empty array, changed shape or dtype, NaN/inf in
                a compared field) or bad time; nothing is stored and WM is unchanged.
            OutOfOrderError: the time is not newer than the entity's newest (by default).
            StoreError: background consolidation failed earlier.
        """
        self._check_usable()
        # Robots commit to a handful of entities thousands of times: parse each text once.
        eid = self._ids.get(entity) if isinstance(entity, str) else None
        if eid is None:
            eid = entity_id(entity)
            if isinstance(entity, str) and len(self._ids) < 100_000:
                self._ids[entity] = eid
        time_ns, where = check_time(eid, time_ns)
        values = normalise_fields(fields, where)
        state = self._state(eid)
        offers: list[_Offer] = []
        with state.lock:
            if state.schema and set(values) != set(state.schema):
                # A fixed field set keeps every filter comparing like with like.
                missing = sorted(set(state.schema) - set(values))
                extra = sorted(set(values) - set(state.schema))
                raise SnapshotError(
                    f"{where}: an entity's snapshots all have the same fields; this one "
                    + (f"lacks field {missing[0]!r}" if missing else "")
                    + (", and " if missing and extra else "")
                    + (f"has new field {extra[0]!r}" if extra else "")
                    + f" (fields: {', '.join(sorted(state.schema))})")
            new_specs = {}
            for name, value in values.items():
                spec = spec_of(value)
                if spec is None:  # normalise_fields refuses these; keep the types honest
                    raise SnapshotError(f"{where}: field {name!r} is not storable")
                known = state.schema.get(name)
                if known is None:
                    new_specs[name] = spec
                elif known != spec:
                    raise SnapshotError(f"{where}: field {name!r} is {spec.describe()}, but "
                                        f"this entity stores it as {known.describe()}")
            state.chain.validate(where, values)
            if state.newest_ns is not None and time_ns <= state.newest_ns:
                if self._on_out_of_order == "raise":
                    raise OutOfOrderError(f"{where}: not newer than the entity's newest "
                                          f"snapshot at {state.newest_ns} ns")
                offers.append(_Offer(state, time_ns, None,
                                     [Decision("out_of_order", False, float(time_ns),
                                               float(state.newest_ns))], _nbytes(values)))
            else:
                state.schema.update(new_specs)
                state.newest_ns = time_ns
                state.wm.append((time_ns, values))
                if state.on_arrival and len(state.wm) - len(state.ahead) >= state.block:
                    # Decided now, while the caller's data is still in the CPU's cache; the
                    # verdicts wait with their snapshots in WM (see EntityState.on_arrival).
                    self._decide_ahead(state)
                while len(state.wm) > state.capacity:
                    offers.append(self._leave(state))
        for offer in offers:
            self._send(offer)

    def _leave(self, state: EntityState) -> _Offer:
        """The oldest WM snapshot leaves through the filters (entity lock held).

        Its verdict is usually waiting: decided as it arrived (``state.on_arrival``) or with
        the block it belongs to (where the chain decides blocks at once, the verdicts of the
        next ``state.block`` WM snapshots are computed together: they leave WM in that order
        whatever comes later, and the chain's verdicts depend on nothing else). WM itself is
        unchanged by deciding ahead: each snapshot still leaves when a commit pushes it out.
        """
        if not state.ahead:
            self._decide_ahead(state)
        time_ns, fields = state.wm.popleft()
        kept, decisions = state.ahead.popleft()
        if kept:
            state.pending[time_ns] = fields
        sampled = state.offered % SAMPLE_EVERY == 0
        state.offered += 1
        return _Offer(state, time_ns, fields if kept or sampled else None, decisions,
                      _nbytes(fields), sampled, kept)

    def _decide_ahead(self, state: EntityState) -> None:
        """Decide the WM snapshots after those in ``state.ahead``: up to ``state.block`` of
        them where the chain decides blocks, else one (entity lock held)."""
        start = self.clock()
        first = len(state.ahead)
        if state.block > 1 and len(state.wm) - first > 1:
            items = list(itertools.islice(state.wm, first, first + state.block))
            state.ahead.extend(state.chain.decide_many([t for t, _ in items],
                                                       [f for _, f in items]))
        else:
            state.ahead.append(state.chain.decide(*state.wm[first]))
        spent = self.clock() - start
        self.filter_seconds += spent
        state.filter_seconds += spent

    def _send(self, offer: _Offer) -> None:
        if self._background:
            self._queue.put(offer)
        else:
            self._consolidate([offer])
            self._raise_if_failed()

    def flush(self) -> None:
        """Offer every WM snapshot to the filters and wait until all kept ones are stored.

        Raises:
            StoreError: consolidation failed; the message says how many snapshots are unstored.
        """
        self._check_usable()
        with self._states_lock:
            states = list(self._states.values())
        for state in states:
            with state.lock:
                offers = [self._leave(state) for _ in range(len(state.wm))]
            for offer in offers:
                self._send(offer)
        if self._background:
            self._hurry.set()
            self._queue.join()
            self._hurry.clear()
        self._raise_if_failed()
        self._raise_refused()

    def close(self) -> None:
        """Flush, stop the consolidation thread and close the LTM.

        Warns (:class:`~robolethe.policy.PolicyWarning`) of each policy rule that matched
        none of the entities committed in this session: a misspelt ``match`` does nothing.
        """
        if self._closed:
            return
        try:
            if self._error is None:
                self.flush()
                with self._states_lock:
                    committed = list(self._states)
                self.policy.warn_unmatched(committed, self.store.path)
        finally:
            self._closed = True
            if self._writer is not None:
                self._queue.put(None)
                self._writer.join()
            self.store.close()
        self._raise_if_failed()

    def __enter__(self) -> Memory:
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        self.close()

    # --- consolidation -------------------------------------------------------------------

    def _write_loop(self) -> None:
        if self._niceness:
            # relative to the committing thread's own priority
            lower_thread_priority(min(19, thread_niceness() + self._niceness))
        while True:
            item = self._queue.get()
            if item is None:
                self._queue.task_done()
                return
            batch = [item]
            raw = item.nbytes
            if not self._hurry.is_set():
                self._hurry.wait(_LINGER_S)
            # Batch whatever is already waiting: one transaction per batch, not per snapshot.
            while len(batch) < 512 and raw < 64 << 20:
                try:
                    nxt = self._queue.get_nowait()
                except queue.Empty:
                    break
                if nxt is None:
                    self._queue.put(None)  # handled once this batch is written
                    self._queue.task_done()
                    break
                batch.append(nxt)
                raw += nxt.nbytes
            self._consolidate(batch)
            for _ in batch:
                self._queue.task_done()

    def _consolidate(self, batch: list[_Offer]) -> None:
        """Write a batch; if it fails, write its snapshots one by one.

        An error of one snapshot is kept for the next :meth:`flush` to report, the others are
        stored. An error of the file itself (a full disk, ``max_bytes``, I/O) stops
        consolidation for good, but only after every snapshot that still fits is stored:
        the batch's transaction failed as a whole, so one by one stores up to the limit.
        """
        if self._error is not None:
            return
        try:
            self._write(batch)
            return
        except BaseException as err:  # noqa: BLE001 - surfaced by flush/commit
            if len(batch) == 1:
                self._refuse_or_stop(batch[0], err)
                return
        for offer in batch:
            if self._stopped():
                return
            try:
                self._write([offer])
            except BaseException as err:  # noqa: BLE001
                self._refuse_or_stop(offer, err)

    def _stopped(self) -> bool:
        return self._error is not None

    def _refuse_or_stop(self, offer: _Offer, err: BaseException) -> None:
        if _fatal(err):
            self._error = err
            return
        self._failed.append((offer.state.id, offer.time_ns, err))
        with offer.state.lock:
            offer.state.pending.pop(offer.time_ns, None)

    def _write(self, batch: list[_Offer]) -> None:
        kept = [PendingWrite(o.state.id, o.time_ns, o.fields, o.sampled) for o in batch
                if o.kept and o.fields is not None]
        # The size sample's forgotten snapshots: encoded as they would be stored, not stored.
        dropped = [PendingWrite(o.state.id, o.time_ns, o.fields) for o in batch
                   if o.sampled and not o.kept and o.fields is not None]
        sampled: dict[MemoryID, tuple[int, int]] = {}
        if dropped:
            try:
                sizes = self.store.encoded_size(dropped)
            except (StoreError, SnapshotError, ValueError, TypeError):
                sizes = []  # a forgotten snapshot that cannot be encoded is no error: no sample
            for snap, size in zip(dropped, sizes, strict=False):
                n, b = sampled.get(snap.entity, (0, 0))
                sampled[snap.entity] = (n + 1, b + size)
        counts: dict[MemoryID, list[int]] = {}
        rows: list[LedgerRow] = []
        ledger = self._ledger
        for o in batch:
            eid = o.state.id
            c = counts.get(eid)
            if c is None:
                c = counts[eid] = [0, 0, 0]
            c[0] += 1
            c[1] += o.kept
            c[2] += o.nbytes
            if ledger:
                t = o.time_ns
                rows.extend([LedgerRow(eid, t, d.mechanism, d.score, d.threshold, d.kept)
                             for d in o.decisions])
        sizes = self.store.write(kept, rows, {k: (v[0], v[1], v[2]) for k, v in counts.items()},
                                 sampled)
        for o in batch:
            if o.kept:
                with o.state.lock:
                    o.state.pending.pop(o.time_ns, None)
        self._report_sizes(kept, sizes)

    def _report_sizes(self, kept: list[PendingWrite], sizes: list[int]) -> None:
        """Tell filters that follow a byte rate what the snapshots they kept cost on disk."""
        per_entity: dict[MemoryID, list[int]] = {}
        for snap, size in zip(kept, sizes, strict=True):
            total = per_entity.setdefault(snap.entity, [0, 0])
            total[0] += 1
            total[1] += size
        for eid, (n, nbytes) in per_entity.items():
            state = self._states.get(eid)
            if state is not None and state.chain.wants_sizes and nbytes > 0:
                with state.lock:
                    state.chain.observe_stored(n, nbytes)

    def _check_usable(self) -> None:
        if self._closed:
            raise StoreError(f"{self.store.path}: the memory is closed")
        self._raise_if_failed()

    def _raise_refused(self) -> None:
        if not self._failed:
            return
        failed, self._failed = self._failed, []
        shown = "; ".join(f"{e}@{t}: {err}" for e, t, err in failed[:3])
        more = f" (and {len(failed) - 3} more)" if len(failed) > 3 else ""
        raise StoreError(f"{self.store.path}: {len(failed)} kept snapshot(s) could not be "
                         f"stored and are lost, the others are stored: {shown}{more}")

    def _raise_if_failed(self) -> None:
        if self._error is not None:
            unstored = sum(len(s.pending) for s in self._states.values())
            raise StoreError(f"{self.store.path}: consolidation failed, {unstored} kept "
                             f"snapshots are not stored: {self._error}") from self._error

    # --- entity state --------------------------------------------------------------------

    def _state(self, eid: MemoryID) -> EntityState:
        state = self._states.get(eid)
        if state is not None:
            return state
        with self._states_lock:
            state = self._states.get(eid)
            if state is None:
                state = self._new_state(eid)
                self._states[eid] = state
        return state

    def _new_state(self, eid: MemoryID) -> EntityState:
        chain = self.policy.chain_for(eid)
        newest = None
        schema = {}
        if self.store.has_entity(eid):
            schema = self.store.schema(eid)
            latest = self.store.latest(eid, with_data=False)
            newest = latest.time_ns if latest is not None else None
            # Continue a reopened LTM as if the session had never stopped: the filters
            # compare against what was kept last.
            if chain.filters and newest is not None:
                need = max(1, chain.history_needed)
                history = list(itertools.islice(
                    self.store.iter_backward(eid, with_data=chain.history_needed > 0, page=need),
                    need))
                for snap in reversed(history):
                    chain.prime(snap.time_ns, snap.fields or {})
        capacity = self._capacity_for(eid)
        state = EntityState(eid, capacity, chain, schema, newest)
        if chain.decides_blocks:
            state.block = FILTER_BLOCK  # see EntityState.on_arrival
        state.on_arrival = bool(chain.filters) and not chain.wants_sizes
        if chain.wants_sizes and newest is not None:
            info = self.store.info(eid)  # a reopened LTM: start from what its snapshots cost
            chain.observe_stored(info.stored, info.stored_nbytes)
        return state

    def _capacity_for(self, eid: MemoryID) -> int:
        best, depth = self._capacity, -1
        for prefix, cap in self._capacities:
            d = sum(n is not None for n in prefix.names)
            if prefix.contains(eid) and d > depth:
                best, depth = cap, d
        return best

    # --- queries -------------------------------------------------------------------------

    def filter_seconds_by_entity(self) -> dict[MemoryID, float]:
        """:attr:`filter_seconds` per entity (which sensor the online filters spend on)."""
        with self._states_lock:
            return {eid: st.filter_seconds for eid, st in self._states.items()}

    def entities(self) -> list[MemoryID]:
        """Entities in WM or LTM, in ID order."""
        with self._states_lock:
            known = set(self._states)
        return sorted(known | set(self.store.entities()))

    def _recent(self, entity: IDLike) -> tuple[MemoryID, list[tuple[int, Any, str]]]:
        eid = entity_id(entity)
        state = self._states.get(eid)
        if state is None:
            if not self.store.has_entity(eid):
                raise UnknownEntityError(f"no entity {eid} in this memory")
            return eid, []
        with state.lock:
            return eid, state.recent()

    @staticmethod
    def _snap(eid: MemoryID, item: tuple[int, Any, str], with_data: bool) -> Snapshot:
        t, fields, source = item
        return Snapshot(eid, t, dict(fields) if with_data else None, source=source)

    def _ltm(self, eid: MemoryID) -> bool:
        return self.store.has_entity(eid)

    def latest(self, entity: IDLike, with_data: bool = True) -> Snapshot | None:
        """The newest snapshot of ``entity`` (WM or LTM), or ``None`` if it has none."""
        eid, recent = self._recent(entity)
        if recent:
            return self._snap(eid, recent[-1], with_data)
        return self.store.latest(eid, with_data) if self._ltm(eid) else None

    def at_or_before(self, entity: IDLike, time_ns: int, with_data: bool = True) -> Snapshot | None:
        """The newest snapshot at or before ``time_ns``."""
        eid, recent = self._recent(entity)
        i = bisect.bisect_right([r[0] for r in recent], time_ns)
        if i > 0:
            return self._snap(eid, recent[i - 1], with_data)
        return self.store.at_or_before(eid, time_ns, with_data) if self._ltm(eid) else None

    def at_or_after(self, entity: IDLike, time_ns: int, with_data: bool = True) -> Snapshot | None:
        """The oldest snapshot at or after ``time_ns``."""
        eid, recent = self._recent(entity)
        if self._ltm(eid):
            got = self.store.at_or_after(eid, time_ns, with_data)
            if got is not None:
                return got
        i = bisect.bisect_left([r[0] for r in recent], time_ns)
        return self._snap(eid, recent[i], with_data) if i < len(recent) else None

    def nearest(self, entity: IDLike, time_ns: int, with_data: bool = True) -> Snapshot | None:
        """The snapshot closest in time to ``time_ns`` (the earlier one on a tie)."""
        return nearest_of(self, entity, time_ns, with_data)

    def range(self, entity: IDLike, start_ns: int, end_ns: int,
              with_data: bool = True) -> list[Snapshot]:
        """Snapshots with ``start_ns <= t <= end_ns``, ascending in time."""
        eid, recent = self._recent(entity)
        out = self.store.range(eid, start_ns, end_ns, with_data) if self._ltm(eid) else []
        stored = {s.time_ns for s in out}
        out.extend(self._snap(eid, r, with_data) for r in recent
                   if start_ns <= r[0] <= end_ns and r[0] not in stored)
        return out

    def iter_backward(self, entity: IDLike, with_data: bool = True) -> Iterator[Snapshot]:
        """Lazily yield every snapshot newest first: WM, then LTM page by page."""
        eid, recent = self._recent(entity)
        for item in reversed(recent):
            yield self._snap(eid, item, with_data)
        if self._ltm(eid):
            before = recent[0][0] if recent else None
            yield from self.store.iter_backward(eid, with_data, before_ns=before)

    def __repr__(self) -> str:
        return f"Memory({str(self.store.path)!r}, policy={self.policy.name!r})"


def _fatal(err: BaseException) -> bool:
    """An error of the LTM file (a full disk, ``max_bytes``, I/O: every later write would fail
    too), as opposed to an error of one snapshot."""
    return isinstance(err, StoreError) and isinstance(err.__cause__, sqlite3.OperationalError)


def _nbytes(fields: Mapping[str, Any]) -> int:
    return sum(v.nbytes if isinstance(v, np.ndarray) else 8 for v in fields.values())


def _check_capacity(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ValueError(f"WM capacity for {what} must be an integer >= 0, got {value!r}")
    return value
