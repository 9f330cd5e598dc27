"""``robolethe recover``: copy what is still readable of a damaged LTM into a new, healthy one.

How the damaged file is read, what is copied and what cannot be recovered: :mod:`.salvage`.
"""

from __future__ import annotations

import json
import os
import sqlite3
import time
from pathlib import Path

from robolethe import paths
from robolethe.errors import StoreError
from robolethe.outputs import atomic_output
from robolethe.store.lock import WriterLock
from robolethe.store.salvage import (
    RECOVERED_KEY,
    Salvage,
    SalvageCopy,
    open_source,
    read_format,
)


def recover_ltm(path: str | os.PathLike[str], output: str | os.PathLike[str],
                overwrite: bool = False) -> Salvage:
    """Copy every readable snapshot, ledger row, encoder and the rest of an LTM into a new
    LTM ``output`` (:mod:`.salvage` says how, and what cannot be recovered).

    The new file is written under a temporary name beside ``output`` and renamed into place
    only once it is complete and checked (:func:`robolethe.outputs.atomic_output`, under the
    output's writer lock); an interrupted run leaves ``output`` as it was. The damaged file is
    only read.

    Args:
        path: the damaged (or any) LTM.
        output: the LTM to write.
        overwrite: replace an existing ``output``.

    Returns:
        What was recovered and lost; ``output_problems`` lists what ``robolethe check``
        finds in the new file (nothing, unless the damage fooled every test here).

    Raises:
        StoreError: ``output`` is ``path`` (by any name) or a file beside it, exists without
            ``overwrite``, has a write-ahead log beside it, or cannot be written.
        NotAnLTMError: the file is not an SQLite file, or a readable one that is no LTM.
        DamagedLTMError: nothing of it can be read (its table of tables is damaged).
    """
    src_path, out = Path(path), Path(output)
    try:
        paths.refuse_overlap(out, [src_path])
    except paths.OverlapError as err:
        raise StoreError(str(err)) from None
    if paths.resolved(out).is_dir():
        raise StoreError(f"{out} is a folder, not an LTM file")
    salvage = Salvage(src_path)
    src = open_source(src_path)
    try:
        with WriterLock(out), atomic_output(out, overwrite, error=StoreError) as tmp:
            read_format(src, src_path)
            salvage.output_problems = _write_salvage(src, src_path, tmp, salvage)
        salvage.output = paths.resolved(out) if out.is_symlink() else out
    except sqlite3.Error as err:
        raise StoreError(f"cannot write {out}: {err}") from err
    finally:
        src.close()
    return salvage


def _write_salvage(src: sqlite3.Connection, src_path: Path, tmp: Path,
                   salvage: Salvage) -> list[str]:
    """Copy what is readable of ``src`` into a new LTM at ``tmp``; what ``check`` finds in
    the new file."""
    from robolethe.store.check import check_ltm
    from robolethe.store.writer import SQLiteWriter, page_size_for

    writer = SQLiteWriter(tmp, create=True)
    try:
        src.execute("BEGIN")
        conn = writer._conn()
        SalvageCopy(src, conn, salvage, keep_data=True, decode=True,
                    transaction=lambda: writer._transaction(conn)).run()
        record = {"from": str(src_path.resolve()), "at_ns": time.time_ns(),
                  "snapshots": salvage.snapshots, "lost_snapshots": salvage.lost_snapshots,
                  "ledger_rows": salvage.ledger_rows,
                  "ledger_lost_rows": salvage.ledger_lost_rows}
        with writer._transaction(conn):
            conn.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)",
                         (RECOVERED_KEY, json.dumps(record, sort_keys=True)))
        page = conn.execute("PRAGMA page_size").fetchone()[0]
        used = (conn.execute("PRAGMA page_count").fetchone()[0]
                - conn.execute("PRAGMA freelist_count").fetchone()[0]) * page
        if page_size_for(used, page) != page:
            writer.reclaim()  # the small pages a small file gets
        writer.checkpoint()
    finally:
        writer.close()
    return check_ltm(tmp).problems


__all__ = ["recover_ltm"]
