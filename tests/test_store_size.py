"""Where a small memory's bytes go: reclaim gives it small pages and loses nothing.

A memory under 1 MiB is rewritten with 512-byte pages at the end of sleep (under 16 MiB with
1024-byte ones), outside WAL mode with a rollback journal; a kill during that rewrite leaves
a journal that the next reader rolls back. The memories here are a few seconds of the
synthetic stream.
"""

from __future__ import annotations

import os
import sqlite3
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import pytest

from robolethe import Memory, open_ltm
from robolethe.offline.sleep import sleep
from robolethe.policy import Policy
from robolethe.store import SQLiteWriter, copy_ltm, remove_ltm
from robolethe.store.check import check_ltm
from robolethe.store.writer import PAGE_SIZE, SMALL_PAGES, page_size_for
from robolethe.testing.synthetic import StreamConfig, generate

SMALL_PAGE_SIZE = SMALL_PAGES[0][1]
MiB = 1 << 20

POLICY = Policy.from_toml("""
name = "size-test"
[[rule]]
match = "*"
[rule.online.frequency]
delta_wait_ms = 20
[rule.offline.decay]
mode = "normalized"
function = "exponential"
a_min = 1.679
""")


def _record(path: Path, seconds: float = 3.0) -> None:
    cfg = StreamConfig(duration_s=seconds, width=48, height=32, seed=7)
    with Memory(path, policy=POLICY, capacity=5) as mem:
        for entity, t, fields in generate(cfg):
            mem.commit(entity, t, fields)


def _pragma(path: Path, name: str) -> Any:
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    try:
        return con.execute(f"PRAGMA {name}").fetchall()[0][0]
    finally:
        con.close()


def _contents(path: Path) -> dict[str, Any]:
    """Every stored blob's bytes, every latent and every ledger row, as readers see them."""
    out: dict[str, Any] = {}
    with open_ltm(path) as r:
        for e in r.entities():
            times = r.times(e).tolist()
            for name in r.schema(e):
                out[f"{e}/{name}"] = r.stored_blobs(e, name, times)
            t, z, _ = r.latents(e)
            out[f"{e}/latents"] = (t.tolist(), z.tobytes())
            out[f"{e}/info"] = r.info(e)
        out["ledger"] = list(r.ledger_columns().value_rows())
    return out


def test_the_page_size_rule_keeps_large_files_and_does_not_flap() -> None:
    assert SMALL_PAGES == ((1 * MiB, 512), (16 * MiB, 1024))
    assert page_size_for(200_000, PAGE_SIZE) == 512
    assert page_size_for(200_000, 512) == 512
    assert page_size_for(4 * MiB, PAGE_SIZE) == 1024
    assert page_size_for(4 * MiB, 512) == 1024
    # within a factor of two of a limit, a file keeps what it has
    assert page_size_for(int(1.5 * MiB), 512) == 512
    assert page_size_for(int(0.7 * MiB), 1024) == 1024
    assert page_size_for(int(0.4 * MiB), 1024) == 512
    assert page_size_for(20 * MiB, 1024) == 1024
    assert page_size_for(40 * MiB, 1024) == PAGE_SIZE
    assert page_size_for(20 * MiB, PAGE_SIZE) == PAGE_SIZE
    assert page_size_for(50 * MiB, PAGE_SIZE) == PAGE_SIZE
    assert page_size_for(50 * MiB, 8192) == 8192  # a user's choice for a large file stays
    assert page_size_for(200_000, 8192) == 512


def test_sleep_gives_a_small_memory_small_pages_and_keeps_every_byte(tmp_path: Path) -> None:
    path = tmp_path / "m.ltm"
    _record(path)
    assert _pragma(path, "page_size") == PAGE_SIZE
    sleep(path, POLICY, reclaim=False, progress=False)
    before, size_before = _contents(path), path.stat().st_size
    with SQLiteWriter(path, create=False) as w:
        w.reclaim()
    assert _pragma(path, "page_size") == SMALL_PAGE_SIZE
    assert _pragma(path, "journal_mode") == "wal"
    assert _pragma(path, "freelist_count") == 0
    assert not Path(f"{path}-journal").exists()
    assert _contents(path) == before
    assert check_ltm(path, deep=True).ok
    # the same data at 4096-byte pages, for comparison
    big = tmp_path / "big.ltm"
    con, dst = sqlite3.connect(path), sqlite3.connect(big)
    con.backup(dst)
    con.close()
    dst.execute("PRAGMA journal_mode = DELETE")
    dst.execute(f"PRAGMA page_size = {PAGE_SIZE}")
    dst.execute("VACUUM")
    dst.close()
    assert path.stat().st_size < 0.8 * big.stat().st_size
    assert path.stat().st_size < size_before
    # a second sleep keeps the small pages, and a writer writes on in WAL mode
    sleep(path, POLICY, progress=False)
    assert _pragma(path, "page_size") == SMALL_PAGE_SIZE
    with SQLiteWriter(path, create=False) as w:
        assert _pragma(path, "journal_mode") == "wal"
        w.register("Vision/ImageRGB/head_camera/second")
    assert check_ltm(path, deep=True).ok


def test_with_a_reader_open_reclaim_keeps_the_page_size_and_still_vacuums(
        tmp_path: Path) -> None:
    path = tmp_path / "m.ltm"
    _record(path)
    sleep(path, POLICY, reclaim=False, progress=False)
    before = _contents(path)
    with open_ltm(path) as reader:
        entity = reader.entities()[0]
        n = reader.count(entity)
        with SQLiteWriter(path, create=False) as w:
            w.reclaim()  # cannot leave WAL mode while the reader is there: no error
        assert reader.count(entity) == n
    assert _pragma(path, "page_size") == PAGE_SIZE
    assert _pragma(path, "freelist_count") == 0
    assert _contents(path) == before


def test_reclaim_within_max_bytes_counts_the_small_pages(tmp_path: Path) -> None:
    path = tmp_path / "m.ltm"
    _record(path)
    cap = path.stat().st_size + 4096
    with SQLiteWriter(path, create=False, max_bytes=cap) as w:
        w.reclaim()
        pages = w._conn().execute("PRAGMA max_page_count").fetchall()[0][0]
    assert _pragma(path, "page_size") == SMALL_PAGE_SIZE
    assert pages == cap // SMALL_PAGE_SIZE  # the cap in bytes is the same as before


def _die_with_a_hot_journal(path: Path) -> None:
    """What a kill during reclaim's copy-back leaves: the file in rollback-journal mode, some
    pages already overwritten (every image zeroed), the journal holding the old ones."""
    script = textwrap.dedent(f"""
        import os, sqlite3
        con = sqlite3.connect({str(path)!r}, isolation_level=None)
        assert con.execute("PRAGMA journal_mode = DELETE").fetchall()[0][0] == "delete"
        con.execute("PRAGMA cache_size = 1")  # pages reach the file before the commit
        con.execute("BEGIN IMMEDIATE")
        con.execute("UPDATE blobs SET data = zeroblob(length(data))")
        os._exit(9)
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 9, done.stderr
    assert Path(f"{path}-journal").stat().st_size > 0


def test_a_journal_left_by_a_killed_rewrite_is_rolled_back_by_the_next_reader(
        tmp_path: Path) -> None:
    path = tmp_path / "m.ltm"
    _record(path)
    sleep(path, POLICY, progress=False)
    before = _contents(path)
    _die_with_a_hot_journal(path)
    # SQLite alone cannot read it through a read-only connection
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
    with pytest.raises(sqlite3.OperationalError, match="readonly"):
        con.execute("SELECT count(*) FROM blobs").fetchall()
    con.close()
    assert _contents(path) == before  # open_ltm rolled it back
    assert not Path(f"{path}-journal").exists()
    assert check_ltm(path, deep=True).ok
    # a writer opens it in WAL mode again, and copy_ltm copies the recovered file
    _die_with_a_hot_journal(path)
    copy_ltm(path, tmp_path / "copy.ltm")
    assert _contents(tmp_path / "copy.ltm") == before
    with SQLiteWriter(path, create=False):
        assert _pragma(path, "journal_mode") == "wal"
    assert _contents(path) == before


def test_remove_ltm_removes_a_leftover_journal(tmp_path: Path) -> None:
    path = tmp_path / "m.ltm"
    _record(path, 1.0)
    _die_with_a_hot_journal(path)
    remove_ltm(path)
    assert sorted(os.listdir(tmp_path)) == []


@pytest.mark.parametrize("fraction", [0.3, 0.9])
def test_a_process_killed_mid_reclaim_leaves_a_healthy_ltm(tmp_path: Path,
                                                           fraction: float) -> None:
    """Killed inside the page-size rewrite (SQLite's progress handler calls os._exit): the
    LTM opens with every byte, passes the deep check, and reclaims for real afterwards."""
    path = tmp_path / "m.ltm"
    _record(path)
    sleep(path, POLICY, reclaim=False, progress=False)
    before = _contents(path)
    script = textwrap.dedent(f"""
        import os, sqlite3, sys
        from robolethe.store import SQLiteWriter
        path, fraction = {str(path)!r}, {fraction!r}
        def counted(kill_at):
            w = SQLiteWriter(path, create=False)
            conn, steps = w._conn(), [0]
            def step():
                steps[0] += 1
                if kill_at and steps[0] >= kill_at:
                    os._exit(9)
                return 0
            conn.set_progress_handler(step, 10)
            w.reclaim()
            return steps[0]
        if sys.argv[1] == "count":
            print(counted(0))
        else:
            counted(int(sys.argv[2]))
            raise SystemExit("reclaim finished although it should have been killed")
    """)
    copy = tmp_path / "count.ltm"
    copy_ltm(path, copy)
    total = subprocess.run([sys.executable, "-c", script.replace(str(path), str(copy)),
                            "count"], capture_output=True, text=True, timeout=120)
    assert total.returncode == 0, total.stderr
    steps = int(total.stdout.split()[-1])
    assert steps > 10  # the rewrite ran through the handler
    done = subprocess.run([sys.executable, "-c", script, "kill", str(int(steps * fraction))],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 9, done.stderr
    assert _pragma(path, "journal_mode") == "delete"  # killed inside the rewrite
    assert _contents(path) == before
    assert check_ltm(path, deep=True).ok
    with SQLiteWriter(path, create=False) as w:
        assert _pragma(path, "journal_mode") == "wal"
        w.reclaim()
    assert _pragma(path, "page_size") == SMALL_PAGE_SIZE
    assert _contents(path) == before
