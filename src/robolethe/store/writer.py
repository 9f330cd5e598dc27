"""Writing an LTM: the one writer of a file, holding its lock from open to close.

:class:`SQLiteWriter` is a :class:`~robolethe.store.reader.SQLiteReader` plus the write path
(consolidated snapshots with their ledger rows and counters, PNG encoding on a thread pool)
and the offline pass's bookkeeping (deletions, encoders, latents, sleep marks, uses).
:class:`~robolethe.Memory` and :func:`~robolethe.offline.sleep.sleep` write through it.

Writes are serialised by a lock and happen in transactions, so a reader never sees half a
batch and a crash never leaves half a batch. Opening takes the file's writer lock
(:mod:`.lock`): a second writer, in this process or another, gets a clear
:class:`~robolethe.errors.StoreError`; readers stay concurrent. A write-ahead log left by a
killed writer is recovered by SQLite when the writer opens the file.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import os
import sqlite3
import sys
import threading
from collections.abc import Iterable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Literal, get_args

import numpy as np

from robolethe.errors import NotAnLTMError, SnapshotError, StoreError
from robolethe.ids import IDLike, MemoryID, entity_id
from robolethe.snapshot import FieldSpec, spec_of
from robolethe.store import codec, damage, ledger_pack, schema
from robolethe.store.base import DecoderFactory, LedgerRow, PendingWrite
from robolethe.store.lock import JOURNAL_SUFFIX, WriterLock, recover_journal
from robolethe.store.reader import SOURCE_SHA256, SQLiteReader

#: SQLite's ``PRAGMA synchronous`` levels a writer accepts (any case).
Synchronous = Literal["OFF", "NORMAL", "FULL", "EXTRA"]
_SYNCHRONOUS = get_args(Synchronous)
#: Hot ledger rows :meth:`SQLiteWriter.pack_ledger` reads at a time (rounded to chunks).
_PACK_BATCH_ROWS = 65536
#: Page sizes :meth:`SQLiteWriter.reclaim` gives smaller files: ``(limit, page size)``, a
#: file whose pages in use hold fewer bytes than ``limit`` gets that page size (every table
#: and index takes at least a page; small pages cost write time, which only a small memory
#: can ignore: docs/decisions/013).
SMALL_PAGES: tuple[tuple[int, int], ...] = ((1 << 20, 512), (16 << 20, 1024))
#: SQLite's default page, for every larger file.
PAGE_SIZE = 4096
_INSERT_LEDGER = ("INSERT INTO ledger (entity, t, mechanism, score, threshold, kept, detail) "
                  "VALUES (?, ?, ?, ?, ?, ?, ?)")


class SQLiteWriter(SQLiteReader):
    """The writer of an LTM file.

    Args:
        path: the file; created (with its schema) if missing (or empty, with ``create``).
        synchronous: SQLite's ``synchronous`` setting: ``"NORMAL"`` survives a killed process
            (every committed transaction is kept); ``"FULL"`` also survives a power cut.
        max_bytes: cap on the database file's size; a write that would exceed it fails with
            :class:`StoreError` and changes nothing (as a full disk does). A file already
            larger than the cap is refused at open.
        create: make a new LTM if ``path`` is missing or an empty file; ``False`` requires an
            existing LTM (as ``sleep`` does: it must never turn another file into an LTM).
        decoder: as for :class:`SQLiteReader`.

    Raises:
        NotAnLTMError: the file exists but is not a robolethe LTM (it is left untouched).
        StoreError: another writer holds the file, or it cannot be opened or created.
    """

    _readonly = False

    def __init__(self, path: str | os.PathLike[str], synchronous: str = "NORMAL",
                 max_bytes: int | None = None, create: bool = True,
                 decoder: DecoderFactory | None = None) -> None:
        super().__init__(path, decoder=decoder)
        if synchronous.upper() not in _SYNCHRONOUS:
            raise StoreError(f"unknown synchronous mode {synchronous!r} "
                             f"(one of {', '.join(_SYNCHRONOUS)})")
        if max_bytes is not None and (isinstance(max_bytes, bool) or max_bytes < 1):
            raise StoreError(f"max_bytes must be a positive number of bytes, got {max_bytes!r}")
        self._synchronous = synchronous.upper()
        self._max_bytes = max_bytes
        self._write_lock = threading.RLock()
        if self.path.is_dir():
            raise StoreError(f"{self.path} is a folder, not an LTM file")
        if not self.path.exists() and not self.path.parent.exists():
            raise StoreError(f"{self.path}: folder {self.path.parent} does not exist")
        self._lock = WriterLock(self.path).acquire()
        try:
            exists = _has_content(self.path)
            if not exists and not create:
                what = "an empty file" if self.path.exists() else "missing"
                raise StoreError(f"{self.path} is {what}, not an LTM")
            if exists and max_bytes is not None and self.file_size() > max_bytes:
                raise StoreError(f"{self.path} holds {self.file_size()} bytes already, more "
                                 f"than max_bytes = {max_bytes}")
            conn = self._conn()
            if exists:
                self._check_format(conn)
                self._migrate(conn)
            else:
                self._create(conn)
            self._load_entities(conn)
        except BaseException:
            self.close()
            raise

    # --- connections, creation, migration ------------------------------------------------

    def _connect(self) -> sqlite3.Connection:
        conn = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        if self._max_bytes is not None:
            page = conn.execute("PRAGMA page_size").fetchone()[0]
            conn.execute(f"PRAGMA max_page_count = {max(1, self._max_bytes // page)}")
        return conn

    def _configure(self, conn: sqlite3.Connection) -> None:
        conn.execute("PRAGMA journal_mode = WAL")
        conn.execute(f"PRAGMA synchronous = {self._synchronous}")

    def _migrate(self, conn: sqlite3.Connection) -> None:
        try:
            self._configure(conn)
            with self._transaction(conn):
                for stmt in schema.statements():
                    conn.execute(stmt)
                schema.migrate(conn, self._version)
        except sqlite3.Error as err:
            raise StoreError(f"{self.path}: cannot open for writing: {err}") from err
        self._version = schema.VERSION
        self._missing_tables = []

    def _create(self, conn: sqlite3.Connection) -> None:
        try:
            # No auto_vacuum: its pointer-map pages cost a small file more than they save,
            # and sleep's reclaim rewrites the file anyway.
            self._configure(conn)
            with self._transaction(conn):
                for stmt in schema.statements():
                    conn.execute(stmt)
                conn.executemany("INSERT OR REPLACE INTO meta VALUES (?, ?)",
                                 [("format", schema.FORMAT), ("version", str(schema.VERSION))])
        except sqlite3.Error as err:
            raise StoreError(f"{self.path}: cannot create LTM: {err}") from err

    class _Txn:
        def __init__(self, conn: sqlite3.Connection) -> None:
            self.conn = conn

        def __enter__(self) -> sqlite3.Connection:
            self.conn.execute("BEGIN IMMEDIATE")
            return self.conn

        def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                     tb: TracebackType | None) -> None:
            if exc_type is None:
                self.conn.execute("COMMIT")
            elif self.conn.in_transaction:
                # SQLite rolls some failures (a full disk) back by itself; then there is
                # nothing left to roll back, and the original error is what matters.
                self.conn.execute("ROLLBACK")

    def _transaction(self, conn: sqlite3.Connection) -> SQLiteWriter._Txn:
        return SQLiteWriter._Txn(conn)

    def close(self) -> None:
        """Close every connection, then give up the writer lock."""
        super().close()
        lock = getattr(self, "_lock", None)
        if lock is not None:
            lock.release()

    def __enter__(self) -> SQLiteWriter:
        return self

    # --- entities ------------------------------------------------------------------------

    def _ensure_entity(self, conn: sqlite3.Connection, eid: MemoryID,
                       fields: dict[str, Any]) -> int:
        """Row id of ``eid``, registering it and any new field names (inside a transaction)."""
        known = self._schemas.get(eid)
        new = {k: _spec(v) for k, v in fields.items() if known is None or k not in known}
        if known is not None and not new:
            return self._entity_rows[eid]
        merged: dict[str, FieldSpec] = {**(known or {}), **new}
        text = json.dumps({k: v.to_json() for k, v in merged.items()}, sort_keys=True)
        # The schema goes in before the row id: readers look the row up first.
        self._schemas[eid] = merged
        if known is None:
            cur = conn.execute("INSERT INTO entities (name, schema) VALUES (?, ?)",
                               (str(eid), text))
            assert cur.lastrowid is not None
            self._entity_rows[eid] = int(cur.lastrowid)
        else:
            conn.execute("UPDATE entities SET schema = ? WHERE id = ?",
                         (text, self._entity_rows[eid]))
        return self._entity_rows[eid]

    @damage.guarded
    def register(self, entity: IDLike) -> None:
        """Make an entity known before it has stored snapshots (its schema stays empty)."""
        eid = entity_id(entity)
        if eid in self._entity_rows:
            return
        conn = self._conn()
        with self._write_lock, self._transaction(conn):
            self._ensure_entity(conn, eid, {})

    # --- writing -------------------------------------------------------------------------

    @damage.guarded
    def write(self, snapshots: Sequence[PendingWrite] = (),
              ledger: Iterable[LedgerRow] = (),
              offered: dict[MemoryID, tuple[int, int, int]] | None = None,
              sampled: dict[MemoryID, tuple[int, int]] | None = None) -> list[int]:
        """Store kept snapshots, ledger rows and offered/kept counters in one transaction.

        Args:
            snapshots: kept snapshots (validated by the caller; times new per entity).
            ledger: decisions to record.
            offered: per entity ``(offered, kept, offered uncompressed bytes)`` increments.
            sampled: per entity ``(snapshots, their encoded bytes)`` increments of the size
                sample (:data:`~robolethe.store.schema.SAMPLE_EVERY`) for snapshots not stored;
                a stored snapshot in the sample says so itself (``PendingWrite.sampled``).

        Returns:
            The stored bytes of each snapshot, in the order given.

        Raises:
            SnapshotError: a snapshot time is already stored for its entity.
            InvalidIDError: a ledger row's entity is not an entity ID (nothing written).
            StoreError: the transaction failed; nothing of it was written.
        """
        # IDs given as text are parsed before anything is written (an invalid one: an error)
        decisions = _with_entity_ids(ledger)
        conn = self._conn()
        with self._write_lock:
            schemas_before = dict(self._schemas)
            rows_before = dict(self._entity_rows)
            stored: list[int] = []
            samples = {e: list(v) for e, v in (sampled or {}).items()}
            try:
                with self._transaction(conn):
                    for snap, blobs, nbytes in self._encode(snapshots):
                        stored.append(nbytes)
                        if snap.sampled:
                            acc = samples.setdefault(snap.entity, [0, 0])
                            acc[0] += 1
                            acc[1] += nbytes
                        row = self._ensure_entity(conn, snap.entity, snap.fields)
                        try:
                            cur = conn.execute(
                                "INSERT INTO snapshots (entity, t, nbytes) VALUES (?, ?, ?)",
                                (row, snap.time_ns, nbytes))
                        except sqlite3.IntegrityError as err:
                            raise SnapshotError(f"{snap.entity}@{snap.time_ns}: a snapshot at "
                                                "this time is already stored") from err
                        sid: int | None = cur.lastrowid
                        conn.executemany("INSERT INTO blobs VALUES (?, ?, ?, ?)",
                                         [(sid, n, c, d) for n, c, d in blobs])
                    for eid, (n_off, n_kept, n_bytes) in (offered or {}).items():
                        known_row = self._entity_rows.get(eid)
                        # An entity whose every snapshot was forgotten still exists.
                        row = (known_row if known_row is not None
                               else self._ensure_entity(conn, eid, {}))
                        conn.execute(
                            "UPDATE entities SET offered = offered + ?, kept_online = "
                            "kept_online + ?, offered_nbytes = offered_nbytes + ? WHERE id = ?",
                            (n_off, n_kept, n_bytes, row))
                    for eid, (n_sampled, sampled_bytes) in samples.items():
                        known_row = self._entity_rows.get(eid)
                        row = (known_row if known_row is not None
                               else self._ensure_entity(conn, eid, {}))
                        conn.execute(
                            "UPDATE entities SET sampled = sampled + ?, sampled_nbytes = "
                            "sampled_nbytes + ? WHERE id = ?", (n_sampled, sampled_bytes, row))
                    # every decision is recorded: a row of an entity this file has not seen
                    # yet (no snapshot of it kept, no counters given) registers it
                    rows = []
                    for eid, r in decisions:
                        known_row = self._entity_rows.get(eid)
                        row = (known_row if known_row is not None
                               else self._ensure_entity(conn, eid, {}))
                        rows.append((row, r.time_ns, r.mechanism, r.score, r.threshold,
                                     int(r.kept), r.detail))
                    if rows:
                        conn.executemany(_INSERT_LEDGER, rows)
            except sqlite3.Error as err:
                self._schemas, self._entity_rows = schemas_before, rows_before
                raise StoreError(f"{self.path}: write failed, nothing of this batch stored: "
                                 f"{err}") from err
            except BaseException:
                # a duplicate time, a field that cannot be encoded: rolled back, and the
                # caches forget what the rolled-back transaction registered
                self._schemas, self._entity_rows = schemas_before, rows_before
                raise
        return stored

    def _encode(self, snapshots: Sequence[PendingWrite]
                ) -> Iterator[tuple[PendingWrite, list[tuple[str, str, Any]], int]]:
        """Each snapshot with its encoded fields and stored bytes, in the order given.

        Images are encoded on a thread pool (OpenCV releases the GIL), all submitted at once;
        each snapshot is yielded as soon as its own fields are done, so the caller inserts it
        while the pool encodes the ones after it (the SQLite work overlaps the encoding).
        """
        jobs: list[tuple[str, FieldSpec, Any]] = []
        counts: list[int] = []
        for snap in snapshots:
            known = self._schemas.get(snap.entity, {})
            fields = [(name, known.get(name) or _spec(value), value)
                      for name, value in snap.fields.items()]
            jobs.extend(fields)
            counts.append(len(fields))
        n_images = sum(1 for job in jobs if job[1].is_image)
        results: Iterator[tuple[str, Any]]
        if n_images >= 2:
            results = _encoder_pool().map(lambda j: codec.encode(j[1], j[2]), jobs)
        else:
            results = (codec.encode(j[1], j[2]) for j in jobs)
        names = iter(jobs)
        try:
            for snap, count in zip(snapshots, counts, strict=True):
                blobs = [(next(names)[0], c, data)
                         for c, data in itertools.islice(results, count)]
                yield snap, blobs, sum(codec.stored_size(b[2]) for b in blobs)
        finally:
            close = getattr(results, "close", None)
            if close is not None:  # a failed batch: the pool's iterator cancels what is left
                close()

    def encoded_size(self, snapshots: Sequence[PendingWrite]) -> list[int]:
        """The bytes each snapshot would take stored (encoded as :meth:`write` encodes it),
        without storing anything: the size sample of snapshots the filters dropped."""
        return [nbytes for _, _, nbytes in self._encode(snapshots)]

    # --- offline forgetting --------------------------------------------------------------

    @damage.guarded
    def delete(self, entity: IDLike, times: Iterable[int],
               ledger: Iterable[LedgerRow] = (), sleep_mark: tuple[str, int] | None = None) -> int:
        """Forget snapshots for good, with their ledger rows, in one transaction.

        Args:
            sleep_mark: ``(step, judged_until)`` to record in the same transaction, so a crash
                never leaves an entity judged but not forgotten, or the reverse.

        Returns:
            How many snapshots were deleted.
        """
        eid = entity_id(entity)
        row = self._row(eid)
        doomed = [int(t) for t in times]
        conn = self._conn()
        with self._write_lock:
            try:
                with self._transaction(conn):
                    conn.execute("CREATE TEMP TABLE IF NOT EXISTS doomed (t INTEGER PRIMARY KEY)")
                    conn.execute("DELETE FROM doomed")
                    conn.executemany("INSERT OR IGNORE INTO doomed VALUES (?)",
                                     [(t,) for t in doomed])
                    for table in ("blobs", "latents"):
                        conn.execute(f"DELETE FROM {table} WHERE snapshot IN (SELECT id FROM "
                                     "snapshots WHERE entity = ? AND t IN (SELECT t FROM doomed))",
                                     (row,))
                    conn.execute("DELETE FROM uses WHERE entity = ? AND t IN "
                                 "(SELECT t FROM doomed)", (row,))
                    n: int = conn.execute("DELETE FROM snapshots WHERE entity = ? AND t IN "
                                          "(SELECT t FROM doomed)", (row,)).rowcount
                    conn.execute("UPDATE entities SET forgotten_offline = forgotten_offline + ? "
                                 "WHERE id = ?", (n, row))
                    conn.executemany(_INSERT_LEDGER,
                                     [(row, r.time_ns, r.mechanism, r.score, r.threshold,
                                       int(r.kept), r.detail) for r in ledger])
                    if sleep_mark is not None:
                        conn.execute("INSERT OR REPLACE INTO sleep_state VALUES (?, ?, ?)",
                                     (row, sleep_mark[0], int(sleep_mark[1])))
            except sqlite3.Error as err:
                raise StoreError(f"{self.path}: delete failed, nothing deleted: {err}") from err
        return n

    @damage.guarded
    def reclaim(self) -> None:
        """Give the space of deleted data back to the file system (the file shrinks).

        The file is rewritten (``VACUUM``) without its free pages. A small memory is also
        given small pages (:func:`page_size_for`): every table and index takes at least one
        page, and an image takes whole pages, so at 4096-byte pages a 40 s memory took 1.5x
        the bytes it takes at 512. SQLite changes the page size only outside WAL mode: the
        rewrite then runs with a rollback journal (``synchronous = FULL``) and the file
        returns to WAL mode. A kill
        meanwhile leaves that journal; the next reader or writer rolls it back
        (:func:`~robolethe.store.lock.recover_journal`), which gives the file as it was
        before the rewrite (everything committed is kept). While a reader has the file open,
        or this writer has connections in other threads, the page size stays as it is.

        Raises:
            StoreError: VACUUM failed (a full disk, say); what was deleted stays deleted,
                only the space is not given back.
        """
        conn = self._conn()
        with self._write_lock:
            try:
                conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
                page = conn.execute("PRAGMA page_size").fetchall()[0][0]
                pages = conn.execute("PRAGMA page_count").fetchall()[0][0]
                free = conn.execute("PRAGMA freelist_count").fetchall()[0][0]
                want = page_size_for((pages - free) * page, page)
                if want == page or not self._vacuum_to_page_size(conn, want):
                    conn.execute("VACUUM")
                # main. only: with a temp table (delete's), a checkpoint of every schema
                # after a journal mode change fails with "database table is locked"
                conn.execute("PRAGMA main.wal_checkpoint(TRUNCATE)")
            except sqlite3.Error as err:
                raise StoreError(f"{self.path}: the forgetting is committed, but the space "
                                 f"could not be reclaimed (VACUUM failed: {err})") from err

    def _vacuum_to_page_size(self, conn: sqlite3.Connection, page_size: int) -> bool:
        """VACUUM to ``page_size`` outside WAL mode; ``False`` (nothing done) where the file
        cannot leave WAL mode now: another connection has it open."""
        with self._conn_lock:
            others = [c for c in self._all_connections if c is not conn]
        if others:
            return False
        timeout = conn.execute("PRAGMA busy_timeout").fetchall()[0][0]
        conn.execute("PRAGMA busy_timeout = 0")  # a reader present: keep the page size
        try:
            # fetchall: a statement left unfinished would keep the file locked
            mode = conn.execute("PRAGMA journal_mode = DELETE").fetchall()[0][0]
        except sqlite3.OperationalError:
            mode = "wal"
        finally:
            conn.execute(f"PRAGMA busy_timeout = {int(timeout)}")
        if str(mode).lower() != "delete":
            return False
        try:
            conn.execute("PRAGMA synchronous = FULL")  # a rollback journal needs it for power cuts
            if self._max_bytes is not None:  # counted in pages: allow the smaller ones
                conn.execute(f"PRAGMA max_page_count = {max(1, self._max_bytes // 512)}")
            conn.execute(f"PRAGMA page_size = {int(page_size)}")
            conn.execute("VACUUM")
        finally:
            self._configure(conn)  # back to WAL (waits for a reader that came meanwhile)
            if self._max_bytes is not None:
                now = conn.execute("PRAGMA page_size").fetchall()[0][0]
                conn.execute(f"PRAGMA max_page_count = {max(1, self._max_bytes // now)}")
        return True

    @damage.guarded
    def pack_ledger(self, chunk_rows: int = ledger_pack.CHUNK_ROWS, keep_hot: int = 0
                    ) -> PackReport:
        """Pack hot ledger rows into compressed chunks (:mod:`.ledger_pack`), in one transaction.

        Per entity, its hot rows in write order (but the newest ``keep_hot``) are appended to
        its newest chunk while that has room, then to new chunks of up to ``chunk_rows``
        rows; the packed hot rows are deleted in the same transaction, so a crash leaves
        either the hot rows or the chunks, never both, never neither. Every chunk is decoded
        and compared with the rows it holds before it is stored. Readers see the same rows in
        the same order afterwards (:func:`.ledger_pack.read_ledger`). A row that cannot be
        packed as it is (a time that is not an integer, a score that is text: only a file
        changed by hand has one) stays hot.

        ``robolethe sleep`` calls this at its end; decisions written afterwards are plain
        inserts into the hot table again, packed by the next sleep (rows are read in
        batches, so even a long ledger just migrated from version 2 is never in memory
        whole).

        Raises:
            StoreError: the transaction failed (nothing changed), or a chunk did not decode
                to its rows (nothing changed).
        """
        if isinstance(chunk_rows, bool) or chunk_rows < 1:
            raise StoreError(f"chunk_rows must be at least 1, got {chunk_rows!r}")
        if isinstance(keep_hot, bool) or keep_hot < 0:
            raise StoreError(f"keep_hot must be 0 or more, got {keep_hot!r}")
        report = PackReport()
        conn = self._conn()
        with self._write_lock:
            try:
                with self._transaction(conn):
                    entities = [int(e) for (e,) in conn.execute(
                        "SELECT DISTINCT entity FROM ledger ORDER BY entity")]
                    for entity in entities:
                        self._pack_entity(conn, entity, chunk_rows, keep_hot, report)
            except sqlite3.Error as err:
                raise StoreError(f"{self.path}: packing the ledger failed, nothing changed: "
                                 f"{err}") from err
        return report

    def _pack_entity(self, conn: sqlite3.Connection, entity: int, chunk_rows: int,
                     keep_hot: int, report: PackReport) -> None:
        """Pack one entity's hot rows, read in batches (a long unpacked ledger, e.g. one
        just migrated, is never in memory whole)."""
        until = None  # the newest ``keep_hot`` rows stay
        if keep_hot:
            got = conn.execute("SELECT id FROM ledger WHERE entity = ? ORDER BY id DESC "
                               "LIMIT 1 OFFSET ?", (entity, keep_hot - 1)).fetchone()
            if got is None:
                return
            until = int(got[0])
        carry = ledger_pack.empty()
        newest = conn.execute("SELECT id, max_rowid, n, data FROM ledger_packed WHERE entity = ? "
                              "ORDER BY max_rowid DESC LIMIT 1", (entity,)).fetchone()
        after = 0
        batch = chunk_rows * max(1, _PACK_BATCH_ROWS // chunk_rows)
        while True:
            # a row is packed only if a chunk gives back exactly what SQLite holds
            rows = conn.execute(
                "SELECT id, t, mechanism, score, threshold, kept, detail, typeof(t) = 'integer' "
                "AND typeof(mechanism) = 'text' AND typeof(kept) = 'integer' AND typeof(score) "
                "IN ('real', 'null') AND typeof(threshold) IN ('real', 'null') AND "
                "typeof(detail) IN ('text', 'null') FROM ledger WHERE entity = ? AND id > ? "
                "AND id < ? ORDER BY id LIMIT ?",
                (entity, after, until if until is not None else 2**63 - 1, batch)).fetchall()
            if not rows:
                break
            lo, after = after, int(rows[-1][0])
            packable = [r[:7] for r in rows if r[7]]
            report.left_hot += len(rows) - len(packable)
            if not packable:
                continue
            todo = ledger_pack.columns_of_rows(packable, entity)
            # rowids grow, so the newest chunk can take rows written after it, in order
            if newest is not None and int(newest[2]) < chunk_rows and \
                    int(newest[1]) < int(packable[0][0]):
                carry = ledger_pack.decode_chunk(bytes(newest[3]), entity)
                conn.execute("DELETE FROM ledger_packed WHERE id = ?", (int(newest[0]),))
                report.chunks_rewritten += 1
            newest = None
            todo = ledger_pack.concat([carry, todo])
            full = len(todo) - len(todo) % chunk_rows
            self._write_chunks(conn, entity, todo.take(np.arange(full)), chunk_rows, report)
            carry = todo.take(np.arange(full, len(todo)))
            if len(packable) == len(rows):
                conn.execute("DELETE FROM ledger WHERE entity = ? AND id > ? AND id <= ?",
                             (entity, lo, after))
            else:
                conn.executemany("DELETE FROM ledger WHERE id = ?", [(r[0],) for r in packable])
            report.rows += len(packable)
        self._write_chunks(conn, entity, carry, chunk_rows, report)

    def _write_chunks(self, conn: sqlite3.Connection, entity: int,
                      todo: ledger_pack.LedgerColumns, chunk_rows: int,
                      report: PackReport) -> None:
        for start in range(0, len(todo), chunk_rows):
            part = todo.take(np.arange(start, min(start + chunk_rows, len(todo))))
            data = ledger_pack.encode_columns(part)
            if not ledger_pack.same_rows(ledger_pack.decode_chunk(data, entity), part):
                raise StoreError(f"{self.path}: a packed ledger chunk of entity row {entity} "
                                 "did not decode to its rows; nothing was packed")
            conn.execute("INSERT INTO ledger_packed (entity, min_t, max_t, min_rowid, "
                         "max_rowid, n, data) VALUES (?, ?, ?, ?, ?, ?, ?)",
                         (entity, int(part.t.min()), int(part.t.max()), int(part.rowid[0]),
                          int(part.rowid[-1]), len(part), data))
            report.chunks += 1
            report.packed_bytes += len(data)

    @damage.guarded
    def checkpoint(self) -> None:
        """Move the write-ahead log into the main file and empty it."""
        with self._write_lock:
            try:
                self._conn().execute("PRAGMA wal_checkpoint(TRUNCATE)")
            except sqlite3.Error as err:
                raise StoreError(f"{self.path}: checkpoint failed: {err}") from err

    @damage.guarded
    def add_encoder(self, kind: str, content_hash: str, config: dict[str, Any],
                    weights: bytes, source: str | os.PathLike[str] | None = None) -> int:
        """Store a trained encoder once (deduplicated by content hash); returns its id.

        Args:
            weights: the serialised model; ignored with ``source``.
            source: keep the weights in this shared model file instead of the LTM: the LTM
                records its path and the SHA-256 of its bytes (``weights`` must be those
                bytes), and readers verify the file on load. The file must stay where it is.
        """
        config = dict(config)
        stored_weights = weights
        source_text = None
        if source is not None:
            path = Path(source).resolve()
            try:
                on_disk = path.read_bytes()
            except OSError as err:
                raise StoreError(f"shared model file {path} cannot be read: {err}") from err
            if on_disk != weights:
                raise StoreError(f"shared model file {path} does not hold this encoder's bytes")
            config[SOURCE_SHA256] = hashlib.sha256(on_disk).hexdigest()
            stored_weights, source_text = b"", str(path)
        conn = self._conn()
        with self._write_lock, self._transaction(conn):
            row = conn.execute("SELECT id FROM encoders WHERE hash = ?", (content_hash,)).fetchone()
            if row is not None:
                return int(row[0])
            cur = conn.execute("INSERT INTO encoders (hash, kind, config, weights, source) "
                               "VALUES (?, ?, ?, ?, ?)",
                               (content_hash, kind, json.dumps(config, sort_keys=True),
                                stored_weights, source_text))
            assert cur.lastrowid is not None
            return int(cur.lastrowid)

    @damage.guarded
    def write_latents(self, entity: IDLike, field: str, encoder_id: int,
                      times: Sequence[int], vectors: np.ndarray, dtype: str = "float32") -> None:
        """Store (or replace) latent vectors of stored snapshots, in one transaction.

        Args:
            dtype: ``"float32"``, ``"float16"`` or ``"int8"`` (with a per-vector scale).
        """
        eid = entity_id(entity)
        row = self._row(eid)
        packed = codec.pack_latents(vectors, dtype)
        conn = self._conn()
        with self._write_lock, self._transaction(conn):
            ids = dict(conn.execute("SELECT t, id FROM snapshots WHERE entity = ?", (row,)))
            conn.executemany("INSERT OR REPLACE INTO latents (snapshot, field, encoder, vec, "
                             "dtype, scale) VALUES (?, ?, ?, ?, ?, ?)",
                             [(ids[int(t)], field, encoder_id, vec, dtype, scale)
                              for t, (vec, scale) in zip(times, packed, strict=True)])
            self._update_nbytes(conn, row)

    @damage.guarded
    def demote(self, entity: IDLike, field: str,
               blobs: Sequence[tuple[int, tuple[str, bytes] | None]],
               ledger: Iterable[LedgerRow] = ()) -> int:
        """Move stored snapshots' ``field`` down the storage tiers, in one transaction.

        Args:
            blobs: ``(time, (codec, data))`` to store the field in another codec (a lossy one,
                or a smaller lossless one), or ``(time, None)`` to keep it only as its latent
                vector (which must be stored).
            ledger: the demotions' ledger rows (mechanism ``"tier"``).

        Returns:
            How many fields were changed.

        Raises:
            StoreError: a snapshot to keep as latent only has no latent of that field; or
                the transaction failed (nothing changed).
        """
        eid = entity_id(entity)
        row = self._row(eid)
        conn = self._conn()
        with self._write_lock:
            try:
                with self._transaction(conn):
                    ids = dict(conn.execute("SELECT t, id FROM snapshots WHERE entity = ?",
                                            (row,)))
                    n = 0
                    for t, blob in blobs:
                        sid = ids.get(int(t))
                        if sid is None:
                            continue
                        if blob is None:
                            has_latent = conn.execute(
                                "SELECT 1 FROM latents WHERE snapshot = ? AND field = ?",
                                (sid, field)).fetchone()
                            if has_latent is None:
                                raise StoreError(f"{eid}@{t}: field {field!r} has no latent "
                                                 "vector; it cannot be kept as latent only")
                            cur = conn.execute("DELETE FROM blobs WHERE snapshot = ? AND "
                                               "field = ?", (sid, field))
                        else:
                            cur = conn.execute("UPDATE blobs SET codec = ?, data = ? WHERE "
                                               "snapshot = ? AND field = ?",
                                               (blob[0], blob[1], sid, field))
                        n += cur.rowcount
                    conn.executemany(_INSERT_LEDGER,
                                     [(row, r.time_ns, r.mechanism, r.score, r.threshold,
                                       int(r.kept), r.detail) for r in ledger])
                    self._update_nbytes(conn, row)
            except sqlite3.Error as err:
                raise StoreError(f"{self.path}: demotion failed, nothing changed: {err}") from err
        return n

    @damage.guarded
    def drop_raw(self, entity: IDLike, field: str) -> int:
        """Delete the raw data of ``field`` wherever a latent of it is stored (keep_raw off).

        Returns:
            How many raw blobs were dropped.
        """
        eid = entity_id(entity)
        row = self._row(eid)
        conn = self._conn()
        with self._write_lock, self._transaction(conn):
            n: int = conn.execute(
                "DELETE FROM blobs WHERE field = ? AND snapshot IN (SELECT l.snapshot FROM latents "
                "l JOIN snapshots s ON s.id = l.snapshot WHERE s.entity = ? AND l.field = ?)",
                (field, row, field)).rowcount
            self._update_nbytes(conn, row)
        return n

    def _update_nbytes(self, conn: sqlite3.Connection, row: int) -> None:
        # The cost of a snapshot: its blobs and latent vector (what forgetting it would save).
        # What consolidation stored is kept once, so shares of "the raw data" stay true.
        conn.execute("UPDATE snapshots SET recorded_nbytes = nbytes WHERE entity = ? AND "
                     "recorded_nbytes IS NULL", (row,))
        conn.execute(
            "UPDATE snapshots SET nbytes = coalesce((SELECT sum(length(data)) FROM blobs "
            "WHERE blobs.snapshot = snapshots.id), 0) + coalesce((SELECT length(vec) FROM "
            "latents WHERE latents.snapshot = snapshots.id), 0) WHERE entity = ?", (row,))

    @damage.guarded
    def set_sleep_mark(self, entity: IDLike, step: str, judged_until: int) -> None:
        """Record that ``step`` has judged the entity up to ``judged_until`` (ns)."""
        conn = self._conn()
        with self._write_lock, self._transaction(conn):
            conn.execute("INSERT OR REPLACE INTO sleep_state VALUES (?, ?, ?)",
                         (self._row(entity_id(entity)), step, int(judged_until)))

    @damage.guarded
    def record_uses(self, uses: Iterable[tuple[MemoryID, int, int]]) -> None:
        """Record recalls ``(entity, snapshot time, time of use)``, all in ns."""
        rows = [(self._row(e), t, u) for e, t, u in uses]
        if not rows:
            return
        conn = self._conn()
        with self._write_lock, self._transaction(conn):
            conn.executemany("INSERT INTO uses VALUES (?, ?, ?)", rows)


@dataclass
class PackReport:
    """What :meth:`SQLiteWriter.pack_ledger` did.

    Attributes:
        rows: hot rows packed.
        chunks: chunks written (``chunks_rewritten`` of them replace a chunk that had room).
        packed_bytes: compressed bytes of the chunks written.
        left_hot: rows that could not be packed as they are and stay hot.
    """

    rows: int = 0
    chunks: int = 0
    chunks_rewritten: int = 0
    packed_bytes: int = 0
    left_hot: int = 0


def page_size_for(used_bytes: int, current: int) -> int:
    """The page size :meth:`SQLiteWriter.reclaim` gives a file whose pages in use hold
    ``used_bytes`` and are ``current`` bytes each (:data:`SMALL_PAGES`, else
    :data:`PAGE_SIZE`). A file keeps its page size while it is within a factor of two of the
    limits (no switching back and forth near one), and a page larger than the default that
    someone chose for a large file stays."""
    def rule(nbytes: float) -> int:
        for limit, size in SMALL_PAGES:
            if nbytes < limit:
                return size
        return PAGE_SIZE

    want = rule(used_bytes)
    if want == PAGE_SIZE and current > PAGE_SIZE:
        return current
    if rule(used_bytes / 2) <= current <= rule(used_bytes * 2):
        return current
    return want


def _with_entity_ids(ledger: Iterable[LedgerRow]) -> list[tuple[MemoryID, LedgerRow]]:
    """Each row with its entity as an entity ID (parsed once per run of rows that name the
    same entity object: a batch holds thousands of decisions of a few entities)."""
    out = []
    last: object = None
    eid: MemoryID | None = None
    for r in ledger:
        if r.entity is not last or eid is None:
            last, eid = r.entity, entity_id(r.entity)
        out.append((eid, r))
    return out


def _spec(value: Any) -> FieldSpec:
    spec = spec_of(value)
    if spec is None:  # Memory validates fields before they get here
        raise SnapshotError(f"a value of type {type(value).__name__} cannot be stored")
    return spec


def _has_content(path: Path) -> bool:
    """The file holds data, in its main file or in a write-ahead log beside it."""
    wal = Path(str(path) + "-wal")
    return ((path.exists() and path.stat().st_size > 0)
            or (wal.exists() and wal.stat().st_size > 0))


# One encoding pool per thread niceness: a write from a background thread that runs at a
# lower priority (Memory's consolidation thread) encodes at that priority too, and an
# unprivileged thread can lower its priority but never raise it again, so pools are not shared
# across priorities.
_POOLS: dict[int, ThreadPoolExecutor] = {}
_POOL_LOCK = threading.Lock()


def thread_niceness() -> int:
    """The calling thread's nice value (Linux schedules threads one by one; elsewhere the
    process's, which is what every thread has there)."""
    try:
        return os.getpriority(os.PRIO_PROCESS, 0)
    except (AttributeError, OSError):  # no getpriority (Windows)
        return 0


def lower_thread_priority(niceness: int) -> bool:
    """Run the calling thread at ``niceness`` (higher is nicer) if it runs at less.

    Only on Linux, where a nice value belongs to one thread (elsewhere it would slow the
    whole process). Returns whether the thread now runs at ``niceness`` or nicer. Never
    raises: a thread that cannot be re-prioritised simply keeps its priority.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        if os.getpriority(os.PRIO_PROCESS, 0) < niceness:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), niceness)
        return True
    except OSError:
        return False


def _encoder_pool() -> ThreadPoolExecutor:
    niceness = thread_niceness()
    with _POOL_LOCK:
        pool = _POOLS.get(niceness)
        if pool is None:
            pool = ThreadPoolExecutor(max_workers=max(1, min(4, os.cpu_count() or 1)),
                                      thread_name_prefix=f"robolethe-encode-nice{niceness}",
                                      initializer=lower_thread_priority,
                                      initargs=(niceness,))
            _POOLS[niceness] = pool
        return pool


def open_writer(path: str | os.PathLike[str], **kwargs: Any) -> SQLiteWriter:
    """Open (or create) an LTM for writing; see :class:`SQLiteWriter` for the options."""
    return SQLiteWriter(path, **kwargs)


@contextmanager
def exclusive(path: str | os.PathLike[str]) -> Iterator[None]:
    """Hold an LTM path's writer lock while a tool copies, replaces or removes the file.

    On entry a write-ahead log that a killed writer left beside the file is recovered and
    folded into the main file, so the main file alone holds everything: copying it loses
    nothing, and replacing it leaves no ``-wal`` to be replayed onto the new file.

    Raises:
        StoreError: a writer holds the LTM, or its log cannot be folded in.
        NotAnLTMError: the path holds a file that is not an LTM (it is left untouched).
    """
    with WriterLock(path):
        _fold_wal(Path(path))
        yield


def settle(path: str | os.PathLike[str]) -> None:
    """Fold a leftover write-ahead log into the LTM's main file (see :func:`exclusive`)."""
    with exclusive(path):
        pass


def _fold_wal(path: Path) -> None:
    if not _has_content(path):
        return
    try:
        conn = sqlite3.connect(path, isolation_level=None)
    except sqlite3.Error as err:
        raise StoreError(f"{path}: cannot open: {err}") from err
    try:
        try:
            row = conn.execute("SELECT value FROM meta WHERE key = 'format'").fetchone()
        except (sqlite3.DatabaseError, UnicodeDecodeError) as err:
            if damage.is_damage(err) and damage.has_sqlite_header(path):
                raise damage.damaged(path, err) from err
            raise NotAnLTMError(f"{path} is not a robolethe LTM ({err})") from err
        if row is None or row[0] != schema.FORMAT:
            raise NotAnLTMError(f"{path} is an SQLite file but not a robolethe LTM")
        busy, _, _ = conn.execute("PRAGMA wal_checkpoint(TRUNCATE)").fetchone()
        if busy:
            raise StoreError(f"{path}: its write-ahead log cannot be folded in: a reader "
                             "or writer is busy with it; try again")
    except sqlite3.Error as err:
        if damage.is_damage(err):
            raise damage.damaged(path, f"its write-ahead log cannot be folded in: {err}"
                                 ) from err
        raise StoreError(f"{path}: cannot recover its write-ahead log: {err}") from err
    finally:
        conn.close()
    wal = Path(str(path) + "-wal")
    if wal.exists() and wal.stat().st_size > 0:
        raise StoreError(f"{path}: a write-ahead log remains beside it after recovery")


def copy_ltm(source: str | os.PathLike[str], dest: str | os.PathLike[str]) -> None:
    """Copy an LTM consistently (SQLite's online backup: committed data, WAL included) to a
    new file ``dest``, which must not exist."""
    src_path, dst_path = Path(source), Path(dest)
    if not src_path.exists():
        raise StoreError(f"{src_path}: no such LTM")
    if dst_path.exists():
        raise StoreError(f"{dst_path} exists; copy_ltm writes a new file")
    recover_journal(src_path)  # the read-only source connection could not
    with WriterLock(dst_path):
        try:
            src = sqlite3.connect(f"file:{src_path}?mode=ro", uri=True)
            dst = sqlite3.connect(dst_path)
            try:
                src.backup(dst)
            finally:
                dst.close()
                src.close()
        except sqlite3.Error as err:
            raise StoreError(f"cannot copy {src_path} to {dst_path}: {err}") from err


def remove_ltm(path: str | os.PathLike[str]) -> None:
    """Delete an LTM file with its write-ahead log, shared-memory and journal files.

    Raises:
        StoreError: a writer holds the LTM (it is left as it is).
    """
    with WriterLock(path):
        # A journal left without its file would be rolled back onto the next file there.
        for suffix in ("", "-wal", "-shm", JOURNAL_SUFFIX):
            Path(str(path) + suffix).unlink(missing_ok=True)


__all__ = ["PackReport", "SQLiteWriter", "copy_ltm", "exclusive", "open_writer", "remove_ltm",
           "settle"]
