"""`robolethe sweep`: kept share and bytes per entity for many parameter values in one pass.

The figures must be what a replay with each value keeps (the same filters, the same stored
bytes), and bad parameters must be refused before any work.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from click.testing import CliRunner

from helpers import CAMERA, Built, make_robot_bag
from robolethe import open_ltm
from robolethe.cli import cli
from robolethe.errors import PolicyError
from robolethe.filters.frequency import FrequencyFilter
from robolethe.filters.similarity import SimilarityFilter
from robolethe.judge.replay import replay
from robolethe.judge.sweep import apply_params, parse_param, sweep
from robolethe.policy import Policy


@pytest.fixture(scope="module")
def bag(robot_bag: Built, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return robot_bag(tmp_path_factory.mktemp("bag") / "robot.mcap")


@pytest.fixture(scope="module")
def raw_ltm(robot_raw_ltm: Built, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The bag ingested with policy none."""
    return robot_raw_ltm(tmp_path_factory.mktemp("raw") / "raw.ltm")


def _kept(ltm: Path) -> dict[str, tuple[int, int]]:
    with open_ltm(ltm) as store:
        return {str(e): (store.info(e).stored, store.info(e).stored_nbytes)
                for e in store.entities()}


def test_sweep_of_a_bag_equals_one_replay_per_value(bag: Path, tmp_path: Path) -> None:
    values = (5, 25, 100, 400)
    result = sweep(bag, [f"Vision:similarity.d_min={','.join(map(str, values))}"])
    assert [p.settings for p in result.points] == [
        {"Vision:similarity.d_min": v} for v in values]
    kept = [p.entities[CAMERA].kept for p in result.points]
    assert kept == sorted(kept, reverse=True) and kept[0] > kept[-1]  # higher d_min, fewer
    for value, point in zip(values, result.points, strict=True):
        policy = tmp_path / f"p{value}.toml"
        policy.write_text(f'name = "p{value}"\n[[rule]]\nmatch = "Vision"\n'
                          f"[rule.online.similarity]\nd_min = {value}\nn = 2\n")
        out = tmp_path / f"r{value}.ltm"
        replay(bag, out, policy)
        assert {e: (k.kept, k.kept_bytes) for e, k in point.entities.items()} == _kept(out)
    # only Vision was changed: robot state keeps everything
    assert result.points[-1].entities["RobotState/Localization/ros/robot_pose"].kept == 60


def test_grid_and_one_at_a_time_from_a_base_policy(raw_ltm: Path, tmp_path: Path) -> None:
    params = ["Vision:similarity.d_min=25,100", "frequency.delta_wait_ms=0,250"]
    grid = sweep(raw_ltm, params, "table1-6")
    assert len(grid.points) == 4
    single = sweep(raw_ltm, params, "table1-6", one_at_a_time=True)
    assert [p.settings for p in single.points] == [
        {"Vision:similarity.d_min": 25}, {"Vision:similarity.d_min": 100},
        {"frequency.delta_wait_ms": 0}, {"frequency.delta_wait_ms": 250}]
    # every grid point is what a replay of its policy keeps
    base = Policy.load("table1-6")
    for point in grid.points + single.points:
        out = tmp_path / f"g{len(list(tmp_path.iterdir()))}.ltm"
        replay(raw_ltm, out, point.policy)
        assert {e: (k.kept, k.kept_bytes) for e, k in point.entities.items()} == _kept(out)
    assert grid.points[0].policy.rules != base.rules


def test_decay_is_applied_as_a_first_sleep_would(raw_ltm: Path, tmp_path: Path) -> None:
    result = sweep(raw_ltm, ["decay.a_min=1.5,2.5"], "table1-6")
    for point in result.points:
        out = tmp_path / f"d{point.settings['decay.a_min']}.ltm"
        report = replay(raw_ltm, out, point.policy)
        assert report.sleep is not None
        assert {e: (k.kept, k.kept_bytes) for e, k in point.entities.items()} == _kept(out)
        assert all(k.kept <= k.kept_online for k in point.entities.values())


def test_params_change_the_right_rules() -> None:
    base = Policy.load("table1-6")
    p = apply_params(base, [(parse_param("Vision:similarity.d_min=7"), 7)])
    cam = p.rule_for(CAMERA).online
    assert [f.d_min for f in cam if isinstance(f, SimilarityFilter)] == [7.0]
    # the frequency filter of the rule it came from is still there
    assert any(isinstance(f, FrequencyFilter) for f in cam)
    pose = "RobotState/Localization/ros/robot_pose"
    assert p.rule_for(pose).online == base.rule_for(pose).online
    # on policy none, a similarity filter is added where asked (n = 2, MSE)
    added = apply_params(Policy.load("none"), [(parse_param("similarity.d_min=3"), 3)])
    sim = [f for f in added.rule_for(pose).online if isinstance(f, SimilarityFilter)]
    assert [(f.d_min, f.n, f.distance) for f in sim] == [(3.0, 2, "mse")]


@pytest.mark.parametrize("text, message", [
    ("d_min=5", "expected"),
    ("similarity.dmin=5", "has no parameter 'dmin'"),
    ("latent.a_min_latent=0.1", "cannot sweep 'latent'"),
    ("similarity.d_min=5,,10", "empty value"),
    ("similarity.d_min=5,5", "given twice"),
    ("Vis on!:similarity.d_min=5", "--param"),
])
def test_bad_params_are_refused_with_the_param_named(text: str, message: str) -> None:
    with pytest.raises(PolicyError, match=message):
        parse_param(text)


def test_bad_values_are_refused_before_any_work(raw_ltm: Path) -> None:
    with pytest.raises(PolicyError, match="d_min"):
        sweep(raw_ltm, ["similarity.d_min=-1"])
    with pytest.raises(PolicyError, match="needs `d_min`"):
        sweep(raw_ltm, ["similarity.n=3"])  # policy none has no similarity filter to change
    with pytest.raises(PolicyError, match="finite"):
        sweep(raw_ltm, ["similarity.d_min=" + "9" * 5000])  # beyond int()'s digit limit
    with pytest.raises(PolicyError, match="1296 combinations"):
        sweep(raw_ltm, [f"{m}.{k}={','.join(str(v) for v in range(1, 7))}" for m, k in (
            ("similarity", "d_min"), ("frequency", "delta_wait_ms"), ("decay", "a_min"),
            ("Vision:similarity", "d_min"))])
    with pytest.raises(PolicyError, match="unknown distance"):
        sweep(raw_ltm, ["similarity.distance=l7"], "table1-6")


def test_cli_sweep_writes_table_json_and_plot(bag: Path, tmp_path: Path) -> None:
    out = tmp_path / "sweep"
    result = CliRunner().invoke(cli, ["sweep", str(bag), "--param",
                                      "Vision:similarity.d_min=5,10,25,50,100", "-o", str(out),
                                      "-q"])
    assert result.exit_code == 0, result.output
    assert result.exception is None
    assert "kept share" in result.output and CAMERA in result.output
    doc = json.loads((out / "sweep.json").read_text())
    assert [p["settings"]["Vision:similarity.d_min"] for p in doc["points"]] == [5, 10, 25, 50,
                                                                                100]
    assert doc["snapshots"][CAMERA] == 90
    assert (out / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "Vision:similarity.d_min" in (out / "sweep.md").read_text()


def test_cli_sweep_errors_are_one_line(raw_ltm: Path, tmp_path: Path) -> None:
    runner = CliRunner()
    for args in (["sweep", str(raw_ltm), "--param", "nothing"],
                 ["sweep", str(tmp_path / "missing.ltm"), "--param", "similarity.d_min=1"],
                 ["sweep", str(raw_ltm), "--param", "similarity.d_min=1", "--param",
                  "similarity.d_min=2"]):
        result = runner.invoke(cli, [*args, "-q", "-o", str(tmp_path / "o")])
        assert result.exit_code == 2, result.output
        assert isinstance(result.exception, SystemExit)
        assert result.output.startswith("error:") and result.output.count("\n") == 1
    folder_bag = make_robot_bag(tmp_path / "ros2_bag", 0.5)
    before = sorted(p.name for p in folder_bag.iterdir())
    for out in (folder_bag, folder_bag / "report"):
        result = runner.invoke(cli, ["sweep", str(folder_bag), "--param", "similarity.d_min=1",
                                     "-q", "-o", str(out)])
        assert result.exit_code == 2, result.output
        assert isinstance(result.exception, SystemExit)
        assert result.output.startswith("error:") and result.output.count("\n") == 1
    assert sorted(p.name for p in folder_bag.iterdir()) == before
