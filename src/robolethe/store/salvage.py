"""Reading a damaged LTM around its damaged pages: what :func:`survey` reports as still
readable (``robolethe check``) and :mod:`.recover` copies into a new LTM.

SQLite reads a table through its b-tree; a damaged page makes every query that passes it
fail with "database disk image is malformed", although the rows on the other pages are
intact. Python's ``sqlite3`` has no recovery API (the ``sqlite3`` shell's ``.recover`` reads
raw pages), so this module reads each table by rowid and steps around the damage:

1. It reads rows in rowid order until SQLite fails. If the next row's rowid can still be
   found (only that row's own bytes, e.g. its overflow pages of a large blob, are damaged),
   that one row is lost. Otherwise the damaged page hides a range of rowids: the next rowid
   that can be reached is searched with gaps that double (1, 2, 4, … past the last row
   read), and the range in between is halved until every rowid in it that SQLite can reach
   is read. What stays unreadable is recorded as rowid ranges.
2. Every row read is checked before it is copied: values of the right types (text that is
   UTF-8), rows that belong together (a field of a stored snapshot of a known entity, a
   latent of a stored encoder), each blob decodes to its field's dtype and shape (as
   ``check --deep`` decodes it), each packed ledger chunk decodes to the rows its table row
   says. Snapshots whose rows of the snapshot table are unreadable are found in its
   ``(entity, t)`` index instead.
3. A snapshot is copied only whole: every field of its entity's schema as a blob or a
   latent. The others are lost, and counted.

The rows are copied as they are (same rowids, codecs and bytes; nothing is decoded and
encoded again) into a new LTM made by :class:`~robolethe.store.writer.SQLiteWriter`, under a
temporary name beside the output, renamed into place only once it is complete. So that
``robolethe check`` finds the new file consistent, lost snapshots are counted as forgotten
offline (``stored = kept online − forgotten offline``), ledger rows that contradict the
copied data (a forgotten verdict on a stored snapshot, a hot row also packed) are left out,
and a sleep mark is moved back before the first stored snapshot whose verdict was lost (the
next ``sleep`` judges it again). The new file's ``meta`` records what was recovered under
``robolethe.recovered``.

:func:`survey` runs the same reading without writing anything: what ``robolethe check``
reports as still readable.

Not recovered: a file whose first page (SQLite's header and its table of tables) is
destroyed, which SQLite cannot open at all; rows on damaged pages (their data is gone); an
entity whose own row is unreadable (its schema, without which its snapshots cannot be read;
they are counted as lost); and damage inside an encoder's weights, which SQLite does not see
and which shows only when a latent is decoded.
"""

from __future__ import annotations

import json
import math
import os
import sqlite3
from collections.abc import Callable, Generator, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from robolethe.errors import DamagedLTMError, InvalidIDError, StoreError
from robolethe.ids import MemoryID
from robolethe.snapshot import FieldSpec
from robolethe.store import codec, damage, ledger_pack, schema
from robolethe.store.lock import recover_journal

#: Rowids (and times) are SQLite integers.
_MIN = -(2**63)
_MAX = 2**63 - 1
#: Meta key of the record a recovered file keeps of its recovery (JSON).
RECOVERED_KEY = "robolethe.recovered"
#: Rows copied per transaction.
_BATCH = 512
#: Unreadable ranges kept per table (the count of rowids in them is kept whole).
_RANGES_KEPT = 20
#: Failed reads spent on one unreadable stretch of a table before the rest of it is given up
#: as one range (each is a fast query; this bounds a scan to well under a second).
_FAILED_READS = 4096
#: An unreadable range wider than this says nothing about how many rows it hid: it counts
#: as one lost row.
_DENSE = 4096


@dataclass
class TableSalvage:
    """What could be read of one table.

    Attributes:
        rows: rows read and copied.
        rejected: rows read but left out (values of the wrong type, rows that belong to
            nothing copied, duplicates, undecodable data).
        unreadable: rowid ranges ``(first, last)`` SQLite could not read (at most
            :data:`_RANGES_KEPT`; :attr:`unreadable_ranges` counts them all).
        unreadable_ranges: how many such ranges there were.
        missing: the table cannot be read at all (its name says why).
    """

    rows: int = 0
    rejected: int = 0
    unreadable: list[tuple[int, int]] = field(default_factory=list)
    unreadable_ranges: int = 0
    missing: str | None = None

    def lost_range(self, first: int, last: int) -> None:
        if self.unreadable and self.unreadable[-1][1] == first - 1:
            self.unreadable[-1] = (self.unreadable[-1][0], last)
            return
        self.unreadable_ranges += 1
        if len(self.unreadable) < _RANGES_KEPT:
            self.unreadable.append((first, last))

    @property
    def damaged(self) -> bool:
        return bool(self.unreadable_ranges or self.missing)

    def to_json(self) -> dict[str, Any]:
        return {"rows": self.rows, "rejected": self.rejected,
                "unreadable_rowids": [list(r) for r in self.unreadable],
                "unreadable_ranges": self.unreadable_ranges, "missing": self.missing}


@dataclass
class EntitySalvage:
    """What could be read of one entity's snapshots.

    Attributes:
        expected: snapshots its counters say are stored (kept online − forgotten offline).
        recovered: whole snapshots read (every field readable).
        incomplete: snapshot rows read whose fields are not all readable (lost).
        lost_times: times of lost snapshots that are known (at most 20).
    """

    name: str
    expected: int
    recovered: int = 0
    incomplete: int = 0
    lost_times: list[int] = field(default_factory=list)

    @property
    def lost(self) -> int:
        """Snapshots the counters say are stored that could not be read whole."""
        return max(self.expected - self.recovered, 0)

    def to_json(self) -> dict[str, Any]:
        return {"expected": self.expected, "recovered": self.recovered, "lost": self.lost,
                "incomplete": self.incomplete, "lost_times": self.lost_times}


@dataclass
class Salvage:
    """What :func:`survey` found readable in an LTM, or :func:`recover_ltm` copied from it.

    Attributes:
        path: the file read.
        entities: per entity (ID text), its snapshots.
        lost_entities: entity rows that cannot be read (their snapshots are lost).
        lost_entity_snapshots: snapshot rows read that belong to such an entity.
        tables: per table, what was read of it.
        ledger_rows: ledger decisions read (hot and packed).
        ledger_lost_rows: decisions known lost (packed chunks that do not decode, hot rows
            left out); rows on unreadable pages of the hot table are not counted here (see
            ``tables["ledger"]``).
        ledger_lost_chunks: packed chunks that could not be read.
        encoders: encoders read; ``encoders_lost``: encoder rows left out.
        notes: what else was done or found (counters adjusted, sleep marks moved back, …).
        output: the recovered LTM (``None`` for a survey).
        output_problems: what ``robolethe check`` found in the recovered LTM (none, normally).
    """

    path: Path
    entities: dict[str, EntitySalvage] = field(default_factory=dict)
    lost_entities: int = 0
    lost_entity_snapshots: int = 0
    tables: dict[str, TableSalvage] = field(default_factory=dict)
    ledger_rows: int = 0
    ledger_lost_rows: int = 0
    ledger_lost_chunks: int = 0
    encoders: int = 0
    encoders_lost: int = 0
    notes: list[str] = field(default_factory=list)
    output: Path | None = None
    output_problems: list[str] = field(default_factory=list)

    @property
    def snapshots(self) -> int:
        """Whole snapshots read, over every entity."""
        return sum(e.recovered for e in self.entities.values())

    @property
    def lost_snapshots(self) -> int:
        """Snapshots known stored that could not be read whole."""
        return sum(e.lost for e in self.entities.values()) + self.lost_entity_snapshots

    @property
    def complete(self) -> bool:
        """Everything the file says it holds was read (nothing lost)."""
        return not (self.lost_snapshots or self.lost_entities or self.ledger_lost_rows
                    or self.encoders_lost or any(t.damaged or t.rejected
                                                 for t in self.tables.values()))

    def lines(self, verb: str = "readable") -> list[str]:
        """A human summary: per entity what was read (``verb``) and lost, then the ledger
        and the tables' unreadable parts."""
        out = []
        for name, e in sorted(self.entities.items()):
            text = f"{name}: {e.recovered} of {e.expected} snapshots {verb}"
            if e.lost:
                text += f", {e.lost} lost"
                if e.lost_times:
                    more = ", …" if e.lost > len(e.lost_times) else ""
                    text += f" (at {', '.join(str(t) for t in e.lost_times[:5])}{more})"
            out.append(text)
        if self.lost_entities:
            out.append(f"{self.lost_entities} entity rows unreadable: "
                       f"{self.lost_entity_snapshots} of their snapshot rows found, all lost")
        ledger = f"ledger: {self.ledger_rows} decisions {verb}"
        if self.ledger_lost_rows or self.ledger_lost_chunks:
            ledger += (f", {self.ledger_lost_rows} lost ({self.ledger_lost_chunks} packed "
                       "chunks unreadable)")
        out.append(ledger)
        if self.encoders or self.encoders_lost:
            out.append(f"encoders: {self.encoders} {verb}"
                       + (f", {self.encoders_lost} lost" if self.encoders_lost else ""))
        for name, t in self.tables.items():
            if t.missing:
                out.append(f"table {name}: unreadable ({t.missing})")
            elif t.unreadable_ranges:
                ranges = ", ".join(f"{a}..{b}" if a != b else str(a) for a, b in t.unreadable)
                more = ", …" if t.unreadable_ranges > len(t.unreadable) else ""
                out.append(f"table {name}: {t.rows} rows read, rowids {ranges}{more} "
                           "unreadable")
        out += self.notes
        return out

    def to_json(self) -> dict[str, Any]:
        return {"path": str(self.path), "output": None if self.output is None else
                str(self.output), "complete": self.complete, "snapshots": self.snapshots,
                "lost_snapshots": self.lost_snapshots,
                "entities": {k: v.to_json() for k, v in sorted(self.entities.items())},
                "lost_entities": self.lost_entities,
                "lost_entity_snapshots": self.lost_entity_snapshots,
                "ledger_rows": self.ledger_rows, "ledger_lost_rows": self.ledger_lost_rows,
                "ledger_lost_chunks": self.ledger_lost_chunks, "encoders": self.encoders,
                "encoders_lost": self.encoders_lost,
                "tables": {k: v.to_json() for k, v in self.tables.items()},
                "notes": self.notes, "output_problems": self.output_problems}


# --- reading around damage ------------------------------------------------------------------

_READ_ERRORS = (sqlite3.DatabaseError, UnicodeDecodeError)


def _hidden(ranges: Sequence[tuple[int, int]]) -> int:
    """Rows that unreadable rowid ranges may have hidden (rowids are dense; a range too
    wide to be dense counts as one)."""
    return sum(b - a + 1 if b - a < _DENSE else 1 for a, b in ranges)


def _failed(err: BaseException) -> bool:
    """A read that failed because of the file's bytes (anything else is raised): damage,
    and a value too big for SQLite (a damaged length)."""
    return damage.is_damage(err) or isinstance(err, sqlite3.DataError) or isinstance(
        err, sqlite3.OperationalError) and ("malformed" in str(err) or "corrupt" in str(err))


class _Typed:
    """Rows of ``SELECT key, col, typeof(col), …`` with text decoded strictly (the source
    connection returns text as bytes, so a damaged text fails one row, not the read)."""

    def __init__(self, columns: Sequence[str]) -> None:
        self.columns = list(columns)
        self.select = ", ".join(f"{c}, typeof({c})" for c in self.columns)

    def row(self, raw: tuple[Any, ...]) -> tuple[Any, ...] | None:
        """``(key, value, …)``, or ``None`` where a text value is not UTF-8."""
        out: list[Any] = [raw[0]]
        for i in range(len(self.columns)):
            value, kind = raw[1 + 2 * i], raw[2 + 2 * i]
            if kind == b"text" and isinstance(value, bytes):
                try:
                    value = value.decode("utf-8")
                except UnicodeDecodeError:
                    return None
            out.append(value)
        return tuple(out)


class _Scanner:
    """Rows of one table (or index) in key order, read around damaged pages.

    ``source`` is what follows ``FROM`` (a table, maybe ``INDEXED BY`` an index), ``key`` an
    integer column the b-tree is ordered by (``rowid``, or ``t`` with ``where`` fixing the
    index's leading column), ``where`` extra conditions with their ``params``.
    """

    def __init__(self, conn: sqlite3.Connection, source: str, key: str, columns: Sequence[str],
                 report: TableSalvage, where: str = "", params: Sequence[Any] = ()) -> None:
        self.conn = conn
        self.typed = _Typed(columns)
        self.report = report
        self.params = tuple(params)
        cond = f"{where} AND " if where else ""
        cols = f"{key}, {self.typed.select}" if columns else key
        self.sql_from = f"SELECT {cols} FROM {source} WHERE {cond}{key} >= ? ORDER BY {key}"
        self.sql_one = f"SELECT {cols} FROM {source} WHERE {cond}{key} = ?"
        self.sql_seek = f"SELECT {key} FROM {source} WHERE {cond}{key} >= ? ORDER BY {key} LIMIT 1"
        self.sql_keys = (f"SELECT {key} FROM {source} WHERE {cond}{key} >= ? AND {key} < ? "
                         f"ORDER BY {key}")
        self.sql_one_key = f"SELECT {key} FROM {source} WHERE {cond}{key} = ?"
        self.rejected_text = 0

    def _seek(self, pos: int) -> tuple[bool, int | None]:
        """``(reachable, first key >= pos)``: whether SQLite can find the position."""
        try:
            got = self.conn.execute(self.sql_seek, (*self.params, pos)).fetchone()
        except _READ_ERRORS as err:
            if not _failed(err):
                raise
            return False, None
        if got is None:
            return True, None
        key = got[0]
        if not isinstance(key, int) or key < pos:  # a damaged page that still parses
            return False, None
        return True, key

    def _one(self, key: int) -> tuple[Any, ...] | None:
        try:
            raw = self.conn.execute(self.sql_one, (*self.params, key)).fetchone()
        except _READ_ERRORS as err:
            if not _failed(err):
                raise
            return None
        return None if raw is None else self._typed(raw)

    def _typed(self, raw: tuple[Any, ...]) -> tuple[Any, ...] | None:
        got = self.typed.row(raw) if self.typed.columns else (raw[0],)
        if got is None:
            self.rejected_text += 1
        return got

    def __iter__(self) -> Iterator[tuple[Any, ...]]:
        pos = _MIN
        while pos <= _MAX:
            last = yield from self._run(pos)
            if last is None:
                return
            # a read failed past ``last``: where is the next key SQLite can reach?
            pos = last + 1 if last < _MAX else _MAX
            reachable, key = self._seek(pos)
            if reachable:
                if key is None:
                    return
                row = self._one(key)  # only this row's own bytes are damaged?
                if row is None:
                    self.report.lost_range(key, key)
                else:
                    yield row
                if key >= _MAX:
                    return
                pos = key + 1
                continue
            ahead = self._gallop(pos)
            yield from self._halve(pos, _MAX + 1 if ahead is None else ahead)
            if ahead is None:
                return
            pos = ahead

    def _run(self, pos: int) -> Generator[tuple[Any, ...], None, int | None]:
        """Rows from ``pos`` on until the end (returns ``None``) or a failure (returns the
        last key read, or ``pos - 1``)."""
        last = pos - 1
        try:
            cur = self.conn.execute(self.sql_from, (*self.params, pos))
            for raw in cur:
                key = raw[0]
                if not isinstance(key, int) or key <= last:
                    continue  # out of order: a damaged page that still parses
                last = key
                row = self._typed(raw)
                if row is not None:
                    yield row
        except _READ_ERRORS as err:
            if not _failed(err):
                raise
            return last
        return None

    def _gallop(self, pos: int) -> int | None:
        """The first position after ``pos`` SQLite can reach, searched with doubling gaps
        (``None``: none up to the largest key)."""
        step = 1
        while pos + step <= _MAX:
            reachable, _ = self._seek(pos + step)
            if reachable:
                return pos + step
            step *= 2
        reachable, _ = self._seek(_MAX)
        return _MAX if reachable else None

    def _halve(self, lo: int, hi: int) -> Iterator[tuple[Any, ...]]:
        """Every row with ``lo <= key < hi`` SQLite can read: a range it cannot list is
        halved until the keys it hides are single ones (lost), lower half first. After
        :data:`_FAILED_READS` failed reads the rest of the range is recorded as one
        unreadable range (a damaged rightmost page makes every key past it unreadable,
        and keys such as times are too sparse to try one by one)."""
        todo = [(lo, hi)]
        failures = 0
        while todo:
            a, b = todo.pop()
            try:
                keys = [k for (k,) in self.conn.execute(self.sql_keys,
                                                        (*self.params, a, min(b, _MAX)))]
                if b > _MAX:  # the largest key itself (a half-open range cannot hold it)
                    keys += [k for (k,) in self.conn.execute(self.sql_one_key,
                                                             (*self.params, _MAX))]
            except _READ_ERRORS as err:
                if not _failed(err):
                    raise
                failures += 1
                if failures >= _FAILED_READS:
                    rest = [(a, b), *todo]
                    self.report.lost_range(min(r[0] for r in rest),
                                           min(max(r[1] for r in rest) - 1, _MAX))
                    return
                if b - a <= 1:
                    self.report.lost_range(a, a)
                else:
                    mid = a + (b - a) // 2
                    todo += [(mid, b), (a, mid)]  # the lower half first
                continue
            for k in keys:
                if not isinstance(k, int) or not a <= k < b:
                    continue
                row = self._one(k)
                if row is None:
                    self.report.lost_range(k, k)
                else:
                    yield row


# --- the copy -------------------------------------------------------------------------------

@dataclass
class _Entity:
    row: int
    eid: MemoryID
    fields: dict[str, FieldSpec]
    counters: list[int]  # offered, kept_online, offered_nbytes, forgotten, sampled, sampled_nbytes
    schema_text: str


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _valid_value(spec: FieldSpec, c: str, value: Any, decode: bool) -> bool:
    """Whether a stored value is what its field and codec say (decoded with ``decode``)."""
    if c not in codec.CODEC_TIERS:
        return False
    if spec.kind in ("int", "bool"):
        return c == spec.kind and _is_int(value)
    if spec.kind == "float":
        return c == "float" and (value is None or isinstance(value, float))
    if spec.kind == "str":
        return c == "str" and isinstance(value, str)
    if not isinstance(value, bytes) or c in ("int", "float", "bool", "str"):
        return False
    if c in codec.LOSSY_CODECS or c == "webp-lossless":
        if not spec.is_image:
            return False
    if c == "raw" and not decode:
        size = int(np.prod(spec.shape)) * np.dtype(spec.dtype).itemsize
        return len(value) == size
    if not decode:
        return True
    try:
        got = codec.decode(spec, c, value)
    except Exception:  # noqa: BLE001 - any failure to decode is a damaged value
        return False
    return tuple(getattr(got, "shape", ())) == tuple(spec.shape)


class SalvageCopy:
    """One pass over the source, writing what is readable into ``dst``."""

    def __init__(self, src: sqlite3.Connection, dst: sqlite3.Connection, salvage: Salvage,
                 keep_data: bool, decode: bool,
                 transaction: Callable[[], Any]) -> None:
        self.src = src
        self.dst = dst
        self.s = salvage
        self.keep_data = keep_data
        self.decode = decode
        self.transaction = transaction
        self.columns: dict[str, list[str]] = {}
        self.entities: dict[int, _Entity] = {}
        self.snap: dict[int, tuple[int, int]] = {}  # snapshot row → (entity row, t)
        self.fields: dict[int, set[str]] = {}  # snapshot row → fields with a blob
        self.sizes: dict[int, int] = {}  # snapshot row → stored bytes of its blobs
        self.sql_sizes: dict[int, int] = {}  # the same as SQLite's length() counts them
        self.latent: dict[int, tuple[str, int]] = {}  # snapshot row → (field, bytes)
        self.nbytes: dict[int, tuple[int, int | None]] = {}  # stored, recorded
        self.encoders: set[int] = set()
        self.unknown_entity_rows: set[int] = set()
        self._times: set[tuple[int, int]] = set()  # (entity row, t) copied

    # -- helpers --

    def table(self, name: str) -> TableSalvage:
        return self.s.tables.setdefault(name, TableSalvage())

    def scan(self, name: str, wanted: Sequence[str],
             defaults: dict[str, Any] | None = None) -> Iterator[dict[str, Any]]:
        """Rows of a source table as dicts of ``wanted`` columns (``rowid`` included);
        columns the file's version lacks take ``defaults``."""
        report = self.table(name)
        have = self.columns.get(name)
        if have is None:
            report.missing = "not in the file"
            return
        present = [c for c in wanted if c in have]
        fill = {c: (defaults or {}).get(c) for c in wanted if c not in have}
        scanner = _Scanner(self.src, f"main.{name}", "rowid", present, report)
        for row in scanner:
            got = dict(zip(["rowid", *present], row, strict=True))
            got.update(fill)
            yield got
        report.rejected += scanner.rejected_text

    def insert(self, sql: str, rows: list[tuple[Any, ...]]) -> None:
        if rows:
            with self.transaction():
                self.dst.executemany(sql, rows)

    # -- the tables, in the order their rows depend on each other --

    def run(self) -> None:
        self.read_columns()
        self.copy_meta()
        self.copy_entities()
        self.copy_encoders()
        self.copy_snapshots()
        self.snapshots_from_index()
        self.copy_blobs()
        self.copy_latents()
        self.keep_whole_snapshots()
        self.copy_uses()
        self.copy_ledger()
        self.copy_sleep_marks()
        self.fix_counters()

    def read_columns(self) -> None:
        try:
            tables = [t.decode("utf-8", "replace") if isinstance(t, bytes) else str(t)
                      for (t,) in self.src.execute(
                          "SELECT name FROM main.sqlite_master WHERE type = 'table'")]
            for t in tables:
                if t in schema.TABLES:
                    self.columns[t] = [
                        (c.decode("utf-8", "replace") if isinstance(c, bytes) else str(c))
                        for c in (r[1] for r in self.src.execute(
                            f"PRAGMA main.table_info({t})"))]
        except _READ_ERRORS as err:
            if not _failed(err):
                raise
            detail = f"its table of tables cannot be read, so no table can be: {err}"
            raise DamagedLTMError(f"{self.s.path} is damaged beyond recovery ({detail})",
                                  path=str(self.s.path), detail=detail) from err
        for t in ("entities", "snapshots", "blobs"):
            if t not in self.columns:
                raise damage.damaged(self.s.path, f"it has no {t} table")

    def copy_meta(self) -> None:
        rows = []
        for r in self.scan("meta", ["key", "value"]):
            if not isinstance(r["key"], str) or not isinstance(r["value"], str):
                self.table("meta").rejected += 1
                continue
            if r["key"] in ("format", "version", RECOVERED_KEY):
                continue
            rows.append((r["key"], r["value"]))
        self.table("meta").rows = len(rows)
        self.insert("INSERT OR REPLACE INTO meta VALUES (?, ?)", rows)

    def copy_entities(self) -> None:
        names = ["name", "schema", "offered", "kept_online", "offered_nbytes",
                 "forgotten_offline", "sampled", "sampled_nbytes"]
        report = self.table("entities")
        seen: set[str] = set()
        for r in self.scan("entities", names, {"sampled": 0, "sampled_nbytes": 0}):
            try:
                if not isinstance(r["name"], str) or not isinstance(r["schema"], str):
                    raise ValueError("not text")
                eid = MemoryID.parse(r["name"])
                loaded = json.loads(r["schema"])
                fields = {str(k): FieldSpec.from_json(v) for k, v in loaded.items()}
                counters = [r[c] for c in names[2:]]
                if not all(_is_int(c) and c >= 0 for c in counters) or str(eid) in seen:
                    raise ValueError("counters")
            except (InvalidIDError, ValueError, TypeError, KeyError, AttributeError):
                report.rejected += 1
                continue
            seen.add(str(eid))
            self.entities[int(r["rowid"])] = _Entity(int(r["rowid"]), eid, fields, counters,
                                                     r["schema"])
            self.s.entities[str(eid)] = EntitySalvage(str(eid), max(counters[1] - counters[3],
                                                                    0))
        report.rows = len(self.entities)
        self.s.lost_entities = report.rejected + _hidden(report.unreadable)
        self.insert("INSERT INTO entities (id, name, schema, offered, kept_online, "
                    "offered_nbytes, forgotten_offline, sampled, sampled_nbytes) VALUES "
                    "(?, ?, ?, ?, ?, ?, ?, ?, ?)",
                    [(e.row, str(e.eid), e.schema_text, *e.counters)
                     for e in self.entities.values()])

    def copy_encoders(self) -> None:
        report = self.table("encoders")
        rows: list[tuple[Any, ...]] = []
        for r in self.scan("encoders", ["hash", "kind", "config", "weights", "source"]):
            ok = (isinstance(r["hash"], str) and isinstance(r["kind"], str)
                  and isinstance(r["config"], str) and isinstance(r["weights"], bytes)
                  and (r["source"] is None or isinstance(r["source"], str)))
            try:
                ok = ok and isinstance(json.loads(r["config"]), dict)
            except ValueError:
                ok = False
            if not ok or any(h == r["hash"] for _, h, *_ in rows):
                report.rejected += 1
                continue
            rows.append((r["rowid"], r["hash"], r["kind"], r["config"],
                         r["weights"] if self.keep_data else b"", r["source"]))
            self.encoders.add(int(r["rowid"]))
        report.rows = len(rows)
        self.s.encoders = len(rows)
        self.s.encoders_lost = report.rejected + _hidden(report.unreadable)
        for row in rows:  # weights may be large: one transaction each
            self.insert("INSERT INTO encoders (id, hash, kind, config, weights, source) "
                        "VALUES (?, ?, ?, ?, ?, ?)", [row])

    def _add_snapshot(self, sid: int, entity: Any, t: Any, nbytes: Any, recorded: Any,
                      report: TableSalvage) -> tuple[Any, ...] | None:
        if not (_is_int(entity) and _is_int(t) and t >= 0 and _is_int(nbytes)
                and (recorded is None or _is_int(recorded))):
            report.rejected += 1
            return None
        if entity not in self.entities:
            report.rejected += 1
            self.s.lost_entity_snapshots += 1
            self.unknown_entity_rows.add(entity)
            return None
        if sid in self.snap or (entity, t) in self._times:
            report.rejected += 1
            return None
        self.snap[sid] = (entity, t)
        self._times.add((entity, t))
        self.nbytes[sid] = (nbytes, recorded)
        return sid, entity, t, nbytes, recorded

    def copy_snapshots(self) -> None:
        report = self.table("snapshots")
        batch: list[tuple[Any, ...]] = []
        for r in self.scan("snapshots", ["entity", "t", "nbytes", "recorded_nbytes"]):
            got = self._add_snapshot(int(r["rowid"]), r["entity"], r["t"], r["nbytes"],
                                     r["recorded_nbytes"], report)
            if got is not None:
                batch.append(got)
            if len(batch) >= _BATCH * 8:
                self._insert_snapshots(batch)
                batch = []
        self._insert_snapshots(batch)
        report.rows = len(self.snap)

    def _insert_snapshots(self, rows: list[tuple[Any, ...]]) -> None:
        self.insert("INSERT INTO snapshots (id, entity, t, nbytes, recorded_nbytes) VALUES "
                    "(?, ?, ?, ?, ?)", rows)

    def snapshots_from_index(self) -> None:
        """Snapshot rows on unreadable pages, found in the ``(entity, t)`` index (their
        stored bytes are counted again from their blobs)."""
        report = self.table("snapshots")
        if not report.unreadable_ranges:
            return
        index = self._index_of("snapshots", "entity, t")
        if index is None:
            return
        found: list[tuple[Any, ...]] = []
        scratch = TableSalvage()
        for row in self.entities:
            scanner = _Scanner(self.src, f"main.snapshots INDEXED BY {index}", "t", ["rowid"],
                               scratch, where="entity = ?", params=(row,))
            for t, sid in scanner:
                if _is_int(sid) and sid not in self.snap and (row, t) not in self._times:
                    got = self._add_snapshot(sid, row, t, 0, None, scratch)
                    if got is not None:
                        found.append(got)
        if found:
            self._insert_snapshots(found)
            for sid, *_ in found:
                self.nbytes[sid] = (-1, None)  # counted from the blobs
            self.s.notes.append(f"{len(found)} snapshot rows on unreadable pages were found in "
                                "the snapshots' index")
        report.rows = len(self.snap)

    def _index_of(self, table: str, columns: str) -> str | None:
        """The name of the file's index on ``table`` over exactly ``columns``."""
        try:
            for (name,) in self.src.execute("SELECT name FROM main.sqlite_master WHERE type = "
                                            "'index' AND tbl_name = ?", (table,)):
                text = name.decode("utf-8") if isinstance(name, bytes) else str(name)
                cols = ", ".join(
                    (c.decode() if isinstance(c, bytes) else str(c))
                    for c in (r[2] for r in self.src.execute(f"PRAGMA main.index_info({text})")))
                if cols == columns:
                    return text
        except (*_READ_ERRORS, ValueError) as err:
            if isinstance(err, ValueError) or _failed(err):
                return None
            raise
        return None

    def copy_blobs(self) -> None:
        report = self.table("blobs")
        batch: list[tuple[Any, ...]] = []
        for r in self.scan("blobs", ["snapshot", "field", "codec", "data"]):
            sid, name, c, value = r["snapshot"], r["field"], r["codec"], r["data"]
            where = self.snap.get(sid) if _is_int(sid) else None
            spec = (self.entities[where[0]].fields.get(name)
                    if where is not None and isinstance(name, str) else None)
            if (spec is None or not isinstance(c, str) or name in self.fields.get(sid, ())
                    or not _valid_value(spec, c, value, self.decode)):
                report.rejected += 1
                continue
            self.fields.setdefault(sid, set()).add(name)
            self.sizes[sid] = self.sizes.get(sid, 0) + codec.stored_size(value)
            self.sql_sizes[sid] = self.sql_sizes.get(sid, 0) + _sql_length(value)
            stored = value if self.keep_data or not isinstance(value, bytes) else b""
            batch.append((sid, name, c, stored))
            report.rows += 1
            if len(batch) >= _BATCH or self.keep_data and sum(
                    len(b[3]) for b in batch if isinstance(b[3], bytes)) > (64 << 20):
                self.insert("INSERT INTO blobs VALUES (?, ?, ?, ?)", batch)
                batch = []
        self.insert("INSERT INTO blobs VALUES (?, ?, ?, ?)", batch)

    def copy_latents(self) -> None:
        report = self.table("latents")
        batch: list[tuple[Any, ...]] = []
        for r in self.scan("latents", ["snapshot", "field", "encoder", "vec", "dtype", "scale"],
                           {"dtype": "float32", "scale": None}):
            sid, name, enc, vec = r["rowid"], r["field"], r["encoder"], r["vec"]
            where = self.snap.get(sid)
            ok = (where is not None and r["snapshot"] == sid and isinstance(name, str)
                  and name in self.entities[where[0]].fields and enc in self.encoders
                  and isinstance(vec, bytes) and len(vec) > 0
                  and r["dtype"] in codec.LATENT_DTYPES
                  and (r["scale"] is None or isinstance(r["scale"], float))
                  and not (r["dtype"] == "int8" and r["scale"] is None))
            if ok:
                try:
                    got = codec.unpack_latent(vec, r["dtype"], r["scale"])
                    ok = bool(got.size) and bool(np.all(np.isfinite(got)))
                except (StoreError, ValueError):
                    ok = False
            if not ok:
                report.rejected += 1
                continue
            self.latent[sid] = (name, len(vec))
            batch.append((sid, name, enc, vec, r["dtype"], r["scale"]))
            report.rows += 1
            if len(batch) >= _BATCH:
                self.insert("INSERT INTO latents (snapshot, field, encoder, vec, dtype, scale) "
                            "VALUES (?, ?, ?, ?, ?, ?)", batch)
                batch = []
        self.insert("INSERT INTO latents (snapshot, field, encoder, vec, dtype, scale) "
                    "VALUES (?, ?, ?, ?, ?, ?)", batch)

    def keep_whole_snapshots(self) -> None:
        """Drop the snapshots that lack a field; count what each entity has left; give the
        others their stored bytes."""
        doomed = []
        fixes = []
        for sid, (row, t) in self.snap.items():
            entity = self.entities[row]
            have = set(self.fields.get(sid, ()))
            if sid in self.latent:
                have.add(self.latent[sid][0])
            report = self.s.entities[str(entity.eid)]
            if not set(entity.fields) <= have or not entity.fields:
                doomed.append(sid)
                report.incomplete += 1
                if len(report.lost_times) < 20:
                    report.lost_times.append(t)
                continue
            report.recovered += 1
            stored, recorded = self.nbytes[sid]
            lat = self.latent.get(sid, ("", 0))[1]
            ours = self.sizes.get(sid, 0) + lat
            sqls = self.sql_sizes.get(sid, 0) + lat
            if stored not in (ours, sqls):
                fixes.append((ours, sid))
        for sid in doomed:
            del self.snap[sid]
        for table, column in (("blobs", "snapshot"), ("latents", "snapshot"),
                              ("snapshots", "id")):
            self.insert(f"DELETE FROM {table} WHERE {column} = ?", [(s,) for s in doomed])
        self.insert("UPDATE snapshots SET nbytes = ? WHERE id = ?", fixes)
        if self.keep_data and [f for f in fixes if self.nbytes[f[1]][0] >= 0]:
            self.s.notes.append(f"{len(fixes)} snapshots' stored bytes were counted again")
        for e in self.s.entities.values():
            e.lost_times.sort()

    def copy_uses(self) -> None:
        report = self.table("uses")
        rows = []
        for r in self.scan("uses", ["entity", "t", "used_ns"]):
            if r["entity"] in self.entities and _is_int(r["t"]) and _is_int(r["used_ns"]):
                rows.append((r["entity"], r["t"], r["used_ns"]))
            else:
                report.rejected += 1
        report.rows = len(rows)
        self.insert("INSERT INTO uses VALUES (?, ?, ?)", rows)

    def copy_ledger(self) -> None:
        """Hot rows and packed chunks; a rowid both packed and hot, or packed twice, is kept
        once (packed); a hot verdict "forgotten" on a copied snapshot is left out."""
        chunks = self.table("ledger_packed")
        packed: dict[int, list[tuple[int, int]]] = {}  # entity row → rowid ranges kept
        rowids: list[np.ndarray] = []
        stored = {(e, t) for e, t in self.snap.values()}
        n_packed = 0
        for r in self.scan("ledger_packed", ["entity", "min_t", "max_t", "min_rowid",
                                             "max_rowid", "n", "data"]):
            entity, data, n = r["entity"], r["data"], r["n"]
            ok = (entity in self.entities and isinstance(data, bytes)
                  and all(_is_int(r[c]) for c in ("min_t", "max_t", "min_rowid",
                                                  "max_rowid", "n")))
            got = None
            if ok:
                try:
                    got = ledger_pack.decode_chunk(data, entity)
                except StoreError:
                    got = None
            if got is not None and len(got):
                ok = (n, r["min_t"], r["max_t"], r["min_rowid"], r["max_rowid"]) == (
                    len(got), int(got.t.min()), int(got.t.max()), int(got.rowid[0]),
                    int(got.rowid[-1])) and bool(np.all(np.diff(got.rowid) > 0))
                ok = ok and not any(a <= r["max_rowid"] and r["min_rowid"] <= b
                                    for a, b in packed.get(entity, []))
            else:
                ok = False
            if not ok or got is None:
                chunks.rejected += 1
                self.s.ledger_lost_chunks += 1
                self.s.ledger_lost_rows += n if _is_int(n) and n > 0 else 0
                continue
            packed.setdefault(entity, []).append((r["min_rowid"], r["max_rowid"]))
            rowids.append(got.rowid)
            n_packed += len(got)
            self.insert("INSERT INTO ledger_packed (id, entity, min_t, max_t, min_rowid, "
                        "max_rowid, n, data) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                        [(r["rowid"], entity, r["min_t"], r["max_t"], r["min_rowid"],
                          r["max_rowid"], n, data)])
            chunks.rows += 1
        self.s.ledger_lost_chunks += _hidden(chunks.unreadable)
        taken = np.unique(np.concatenate(rowids)) if rowids else np.zeros(0, np.int64)

        def is_packed(rowid: int) -> bool:
            i = int(np.searchsorted(taken, rowid))
            return i < taken.size and int(taken[i]) == rowid

        hot = self.table("ledger")
        batch: list[tuple[Any, ...]] = []
        newest = int(taken[-1]) if taken.size else 0
        for r in self.scan("ledger", ["entity", "t", "mechanism", "score", "threshold", "kept",
                                      "detail"], {"detail": None}):
            rid, entity, t, kept, mech = r["rowid"], r["entity"], r["t"], r["kept"], \
                r["mechanism"]
            ok = (entity in self.entities and _is_int(t) and _is_int(kept)
                  and isinstance(mech, str) and not is_packed(rid)
                  and all(r[c] is None or isinstance(r[c], (int, float))
                          for c in ("score", "threshold"))
                  and (r["detail"] is None or isinstance(r["detail"], str))
                  and not (kept == 0 and mech != "out_of_order" and (entity, t) in stored))
            if not ok:
                hot.rejected += 1
                self.s.ledger_lost_rows += 1
                continue
            batch.append((rid, entity, t, mech, r["score"], r["threshold"], kept, r["detail"]))
            newest = max(newest, rid)
            hot.rows += 1
            if len(batch) >= _BATCH * 8:
                self._insert_hot(batch)
                batch = []
        self._insert_hot(batch)
        self.s.ledger_rows = n_packed + hot.rows
        seq = self._source_sequence()
        with self.transaction():
            self.dst.execute("DELETE FROM sqlite_sequence WHERE name = 'ledger'")
            self.dst.execute("INSERT INTO sqlite_sequence (name, seq) VALUES ('ledger', ?)",
                             (max(newest, seq),))

    def _insert_hot(self, rows: list[tuple[Any, ...]]) -> None:
        self.insert("INSERT INTO ledger (id, entity, t, mechanism, score, threshold, kept, "
                    "detail) VALUES (?, ?, ?, ?, ?, ?, ?, ?)", rows)

    def _source_sequence(self) -> int:
        try:
            got = self.src.execute("SELECT seq FROM main.sqlite_sequence WHERE name = "
                                   "'ledger'").fetchone()
        except _READ_ERRORS as err:
            if not _failed(err) and "no such table" not in str(err):
                raise
            return 0
        except sqlite3.OperationalError:
            return 0
        return int(got[0]) if got is not None and _is_int(got[0]) else 0

    def copy_sleep_marks(self) -> None:
        """Sleep marks, each moved back before the first copied snapshot it judged whose
        verdict was not copied (the next sleep judges it again)."""
        report = self.table("sleep_state")
        marks = []
        for r in self.scan("sleep_state", ["entity", "step", "judged_until"]):
            if (r["entity"] in self.entities and isinstance(r["step"], str)
                    and _is_int(r["judged_until"])):
                marks.append((r["entity"], r["step"], r["judged_until"]))
            else:
                report.rejected += 1
        report.rows = len(marks)
        moved = 0
        verdicts: dict[int, ledger_pack.LedgerColumns] = {}
        out = []
        for entity, step, until in marks:
            if entity not in verdicts:
                verdicts[entity] = ledger_pack.read_ledger(self.dst, entity, values=False)
            cols = verdicts[entity]
            judged = set()
            if step in cols.mechanisms:
                judged = set(cols.t[cols.mech == cols.mechanisms.index(step)].tolist())
            times = sorted(t for e, t in self.snap.values() if e == entity and t <= until
                           and t not in judged)
            if times:
                until = times[0] - 1
                moved += 1
            out.append((entity, step, until))
        self.insert("INSERT OR REPLACE INTO sleep_state VALUES (?, ?, ?)", out)
        if moved:
            self.s.notes.append(f"{moved} sleep marks moved back before snapshots whose "
                                "verdicts were lost (the next sleep judges them again)")

    def fix_counters(self) -> None:
        """Counters that add up over what was copied: lost snapshots count as forgotten."""
        stored: dict[int, int] = {}
        for e, _ in self.snap.values():
            stored[e] = stored.get(e, 0) + 1
        rows = []
        lost = fixed = 0
        for entity in self.entities.values():
            offered, kept, nbytes, forgotten, sampled, sampled_bytes = entity.counters
            n = stored.get(entity.row, 0)
            before = list(entity.counters)
            if kept - forgotten > n:
                lost += kept - forgotten - n
                forgotten = kept - n
            elif kept - forgotten < n:
                kept = n + forgotten
            offered = max(offered, kept)
            sampled = min(sampled, offered)
            entity.counters = [offered, kept, nbytes, forgotten, sampled, sampled_bytes]
            if entity.counters != before:
                rows.append((offered, kept, forgotten, sampled, entity.row))
                fixed += before[1] - before[3] < n or before[0] < kept or before[4] > sampled
        self.insert("UPDATE entities SET offered = ?, kept_online = ?, forgotten_offline = ?, "
                    "sampled = ? WHERE id = ?", rows)
        if lost:
            self.s.notes.append(f"{lost} lost snapshots are counted as forgotten offline")
        if fixed:
            self.s.notes.append(f"{fixed} entities' counters did not add up and were set to "
                                "what is stored")


def _sql_length(value: Any) -> int:
    """What SQLite's ``length()`` gives for a stored value (the writer counts bytes so)."""
    if isinstance(value, bytes):
        return len(value)
    if isinstance(value, str):
        return len(value)
    if value is None:
        return 0
    if isinstance(value, float):
        return len(repr(value)) if math.isfinite(value) else 0
    return len(str(value))


# --- entry points ---------------------------------------------------------------------------

def open_source(path: Path) -> sqlite3.Connection:
    """A read-only connection that returns text as bytes (decoded by the copy, row by row)."""
    if not path.exists():
        raise StoreError(f"{path}: no such LTM")
    if path.is_dir():
        raise StoreError(f"{path} is a folder, not an LTM file")
    if not damage.has_sqlite_header(path):
        from robolethe.errors import NotAnLTMError

        raise NotAnLTMError(f"{path} is not an SQLite file (if it was an LTM, its first page "
                            "is destroyed, and nothing of it can be read)")
    try:
        recover_journal(path)
    except StoreError:
        pass  # the read below says what it can
    try:
        conn = sqlite3.connect(f"file:{path}?mode=ro", uri=True, isolation_level=None,
                               check_same_thread=False)
        conn.text_factory = bytes
        conn.execute("PRAGMA cell_size_check = ON")
        conn.execute("PRAGMA busy_timeout = 10000")
    except sqlite3.Error as err:
        raise StoreError(f"{path}: cannot open: {err}") from err
    return conn


def read_format(conn: sqlite3.Connection, path: Path) -> None:
    """Refuse a file that is readable and says it is something else than an LTM."""
    from robolethe.errors import NotAnLTMError

    try:
        got = conn.execute("SELECT value FROM main.meta WHERE key = 'format'").fetchone()
    except _READ_ERRORS:
        return  # damaged: the tables decide
    except sqlite3.OperationalError as err:
        raise NotAnLTMError(f"{path} is an SQLite file but not a robolethe LTM ({err})"
                            ) from err
    if got is not None and got[0] != schema.FORMAT.encode():
        raise NotAnLTMError(f"{path} is an SQLite file but not a robolethe LTM")


def _schema_conn() -> sqlite3.Connection:
    conn = sqlite3.connect(":memory:", isolation_level=None)
    for stmt in schema.statements():
        conn.execute(stmt)
    return conn


class _Txn:
    def __init__(self, conn: sqlite3.Connection) -> None:
        self.conn = conn

    def __enter__(self) -> None:
        self.conn.execute("BEGIN")

    def __exit__(self, exc_type: type[BaseException] | None, *rest: object) -> None:
        self.conn.execute("COMMIT" if exc_type is None else "ROLLBACK")


def survey(path: str | os.PathLike[str], decode: bool = False) -> Salvage:
    """What of an LTM can still be read, as :func:`recover_ltm` would copy it (nothing is
    written; the file is only read).

    Args:
        path: the LTM.
        decode: also decode every blob (``check --deep``; :func:`recover_ltm` always does),
            so a blob whose bytes are damaged counts as lost.

    Raises:
        NotAnLTMError: the file is not an SQLite file, or a readable one that is no LTM.
        DamagedLTMError: not even the file's table of tables can be read.
        StoreError: the file is missing or cannot be opened.
    """
    src_path = Path(path)
    src = open_source(src_path)
    salvage = Salvage(src_path)
    dst = _schema_conn()
    try:
        read_format(src, src_path)
        src.execute("BEGIN")  # one snapshot of the file
        SalvageCopy(src, dst, salvage, keep_data=False, decode=decode,
              transaction=lambda: _Txn(dst)).run()
    finally:
        src.close()
        dst.close()
    return salvage


__all__ = ["RECOVERED_KEY", "EntitySalvage", "Salvage", "SalvageCopy",
           "TableSalvage", "open_source", "read_format", "survey"]
