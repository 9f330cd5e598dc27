"""What the viewer knows of a memory, read once into NumPy arrays and binned on request.

A 512 s episode holds about 118,000 snapshots and as many ledger rows; the page must open in
under a second, so nothing is sent per snapshot. :class:`MemoryIndex` reads, per entity, the
stored snapshots' times and bytes (:meth:`SQLiteReader.sizes`), the times that have latent
vectors, and the whole ledger (one query), then answers every timeline request with
``np.histogram``-style binning over the requested window. Individual snapshots are looked up
by binary search.

The ledger is read through a second read-only SQLite connection because the viewer needs the
order rows were written in (their ``rowid``), which :meth:`SQLiteReader.ledger` does not
give: offline decisions written between the same two online rows belong to one sleep run,
and the newest snapshot offered before that run is when (in the memory's time) it ran. The
LTM records no wall-clock time of a decision, so that is the best "time of the decision"
the file can tell.
"""

from __future__ import annotations

import math
import sqlite3
import threading
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from robolethe.errors import StoreError
from robolethe.ids import MemoryID
from robolethe.snapshot import FieldSpec
from robolethe.store.base import EntityInfo
from robolethe.store.reader import SQLiteReader

#: Mechanisms in the order the page stacks and colours them (unknown ones are appended).
MECHANISMS = ("none", "frequency", "similarity", "out_of_order", "decay", "latent", "budget")
#: Mechanisms decided by ``robolethe sleep`` (the rest are decided online, as a snapshot
#: leaves working memory).
OFFLINE = frozenset({"decay", "latent", "budget"})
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

    def to_json(self) -> dict[str, Any]:
        return {"mechanism": self.mechanism, "kept": self.kept, "score": self.score,
                "threshold": self.threshold, "offline": self.offline,
                "sleep_run": self.sleep_run}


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

    def to_json(self) -> dict[str, Any]:
        return {"number": self.number, "after_ns": self.after_ns,
                "judged_from_ns": self.judged_from_ns, "judged_to_ns": self.judged_to_ns,
                "forgotten": self.forgotten, "kept": self.kept}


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
        led_t, led_mech, led_score, led_thr, led_kept, led_run: every ledger row of the
            entity, sorted by time (mechanism as an index into :attr:`MemoryIndex.mechanisms`,
            ``NaN`` for no score, run ``-1`` for online rows).
        forgot_t, forgot_mech: each forgotten snapshot once (the row that forgot it).
    """

    id: MemoryID
    schema: dict[str, FieldSpec]
    info: EntityInfo
    stored_t: Ints
    stored_bytes: Ints
    latent_t: Ints
    rebuilt_t: Ints
    lossy_t: Ints
    led_t: Ints
    led_mech: NDArray[np.int16]
    led_score: Floats
    led_thr: Floats
    led_kept: NDArray[np.bool_]
    led_run: NDArray[np.int32]
    forgot_t: Ints
    forgot_mech: NDArray[np.int16]
    sleep_marks: dict[str, int]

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

    def rows_at(self, t: int, mechanisms: tuple[str, ...]) -> list[LedgerEntry]:
        lo, hi = np.searchsorted(self.led_t, [t, t + 1])
        out = []
        for i in range(int(lo), int(hi)):
            mech = mechanisms[int(self.led_mech[i])]
            run = int(self.led_run[i])
            out.append(LedgerEntry(mech, bool(self.led_kept[i]), _num(self.led_score[i]),
                                   _num(self.led_thr[i]), mech in OFFLINE,
                                   run if run >= 0 else None))
        return out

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


def _num(x: float) -> float | None:
    return None if math.isnan(x) else float(x)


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
            rows, rebuilt, lossy = _read_ledger(self.path)
            mechs = list(MECHANISMS)
            for m in sorted({r[3] for r in rows} - set(mechs)):
                mechs.append(m)
            code = {m: i for i, m in enumerate(mechs)}
            runs, run_of = _sleep_runs(rows)
            by_entity: dict[str, list[int]] = {}
            for i, r in enumerate(rows):
                by_entity.setdefault(r[1], []).append(i)
            entities: dict[str, EntityIndex] = {}
            for eid in ids:
                name = str(eid)
                t, nbytes = self.reader.sizes(eid)
                latent_t = self._latent_times(eid)
                idx = by_entity.get(name, [])
                sel = [rows[i] for i in idx]
                led_t = np.array([r[2] for r in sel], np.int64)
                order = np.argsort(led_t, kind="stable")
                led_t = led_t[order]
                led_mech = np.array([code[r[3]] for r in sel], np.int16)[order]
                led_score = np.array([np.nan if r[4] is None else r[4] for r in sel],
                                     np.float64)[order]
                led_thr = np.array([np.nan if r[5] is None else r[5] for r in sel],
                                   np.float64)[order]
                led_kept = np.array([bool(r[6]) for r in sel], np.bool_)[order]
                led_run = np.array([run_of.get(i, -1) for i in idx], np.int32)[order]
                # a snapshot is forgotten once; a kept online row may precede an offline verdict
                gone = np.flatnonzero(~led_kept)
                forgot_t, first = np.unique(led_t[gone], return_index=True)
                forgot_mech = led_mech[gone][first]
                entities[name] = EntityIndex(
                    eid, self.reader.schema(eid), self.reader.info(eid), t, nbytes, latent_t,
                    np.array(sorted(rebuilt.get(name, ())), np.int64),
                    np.array(sorted(lossy.get(name, ())), np.int64),
                    led_t, led_mech, led_score, led_thr, led_kept, led_run,
                    forgot_t.astype(np.int64), forgot_mech, self.reader.sleep_marks(eid))
            self.mechanisms = tuple(mechs)
            self.entities = entities
            self.sleep_runs = runs
            self._signature = signature

    def _latent_times(self, eid: MemoryID) -> Ints:
        times, _, _ = self.reader.latents(eid)
        return np.asarray(times, np.int64)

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

    def summary(self) -> dict[str, Any]:
        start, end = self.span()
        entities = []
        for name, e in self.entities.items():
            forgotten = {self.mechanisms[int(m)]: int(c) for m, c in
                         zip(*np.unique(e.forgot_mech, return_counts=True), strict=True)}
            info = e.info.to_json()
            entities.append({
                "id": name, "fields": info["fields"], "image_field": e.image_field,
                "stored": int(e.stored_t.size), "stored_bytes": int(e.stored_bytes.sum()),
                "offered": e.info.offered, "kept_online": e.info.kept_online,
                "forgotten_offline": e.info.forgotten_offline,
                "forgotten": int(e.forgot_t.size), "forgotten_by": forgotten,
                # forgotten without a ledger row (Memory(ledger=False) keeps counters only)
                "forgotten_unlogged": max(0, e.info.offered - int(e.stored_t.size)
                                          - int(e.forgot_t.size)),
                "encoded": int(e.latent_t.size), "latent_only": int(e.rebuilt_t.size),
                "lossy": int(e.lossy_t.size),
                "sleep_marks": e.sleep_marks,
                "first_ns": info["first_ns"], "last_ns": info["last_ns"],
            })
        return {"path": str(self.path), "file_bytes": self.reader.file_size(),
                "start_ns": start, "end_ns": end, "mechanisms": list(self.mechanisms),
                "offline_mechanisms": sorted(OFFLINE), "entities": entities,
                "sleep_runs": [r.to_json() for r in self.sleep_runs]}

    def timeline(self, start_ns: int, end_ns: int, bins: int) -> dict[str, Any]:
        """Counts per bin over ``[start_ns, end_ns)``: stored, forgotten by mechanism, encoded,
        and the stored bytes held by snapshots up to each bin's end (budget use by time)."""
        edges = np.linspace(start_ns, end_ns, bins + 1)
        out: dict[str, Any] = {"start_ns": start_ns, "end_ns": end_ns, "bins": bins,
                               "entities": {}}
        total_bytes = np.zeros(bins, np.int64)
        for name, e in self.entities.items():
            stored = _count(e.stored_t, edges)
            forgotten: dict[str, list[int]] = {}
            for m in np.unique(e.forgot_mech):
                counts = _count(e.forgot_t[e.forgot_mech == m], edges)
                if counts.any():
                    forgotten[self.mechanisms[int(m)]] = counts.tolist()
            cum = np.concatenate([[0], np.cumsum(e.stored_bytes)])
            held = cum[np.searchsorted(e.stored_t, edges[1:], side="left")]
            total_bytes += held
            out["entities"][name] = {
                "stored": stored.tolist(), "forgotten": forgotten,
                "encoded": _count(e.latent_t, edges).tolist(),
                "latent_only": _count(e.rebuilt_t, edges).tolist(),
                "lossy": _count(e.lossy_t, edges).tolist(),
                "stored_in_window": int(stored.sum()),
                "forgotten_in_window": int(sum(sum(c) for c in forgotten.values())),
            }
        out["bytes_held"] = total_bytes.tolist()
        return out


def _count(times: Ints, edges: Floats) -> NDArray[np.int64]:
    """Times per bin; the last bin includes its right edge."""
    if not times.size:
        return np.zeros(edges.size - 1, np.int64)
    idx = np.searchsorted(times, edges, side="left")
    idx[-1] = np.searchsorted(times, edges[-1], side="right")
    return np.diff(idx).astype(np.int64)


LedgerRows = list[tuple[int, str, int, str, float | None, float | None, int]]


def _read_ledger(path: Path
                 ) -> tuple[LedgerRows, dict[str, list[int]], dict[str, list[int]]]:
    """Every ledger row in the order written (``(rowid, entity, t, mechanism, score,
    threshold, kept)``), and per entity the times of snapshots kept only as latents and of
    those with a field in a lossy codec."""
    try:
        conn = sqlite3.connect(f"file:{path}?mode=ro", uri=True, check_same_thread=False)
    except sqlite3.Error as err:
        raise StoreError(f"{path}: cannot open: {err}") from err
    try:
        names = dict(conn.execute("SELECT id, name FROM entities").fetchall())
        rows = conn.execute("SELECT rowid, entity, t, mechanism, score, threshold, kept "
                            "FROM ledger ORDER BY rowid").fetchall()
        rebuilt: dict[str, list[int]] = {}
        for entity, t in conn.execute(
                "SELECT s.entity, s.t FROM snapshots s JOIN latents l ON l.snapshot = s.id "
                "WHERE NOT EXISTS (SELECT 1 FROM blobs b WHERE b.snapshot = s.id "
                "AND b.field = l.field)"):
            rebuilt.setdefault(str(names.get(entity, entity)), []).append(int(t))
        lossy: dict[str, list[int]] = {}
        for entity, t in conn.execute(
                "SELECT DISTINCT s.entity, s.t FROM snapshots s JOIN blobs b "
                f"ON b.snapshot = s.id WHERE b.codec IN ({','.join('?' * len(LOSSY_CODECS))})",
                LOSSY_CODECS):
            lossy.setdefault(str(names.get(entity, entity)), []).append(int(t))
    except sqlite3.Error as err:
        raise StoreError(f"{path}: cannot read the ledger: {err}") from err
    finally:
        conn.close()
    return [(int(r[0]), str(names.get(r[1], r[1])), int(r[2]), str(r[3]), r[4], r[5],
             int(r[6])) for r in rows], rebuilt, lossy


def _sleep_runs(rows: Iterable[tuple[int, str, int, str, Any, Any, int]]
                ) -> tuple[list[SleepRun], dict[int, int]]:
    """Group offline rows written between the same two online rows into sleep runs."""
    runs: list[SleepRun] = []
    run_of: dict[int, int] = {}
    newest_online: int | None = None
    current: SleepRun | None = None
    for i, (_, _, t, mech, _, _, kept) in enumerate(rows):
        if mech not in OFFLINE:
            newest_online = t if newest_online is None else max(newest_online, t)
            current = None
            continue
        if current is None:
            current = SleepRun(len(runs) + 1, newest_online, t, t)
            runs.append(current)
        current.judged_from_ns = min(current.judged_from_ns, t)
        current.judged_to_ns = max(current.judged_to_ns, t)
        if kept:
            current.kept += 1
        else:
            current.forgotten[mech] = current.forgotten.get(mech, 0) + 1
        run_of[i] = current.number
    return runs, run_of


__all__ = ["MECHANISMS", "OFFLINE", "EntityIndex", "LedgerEntry", "MemoryIndex", "SleepRun"]
