"""Damaged LTMs: every page zeroed and single bytes flipped through a small LTM, then every
command that reads an LTM run on it. None may end in a traceback; an error is one ``error:``
line naming the file; ``check`` reports the damage with what is still readable and how to
salvage it; ``recover`` copies what is readable into a healthy LTM, snapshot for snapshot
the same as the original."""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner, Result

from robolethe import Memory, NotAnLTMError, open_ltm
from robolethe.cli import cli
from robolethe.errors import DamagedLTMError
from robolethe.store.check import check_ltm
from robolethe.store.recover import recover_ltm
from robolethe.store.salvage import survey
from robolethe.testing.synthetic import synthetic_frames

IMAGE = "Vision/RGB/cam/rgb"
POSE = "Robot/State/base/pose"
T0 = 1_700_000_000_000_000_000  # epoch nanoseconds, as a real recording has


@pytest.fixture(scope="module")
def good(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A 40-frame LTM (images and poses, half kept online) and a bag exported from it."""
    folder = tmp_path_factory.mktemp("damaged")
    path = folder / "good.ltm"
    with Memory(path, policy="table1-1") as mem:
        for i, frame in enumerate(synthetic_frames(40, 48, 64, seed=1)):
            t = T0 + i * 100_000_000
            mem.commit(IMAGE, t, {"image": frame})
            mem.commit(POSE, t, {"q": np.array([i * 0.1, 0.0, 0.0])})
    bag = folder / "good.mcap"
    done = CliRunner().invoke(cli, ["export", str(path), "-o", str(bag)])
    assert done.exit_code == 0, done.output
    return path, bag


def _page_size(data: bytes) -> int:
    size = int.from_bytes(data[16:18], "big")
    return 65536 if size == 1 else size


def damaged_copies(data: bytes) -> Iterator[tuple[str, bytes]]:
    """Every page zeroed in turn, then one byte flipped every 2,531 bytes."""
    page = _page_size(data)
    for n in range(len(data) // page):
        out = bytearray(data)
        out[n * page:(n + 1) * page] = bytes(page)
        yield f"page {n} zeroed", bytes(out)
    for offset in range(7, len(data), 2531):
        out = bytearray(data)
        out[offset] ^= 0xFF
        yield f"byte {offset} flipped", bytes(out)


#: Commands that read an LTM (X: the damaged file; OUT: an output beside it), and whether
#: they only read it (its bytes must stay as they were).
COMMANDS: dict[str, tuple[list[str], bool]] = {
    "info": (["info", "X"], True),
    "check": (["check", "X"], True),
    "check --deep": (["check", "--deep", "X"], True),
    "query": (["query", "X", IMAGE], True),
    "ledger": (["ledger", "X"], True),
    "export": (["export", "X", "-o", "OUT.mcap"], True),
    "recover": (["recover", "X", "-o", "OUT.ltm"], True),
    "fidelity original": (["fidelity", "X", "GOOD"], True),
    "fidelity kept": (["fidelity", "GOOD", "X"], True),
    "replay": (["replay", "X", "-o", "OUT.ltm", "-p", "table1-1"], True),
    "publish": (["publish", "X", "--store", "file://OUT-store", "--robot", "r1"], True),
    "sleep": (["sleep", "X", "-p", "budget-1pct"], False),
    "ingest --append": (["ingest", "BAG", "-o", "X", "--append"], False),
}


def _shown_lines(result: Result) -> list[str]:
    """What a terminal would show: the text after each line's last carriage return (a
    progress bar rewrites its line), progress bars themselves left out."""
    lines = [line.rsplit("\r", 1)[-1] for line in result.output.split("\n")]
    return [line for line in lines if line.strip() and "|" not in line
            and not line.startswith("libpng")]


#: commands whose run over every damaged copy is among the suite's slowest
SLOW_COMMANDS = {"ingest --append"}


@pytest.mark.parametrize("name", [pytest.param(n, marks=pytest.mark.slow) if n in SLOW_COMMANDS
                                  else n for n in COMMANDS])
def test_no_command_ends_in_a_traceback_on_a_damaged_ltm(good: tuple[Path, Path],
                                                         name: str) -> None:
    path, bag = good
    argv, read_only = COMMANDS[name]
    runner = CliRunner()
    codes: dict[int, int] = {}
    for what, data in damaged_copies(path.read_bytes()):
        with tempfile.TemporaryDirectory(prefix="robolethe-damaged-") as folder:
            x = Path(folder) / "x.ltm"
            x.write_bytes(data)
            args = [a.replace("X", str(x)).replace("OUT", str(Path(folder) / "out"))
                    .replace("GOOD", str(path)).replace("BAG", str(bag)) for a in argv]
            result = runner.invoke(cli, args)
            shown = f"{what}: robolethe {' '.join(args)}\n{result.output}"
            assert result.exception is None or isinstance(result.exception, SystemExit), (
                shown, result.exc_info)
            assert "Traceback" not in result.output, shown
            codes[result.exit_code] = codes.get(result.exit_code, 0) + 1
            allowed = {0, 1, 2} if name.startswith("check") else {0, 2}
            assert result.exit_code in allowed, shown
            if result.exit_code == 2:
                last = _shown_lines(result)[-1]
                assert last.startswith("error: "), shown
                assert "x.ltm" in last, shown  # names the file
            if read_only:
                assert x.read_bytes() == data, f"{shown}\nchanged its input"
            if name.startswith("check") and result.exit_code == 1:
                lines = _shown_lines(result)
                assert lines[-1].endswith("(damaged)") or "PROBLEM" in result.output, shown
                assert any(line.startswith("readable: ") for line in lines), shown
                salvage = [line for line in lines if line.startswith("to salvage it: ")]
                assert salvage == [f"to salvage it: robolethe recover {x} -o NEW.ltm"] or any(
                    line.startswith("readable: nothing") for line in lines), shown
    # the damage was found: a shallow check sees damaged pages and rows; a deep one also
    # every image whose bytes changed (most of the file), a free page or a slack byte none
    if name == "check":
        assert codes.get(1, 0) > 20, codes
    if name == "check --deep":
        assert codes.get(1, 0) > 30, codes


def test_check_reports_what_is_readable_and_recover_copies_it_exactly(
        good: tuple[Path, Path], tmp_path: Path) -> None:
    path, _ = good
    data = path.read_bytes()
    with open_ltm(path) as ltm:
        original = {e: {s.time_ns: s for s in ltm.range(e, 0, 2**63 - 1)}
                    for e in (IMAGE, POSE)}
    page = _page_size(data)
    recovered_some = 0
    for n in range(1, len(data) // page):
        bad = tmp_path / f"page{n}.ltm"
        out = bytearray(data)
        out[n * page:(n + 1) * page] = bytes(page)
        bad.write_bytes(bytes(out))
        report = check_ltm(bad, deep=True)
        if report.ok:
            continue
        assert report.damaged, report.problems
        try:
            salvage = recover_ltm(bad, tmp_path / f"saved{n}.ltm")
        except DamagedLTMError as err:  # the table of tables itself is gone
            assert "beyond recovery" in str(err) and str(bad) in str(err)
            assert report.readable[0].startswith("nothing")
            continue
        assert report.salvage is not None and str(bad) in report.salvage
        assert survey(bad, decode=True).snapshots == salvage.snapshots
        assert salvage.output_problems == []
        assert check_ltm(tmp_path / f"saved{n}.ltm", deep=True).ok
        with open_ltm(tmp_path / f"saved{n}.ltm") as saved:
            for entity, snaps in original.items():
                if not saved.has_entity(entity):
                    continue
                got = saved.range(entity, 0, 2**63 - 1)
                assert len(got) == salvage.entities[entity].recovered
                for snap in got:
                    want = snaps[snap.time_ns]
                    assert want.fields is not None and snap.fields is not None
                    for field, value in want.fields.items():
                        np.testing.assert_array_equal(snap.fields[field], value)
                recovered_some += len(got)
    assert recovered_some > 0


def test_a_flipped_text_byte_is_damage_named_in_python(good: tuple[Path, Path],
                                                       tmp_path: Path) -> None:
    """The issue's case: a changed byte inside a stored text value (a codec name), which
    SQLite's integrity check does not see, and Python's sqlite3 fails to decode."""
    path, _ = good
    data = bytearray(path.read_bytes())
    at = data.find(b"png")
    assert at > 0
    data[at] = 0xFF  # "png" is no longer UTF-8
    bad = tmp_path / "text.ltm"
    bad.write_bytes(bytes(data))
    with open_ltm(bad) as ltm, pytest.raises(DamagedLTMError) as caught:
        ltm.range(IMAGE, 0, 2**63 - 1)
    assert caught.value.path == str(bad)
    assert f"robolethe recover {bad} -o NEW" in str(caught.value)
    report = check_ltm(bad)
    assert report.damaged and not report.ok
    assert any("snapshots readable" in line for line in report.readable)


def test_a_file_that_is_no_ltm_stays_not_an_ltm(tmp_path: Path) -> None:
    junk = tmp_path / "junk.ltm"
    junk.write_bytes(b"not sqlite at all" * 300)
    with pytest.raises(NotAnLTMError):
        check_ltm(junk)
    with pytest.raises(NotAnLTMError):
        recover_ltm(junk, tmp_path / "out.ltm")
    assert not (tmp_path / "out.ltm").exists()
    result = CliRunner().invoke(cli, ["check", str(junk)])
    assert result.exit_code == 2 and isinstance(result.exception, SystemExit)
    assert "not a robolethe LTM" in result.output


def test_recover_never_writes_over_its_input(good: tuple[Path, Path], tmp_path: Path) -> None:
    path, _ = good
    copy = tmp_path / "in.ltm"
    copy.write_bytes(path.read_bytes())
    link = tmp_path / "link.ltm"
    link.symlink_to(copy)
    before = copy.read_bytes()
    for target in (copy, link):
        result = CliRunner().invoke(cli, ["recover", str(copy), "-o", str(target),
                                          "--overwrite"])
        assert result.exit_code == 2 and isinstance(result.exception, SystemExit)
        assert "input" in result.output
    assert copy.read_bytes() == before
