from __future__ import annotations

import json

import numpy as np
from click.testing import CliRunner

from robolethe import Memory
from robolethe.cli import cli

IMG = "Vision/ImageRGB/cam/rgb"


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
    out = runner.invoke(cli, ["info", str(path)])
    assert out.exit_code == 0 and IMG in out.output and "50.00%" in out.output
    data = json.loads(runner.invoke(cli, ["info", str(path), "--json"]).output)
    (ent,) = data["entities"]
    assert ent["stored"] == 15 and ent["offered"] == 30 and ent["kept_fraction"] == 0.5
    assert ent["stored_bytes"] > 0


def test_query_modes(tmp_path):
    path = _ltm(tmp_path)
    runner = CliRunner()

    def times(*args):
        out = runner.invoke(cli, ["query", str(path), IMG, "--json", "--no-data", *args])
        assert out.exit_code == 0, out.output
        return [json.loads(line)["time_ns"] for line in out.output.splitlines()]

    assert times() == [2_800_000_000]
    assert times("--before", "1.05s") == [1_000_000_000]
    assert times("--at", "1.15s") == [1_200_000_000]
    assert times("--range", "0", "600ms") == [0, 200_000_000, 400_000_000, 600_000_000]
    out = runner.invoke(cli, ["query", str(path), IMG, "--before", "0.2s"])
    assert "image: uint8[16, 16, 3]" in out.output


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
    out = runner.invoke(cli, ["policy", "list"])
    assert out.output.count("table1-") == 16 and out.output.startswith("none")
    out = runner.invoke(cli, ["policy", "show", "table1-2"])
    assert "d_min = 100.0" in out.output and "similarity mse d_min=100 n=2" in out.output


def test_ledger_explains_forgetting(tmp_path):
    path = _ltm(tmp_path)
    out = CliRunner().invoke(cli, ["ledger", str(path), "--forgotten", "--at", "100ms"])
    assert out.exit_code == 0
    assert "frequency" in out.output and "FORGOTTEN" in out.output and "score=100" in out.output


def test_demo_runs(tmp_path):
    out = CliRunner().invoke(cli, ["demo", "--synthetic", "-o", str(tmp_path), "--duration", "4"])
    assert out.exit_code == 0, out.output
    assert "why snapshots were forgotten" in out.output
    assert (tmp_path / "online_forgetting.png").stat().st_size > 1000
