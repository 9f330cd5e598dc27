"""The LTM's file layout: SQLite tables, the format marker and its version.

Tables:
    meta       format marker and version; a file without it is not an LTM.
    entities   one row per entity: its ID, field schema (JSON) and consolidation counters
               (``sampled``, ``sampled_nbytes``: every :data:`SAMPLE_EVERY`-th snapshot
               offered, kept or not, and the bytes it takes encoded as consolidation stores
               it: an unbiased sample of what the raw recording costs on disk).
    snapshots  one row per stored snapshot: entity, time (ns), stored bytes (and, once the
               offline pass changed them, the bytes consolidation stored: ``recorded_nbytes``).
    blobs      one row per field of a snapshot: codec and data (:mod:`.codec`).
    ledger     the forgetting ledger's hot rows: every decision not packed yet, without the
               data (``detail``: what a demotion did, e.g. ``raw→lossy webp q80``); ``id``
               is ``AUTOINCREMENT``, so rowids keep growing when packing empties the table.
    ledger_packed  older ledger rows, packed: per chunk up to 4096 consecutive rows of one
               entity as compressed columns (:mod:`.ledger_pack`), with the chunk's entity,
               time and rowid range and row count.
    encoders   trained Deep Episodic Memory autoencoders (weights, config, content hash); an
               encoder kept in a shared model file has no weights here, only its ``source``.
    latents    latent vectors of encoded snapshots (``dtype`` float32, float16, or int8 with
               a ``scale``), with the encoder that made them.
    sleep_state  per entity and offline step, the newest time already judged.
    uses       recalls of snapshots (ACT-R base-level activation counts them as uses).

A table added in a later version is created when a writer opens an older file; a reader
sees it as empty (:func:`attach_missing`).

Versions: 1 (the first); 2 adds ``ledger.detail``, ``snapshots.recorded_nbytes``,
``latents.dtype``/``scale``,
``encoders.source`` and the codecs ``webp-lossless``, ``webp`` and ``jpeg``
(:mod:`.codec`). A writer opening a version-1 file migrates it in place (:func:`migrate`:
columns added with the values version 1 implied); a reader leaves it as it is and reads it
through views that add those columns (:func:`compat_views`).

Version 3 adds ``ledger_packed`` and gives ``ledger`` an ``id INTEGER PRIMARY KEY
AUTOINCREMENT`` (the migration rebuilds the table with each row's rowid as its ``id``, so the
order rows were written in stays). An older file read by a reader has no packed rows and its
ledger's implicit rowid is the same order.

Version 4 adds ``entities.sampled`` and ``entities.sampled_nbytes`` (0 in older files: the
budget then estimates the raw bytes from the stored snapshots, as before).
"""

from __future__ import annotations

import sqlite3

FORMAT = "robolethe-ltm"
VERSION = 4

#: Every this many-th snapshot offered per entity is size-sampled (``entities.sampled``).
SAMPLE_EVERY = 16

SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS entities (
    id INTEGER PRIMARY KEY,
    name TEXT NOT NULL UNIQUE,
    schema TEXT NOT NULL,
    offered INTEGER NOT NULL DEFAULT 0,
    kept_online INTEGER NOT NULL DEFAULT 0,
    offered_nbytes INTEGER NOT NULL DEFAULT 0,
    forgotten_offline INTEGER NOT NULL DEFAULT 0,
    sampled INTEGER NOT NULL DEFAULT 0,
    sampled_nbytes INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE IF NOT EXISTS snapshots (
    id INTEGER PRIMARY KEY,
    entity INTEGER NOT NULL REFERENCES entities(id),
    t INTEGER NOT NULL,
    nbytes INTEGER NOT NULL,
    recorded_nbytes INTEGER,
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
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    entity INTEGER NOT NULL,
    t INTEGER NOT NULL,
    mechanism TEXT NOT NULL,
    score REAL,
    threshold REAL,
    kept INTEGER NOT NULL,
    detail TEXT
);
CREATE INDEX IF NOT EXISTS ledger_entity_t ON ledger (entity, t);
CREATE TABLE IF NOT EXISTS ledger_packed (
    id INTEGER PRIMARY KEY,
    entity INTEGER NOT NULL,
    min_t INTEGER NOT NULL,
    max_t INTEGER NOT NULL,
    min_rowid INTEGER NOT NULL,
    max_rowid INTEGER NOT NULL,
    n INTEGER NOT NULL,
    data BLOB NOT NULL
);
CREATE INDEX IF NOT EXISTS ledger_packed_entity_t ON ledger_packed (entity, min_t);
CREATE TABLE IF NOT EXISTS encoders (
    id INTEGER PRIMARY KEY,
    hash TEXT NOT NULL UNIQUE,
    kind TEXT NOT NULL,
    config TEXT NOT NULL,
    weights BLOB NOT NULL,
    source TEXT
);
CREATE TABLE IF NOT EXISTS latents (
    snapshot INTEGER PRIMARY KEY REFERENCES snapshots(id),
    field TEXT NOT NULL,
    encoder INTEGER NOT NULL REFERENCES encoders(id),
    vec BLOB NOT NULL,
    dtype TEXT NOT NULL DEFAULT 'float32',
    scale REAL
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


def _table_of(stmt: str) -> str:
    return stmt.split("EXISTS", 1)[1].split("(", 1)[0].strip()


#: Every table of the current version, in creation order.
TABLES = [_table_of(stmt) for stmt in SCHEMA.split(";") if "CREATE TABLE" in stmt]


def statements() -> list[str]:
    """The schema's statements, each idempotent (``IF NOT EXISTS``)."""
    return [stmt for stmt in SCHEMA.strip().split(";") if stmt.strip()]


def attach_missing(conn: sqlite3.Connection, tables: list[str]) -> None:
    """Make ``tables`` readable (empty) on a read-only connection to an older file."""
    conn.execute("ATTACH DATABASE ':memory:' AS compat")
    for stmt in SCHEMA.split(";"):
        if "CREATE TABLE" in stmt and _table_of(stmt) in tables:
            conn.execute(stmt.replace("IF NOT EXISTS ", "IF NOT EXISTS compat."))


#: Per version, the columns it added to tables of the one before: (table, column, SQL type
#: with its default, the value older rows had implicitly).
ADDED_COLUMNS: dict[int, list[tuple[str, str, str, str]]] = {
    2: [("ledger", "detail", "TEXT", "NULL"),
        ("snapshots", "recorded_nbytes", "INTEGER", "NULL"),
        ("encoders", "source", "TEXT", "NULL"),
        ("latents", "dtype", "TEXT NOT NULL DEFAULT 'float32'", "'float32'"),
        ("latents", "scale", "REAL", "NULL")],
    4: [("entities", "sampled", "INTEGER NOT NULL DEFAULT 0", "0"),
        ("entities", "sampled_nbytes", "INTEGER NOT NULL DEFAULT 0", "0")],
}


def _columns(conn: sqlite3.Connection, table: str) -> set[str]:
    return {str(r[1]) for r in conn.execute(f"PRAGMA main.table_info({table})")}


def migrate(conn: sqlite3.Connection, version: int) -> None:
    """Bring a file of format ``version`` to :data:`VERSION` (inside the caller's transaction).

    Tables missing altogether are created by :func:`statements`; this adds the columns later
    versions gave existing tables and records the new version. Columns are checked one by
    one, whatever the file's version says (a file of a development build of a version may
    lack one).
    """
    for number in sorted(ADDED_COLUMNS):
        for table, column, sql_type, _ in ADDED_COLUMNS[number]:
            if column not in _columns(conn, table):
                conn.execute(f"ALTER TABLE {table} ADD COLUMN {column} {sql_type}")
    if "id" not in _columns(conn, "ledger"):
        _rebuild_ledger(conn)
    if version < VERSION:
        conn.execute("INSERT OR REPLACE INTO meta VALUES ('version', ?)", (str(VERSION),))


def _rebuild_ledger(conn: sqlite3.Connection) -> None:
    """Version 3's ledger table: each row keeps its rowid, now an ``AUTOINCREMENT`` id."""
    create = next(stmt for stmt in statements() if "EXISTS ledger (" in stmt)
    conn.execute("DROP TABLE IF EXISTS ledger_v3")
    conn.execute(create.replace("EXISTS ledger (", "EXISTS ledger_v3 ("))
    conn.execute("INSERT INTO ledger_v3 (id, entity, t, mechanism, score, threshold, kept, "
                 "detail) SELECT rowid, entity, t, mechanism, score, threshold, kept, detail "
                 "FROM ledger ORDER BY rowid")
    conn.execute("DROP TABLE ledger")  # its index goes with it
    conn.execute("ALTER TABLE ledger_v3 RENAME TO ledger")
    conn.execute(next(stmt for stmt in statements() if "INDEX IF NOT EXISTS ledger_entity_t"
                      in stmt))


def compat_views(conn: sqlite3.Connection, version: int) -> None:
    """Read a file of an older ``version`` as if it were current, without changing it.

    Each table that lacks columns a later version added is shadowed by a temporary view (the
    ``temp`` schema is searched before ``main``) giving those columns their implied values.
    """
    added: dict[str, list[tuple[str, str]]] = {}
    for number in sorted(ADDED_COLUMNS):  # every version's: the columns are checked below
        for table, column, _, implied in ADDED_COLUMNS[number]:
            added.setdefault(table, []).append((column, implied))
    present = {str(r[0]) for r in conn.execute(
        "SELECT name FROM main.sqlite_master WHERE type = 'table'")}
    for table, columns in added.items():
        if table not in present:
            continue  # attach_missing gives it with the current columns
        have = _columns(conn, table)
        extra = ", ".join(f"{implied} AS {column}" for column, implied in columns
                          if column not in have)
        if extra:
            conn.execute(f"CREATE TEMP VIEW IF NOT EXISTS {table} AS "
                         f"SELECT *, {extra} FROM main.{table}")
