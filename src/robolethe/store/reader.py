"""Reading an LTM: one SQLite file, queried by any number of threads and processes at once.

:class:`SQLiteReader` has no method that changes the file; :func:`open_ltm` returns one. The
writer (:class:`~robolethe.store.writer.SQLiteWriter`) extends it with the write path. Layout
of the file (tables, codecs): ``docs/ARCHITECTURE.md`` §Storage and :mod:`.schema`.

Each thread reads through its own connection. A snapshot whose image survives only as a
latent vector (``keep_raw = false``) is decoded through the :data:`~.base.DecoderFactory`
the reader was given, and marked as reconstructed; the store itself knows no encoder.
"""

from __future__ import annotations

import hashlib
import json
import os
import sqlite3
import threading
import zlib
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from robolethe.errors import (
    InvalidIDError,
    NotAnLTMError,
    StoreError,
    UnknownEntityError,
)
from robolethe.ids import IDLike, MemoryID, entity_id
from robolethe.snapshot import FieldSpec, Snapshot
from robolethe.store import codec, damage, ledger_pack, schema
from robolethe.store.base import Decoder, DecoderFactory, EncoderRecord, EntityInfo, LedgerRow
from robolethe.store.columns import int_columns
from robolethe.store.damage import guarded
from robolethe.store.lock import recover_journal
from robolethe.timeline import nearest_of

__all__ = ["SQLiteReader", "open_ltm"]

#: Config key of a referenced encoder: the SHA-256 of its shared model file's bytes.
SOURCE_SHA256 = "source_sha256"


class SQLiteReader:
    """A read-only LTM.

    Args:
        path: an existing LTM file.
        decoder: builds decoders for stored encoders, to recall images kept only as latents
            (without one, such a query raises :class:`StoreError`).

    Every method that reads the file raises :class:`~robolethe.errors.DamagedLTMError`
    (a :class:`StoreError`) naming the file when SQLite finds it malformed or a stored value
    cannot be read back (:mod:`.damage`), instead of SQLite's own error.

    Raises:
        NotAnLTMError: the file is not a robolethe LTM (it is left untouched).
        DamagedLTMError: the file is an LTM (or an SQLite file) too damaged to open.
        StoreError: the file is missing or cannot be opened.
    """

    _readonly = True

    def __init__(self, path: str | os.PathLike[str], decoder: DecoderFactory | None = None
                 ) -> None:
        self.path = Path(path)
        self._decoder_factory = decoder
        self._decoders: dict[int, Decoder] = {}
        self._local = threading.local()
        self._entity_rows: dict[MemoryID, int] = {}
        self._schemas: dict[MemoryID, dict[str, FieldSpec]] = {}
        self._all_connections: list[sqlite3.Connection] = []
        self._conn_lock = threading.Lock()
        self._closed = False
        self._missing_tables: list[str] = []
        self._version = schema.VERSION
        self._format_known = False  # compatibility views only once the format is checked
        if self._readonly:
            self._open_existing()

    @property
    def readonly(self) -> bool:
        """``True`` for a reader; a writer is not."""
        return self._readonly

    # --- connections and format ----------------------------------------------------------

    @guarded
    def _open_existing(self) -> None:
        if not self.path.exists():
            raise StoreError(f"{self.path}: no such LTM")
        if self.path.is_dir():
            raise StoreError(f"{self.path} is a folder, not an LTM file")
        if self.path.stat().st_size == 0:
            raise NotAnLTMError(f"{self.path} is an empty file, not a robolethe LTM")
        # A read-only connection cannot roll back the journal of a killed rewrite.
        recover_journal(self.path)
        conn = self._conn()
        self._check_format(conn)
        self._load_entities(conn)

    def _connect(self) -> sqlite3.Connection:
        return sqlite3.connect(f"file:{self.path}?mode=ro", uri=True, check_same_thread=False,
                               isolation_level=None)

    def _conn(self) -> sqlite3.Connection:
        if self._closed:
            raise StoreError(f"{self.path}: the store is closed")
        conn: sqlite3.Connection | None = getattr(self._local, "conn", None)
        if conn is None:
            try:
                conn = self._connect()
                conn.execute("PRAGMA busy_timeout = 10000")
                if self._readonly and self._format_known:
                    self._compat(conn)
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
            present = {r[0] for r in conn.execute(
                "SELECT name FROM sqlite_master WHERE type='table'")}
        except (sqlite3.DatabaseError, UnicodeDecodeError) as err:
            self.close()
            if damage.is_damage(err) and damage.has_sqlite_header(self.path):
                raise damage.damaged(self.path, err) from err
            raise NotAnLTMError(f"{self.path} is not a robolethe LTM ({err})") from err
        if row is None or row[0] != schema.FORMAT:
            self.close()
            raise NotAnLTMError(f"{self.path} is an SQLite file but not a robolethe LTM")
        try:
            number = int(version[0]) if version is not None else None
        except (TypeError, ValueError):
            number = None
        if number is None:
            self.close()
            raise damage.damaged(self.path, "its format version is unreadable: "
                                 f"{version and version[0]!r}")
        if number > schema.VERSION:
            self.close()
            raise NotAnLTMError(f"{self.path}: LTM format version {number} is newer than this "
                                f"robolethe understands ({schema.VERSION})")
        self._missing_tables = [t for t in schema.TABLES if t not in present]
        self._version = number
        self._format_known = True
        if self._readonly:
            try:
                self._compat(conn)
            except sqlite3.Error as err:
                self.close()
                if damage.is_damage(err):
                    raise damage.damaged(self.path, err) from err
                raise StoreError(f"{self.path}: cannot read format version {number}: "
                                 f"{err}") from err

    def _compat(self, conn: sqlite3.Connection) -> None:
        """Read an older file as the current format, leaving it unchanged."""
        if self._missing_tables:
            # An LTM from before a table existed: read it as if that table were empty.
            schema.attach_missing(conn, self._missing_tables)
        schema.compat_views(conn, self._version)

    def _load_entities(self, conn: sqlite3.Connection) -> None:
        try:
            rows = conn.execute("SELECT id, name, schema FROM entities").fetchall()
        except (sqlite3.Error, UnicodeDecodeError) as err:
            if damage.is_damage(err):
                raise damage.damaged(self.path, f"the entity table cannot be read: {err}"
                                     ) from err
            raise StoreError(f"{self.path}: cannot read the entity table: {err}") from err
        for row_id, name, text in rows:
            try:
                eid = MemoryID.parse(name)
                fields = {k: FieldSpec.from_json(v) for k, v in json.loads(text).items()}
            except (InvalidIDError, ValueError, TypeError, KeyError, AttributeError) as err:
                raise damage.damaged(self.path, f"entity row {row_id} ({name!r}) has an "
                                     f"unreadable name or schema: {err}") from err
            self._entity_rows[eid] = int(row_id)
            self._schemas[eid] = fields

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

    def __enter__(self) -> SQLiteReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({str(self.path)!r})"

    # --- entities ------------------------------------------------------------------------

    @guarded
    def entities(self) -> list[MemoryID]:
        """Every entity the LTM knows, in ID order."""
        self._refresh_entities()
        return sorted(self._entity_rows)

    def _refresh_entities(self) -> None:
        # A writer in another process may have added entities since we loaded them (a
        # writer itself is the only one adding, so it never needs to look).
        if self._readonly:
            self._load_entities(self._conn())

    @guarded
    def schema(self, entity: IDLike) -> dict[str, FieldSpec]:
        """The entity's fields and their fixed types (empty if unknown)."""
        eid = entity_id(entity)
        if eid not in self._schemas:
            self._refresh_entities()
        return dict(self._schemas.get(eid, {}))

    @guarded
    def has_entity(self, entity: IDLike) -> bool:
        eid = entity_id(entity)
        if eid not in self._entity_rows:
            self._refresh_entities()
        return eid in self._entity_rows

    @guarded
    def _row(self, eid: MemoryID) -> int:
        row = self._entity_rows.get(eid)
        if row is None:
            self._refresh_entities()
            row = self._entity_rows.get(eid)
            if row is None:
                raise UnknownEntityError(f"{self.path} holds no entity {eid}")
        return row

    # --- offline-pass records (read side) ------------------------------------------------

    @guarded
    def encoders(self) -> list[EncoderRecord]:
        """The stored encoders, oldest first (without their weights)."""
        rows = self._conn().execute("SELECT id, hash, kind, config, source FROM encoders "
                                    "ORDER BY id")
        return [EncoderRecord(int(i), h, k, json.loads(c), src) for i, h, k, c, src in rows]

    @guarded
    def encoder_weights(self, encoder_id: int) -> bytes:
        """The serialised weights of a stored encoder (read from its shared model file if
        the LTM only references it, and verified against the SHA-256 recorded then).

        Raises:
            StoreError: no such encoder, or its shared model file is missing or changed.
        """
        row = self._conn().execute("SELECT weights, source, config, hash FROM encoders "
                                   "WHERE id = ?", (encoder_id,)).fetchone()
        if row is None:
            raise StoreError(f"{self.path}: no encoder {encoder_id}")
        weights, source, config, content_hash = row
        if source is None:
            return bytes(weights)
        try:
            data = Path(source).read_bytes()
        except OSError as err:
            raise StoreError(f"{self.path}: encoder {content_hash[:12]} is kept in the shared "
                             f"model file {source}, which cannot be read ({err.strerror or err}); "
                             "put the file back there, or run sleep with --encoder MODEL "
                             "--encoder-storage embed to store it in the LTM") from err
        expected = json.loads(config).get(SOURCE_SHA256)
        if hashlib.sha256(data).hexdigest() != expected:
            raise StoreError(f"{self.path}: the shared model file {source} is not the encoder "
                             f"{content_hash[:12]} this LTM was encoded with (its SHA-256 "
                             "changed)")
        return data

    @guarded
    def latents(self, entity: IDLike) -> tuple[np.ndarray, np.ndarray, int | None]:
        """``(times, vectors, encoder id)`` of the entity's encoded snapshots, ascending;
        vectors as float32 whatever their stored dtype."""
        eid = entity_id(entity)
        rows = self._conn().execute(
            "SELECT s.t, l.vec, l.encoder, l.dtype, l.scale FROM latents l JOIN snapshots s "
            "ON s.id = l.snapshot WHERE s.entity = ? ORDER BY s.t", (self._row(eid),)).fetchall()
        if not rows:
            return np.zeros(0, np.int64), np.zeros((0, 0), np.float32), None
        times = np.array([r[0] for r in rows], dtype=np.int64)
        vecs = np.stack([codec.unpack_latent(r[1], r[3], r[4]) for r in rows])
        return times, vecs, int(rows[-1][2])

    @guarded
    def sleep_marks(self, entity: IDLike) -> dict[str, int]:
        """Per offline step, the newest time already judged for this entity."""
        rows = self._conn().execute("SELECT step, judged_until FROM sleep_state WHERE entity = ?",
                                    (self._row(entity_id(entity)),))
        return {str(step): int(t) for step, t in rows}

    @guarded
    def uses(self, entity: IDLike) -> dict[int, list[int]]:
        """Snapshot time → times it was recalled (ns)."""
        out: dict[int, list[int]] = {}
        for t, u in self._conn().execute("SELECT t, used_ns FROM uses WHERE entity = ? ORDER BY t",
                                         (self._row(entity_id(entity)),)):
            out.setdefault(t, []).append(u)
        return out

    @guarded
    def data_arrays(self, entity: IDLike, field: str,
                    times: Sequence[int] | None = None) -> Iterator[tuple[int, Any]]:
        """``(time, stored value)`` of one field, ascending, without building whole snapshots
        (decoded from whatever tier holds it; fields kept only as latents are not yielded)."""
        eid = entity_id(entity)
        spec = self.schema(eid)[field]
        sql = ("SELECT s.t, b.codec, b.data FROM snapshots s JOIN blobs b ON b.snapshot = s.id "
               "WHERE s.entity = ? AND b.field = ? ORDER BY s.t")
        wanted = None if times is None else {int(t) for t in times}
        for t, c, data in self._conn().execute(sql, (self._row(eid), field)):
            if wanted is None or t in wanted:
                yield t, self._decode(eid, t, {field: spec}, field, c, data)

    # --- queries (the Timeline) ----------------------------------------------------------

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
        fields = self._schemas[eid]
        data: dict[int, dict[str, Any]] = {sid: {} for sid, _ in rows}
        times = dict(rows)
        tiers: dict[int, dict[str, str]] = {}
        ids = [sid for sid, _ in rows]
        for start in range(0, len(ids), 500):
            chunk = ids[start:start + 500]
            marks = ",".join("?" * len(chunk))
            for sid, name, c, blob in conn.execute(
                    f"SELECT snapshot, field, codec, data FROM blobs WHERE snapshot IN ({marks})",
                    chunk):
                data[sid][name] = self._decode(eid, times[sid], fields, name, c, blob)
                if codec.tier_of(c) != "raw":
                    tiers.setdefault(sid, {})[name] = codec.tier_of(c)
        rebuilt = self._reconstruct(conn, eid, fields, data)
        for sid, names in rebuilt.items():
            tiers.setdefault(sid, {}).update(dict.fromkeys(names, "latent"))
        return [Snapshot(eid, t, data[sid], rebuilt.get(sid, frozenset()),
                         tiers=tiers.get(sid, {})) for sid, t in rows]

    def _decode(self, eid: MemoryID, time_ns: int, fields: dict[str, FieldSpec], name: str,
                c: str, value: Any) -> Any:
        """One stored field decoded; a value that cannot be is damage of the file."""
        spec = fields.get(name)
        if spec is None:
            raise damage.damaged(self.path, f"{eid}@{time_ns} holds a field {name!r} that its "
                                 "entity does not have")
        try:
            return codec.decode(spec, c, value)
        except (StoreError, ValueError, TypeError, zlib.error) as err:
            raise damage.damaged(self.path, f"{eid}@{time_ns} field {name!r}: {err}") from err

    def _reconstruct(self, conn: sqlite3.Connection, eid: MemoryID,
                     fields: dict[str, FieldSpec],
                     data: dict[int, dict[str, Any]]) -> dict[int, frozenset[str]]:
        """Decode latents into the fields whose raw data was dropped (keep_raw off)."""
        incomplete = [sid for sid, values in data.items() if len(values) < len(fields)]
        if not incomplete:
            return {}
        marks = ",".join("?" * len(incomplete))
        rows = conn.execute(f"SELECT snapshot, field, encoder, vec, dtype, scale FROM latents "
                            f"WHERE snapshot IN ({marks})", incomplete).fetchall()
        rebuilt: dict[int, frozenset[str]] = {}
        by_encoder: dict[tuple[int, str], list[tuple[int, np.ndarray]]] = {}
        for sid, name, enc, vec, dtype, scale in rows:
            if name not in data[sid]:
                try:
                    vector = codec.unpack_latent(vec, dtype, scale)
                except (StoreError, ValueError, TypeError) as err:
                    raise damage.damaged(self.path, f"the latent of {eid} snapshot row {sid} "
                                         f"cannot be read: {err}") from err
                by_encoder.setdefault((enc, name), []).append((sid, vector))
        for (enc, name), items in by_encoder.items():
            spec = fields[name]
            images = self._decoder(eid, enc).decode(np.stack([v for _, v in items]),
                                                    size=(spec.shape[0], spec.shape[1]))
            for (sid, _), img in zip(items, images, strict=True):
                value = img.astype(np.dtype(spec.dtype), copy=False)
                if value.dtype.itemsize == 2:
                    value = value * np.uint16(257)  # decoders give 0-255; a uint16 field 0-65535
                if len(spec.shape) == 2 or spec.shape[-1] != img.shape[-1]:
                    value = _match_channels(value, spec.shape)
                data[sid][name] = value
                rebuilt[sid] = rebuilt.get(sid, frozenset()) | {name}
        return rebuilt

    def _decoder(self, eid: MemoryID, encoder_id: int) -> Decoder:
        got = self._decoders.get(encoder_id)
        if got is not None:
            return got
        if self._decoder_factory is None:
            raise StoreError(f"{self.path}: {eid} keeps some images only as latent vectors; "
                             "open the LTM with a decoder to recall them (robolethe.open_ltm "
                             "and Memory pass one)")
        record = next((e for e in self.encoders() if e.id == encoder_id), None)
        if record is None:
            raise damage.damaged(self.path, f"latents of {eid} name encoder {encoder_id}, "
                                 "which is not stored")
        decoder = self._decoder_factory(record.kind, self.encoder_weights(encoder_id))
        self._decoders[encoder_id] = decoder
        return decoder

    @guarded
    def count(self, entity: IDLike) -> int:
        """How many snapshots of the entity are stored."""
        row = self._row(entity_id(entity))
        n: int = self._conn().execute("SELECT count(*) FROM snapshots WHERE entity = ?",
                                      (row,)).fetchone()[0]
        return n

    @guarded
    def times(self, entity: IDLike) -> np.ndarray:
        """Every stored time of the entity, ascending, as int64 ns."""
        row = self._row(entity_id(entity))
        cur = self._conn().execute("SELECT t FROM snapshots WHERE entity = ? ORDER BY t", (row,))
        return np.fromiter((t for (t,) in cur), dtype=np.int64)

    @guarded
    def sizes(self, entity: IDLike) -> tuple[np.ndarray, np.ndarray]:
        """``(times, stored bytes)`` of every stored snapshot of the entity, ascending (int64)."""
        row = self._row(entity_id(entity))
        t, nbytes = int_columns(self._conn(), "SELECT t, nbytes FROM snapshots WHERE entity = ?",
                                ("t", "nbytes"), (row,))
        return t, nbytes

    @guarded
    def latent_times(self, entity: IDLike) -> np.ndarray:
        """Times of the entity's snapshots that have a latent vector, ascending (int64), without
        reading the vectors."""
        (t,) = int_columns(self._conn(), "SELECT s.t AS t FROM latents l JOIN snapshots s ON "
                           "s.id = l.snapshot WHERE s.entity = ?", ("t",),
                           (self._row(entity_id(entity)),))
        return np.unique(t)

    @guarded
    def latest(self, entity: IDLike, with_data: bool = True) -> Snapshot | None:
        """The newest stored snapshot, or ``None``."""
        got = self._snapshots(entity_id(entity), "", (), "DESC", 1, with_data)
        return got[0] if got else None

    @guarded
    def at_or_before(self, entity: IDLike, time_ns: int, with_data: bool = True) -> Snapshot | None:
        """The newest stored snapshot at or before ``time_ns``."""
        got = self._snapshots(entity_id(entity), "AND t <= ?", (time_ns,), "DESC", 1, with_data)
        return got[0] if got else None

    @guarded
    def at_or_after(self, entity: IDLike, time_ns: int, with_data: bool = True) -> Snapshot | None:
        """The oldest stored snapshot at or after ``time_ns``."""
        got = self._snapshots(entity_id(entity), "AND t >= ?", (time_ns,), "ASC", 1, with_data)
        return got[0] if got else None

    @guarded
    def nearest(self, entity: IDLike, time_ns: int, with_data: bool = True) -> Snapshot | None:
        """The stored snapshot closest in time to ``time_ns`` (the earlier one on a tie)."""
        return nearest_of(self, entity, time_ns, with_data)

    @guarded
    def range(self, entity: IDLike, start_ns: int, end_ns: int,
              with_data: bool = True) -> list[Snapshot]:
        """Snapshots with ``start_ns <= t <= end_ns``, ascending."""
        return self._snapshots(entity_id(entity), "AND t >= ? AND t <= ?", (start_ns, end_ns),
                               "ASC", None, with_data)

    @guarded
    def iter_backward(self, entity: IDLike, with_data: bool = True,
                      before_ns: int | None = None, page: int = 32) -> Iterator[Snapshot]:
        """Lazily yield snapshots newest first (only those older than ``before_ns`` if given)."""
        yield from self._iter(entity_id(entity), with_data, before_ns, page, "DESC", "<")

    @guarded
    def iter_forward(self, entity: IDLike, with_data: bool = True,
                     after_ns: int | None = None, page: int = 64) -> Iterator[Snapshot]:
        """Lazily yield snapshots oldest first (only those newer than ``after_ns`` if given)."""
        yield from self._iter(entity_id(entity), with_data, after_ns, page, "ASC", ">")

    def _iter(self, eid: MemoryID, with_data: bool, cursor: int | None, page: int, order: str,
              beyond: str) -> Iterator[Snapshot]:
        if page < 1:
            raise ValueError(f"page must be >= 1, got {page}")
        while True:
            if cursor is None:
                got = self._snapshots(eid, "", (), order, page, with_data)
            else:
                got = self._snapshots(eid, f"AND t {beyond} ?", (cursor,), order, page, with_data)
            yield from got
            if len(got) < page:
                return
            cursor = got[-1].time_ns

    @guarded
    def newest_times(self) -> dict[MemoryID, int]:
        """The newest stored time per entity."""
        self._refresh_entities()
        by_row = {row: eid for eid, row in self._entity_rows.items()}
        cur = self._conn().execute("SELECT entity, max(t) FROM snapshots GROUP BY entity")
        return {by_row[row]: t for row, t in cur if row in by_row}

    # --- statistics and the ledger -------------------------------------------------------

    @guarded
    def info(self, entity: IDLike) -> EntityInfo:
        """Counters, sizes and time span of one entity."""
        eid = entity_id(entity)
        row = self._row(eid)
        conn = self._conn()
        offered, kept, nbytes_off, forgotten, sampled, sampled_bytes = conn.execute(
            "SELECT offered, kept_online, offered_nbytes, forgotten_offline, sampled, "
            "sampled_nbytes FROM entities WHERE id = ?", (row,)).fetchone()
        stored, stored_bytes, recorded, first, last = conn.execute(
            "SELECT count(*), coalesce(sum(nbytes), 0), coalesce(sum(coalesce(recorded_nbytes, "
            "nbytes)), 0), min(t), max(t) FROM snapshots WHERE entity = ?", (row,)).fetchone()
        per_tier, field_tiers, codecs = self._tiers(conn, row)
        return EntityInfo(eid, self.schema(eid), offered, kept, forgotten, stored,
                          stored_bytes, nbytes_off, first, last, per_tier, field_tiers, codecs,
                          recorded, sampled, sampled_bytes)

    def _tiers(self, conn: sqlite3.Connection, row: int
               ) -> tuple[dict[str, int], dict[str, dict[str, int]], dict[str, dict[str, int]]]:
        """Bytes per tier, and per field the snapshots at each tier and in each codec."""
        per_tier = dict.fromkeys(codec.TIERS, 0)
        field_tiers: dict[str, dict[str, int]] = {}
        codecs: dict[str, dict[str, int]] = {}
        for name, c, n, nbytes in conn.execute(
                "SELECT b.field, b.codec, count(*), coalesce(sum(length(b.data)), 0) FROM blobs b "
                "JOIN snapshots s ON s.id = b.snapshot WHERE s.entity = ? GROUP BY b.field, "
                "b.codec", (row,)):
            tier = codec.CODEC_TIERS.get(c, "raw")
            per_tier[tier] += int(nbytes)
            by_tier = field_tiers.setdefault(name, {})
            by_tier[tier] = by_tier.get(tier, 0) + int(n)
            codecs.setdefault(name, {})[c] = int(n)
        latent_bytes, = conn.execute(
            "SELECT coalesce(sum(length(l.vec)), 0) FROM latents l JOIN snapshots s ON s.id = "
            "l.snapshot WHERE s.entity = ?", (row,)).fetchone()
        per_tier["latent"] = int(latent_bytes)
        for name, n in conn.execute(
                "SELECT l.field, count(*) FROM latents l JOIN snapshots s ON s.id = l.snapshot "
                "WHERE s.entity = ? AND NOT EXISTS (SELECT 1 FROM blobs b WHERE b.snapshot = "
                "l.snapshot AND b.field = l.field) GROUP BY l.field", (row,)):
            field_tiers.setdefault(name, {})["latent"] = int(n)
        return per_tier, field_tiers, codecs

    @guarded
    def field_codecs(self, entity: IDLike, field: str) -> list[tuple[int, str]]:
        """``(time, codec)`` of one field wherever it has a blob, ascending (no data read)."""
        return [(int(t), str(c)) for t, c in self._conn().execute(
            "SELECT s.t, b.codec FROM snapshots s JOIN blobs b ON b.snapshot = s.id WHERE "
            "s.entity = ? AND b.field = ? ORDER BY s.t", (self._row(entity_id(entity)), field))]

    @guarded
    def stored_blobs(self, entity: IDLike, field: str, times: Sequence[int]
                     ) -> list[tuple[int, str, bytes]]:
        """``(time, codec, bytes)`` of one field at the given stored times that have a blob,
        ascending, as they lie in the file."""
        row = self._row(entity_id(entity))
        out: list[tuple[int, str, bytes]] = []
        wanted = [int(t) for t in times]
        for start in range(0, len(wanted), 500):
            chunk = wanted[start:start + 500]
            marks = ",".join("?" * len(chunk))
            out += [(int(t), str(c), bytes(d)) for t, c, d in self._conn().execute(
                f"SELECT s.t, b.codec, b.data FROM snapshots s JOIN blobs b ON b.snapshot = "
                f"s.id WHERE s.entity = ? AND b.field = ? AND s.t IN ({marks}) ORDER BY s.t",
                (row, field, *chunk)) if isinstance(d, bytes)]
        return out

    @guarded
    def stored_blob(self, entity: IDLike, time_ns: int, field: str) -> tuple[str, bytes] | None:
        """``(codec, bytes)`` of one stored field as it lies in the file (``None``: no blob,
        e.g. kept only as a latent). Export writes compressed images from these unchanged."""
        row = self._conn().execute(
            "SELECT b.codec, b.data FROM blobs b JOIN snapshots s ON s.id = b.snapshot WHERE "
            "s.entity = ? AND s.t = ? AND b.field = ?",
            (self._row(entity_id(entity)), int(time_ns), field)).fetchone()
        if row is None or not isinstance(row[1], bytes):
            return None
        return str(row[0]), bytes(row[1])

    @guarded
    def ledger(self, entity: IDLike | None = None, time_ns: int | None = None
               ) -> Iterator[LedgerRow]:
        """Ledger rows in (entity, time) order, for one entity or all (packed and hot rows
        alike; rows of one snapshot in the order they were written); with ``time_ns`` (and
        an entity), only the rows about that snapshot, read through the indexes."""
        self._refresh_entities()
        by_row = {row: eid for eid, row in self._entity_rows.items()}
        if time_ns is not None:
            if entity is None:
                raise ValueError("ledger(time_ns=...) needs an entity")
            eid = entity_id(entity)
            for _, _, t, mech, score, thr, kept, detail in self.ledger_at(
                    eid, time_ns).value_rows():
                yield LedgerRow(eid, t, mech, score, thr, bool(kept), detail)
            return
        if entity is not None:
            rows = [self._row(entity_id(entity))]
        else:  # one entity at a time: the whole memory's ledger is never in RAM at once
            rows = [int(e) for (e,) in self._conn().execute(
                "SELECT DISTINCT entity FROM main.ledger UNION SELECT DISTINCT entity FROM "
                "main.ledger_packed ORDER BY 1" if self._has_packed() else
                "SELECT DISTINCT entity FROM main.ledger ORDER BY 1")]
        for row in rows:
            cols = ledger_pack.read_ledger(self._conn(), row)
            order = np.lexsort((cols.rowid, cols.t))
            for _, _, t, mech, score, thr, kept, detail in cols.take(order).value_rows():
                yield LedgerRow(by_row[row], t, mech, score, thr, bool(kept), detail)

    def _has_packed(self) -> bool:
        return self._conn().execute("SELECT 1 FROM main.sqlite_master WHERE type = 'table' "
                                    "AND name = 'ledger_packed'").fetchone() is not None

    @guarded
    def ledger_columns(self, entity: IDLike | None = None, values: bool = True
                       ) -> ledger_pack.LedgerColumns:
        """The ledger (of one entity, or all) as NumPy columns in the order it was written.

        Args:
            values: also score, threshold and detail (without: rowid, entity row, time,
                mechanism, kept only, which is faster).

        Raises:
            StoreError: the ledger cannot be read (a damaged packed chunk, say).
        """
        self._refresh_entities()
        row = None if entity is None else self._row(entity_id(entity))
        return ledger_pack.read_ledger(self._conn(), row, values=values)

    @guarded
    def ledger_at(self, entity: IDLike, time_ns: int) -> ledger_pack.LedgerColumns:
        """The ledger rows about one snapshot, in the order written."""
        return ledger_pack.read_ledger(self._conn(), self._row(entity_id(entity)),
                                       int(time_ns))

    @guarded
    def newest_decision(self, entity: IDLike, mechanism: str) -> LedgerRow | None:
        """The entity's newest ledger row of ``mechanism`` (the latest snapshot time; of its
        rows the last written), without reading the whole ledger; ``None``: there is none."""
        eid = entity_id(entity)
        got = ledger_pack.newest(self._conn(), self._row(eid), mechanism)
        for _, _, t, mech, score, thr, kept, detail in got.value_rows():
            return LedgerRow(eid, t, mech, score, thr, bool(kept), detail)
        return None

    @guarded
    def online_counts(self) -> tuple[int, int]:
        """``(offered, kept online)`` summed over every entity: the counters :meth:`info`
        reads, without its sums over stored blobs (which read every blob and grow with the
        file; a recorder's status line asks every second)."""
        offered, kept = self._conn().execute(
            "SELECT coalesce(sum(offered), 0), coalesce(sum(kept_online), 0) FROM entities"
        ).fetchone()
        return int(offered), int(kept)

    def file_size(self) -> int:
        """Bytes on disk: the database file plus its write-ahead log."""
        total = 0
        for suffix in ("", "-wal"):
            p = Path(str(self.path) + suffix)
            if p.exists():
                total += p.stat().st_size
        return total

    def integrity_check(self) -> list[str]:
        """SQLite's own integrity check; an empty list means healthy (a file too damaged for
        the check to run gives one line saying why)."""
        try:
            rows = [str(r[0]) for r in self._conn().execute("PRAGMA integrity_check")]
        except (sqlite3.DatabaseError, UnicodeDecodeError) as err:
            if not damage.is_damage(err):
                raise
            return [f"the integrity check stops: {err}"]
        return [] if rows == ["ok"] else rows


def _match_channels(img: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """Fit a decoded RGB image to a stored grey (HxW or HxWx1) or RGBA shape."""
    if len(shape) == 2 or shape[-1] == 1:
        grey: np.ndarray = img.mean(axis=-1).astype(img.dtype)
        return grey.reshape(shape)
    if shape[-1] == 4:
        alpha = np.full(img.shape[:2] + (1,), np.iinfo(img.dtype).max, img.dtype)
        return np.concatenate([img, alpha], axis=-1)
    return img


def open_ltm(path: str | os.PathLike[str], decoder: DecoderFactory | None = None
             ) -> SQLiteReader:
    """Open an existing LTM read-only (for queries, replay, training).

    Args:
        decoder: recalls images kept only as latents; :func:`robolethe.open_ltm` passes the
            Deep Episodic Memory's decoder.
    """
    return SQLiteReader(path, decoder=decoder)
