"""Packed ledger chunks (store format v3): every reader sees every decision as before.

The memories here are small (a few seconds of the synthetic stream) and chunks are made
small (tens of rows) where a test needs many of them.
"""

from __future__ import annotations

import math
import sqlite3
import struct
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from robolethe import Memory, open_ltm
from robolethe.cli import cli
from robolethe.errors import StoreError
from robolethe.ids import entity_id
from robolethe.offline.sleep import sleep
from robolethe.policy import Policy
from robolethe.store import LedgerRow, SQLiteWriter, ledger_pack, schema
from robolethe.store.check import check_ltm
from robolethe.testing import synthetic
from robolethe.testing.synthetic import StreamConfig, generate

IMAGE_ID, JOINTS_ID = entity_id(synthetic.IMAGE_ID), entity_id(synthetic.JOINTS_ID)

POLICY = Policy.from_toml("""
name = "pack-test"
[[rule]]
match = "*"
[rule.online.frequency]
delta_wait_ms = 40
[rule.offline.decay]
mode = "normalized"
function = "exponential"
a_min = 1.679
[[rule]]
match = "Vision"
[rule.online.frequency]
delta_wait_ms = 40
[rule.online.similarity]
distance = "mse"
d_min = 20.0
n = 1
fields = ["image"]
[rule.offline.decay]
mode = "normalized"
function = "exponential"
a_min = 1.679
""")
SESSION_NS = 3 * 10**9


def _record(path: Path, session: int, seconds: float = 2.0) -> None:
    """One session of the synthetic stream, ``session`` × 3 s after the first."""
    cfg = StreamConfig(duration_s=seconds, width=32, height=24, seed=session)
    with Memory(path, policy=POLICY, capacity=5) as mem:
        for entity, t, fields in generate(cfg):
            mem.commit(entity, t + session * SESSION_NS, fields)


def _hot_table(path: Path) -> list[tuple[Any, ...]]:
    con = sqlite3.connect(path)
    try:
        return con.execute("SELECT rowid, entity, t, mechanism, score, threshold, kept, detail "
                           "FROM ledger ORDER BY rowid").fetchall()
    finally:
        con.close()


def _everything(path: Path) -> dict[str, Any]:
    """What the readers say of the ledger: rows in (entity, t) order, the columns in write
    order (with float bits, so NaN and -0.0 count), one snapshot's rows."""
    with open_ltm(path) as r:
        rows = list(r.ledger())
        cols = r.ledger_columns()
        bits = [struct.pack("<d", v) if isinstance(v, float) else v
                for row in cols.value_rows() for v in row]
        first = rows[len(rows) // 2] if rows else None
        at = (list(r.ledger_at(first.entity, first.time_ns).value_rows())
              if first is not None else [])
    return {"rows": rows, "columns": bits, "at": at}


def _viewer(path: Path) -> dict[str, Any]:
    from robolethe.viewer.index import MemoryIndex

    with open_ltm(path) as r:
        index = MemoryIndex(r)
        summary = index.summary()
        summary.pop("file_bytes")
        start, end = index.span()
        timeline = index.timeline(start, end, 23)
        runs = [(s.number, s.after_ns, s.judged_from_ns, s.judged_to_ns, s.forgotten, s.kept,
                 s.first_rowid, s.last_rowid) for s in index.sleep_runs]
        at = {}
        for name, e in index.entities.items():
            for t in e.forgot_t[:: max(1, e.forgot_t.size // 5)].tolist():
                at[(name, t)] = index.rows_at(e, t)
    return {"summary": summary, "timeline": timeline, "runs": runs, "rows_at": at}


# --- one chunk ------------------------------------------------------------------------------

def test_a_chunk_gives_back_every_value_bit_for_bit() -> None:
    big = np.iinfo(np.int64)
    rowid = np.array([3, 4, 9, 10, 400, 70_000, 2**40], np.int64)
    t = np.array([big.max, big.min, 0, -5, 10**18, 33_333_333, big.max], np.int64)
    mechs = ["frequency", "similarity", "zz-custom", "frequency", "tier", "décroissance", ""]
    kept = np.array([0, 1, 1, 0, 1, 0, 1], np.int64)
    score = [None, math.nan, -0.0, 0.1, math.inf, 10.0, 1e-300]
    threshold = [200.0, 200.0, None, None, 0.003, -math.inf, 2.5]
    detail = [None, "image raw→lossy webp q80", None, "", "ünïcode ✓", None, "x" * 300]
    data = ledger_pack.encode_chunk(rowid, t, mechs, kept, score, threshold, detail)
    back = ledger_pack.decode_chunk(data, entity=7)
    assert back.rowid.tolist() == rowid.tolist() and back.t.tolist() == t.tolist()
    assert back.entity.tolist() == [7] * 7 and back.kept.tolist() == kept.tolist()
    assert [back.mechanism_of(i) for i in range(7)] == mechs
    assert back.detail == detail
    for got, null, want in ((back.score, back.score_null, score),
                            (back.threshold, back.threshold_null, threshold)):
        assert got is not None and null is not None
        assert null.tolist() == [v is None for v in want]
        for g, w in zip(got.tolist(), want, strict=True):
            if w is not None:
                assert struct.pack("<d", g) == struct.pack("<d", w)  # NaN, -0.0 too
    rows = list(back.value_rows())
    assert rows[0][4] is None and math.isnan(rows[1][4]) and rows[2][5] is None


def test_a_chunk_of_float32_values_only_or_float64_only_round_trips() -> None:
    n = 50
    rowid = np.arange(1, n + 1, dtype=np.int64)
    t = rowid * 10**7
    for score in ([float(i) for i in range(n)], [i / 7 for i in range(n)]):
        data = ledger_pack.encode_chunk(rowid, t, ["frequency"] * n, np.ones(n, np.int64),
                                        score, [None] * n, [None] * n)
        back = ledger_pack.decode_chunk(data, 1)
        assert [r[4] for r in back.value_rows()] == score
        assert [r[5] for r in back.value_rows()] == [None] * n


_FLOAT = st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True),
                  st.floats(width=32))
_ROW = st.tuples(st.integers(1, 2**20), st.integers(-2**63, 2**63 - 1),
                 st.sampled_from(["none", "frequency", "similarity", "tier", "x-custom"]),
                 _FLOAT, _FLOAT, st.integers(0, 1), st.one_of(st.none(), st.text(max_size=8)))


@settings(max_examples=60, deadline=None)
@given(st.lists(_ROW, min_size=1, max_size=40))
def test_any_rows_round_trip_bit_for_bit(rows: list[tuple[Any, ...]]) -> None:
    rowid = np.cumsum([r[0] for r in rows]).astype(np.int64)  # ascending, as written
    want = ledger_pack.columns_of_rows(
        [(int(i), *r[1:]) for i, r in zip(rowid, rows, strict=True)], 3)
    back = ledger_pack.decode_chunk(ledger_pack.encode_columns(want), 3)
    assert ledger_pack.same_rows(back, want)
    assert [v[4] is None for v in back.value_rows()] == [r[3] is None for r in rows]


def test_damaged_chunk_bytes_raise_a_store_error() -> None:
    data = ledger_pack.encode_chunk(np.array([1, 2], np.int64), np.array([5, 6], np.int64),
                                    ["none", "none"], np.array([1, 1], np.int64), [None, 1.0],
                                    [None, None], [None, None])
    for bad in (b"junk", data[:-3], __import__("zlib").compress(b"RLL1\x05\x00\x00\x00{}xx")):
        with pytest.raises(StoreError):
            ledger_pack.decode_chunk(bad, 1)


# --- the store: packing loses nothing and changes no answer --------------------------------

def test_written_rows_read_the_same_after_packing(tmp_path: Path) -> None:
    """None and NaN scores (SQLite stores a NaN as NULL), detail strings, unknown
    mechanisms, several chunks per entity, a chunk refilled by a later pack."""
    path = tmp_path / "m.ltm"
    rows = [LedgerRow(e, i * 10**6, m, s, th, bool(i % 3), d)
            for i in range(300)
            for e, m, s, th, d in (
                (JOINTS_ID, "frequency", float(i), 40.0, None),
                (IMAGE_ID, ("similarity", "mystery-filter", "tier")[i % 3],
                 (None, math.nan, i / 3)[i % 3], (0.5, None, math.inf)[i % 3],
                 "image raw→lossy webp q80" if i % 3 == 2 else None))]
    with SQLiteWriter(path) as w:
        w.register(JOINTS_ID)
        w.register(IMAGE_ID)
        w.write(ledger=rows[:400])
        before = _everything(path)
        report = w.pack_ledger(chunk_rows=64)
        assert report.rows == 400 and report.left_hot == 0 and report.chunks >= 2 * (200 // 64)
        assert _everything(path) == before
        assert _hot_table(path) == []
        w.write(ledger=rows[400:])  # new rows after an emptied hot table
        assert min(r[0] for r in _hot_table(path)) > 400
        before = _everything(path)
        report = w.pack_ledger(chunk_rows=64)
        assert report.chunks_rewritten == 2  # each entity's newest chunk had room
        assert _everything(path) == before
    with open_ltm(path) as r:
        got = list(r.ledger(IMAGE_ID))
        assert [(g.time_ns, g.mechanism, g.kept, g.detail) for g in got] == [
            (x.time_ns, x.mechanism, x.kept, x.detail) for x in rows if x.entity == IMAGE_ID]
        assert [g.score for g in got if g.mechanism == "similarity"] == [None] * 100
        assert [g.score for g in got if g.mechanism == "mystery-filter"] == [None] * 100
    assert check_ltm(path, deep=True).ok


def test_keep_hot_leaves_the_newest_rows_as_plain_rows(tmp_path: Path) -> None:
    path = tmp_path / "m.ltm"
    with SQLiteWriter(path) as w:
        w.register(JOINTS_ID)
        w.write(ledger=[LedgerRow(JOINTS_ID, i, "none", None, None, True) for i in range(100)])
        before = _everything(path)
        assert w.pack_ledger(chunk_rows=30, keep_hot=10).rows == 90
        assert [r[0] for r in _hot_table(path)] == list(range(91, 101))
        assert _everything(path) == before
        with pytest.raises(StoreError, match="keep_hot"):
            w.pack_ledger(keep_hot=-1)


def test_a_row_a_chunk_cannot_hold_exactly_stays_hot(tmp_path: Path) -> None:
    path = tmp_path / "m.ltm"
    with SQLiteWriter(path) as w:
        w.register(JOINTS_ID)
        w.write(ledger=[LedgerRow(JOINTS_ID, i, "none", 1.5, None, True) for i in range(10)])
    con = sqlite3.connect(path)
    con.execute("UPDATE ledger SET score = 'not a number' WHERE rowid = 4")  # by hand
    con.commit()
    con.close()
    before = _everything(path)
    with SQLiteWriter(path, create=False) as w:
        report = w.pack_ledger()
    assert (report.rows, report.left_hot) == (9, 1)
    assert [r[0] for r in _hot_table(path)] == [4]
    assert _everything(path) == before


def test_a_long_hot_ledger_is_packed_in_batches_into_full_chunks(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from robolethe.store import writer

    monkeypatch.setattr(writer, "_PACK_BATCH_ROWS", 20)  # batches of 20 rows, chunks of 7
    path = tmp_path / "m.ltm"
    with SQLiteWriter(path) as w:
        w.register(JOINTS_ID)
        w.write(ledger=[LedgerRow(JOINTS_ID, i, "none", float(i), None, True)
                        for i in range(100)])
    con = sqlite3.connect(path)
    con.execute("UPDATE ledger SET score = 'by hand' WHERE rowid = 3")  # in the first batch
    con.commit()
    con.close()
    before = _everything(path)
    with SQLiteWriter(path, create=False) as w:
        report = w.pack_ledger(chunk_rows=7, keep_hot=5)
    assert (report.rows, report.left_hot) == (94, 1)
    assert [r[0] for r in _hot_table(path)] == [3, 96, 97, 98, 99, 100]
    con = sqlite3.connect(path)
    sizes = [c.n for c in ledger_pack.chunk_records(con)]
    con.close()
    assert sizes == [7] * 13 + [3]  # full chunks across batch boundaries, one partial
    assert _everything(path) == before


def test_a_failed_pack_changes_nothing(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "m.ltm"
    _record(path, 0)
    hot = _hot_table(path)
    before = _everything(path)
    real = ledger_pack.decode_chunk
    calls = []

    def wrong(data: bytes, entity: int, values: bool = True) -> ledger_pack.LedgerColumns:
        calls.append(1)
        got = real(data, entity, values)
        if len(calls) == 3:  # the third chunk's check after packing it
            got.t[0] += 1
        return got

    monkeypatch.setattr(ledger_pack, "decode_chunk", wrong)
    with SQLiteWriter(path, create=False) as w:
        with pytest.raises(StoreError, match="did not decode to its rows"):
            w.pack_ledger(chunk_rows=40)
    monkeypatch.undo()
    assert _hot_table(path) == hot
    assert _everything(path) == before
    assert check_ltm(path).ok


def test_a_process_killed_mid_pack_loses_nothing(tmp_path: Path) -> None:
    path = tmp_path / "m.ltm"
    _record(path, 0)
    before = _everything(path)
    script = textwrap.dedent(f"""
        import os
        from robolethe.store import SQLiteWriter, ledger_pack
        real, calls = ledger_pack.encode_columns, []
        def dying(*a, **k):
            calls.append(1)
            if len(calls) == 4:  # three chunks inserted, their hot rows not yet deleted
                os._exit(9)
            return real(*a, **k)
        ledger_pack.encode_columns = dying
        SQLiteWriter({str(path)!r}, create=False).pack_ledger(chunk_rows=40)
        raise SystemExit("packing finished although it should have been killed")
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 9, done.stderr
    assert _everything(path) == before
    assert check_ltm(path, deep=True).ok
    with SQLiteWriter(path, create=False) as w:  # and packing it for real afterwards
        assert w.pack_ledger(chunk_rows=40).rows == len(before["rows"])
    assert _everything(path) == before


def test_two_sleeps_pack_and_every_reader_agrees_before_and_after(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Recording, sleep, recording, sleep: at each sleep's pack the reader, its columns, one
    snapshot's rows and the viewer's index (summary, timeline, sleep runs) are unchanged,
    and the second session's rows continue the rowids."""
    pytest.importorskip("starlette")
    path = tmp_path / "m.ltm"
    real = SQLiteWriter.pack_ledger
    seen: list[tuple[int, int]] = []

    def checked(self: SQLiteWriter, *a: Any, **k: Any) -> Any:
        hot_before = _hot_table(self.path)
        before, view = _everything(self.path), _viewer(self.path)
        report = real(self, chunk_rows=50)
        assert _everything(self.path) == before
        assert _viewer(self.path) == view
        seen.append((min(r[0] for r in hot_before), max(r[0] for r in hot_before)))
        return report

    monkeypatch.setattr(SQLiteWriter, "pack_ledger", checked)
    _record(path, 0)
    sleep(path, POLICY, progress=False)
    _record(path, 1)
    report = sleep(path, POLICY, progress=False)
    assert "ledger" in report.seconds
    assert len(seen) == 2 and seen[1][0] > seen[0][1]  # rowids kept growing
    view = _viewer(path)
    assert len(view["runs"]) == 2 and view["summary"]["entities"]
    with open_ltm(path) as r:
        assert not list(r._conn().execute("SELECT 1 FROM ledger"))  # noqa: SLF001
        assert r.ledger_columns().rowid.size == len(list(r.ledger()))
    assert check_ltm(path, deep=True).ok


def _newest_similarity(path: Path) -> tuple[int, float | None] | None:
    with open_ltm(path) as r:
        best = None
        for i, row in enumerate(x for x in r.ledger(IMAGE_ID) if x.mechanism == "similarity"):
            if best is None or row.time_ns >= best[0]:
                best = (row.time_ns, row.threshold, i)
        return None if best is None else (best[0], best[1])


def test_policy_thresholds_and_publish_summary_read_packed_rows(tmp_path: Path) -> None:
    from robolethe.cli_core import _newest_threshold

    path = tmp_path / "m.ltm"
    _record(path, 0)
    con = sqlite3.connect(path)
    want_summary = [(n, m, bool(k), c, lo, hi) for n, m, k, c, lo, hi in con.execute(
        "SELECT en.name, l.mechanism, l.kept, count(*), min(l.t), max(l.t) FROM ledger l "
        "JOIN entities en ON en.id = l.entity GROUP BY en.name, l.mechanism, l.kept "
        "ORDER BY en.name, l.mechanism, l.kept")]
    con.close()
    want = _newest_similarity(path)
    assert want is not None
    with open_ltm(path) as r:
        assert _newest_threshold(r, IMAGE_ID) == want  # hot rows only
    with SQLiteWriter(path, create=False) as w:
        w.pack_ledger(chunk_rows=30)
    with open_ltm(path) as r:
        assert _newest_threshold(r, IMAGE_ID) == want  # packed only
        assert _newest_threshold(r, JOINTS_ID) is None  # no similarity rule for joints
        try:
            from robolethe.fleet.publish import _ledger_summary
        except ImportError:  # pragma: no cover (the fleet extra is not installed)
            pass
        else:
            assert _ledger_summary(r) == want_summary
    with SQLiteWriter(path, create=False) as w:  # an older time written later loses
        w.write(ledger=[LedgerRow(IMAGE_ID, want[0] - 1, "similarity", 0.5, 9.0, False)])
    with open_ltm(path) as r:
        assert _newest_threshold(r, IMAGE_ID) == want
    with SQLiteWriter(path, create=False) as w:  # the same time written later wins
        w.write(ledger=[LedgerRow(IMAGE_ID, want[0], "similarity", 0.5, 7.0, True)])
    with open_ltm(path) as r:
        assert _newest_threshold(r, IMAGE_ID) == (want[0], 7.0)


# --- check ------------------------------------------------------------------------------

def _check_cli(path: Path, code: int) -> str:
    out = CliRunner().invoke(cli, ["check", "--deep", str(path)])
    assert out.exception is None or (isinstance(out.exception, SystemExit)
                                     and out.exit_code == code), out.output
    assert out.exit_code == code, out.output
    return out.output


def _packed(tmp_path: Path) -> Path:
    path = tmp_path / "m.ltm"
    _record(path, 0)
    sleep(path, POLICY, progress=False)
    return path


def test_check_is_clean_on_a_packed_file_and_counts_its_chunks(tmp_path: Path) -> None:
    path = _packed(tmp_path)
    report = check_ltm(path, deep=True)
    assert report.ok, report.problems
    assert report.stats["ledger_chunks"] >= 2  # one per entity at least
    assert report.stats["ledger_packed_rows"] == report.stats["ledger_rows"] > 0
    assert "healthy" in _check_cli(path, 0)


def _damage(path: Path, sql: str, *params: Any) -> None:
    con = sqlite3.connect(path)
    con.execute(sql, params)
    con.commit()
    con.close()


@pytest.mark.parametrize(("sql", "says"), [
    ("UPDATE ledger_packed SET data = substr(data, 1, length(data) - 5) WHERE id = "
     "(SELECT min(id) FROM ledger_packed)", "does not decompress"),
    ("UPDATE ledger_packed SET n = n + 1 WHERE id = (SELECT min(id) FROM ledger_packed)",
     "its row says"),
    ("UPDATE ledger_packed SET min_rowid = 0 WHERE id = (SELECT max(id) FROM ledger_packed)",
     "its row says"),
    ("UPDATE sqlite_sequence SET seq = 1 WHERE name = 'ledger'", "next rowid"),
])
def test_check_reports_a_damaged_chunk(tmp_path: Path, sql: str, says: str) -> None:
    path = _packed(tmp_path)
    _damage(path, sql)
    problems = "\n".join(check_ltm(path, deep=True).problems)
    assert says in problems
    assert "PROBLEM" in _check_cli(path, 1)


def test_check_reports_rows_both_packed_and_hot_and_overlapping_chunks(tmp_path: Path) -> None:
    path = _packed(tmp_path)
    con = sqlite3.connect(path)
    chunk = ledger_pack.chunk_records(con)[0]
    con.executemany("INSERT INTO ledger (id, entity, t, mechanism, score, threshold, kept, "
                    "detail) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                    ledger_pack.decode_chunk(chunk.data, chunk.entity).value_rows())
    con.execute("INSERT INTO ledger_packed (entity, min_t, max_t, min_rowid, max_rowid, n, "
                "data) VALUES (?, ?, ?, ?, ?, ?, ?)",
                (chunk.entity, chunk.min_t, chunk.max_t, chunk.min_rowid, chunk.max_rowid,
                 chunk.n, chunk.data))
    con.commit()
    con.close()
    problems = "\n".join(check_ltm(path).problems)
    assert "both packed and hot" in problems
    assert "packed twice" in problems
    assert "overlap" in problems


# --- older files ---------------------------------------------------------------------------

def _to_version_2(path: Path) -> None:
    """Rewrite an unpacked v3 file as format version 2 wrote it (implicit rowids)."""
    con = sqlite3.connect(path)
    assert not ledger_pack.chunk_records(con)
    con.executescript("""
        CREATE TABLE ledger_v2 (entity INTEGER NOT NULL, t INTEGER NOT NULL,
            mechanism TEXT NOT NULL, score REAL, threshold REAL, kept INTEGER NOT NULL,
            detail TEXT);
        INSERT INTO ledger_v2 (rowid, entity, t, mechanism, score, threshold, kept, detail)
            SELECT id, entity, t, mechanism, score, threshold, kept, detail FROM ledger;
        DROP TABLE ledger;
        ALTER TABLE ledger_v2 RENAME TO ledger;
        CREATE INDEX ledger_entity_t ON ledger (entity, t);
        DROP TABLE ledger_packed;
        DELETE FROM sqlite_sequence;
        UPDATE meta SET value = '2' WHERE key = 'version';
    """)
    con.commit()
    con.close()


def test_a_version_2_file_is_read_as_it_is_and_migrated_by_the_writer(tmp_path: Path) -> None:
    path = tmp_path / "v2.ltm"
    _record(path, 0)
    _to_version_2(path)
    hot = _hot_table(path)
    before_bytes = path.read_bytes()
    before = _everything(path)
    assert before["rows"] and check_ltm(path, deep=True).ok
    assert path.read_bytes() == before_bytes  # readers changed nothing
    with SQLiteWriter(path, create=False) as w:
        con = sqlite3.connect(path)
        assert con.execute("SELECT value FROM meta WHERE key = 'version'").fetchone() == (
            str(schema.VERSION),)
        assert "id" in {r[1] for r in con.execute("PRAGMA table_info(ledger)")}
        con.close()
        assert _hot_table(path) == hot  # every row kept its rowid
        assert _everything(path) == before
        w.pack_ledger(chunk_rows=40)
        assert _everything(path) == before
        w.write(ledger=[LedgerRow(JOINTS_ID, 10**12, "none", None, None, True)])
    assert _hot_table(path)[0][0] == hot[-1][0] + 1
    assert check_ltm(path, deep=True).ok


def _iter_rows(path: Path) -> Iterator[LedgerRow]:
    with open_ltm(path) as r:
        yield from r.ledger()


def test_ledger_cli_prints_packed_decisions(tmp_path: Path) -> None:
    path = tmp_path / "m.ltm"
    _record(path, 0)
    snapshot = next(r for r in _iter_rows(path) if r.entity == IMAGE_ID and not r.kept)
    queries = [["--limit", "100000"], ["--entity", str(IMAGE_ID), "--at", str(snapshot.time_ns)],
               ["--entity", f"{IMAGE_ID}@{snapshot.time_ns}"], ["--entity", "Vision"]]

    def run() -> list[str]:
        outs = []
        for q in queries:
            got = CliRunner().invoke(cli, ["ledger", str(path), *q])
            assert got.exception is None and got.exit_code == 0, got.output
            outs.append(got.output)
        return outs

    plain = run()
    with SQLiteWriter(path, create=False) as w:
        w.pack_ledger(chunk_rows=25)
    assert run() == plain
    assert len(plain[0].splitlines()) == len(list(_iter_rows(path))) > 0
    assert plain[1] == plain[2] and f"{IMAGE_ID}@{snapshot.time_ns}" in plain[1]
    assert "FORGOTTEN" in plain[1]
