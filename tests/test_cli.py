from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner

from robolethe import Memory
from robolethe.cli import cli
from robolethe.cli_util import human_bytes

IMG = "Vision/ImageRGB/cam/rgb"


def _ok(result):
    """The output of a command that must succeed: exit status 0, nothing raised."""
    assert result.exit_code == 0 and result.exception is None, (result.output,
                                                                result.exc_info)
    return result.stdout


def _ltm(tmp_path):
    path = tmp_path / "m.ltm"
    with Memory(path, policy="table1-1") as mem:
        for i in range(30):
            mem.commit(IMG, i * 100_000_000, {"image": np.full((16, 16, 3), i, np.uint8)})
    return path


def test_help_everywhere():
    runner = CliRunner()
    for args in ([], ["info"], ["query"], ["policy"], ["policy", "list"], ["policy", "show"],
                 ["ledger"], ["demo"]):
        result = runner.invoke(cli, [*args, "--help"])
        assert result.exit_code == 0, (args, result.output)
        assert "Usage:" in result.output


def test_info_text_and_json(tmp_path):
    path = _ltm(tmp_path)
    runner = CliRunner()
    out = _ok(runner.invoke(cli, ["info", str(path)]))
    assert IMG in out and "50.00%" in out
    data = json.loads(_ok(runner.invoke(cli, ["info", str(path), "--json"])))
    (ent,) = data["entities"]
    assert ent["stored"] == 15 and ent["offered"] == 30 and ent["kept_fraction"] == 0.5
    assert ent["stored_bytes"] > 0


def test_query_modes(tmp_path):
    path = _ltm(tmp_path)
    runner = CliRunner()

    def times(*args):
        out = _ok(runner.invoke(cli, ["query", str(path), IMG, "--json", "--no-data", *args]))
        return [json.loads(line)["time_ns"] for line in out.splitlines()]

    assert times() == [2_800_000_000]
    assert times("--before", "1.05s") == [1_000_000_000]
    assert times("--at", "1.15s") == [1_200_000_000]
    assert times("--range", "0", "600ms") == [0, 200_000_000, 400_000_000, 600_000_000]
    out = _ok(runner.invoke(cli, ["query", str(path), IMG, "--before", "0.2s"]))
    assert "image: uint8[16, 16, 3]" in out


def test_cli_errors_are_clear(tmp_path):
    path = _ltm(tmp_path)
    runner = CliRunner()
    out = runner.invoke(cli, ["query", str(path), "Vision/Nope/cam/rgb"])
    assert out.exit_code == 2 and "holds no entity" in out.output
    out = runner.invoke(cli, ["query", str(path), IMG, "--before", "soon"])
    assert out.exit_code == 2 and "not a time" in out.output
    junk = tmp_path / "junk"
    junk.write_text("hello")
    out = runner.invoke(cli, ["info", str(junk)])
    assert out.exit_code == 2 and "not a robolethe LTM" in out.output
    out = runner.invoke(cli, ["policy", "show", "nope"])
    assert out.exit_code == 2 and "unknown policy" in out.output


def test_policy_list_and_show():
    runner = CliRunner()
    out = _ok(runner.invoke(cli, ["policy", "list"]))
    assert out.count("table1-") == 16 and out.startswith("none")
    out = _ok(runner.invoke(cli, ["policy", "show", "table1-2"]))
    assert "d_min = 100.0" in out and "similarity mse d_min=100 n=2" in out


def test_ledger_explains_forgetting(tmp_path):
    path = _ltm(tmp_path)
    out = _ok(CliRunner().invoke(cli, ["ledger", str(path), "--forgotten", "--at", "100ms"]))
    assert "frequency" in out and "FORGOTTEN" in out and "score=100" in out


def test_demo_runs(tmp_path):
    out = _ok(CliRunner().invoke(cli, ["demo", "--synthetic", "-o", str(tmp_path),
                                       "--duration", "4"]))
    assert "why snapshots were forgotten" in out
    assert (tmp_path / "online_forgetting.png").stat().st_size > 1000


def test_every_command_module_ends_an_error_with_one_line_and_exit_2(tmp_path, monkeypatch):
    monkeypatch.delenv("ROBOLETHE_TOKEN", raising=False)
    runner = CliRunner()
    calls = {
        "cli_core": ["info", str(tmp_path / "missing.ltm")],
        "encoders": ["train-encoder", str(tmp_path / "no-episode"), "-o", str(tmp_path / "m")],
        "eval": ["experiment", "--rows", "0"],
        "io": ["ingest", str(tmp_path / "missing.bag"), "-o", str(tmp_path / "x.ltm")],
        "server": ["serve", "--memory", "Vision", "--ltm", str(tmp_path / "v.ltm")],
        "sim": ["simulate", "--duration", "0", "-o", str(tmp_path / "ep")],
    }
    for module, args in calls.items():
        out = runner.invoke(cli, args)
        assert out.exit_code == 2, (module, out.output)
        assert out.output.strip().splitlines()[-1].startswith("error: "), (module, out.output)
        assert "Traceback" not in out.output, module


def test_option_defaults_spelled_out_in_light_cli_modules_match_the_library():
    from robolethe.encoders import cli as encoders_cli
    from robolethe.encoders.episodes import IMAGE_ENTITY, IMAGE_FIELD
    from robolethe.encoders.wae import WAEConfig
    from robolethe.server import auth, memory_server
    from robolethe.server import cli as server_cli

    config = WAEConfig()
    assert encoders_cli.WAE_DEFAULTS == {k: getattr(config, k) for k in encoders_cli.WAE_DEFAULTS}
    assert (encoders_cli.IMAGE_ENTITY, encoders_cli.IMAGE_FIELD) == (IMAGE_ENTITY, IMAGE_FIELD)
    assert server_cli.DEFAULT_HOST == memory_server.DEFAULT_HOST
    assert server_cli.TOKEN_ENV == auth.TOKEN_ENV


def test_human_bytes():
    # one unit system everywhere: decimal, as policies write sizes (budget.format_size)
    assert [human_bytes(n) for n in (512, 3500, 2_000_000, 1.81e6, 5e12, 7e15)] == [
        "512 B", "3.5 kB", "2 MB", "1.81 MB", "5 TB", "7000 TB"]


# Startup time is measured in benchmarks/bench_startup.py; here only what gets imported.
_LIGHT_COMMANDS = {"help": ["--help"], "policy list": ["policy", "list"], "info": ["info"]}


@pytest.fixture(scope="module")
def loaded_by_light_commands(tmp_path_factory) -> dict[str, set[str]]:
    ltm = _ltm(tmp_path_factory.mktemp("startup"))
    loaded = {}
    for name, args in _LIGHT_COMMANDS.items():
        argv = [*args, str(ltm)] if name == "info" else args
        script = ("import sys\nfrom robolethe.cli import cli\n"
                  f"try:\n    cli({argv!r})\nexcept SystemExit as e:\n    assert not e.code\n"
                  "print(' '.join(sorted({m.split('.')[0] for m in sys.modules})))")
        out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                             check=True)
        loaded[name] = set(out.stdout.splitlines()[-1].split())
    return loaded


_HEAVY = ["torch", "pybullet", "grpc", "rosbags", "matplotlib", "cv2", "numpy"]


# `info` reads the LTM through the store, which needs NumPy; nothing else may load.
@pytest.mark.parametrize(("command", "heavy"),
                         [(c, h) for c in _LIGHT_COMMANDS for h in _HEAVY
                          if (c, h) != ("info", "numpy")])
def test_light_commands_do_not_import_heavy_dependencies(loaded_by_light_commands, command,
                                                         heavy):
    assert heavy not in loaded_by_light_commands[command]
