"""Issue 28, items 1–3, 8–10: no command destroys what it reads, and one LTM has one writer
by any of its names.

* Every command that writes a file refuses an output that is one of its inputs by any name
  (the same path spelled otherwise, a symbolic link, a hard link, an SQLite companion such as
  ``-wal``) or lies inside an input folder, whatever ``--overwrite`` says. The commands are
  discovered from the click group: a new writing command must be added to ``WRITERS``.
* The writer lock is taken on the resolved file: a second writer through a symbolic link is
  refused, in this process and in another; a hard-linked LTM is refused to writers.
* ``ingest --append`` through a symbolic link appends to the file it points to and keeps the
  link.
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import click
import numpy as np
import pytest
from click.testing import CliRunner

from robolethe import Memory, open_ltm
from robolethe.cli import cli
from robolethe.cli_util import OutputPath
from robolethe.errors import StoreError
from robolethe.io import export
from robolethe.paths import overlap_problem, same_file
from robolethe.store.lock import WriterLockHeld

IMG = "Vision/ImageRGB/head_camera/rgb"
POSE = "RobotState/Localization/tiago/global_pose"
T0 = 1_700_000_000_000_000_000


def make_ltm(path: Path, frames: int = 12, start: int = 0) -> Path:
    """A small LTM recorded with policy none: frames and poses with epoch times."""
    rng = np.random.default_rng(3 + start)
    with Memory(path, policy="none") as mem:
        for i in range(start, start + frames):
            mem.commit(IMG, T0 + i * 33_333_333,
                       {"image": rng.integers(0, 256, (12, 16, 3), dtype=np.uint8)})
            mem.commit(POSE, T0 + i * 33_333_333, {"pose": np.array([0.1 * i, 0.0, 0.0])})
    return path


def digest(folder: Path) -> dict[str, str]:
    """Every file under ``folder`` but SQLite's -shm index (a reader may create one)."""
    return {str(f.relative_to(folder)): hashlib.sha256(f.read_bytes()).hexdigest()
            for f in sorted(folder.rglob("*")) if f.is_file() and not f.is_symlink()
            and not f.name.endswith("-shm")}


def invoke(*args: str | Path) -> click.testing.Result:
    result = CliRunner().invoke(cli, [str(a) for a in args])
    assert result.exception is None or isinstance(result.exception, SystemExit), (
        result.output, result.exc_info)
    return result


def error_line(result: click.testing.Result) -> str:
    """The one ``error:`` line of a failed command (a usage hint line may follow)."""
    try:
        text = result.stderr
    except ValueError:
        text = result.output
    lines = [line for line in text.split("\n") if line.strip()]
    if lines and lines[-1].startswith("usage: "):
        lines = lines[:-1]
    assert result.exit_code == 2, (result.exit_code, result.output)
    assert "Traceback" not in result.output
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    return lines[0]


# --- the case: tune over its input ------------------------------------------------


def test_tune_refuses_to_replace_its_input_even_with_overwrite(tmp_path: Path) -> None:
    ltm = make_ltm(tmp_path / "demo.ltm")
    before = digest(tmp_path)
    line = error_line(invoke("tune", ltm, "--budget", "1%", "-o", ltm, "--overwrite"))
    assert "would replace the input" in line and str(ltm) in line
    assert digest(tmp_path) == before
    with open_ltm(ltm) as store:  # still the LTM, not a policy TOML
        assert store.count(IMG) == 12


# --- every writing command, every name of an input -----------------------------------------

#: A command line per writing command: ``{in}`` is an existing input file, ``{out}`` the
#: output to try. Inputs need only exist (the refusal comes before any reading).
WRITERS: dict[tuple[str, ...], list[str]] = {
    ("tune",): ["tune", "{in}", "--budget", "1%", "-o", "{out}", "--overwrite"],
    ("ingest",): ["ingest", "{in}", "-o", "{out}", "--overwrite"],
    ("export",): ["export", "{in}", "-o", "{out}"],
    ("filter",): ["filter", "{in}", "{out}", "--policy", "none"],
    ("replay",): ["replay", "{in}", "--policy", "none", "-o", "{out}"],
    ("replay", "json"): ["replay", "{in}", "--policy", "none", "-o", "{fresh}", "--json",
                         "{out}"],
    ("fidelity",): ["fidelity", "{in}", "{in}", "--json", "{out}"],
    ("sweep",): ["sweep", "{in}", "--param", "frequency.delta_wait_ms=100", "-o", "{out}"],
    ("preview",): ["preview", "{in}", "-o", "{out}"],
    ("train-encoder",): ["train-encoder", "{in}", "-o", "{out}", "--overwrite"],
    ("serve",): ["serve", "--memory", "m", "--ltm", "{out}", "--policy", "{in}"],
    ("experiment",): ["experiment", "{in}", "--encoder", "{out}"],
    ("evaluate",): ["evaluate", "{in}", "--policy", "none", "-o", "{out}"],
    ("demo",): ["demo", "--policy", "{in}", "-o", "{out}"],
    ("recover",): ["recover", "{in}", "-o", "{out}", "--overwrite"],
    ("record",): ["record", "-o", "{out}", "--map", "{in}", "--duration", "1s", "--discover",
                  "0"],
}

#: Writing commands whose inputs are not files on this machine (they have no output that
#: could be one): why each is left out.
NO_FILE_INPUT = {
    ("simulate",): "generates an episode from a seed; reads no file",
}


def _writing_commands() -> Iterator[tuple[str, ...]]:
    def walk(cmd: click.Command, path: tuple[str, ...]) -> Iterator[tuple[str, ...]]:
        if isinstance(cmd, click.Group):
            for name, sub in cmd.commands.items():
                yield from walk(sub, (*path, name))
        elif any(isinstance(p.type, OutputPath) for p in cmd.params):
            yield path

    yield from walk(cli, ())


def test_every_writing_command_is_covered() -> None:
    covered = {key[:1] if key[0] not in ("fleet",) else key[:2] for key in WRITERS}
    missing = [c for c in _writing_commands()
               if c not in covered and c not in NO_FILE_INPUT and c[:1] not in covered]
    assert not missing, f"add these writing commands to WRITERS: {missing}"


def _names_of(src: Path, tmp: Path) -> dict[str, str]:
    """Other names of the file ``src``: spelled otherwise, linked, its SQLite companions."""
    link = tmp / "link.x"
    link.symlink_to(src)
    hard = tmp / "hard.x"
    os.link(src, hard)
    folder_link = tmp / "folder-link"
    folder_link.symlink_to(src.parent, target_is_directory=True)
    return {
        "the same path": str(src),
        "a relative spelling": os.path.relpath(src),
        "with ./ and ..": str(src.parent / "." / ".." / src.parent.name / src.name),
        "a symbolic link": str(link),
        "a hard link": str(hard),
        "through a linked folder": str(folder_link / src.name),
        "its -wal": f"{src}-wal",
        "its -shm": f"{src}-shm",
        "its -journal": f"{src}-journal",
    }


@pytest.mark.parametrize("key", sorted(WRITERS), ids=lambda k: "-".join(k))
def test_no_writing_command_writes_over_an_input_by_any_name(key: tuple[str, ...],
                                                              tmp_path: Path) -> None:
    data = tmp_path / "data"
    data.mkdir()
    src = make_ltm(data / "in.ltm", frames=3)
    names = _names_of(src, tmp_path)
    before = digest(data)
    for how, out in names.items():
        argv = [a.replace("{in}", str(src)).replace("{out}", out)
                .replace("{fresh}", str(tmp_path / "fresh.ltm")) for a in WRITERS[key]]
        result = invoke(*argv)
        line = error_line(result)
        # an output folder named as a file is refused by its type before the guard
        assert "would replace" in line or "is a file" in line, (how, argv, line)
        assert digest(data) == before, (how, argv)
        assert Path(names["a symbolic link"]).is_symlink()


@pytest.mark.parametrize("key", [("export",), ("preview",), ("experiment",)],
                         ids=lambda k: k[0])
def test_outputs_inside_an_input_folder_are_refused(key: tuple[str, ...],
                                                    tmp_path: Path) -> None:
    episode = tmp_path / "ep"
    episode.mkdir()
    make_ltm(episode / "raw.ltm", frames=3)
    (episode / "episode.json").write_text("{}")
    before = digest(episode)
    for out in (episode / "x.mcap", episode / "sub" / "y.mcap"):
        argv = [a.replace("{in}", str(episode)).replace("{out}", str(out))
                for a in WRITERS[key]]
        line = error_line(invoke(*argv))
        assert "inside the input folder" in line, line
    assert digest(episode) == before


def test_overlap_rules() -> None:
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        a = root / "a.ltm"
        a.write_bytes(b"x")
        (root / "b.ltm").write_bytes(b"y")
        assert same_file(a, root / "." / "a.ltm")
        assert not same_file(a, root / "b.ltm")
        assert overlap_problem(root / "b.ltm", a) is None
        assert overlap_problem(root / "new.ltm", a) is None
        assert overlap_problem(root, a) is not None  # the output folder holds the input
        assert overlap_problem(root / "out", root, inside=False) is None
        assert overlap_problem(root / "out", root) is not None


# --- the writer lock by any name ----------------------------------------------------------


def test_a_second_writer_through_a_symlink_is_refused_in_process(tmp_path: Path) -> None:
    held = make_ltm(tmp_path / "held.ltm", frames=2)
    link = tmp_path / "link.ltm"
    link.symlink_to(held)
    with Memory(held, policy="none"):
        with pytest.raises(WriterLockHeld):
            Memory(link, policy="none")
        relative = Path(os.path.relpath(held))
        with pytest.raises(WriterLockHeld):
            Memory(relative, policy="none")


def test_sleep_through_a_symlink_is_refused_while_a_memory_writes(tmp_path: Path) -> None:
    held = make_ltm(tmp_path / "held.ltm", frames=2)
    link = tmp_path / "link.ltm"
    link.symlink_to(held)
    with Memory(held, policy="none"):
        procs = [subprocess.run([sys.executable, "-m", "robolethe.cli", "sleep", str(link),
                                 "-p", "none"], capture_output=True, text=True, timeout=300)
                 for _ in range(2)]
    for proc in procs:
        assert proc.returncode == 2, proc.stderr
        assert "Traceback" not in proc.stderr
        assert "open for writing" in proc.stderr and proc.stderr.startswith("error: ")


def test_a_hard_linked_ltm_is_refused_to_writers(tmp_path: Path) -> None:
    ltm = make_ltm(tmp_path / "a.ltm", frames=2)
    os.link(ltm, tmp_path / "b.ltm")
    for name in ("a.ltm", "b.ltm"):
        with pytest.raises(StoreError, match="hard links"):
            Memory(tmp_path / name, policy="none")
    with open_ltm(tmp_path / "b.ltm") as store:  # readers are not refused
        assert store.count(IMG) == 2


# --- ingest --append through a link --------------------------------------------------------


@pytest.fixture(scope="module")
def bag(tmp_path_factory: pytest.TempPathFactory) -> Path:
    folder = tmp_path_factory.mktemp("bag")
    episode = folder / "ep"
    episode.mkdir()
    make_ltm(episode / "raw.ltm", frames=6, start=100)
    out = folder / "later.mcap"
    export(episode / "raw.ltm", out)
    return out


def test_ingest_append_through_a_symlink_appends_to_its_target(tmp_path: Path,
                                                               bag: Path) -> None:
    real = make_ltm(tmp_path / "real.ltm", frames=4)
    link = tmp_path / "link.ltm"
    link.symlink_to(real)
    result = invoke("ingest", bag, "-o", link, "--append")
    assert result.exit_code == 0, result.output
    assert link.is_symlink() and link.resolve() == real
    with open_ltm(real) as store:
        assert store.count(IMG) == 4 + 6


def test_ingest_append_and_overwrite_together_are_refused(tmp_path: Path, bag: Path) -> None:
    real = make_ltm(tmp_path / "real.ltm", frames=4)
    before = digest(tmp_path)
    line = error_line(invoke("ingest", bag, "-o", real, "--append", "--overwrite"))
    assert "--append" in line and "--overwrite" in line
    assert digest(tmp_path) == before


# --- one error form everywhere -------------------------------------------------------------

BAD: list[Callable[[Path], list[str]]] = [
    lambda d: ["sleep", str(d / "missing.ltm"), "-p", "none"],
    lambda d: ["info", str(d)],
    lambda d: ["fleet", "query", str(d / "store"), "X", "--before", "nan"],
    lambda d: ["query"],
    lambda d: ["info", "--no-such-option"],
    lambda d: ["no-such-command"],
]


@pytest.mark.parametrize("make_args", BAD)
def test_usage_errors_are_one_error_line_in_a_real_process(make_args: Callable[[Path], list[str]],
                                                           tmp_path: Path) -> None:
    argv = make_args(tmp_path)
    proc = subprocess.run([sys.executable, "-m", "robolethe.cli", *argv], capture_output=True,
                          text=True, timeout=300)
    lines = [line for line in proc.stderr.split("\n") if line.strip()]
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 2, lines
    assert lines[0].startswith("error: ") and lines[1].startswith("usage: robolethe"), lines
    assert lines[1].endswith(" --help")
    assert not any(line.startswith(("Usage:", "Error:", "Try ")) for line in lines)


# --- a topic map's one numeric key -----------------------------------------------------------


@pytest.mark.parametrize("value", ["inf", "nan", "-inf", "1e308", "1" + "0" * 400, "0", "-1",
                                   "1e-12", "true", '"5"'])
def test_a_topic_maps_skew_is_bounded_at_load(value: str) -> None:
    from robolethe.io import MapError, TopicMap

    with pytest.raises(MapError, match="max_skew_s"):
        TopicMap.from_toml(f"max_skew_s = {value}\n", origin="m.toml")


def test_a_topic_maps_skew_in_range_loads() -> None:
    from robolethe.io import TopicMap

    assert TopicMap.from_toml("max_skew_s = 0.05\n", origin="m.toml").max_skew_s == 0.05
