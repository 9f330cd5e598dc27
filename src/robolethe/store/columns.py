"""Integer columns of many rows read from SQLite as NumPy arrays, without a Python tuple per row.

``cursor.fetchall()`` builds one tuple and one ``int`` per value, which is most of the time
of reading a whole ledger. :func:`int_columns` asks SQLite for each column as one
comma-separated text (``group_concat``) and parses it in C (``np.fromstring(..., sep=",")``;
the times: docs/decisions/012_packed_ledger.md). Only for integer columns; a NULL reads as
``null_as`` (``group_concat`` would skip it and misalign the columns).
"""

from __future__ import annotations

import sqlite3
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray


def int_columns(conn: sqlite3.Connection, source: str, columns: Sequence[str],
                params: Sequence[Any] = (), order_by: int | None = 0,
                null_as: int = 0) -> list[NDArray[np.int64]]:
    """The integer ``columns`` of ``SELECT ... FROM (source)``, one int64 array each.

    Args:
        conn: an open connection.
        source: a query whose result has (at least) the named columns, e.g.
            ``"SELECT t, nbytes FROM snapshots WHERE entity = ?"``.
        columns: column names (or SQL expressions over them) to return, in this order.
        params: the parameters of ``source``.
        order_by: sort every array by this column (ascending, stable), since SQLite does
            not promise the order in which an aggregate sees its rows; ``None``: as read.
        null_as: the value a NULL reads as.

    Raises:
        sqlite3.Error: the query failed.
    """
    picks = ", ".join(f"group_concat(coalesce({c}, {int(null_as)}))" for c in columns)
    row = conn.execute(f"SELECT count(*), {picks} FROM ({source})", tuple(params)).fetchone()
    n = int(row[0]) if row is not None else 0
    if not n:
        return [np.zeros(0, np.int64) for _ in columns]
    out = []
    for text in row[1:]:
        try:
            arr = np.fromstring(text, dtype=np.int64, sep=",")  # C parser (text mode)
        except ValueError as err:  # a value that is not an integer
            raise sqlite3.DatabaseError(f"a column of {n} rows is not all integers: {err}") \
                from err
        if arr.size != n:
            raise sqlite3.DatabaseError(f"read {arr.size} values of a column of {n} rows")
        out.append(arr)
    if order_by is not None and n > 1:
        key = out[order_by]
        if np.any(key[1:] < key[:-1]):
            perm = np.argsort(key, kind="stable")
            out = [a[perm] for a in out]
    return out


__all__ = ["int_columns"]
