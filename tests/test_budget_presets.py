"""The budget presets ``budget-1pct`` and ``budget-0.1pct``: they load, are listed after the
paper's rows, and a generated stream recorded through one and slept lands at its share of the
raw bytes (what policy ``none`` stores for the same stream)."""

from __future__ import annotations

import warnings

import pytest
from click.testing import CliRunner

from robolethe import Memory, Policy, open_ltm
from robolethe.cli import cli
from robolethe.filters.adaptive import AdaptiveSimilarityFilter
from robolethe.offline.sleep import sleep
from robolethe.policies import preset_description, preset_names
from robolethe.testing.synthetic import IMAGE_ID, JOINTS_ID, StreamConfig, generate

PRESETS = {"budget-1pct": 0.01, "budget-0.1pct": 0.001}
#: Two minutes of the generated stream (the adaptive threshold's window is 30 s).
STREAM = StreamConfig(duration_s=120, width=64, height=48, seed=3)


def _stored_bytes(path) -> tuple[int, int]:
    """Stored bytes of the whole memory and of its largest snapshot."""
    with open_ltm(path) as ltm:
        total = largest = 0
        for e in ltm.entities():
            _, sizes = ltm.sizes(e)
            total += int(sizes.sum())
            largest = max(largest, int(sizes.max()) if sizes.size else 0)
    return total, largest


def _record(path, policy: str) -> None:
    with Memory(path, policy=policy) as mem:
        for e, t, f in generate(STREAM):
            mem.commit(e, t, f)


@pytest.fixture(scope="module")
def raw_bytes(tmp_path_factory) -> int:
    path = tmp_path_factory.mktemp("raw") / "none.ltm"
    _record(path, "none")
    return _stored_bytes(path)[0]


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_budget_presets_load_with_a_share_and_adaptive_online_filters(name):
    policy = Policy.preset(name)
    assert policy.budget is not None and policy.budget.bytes_share == PRESETS[name]
    for entity, fill in ((IMAGE_ID, 8), (JOINTS_ID, 4)):
        (online,) = policy.rule_for(entity).online
        assert isinstance(online, AdaptiveSimilarityFilter)
        # fill: the online stage keeps that many times the share, sleep evicts down to it
        # (the cameras 8: their sleep chooses by what a frame last shows, decision 022)
        assert online.keep_share == pytest.approx(fill * PRESETS[name])
        assert policy.budget_for(entity) is not None
    assert preset_description(name).startswith("Budget: at most")


def test_presets_are_listed_none_then_table_rows_then_budgets():
    names = preset_names()
    assert names[0] == "none"
    assert names[1:17] == [f"table1-{i}" for i in range(1, 17)]
    assert names[17:19] == ["budget-1pct", "budget-0.1pct"]
    out = CliRunner().invoke(cli, ["policy", "list"]).output.splitlines()
    assert [line.split()[0] for line in out] == names


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_policy_show_explains_a_budget_preset_in_words(name):
    result = CliRunner().invoke(cli, ["policy", "show", name])
    assert result.exit_code == 0, result.output
    head = [line for line in result.output.splitlines() if line.startswith("#   ")]
    text = "\n".join(head)
    assert f"({PRESETS[name] * 100:g} %)" in text
    assert "d_min=auto" in text and "sleep" in text


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_a_recorded_and_slept_stream_lands_at_the_presets_share(name, raw_bytes, tmp_path):
    path = tmp_path / "m.ltm"
    _record(path, name)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no budget warning: the budget is met
        report = sleep(path, name, progress=False)
    stored, largest = _stored_bytes(path)
    ratio = stored / raw_bytes
    print(f"{name}: {stored} of {raw_bytes} raw bytes = {100 * ratio:.4f} %")
    share = PRESETS[name]
    assert stored <= share * raw_bytes * 1.02  # the eviction's raw estimate is within 2 %
    # Near the share: within 10 %, or within one snapshot where one is more than that.
    assert stored >= share * raw_bytes - max(0.1 * share * raw_bytes, largest)
    assert report.budget and all(b.met for b in report.budget)


# --- robolethe info --policy ----------------------------------------------------------------


@pytest.fixture(scope="module")
def short_budget_ltm(tmp_path_factory):
    path = tmp_path_factory.mktemp("info") / "b.ltm"
    with Memory(path, policy="budget-1pct") as mem:
        for e, t, f in generate(StreamConfig(duration_s=40, width=32, height=24, seed=1)):
            mem.commit(e, t, f)
    return path


def test_info_without_a_policy_shows_no_budget_view(short_budget_ltm):
    import json

    result = CliRunner().invoke(cli, ["info", str(short_budget_ltm), "--json"])
    assert result.exit_code == 0, result.output
    assert set(json.loads(result.output)) == {"path", "file_bytes", "entities"}
    assert "budgets" not in CliRunner().invoke(cli, ["info", str(short_budget_ltm)]).output


def test_info_with_a_policy_shows_each_budget_its_use_and_the_thresholds(short_budget_ltm):
    import json

    result = CliRunner().invoke(cli, ["info", str(short_budget_ltm), "--policy", "budget-1pct",
                                      "--json"])
    assert result.exit_code == 0, result.output
    doc = json.loads(result.output)
    whole = next(b for b in doc["budgets"] if b["budget"] == "whole memory")
    assert whole["share"] == 0.01
    assert {b["budget"] for b in doc["budgets"]} == {"whole memory", "Vision", "RobotState"}
    stored = sum(e["stored_bytes"] for e in doc["entities"])
    assert whole["stored_bytes"] == stored
    assert whole["target_bytes"] == int(0.01 * whole["raw_bytes_estimate"])
    assert whole["used"] == pytest.approx(stored / whole["target_bytes"])
    with open_ltm(short_budget_ltm) as ltm:
        for th in doc["thresholds"]:
            rows = [r for r in ltm.ledger(th["entity"]) if r.mechanism == "similarity"]
            assert th["threshold"] == rows[-1].threshold and th["time_ns"] == rows[-1].time_ns
    assert {th["entity"] for th in doc["thresholds"]} == {IMAGE_ID, JOINTS_ID}
    text = CliRunner().invoke(cli, ["info", str(short_budget_ltm), "-p", "budget-1pct"]).output
    assert "whole memory" in text and "% used" in text and "θ=" in text


def test_info_shows_a_rule_budget_and_its_rates(short_budget_ltm, tmp_path):
    import json

    policy = tmp_path / "p.toml"
    policy.write_text('name = "r"\n[[rule]]\nmatch = "Vision"\n[rule.online.similarity]\n'
                      'd_min = "auto"\nfields = ["image"]\n[rule.budget]\nbytes = "1 MB"\n'
                      'snapshots_per_hour = 3600\n')
    result = CliRunner().invoke(cli, ["info", str(short_budget_ltm), "-p", str(policy),
                                      "--json"])
    assert result.exit_code == 0, result.output
    (vision,) = json.loads(result.output)["budgets"]
    assert vision["budget"] == "Vision" and vision["entities"] == [IMAGE_ID]
    assert vision["target_bytes"] == 1_000_000
    assert vision["rates"]["per_entity"][IMAGE_ID]["snapshots_per_hour"] > 0
    assert [th["entity"] for th in json.loads(result.output)["thresholds"]] == [IMAGE_ID]
    bad = CliRunner().invoke(cli, ["info", str(short_budget_ltm), "-p", "nope"])
    assert bad.exit_code == 2 and "error:" in bad.output
