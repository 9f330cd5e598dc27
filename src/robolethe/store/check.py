"""``robolethe check``: is this LTM whole and consistent?

Checks, cheapest first:

1. It opens as an LTM (format marker, version) and SQLite's ``integrity_check`` passes.
2. Every field row belongs to a stored snapshot, every stored snapshot has every field of its
   entity's schema (as raw data or as a latent to decode), and every latent's encoder exists.
3. Counters add up: ``stored = kept online − forgotten offline`` and ``kept ≤ offered``.
4. The ledger agrees with the data: no snapshot the ledger says was forgotten is stored,
   and every stored snapshot the offline pass has judged (up to its mark) has a verdict.
   Its packed chunks (:mod:`.ledger_pack`) decode, hold the row count, times and rowids
   their table row says, one entity's chunks cover disjoint rowid ranges, no rowid is both
   packed and hot or packed twice, and new rows cannot reuse a packed rowid. The checks read
   the packed and hot rows together (a temporary table on the check's own connection).
5. Storage tiers are consistent: every codec is known and lossy codecs hold only image
   fields, every latent's dtype is known (int8 with its scale), and no field the ledger
   demoted (mechanism ``"tier"``) is stored above the tier it was demoted to.
6. ``deep``: every stored blob decodes (PNG, WebP, JPEG, zlib) to its schema's dtype and
   shape, and every encoder kept in a shared model file is there and unchanged.
"""

from __future__ import annotations

import shlex
import sqlite3
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from robolethe.errors import DamagedLTMError, NotAnLTMError, RoboletheError, StoreError
from robolethe.store import codec, damage, ledger_pack
from robolethe.store.reader import SQLiteReader


@dataclass
class CheckReport:
    """What :func:`check_ltm` found.

    Attributes:
        problems: one line per problem (none: healthy).
        checked: the checks that ran, in order.
        stats: counts (entities, snapshots, ledger rows, …).
        damaged: the file's bytes are damaged (SQLite finds it malformed, or a stored value
            does not read back), as opposed to an inconsistency between intact rows.
        readable: for a damaged file, what is still readable of it (per entity, the ledger,
            unreadable rowid ranges: :func:`~robolethe.store.salvage.survey`).
        salvage: for a damaged file, the command that copies what is readable into a new LTM.
    """

    path: Path
    problems: list[str] = field(default_factory=list)
    checked: list[str] = field(default_factory=list)
    stats: dict[str, Any] = field(default_factory=dict)
    damaged: bool = False
    readable: list[str] = field(default_factory=list)
    salvage: str | None = None

    @property
    def ok(self) -> bool:
        return not self.problems

    def to_json(self) -> dict[str, Any]:
        return {"path": str(self.path), "ok": self.ok, "problems": self.problems,
                "checked": self.checked, "stats": self.stats, "damaged": self.damaged,
                "readable": self.readable, "salvage": self.salvage}


def check_ltm(path: str | Path, deep: bool = False, limit: int = 20) -> CheckReport:
    """Check an LTM; never modifies it (except as every reader does: a rollback journal that
    a killed rewrite left is rolled back first, :func:`~robolethe.store.lock.recover_journal`).

    A damaged file is a report, not an error: its problems say what failed, ``damaged`` is
    set, ``readable`` says what is left (read around the damage as ``robolethe recover``
    would copy it) and ``salvage`` the command that copies it.

    Args:
        deep: also decode every stored blob.
        limit: report at most this many problems of one kind.

    Raises:
        NotAnLTMError / StoreError: the file cannot be opened as an LTM at all (not an SQLite
            file, another program's database, missing).
    """
    report = CheckReport(Path(path))
    try:
        _check(report, path, deep, limit)
    except (sqlite3.DatabaseError, UnicodeDecodeError, StoreError) as err:
        if isinstance(err, NotAnLTMError) or not damage.is_damage(err):
            raise
        detail = err.detail if isinstance(err, DamagedLTMError) else str(err)
        report.problems.append(f"damaged: {detail}")
        report.damaged = True
    if report.damaged:
        _survey(report, deep)
    return report


def _survey(report: CheckReport, deep: bool) -> None:
    """Fill in what of a damaged file is still readable and how to salvage it."""
    from robolethe.store.salvage import survey

    try:
        found = survey(report.path, decode=deep)
    except RoboletheError as err:
        detail = err.detail if isinstance(err, DamagedLTMError) else str(err)
        report.readable = [f"nothing: {detail}"]
        return
    report.checked.append("what is still readable")
    report.readable = found.lines()
    name = shlex.quote(str(report.path))
    report.salvage = f"robolethe recover {name} -o NEW.ltm"


def _check(report: CheckReport, path: str | Path, deep: bool, limit: int) -> None:
    with SQLiteReader(path) as store:
        conn = store._conn()
        bad = store.integrity_check()
        report.checked.append("sqlite integrity")
        if bad:
            report.problems += [f"sqlite: {b}" for b in bad[:limit]]
            report.damaged = True
            return  # the rest would read a damaged file

        def rows(sql: str, *params: Any) -> list[tuple[Any, ...]]:
            return conn.execute(sql, params).fetchall()

        names = dict(rows("SELECT id, name FROM entities"))
        report.stats["entities"] = len(names)
        report.stats["snapshots"] = rows("SELECT count(*) FROM snapshots")[0][0]

        orphans = rows("SELECT snapshot, field FROM blobs WHERE snapshot NOT IN "
                       "(SELECT id FROM snapshots) LIMIT ?", limit)
        report.problems += [f"field {f!r} of missing snapshot row {s}" for s, f in orphans]
        orphans = rows("SELECT snapshot FROM latents WHERE snapshot NOT IN "
                       "(SELECT id FROM snapshots) LIMIT ?", limit)
        report.problems += [f"latent of missing snapshot row {s}" for (s,) in orphans]
        lost = rows("SELECT l.snapshot, l.encoder FROM latents l WHERE l.encoder NOT IN "
                    "(SELECT id FROM encoders) LIMIT ?", limit)
        report.problems += [f"latent of snapshot row {s} needs missing encoder {e}"
                            for s, e in lost]
        report.checked.append("rows belong together")

        for row, name in names.items():
            schema = store.schema(name)
            if not schema:
                continue
            n_fields = len(schema)
            incomplete = rows(
                "SELECT s.t, (SELECT count(*) FROM blobs b WHERE b.snapshot = s.id) + "
                "(SELECT count(*) FROM latents l WHERE l.snapshot = s.id AND l.field NOT IN "
                "(SELECT field FROM blobs b2 WHERE b2.snapshot = s.id)) AS n FROM snapshots s "
                "WHERE s.entity = ? AND n != ? LIMIT ?", row, n_fields, limit)
            report.problems += [f"{name}@{t}: has {n} of its {n_fields} fields"
                                for t, n in incomplete]
        report.checked.append("every snapshot has all its fields")

        for row, name in names.items():
            offered, kept, forgotten, sampled, sampled_bytes = rows(
                "SELECT offered, kept_online, forgotten_offline, sampled, sampled_nbytes FROM "
                "entities WHERE id = ?", row)[0]
            if sampled > offered or sampled < 0 or sampled_bytes < 0:
                report.problems.append(f"{name}: size sample of {sampled} snapshots "
                                       f"({sampled_bytes} bytes) for {offered} offered")
            stored = rows("SELECT count(*) FROM snapshots WHERE entity = ?", row)[0][0]
            if kept > offered:
                report.problems.append(f"{name}: kept {kept} > offered {offered}")
            if stored != kept - forgotten:
                report.problems.append(f"{name}: stores {stored} snapshots but counters say "
                                       f"{kept} kept online − {forgotten} forgotten offline")
        report.checked.append("counters")

        _ledger_union(conn, names, report, limit)
        report.checked.append("packed ledger chunks")
        ghosts = rows(
            "SELECT l.entity, l.t, l.mechanism FROM temp.ledger_all l JOIN snapshots s ON "
            "s.entity = l.entity AND s.t = l.t WHERE l.kept = 0 AND "
            "l.mechanism != 'out_of_order' LIMIT ?",
            limit)
        report.problems += [f"{names.get(e, e)}@{t}: the ledger says {m} forgot it, but it is "
                            "stored" for e, t, m in ghosts]
        for row, step, until in rows("SELECT entity, step, judged_until FROM sleep_state"):
            unjudged = rows(
                "SELECT s.t FROM snapshots s WHERE s.entity = ? AND s.t <= ? AND NOT EXISTS "
                "(SELECT 1 FROM temp.ledger_all l WHERE l.entity = s.entity AND l.t = s.t AND "
                "l.mechanism = ?) LIMIT ?", row, until, step, limit)
            # Every snapshot stored at the time of a sleep is older than its mark, and the
            # step records a verdict for each one it judges, kept or not.
            report.problems += [f"{names.get(row, row)}@{t}: judged by no {step} decision "
                                f"although {step} ran up to {until}" for (t,) in unjudged]
        report.checked.append("ledger agrees with the data")

        _check_tiers(store, names, rows, report, limit)
        report.checked.append("storage tiers are consistent")

        if deep:
            n = 0
            for row, name in names.items():
                schema = store.schema(name)
                for t, fname, c, data in conn.execute(
                        "SELECT s.t, b.field, b.codec, b.data FROM blobs b JOIN snapshots s ON "
                        "s.id = b.snapshot WHERE s.entity = ?", (row,)):
                    n += 1
                    try:
                        value = codec.decode(schema[fname], c, data)
                        shape = getattr(value, "shape", ())
                        if schema[fname].kind == "array" and tuple(shape) != schema[fname].shape:
                            raise RoboletheError(f"shape {shape} != {schema[fname].shape}")
                    except (RoboletheError, KeyError, ValueError, sqlite3.Error, Exception) as err:  # noqa: BLE001
                        report.problems.append(f"{name}@{t} field {fname!r}: {err}")
                        report.damaged = True
            report.stats["blobs_decoded"] = n
            report.checked.append("every blob decodes")
            for enc in store.encoders():
                if enc.source is not None:
                    try:
                        store.encoder_weights(enc.id)
                    except RoboletheError as err:
                        report.problems.append(f"encoder {enc.hash[:12]}: {err}")
            report.checked.append("shared encoder files are there")


def _ledger_union(conn: Any, names: dict[int, str], report: CheckReport, limit: int) -> None:
    """Check the packed chunks and put every readable ledger row, packed or hot, into
    ``temp.ledger_all`` for the checks that join the ledger with the data."""
    problems: list[str] = []
    parts = []
    packed_ids = []
    with ledger_pack.one_read(conn):  # chunks and hot rows from one snapshot of the file
        chunks = ledger_pack.chunk_records(conn)
        try:
            hot = ledger_pack.hot_rows(conn)
        except (StoreError, sqlite3.Error) as err:
            problems.append(f"the ledger's hot rows cannot be read: {err}")
            hot = ledger_pack.empty()
        seq = (conn.execute("SELECT seq FROM main.sqlite_sequence WHERE name = 'ledger'"
                            ).fetchone() if _has_table(conn, "sqlite_sequence") else None)
    last_rowid: dict[int, int] = {}
    for c in chunks:
        where = f"packed ledger chunk {c.id} ({names.get(c.entity, f'entity row {c.entity}')})"
        try:
            got = ledger_pack.decode_chunk(c.data, c.entity)
        except ledger_pack.LedgerChunkError as err:
            problems.append(f"{where}: {err}; its {c.n} decisions cannot be read")
            continue
        said = (c.n, c.min_t, c.max_t, c.min_rowid, c.max_rowid)
        holds = ((len(got), int(got.t.min()), int(got.t.max()), int(got.rowid[0]),
                  int(got.rowid[-1])) if len(got) else (0,) * 5)
        if said != holds:
            problems.append(f"{where}: its row says {said} (rows, times, rowids), it holds "
                            f"{holds}")
        if len(got) > 1 and np.any(np.diff(got.rowid) <= 0):
            problems.append(f"{where}: its rowids are not ascending")
        if c.entity not in names:
            problems.append(f"{where}: no such entity")
        if c.entity in last_rowid and c.min_rowid <= last_rowid[c.entity]:
            problems.append(f"{where}: its rowids {c.min_rowid}..{c.max_rowid} overlap the "
                            f"entity's chunk before (up to {last_rowid[c.entity]})")
        last_rowid[c.entity] = max(c.max_rowid, last_rowid.get(c.entity, c.max_rowid))
        parts.append(got)
        packed_ids.append(got.rowid)
    packed = np.concatenate(packed_ids) if packed_ids else np.zeros(0, np.int64)
    unique, counts = np.unique(packed, return_counts=True)
    twice = unique[counts > 1]
    if twice.size:
        problems.append(f"{twice.size} rowids are packed twice (e.g. {int(twice[0])})")
    both = np.intersect1d(packed, hot.rowid)
    if both.size:
        problems.append(f"{both.size} ledger rows are both packed and hot (e.g. rowid "
                        f"{int(both[0])})")
    if packed.size:
        newest = max(int(packed.max()), int(hot.rowid.max()) if len(hot) else 0)
        if seq is None or int(seq[0]) < newest:
            problems.append(f"the ledger's next rowid ({None if seq is None else seq[0]}) "
                            f"is not past its newest row ({newest}): new decisions could "
                            "take a packed row's place")
    report.problems += problems[:limit]
    report.stats["ledger_rows"] = len(hot) + sum(len(p) for p in parts)
    report.stats["ledger_packed_rows"] = sum(len(p) for p in parts)
    report.stats["ledger_chunks"] = len(chunks)
    union = ledger_pack.concat([*parts, hot])
    conn.execute("DROP TABLE IF EXISTS temp.ledger_all")
    conn.execute("CREATE TEMP TABLE ledger_all (rowid_ INTEGER, entity INTEGER, t INTEGER, "
                 "mechanism TEXT, score REAL, threshold REAL, kept INTEGER, detail TEXT)")
    conn.executemany("INSERT INTO temp.ledger_all VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                     union.value_rows())
    conn.execute("CREATE INDEX temp.ledger_all_entity_t ON ledger_all (entity, t)")


def _has_table(conn: Any, name: str) -> bool:
    return conn.execute("SELECT 1 FROM main.sqlite_master WHERE type = 'table' AND name = ?",
                        (name,)).fetchone() is not None


def _check_tiers(store: SQLiteReader, names: dict[int, str], rows: Any, report: CheckReport,
                 limit: int) -> None:
    """Codecs, latent dtypes and demotions agree (see the module docstring, point 5)."""
    for row, name in names.items():
        schema = store.schema(name)
        for fname, c, n in rows("SELECT b.field, b.codec, count(*) FROM blobs b JOIN snapshots "
                                "s ON s.id = b.snapshot WHERE s.entity = ? GROUP BY b.field, "
                                "b.codec", row):
            try:
                tier = codec.tier_of(c)
            except StoreError:
                report.problems.append(f"{name} field {fname!r}: {n} blobs in unknown codec {c!r}")
                continue
            spec = schema.get(fname)
            if (c in codec.LOSSY_CODECS or c == "webp-lossless") and (
                    spec is None or not spec.is_image):
                report.problems.append(f"{name} field {fname!r} is not an image but {n} blobs "
                                       f"are {c} ({tier} tier)")
    for dtype, n in rows("SELECT dtype, count(*) FROM latents GROUP BY dtype"):
        if dtype not in codec.LATENT_DTYPES:
            report.problems.append(f"{n} latents have unknown dtype {dtype!r}")
    unscaled = rows("SELECT count(*) FROM latents WHERE dtype = 'int8' AND scale IS NULL")[0][0]
    if unscaled:
        report.problems.append(f"{unscaled} int8 latents have no scale")
    demoted = rows(
        "SELECT l.entity, l.t, l.detail, (SELECT group_concat(b.field || '=' || b.codec) FROM "
        "blobs b WHERE b.snapshot = s.id) FROM temp.ledger_all l JOIN snapshots s ON "
        "s.entity = l.entity AND s.t = l.t WHERE l.mechanism = 'tier' AND l.detail IS NOT NULL")
    bad = 0
    for entity, t, detail, blobs in demoted:
        fname, _, move = str(detail).partition(" ")
        target = move.split("→", 1)[-1].split(" ", 1)[0]
        stored = dict(b.split("=", 1) for b in (blobs or "").split(",") if "=" in b)
        now = "latent" if fname not in stored else codec.CODEC_TIERS.get(stored[fname], "raw")
        if target in codec.TIERS and codec.TIERS.index(now) < codec.TIERS.index(target):
            bad += 1
            if bad <= limit:
                report.problems.append(f"{names.get(entity, entity)}@{t} field {fname!r}: the "
                                       f"ledger demoted it to {target}, but it is stored {now}")
