"""Issue 19, items 5 and 7: each known bad input, through the real command.

Every bad input ends with one ``error: ...`` line on stderr (or click's usage error), exit
status 2, no traceback, and the input files as they were. Most cases run ``python -m
robolethe.cli`` in a subprocess (the command a user types, its own stderr); the ones that
need a monkeypatch run through click's CliRunner.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from click.testing import CliRunner

from robolethe import Memory, MemoryID
from robolethe.cli import cli
from robolethe.errors import InvalidIDError, StoreError

IMG = "Vision/ImageRGB/head_camera/rgb"
POSE = "RobotState/Localization/tiago/global_pose"
LONG = "x" * 300  # longer than any file system's name limit (255 bytes on Linux, macOS)


def run(*args: str | Path, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """``robolethe ARGS`` in a fresh process."""
    return subprocess.run([sys.executable, "-m", "robolethe.cli", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd, timeout=300)


def assert_error(proc: subprocess.CompletedProcess[str], *needles: str,
                 usage: bool = False) -> str:
    """Exit status 2, no traceback, and the error in one ``error:`` line (for a usage error
    followed by a ``usage: robolethe CMD --help`` line); returns the error line."""
    shown = f"exit {proc.returncode}\nstdout: {proc.stdout}\nstderr: {proc.stderr}"
    assert proc.returncode == 2, shown
    assert "Traceback" not in proc.stdout + proc.stderr, shown
    lines = [line for line in proc.stderr.split("\n") if line.strip()]
    if usage:
        # a usage error: its line, then where the usage is explained
        assert len(lines) == 2 and lines[1].startswith("usage: robolethe")
        assert lines[1].endswith(" --help"), shown
        lines = lines[:1]
    assert len(lines) == 1 and lines[0].startswith("error: "), shown
    for needle in needles:
        assert needle in lines[0], shown
    return lines[0]


def digest(*paths: Path) -> dict[str, str]:
    """The bytes of every file under ``paths``, but SQLite's -shm index and -wal log (a
    reader may create empty ones; the LTMs here are checkpointed, their data in the file)."""
    files = [f for p in paths for f in ([p] if p.is_file() else sorted(p.rglob("*")))]
    return {str(f): hashlib.sha256(f.read_bytes()).hexdigest() for f in files
            if f.is_file() and not f.name.endswith(("-shm", "-wal"))}


def stderr_of(result: Any) -> str:
    """A CliRunner result's stderr (click 8.1 mixes it into the output)."""
    try:
        return str(result.stderr)
    except ValueError:
        return str(result.output)


def invoke(*args: str | Path) -> subprocess.CompletedProcess[str]:
    """``robolethe ARGS`` through click's CliRunner, in this process (PyTorch loads once)."""
    argv = list(map(str, args))
    result = CliRunner().invoke(cli, argv)
    assert result.exception is None or isinstance(result.exception, SystemExit), (
        result.output, result.exc_info)
    return subprocess.CompletedProcess(argv, result.exit_code, result.stdout,
                                       stderr_of(result))


@pytest.fixture()
def ltm(tmp_path: Path) -> Path:
    path = tmp_path / "m.ltm"
    with Memory(path, policy="table1-1") as mem:  # frequency 200 ms: every other one kept
        for i in range(30):
            mem.commit(IMG, i * 100_000_000, {"image": np.full((16, 16, 3), i, np.uint8)})
    return path


@pytest.fixture()
def episode(tmp_path: Path) -> Path:
    """An episode folder as the bag exporter reads it (not the simulator's: no objects)."""
    folder = tmp_path / "ep"
    folder.mkdir()
    with Memory(folder / "raw.ltm", policy="none") as mem:
        for i in range(8):
            mem.commit(IMG, i * 33_333_333, {"image": np.full((16, 16, 3), 20 * i, np.uint8)})
            mem.commit(POSE, i * 33_333_333, {"pose": np.array([0.1 * i, 0.0, 0.3])})
    (folder / "episode.json").write_text(json.dumps({"seed": 1, "joint_names": []}))
    return folder


@pytest.fixture()
def bag(episode: Path, tmp_path: Path) -> Path:
    from robolethe.io import export

    out = tmp_path / "ep.mcap"
    export(episode, out)
    return out


@pytest.fixture()
def latin1(tmp_path: Path) -> Path:
    """A TOML file that is not UTF-8 (Latin-1 é)."""
    path = tmp_path / "latin1.toml"
    path.write_bytes('name = "caf\xe9"\n'.encode("latin-1"))
    return path


# --- times that overflow: query, ledger, sleep --now --------------------------------------


@pytest.mark.parametrize("time", ["1e400s", "99999999999999999999", "9223372036854775808",
                                  "-5", "-1s", "1e18s", "9" * 5000])
def test_times_out_of_range_are_refused(ltm: Path, time: str) -> None:
    before = digest(ltm)
    for args in (["query", ltm, IMG, "--at", time], ["query", ltm, IMG, "--before", time],
                 ["query", ltm, IMG, "--range", "0", time], ["ledger", ltm, "--at", time],
                 ["sleep", ltm, "-p", "table1-6", "-q", "--now", time]):
        line = assert_error(invoke(*args), usage=True)
        assert "negative" in line if time.startswith("-") else "below 2**63 ns" in line
    assert digest(ltm) == before


def test_time_overflow_in_a_real_process(ltm: Path) -> None:
    before = digest(ltm)
    assert_error(run("query", ltm, IMG, "--at", "1e400s"), "below 2**63 ns", usage=True)
    assert_error(run("sleep", ltm, "-p", "table1-6", "--now", "99999999999999999999"),
                 "below 2**63 ns", usage=True)
    assert digest(ltm) == before


def test_the_largest_time_is_accepted(ltm: Path) -> None:
    proc = run("query", ltm, IMG, "--at", str(2**63 - 1), "--no-data")
    assert proc.returncode == 0 and "@2800000000" in proc.stdout, proc.stderr
    assert run("ledger", ltm, "--at", str(2**63 - 1)).returncode == 0


# --- snapshot IDs: ASCII digits only; ENTITY@T honoured; --limit --------------------------


def test_snapshot_id_with_non_ascii_digits_is_refused(ltm: Path) -> None:
    with pytest.raises(InvalidIDError):
        MemoryID.parse(f"{IMG}@١٢٣")  # Arabic-Indic digits: str.isdigit() says yes
    with pytest.raises(InvalidIDError):
        MemoryID.parse(f"{IMG}@１２３")  # fullwidth
    assert MemoryID.parse(f"{IMG}@123").time_ns == 123
    assert_error(run("query", ltm, f"{IMG}@١٢٣"), "invalid snapshot time")
    assert_error(run("ledger", ltm, "--entity", f"{IMG}@١٢٣"), "invalid snapshot time")


def test_query_honours_a_snapshot_id_as_at(ltm: Path) -> None:
    def times(*args: str | Path) -> list[int]:
        proc = run("query", ltm, *args, "--json", "--no-data")
        assert proc.returncode == 0, proc.stderr
        return [json.loads(line)["time_ns"] for line in proc.stdout.splitlines()]

    assert times(f"{IMG}@1150000000") == times(IMG, "--at", "1.15s") == [1_200_000_000]
    assert times(f"{IMG}@0") == [0]
    assert_error(run("query", ltm, f"{IMG}@100", "--at", "5"), "names a snapshot time")
    assert_error(run("query", ltm, f"{IMG}@99999999999999999999"), "below 2**63 ns")


def test_ledger_honours_a_snapshot_id_as_at(ltm: Path) -> None:
    proc = run("ledger", ltm, "--entity", f"{IMG}@100000000")
    assert proc.returncode == 0 and proc.stdout.count("\n") == 1, proc.stderr
    assert f"{IMG}@100000000" in proc.stdout and "FORGOTTEN" in proc.stdout


@pytest.mark.parametrize("limit", ["-1", "0"])
def test_limit_below_one_is_refused(ltm: Path, limit: str) -> None:
    assert_error(run("query", ltm, IMG, "--range", "0", "1s", "--limit", limit),
                 "--limit", usage=True)
    assert_error(run("ledger", ltm, "--limit", limit), "--limit", usage=True)


def test_a_range_that_ends_before_it_starts_is_refused(ltm: Path) -> None:
    assert_error(run("query", ltm, IMG, "--range", "1s", "0"), "the start is after the end")


# --- files that are not UTF-8: policies, topic maps -----------------------------------------


def test_policy_file_not_utf8(ltm: Path, latin1: Path, bag: Path, tmp_path: Path) -> None:
    before = digest(ltm, bag, latin1)
    assert_error(run("policy", "show", latin1), "not UTF-8")
    assert_error(run("sleep", ltm, "-p", latin1, "-q"), "not UTF-8")
    assert_error(run("ingest", bag, "-o", tmp_path / "o.ltm", "-p", latin1), "not UTF-8")
    assert_error(run("filter", bag, tmp_path / "o.mcap", "-p", latin1), "not UTF-8")
    assert digest(ltm, bag, latin1) == before
    assert not (tmp_path / "o.ltm").exists() and not (tmp_path / "o.mcap").exists()


def test_topic_map_not_utf8(bag: Path, latin1: Path, tmp_path: Path) -> None:
    before = digest(bag, latin1)
    assert_error(run("ingest", bag, "-o", tmp_path / "o.ltm", "--map", latin1), "not UTF-8")
    assert_error(run("ingest", bag, "-o", tmp_path / "o.ltm", "--map", latin1, "--dry-run"),
                 "not UTF-8")
    assert_error(run("filter", bag, tmp_path / "o.mcap", "-p", "table1-2", "--map", latin1),
                 "not UTF-8")
    assert digest(bag, latin1) == before


# --- output names too long for the file system (ENAMETOOLONG) ------------------------------


def test_output_names_too_long(tmp_path: Path, ltm: Path, episode: Path, bag: Path) -> None:
    before = digest(tmp_path)
    calls = {
        "simulate": ["simulate", "-d", "1", "-o", LONG],
        "simulate (nested)": ["simulate", "-d", "1", "-o", f"out/{LONG}"],
        "ingest": ["ingest", bag, "-o", f"{LONG}.ltm"],
        "export": ["export", episode, "-o", f"{LONG}.mcap"],
        "filter": ["filter", bag, f"{LONG}.mcap", "-p", "table1-2"],
        "train-encoder": ["train-encoder", episode, "-o", LONG],
        "experiment -o": ["experiment", episode, "-o", LONG, "--rows", "4"],
        "experiment --encoder": ["experiment", episode, "--encoder", LONG, "--rows", "4"],
        "demo": ["demo", "--synthetic", "-o", LONG, "--duration", "1"],
        "preview": ["preview", episode, "-o", f"{LONG}.png"],
        "serve": ["serve", "--memory", "Vision", "--ltm", f"{LONG}.ltm"],
    }
    for command, args in calls.items():
        line = assert_error(run(*args, cwd=tmp_path), "File name too long", usage=True)
        assert "at most" in line, command
    # a name that fits alone, but not with the suffix the command adds (OUT.ledger.csv)
    assert_error(run("filter", bag, "y" * 250 + ".mcap", "-p", "table1-2", cwd=tmp_path),
                 "File name too long", "adds up to", usage=True)
    assert digest(tmp_path) == before  # nothing written, nothing changed


def test_any_os_error_is_one_line(tmp_path: Path) -> None:
    """What the system refuses that no command checks first (here an input name too long
    to open) ends in one line too, not a traceback."""
    assert_error(run("info", LONG, cwd=tmp_path), "File name too long")
    assert_error(run("check", LONG + ".ltm", cwd=tmp_path), "File name too long")


# --- experiment, detector-check, demo, train-encoder arguments ------------------------------


@pytest.mark.slow
def test_experiment_one_row_alone_on_a_fresh_output_folder(tmp_path: Path) -> None:
    """Row 4 (decay only) has no online filter, so nothing made the episode's work folder
    before its first sleep copy: 'cannot create the writer lock ... No such file'."""
    from robolethe.encoders.episodes import train_on_episodes
    from robolethe.encoders.wae import WAEConfig
    from robolethe.sim import simulate

    episode = simulate(2.0, 3, 8, tmp_path / "ep", resolution=(32, 24), progress=False,
                       workers=1, contact_sheet=False)
    encoder = tmp_path / "wae.model"  # row 4 encodes nothing: an untrained encoder does
    train_on_episodes([episode], WAEConfig(image_size=8, latent_dim=2, steps=0, max_frames=4,
                                           batch_size=2)).save(encoder)
    before = digest(episode)
    out = tmp_path / "fresh" / "report"
    proc = run("experiment", episode, "--rows", "4", "-o", out, "--encoder", encoder, "-q")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "row  4" in proc.stdout and (out / "report.md").is_file()
    assert json.loads((out / "results.json").read_text())
    for name in ("raw.ltm", "episode.json", "ground_truth.npz"):  # (a detection cache is added)
        key = str(episode / name)
        assert digest(episode)[key] == before[key]


@pytest.mark.parametrize("rows", ["abc", "0", "17", "16-1", "1-99999999999", "٤", "", ",",
                                  "1-", "-3"])
def test_experiment_bad_rows(tmp_path: Path, rows: str) -> None:
    """Refused before the reference episodes would be rendered into ./data/episodes."""
    with contextlib.chdir(tmp_path):
        assert_error(invoke("experiment", "--rows", rows, "-o", tmp_path / "out"),
                     "--rows", "between 1 and 16")
    assert list(tmp_path.iterdir()) == []  # no reference episode rendered, no output made


def test_experiment_and_detector_check_refuse_folders_that_are_not_simulator_episodes(
        tmp_path: Path, episode: Path) -> None:
    before = digest(episode)
    assert_error(run("experiment", episode, "-o", tmp_path / "out"),
                 "is not one `robolethe simulate` writes")
    assert_error(run("detector-check", episode), "is not one `robolethe simulate` writes")
    assert_error(run("preview", episode), "is not the simulator's")
    assert digest(episode) == before
    assert not (tmp_path / "out").exists()


def test_detector_check_every_zero(episode: Path) -> None:
    assert_error(run("detector-check", episode, "--every", "0"), "--every", usage=True)
    assert_error(run("detector-check", episode, "--every", "-3"), "--every", usage=True)


@pytest.mark.parametrize("duration", ["0", "-1", "nan", "inf", "1e400", "86401"])
def test_demo_bad_duration(tmp_path: Path, duration: str) -> None:
    out = tmp_path / "demo"
    assert_error(invoke("demo", "--synthetic", "--duration", duration, "-o", out),
                 "--duration", usage=True)
    assert_error(invoke("demo", "--duration", duration, "-o", out), "--duration", usage=True)
    assert not out.exists()


def test_demo_bad_policy_fails_before_any_work(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    assert_error(run("demo", "--policy", "nope", "-o", out), "unknown policy")
    assert_error(run("demo", "--synthetic", "--policy", "nope", "-o", out), "unknown policy")
    assert not out.exists()


def test_demo_synthetic_short_duration_runs(tmp_path: Path) -> None:
    proc = run("demo", "--synthetic", "--duration", "0.2", "-o", tmp_path / "d")
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("size", ["100000", "0", "7", "-8", "abc"])
def test_train_encoder_image_size_out_of_range(episode: Path, tmp_path: Path,
                                                size: str) -> None:
    assert_error(invoke("train-encoder", episode, "-o", tmp_path / "m.model", "--image-size",
                        size), "--image-size", usage=True)
    assert not (tmp_path / "m.model").exists()


def test_train_encoder_refuses_frames_that_do_not_fit_in_memory(
        episode: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import psutil

    class Tiny:
        available = 1024

    monkeypatch.setattr(psutil, "virtual_memory", lambda: Tiny())
    out = tmp_path / "m.model"
    result = CliRunner().invoke(cli, ["train-encoder", str(episode), "-o", str(out), "-q",
                                      "--image-size", "1024"])
    assert result.exit_code == 2 and isinstance(result.exception, SystemExit), result.output
    assert "GiB of memory" in result.output and "Traceback" not in result.output
    assert not out.exists()


# --- train-encoder: never over its input, --overwrite like the other commands --------------


def _train(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return invoke("train-encoder", *args, "--steps", "0", "--max-frames", "4", "--batch-size",
                  "2", "--image-size", "8", "--latent-dim", "2", "-q", "--threads", "1")


def test_train_encoder_refuses_to_write_over_an_input(episode: Path, ltm: Path) -> None:
    raw = episode / "raw.ltm"
    before = digest(episode, ltm)
    assert_error(_train(ltm, "-o", ltm, "--entity", "Vision/ImageRGB/head_camera/rgb"),
                 "would replace the input")
    assert_error(_train(ltm, "-o", ltm, "--overwrite"), "would replace the input")
    assert_error(_train(episode, "-o", raw, "--overwrite"), "inside the input folder")
    assert_error(_train(episode, ltm, "-o", f"{raw}-wal", "--overwrite"),
                 "inside the input folder")
    assert digest(episode, ltm) == before


def test_train_encoder_needs_overwrite_for_an_existing_model(episode: Path,
                                                              tmp_path: Path) -> None:
    from robolethe.encoders.wae import TrainedEncoder

    model = tmp_path / "m.model"
    proc = _train(episode, "-o", model)
    assert proc.returncode == 0, proc.stderr
    first = model.read_bytes()
    model.write_bytes(b"someone else's file")
    assert_error(_train(episode, "-o", model), "exists already", "--overwrite")
    assert model.read_bytes() == b"someone else's file"
    proc = _train(episode, "-o", model, "--overwrite")
    assert proc.returncode == 0, proc.stderr
    assert TrainedEncoder.load(model).content_hash == TrainedEncoder.from_bytes(first).content_hash


# --- sleep: VACUUM fails at the end -----------------------------------------------------------


def test_sleep_reclaim_failure_says_the_forgetting_is_committed(
        ltm: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from robolethe.store.writer import SQLiteWriter

    def full_disk(self: SQLiteWriter) -> None:
        raise StoreError(f"{self.path}: the forgetting is committed, but the space could not "
                         "be reclaimed (VACUUM failed: database or disk is full)")

    monkeypatch.setattr(SQLiteWriter, "reclaim", full_disk)
    result = CliRunner().invoke(cli, ["sleep", str(ltm), "-p", "table1-6", "-q"])
    assert result.exit_code == 2 and isinstance(result.exception, SystemExit), result.output
    assert "Traceback" not in result.output
    err = [line for line in stderr_of(result).split("\n") if line.strip()]
    assert len(err) == 1 and err[0].startswith("error: "), result.output
    assert "the forgetting is committed, but the space could not be reclaimed" in err[0]
    assert "database or disk is full" in err[0]
    # with --no-reclaim nothing is vacuumed, so nothing fails
    result = CliRunner().invoke(cli, ["sleep", str(ltm), "-p", "table1-6", "-q",
                                      "--no-reclaim"])
    assert result.exit_code == 0, result.output
