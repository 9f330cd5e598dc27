from __future__ import annotations

import sqlite3

from click.testing import CliRunner

from robolethe import Memory, RoboletheError
from robolethe.cli import cli
from robolethe.offline.sleep import sleep
from robolethe.store.check import check_ltm
from robolethe.testing.synthetic import StreamConfig, generate


def _check_cli(*args: str, code: int) -> str:
    """Run ``robolethe check``; it must exit with ``code`` on its own, not by an exception.

    CliRunner catches every exception and turns it into exit code 1 with no traceback in the
    output, so the exit code alone cannot tell "problems found" from a crash.
    """
    out = CliRunner().invoke(cli, ["check", *args])
    if out.exception is not None and not isinstance(out.exception, SystemExit):
        raise AssertionError(f"`check` crashed: {out.exception!r}") from out.exception
    assert out.exit_code == code, out.output
    return out.output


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
    assert "healthy" in _check_cli(str(path), code=0)


def _unpack_ledger(con: sqlite3.Connection) -> None:
    """Move the packed ledger rows back into the hot table, to damage them with SQL."""
    from robolethe.store import ledger_pack

    for chunk in ledger_pack.chunk_records(con):
        con.executemany("INSERT INTO ledger (id, entity, t, mechanism, score, threshold, kept, "
                        "detail) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                        ledger_pack.decode_chunk(chunk.data, chunk.entity).value_rows())
    con.execute("DELETE FROM ledger_packed")


def test_damage_is_found_and_reported(tmp_path):
    path = _ltm(tmp_path)
    sleep(path, "table1-7", progress=False)
    con = sqlite3.connect(path)
    _unpack_ledger(con)
    sid = con.execute("SELECT id FROM snapshots LIMIT 1").fetchone()[0]
    con.execute("DELETE FROM blobs WHERE snapshot = ?", (sid,))
    con.execute("UPDATE entities SET kept_online = kept_online + 7 WHERE id = 1")
    e, t = con.execute("SELECT entity, t FROM snapshots ORDER BY t DESC LIMIT 1").fetchone()
    con.execute("INSERT INTO ledger (entity, t, mechanism, score, threshold, kept) "
                "VALUES (?, ?, 'similarity', 1.0, 2.0, 0)", (e, t))
    con.execute("DELETE FROM ledger WHERE mechanism = 'decay' AND kept = 1 AND t = "
                "(SELECT max(t) FROM ledger WHERE mechanism = 'decay' AND kept = 1)")
    con.commit()
    con.close()
    problems = "\n".join(check_ltm(path).problems)
    assert "has 0 of its 1 fields" in problems
    assert "counters say" in problems
    assert "forgot it, but it is stored" in problems
    assert "judged by no decay decision" in problems
    output = _check_cli(str(path), code=1)
    assert "PROBLEM: " in output and "has 0 of its 1 fields" in output
    assert output.rstrip().endswith(f"{len(check_ltm(path).problems)} problem(s)")


def test_not_an_ltm_exit_code(tmp_path):
    junk = tmp_path / "junk.ltm"
    junk.write_bytes(b"\x00" * 100)
    assert "not a robolethe LTM" in _check_cli(str(junk), code=2)


def test_truncated_file_is_reported_not_crashed(tmp_path):
    path = _ltm(tmp_path)
    with Memory(path) as mem:
        mem.store.reclaim()
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    # Either verdict will do ("problems found" or "cannot be opened"), as long as the CLI
    # gives the library's verdict; a crash will not.
    try:
        report = check_ltm(path)
    except RoboletheError:
        code = 2
    else:
        assert not report.ok
        code = 1
    output = _check_cli(str(path), code=code)
    assert "Traceback" not in output
    assert ("PROBLEM: " in output) if code == 1 else ("error: " in output)


def test_check_flags_a_size_sample_larger_than_what_was_offered(tmp_path):
    import numpy as np

    path = tmp_path / "s.ltm"
    with Memory(path) as mem:
        for i in range(40):
            mem.commit("RobotState/Proprioception/r/joints", i * 10_000_000,
                       {"q": np.array([i * 0.1, 0.0])})
    assert not check_ltm(path).problems
    con = sqlite3.connect(path)
    con.execute("UPDATE entities SET sampled = offered + 1")
    con.commit()
    con.close()
    assert any("size sample" in p for p in check_ltm(path).problems)
