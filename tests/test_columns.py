"""Integer columns read through ``group_concat`` (store/columns.py) and the viewer's ledger read
on top of it: the same values, in the same order, as row-by-row ``fetchall``."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import numpy as np
import pytest

from robolethe.store.columns import int_columns


def table(rows: list[tuple[int | None, int | None]]) -> sqlite3.Connection:
    conn = sqlite3.connect(":memory:")
    conn.execute("CREATE TABLE x (a INTEGER, b INTEGER)")
    conn.executemany("INSERT INTO x VALUES (?, ?)", rows)
    return conn


def test_columns_equal_fetchall_and_are_sorted_by_the_first() -> None:
    rng = np.random.default_rng(3)
    a = rng.permutation(5000) * 1_000_000_007 + 2**60  # nanosecond-sized, unsorted
    b = rng.integers(-10**12, 10**12, 5000)
    conn = table(list(zip(a.tolist(), b.tolist(), strict=True)))
    got_a, got_b = int_columns(conn, "SELECT a, b FROM x", ("a", "b"))
    order = np.argsort(a, kind="stable")
    assert got_a.dtype == np.int64 and got_b.dtype == np.int64
    np.testing.assert_array_equal(got_a, a[order])
    np.testing.assert_array_equal(got_b, b[order])
    # as read, with a parameter and an expression
    (doubled,) = int_columns(conn, "SELECT a, b FROM x WHERE b > ?", ("b * 2",), (0,),
                             order_by=None)
    assert doubled.size == int((b > 0).sum())
    assert set(doubled.tolist()) == set((2 * b[b > 0]).tolist())


def test_nulls_keep_the_columns_aligned_and_empty_reads_empty() -> None:
    conn = table([(1, None), (2, 20), (None, 30)])
    a, b = int_columns(conn, "SELECT a, b FROM x", ("a", "b"), order_by=None, null_as=-1)
    assert a.tolist() == [1, 2, -1] and b.tolist() == [-1, 20, 30]
    a, b = int_columns(conn, "SELECT a, b FROM x WHERE a > 99", ("a", "b"))
    assert a.size == 0 and b.size == 0 and a.dtype == np.int64


def test_a_non_integer_column_is_refused() -> None:
    conn = sqlite3.connect(":memory:")
    conn.execute("CREATE TABLE x (a REAL)")
    conn.executemany("INSERT INTO x VALUES (?)", [(1.5,), (2.5,)])
    with pytest.raises(sqlite3.DatabaseError, match="not all integers|values of a column"):
        int_columns(conn, "SELECT a FROM x", ("a",))


def test_the_viewer_ledger_names_mechanisms_it_does_not_know(tmp_path: Path) -> None:
    pytest.importorskip("starlette")
    from robolethe import Memory
    from robolethe.viewer.index import MECHANISMS, _FileView

    path = tmp_path / "m.ltm"
    with Memory(path) as mem:
        for i in range(5):
            mem.commit("RobotState/Localization/robot/pose", i * 10**8, {"v": np.array([float(i)])})
    conn = sqlite3.connect(path)
    entity = conn.execute("SELECT entity FROM ledger LIMIT 1").fetchone()[0]
    conn.executemany("INSERT INTO ledger (entity, t, mechanism, kept) VALUES (?, ?, ?, 0)",
                     [(entity, 10**8, "zz-custom"), (entity, 2 * 10**8, "aa-custom")])
    conn.commit()
    conn.close()
    with _FileView(path) as view:
        ledger = view.ledger()
        rows = view.conn.execute("SELECT rowid, entity, t, mechanism, kept FROM ledger "
                                 "ORDER BY rowid").fetchall()
    assert ledger.mechanisms[:len(MECHANISMS)] == list(MECHANISMS)
    assert ledger.mechanisms[len(MECHANISMS):] == ["aa-custom", "zz-custom"]
    assert ledger.rowid.tolist() == [r[0] for r in rows]
    assert ledger.t.tolist() == [r[2] for r in rows]
    assert [ledger.mechanisms[int(c)] for c in ledger.mech] == [r[3] for r in rows]
    assert ledger.kept.tolist() == [bool(r[4]) for r in rows]
