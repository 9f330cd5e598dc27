"""Every command of ``robolethe``, fuzzed with bad arguments (issue 19).

The commands are discovered from the click group, so a new command or subcommand is fuzzed
without touching this file. For each one, hypothesis builds command lines from the command's
own parameters: each value is drawn by the parameter's type (paths, times, numbers, choices,
IDs, policies, rows) from tables of bad and borderline values, optional parameters are left
out or given, and an unknown option or a stray argument is sometimes added. Every run happens
in a fresh folder holding a fresh copy of the same files (an LTM, a bag, an episode-like
folder, empty, junk and non-UTF-8 files, an empty folder), and must:

* end with exit status 0 or 2 (1 where a command documents it: ``query`` finding nothing,
  ``check`` finding problems); a failure says so in one stderr line (``error: ...``),
  which a usage error follows with ``usage: robolethe CMD --help``;
* let no exception but ``SystemExit`` escape, and print no traceback;
* leave every file it was given byte-identical (a failed run: every file in the folder;
  ``sleep``, which forgets in its LTM on purpose, only when it fails).

Long jobs are never started: the parameters that would start one are drawn only from values
that fail validation first (``GUARDS`` below, each with its reason), so every example ends in
milliseconds to a second. ``ROBOLETHE_TOKEN`` is unset and ``--token-file`` never names a
usable token, so ``serve`` never serves. Strings hold no NUL: a real command line cannot.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import click
import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from robolethe import Memory
from robolethe.cli import cli
from robolethe.cli_util import OutputPath, TimeParam

IMG = "Vision/ImageRGB/head_camera/rgb"
POSE = "RobotState/Localization/tiago/global_pose"

# --- the files every run gets (relative to its folder) -----------------------------------

LTM = "valid.ltm"
BAG = "valid.mcap"
EPISODE = "episode"  # raw.ltm + an episode.json that is not the simulator's
EMPTY = "empty"
JUNK = "junk.bin"
JUNK_LTM = "junk.ltm"
JUNK_BAG = "junk.bag"
NON_UTF8 = "latin1.toml"
BAD_TOML = "bad.toml"
GOOD_POLICY = "policy.toml"
SHORT_TOKEN = "short.token"
FOLDER = "folder"
JUNK_EPISODE = "junk-episode"  # junk raw.ltm, truncated episode.json, junk ground truth
MISSING = "missing.ltm"
LONG = "x" * 300

INPUT_PATHS = [LTM, BAG, EPISODE, EMPTY, JUNK, JUNK_LTM, JUNK_BAG, NON_UTF8, BAD_TOML,
               GOOD_POLICY, SHORT_TOKEN, FOLDER, JUNK_EPISODE, MISSING, f"{FOLDER}/{MISSING}",
               f"{MISSING}/x", LONG, "", ".", f"{EPISODE}/raw.ltm"]
OUTPUT_PATHS = ["out.ltm", "out.mcap", "out.bag", "out.db3", "out-folder", "out.model",
                f"{FOLDER}/out", f"{MISSING}/out", LONG, LONG + ".mcap", f"{LONG}/x", "",
                LTM, BAG, EPISODE, FOLDER, JUNK, EMPTY]
#: What the files in the folder are; strings of these never start a long job by themselves.
BAD_PATHS = [p for p in INPUT_PATHS if p not in (LTM, BAG, EPISODE, GOOD_POLICY, ".",
                                                 f"{EPISODE}/raw.ltm")]

TIMES = ["1e400s", "99999999999999999999", "9223372036854775807", "9223372036854775808",
         "-5", "-1s", "nan", "inf", "abc", "", "1.5", "12.5s", "0", "1e18s", "2min", "+3s",
         "1e-400s", "9" * 5000, "1 s", "100ms"]
INTS = ["-1", "0", "1", "2", "3", "abc", "nan", "1e3", "3.5", "", "99999999999999999999",
        "100000", "-99999999999999999999", "٣"]
FLOATS = ["-1", "0", "0.0", "1e-300", "0.5", "2", "nan", "inf", "-inf", "1e400", "abc", "",
          "100000", "1e308"]
IDS = [IMG, IMG + "@0", IMG + "@١٢٣", IMG + "@99999999999999999999", IMG + "@-1",
       IMG + "@abc", "Vision", "Vision/ImageRGB", "Vision//x", "a/b/c/d/e", "", "@", "nope",
       "Vision/ImageRGB/cam/rgb", POSE, "bad id", "Vision/ImageRGB/head_camera/rgb@",
       "ünïcode/x/y/z", "Vision"]
POLICIES = ["table1-1", "table1-6", "table1-16", "none", "nope", "table1-99", "", EMPTY, JUNK,
            NON_UTF8, BAD_TOML, GOOD_POLICY, FOLDER, MISSING, "missing.toml", LONG + ".toml"]
BAD_POLICIES = [p for p in POLICIES if p not in ("table1-1", "table1-6", "table1-16", "none",
                                                 GOOD_POLICY)]
ROWS = ["abc", "4", "0", "17", "1-16", "16-1", "1,,2", "-", "1-", "-3", "99999999999999999999",
        "1-99999999999", "٤", "", ",", "2,6,16", "1 - 3"]
RESOLUTIONS = ["320x240", "0x0", "-1x5", "abc", "99999x99999", "16×16", "1x2x3", ""]
BAD_DURATIONS = ["0", "-1", "nan", "inf", "-inf", "1e400", "abc", "", "86401", "1e308"]
TEXT = st.text(st.characters(exclude_characters="\x00", exclude_categories=["Cs"]),
               max_size=12)

#: Commands whose successful run changes a file given as input, on purpose.
CHANGES_INPUT = {("sleep",)}
#: Exit status 1 is a documented result (not an error) of these.
EXIT_1 = {("query",): "no snapshot matches", ("check",): "problems found",
          ("last-seen",): "no kept frame names it"}

#: Parameters drawn only from values that fail validation, so that no long job starts: for
#: each command, alternatives (one is chosen per run), each naming parameters that are then
#: always given, and given a bad value.
BAD_TOKENS = [EMPTY, JUNK, SHORT_TOKEN, NON_UTF8, FOLDER, MISSING, LONG, ""]
GUARDS: dict[tuple[str, ...], list[dict[str, st.SearchStrategy[Any]]]] = {
    # a valid --duration renders an episode with pybullet (minutes)
    ("simulate",): [{"duration": st.sampled_from(BAD_DURATIONS)}],
    # valid episodes (or none: the reference episodes are rendered) run the experiment; the
    # folder holds no episode `robolethe simulate` wrote, so any given ones fail the check
    ("experiment",): [{"episodes": st.lists(st.sampled_from(
        [EPISODE, JUNK_EPISODE, FOLDER, MISSING, f"{EPISODE}/x", LTM, "", LONG]),
        min_size=1, max_size=3)}],
    # the episode-like folder and the LTM hold frames: training would start (minutes)
    ("train-encoder",): [
        {"episodes": st.lists(st.sampled_from(BAD_PATHS), min_size=1, max_size=3)},
        {"image_size": st.sampled_from(["0", "7", "1025", "100000", "-8", "abc", "nan", ""])},
    ],
    # a valid duration and policy render (or stream) an episode: one of them is bad
    ("demo",): [{"duration": st.sampled_from(BAD_DURATIONS)},
                {"policy": st.sampled_from(BAD_POLICIES)}],
    # a usable token would start the server, which runs until SIGTERM
    ("serve",): [{"token_file": st.sampled_from(BAD_TOKENS)}],
    # a valid memory starts the web viewer, which runs until Ctrl-C
    ("view",): [{"memory": st.sampled_from(BAD_PATHS)}],
    # a recorder without a valid --duration records until Ctrl-C
    ("record",): [{"duration": st.sampled_from([d for d in BAD_DURATIONS if d != "86401"])}],
    # a valid LTM is published over DDS at its recorded pace (with --loop: until Ctrl-C)
    ("play",): [{"ltm": st.sampled_from(BAD_PATHS)}],
}


def leaf_commands(group: click.Group = cli,
                  path: tuple[str, ...] = ()) -> Iterator[tuple[tuple[str, ...], click.Command]]:
    """Every command below ``group``, with the words that name it."""
    for name, command in sorted(group.commands.items()):
        if isinstance(command, click.Group):
            yield (*path, name), command  # a group alone, with junk, is fuzzed too
            yield from leaf_commands(command, (*path, name))
        else:
            yield (*path, name), command


COMMANDS = dict(leaf_commands())


# --- values by parameter -----------------------------------------------------------------


def _item_type(param: click.Parameter) -> click.ParamType:
    """The type of each value (a tuple's, e.g. --range A B, has one per item: all alike)."""
    kind = param.type
    return kind.types[0] if isinstance(kind, click.Tuple) else kind


def _bad(path: tuple[str, ...], param: click.Parameter) -> st.SearchStrategy[str]:
    """Bad and borderline values for ``param`` (a few good ones among them)."""
    kind = _item_type(param)
    name = param.name or ""
    if isinstance(kind, OutputPath) or name == "registry":
        return st.sampled_from(OUTPUT_PATHS)
    if isinstance(kind, click.Path) or name in ("episodes", "topic_map"):
        return st.sampled_from(INPUT_PATHS)
    if isinstance(kind, TimeParam):
        return st.sampled_from(TIMES) | TEXT
    if isinstance(kind, click.Choice):
        return st.sampled_from([*map(str, kind.choices), "bogus", ""])
    if isinstance(kind, (click.types.IntParamType, click.IntRange)):
        return st.sampled_from(INTS) | st.integers(-(10**30), 10**30).map(str)
    if isinstance(kind, (click.types.FloatParamType, click.FloatRange)):
        return st.sampled_from(FLOATS) | st.floats().map(repr)
    if kind.name == "WxH":
        return st.sampled_from(RESOLUTIONS) | TEXT
    if "policy" in name or "policy" in path:
        return st.sampled_from(POLICIES)
    if name == "rows":
        return st.sampled_from(ROWS) | TEXT
    return st.sampled_from(IDS) | TEXT | st.sampled_from(INPUT_PATHS)


def _good(path: tuple[str, ...], param: click.Parameter) -> st.SearchStrategy[str]:
    """Values that pass ``param``'s own validation, so that a bad value elsewhere (or a bad
    combination) is what the command meets."""
    kind = _item_type(param)
    name = param.name or ""
    if isinstance(kind, OutputPath) or name == "registry":
        return st.sampled_from(["out.ltm", "out.mcap", "out.bag", "out-folder", "out.model"])
    if isinstance(kind, click.Path) and not kind.file_okay:
        return st.sampled_from([EPISODE, FOLDER])
    if isinstance(kind, click.Path) and not kind.dir_okay:
        return st.sampled_from([LTM, BAG, GOOD_POLICY])
    if isinstance(kind, click.Path) or name == "episodes":
        return st.sampled_from([LTM, BAG, EPISODE])
    if name == "topic_map":
        return st.just("default")
    if isinstance(kind, TimeParam):
        return st.sampled_from(["0", "100ms", "1s", "500000000", "1e18"])
    if isinstance(kind, click.Choice):
        return st.sampled_from([str(c) for c in kind.choices])
    if isinstance(kind, click.IntRange):
        low = kind.min if kind.min is not None else 0
        high = kind.max if kind.max is not None else low + 3
        return st.integers(low + int(kind.min_open), min(high - int(kind.max_open),
                                                          low + 3)).map(str)
    if isinstance(kind, click.types.IntParamType):
        return st.integers(1, 3).map(str)
    if isinstance(kind, click.FloatRange):
        low = kind.min if kind.min is not None else 0.0
        high = kind.max if kind.max is not None else low + 2.0
        return st.floats(low, min(high, low + 2.0), exclude_min=True, exclude_max=True
                         ).map(repr)
    if isinstance(kind, click.types.FloatParamType):
        return st.sampled_from(["0.5", "1", "2"])
    if kind.name == "WxH":
        return st.just("32x24")
    if "policy" in name or "policy" in path:
        return st.sampled_from(["table1-1", "table1-2", "table1-6", "none", GOOD_POLICY])
    if name == "rows":
        return st.sampled_from(["4", "1-3", "2,6"])
    if name in ("name", "entity", "entities"):
        return st.sampled_from([IMG, "Vision", POSE])
    if name == "host":
        return st.just("127.0.0.1")
    return st.sampled_from(["a,b", "/x", "Vision", "image"])


@st.composite
def command_lines(draw: st.DrawFn, path: tuple[str, ...]) -> tuple[list[str], set[str]]:
    """A command line for the command at ``path`` with one to three bad parameters (or
    none: a bad combination of good values), and the paths it names as outputs."""
    command = COMMANDS[path]
    params = [p for p in command.params if not (isinstance(p, click.Option) and p.hidden)]
    guards = draw(st.sampled_from(GUARDS[path])) if path in GUARDS else {}
    bad = set(draw(st.lists(st.sampled_from([p.name for p in params]), max_size=3))
              if params else [])
    argv: list[str] = [*path]
    positional: list[str] = []
    outputs: set[str] = set()
    for param in params:
        name = param.name or ""
        guard = guards.get(name)
        given = param.required or name in bad or guard is not None
        if not (given or draw(st.integers(0, 3)) == 0):
            continue
        values_of = _bad if name in bad else _good
        if isinstance(param, click.Argument):
            if guard is not None:
                values = draw(guard)
            elif param.nargs == -1:
                values = draw(st.lists(values_of(path, param), min_size=int(param.required),
                                       max_size=3))
            else:
                values = [draw(values_of(path, param)) for _ in range(param.nargs)]
            positional.extend(values)
            if isinstance(param.type, OutputPath):
                outputs.update(values)
            continue
        assert isinstance(param, click.Option)
        if param.is_flag:
            argv.append(draw(st.sampled_from([*param.opts, *param.secondary_opts])))
            continue
        for _ in range(draw(st.integers(1, 2)) if param.multiple else 1):
            values = ([draw(guard)] if guard is not None else
                      [draw(values_of(path, param)) for _ in range(max(param.nargs, 1))])
            argv.extend([draw(st.sampled_from(param.opts)), *values])
            if isinstance(param.type, OutputPath) or name == "registry":
                outputs.update(values)
    extra = draw(st.sampled_from([[]] * 12 + [["--bogus"], ["--bogus=1"], ["stray"], ["-Z"]]))
    return argv + extra + positional, outputs


# --- the folder every run gets -----------------------------------------------------------


@pytest.fixture(scope="module")
def template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The files every run starts from (copied afresh for each run)."""
    from robolethe.io import export

    root = tmp_path_factory.mktemp("cli-fuzz")
    with Memory(root / LTM, policy="table1-1") as mem:  # a ledger with forgotten snapshots
        for i in range(12):
            mem.commit(IMG, i * 100_000_000, {"image": np.full((8, 8, 3), i, np.uint8)})
    episode = root / EPISODE
    episode.mkdir()
    with Memory(episode / "raw.ltm", policy="none") as mem:
        for i in range(6):
            mem.commit(IMG, i * 33_333_333, {"image": np.full((8, 8, 3), 9 * i, np.uint8)})
            mem.commit(POSE, i * 33_333_333, {"pose": np.array([0.1 * i, 0.0, 0.2])})
    (episode / "episode.json").write_text(json.dumps({"seed": 1, "joint_names": []}))
    export(episode, root / BAG)
    (root / EMPTY).write_bytes(b"")
    (root / JUNK).write_bytes(bytes(range(256)) * 4)
    (root / JUNK_LTM).write_text("this is not an LTM\n")
    (root / JUNK_BAG).write_bytes(b"#ROSBAG V2.0\n" + b"\x00\xff" * 64)
    (root / NON_UTF8).write_bytes("name = \"caf\xe9\"\n".encode("latin-1"))
    (root / BAD_TOML).write_text("name = [unclosed\n")
    (root / GOOD_POLICY).write_text('name = "fuzz"\n[[rule]]\n[rule.online.frequency]\n'
                                    "delta_wait_ms = 200\n")
    (root / SHORT_TOKEN).write_text("short\n")
    (root / SHORT_TOKEN).chmod(0o600)  # too short, but not also "readable by other users"
    (root / FOLDER).mkdir()
    junk_episode = root / JUNK_EPISODE
    junk_episode.mkdir()
    (junk_episode / "raw.ltm").write_text("junk")
    (junk_episode / "episode.json").write_text('{"objects": [')
    (junk_episode / "ground_truth.npz").write_bytes(b"PK\x03\x04junk")
    for p in root.rglob("*"):  # the LTMs' logs folded in: what a run reads is the file alone
        if p.name.endswith(("-wal", "-shm")):
            p.unlink()
    return root


def _files(root: Path) -> dict[str, bytes]:
    """Every file's bytes, but SQLite's -wal/-shm (a reader may create empty ones) and the
    detection caches the experiment keeps in episode folders."""
    return {str(p.relative_to(root)): p.read_bytes() for p in root.rglob("*")
            if p.is_file() and not p.name.endswith(("-wal", "-shm"))
            and "cache" not in p.relative_to(root).parts}


def _under(name: str, given: set[str]) -> bool:
    parts = Path(name).parts
    return any(g and Path(g).parts == parts[:len(Path(g).parts)] for g in given)


def stderr_of(result: Any) -> str:
    """What the command wrote to stderr (click 8.1 mixes it into the output)."""
    try:
        return str(result.stderr)
    except ValueError:
        return str(result.output)


def run_fuzzed(template: Path, path: tuple[str, ...], argv: list[str],
               outputs: set[str]) -> None:
    runner = CliRunner()
    env = {"ROBOLETHE_TOKEN": None, "ROBOLETHE_TOKEN_FILE": None,
           "ROBOLETHE_REGISTRY": "registry", "COLUMNS": "100"}
    with tempfile.TemporaryDirectory(prefix="robolethe-fuzz-") as folder, contextlib.chdir(folder):
        root = Path(folder)
        for item in template.iterdir():
            (shutil.copytree if item.is_dir() else shutil.copy2)(item, root / item.name)
        before = _files(root)
        result = runner.invoke(cli, argv, env=env, catch_exceptions=True)
        after = _files(root)
    shown = f"robolethe {' '.join(map(repr, argv))}\n{result.output}"
    assert result.exception is None or isinstance(result.exception, SystemExit), (
        shown, result.exc_info)
    assert "Traceback" not in result.output, shown
    allowed = {0, 2} | ({1} if path in EXIT_1 else set())
    assert result.exit_code in allowed, shown
    if result.exit_code == 2:
        # split at newlines only: str.splitlines also splits at \x1c-\x1e, \x85, \u2028
        # and a line is what a terminal shows of it: the text after its last carriage return
        # (a progress bar rewrites its line with \r and may leave no newline behind)
        lines = [line.rsplit("\r", 1)[-1] for line in stderr_of(result).split("\n")]
        lines = [line for line in lines if line.strip()]
        if isinstance(COMMANDS.get(tuple(argv)), click.Group) or not argv:
            assert lines and lines[0].startswith("Usage:"), shown  # a group alone: its help
        else:
            # one `error:` line, then at most the line saying where the usage is explained
            if lines and lines[-1].startswith("usage: "):
                lines = lines[:-1]
            assert lines and lines[-1].startswith("error: "), shown
            assert not any(line.startswith(("Usage:", "Error:", "Try ")) for line in lines), shown
    if result.exit_code != 0:
        changed = [n for n in before if after.get(n) != before[n]]
    elif path in CHANGES_INPUT:
        changed = []
    else:
        named = {a for a in argv if a in INPUT_PATHS or a in OUTPUT_PATHS} - outputs
        changed = [n for n in before if after.get(n) != before[n]
                   and _under(n, named) and not _under(n, outputs)]
    assert not changed, (shown, changed)


FUZZ = settings(max_examples=int(os.environ.get("ROBOLETHE_CLI_FUZZ_EXAMPLES", "25")),
                deadline=None,
                suppress_health_check=[HealthCheck.too_slow,
                                       HealthCheck.function_scoped_fixture])


@pytest.mark.parametrize("path", sorted(COMMANDS), ids=" ".join)
@FUZZ
@given(data=st.data())
def test_every_command_answers_bad_arguments_cleanly(template: Path, path: tuple[str, ...],
                                                     data: st.DataObject) -> None:
    argv, outputs = data.draw(command_lines(path), label="command line")
    run_fuzzed(template, path, argv, outputs)


@FUZZ
@given(argv=st.lists(st.sampled_from(["--bogus", "nope", "-h", "--version", "", "info",
                                      "policy", "list", "-Z", LTM, "ünïcode"]) | TEXT,
                     max_size=3))
def test_the_group_answers_junk_cleanly(template: Path, argv: list[str]) -> None:
    run_fuzzed(template, (), argv, set())


def test_every_command_is_fuzzed() -> None:
    """The discovery found every command module's commands (a new one joins by itself)."""
    import importlib

    from robolethe.cli import COMMAND_MODULES

    for module in COMMAND_MODULES:
        for command in importlib.import_module(module).COMMANDS:
            assert (command.name,) in COMMANDS
    assert ("policy", "show") in COMMANDS and ("policy", "list") in COMMANDS
