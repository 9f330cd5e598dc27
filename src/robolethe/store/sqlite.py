"""The embedded LTM: one SQLite file (WAL, transactions), arrays lossless with dtype and shape.

Tables:
    meta       format marker and version; a file without it is not an LTM.
    entities   one row per entity: its ID, field schema (JSON) and consolidation counters.
    snapshots  one row per stored snapshot: entity, time (ns), stored bytes.
    blobs      one row per field of a snapshot: codec and data.
    ledger     the forgetting ledger (DESIGN.md §5): every decision, without the data.
    encoders   trained Deep Episodic Memory autoencoders (weights, config, content hash).
    latents    latent vectors of encoded snapshots (float32), with the encoder that made them.
    sleep_state  per entity and offline step, the newest time already judged.
    uses       recalls of snapshots (ACT-R base-level activation counts them as uses).

Each thread reads through its own connection; writes are serialised by a lock and happen in
transactions, so a reader never sees half a batch and a crash never leaves half a batch.
"""

from __future__ import annotations

import json
import os
import sqlite3
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, Sequence

import numpy as np

from robolethe.errors import NotAnLTMError, SnapshotError, StoreError, UnknownEntityError
from robolethe.ids import IDLike, MemoryID, entity_id
from robolethe.snapshot import FieldSpec, Snapshot
from robolethe.store import codec

FORMAT = "robolethe-ltm"
VERSION = 1

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS entities (
    id INTEGER PRIMARY KEY,
    name TEXT NOT NULL UNIQUE,
    schema TEXT NOT NULL,
    offered INTEGER NOT NULL DEFAULT 0,
    kept_online INTEGER NOT NULL DEFAULT 0,
    offered_nbytes INTEGER NOT NULL DEFAULT 0,
    forgotten_offline INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE IF NOT EXISTS snapshots (
    id INTEGER PRIMARY KEY,
    entity INTEGER NOT NULL REFERENCES entities(id),
    t INTEGER NOT NULL,
    nbytes INTEGER NOT NULL,
    UNIQUE (entity, t)
);
CREATE TABLE IF NOT EXISTS blobs (
    snapshot INTEGER NOT NULL REFERENCES snapshots(id),
    field TEXT NOT NULL,
    codec TEXT NOT NULL,
    data BLOB,
    PRIMARY KEY (snapshot, field)
);
CREATE TABLE IF NOT EXISTS ledger (
    entity INTEGER NOT NULL,
    t INTEGER NOT NULL,
    mechanism TEXT NOT NULL,
    score REAL,
    threshold REAL,
    kept INTEGER NOT NULL
);
CREATE INDEX IF NOT EXISTS ledger_entity_t ON ledger (entity, t);
CREATE TABLE IF NOT EXISTS encoders (
    id INTEGER PRIMARY KEY,
    hash TEXT NOT NULL UNIQUE,
    kind TEXT NOT NULL,
    config TEXT NOT NULL,
    weights BLOB NOT NULL
);
CREATE TABLE IF NOT EXISTS latents (
    snapshot INTEGER PRIMARY KEY REFERENCES snapshots(id),
    field TEXT NOT NULL,
    encoder INTEGER NOT NULL REFERENCES encoders(id),
    vec BLOB NOT NULL
);
CREATE TABLE IF NOT EXISTS sleep_state (
    entity INTEGER NOT NULL,
    step TEXT NOT NULL,
    judged_until INTEGER NOT NULL,
    PRIMARY KEY (entity, step)
);
CREATE TABLE IF NOT EXISTS uses (
    entity INTEGER NOT NULL,
    t INTEGER NOT NULL,
    used_ns INTEGER NOT NULL
);
CREATE INDEX IF NOT EXISTS uses_entity_t ON uses (entity, t);
"""


_TABLES = [stmt.split("EXISTS", 1)[1].split("(", 1)[0].strip()
           for stmt in _SCHEMA.split(";") if "CREATE TABLE" in stmt]


def _attach_missing(conn: sqlite3.Connection, tables: list[str]) -> None:
    conn.execute("ATTACH DATABASE ':memory:' AS compat")
    for stmt in _SCHEMA.split(";"):
        if "CREATE TABLE" in stmt and stmt.split("EXISTS", 1)[1].split("(", 1)[0].strip() in tables:
            conn.execute(stmt.replace("IF NOT EXISTS ", "IF NOT EXISTS compat."))


@dataclass(frozen=True)
class LedgerRow:
    """One forgetting decision: which mechanism judged which snapshot, and how."""

    entity: MemoryID
    time_ns: int
    mechanism: str
    score: float | None
    threshold: float | None
    kept: bool


@dataclass(frozen=True)
class EntityInfo:
    """What the LTM holds of one entity.

    Attributes:
        offered: snapshots that left working memory for the LTM (kept or not).
        kept_online: of those, the ones the online filters kept.
        forgotten_offline: stored snapshots later deleted by the offline pass.
        stored: snapshots in the LTM now.
        stored_nbytes: bytes of their stored (compressed) data.
        offered_nbytes: uncompressed bytes of everything offered.
    """

    id: MemoryID
    schema: dict[str, FieldSpec]
    offered: int
    kept_online: int
    forgotten_offline: int
    stored: int
    stored_nbytes: int
    offered_nbytes: int
    first_ns: int | None
    last_ns: int | None

    @property
    def kept_fraction(self) -> float | None:
        """Stored snapshots over offered ones (``None`` if nothing was offered)."""
        return self.stored / self.offered if self.offered else None

    def to_json(self) -> dict[str, Any]:
        return {
            "id": str(self.id),
            "fields": {k: v.describe() for k, v in self.schema.items()},
            "offered": self.offered, "kept_online": self.kept_online,
            "forgotten_offline": self.forgotten_offline, "stored": self.stored,
            "kept_fraction": self.kept_fraction, "stored_bytes": self.stored_nbytes,
            "offered_bytes_uncompressed": self.offered_nbytes,
            "first_ns": self.first_ns, "last_ns": self.last_ns,
        }


@dataclass
class PendingWrite:
    """A snapshot the online filters kept, on its way to disk."""

    entity: MemoryID
    time_ns: int
    fields: dict[str, Any]


class SQLiteStore:
    """An LTM in one SQLite file.

    Args:
        path: the file; created (with its schema) if missing or empty and not read-only.
        readonly: open for queries only; the file must exist.
        synchronous: SQLite's ``synchronous`` setting: ``"NORMAL"`` survives a killed process
            (every committed transaction is kept); ``"FULL"`` also survives a power cut.
        max_bytes: cap on the database file's size; a write that would exceed it fails with
            :class:`StoreError` and changes nothing (as a full disk does).

    Raises:
        NotAnLTMError: the file exists but is not a robolethe LTM (it is left untouched).
        StoreError: the file cannot be opened.
    """

    def __init__(self, path: str | Path, readonly: bool = False,
                 synchronous: str = "NORMAL", max_bytes: int | None = None) -> None:
        self.path = Path(path)
        self.readonly = readonly
        if synchronous.upper() not in ("OFF", "NORMAL", "FULL", "EXTRA"):
            raise StoreError(f"unknown synchronous mode {synchronous!r}")
        self._synchronous = synchronous.upper()
        self._local = threading.local()
        self._write_lock = threading.RLock()
        self._entity_rows: dict[MemoryID, int] = {}
        self._schemas: dict[MemoryID, dict[str, FieldSpec]] = {}
        self._all_connections: list[sqlite3.Connection] = []
        self._conn_lock = threading.Lock()
        self._closed = False
        self._missing_tables: list[str] = []
        self._max_bytes = max_bytes
        exists = self.path.exists() and self.path.stat().st_size > 0
        if readonly and not exists:
            raise StoreError(f"{self.path}: no such LTM")
        if not exists and not self.path.parent.exists():
            raise StoreError(f"{self.path}: folder {self.path.parent} does not exist")
        conn = self._conn()
        if exists:
            self._check_format(conn)
        else:
            self._create(conn)
        self._load_entities(conn)

    # --- connections and schema ----------------------------------------------------------

    def _conn(self) -> sqlite3.Connection:
        if self._closed:
            raise StoreError(f"{self.path}: the store is closed")
        conn = getattr(self._local, "conn", None)
        if conn is None:
            try:
                if self.readonly:
                    conn = sqlite3.connect(f"file:{self.path}?mode=ro", uri=True,
                                           check_same_thread=False, isolation_level=None)
                else:
                    conn = sqlite3.connect(self.path, check_same_thread=False,
                                           isolation_level=None)
                conn.execute("PRAGMA busy_timeout = 10000")
                if self.readonly and self._missing_tables:
                    _attach_missing(conn, self._missing_tables)
                if self._max_bytes is not None and not self.readonly:
                    page = conn.execute("PRAGMA page_size").fetchone()[0]
                    conn.execute(f"PRAGMA max_page_count = {max(1, self._max_bytes // page)}")
            except sqlite3.Error as err:
                raise StoreError(f"{self.path}: cannot open: {err}") from err
            self._local.conn = conn
            with self._conn_lock:
                self._all_connections.append(conn)
        return conn

    def _check_format(self, conn: sqlite3.Connection) -> None:
        try:
            row = conn.execute("SELECT value FROM meta WHERE key = 'format'").fetchone()
            version = conn.execute("SELECT value FROM meta WHERE key = 'version'").fetchone()
        except sqlite3.DatabaseError as err:
            self.close()
            raise NotAnLTMError(f"{self.path} is not a robolethe LTM ({err})") from err
        if row is None or row[0] != FORMAT:
            self.close()
            raise NotAnLTMError(f"{self.path} is an SQLite file but not a robolethe LTM")
        present = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        self._missing_tables = [t for t in _TABLES if t not in present]
        if self.readonly and self._missing_tables:
            # An LTM from before a table existed: read it as if that table were empty.
            _attach_missing(conn, self._missing_tables)
        if version is None or int(version[0]) > VERSION:
            self.close()
            raise NotAnLTMError(f"{self.path}: LTM format version {version and version[0]} is "
                                f"newer than this robolethe understands ({VERSION})")
        if not self.readonly:
            self._configure(conn)
            with self._transaction(conn):
                for stmt in _SCHEMA.strip().split(";"):
                    if stmt.strip():
                        conn.execute(stmt)

    def _configure(self, conn: sqlite3.Connection) -> None:
        conn.execute("PRAGMA journal_mode = WAL")
        conn.execute(f"PRAGMA synchronous = {self._synchronous}")

    def _create(self, conn: sqlite3.Connection) -> None:
        try:
            self._configure(conn)
            conn.execute("PRAGMA auto_vacuum = INCREMENTAL")
            with self._transaction(conn):
                for stmt in _SCHEMA.strip().split(";"):
                    if stmt.strip():
                        conn.execute(stmt)
                conn.executemany("INSERT OR REPLACE INTO meta VALUES (?, ?)",
                                 [("format", FORMAT), ("version", str(VERSION))])
        except sqlite3.Error as err:
            raise StoreError(f"{self.path}: cannot create LTM: {err}") from err

    class _Txn:
        def __init__(self, conn: sqlite3.Connection) -> None:
            self.conn = conn

        def __enter__(self) -> sqlite3.Connection:
            self.conn.execute("BEGIN IMMEDIATE")
            return self.conn

        def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
            if exc_type is None:
                self.conn.execute("COMMIT")
            elif self.conn.in_transaction:
                # SQLite rolls some failures (a full disk) back by itself; then there is
                # nothing left to roll back, and the original error is what matters.
                self.conn.execute("ROLLBACK")

    def _transaction(self, conn: sqlite3.Connection) -> SQLiteStore._Txn:
        return SQLiteStore._Txn(conn)

    def _load_entities(self, conn: sqlite3.Connection) -> None:
        for row_id, name, schema in conn.execute("SELECT id, name, schema FROM entities"):
            eid = MemoryID.parse(name)
            self._entity_rows[eid] = row_id
            self._schemas[eid] = {k: FieldSpec.from_json(v) for k, v in json.loads(schema).items()}

    def close(self) -> None:
        """Close every connection (from every thread)."""
        with self._conn_lock:
            for conn in self._all_connections:
                try:
                    conn.close()
                except sqlite3.Error:  # pragma: no cover
                    pass
            self._all_connections.clear()
        self._local = threading.local()
        self._closed = True

    def __enter__(self) -> SQLiteStore:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # --- entities ------------------------------------------------------------------------

    def entities(self) -> list[MemoryID]:
        """Every entity the LTM knows, in ID order."""
        self._refresh_entities()
        return sorted(self._entity_rows)

    def _refresh_entities(self) -> None:
        # Another process or store object may have added entities since we loaded them.
        if self.readonly or not self._entity_rows:
            self._load_entities(self._conn())

    def schema(self, entity: IDLike) -> dict[str, FieldSpec]:
        """The entity's fields and their fixed types (empty if unknown)."""
        eid = entity_id(entity)
        if eid not in self._schemas:
            self._refresh_entities()
        return dict(self._schemas.get(eid, {}))

    def has_entity(self, entity: IDLike) -> bool:
        eid = entity_id(entity)
        if eid not in self._entity_rows:
            self._refresh_entities()
        return eid in self._entity_rows

    def _row(self, eid: MemoryID) -> int:
        row = self._entity_rows.get(eid)
        if row is None:
            self._refresh_entities()
            row = self._entity_rows.get(eid)
            if row is None:
                raise UnknownEntityError(f"{self.path} holds no entity {eid}")
        return row

    def _ensure_entity(self, conn: sqlite3.Connection, eid: MemoryID,
                       fields: dict[str, Any]) -> int:
        """Row id of ``eid``, registering it and any new field names (inside a transaction)."""
        from robolethe.snapshot import spec_of

        schema = self._schemas.get(eid)
        new = {k: spec_of(v) for k, v in fields.items() if schema is None or k not in schema}
        if schema is not None and not new:
            return self._entity_rows[eid]
        merged = {**(schema or {}), **new}  # type: ignore[dict-item]
        text = json.dumps({k: v.to_json() for k, v in merged.items()}, sort_keys=True)
        # The schema goes in before the row id: readers look the row up first.
        self._schemas[eid] = merged  # type: ignore[assignment]
        if schema is None:
            cur = conn.execute("INSERT INTO entities (name, schema) VALUES (?, ?)", (str(eid), text))
            self._entity_rows[eid] = int(cur.lastrowid)  # type: ignore[arg-type]
        else:
            conn.execute("UPDATE entities SET schema = ? WHERE id = ?", (text, self._entity_rows[eid]))
        return self._entity_rows[eid]

    # --- writing -------------------------------------------------------------------------

    def write(self, snapshots: Sequence[PendingWrite] = (),
              ledger: Iterable[LedgerRow] = (),
              offered: dict[MemoryID, tuple[int, int, int]] | None = None) -> None:
        """Store kept snapshots, ledger rows and offered/kept counters in one transaction.

        Args:
            snapshots: kept snapshots (validated by the caller; times new per entity).
            ledger: decisions to record.
            offered: per entity ``(offered, kept, offered uncompressed bytes)`` increments.

        Raises:
            StoreError: the transaction failed; nothing of it was written.
        """
        if self.readonly:
            raise StoreError(f"{self.path} is open read-only")
        encoded = self._encode(snapshots)
        conn = self._conn()
        with self._write_lock:
            schemas_before = {k: v for k, v in self._schemas.items()}
            rows_before = dict(self._entity_rows)
            try:
                with self._transaction(conn):
                    for snap, blobs, nbytes in encoded:
                        row = self._ensure_entity(conn, snap.entity, snap.fields)
                        cur = conn.execute(
                            "INSERT INTO snapshots (entity, t, nbytes) VALUES (?, ?, ?)",
                            (row, snap.time_ns, nbytes))
                        sid = cur.lastrowid
                        conn.executemany("INSERT INTO blobs VALUES (?, ?, ?, ?)",
                                         [(sid, n, c, d) for n, c, d in blobs])
                    for eid, (n_off, n_kept, n_bytes) in (offered or {}).items():
                        row = self._entity_rows.get(eid)
                        if row is None:
                            # An entity whose every snapshot was forgotten still exists.
                            row = self._ensure_entity(conn, eid, {})
                        conn.execute(
                            "UPDATE entities SET offered = offered + ?, kept_online = "
                            "kept_online + ?, offered_nbytes = offered_nbytes + ? WHERE id = ?",
                            (n_off, n_kept, n_bytes, row))
                    rows = [(self._entity_rows[r.entity], r.time_ns, r.mechanism, r.score,
                             r.threshold, int(r.kept)) for r in ledger
                            if r.entity in self._entity_rows]
                    if rows:
                        conn.executemany("INSERT INTO ledger VALUES (?, ?, ?, ?, ?, ?)", rows)
            except sqlite3.IntegrityError as err:
                self._schemas, self._entity_rows = schemas_before, rows_before
                raise SnapshotError(f"{self.path}: a snapshot time is already stored: {err}") from err
            except sqlite3.Error as err:
                self._schemas, self._entity_rows = schemas_before, rows_before
                raise StoreError(f"{self.path}: write failed, nothing of this batch stored: "
                                 f"{err}") from err

    def _encode(self, snapshots: Sequence[PendingWrite]) -> list[tuple[PendingWrite, list, int]]:
        """Encode every field; images on a thread pool (OpenCV releases the GIL)."""
        from robolethe.snapshot import spec_of

        jobs = []
        for snap in snapshots:
            schema = self._schemas.get(snap.entity, {})
            jobs.extend((snap, name, schema.get(name) or spec_of(value), value)
                        for name, value in snap.fields.items())
        n_images = sum(1 for job in jobs if job[2].is_image)
        if n_images >= 2:
            results = list(_encoder_pool().map(lambda j: codec.encode(j[2], j[3]), jobs))
        else:
            results = [codec.encode(j[2], j[3]) for j in jobs]
        by_snap: dict[int, list] = {}
        for (snap, name, _, _), (c, data) in zip(jobs, results):
            by_snap.setdefault(id(snap), []).append((name, c, data))
        out = []
        for snap in snapshots:
            blobs = by_snap.get(id(snap), [])
            out.append((snap, blobs, sum(codec.stored_size(b[2]) for b in blobs)))
        return out

    def register(self, entity: IDLike) -> None:
        """Make an entity known before it has stored snapshots (its schema stays empty)."""
        eid = entity_id(entity)
        if eid in self._entity_rows:
            return
        conn = self._conn()
        with self._write_lock, self._transaction(conn):
            self._ensure_entity(conn, eid, {})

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
        times = [int(t) for t in times]
        conn = self._conn()
        with self._write_lock:
            try:
                with self._transaction(conn):
                    conn.execute("CREATE TEMP TABLE IF NOT EXISTS doomed (t INTEGER PRIMARY KEY)")
                    conn.execute("DELETE FROM doomed")
                    conn.executemany("INSERT OR IGNORE INTO doomed VALUES (?)", [(t,) for t in times])
                    for table in ("blobs", "latents"):
                        conn.execute(f"DELETE FROM {table} WHERE snapshot IN (SELECT id FROM "
                                     "snapshots WHERE entity = ? AND t IN (SELECT t FROM doomed))",
                                     (row,))
                    conn.execute("DELETE FROM uses WHERE entity = ? AND t IN (SELECT t FROM doomed)",
                                 (row,))
                    n = conn.execute("DELETE FROM snapshots WHERE entity = ? AND t IN "
                                     "(SELECT t FROM doomed)", (row,)).rowcount
                    conn.execute("UPDATE entities SET forgotten_offline = forgotten_offline + ? "
                                 "WHERE id = ?", (n, row))
                    conn.executemany("INSERT INTO ledger VALUES (?, ?, ?, ?, ?, ?)",
                                     [(row, r.time_ns, r.mechanism, r.score, r.threshold,
                                       int(r.kept)) for r in ledger])
                    if sleep_mark is not None:
                        conn.execute("INSERT OR REPLACE INTO sleep_state VALUES (?, ?, ?)",
                                     (row, sleep_mark[0], int(sleep_mark[1])))
            except sqlite3.Error as err:
                raise StoreError(f"{self.path}: delete failed, nothing deleted: {err}") from err
        return n

    def reclaim(self) -> None:
        """Give the space of deleted data back to the file system (the file shrinks)."""
        conn = self._conn()
        with self._write_lock:
            conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
            conn.execute("VACUUM")
            conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")

    # --- offline forgetting support -----------------------------------------------------

    def add_encoder(self, kind: str, content_hash: str, config: dict[str, Any],
                    weights: bytes) -> int:
        """Store a trained encoder once (deduplicated by content hash); returns its id."""
        conn = self._conn()
        with self._write_lock, self._transaction(conn):
            row = conn.execute("SELECT id FROM encoders WHERE hash = ?", (content_hash,)).fetchone()
            if row is not None:
                return int(row[0])
            cur = conn.execute("INSERT INTO encoders (hash, kind, config, weights) VALUES (?, ?, ?, ?)",
                               (content_hash, kind, json.dumps(config, sort_keys=True), weights))
            return int(cur.lastrowid)  # type: ignore[arg-type]

    def encoders(self) -> list[dict[str, Any]]:
        """The stored encoders: id, hash, kind, config (without weights)."""
        rows = self._conn().execute("SELECT id, hash, kind, config FROM encoders ORDER BY id")
        return [{"id": i, "hash": h, "kind": k, "config": json.loads(c)} for i, h, k, c in rows]

    def encoder_weights(self, encoder_id: int) -> bytes:
        row = self._conn().execute("SELECT weights FROM encoders WHERE id = ?",
                                   (encoder_id,)).fetchone()
        if row is None:
            raise StoreError(f"{self.path}: no encoder {encoder_id}")
        return bytes(row[0])

    def load_encoder(self, encoder_id: int) -> Any:
        """The stored encoder as a ready model (cached per store)."""
        cache = self.__dict__.setdefault("_encoder_cache", {})
        if encoder_id not in cache:
            from robolethe.encoders.wae import TrainedEncoder

            cache[encoder_id] = TrainedEncoder.from_bytes(self.encoder_weights(encoder_id))
        return cache[encoder_id]

    def write_latents(self, entity: IDLike, field: str, encoder_id: int,
                      times: Sequence[int], vectors: np.ndarray) -> None:
        """Store (or replace) latent vectors of stored snapshots, in one transaction."""
        eid = entity_id(entity)
        row = self._row(eid)
        vecs = np.ascontiguousarray(vectors, dtype=np.float32)
        conn = self._conn()
        with self._write_lock, self._transaction(conn):
            ids = dict(conn.execute("SELECT t, id FROM snapshots WHERE entity = ?", (row,)))
            conn.executemany("INSERT OR REPLACE INTO latents VALUES (?, ?, ?, ?)",
                             [(ids[int(t)], field, encoder_id, v.tobytes())
                              for t, v in zip(times, vecs)])
            self._update_nbytes(conn, row)

    def latents(self, entity: IDLike) -> tuple[np.ndarray, np.ndarray, int | None]:
        """``(times, vectors, encoder id)`` of the entity's encoded snapshots, ascending."""
        eid = entity_id(entity)
        rows = self._conn().execute(
            "SELECT s.t, l.vec, l.encoder FROM latents l JOIN snapshots s ON s.id = l.snapshot "
            "WHERE s.entity = ? ORDER BY s.t", (self._row(eid),)).fetchall()
        if not rows:
            return np.zeros(0, np.int64), np.zeros((0, 0), np.float32), None
        times = np.array([r[0] for r in rows], dtype=np.int64)
        vecs = np.stack([np.frombuffer(r[1], np.float32) for r in rows])
        return times, vecs, int(rows[-1][2])

    def drop_raw(self, entity: IDLike, field: str) -> int:
        """Delete the raw data of ``field`` wherever a latent of it is stored (keep_raw off).

        Returns:
            How many raw blobs were dropped.
        """
        eid = entity_id(entity)
        row = self._row(eid)
        conn = self._conn()
        with self._write_lock, self._transaction(conn):
            n = conn.execute(
                "DELETE FROM blobs WHERE field = ? AND snapshot IN (SELECT l.snapshot FROM latents "
                "l JOIN snapshots s ON s.id = l.snapshot WHERE s.entity = ? AND l.field = ?)",
                (field, row, field)).rowcount
            self._update_nbytes(conn, row)
        return n

    def _update_nbytes(self, conn: sqlite3.Connection, row: int) -> None:
        conn.execute(
            "UPDATE snapshots SET nbytes = coalesce((SELECT sum(length(data)) FROM blobs "
            "WHERE blobs.snapshot = snapshots.id), 0) + coalesce((SELECT length(vec) FROM "
            "latents WHERE latents.snapshot = snapshots.id), 0) WHERE entity = ?", (row,))

    def sleep_marks(self, entity: IDLike) -> dict[str, int]:
        """Per offline step, the newest time already judged for this entity."""
        rows = self._conn().execute("SELECT step, judged_until FROM sleep_state WHERE entity = ?",
                                    (self._row(entity_id(entity)),))
        return dict(rows)

    def set_sleep_mark(self, entity: IDLike, step: str, judged_until: int) -> None:
        conn = self._conn()
        with self._write_lock, self._transaction(conn):
            conn.execute("INSERT OR REPLACE INTO sleep_state VALUES (?, ?, ?)",
                         (self._row(entity_id(entity)), step, int(judged_until)))

    def record_uses(self, uses: Iterable[tuple[MemoryID, int, int]]) -> None:
        """Record recalls ``(entity, snapshot time, time of use)``, all in ns."""
        rows = [(self._row(e), t, u) for e, t, u in uses]
        if not rows:
            return
        conn = self._conn()
        with self._write_lock, self._transaction(conn):
            conn.executemany("INSERT INTO uses VALUES (?, ?, ?)", rows)

    def uses(self, entity: IDLike) -> dict[int, list[int]]:
        """Snapshot time → times it was recalled."""
        out: dict[int, list[int]] = {}
        for t, u in self._conn().execute("SELECT t, used_ns FROM uses WHERE entity = ? ORDER BY t",
                                         (self._row(entity_id(entity)),)):
            out.setdefault(t, []).append(u)
        return out

    def data_arrays(self, entity: IDLike, field: str,
                    times: Sequence[int] | None = None) -> Iterator[tuple[int, Any]]:
        """``(time, raw value)`` of one field, ascending, without building whole snapshots."""
        eid = entity_id(entity)
        spec = self._schemas[eid][field]
        sql = ("SELECT s.t, b.codec, b.data FROM snapshots s JOIN blobs b ON b.snapshot = s.id "
               "WHERE s.entity = ? AND b.field = ? ORDER BY s.t")
        wanted = None if times is None else set(int(t) for t in times)
        for t, c, data in self._conn().execute(sql, (self._row(eid), field)):
            if wanted is None or t in wanted:
                yield t, codec.decode(spec, c, data)

    # --- reading -------------------------------------------------------------------------

    def _snapshots(self, eid: MemoryID, where: str, params: Sequence[Any], order: str,
                   limit: int | None, with_data: bool) -> list[Snapshot]:
        row = self._row(eid)
        sql = f"SELECT id, t FROM snapshots WHERE entity = ? {where} ORDER BY t {order}"
        if limit is not None:
            sql += f" LIMIT {int(limit)}"
        conn = self._conn()
        rows = conn.execute(sql, (row, *params)).fetchall()
        if not with_data or not rows:
            return [Snapshot(eid, t, None) for _, t in rows]
        schema = self._schemas[eid]
        data: dict[int, dict[str, Any]] = {sid: {} for sid, _ in rows}
        ids = [sid for sid, _ in rows]
        for start in range(0, len(ids), 500):
            chunk = ids[start:start + 500]
            marks = ",".join("?" * len(chunk))
            for sid, name, c, blob in conn.execute(
                    f"SELECT snapshot, field, codec, data FROM blobs WHERE snapshot IN ({marks})",
                    chunk):
                data[sid][name] = codec.decode(schema[name], c, blob)
        rebuilt = self._reconstruct(conn, schema, data)
        return [Snapshot(eid, t, data[sid], rebuilt.get(sid, frozenset())) for sid, t in rows]

    def _reconstruct(self, conn: sqlite3.Connection, schema: dict[str, FieldSpec],
                     data: dict[int, dict[str, Any]]) -> dict[int, frozenset[str]]:
        """Decode latents into the fields whose raw data was dropped (keep_raw off)."""
        incomplete = [sid for sid, fields in data.items() if len(fields) < len(schema)]
        if not incomplete:
            return {}
        marks = ",".join("?" * len(incomplete))
        rows = conn.execute(f"SELECT snapshot, field, encoder, vec FROM latents WHERE snapshot "
                            f"IN ({marks})", incomplete).fetchall()
        rebuilt: dict[int, frozenset[str]] = {}
        by_encoder: dict[tuple[int, str], list[tuple[int, np.ndarray]]] = {}
        for sid, name, enc, vec in rows:
            if name not in data[sid]:
                by_encoder.setdefault((enc, name), []).append((sid, np.frombuffer(vec, np.float32)))
        for (enc, name), items in by_encoder.items():
            spec = schema[name]
            model = self.load_encoder(enc)
            images = model.decode(np.stack([v for _, v in items]), size=spec.shape[:2])
            for (sid, _), img in zip(items, images):
                value = img.astype(np.dtype(spec.dtype), copy=False)
                if len(spec.shape) == 2 or spec.shape[-1] != img.shape[-1]:
                    value = _match_channels(value, spec.shape)
                data[sid][name] = value
                rebuilt[sid] = rebuilt.get(sid, frozenset()) | {name}
        return rebuilt

    def count(self, entity: IDLike) -> int:
        row = self._row(entity_id(entity))
        return self._conn().execute("SELECT count(*) FROM snapshots WHERE entity = ?",
                                    (row,)).fetchone()[0]

    def times(self, entity: IDLike) -> np.ndarray:
        """Every stored time of the entity, ascending, as int64 ns."""
        row = self._row(entity_id(entity))
        cur = self._conn().execute("SELECT t FROM snapshots WHERE entity = ? ORDER BY t", (row,))
        return np.fromiter((t for (t,) in cur), dtype=np.int64)

    def latest(self, entity: IDLike, with_data: bool = True) -> Snapshot | None:
        got = self._snapshots(entity_id(entity), "", (), "DESC", 1, with_data)
        return got[0] if got else None

    def at_or_before(self, entity: IDLike, time_ns: int, with_data: bool = True) -> Snapshot | None:
        got = self._snapshots(entity_id(entity), "AND t <= ?", (time_ns,), "DESC", 1, with_data)
        return got[0] if got else None

    def at_or_after(self, entity: IDLike, time_ns: int, with_data: bool = True) -> Snapshot | None:
        got = self._snapshots(entity_id(entity), "AND t >= ?", (time_ns,), "ASC", 1, with_data)
        return got[0] if got else None

    def range(self, entity: IDLike, start_ns: int, end_ns: int,
              with_data: bool = True) -> list[Snapshot]:
        """Snapshots with ``start_ns <= t <= end_ns``, ascending."""
        return self._snapshots(entity_id(entity), "AND t >= ? AND t <= ?", (start_ns, end_ns),
                               "ASC", None, with_data)

    def iter_backward(self, entity: IDLike, with_data: bool = True,
                      before_ns: int | None = None, page: int = 32) -> Iterator[Snapshot]:
        """Lazily yield snapshots newest first (only those older than ``before_ns`` if given)."""
        eid = entity_id(entity)
        cursor = before_ns
        while True:
            if cursor is None:
                got = self._snapshots(eid, "", (), "DESC", page, with_data)
            else:
                got = self._snapshots(eid, "AND t < ?", (cursor,), "DESC", page, with_data)
            yield from got
            if len(got) < page:
                return
            cursor = got[-1].time_ns

    def iter_forward(self, entity: IDLike, with_data: bool = True,
                     after_ns: int | None = None, page: int = 64) -> Iterator[Snapshot]:
        """Lazily yield snapshots oldest first (only those newer than ``after_ns`` if given)."""
        eid = entity_id(entity)
        cursor = after_ns
        while True:
            if cursor is None:
                got = self._snapshots(eid, "", (), "ASC", page, with_data)
            else:
                got = self._snapshots(eid, "AND t > ?", (cursor,), "ASC", page, with_data)
            yield from got
            if len(got) < page:
                return
            cursor = got[-1].time_ns

    def newest_times(self) -> dict[MemoryID, int]:
        """The newest stored time per entity."""
        self._refresh_entities()
        by_row = {row: eid for eid, row in self._entity_rows.items()}
        cur = self._conn().execute("SELECT entity, max(t) FROM snapshots GROUP BY entity")
        return {by_row[row]: t for row, t in cur if row in by_row}

    def info(self, entity: IDLike) -> EntityInfo:
        eid = entity_id(entity)
        row = self._row(eid)
        conn = self._conn()
        offered, kept, nbytes_off, forgotten = conn.execute(
            "SELECT offered, kept_online, offered_nbytes, forgotten_offline FROM entities "
            "WHERE id = ?", (row,)).fetchone()
        stored, stored_bytes, first, last = conn.execute(
            "SELECT count(*), coalesce(sum(nbytes), 0), min(t), max(t) FROM snapshots "
            "WHERE entity = ?", (row,)).fetchone()
        return EntityInfo(eid, self.schema(eid), offered, kept, forgotten, stored,
                          stored_bytes, nbytes_off, first, last)

    def ledger(self, entity: IDLike | None = None) -> Iterator[LedgerRow]:
        """Ledger rows in (entity, time) order, for one entity or all."""
        self._refresh_entities()
        by_row = {row: eid for eid, row in self._entity_rows.items()}
        sql = "SELECT entity, t, mechanism, score, threshold, kept FROM ledger"
        params: tuple[Any, ...] = ()
        if entity is not None:
            sql += " WHERE entity = ?"
            params = (self._row(entity_id(entity)),)
        for row, t, mech, score, thr, kept in self._conn().execute(sql + " ORDER BY entity, t, rowid",
                                                                   params):
            yield LedgerRow(by_row[row], t, mech, score, thr, bool(kept))

    def file_size(self) -> int:
        """Bytes on disk: the database file plus its write-ahead log."""
        total = 0
        for suffix in ("", "-wal"):
            p = Path(str(self.path) + suffix)
            if p.exists():
                total += p.stat().st_size
        return total

    def integrity_check(self) -> list[str]:
        """SQLite's own integrity check; an empty list means healthy."""
        rows = [r[0] for r in self._conn().execute("PRAGMA integrity_check")]
        return [] if rows == ["ok"] else rows


def _match_channels(img: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """Fit a decoded RGB image to a stored grey (HxW or HxWx1) or RGBA shape."""
    if len(shape) == 2 or shape[-1] == 1:
        grey = img.mean(axis=-1).astype(img.dtype)
        return grey.reshape(shape)
    if shape[-1] == 4:
        alpha = np.full(img.shape[:2] + (1,), np.iinfo(img.dtype).max, img.dtype)
        return np.concatenate([img, alpha], axis=-1)
    return img


_POOL: ThreadPoolExecutor | None = None
_POOL_LOCK = threading.Lock()


def _encoder_pool() -> ThreadPoolExecutor:
    global _POOL
    with _POOL_LOCK:
        if _POOL is None:
            _POOL = ThreadPoolExecutor(max_workers=max(1, min(4, os.cpu_count() or 1)),
                                       thread_name_prefix="robolethe-encode")
        return _POOL


def remove_ltm(path: str | Path) -> None:
    """Delete an LTM file with its write-ahead log and shared-memory files, if present."""
    for suffix in ("", "-wal", "-shm"):
        Path(str(path) + suffix).unlink(missing_ok=True)


def open_ltm(path: str | Path) -> SQLiteStore:
    """Open an existing LTM read-only (for queries, replay, training)."""
    if not os.path.exists(path):
        raise StoreError(f"{path}: no such LTM")
    return SQLiteStore(path, readonly=True)
