from __future__ import annotations

import sqlite3

from click.testing import CliRunner

from robolethe import Memory
from robolethe.cli import cli
from robolethe.sleep import sleep
from robolethe.store.check import check_ltm
from robolethe.synthetic import StreamConfig, generate


def _ltm(tmp_path):
    path = tmp_path / "m.ltm"
    with Memory(path, policy="table1-6", capacity=5) as mem:
        for e, t, f in generate(StreamConfig(duration_s=4, seed=5)):
            mem.commit(e, t, f)
    return path


def test_healthy_after_consolidation_and_sleep(tmp_path):
    path = _ltm(tmp_path)
    assert check_ltm(path, deep=True).ok
    sleep(path, "table1-7", progress=False)
    report = check_ltm(path, deep=True)
    assert report.ok, report.problems
    assert report.stats["snapshots"] > 0
    out = CliRunner().invoke(cli, ["check", str(path)])
    assert out.exit_code == 0 and "healthy" in out.output


def test_damage_is_found_and_reported(tmp_path):
    path = _ltm(tmp_path)
    sleep(path, "table1-7", progress=False)
    con = sqlite3.connect(path)
    sid = con.execute("SELECT id FROM snapshots LIMIT 1").fetchone()[0]
    con.execute("DELETE FROM blobs WHERE snapshot = ?", (sid,))
    con.execute("UPDATE entities SET kept_online = kept_online + 7 WHERE id = 1")
    e, t = con.execute("SELECT entity, t FROM snapshots ORDER BY t DESC LIMIT 1").fetchone()
    con.execute("INSERT INTO ledger VALUES (?, ?, 'similarity', 1.0, 2.0, 0)", (e, t))
    con.execute("DELETE FROM ledger WHERE mechanism = 'decay' AND kept = 1 AND t = "
                "(SELECT max(t) FROM ledger WHERE mechanism = 'decay' AND kept = 1)")
    con.commit()
    con.close()
    problems = "\n".join(check_ltm(path).problems)
    assert "has 0 of its 1 fields" in problems
    assert "counters say" in problems
    assert "forgot it, but it is stored" in problems
    assert "judged by no decay decision" in problems
    out = CliRunner().invoke(cli, ["check", str(path)])
    assert out.exit_code == 1 and "PROBLEM" in out.output


def test_not_an_ltm_exit_code(tmp_path):
    junk = tmp_path / "junk.ltm"
    junk.write_bytes(b"\x00" * 100)
    out = CliRunner().invoke(cli, ["check", str(junk)])
    assert out.exit_code == 2 and "not a robolethe LTM" in out.output


def test_truncated_file_is_reported_not_crashed(tmp_path):
    path = _ltm(tmp_path)
    with Memory(path) as mem:
        mem.store.reclaim()
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    out = CliRunner().invoke(cli, ["check", str(path)])
    assert out.exit_code in (1, 2) and "Traceback" not in out.output
