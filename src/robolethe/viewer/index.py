"""What the viewer knows of a memory, read once into NumPy arrays and binned on request.

A 512 s episode holds about 118,000 snapshots and as many ledger rows; the page must open in
under a second, so nothing is sent per snapshot. :class:`MemoryIndex` reads, per entity, the
stored snapshots' times and bytes (:meth:`SQLiteReader.sizes`), the times that have latent
vectors, and the whole ledger (one query), then answers every timeline request with
``np.histogram``-style binning over the requested window. Individual snapshots are looked up
by binary search.

The ledger is read through a second read-only SQLite connection, as columns in the order rows
were written in (their ``rowid``; packed and hot rows alike, through
:func:`robolethe.store.ledger_pack.read_ledger`), which :meth:`SQLiteReader.ledger` does not
give: offline decisions written between the same two online rows belong to one sleep run,
and the newest snapshot offered before that run is when (in the memory's time) it ran. The
LTM records no wall-clock time of a decision, so that is the best "time of the decision"
the file can tell.
"""

from __future__ import annotations

import math
import sqlite3
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from robolethe.errors import StoreError
from robolethe.ids import MemoryID
from robolethe.snapshot import FieldSpec
from robolethe.store import ledger_pack, schema
from robolethe.store.reader import SQLiteReader

#: Mechanisms in the order the page stacks and colours them (unknown ones are appended).
MECHANISMS = ("none", "frequency", "similarity", "sightings", "out_of_order", "decay",
              "latent", "budget", "tier")
#: Mechanisms decided by ``robolethe sleep`` (the rest are decided online, as a snapshot
#: leaves working memory).
OFFLINE = frozenset({"decay", "latent", "budget", "tier"})
#: Codecs that do not give back the recorded bytes (``store/codec.py``, format version 2).
LOSSY_CODECS = ("webp", "jpeg")

Ints = NDArray[np.int64]
Floats = NDArray[np.float64]


@dataclass(frozen=True)
class LedgerEntry:
    """One ledger row as the page shows it."""

    mechanism: str
    kept: bool
    score: float | None
    threshold: float | None
    offline: bool
    sleep_run: int | None
    detail: str | None = None

    def to_json(self) -> dict[str, Any]:
        return {"mechanism": self.mechanism, "kept": self.kept, "score": self.score,
                "threshold": self.threshold, "offline": self.offline,
                "sleep_run": self.sleep_run, "detail": self.detail}


@dataclass
class SleepRun:
    """Offline decisions written together: one ``robolethe sleep`` (or one step of it).

    Attributes:
        number: 1, 2, ... in the order they ran.
        after_ns: the newest snapshot offered before the run (the memory's time when it ran);
            ``None`` if nothing was offered before it.
        judged_from_ns, judged_to_ns: the snapshot times the run's decisions covered.
        forgotten: mechanism → snapshots forgotten.
        kept: decisions that kept a snapshot.
    """

    number: int
    after_ns: int | None
    judged_from_ns: int
    judged_to_ns: int
    forgotten: dict[str, int] = field(default_factory=dict)
    kept: int = 0
    first_rowid: int = 0
    last_rowid: int = 0

    def to_json(self) -> dict[str, Any]:
        return {"number": self.number, "after_ns": ns(self.after_ns),
                "judged_from_ns": ns(self.judged_from_ns), "judged_to_ns": ns(self.judged_to_ns),
                "forgotten": self.forgotten, "kept": self.kept}


#: Times from this on (1973-03-03) are taken as Unix epoch time, shown as wall-clock time;
#: earlier ones are a recording's own clock (a simulated episode starts at 0).
EPOCH_FROM_NS = 10**17


def ns(t: int | None) -> str | None:
    """A time as the page receives it: integer nanoseconds as decimal text. A JSON number is
    a float64 in the browser, which holds epoch nanoseconds (≈ 1.7·10¹⁸) only to a multiple
    of 256 ns; the page keeps times as text or BigInt and sends them back as they came."""
    return None if t is None else str(int(t))


@dataclass
class EntityIndex:
    """One entity: what is stored and what the ledger says was forgotten.

    Attributes:
        stored_t, stored_bytes: stored snapshots' times (ascending) and stored bytes.
        latent_t: stored snapshots that have a latent vector (ascending).
        rebuilt_t: of those, the ones whose raw field was dropped (``keep_raw = false``):
            recall decodes them from the latent.
        lossy_t: stored snapshots with a field in a lossy image codec (demoted to a lower
            storage tier).
        row: the entity's row in the file (its ledger rows are read by :meth:`MemoryIndex.
            rows_at` when a snapshot is opened).
        forgot_t, forgot_mech: each forgotten snapshot once, ascending, and the mechanism
            that forgot it (an index into :attr:`MemoryIndex.mechanisms`).
        gone_t, gone_at: snapshots a sleep deleted (they were stored until then): their
            times, and when the sleep ran (the newest offered time before it), by ``gone_t``.
    """

    id: MemoryID
    schema: dict[str, FieldSpec]
    counters: dict[str, int]
    stored_t: Ints
    stored_bytes: Ints
    latent_t: Ints
    rebuilt_t: Ints
    lossy_t: Ints
    row: int
    forgot_t: Ints
    forgot_mech: NDArray[np.int16]
    sleep_marks: dict[str, int]
    gone_t: Ints = field(default_factory=lambda: np.zeros(0, np.int64))
    gone_at: Ints = field(default_factory=lambda: np.zeros(0, np.int64))

    @property
    def image_field(self) -> str | None:
        """The field the page shows as a picture (the first that holds pixels)."""
        return next((name for name, spec in self.schema.items() if spec.is_pixels), None)

    def is_stored(self, t: int) -> bool:
        i = int(np.searchsorted(self.stored_t, t))
        return i < self.stored_t.size and int(self.stored_t[i]) == t

    def is_forgotten(self, t: int) -> bool:
        i = int(np.searchsorted(self.forgot_t, t))
        return i < self.forgot_t.size and int(self.forgot_t[i]) == t

    def has_latent(self, t: int) -> bool:
        i = int(np.searchsorted(self.latent_t, t))
        return i < self.latent_t.size and int(self.latent_t[i]) == t

    def is_rebuilt(self, t: int) -> bool:
        i = int(np.searchsorted(self.rebuilt_t, t))
        return i < self.rebuilt_t.size and int(self.rebuilt_t[i]) == t

    def is_lossy(self, t: int) -> bool:
        i = int(np.searchsorted(self.lossy_t, t))
        return i < self.lossy_t.size and int(self.lossy_t[i]) == t

    def stored_bytes_at(self, t: int) -> int | None:
        i = int(np.searchsorted(self.stored_t, t))
        if i < self.stored_t.size and int(self.stored_t[i]) == t:
            return int(self.stored_bytes[i])
        return None

    def neighbours(self, t: int, before: int, after: int) -> list[int]:
        """Stored times around ``t``: up to ``before`` at or before it, ``after`` after it."""
        i = int(np.searchsorted(self.stored_t, t, side="right"))
        lo, hi = max(0, i - before), min(self.stored_t.size, i + after)
        return [int(x) for x in self.stored_t[lo:hi]]

    def stored_at_or_before(self, t: int) -> int | None:
        i = int(np.searchsorted(self.stored_t, t, side="right"))
        return int(self.stored_t[i - 1]) if i else None

    def stored_after(self, t: int) -> int | None:
        i = int(np.searchsorted(self.stored_t, t, side="right"))
        return int(self.stored_t[i]) if i < self.stored_t.size else None

    def nearest_event(self, t: int, kind: str) -> int | None:
        """The stored (``kind="kept"``) or forgotten snapshot closest to ``t``."""
        times = self.stored_t if kind == "kept" else self.forgot_t
        if not times.size:
            return None
        i = int(np.searchsorted(times, t))
        cands = [int(times[j]) for j in (i - 1, i) if 0 <= j < times.size]
        return min(cands, key=lambda c: (abs(c - t), c))


class MemoryIndex:
    """Every entity of one LTM, indexed for the viewer (read-only).

    Args:
        reader: the open LTM.

    Raises:
        StoreError: the ledger cannot be read (a damaged file).
    """

    def __init__(self, reader: SQLiteReader) -> None:
        self.reader = reader
        self.path = Path(reader.path)
        self._lock = threading.Lock()
        self.mechanisms: tuple[str, ...] = MECHANISMS
        self.entities: dict[str, EntityIndex] = {}
        self.sleep_runs: list[SleepRun] = []
        self._signature: tuple[int, ...] = ()
        self._tiers_done = threading.Event()
        self.load()

    # --- loading ---------------------------------------------------------------------------

    def _file_signature(self) -> tuple[int, ...]:
        sig: list[int] = []
        for suffix in ("", "-wal"):
            p = Path(str(self.path) + suffix)
            try:
                st = p.stat()
                sig += [st.st_size, st.st_mtime_ns]
            except OSError:
                sig += [-1, -1]
        return tuple(sig)

    def refresh(self) -> bool:
        """Reload if the file changed since it was read (a live memory); ``True`` if it did."""
        if self._file_signature() == self._signature:
            return False
        self.load()
        return True

    def load(self) -> None:
        with self._lock:
            signature = self._file_signature()
            ids = self.reader.entities()
            with _FileView(self.path) as view:
                counters = view.counters()
                ledger = view.ledger()
                rebuilt = view.latent_only()
            # codes into the page's order already (MECHANISMS first, unknown ones after)
            mechs = list(ledger.mechanisms)
            mech = ledger.mech.astype(np.int16)
            runs = _sleep_runs(ledger, mech, tuple(mechs))
            offline_codes = [i for i, m in enumerate(mechs) if m in OFFLINE]
            order = np.lexsort((ledger.rowid, ledger.t, ledger.entity))
            ent_sorted = ledger.entity[order]
            entities: dict[str, EntityIndex] = {}
            old = self.entities
            for eid in ids:
                name = str(eid)
                row = counters.get(name, {}).get("row", -1)
                lo, hi = np.searchsorted(ent_sorted, [row, row + 1])
                sel = order[lo:hi]
                t, nbytes = self.reader.sizes(eid)
                # a snapshot is forgotten once; a kept online row may precede an offline verdict
                gone = sel[~ledger.kept[sel]]
                forgot_t, first = np.unique(ledger.t[gone], return_index=True)
                previous = old.get(name)
                verdicts = gone[first]
                offline = np.isin(mech[verdicts], offline_codes)
                gone_t = ledger.t[verdicts][offline]
                gone_at = _run_times(runs, ledger.rowid[verdicts][offline], gone_t)
                entities[name] = EntityIndex(
                    eid, self.reader.schema(eid), counters.get(name, {}), t, nbytes,
                    self._latent_times(eid), np.array(sorted(rebuilt.get(name, ())), np.int64),
                    previous.lossy_t if previous is not None else np.zeros(0, np.int64),
                    int(row), forgot_t.astype(np.int64), mech[gone][first],
                    self.reader.sleep_marks(eid), gone_t.astype(np.int64), gone_at)
            self.mechanisms = tuple(mechs)
            self.entities = entities
            self.sleep_runs = runs
            self._signature = signature
        self._scan_tiers()

    def _scan_tiers(self) -> None:
        """Find snapshots stored in a lossy codec, in the background: it reads every blob's
        row (about a second on a 512 s episode), and only the fidelity bands and the
        where-last-seen cache check need it (:meth:`wait_for_tiers`)."""
        self._tiers_done.clear()

        def scan() -> None:
            try:
                with _FileView(self.path) as view:
                    lossy = view.lossy()
                for name, e in list(self.entities.items()):
                    e.lossy_t = np.array(sorted(lossy.get(name, ())), np.int64)
            except (StoreError, sqlite3.Error):
                pass  # the fidelity band stays empty; every query still reads the file
            finally:
                self._tiers_done.set()

        threading.Thread(target=scan, name="robolethe-viewer-tiers", daemon=True).start()

    def rows_at(self, entity: EntityIndex, t: int) -> list[LedgerEntry]:
        """The ledger rows of one snapshot, in the order written (read from the file)."""
        with _FileView(self.path) as view:
            rows = view.rows_at(entity.row, t)
        out = []
        for rowid, mech, score, thr, kept, detail in rows:
            run = None
            if mech in OFFLINE:
                run = next((r.number for r in self.sleep_runs
                            if r.first_rowid <= rowid <= r.last_rowid), None)
            out.append(LedgerEntry(str(mech), bool(kept), score, thr, mech in OFFLINE, run,
                                   detail))
        return out

    def wait_for_tiers(self, timeout: float = 60.0) -> bool:
        """Wait until the lossy-codec scan is done; ``True`` if it is."""
        return self._tiers_done.wait(timeout)

    def _latent_times(self, eid: MemoryID) -> Ints:
        return self.reader.latent_times(eid)

    # --- questions -------------------------------------------------------------------------

    def entity(self, name: str) -> EntityIndex:
        """The entity named ``name``.

        Raises:
            KeyError: no such entity in the memory.
        """
        got = self.entities.get(name)
        if got is None:
            raise KeyError(name)
        return got

    def span(self) -> tuple[int, int]:
        """Oldest and newest time of any stored or forgotten snapshot (ns); (0, 1) if empty."""
        lo, hi = [], []
        for e in self.entities.values():
            for arr in (e.stored_t, e.forgot_t):
                if arr.size:
                    lo.append(int(arr[0]))
                    hi.append(int(arr[-1]))
        if not lo:
            return 0, 1
        start, end = min(lo), max(hi)
        return start, max(end, start + 1)

    def clock(self) -> str:
        """``"wall"``: the memory's times are Unix epoch time (a real recording's), shown as
        UTC dates and times; ``"relative"``: its own clock (a simulated episode's, from 0),
        shown as seconds."""
        return "wall" if self.span()[0] >= EPOCH_FROM_NS else "relative"

    def when(self, t: int) -> str:
        """A time in words, as the page shows it: a UTC date and time to the millisecond for
        wall-clock memories (:meth:`clock`), seconds for the others."""
        if self.clock() == "relative":
            return f"{t / 1e9:.3f} s"
        from datetime import UTC, datetime

        stamp = datetime.fromtimestamp(t // 1_000_000_000, UTC).strftime("%Y-%m-%d %H:%M:%S")
        return f"{stamp}.{t % 1_000_000_000 // 1_000_000:03d} UTC"

    def summary(self) -> dict[str, Any]:
        """Entities, counts and the time span; times as :func:`ns` text."""
        start, end = self.span()
        entities = []
        for name, e in self.entities.items():
            forgotten = {self.mechanisms[int(m)]: int(c) for m, c in
                         zip(*np.unique(e.forgot_mech, return_counts=True), strict=True)}
            c = e.counters
            entities.append({
                "id": name, "fields": {k: v.describe() for k, v in e.schema.items()},
                "image_field": e.image_field,
                "stored": int(e.stored_t.size), "stored_bytes": int(e.stored_bytes.sum()),
                "offered": c.get("offered", 0), "kept_online": c.get("kept_online", 0),
                "forgotten_offline": c.get("forgotten_offline", 0),
                "sampled": c.get("sampled", 0), "sampled_bytes": c.get("sampled_nbytes", 0),
                "forgotten": int(e.forgot_t.size), "forgotten_by": forgotten,
                # forgotten without a ledger row (Memory(ledger=False) keeps counters only)
                "forgotten_unlogged": max(0, c.get("offered", 0) - int(e.stored_t.size)
                                          - int(e.forgot_t.size)),
                "encoded": int(e.latent_t.size), "latent_only": int(e.rebuilt_t.size),
                "lossy": int(e.lossy_t.size), "sleep_marks": e.sleep_marks,
                "first_ns": ns(int(e.stored_t[0])) if e.stored_t.size else None,
                "last_ns": ns(int(e.stored_t[-1])) if e.stored_t.size else None,
            })
        return {"path": str(self.path), "file_bytes": self.reader.file_size(),
                "start_ns": ns(start), "end_ns": ns(end), "clock": self.clock(),
                "mechanisms": list(self.mechanisms),
                "offline_mechanisms": sorted(OFFLINE), "entities": entities,
                "sleep_runs": [r.to_json() for r in self.sleep_runs]}

    def timeline(self, start_ns: int, end_ns: int, bins: int) -> dict[str, Any]:
        """Counts per bin over ``[start_ns, end_ns)``: stored, forgotten by mechanism, encoded,
        and bytes: ``bytes_held``, what the memory holds now of the snapshots up to each bin's
        end; ``bytes_held_then``, what it held at that time (budget use over time): the same
        plus the snapshots a later sleep deleted, counted at the entity's mean stored size,
        since the file keeps no sizes of deleted snapshots. Online-forgotten snapshots were
        never stored, so neither counts them."""
        edges = np.linspace(start_ns, end_ns, bins + 1)
        out: dict[str, Any] = {"start_ns": ns(start_ns), "end_ns": ns(end_ns), "bins": bins,
                               "entities": {}}
        total_bytes = np.zeros(bins, np.int64)
        history = np.zeros(bins, np.int64)
        for name, e in self.entities.items():
            stored = _count(e.stored_t, edges)
            forgotten: dict[str, list[int]] = {}
            for m in np.unique(e.forgot_mech):
                counts = _count(e.forgot_t[e.forgot_mech == m], edges)
                if counts.any():
                    forgotten[self.mechanisms[int(m)]] = counts.tolist()
            cum = np.concatenate([[0], np.cumsum(e.stored_bytes)])
            ends = edges[1:]
            held = cum[np.searchsorted(e.stored_t, ends, side="left")]
            total_bytes += held
            # as it was then: also what a later sleep deleted, at the mean stored size
            mean = float(e.stored_bytes.mean()) if e.stored_bytes.size else 0.0
            order = np.argsort(e.gone_at, kind="stable")
            alive_then = (np.searchsorted(e.gone_t, ends, side="left")
                          - np.searchsorted(e.gone_at[order], ends, side="right"))
            history += held + np.round(np.maximum(alive_then, 0) * mean).astype(np.int64)
            out["entities"][name] = {
                "stored": stored.tolist(), "forgotten": forgotten,
                "encoded": _count(e.latent_t, edges).tolist(),
                "latent_only": _count(e.rebuilt_t, edges).tolist(),
                "lossy": _count(e.lossy_t, edges).tolist(),
                "stored_in_window": int(stored.sum()),
                "forgotten_in_window": int(sum(sum(c) for c in forgotten.values())),
            }
        out["bytes_held"] = total_bytes.tolist()
        out["bytes_held_then"] = history.tolist()
        return out


def _count(times: Ints, edges: Floats) -> NDArray[np.int64]:
    """Times per bin; the last bin includes its right edge."""
    if not times.size:
        return np.zeros(edges.size - 1, np.int64)
    idx = np.searchsorted(times, edges, side="left")
    idx[-1] = np.searchsorted(times, edges[-1], side="right")
    return np.diff(idx).astype(np.int64)


@dataclass
class _Ledger:
    """The whole ledger as columns, in the order it was written."""

    rowid: Ints
    entity: Ints
    t: Ints
    mech: NDArray[np.intp]
    mechanisms: list[str]
    kept: NDArray[np.bool_]


class _FileView:
    """A second read-only connection to the LTM, read as the current format (a file of an
    older version through :func:`schema.compat_views`, missing tables as empty)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            self.conn = sqlite3.connect(f"file:{path}?mode=ro", uri=True,
                                        check_same_thread=False)
            present = {str(r[0]) for r in self.conn.execute(
                "SELECT name FROM sqlite_master WHERE type = 'table'")}
            missing = [t for t in schema.TABLES if t not in present]
            if missing:
                schema.attach_missing(self.conn, missing)
            row = self.conn.execute("SELECT value FROM meta WHERE key = 'version'").fetchone()
            version = int(row[0]) if row is not None else 1
            if version < schema.VERSION:
                schema.compat_views(self.conn, version)
            self.names = {int(i): str(n) for i, n in
                          self.conn.execute("SELECT id, name FROM entities")}
        except (sqlite3.Error, ValueError, TypeError) as err:
            raise StoreError(f"{path}: cannot read it for the viewer: {err}") from err

    def __enter__(self) -> _FileView:
        return self

    def __exit__(self, *exc: object) -> None:
        self.conn.close()

    def _query(self, sql: str, params: tuple[Any, ...] = ()) -> list[Any]:
        try:
            return self.conn.execute(sql, params).fetchall()
        except sqlite3.Error as err:
            raise StoreError(f"{self.path}: cannot read it for the viewer: {err}") from err

    def counters(self) -> dict[str, dict[str, int]]:
        rows = self._query("SELECT id, name, offered, kept_online, offered_nbytes, "
                           "forgotten_offline, sampled, sampled_nbytes FROM entities")
        return {str(n): {"row": int(i), "offered": int(o), "kept_online": int(k),
                         "offered_nbytes": int(b), "forgotten_offline": int(f),
                         "sampled": int(sn), "sampled_nbytes": int(sb)}
                for i, n, o, k, b, f, sn, sb in rows}

    def ledger(self) -> _Ledger:
        """Every row's rowid, entity, time, mechanism and verdict, packed and hot rows in the
        order written (what the timeline needs; scores are read per snapshot by
        :meth:`rows_at`)."""
        try:
            cols = ledger_pack.read_ledger(self.conn, values=False)
        except (StoreError, sqlite3.Error) as err:
            raise StoreError(f"{self.path}: cannot read it for the viewer: {err}") from err
        # the page's mechanisms first, in its order; ones it does not know after, by name
        known = list(MECHANISMS)
        known += sorted(set(cols.mechanisms) - set(known))
        remap = np.array([known.index(m) for m in cols.mechanisms] or [0], np.intp)
        return _Ledger(cols.rowid, cols.entity, cols.t, remap[cols.mech], known, cols.kept > 0)

    def rows_at(self, entity_row: int, t: int
                ) -> list[tuple[int, str, float | None, float | None, int, str | None]]:
        """One snapshot's ledger rows: ``(rowid, mechanism, score, threshold, kept,
        detail)`` in the order written."""
        try:
            cols = ledger_pack.read_ledger(self.conn, entity_row, t)
        except (StoreError, sqlite3.Error) as err:
            raise StoreError(f"{self.path}: cannot read it for the viewer: {err}") from err
        return [(int(r), str(m), _finite(s), _finite(th), int(k), d)
                for r, _, _, m, s, th, k, d in cols.value_rows()]

    def latent_only(self) -> dict[str, list[int]]:
        """Per entity, the times of snapshots whose field survives only as a latent."""
        out: dict[str, list[int]] = {}
        for entity, t in self._query(
                "SELECT s.entity, s.t FROM snapshots s JOIN latents l ON l.snapshot = s.id "
                "WHERE NOT EXISTS (SELECT 1 FROM blobs b WHERE b.snapshot = s.id "
                "AND b.field = l.field)"):
            out.setdefault(self.names.get(int(entity), str(entity)), []).append(int(t))
        return out

    def lossy(self) -> dict[str, list[int]]:
        """Per entity, the times of snapshots with a field in a lossy codec."""
        out: dict[str, list[int]] = {}
        marks = ",".join("?" * len(LOSSY_CODECS))
        for entity, t in self._query(
                "SELECT DISTINCT s.entity, s.t FROM blobs b JOIN snapshots s ON s.id = "
                f"b.snapshot WHERE b.codec IN ({marks})", LOSSY_CODECS):
            out.setdefault(self.names.get(int(entity), str(entity)), []).append(int(t))
        return out


def _run_times(runs: list[SleepRun], rowids: Ints, times: Ints) -> Ints:
    """When the sleep run that wrote each row ran (its ``after_ns``; the snapshot's own time
    if nothing was offered before the run)."""
    if not rowids.size:
        return np.zeros(0, np.int64)
    firsts = np.array([r.first_rowid for r in runs], np.int64)
    after = np.array([r.after_ns if r.after_ns is not None else -1 for r in runs], np.int64)
    idx = np.clip(np.searchsorted(firsts, rowids, side="right") - 1, 0, len(runs) - 1)
    at = after[idx]
    return np.where(at < 0, times, np.maximum(at, times)).astype(np.int64)


def _finite(x: float | None) -> float | None:
    return None if x is None or (isinstance(x, float) and math.isnan(x)) else float(x)


def _sleep_runs(ledger: _Ledger, mech: NDArray[np.int16], mechanisms: tuple[str, ...]
                ) -> list[SleepRun]:
    """Group offline rows written between the same two online rows into sleep runs."""
    n = ledger.t.size
    if not n:
        return []
    offline_codes = [i for i, m in enumerate(mechanisms) if m in OFFLINE]
    off = np.isin(mech, offline_codes)
    starts = off & ~np.concatenate([[False], off[:-1]])
    number = np.cumsum(starts).astype(np.int32)
    # the newest online snapshot time written before each row
    online_t = np.where(off, np.iinfo(np.int64).min, ledger.t)
    newest = np.maximum.accumulate(online_t)
    runs: list[SleepRun] = []
    idx = np.flatnonzero(off)
    bounds = np.flatnonzero(np.diff(number[idx])) + 1
    for part in np.split(idx, bounds):
        if not part.size:
            continue
        first = int(part[0])
        before = int(newest[first - 1]) if first else np.iinfo(np.int64).min
        times = ledger.t[part]
        run = SleepRun(int(number[first]), None if before == np.iinfo(np.int64).min else before,
                       int(times.min()), int(times.max()))
        kept = ledger.kept[part]
        run.kept = int(kept.sum())
        codes, counts = np.unique(mech[part][~kept], return_counts=True)
        run.forgotten = {mechanisms[int(c)]: int(k) for c, k in zip(codes, counts, strict=True)}
        run.first_rowid, run.last_rowid = int(ledger.rowid[part[0]]), int(ledger.rowid[part[-1]])
        runs.append(run)
    return runs


__all__ = ["EPOCH_FROM_NS", "MECHANISMS", "OFFLINE", "EntityIndex", "LedgerEntry", "MemoryIndex",
           "SleepRun", "ns"]
