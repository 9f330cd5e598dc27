"""``robolethe tune``: a static policy from past recordings that meets a budget; the written
TOML loads, and replaying the recording through it keeps within ±10 % of the budget."""

from __future__ import annotations

import json
import shutil
import tomllib

import pytest
from click.testing import CliRunner

from robolethe import Memory, Policy, open_ltm
from robolethe.cli import cli
from robolethe.errors import RoboletheError
from robolethe.filters import SimilarityFilter
from robolethe.judge.tune import tune, write_policy
from robolethe.testing.synthetic import IMAGE_ID, JOINTS_ID, StreamConfig, generate

STREAM = StreamConfig(duration_s=120, width=64, height=48, seed=5)


def _record(path, policy) -> None:
    with Memory(path, policy=policy) as mem:
        for e, t, f in generate(STREAM):
            mem.commit(e, t, f)


def _stored(path) -> int:
    with open_ltm(path) as ltm:
        return sum(ltm.info(e).stored_nbytes for e in ltm.entities())


@pytest.fixture(scope="module")
def raw(tmp_path_factory):
    """An episode folder whose raw.ltm holds two minutes of the stream, everything kept."""
    folder = tmp_path_factory.mktemp("episode")
    _record(folder / "raw.ltm", "none")
    return folder


@pytest.mark.slow
@pytest.mark.parametrize("budget", ["1%", "0.5%", "200 kB"])
def test_the_written_policy_loads_and_its_replay_meets_the_budget(raw, tmp_path, budget):
    out = tmp_path / "tuned.toml"
    result = CliRunner().invoke(cli, ["tune", str(raw), "--budget", budget, "-o", str(out),
                                      "--json"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.output)
    policy = Policy.load(out)
    for entity in (IMAGE_ID, JOINTS_ID):
        (online,) = policy.rule_for(entity).online
        assert isinstance(online, SimilarityFilter) and online.n == 2
    replay = tmp_path / "replay.ltm"
    _record(replay, policy)
    stored = _stored(replay)
    print(f"tune {budget}: budget {doc['budget_bytes']:.0f} B, predicted {doc['kept_bytes']} B,"
          f" replayed {stored} B = {stored / doc['budget_bytes']:.3f} of the budget")
    assert stored == doc["kept_bytes"]  # the prediction is the replay
    assert abs(stored - doc["budget_bytes"]) <= 0.10 * doc["budget_bytes"]
    for e in doc["entities"]:
        assert e["kept"] < e["snapshots"] and e["kept_bytes"] > 0


def test_the_toml_says_where_each_number_came_from(raw):
    result = tune([raw / "raw.ltm"], "1%")
    text = write_policy(result, "mine")
    doc = tomllib.loads(text)
    assert doc["name"] == "mine"
    assert "raw bytes (what policy none stores for them)" in text
    assert "# d_min: " in text and "quantile" in text and "predicted: keeps" in text
    by_entity = {r["match"]: r for r in doc["rule"]}
    for e in result.entities:
        assert by_entity[str(e.entity)]["online"]["similarity"]["d_min"] == e.d_min
    assert by_entity[IMAGE_ID]["online"]["similarity"]["fields"] == ["image"]
    # the per-entity shares add up to the budget
    assert sum(e.budget_bytes for e in result.entities) == pytest.approx(result.budget_bytes)


@pytest.mark.slow
def test_two_recordings_share_one_threshold_per_entity(raw, tmp_path):
    other = tmp_path / "copy.ltm"
    shutil.copy(raw / "raw.ltm", other)
    one = tune([raw], "1%")
    two = tune([raw, other], "1%")
    assert two.raw_bytes == 2 * one.raw_bytes
    for a, b in zip(one.entities, two.entities, strict=True):
        assert b.snapshots == 2 * a.snapshots and b.kept == 2 * a.kept


def test_a_budget_that_holds_everything_sets_no_filter(raw):
    result = tune([raw], "100%")
    assert all(e.d_min is None and e.kept == e.snapshots for e in result.entities)
    assert Policy.from_toml(write_policy(result)).rule_for(IMAGE_ID).online == ()


@pytest.mark.parametrize(("args", "message"), [
    (["--budget", "1 B"], "smaller than the smallest snapshot"),
    (["--budget", "lots"], "--budget"),
    (["--budget", "0%"], "percentage"),
])
def test_bad_budgets_are_clear_errors(raw, tmp_path, args, message):
    result = CliRunner().invoke(cli, ["tune", str(raw), *args, "-o", str(tmp_path / "p.toml")])
    assert result.exit_code == 2 and message in result.output, result.output
    assert not (tmp_path / "p.toml").exists()


def test_bad_recordings_and_an_existing_output_are_refused(raw, tmp_path):
    with pytest.raises(RoboletheError, match="raw.ltm"):
        tune([tmp_path], "1%")
    with pytest.raises(RoboletheError, match="no such recording"):
        tune([tmp_path / "missing.ltm"], "1%")
    with pytest.raises(RoboletheError):
        tune([tmp_path / "x.bag"], "1%")  # a missing bag: ingest's error
    out = tmp_path / "p.toml"
    out.write_text("mine")
    result = CliRunner().invoke(cli, ["tune", str(raw), "-b", "1%", "-o", str(out)])
    assert result.exit_code == 2 and "--overwrite" in result.output
    assert out.read_text() == "mine"


@pytest.mark.slow
def test_a_bag_is_read_with_policy_none_and_tuned_like_its_ltm(raw, tmp_path):
    pytest.importorskip("rosbags")
    from robolethe.io import export

    bag = tmp_path / "run.mcap"
    export(raw, bag)
    from_bag = tune([bag], "1%")
    from_ltm = tune([raw], "1%")
    assert from_bag.recordings == [str(bag)]
    by_entity = {str(e.entity): e for e in from_bag.entities}
    image = by_entity[IMAGE_ID]
    (same,) = [e for e in from_ltm.entities if str(e.entity) == IMAGE_ID]
    assert image.snapshots == same.snapshots and image.d_min == pytest.approx(same.d_min)
