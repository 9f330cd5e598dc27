"""Packed ledger chunks: old forgetting decisions at a few bytes each, read as if never packed.

The ledger has a row per decision: every offered snapshot gets at least one, each an SQLite
row with its ``(entity, t)`` index, most of a small memory's file
(docs/decisions/012_packed_ledger.md). Since
format version 3 the writer packs old rows (:meth:`SQLiteWriter.pack_ledger`, at the end of
every ``robolethe sleep``) into ``ledger_packed`` chunks: up to :data:`CHUNK_ROWS` rows of one
entity, consecutive in write order, stored as columns and compressed with zlib:

- ``rowid`` and ``t`` as differences from the row before (``rowid`` gaps are the other
  entities' rows), in the smallest integer type that holds them;
- ``mechanism`` as codes into a list of names, ``kept`` as its integer values;
- ``score`` and ``threshold``: the values that are exactly a float32 (the same bits back, e.g.
  the frequency filter's whole milliseconds) as float32, the others as float64, a bitmap
  saying which, and a bitmap of NULLs: a NULL stays ``None``, a NaN stays NaN, every value
  keeps its bits;
- ``detail`` as a list of strings (or ``None``).

Each numeric column's bytes are shuffled (all first bytes, then all second bytes, ...) before
compression, which lets zlib find the exponents' and high bytes' repetitions.

A chunk's row in ``ledger_packed`` has its entity, the smallest and largest time and rowid and
its row count, so a reader picks the chunks of one snapshot without decoding the others.
Rowids are never reused (``ledger.id`` is ``AUTOINCREMENT``), so the union of hot rows and
chunks, ordered by rowid, is the ledger in the order it was written. :func:`read_ledger` gives
that union as NumPy columns; every reader of the ledger goes through it (or through
:func:`newest`, which finds one mechanism's newest row from the newest end).
"""

from __future__ import annotations

import json
import math
import sqlite3
import struct
import zlib
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from robolethe.errors import DamagedLTMError, StoreError
from robolethe.store import damage
from robolethe.store.columns import int_columns

#: Rows per chunk: larger chunks compress a little better, and reading one snapshot's
#: decisions decodes a whole chunk.
CHUNK_ROWS = 4096
#: Marks a chunk's body (after decompression) and its layout version.
MAGIC = b"RLL1"
#: zlib's level: packing runs offline, and decompression costs the same at any level.
ZLIB_LEVEL = 9

Ints = NDArray[np.int64]
Floats = NDArray[np.float64]
Bools = NDArray[np.bool_]

_INT_TYPES = ("u1", "i1", "u2", "i2", "u4", "i4", "i8")


class LedgerChunkError(DamagedLTMError):
    """A packed ledger chunk cannot be decoded (the file is damaged; the readers raise it
    as a :class:`DamagedLTMError` naming the file)."""


@dataclass
class LedgerColumns:
    """Ledger rows as columns, in write order (ascending ``rowid``).

    Attributes:
        rowid: each row's rowid (never reused: the order rows were written in).
        entity: the entity's row in ``entities``.
        t: the snapshot's time (ns).
        mech: index into :attr:`mechanisms`.
        kept: the stored ``kept`` value (1 kept, 0 forgotten).
        score, threshold: values (NaN where :attr:`score_null` / :attr:`threshold_null`),
            ``None`` when read without values.
        detail: per row the detail text or ``None``; ``None`` when read without values.
    """

    rowid: Ints
    entity: Ints
    t: Ints
    mech: NDArray[np.intp]
    mechanisms: list[str]
    kept: Ints
    score: Floats | None = None
    score_null: Bools | None = None
    threshold: Floats | None = None
    threshold_null: Bools | None = None
    detail: list[str | None] | None = None
    #: rowid → (score, threshold) as SQLite gave them, for a hot row whose score or
    #: threshold is not a number (only a file changed by hand has one; it is never packed)
    odd: dict[int, tuple[Any, Any]] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.rowid.size)

    @property
    def has_values(self) -> bool:
        return self.score is not None

    def take(self, index: NDArray[np.intp]) -> LedgerColumns:
        """The rows at ``index`` (in that order)."""
        idx = np.asarray(index, np.intp)
        return LedgerColumns(
            self.rowid[idx], self.entity[idx], self.t[idx], self.mech[idx], self.mechanisms,
            self.kept[idx],
            None if self.score is None else self.score[idx],
            None if self.score_null is None else self.score_null[idx],
            None if self.threshold is None else self.threshold[idx],
            None if self.threshold_null is None else self.threshold_null[idx],
            None if self.detail is None else [self.detail[int(i)] for i in idx], self.odd)

    def mechanism_of(self, i: int) -> str:
        return self.mechanisms[int(self.mech[i])]

    def value_rows(self) -> Iterator[tuple[int, int, int, str, float | None, float | None,
                                           int, str | None]]:
        """``(rowid, entity, t, mechanism, score, threshold, kept, detail)`` per row, as SQLite
        gave them (``None`` for NULL)."""
        if (self.score is None or self.score_null is None or self.threshold is None
                or self.threshold_null is None or self.detail is None):
            raise ValueError("these ledger columns were read without values")
        score = _nullable(self.score, self.score_null)
        thr = _nullable(self.threshold, self.threshold_null)
        names = self.mechanisms
        for i, (r, e, t, m, k) in enumerate(zip(self.rowid.tolist(), self.entity.tolist(),
                                                self.t.tolist(), self.mech.tolist(),
                                                self.kept.tolist(), strict=True)):
            s, th = self.odd.get(r, (score[i], thr[i]))
            yield r, e, t, names[m], s, th, k, self.detail[i]


def _nullable(values: Floats, null: Bools) -> list[float | None]:
    out: list[float | None] = values.tolist()
    for i in np.flatnonzero(null).tolist():
        out[i] = None
    return out


def empty(values: bool = True) -> LedgerColumns:
    z = np.zeros(0, np.int64)
    if not values:
        return LedgerColumns(z, z, z, np.zeros(0, np.intp), [], z)
    f, b = np.zeros(0, np.float64), np.zeros(0, np.bool_)
    return LedgerColumns(z, z, z, np.zeros(0, np.intp), [], z, f, b, f.copy(), b.copy(), [])


def concat(parts: Sequence[LedgerColumns], values: bool = True) -> LedgerColumns:
    """The rows of every part, with one mechanism list (first appearance order)."""
    parts = [p for p in parts if len(p)]
    if not parts:
        return empty(values)
    if len(parts) == 1:
        return parts[0]
    names: list[str] = []
    index: dict[str, int] = {}
    mechs = []
    for p in parts:
        remap = np.array([index.setdefault(n, len(index)) for n in p.mechanisms] or [0],
                         np.intp)
        mechs.append(remap[p.mech])
    names = list(index)
    out = LedgerColumns(np.concatenate([p.rowid for p in parts]),
                        np.concatenate([p.entity for p in parts]),
                        np.concatenate([p.t for p in parts]), np.concatenate(mechs), names,
                        np.concatenate([p.kept for p in parts]))
    if values and all(p.has_values for p in parts):
        out.score = np.concatenate([p.score for p in parts if p.score is not None])
        out.score_null = np.concatenate([p.score_null for p in parts
                                         if p.score_null is not None])
        out.threshold = np.concatenate([p.threshold for p in parts if p.threshold is not None])
        out.threshold_null = np.concatenate([p.threshold_null for p in parts
                                             if p.threshold_null is not None])
        out.detail = [d for p in parts if p.detail is not None for d in p.detail]
    for p in parts:
        out.odd.update(p.odd)
    return out


# --- one chunk ---------------------------------------------------------------------------

def _int_type(values: Ints) -> str:
    if not values.size:
        return "u1"
    lo, hi = int(values.min()), int(values.max())
    for name in _INT_TYPES:
        info = np.iinfo(np.dtype(name))
        if info.min <= lo and hi <= info.max:
            return name
    return "i8"  # pragma: no cover (every int64 fits i8)


def _shuffle(arr: NDArray[Any]) -> bytes:
    """Bytes of ``arr`` (little endian) regrouped by byte position."""
    size = arr.dtype.itemsize
    raw = np.ascontiguousarray(arr.astype(arr.dtype.newbyteorder("<"), copy=False))
    if size == 1:
        return raw.tobytes()
    return raw.view(np.uint8).reshape(-1, size).T.tobytes()


def _unshuffle(data: bytes, dtype: str, n: int) -> NDArray[Any]:
    dt = np.dtype(dtype).newbyteorder("<")
    size = dt.itemsize
    if len(data) != n * size:
        raise LedgerChunkError(f"a column holds {len(data)} bytes, {n} rows of {dtype} need "
                               f"{n * size}")
    planes = np.frombuffer(data, np.uint8)
    if size == 1:
        return planes.view(dt).copy()
    return planes.reshape(size, n).T.copy().view(dt).reshape(n)


def _deltas(values: Ints, base: int) -> Ints:
    # int64 arithmetic wraps, and so does the cumsum that undoes it: exact for any values
    out = np.empty_like(values)
    if values.size:
        out[0] = values[0] - np.int64(base)
        out[1:] = values[1:] - values[:-1]
    return out


def _float_columns(name: str, values: Floats) -> list[tuple[str, NDArray[Any]]]:
    """A float column's values: as float32 those that are exactly a float32 (the same bits
    back, e.g. whole milliseconds), the rest as float64, and which is which when both occur."""
    with np.errstate(over="ignore", invalid="ignore"):  # such values are not exact anyway
        narrow = values.astype(np.float32)
    exact = narrow.astype(np.float64).view(np.int64) == values.view(np.int64)
    if exact.all():
        return [(name, narrow)]
    if not exact.any():
        return [(name, values)]
    return [(f"{name}_narrow", np.packbits(exact, bitorder="little")),
            (f"{name}_f4", narrow[exact]), (name, values[~exact])]


def columns_of_rows(rows: Sequence[tuple[Any, ...]], entity: int) -> LedgerColumns:
    """Columns (with values) of ledger rows ``(rowid, t, mechanism, score, threshold, kept,
    detail)`` as SQLite gives them (``None`` for NULL), all of one entity row."""
    n = len(rows)
    names: dict[str, int] = {}
    mech = np.fromiter((names.setdefault(r[2], len(names)) for r in rows), np.intp, n)
    out = LedgerColumns(np.fromiter((r[0] for r in rows), np.int64, n),
                        np.full(n, entity, np.int64),
                        np.fromiter((r[1] for r in rows), np.int64, n), mech, list(names),
                        np.fromiter((r[5] for r in rows), np.int64, n))
    for i, name in ((3, "score"), (4, "threshold")):
        setattr(out, f"{name}_null", np.fromiter((r[i] is None for r in rows), np.bool_, n))
        setattr(out, name, np.fromiter((math.nan if r[i] is None else r[i] for r in rows),
                                       np.float64, n))
    out.detail = [r[6] for r in rows]
    return out


def encode_chunk(rowid: Ints, t: Ints, mechanisms: Sequence[str], kept: Ints,
                 score: Sequence[float | None], threshold: Sequence[float | None],
                 detail: Sequence[str | None]) -> bytes:
    """One chunk's bytes (see the module docstring) from its rows in write order.

    Args:
        rowid, t, kept: integer columns (int64).
        mechanisms: each row's mechanism name.
        score, threshold: floats or ``None`` (SQL NULL) per row.
        detail: text or ``None`` per row.
    """
    rows = list(zip(rowid.tolist(), t.tolist(), mechanisms, score, threshold, kept.tolist(),
                    detail, strict=True))
    return encode_columns(columns_of_rows(rows, 0))


def encode_columns(cols: LedgerColumns) -> bytes:
    """One chunk's bytes from ledger columns with values (one entity's rows, write order)."""
    n = len(cols)
    if not n:
        raise ValueError("a chunk holds at least one row")
    if (cols.score is None or cols.score_null is None or cols.threshold is None
            or cols.threshold_null is None or cols.detail is None):
        raise ValueError("a chunk needs the rows' values")
    used, codes = np.unique(cols.mech, return_inverse=True)
    base_r, base_t = int(cols.rowid[0]), int(cols.t[0])
    columns: list[tuple[str, NDArray[Any]]] = []
    for name, arr in (("rowid", _deltas(cols.rowid, base_r)), ("t", _deltas(cols.t, base_t)),
                      ("mech", codes.reshape(-1).astype(np.int64)),
                      ("kept", cols.kept.astype(np.int64))):
        columns.append((name, arr.astype(_int_type(arr))))
    for name, vals, null in (("score", cols.score, cols.score_null),
                             ("threshold", cols.threshold, cols.threshold_null)):
        if null.any():
            columns.append((f"{name}_null", np.packbits(null, bitorder="little")))
        columns += _float_columns(name, np.ascontiguousarray(vals[~null], np.float64))
    header = {"n": n, "rowid0": base_r, "t0": base_t,
              "mechanisms": [cols.mechanisms[int(u)] for u in used],
              "columns": [[c, a.dtype.str[1:], int(a.size)] for c, a in columns],
              "detail": list(cols.detail) if any(d is not None for d in cols.detail) else None}
    head = json.dumps(header, separators=(",", ":")).encode()
    body = b"".join([MAGIC, struct.pack("<I", len(head)), head,
                     *(_shuffle(a) for _, a in columns)])
    return zlib.compress(body, ZLIB_LEVEL)


def same_rows(a: LedgerColumns, b: LedgerColumns) -> bool:
    """Whether two sets of columns (with values) hold the same rows, every float bit for bit
    (NaN equals NaN, -0.0 differs from 0.0)."""
    if len(a) != len(b):
        return False
    for x, y in ((a.rowid, b.rowid), (a.entity, b.entity), (a.t, b.t), (a.kept, b.kept)):
        if not np.array_equal(x, y):
            return False
    names_a, names_b = np.array(a.mechanisms + [""], object), np.array(b.mechanisms + [""],
                                                                         object)
    if not np.array_equal(names_a[a.mech], names_b[b.mech]):
        return False
    for name in ("score", "threshold"):
        va, vb = getattr(a, name), getattr(b, name)
        na, nb = getattr(a, f"{name}_null"), getattr(b, f"{name}_null")
        if va is None or vb is None or na is None or nb is None:
            return False
        if not np.array_equal(na, nb) or not np.array_equal(
                va[~na].view(np.int64), vb[~nb].view(np.int64)):
            return False
    return a.detail == b.detail and a.odd == b.odd


def decode_chunk(data: bytes, entity: int, values: bool = True) -> LedgerColumns:
    """The rows of one chunk (``entity``: the chunk's entity row).

    Raises:
        LedgerChunkError: the bytes are not a chunk this version can read.
    """
    try:
        body = zlib.decompress(data)
    except (zlib.error, TypeError) as err:
        raise LedgerChunkError(f"a packed ledger chunk does not decompress: {err}") from err
    if body[:4] != MAGIC or len(body) < 8:
        raise LedgerChunkError("a packed ledger chunk has no valid header")
    (head_len,) = struct.unpack("<I", body[4:8])
    try:
        header = json.loads(body[8:8 + head_len])
        n = int(header["n"])
        cols: dict[str, NDArray[Any]] = {}
        offset = 8 + head_len
        for name, dtype, size in header["columns"]:
            if dtype not in _INT_TYPES + ("f4", "f8"):
                raise LedgerChunkError(f"unknown column type {dtype!r}")
            nbytes = int(size) * np.dtype(dtype).itemsize
            cols[str(name)] = _unshuffle(body[offset:offset + nbytes], dtype, int(size))
            offset += nbytes
        if offset != len(body):
            raise LedgerChunkError(f"{len(body) - offset} bytes after the last column")
        rowid = np.cumsum(cols["rowid"].astype(np.int64)) + np.int64(header["rowid0"])
        t = np.cumsum(cols["t"].astype(np.int64)) + np.int64(header["t0"])
        names = [str(m) for m in header["mechanisms"]]
        mech = cols["mech"].astype(np.intp)
        if mech.size and (mech.min() < 0 or mech.max() >= len(names)):
            raise LedgerChunkError("a mechanism code has no name")
        out = LedgerColumns(rowid, np.full(n, entity, np.int64), t, mech, names,
                            cols["kept"].astype(np.int64))
        if values:
            for name in ("score", "threshold"):
                packed = cols.get(f"{name}_null")
                null = (np.zeros(n, np.bool_) if packed is None else
                        np.unpackbits(packed, count=n, bitorder="little").astype(np.bool_))
                full = np.full(n, np.nan, np.float64)
                given = cols[name].astype(np.float64)
                if f"{name}_narrow" in cols:  # float32 and float64 values, merged
                    wide, narrow = given, cols[f"{name}_f4"].astype(np.float64)
                    exact = np.unpackbits(cols[f"{name}_narrow"], count=wide.size + narrow.size,
                                          bitorder="little").astype(np.bool_)
                    if int(exact.sum()) != narrow.size:
                        raise LedgerChunkError(f"{name}: {narrow.size} float32 values for "
                                               f"{int(exact.sum())} marked")
                    given = np.empty(exact.size, np.float64)
                    given[exact], given[~exact] = narrow, wide
                if given.size != n - int(null.sum()):
                    raise LedgerChunkError(f"{name}: {given.size} values for "
                                           f"{n - int(null.sum())} non-NULL rows")
                full[~null] = given
                setattr(out, name, full)
                setattr(out, f"{name}_null", null)
            detail = header["detail"]
            out.detail = [None] * n if detail is None else [
                None if d is None else str(d) for d in detail]
            if len(out.detail) != n:
                raise LedgerChunkError(f"{len(out.detail)} detail texts for {n} rows")
        for name in ("rowid", "t", "mech", "kept"):
            if cols[name].size != n:
                raise LedgerChunkError(f"column {name} has {cols[name].size} of {n} rows")
    except LedgerChunkError:
        raise
    except (KeyError, ValueError, TypeError, IndexError, UnicodeDecodeError) as err:
        raise LedgerChunkError(f"a packed ledger chunk is damaged: {err}") from err
    return out


# --- the union of hot rows and chunks ------------------------------------------------------

def _tables(conn: sqlite3.Connection) -> tuple[set[str], bool]:
    """Tables of the file itself, and whether its ledger has a ``detail`` column."""
    present = {str(r[0]) for r in conn.execute(
        "SELECT name FROM main.sqlite_master WHERE type = 'table'")}
    detail = "ledger" in present and "detail" in {
        str(r[1]) for r in conn.execute("PRAGMA main.table_info(ledger)")}
    return present, detail


def _hot(conn: sqlite3.Connection, where: str, params: tuple[Any, ...], values: bool,
         has_detail: bool) -> LedgerColumns:
    """Rows of the file's own ``ledger`` table (the hot rows), in rowid order."""
    src = f"FROM main.ledger {where}"
    names = [str(m) for (m,) in conn.execute(f"SELECT DISTINCT mechanism {src}", params)]
    if not names:
        return empty(values)
    case = "CASE mechanism " + " ".join(f"WHEN ? THEN {i}" for i in range(len(names)))
    rowid, entity, t, code, kept = int_columns(
        conn, f"SELECT rowid AS r, entity, t, {case} END AS m, kept FROM main.ledger {where}",
        ("r", "entity", "t", "m", "kept"), (*names, *params), null_as=-1)
    if code.size and code.min() < 0:  # a mechanism that is not text (a damaged row)
        raise DamagedLTMError("a ledger row's mechanism is not text")
    out = LedgerColumns(rowid, entity, t, code.astype(np.intp), names, kept)
    if values:
        detail = "detail" if has_detail else "NULL"
        got = conn.execute(f"SELECT score, threshold, {detail} {src} ORDER BY rowid",
                           params).fetchall()
        if len(got) != len(out):
            raise StoreError("the ledger changed while it was read")
        for i, name in ((0, "score"), (1, "threshold")):
            col = [r[i] for r in got]
            null = np.fromiter((v is None for v in col), np.bool_, len(col))
            setattr(out, name, np.array([v if type(v) is float else math.nan for v in col],
                                        np.float64))
            setattr(out, f"{name}_null", null)
        rowids = out.rowid.tolist()
        out.odd = {rowids[i]: (r[0], r[1]) for i, r in enumerate(got)
                   if any(v is not None and type(v) is not float for v in r[:2])}
        out.detail = [r[2] for r in got]
    return out


def _chunks(conn: sqlite3.Connection, where: str, params: tuple[Any, ...]
            ) -> list[tuple[int, int, bytes]]:
    return [(int(i), int(e), bytes(d)) for i, e, d in conn.execute(
        f"SELECT id, entity, data FROM main.ledger_packed {where} ORDER BY min_rowid", params)]


@dataclass(frozen=True)
class ChunkRecord:
    """One row of ``ledger_packed``, as stored (its data not decoded)."""

    id: int
    entity: int
    min_t: int
    max_t: int
    min_rowid: int
    max_rowid: int
    n: int
    data: bytes


def chunk_records(conn: sqlite3.Connection) -> list[ChunkRecord]:
    """Every chunk of the file, by entity and first rowid (none in a file before version 3)."""
    present, _ = _tables(conn)
    if "ledger_packed" not in present:
        return []
    return [ChunkRecord(int(r[0]), int(r[1]), int(r[2]), int(r[3]), int(r[4]), int(r[5]),
                        int(r[6]), bytes(r[7])) for r in conn.execute(
        "SELECT id, entity, min_t, max_t, min_rowid, max_rowid, n, data FROM "
        "main.ledger_packed ORDER BY entity, min_rowid")]


def hot_rows(conn: sqlite3.Connection, values: bool = True) -> LedgerColumns:
    """The rows of the file's ``ledger`` table only (not packed yet), in rowid order."""
    present, has_detail = _tables(conn)
    if "ledger" not in present:
        return empty(values)
    return _hot(conn, "", (), values, has_detail)



@contextmanager
def one_read(conn: sqlite3.Connection) -> Iterator[None]:
    """Read inside one transaction (one snapshot of the file: a concurrent pack is seen
    whole, chunks and hot rows never both or neither), unless the caller is in one already."""
    began = not conn.in_transaction
    if began:
        conn.execute("BEGIN")
    try:
        yield
    finally:
        if began and conn.in_transaction:
            conn.execute("COMMIT")


def read_ledger(conn: sqlite3.Connection, entity: int | None = None, t: int | None = None,
                values: bool = True) -> LedgerColumns:
    """Every ledger row (of one entity row, of one snapshot time), hot and packed, in write
    order (ascending rowid), read in one transaction (a concurrent pack is seen whole or not).

    Args:
        conn: a connection to the LTM (read-only or not); an older format version's file is
            read as it is (no ``ledger_packed``; version 1 without ``detail``).
        entity: only this entity row.
        t: only decisions about this time (needs ``entity``).
        values: also read score, threshold and detail (the viewer's timeline needs none).

    Raises:
        DamagedLTMError: the file is damaged (a chunk does not decode, SQLite finds a page
            malformed), naming it.
        StoreError: the ledger cannot be read.
    """
    if t is not None and entity is None:
        raise ValueError("a time needs an entity")
    try:
        with one_read(conn):
            return _read(conn, entity, t, values)
    except (sqlite3.Error, UnicodeDecodeError, DamagedLTMError) as err:
        raise _error(conn, err) from err


def _error(conn: sqlite3.Connection, err: BaseException) -> StoreError:
    """A failed ledger read as the store's error: damage naming the file."""
    if damage.is_damage(err):
        return damage.damaged(damage.connection_path(conn), f"cannot read the ledger: {err}")
    return StoreError(f"cannot read the ledger: {err}")


def _read(conn: sqlite3.Connection, entity: int | None, t: int | None,
          values: bool) -> LedgerColumns:
    present, has_detail = _tables(conn)
    if "ledger" not in present:
        return empty(values)
    hot_where, chunk_where = "", ""
    params: tuple[Any, ...] = ()
    if entity is not None:
        hot_where = chunk_where = "WHERE entity = ?"
        params = (int(entity),)
        if t is not None:
            hot_where += " AND t = ?"
            chunk_where += " AND min_t <= ? AND max_t >= ?"
    hot = _hot(conn, hot_where, params + ((int(t),) if t is not None else ()), values,
               has_detail)
    parts = []
    if "ledger_packed" in present:
        chunk_params = params + ((int(t), int(t)) if t is not None else ())
        for _, ent, data in _chunks(conn, chunk_where, chunk_params):
            part = decode_chunk(data, ent, values)
            if t is not None:
                part = part.take(np.flatnonzero(part.t == t))
            parts.append(part)
    out = concat([*parts, hot], values)
    if len(out) > 1 and np.any(out.rowid[1:] <= out.rowid[:-1]):
        out = out.take(np.argsort(out.rowid, kind="stable"))
    return out


def newest(conn: sqlite3.Connection, entity: int, mechanism: str) -> LedgerColumns:
    """The entity's newest row of ``mechanism`` (latest time, then last written), or none:
    the hot rows through their index, then chunks from the newest times down, stopping at
    the first that cannot hold a newer one (a long life's ledger is not read whole)."""
    try:
        with one_read(conn):
            best = _newest(conn, entity, mechanism)
    except (sqlite3.Error, UnicodeDecodeError, DamagedLTMError) as err:
        raise _error(conn, err) from err
    if not len(best):
        return best
    return best.take(np.array([int(np.argmax(best.rowid))]))


def _newest(conn: sqlite3.Connection, entity: int, mechanism: str) -> LedgerColumns:
    present, has_detail = _tables(conn)
    if "ledger" not in present:
        return empty()
    top = conn.execute("SELECT t FROM main.ledger WHERE entity = ? AND mechanism = ? "
                       "ORDER BY t DESC LIMIT 1", (entity, mechanism)).fetchone()
    best = (_hot(conn, "WHERE entity = ? AND t = ? AND mechanism = ?",
                 (entity, top[0], mechanism), True, has_detail) if top else empty())
    if "ledger_packed" in present:
        for max_t, data in conn.execute(
                "SELECT max_t, data FROM main.ledger_packed WHERE entity = ? "
                "ORDER BY max_t DESC", (entity,)):
            if len(best) and int(max_t) < int(best.t.max()):
                break
            part = decode_chunk(bytes(data), entity)
            if mechanism in part.mechanisms:
                hits = np.flatnonzero(part.mech == part.mechanisms.index(mechanism))
                best = concat([best, part.take(hits)])
                if len(best):
                    best = best.take(np.flatnonzero(best.t == best.t.max()))
    return best


__all__ = ["CHUNK_ROWS", "ChunkRecord", "LedgerChunkError", "LedgerColumns", "chunk_records",
           "columns_of_rows", "concat", "decode_chunk", "empty", "encode_chunk",
           "encode_columns", "hot_rows", "newest", "one_read", "read_ledger", "same_rows"]
