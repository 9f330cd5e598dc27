"""``robolethe recover``: copy what is still readable of a damaged LTM into a new, healthy one.

How the damaged file is read, what is copied and what cannot be recovered: :mod:`.salvage`.
"""

from __future__ import annotations

import json
import os
import shutil
import sqlite3
import tempfile
import time
from pathlib import Path

from robolethe import paths
from robolethe.errors import StoreError
from robolethe.store.lock import WriterLock
from robolethe.store.salvage import (
    RECOVERED_KEY,
    TEMP_PREFIX,
    Salvage,
    SalvageCopy,
    open_source,
    read_format,
)


def recover_ltm(path: str | os.PathLike[str], output: str | os.PathLike[str],
                overwrite: bool = False) -> Salvage:
    """Copy every readable snapshot, ledger row, encoder and the rest of an LTM into a new
    LTM ``output`` (:mod:`.salvage` says how, and what cannot be recovered).

    The new file is written under a temporary name in a hidden folder beside ``output`` and
    renamed into place only once it is complete and checked; an interrupted run leaves
    ``output`` as it was. The damaged file is only read.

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
    from robolethe.store.check import check_ltm
    from robolethe.store.writer import SQLiteWriter, page_size_for

    src_path, out = Path(path), Path(output)
    try:
        paths.refuse_overlap(out, [src_path])
    except paths.OverlapError as err:
        raise StoreError(str(err)) from None
    if out.is_symlink():
        out = paths.resolved(out)
    if out.exists() and not overwrite:
        raise StoreError(f"{out} exists; give --overwrite to replace it")
    if out.is_dir():
        raise StoreError(f"{out} is a folder, not an LTM file")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise StoreError(f"cannot write {out}: folder {parent} does not exist")
    wal = Path(str(out) + "-wal")
    if wal.exists() and wal.stat().st_size > 0:
        raise StoreError(f"cannot replace {out}: an SQLite write-ahead log ({wal.name}) lies "
                         "beside it (a writer has it open, or was killed)")
    src = open_source(src_path)
    try:
        tmpdir = Path(tempfile.mkdtemp(prefix=f"{TEMP_PREFIX}{os.getpid()}-", dir=parent))
    except OSError as err:
        src.close()
        raise StoreError(f"cannot write {out}: {err.strerror or err}") from err
    salvage = Salvage(src_path)
    try:
        read_format(src, src_path)
        tmp = tmpdir / out.name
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
        salvage.output_problems = check_ltm(tmp).problems
        with WriterLock(out):
            for suffix in ("-wal", "-shm"):
                Path(str(out) + suffix).unlink(missing_ok=True)
            os.replace(tmp, out)
        salvage.output = out
    except sqlite3.Error as err:
        raise StoreError(f"cannot write {out}: {err}") from err
    finally:
        src.close()
        shutil.rmtree(tmpdir, ignore_errors=True)
    return salvage


__all__ = ["recover_ltm"]
