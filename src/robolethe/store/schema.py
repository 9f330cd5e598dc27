"""The LTM's file layout: SQLite tables, the format marker and its version.

Tables:
    meta       format marker and version; a file without it is not an LTM.
    entities   one row per entity: its ID, field schema (JSON) and consolidation counters.
    snapshots  one row per stored snapshot: entity, time (ns), stored bytes.
    blobs      one row per field of a snapshot: codec and data (:mod:`.codec`).
    ledger     the forgetting ledger: every decision, without the data.
    encoders   trained Deep Episodic Memory autoencoders (weights, config, content hash).
    latents    latent vectors of encoded snapshots (float32), with the encoder that made them.
    sleep_state  per entity and offline step, the newest time already judged.
    uses       recalls of snapshots (ACT-R base-level activation counts them as uses).

A table added in a later version is created when a writer opens an older file; a reader
sees it as empty (:func:`attach_missing`).
"""

from __future__ import annotations

import sqlite3

FORMAT = "robolethe-ltm"
VERSION = 1

SCHEMA = """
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
