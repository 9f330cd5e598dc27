"""What an LTM remembers about the ROS topics its entities came from.

Snapshots hold data only; writing a bag back also needs each entity's topic, message type,
frame, image encoding and joint names. Ingest stores these per entity as one JSON document
under the key ``robolethe.io.ros`` of the LTM's ``meta`` table (the LTM's own key/value
table), so the LTM stays one self-contained file.
"""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path
from typing import Any

from robolethe.io.errors import BagError

META_KEY = "robolethe.io.ros"


def read_topic_meta(ltm: str | Path) -> dict[str, dict[str, Any]]:
    """Entity ID text → topic metadata, as ingest recorded it (empty if none).

    Raises:
        BagError: the file cannot be read as an SQLite database.
    """
    try:
        conn = sqlite3.connect(f"file:{Path(ltm)}?mode=ro", uri=True)
    except sqlite3.Error as err:
        raise BagError(f"{ltm}: cannot open LTM: {err}") from err
    try:
        row = conn.execute("SELECT value FROM meta WHERE key = ?", (META_KEY,)).fetchone()
    except sqlite3.Error:
        return {}
    finally:
        conn.close()
    if row is None:
        return {}
    try:
        doc = json.loads(row[0])
    except ValueError:
        return {}
    return doc if isinstance(doc, dict) else {}


def write_topic_meta(ltm: str | Path, entities: dict[str, dict[str, Any]]) -> None:
    """Merge topic metadata for ``entities`` into the LTM (the memory must be closed).

    Raises:
        BagError: the LTM cannot be written.
    """
    from robolethe.store.lock import WriterLock

    merged = read_topic_meta(ltm)
    merged.update(entities)
    try:
        with WriterLock(ltm):
            _write_meta(Path(ltm), json.dumps(merged, sort_keys=True))
    except sqlite3.Error as err:
        raise BagError(f"{ltm}: cannot record topic metadata: {err}") from err


def _write_meta(ltm: Path, text: str) -> None:
    conn = sqlite3.connect(ltm, isolation_level=None)
    try:
        conn.execute("BEGIN IMMEDIATE")
        conn.execute("INSERT OR REPLACE INTO meta (key, value) VALUES (?, ?)", (META_KEY, text))
        conn.execute("COMMIT")
    finally:
        conn.close()

