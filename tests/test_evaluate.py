"""``robolethe evaluate``: one policy on one episode, through the real command (issue 13).

A tiny rendered episode (4 s, 160×120, a few seconds to make) is evaluated with queries every
0.5 s: the report's files, the baselines at the policy's bytes, ``none`` answering every
query, sleeps of an offline policy, and the refusals (not an episode, bad --every and
--sleep-every, an encoding policy without an encoder).
"""

from __future__ import annotations

import contextlib
import json
import shutil
from pathlib import Path
from typing import Any

import pytest
from click.testing import CliRunner, Result

from robolethe.cli import cli
from robolethe.eval.evaluate_report import FILES

EVERY = "0.5"


@pytest.fixture(scope="module")
def episode(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from robolethe.sim import simulate

    out = tmp_path_factory.mktemp("evaluate") / "tiny"
    simulate(4.0, 3, 23, out, resolution=(160, 120), progress=False, workers=1,
             contact_sheet=False)
    return out


def stderr_of(result: Result) -> str:
    """A CliRunner result's stderr (click 8.1 mixes it into the output)."""
    try:
        return str(result.stderr)
    except ValueError:
        return str(result.output)


def invoke(*args: str | Path) -> Result:
    """``robolethe ARGS`` through CliRunner; no exception but SystemExit may escape."""
    result = CliRunner().invoke(cli, [str(a) for a in args], catch_exceptions=True)
    assert result.exception is None or isinstance(result.exception, SystemExit), (
        result.output, result.exc_info)
    assert "Traceback" not in result.output
    return result


def evaluate(episode: Path, out: Path, policy: str, *extra: str) -> dict[str, Any]:
    result = invoke("evaluate", episode, "--policy", policy, "--every", EVERY, "-o", out, "-q",
                    *extra)
    assert result.exit_code == 0, result.output
    for name in FILES:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert f"report: {out / 'report.md'}" in result.stdout
    data: dict[str, Any] = json.loads((out / "results.json").read_text())
    return data


def test_the_report_compares_the_policy_with_both_baselines_at_its_bytes(
        episode: Path, tmp_path: Path) -> None:
    out = tmp_path / "t6"
    result = invoke("evaluate", episode, "--policy", "table1-6", "--every", EVERY, "-o", out,
                    "-q")
    assert result.exit_code == 0, result.output
    # The summary table on stdout: one column per method, the verdicts after it.
    assert "table1-6" in result.stdout and "uniform" in result.stdout
    assert "reservoir (5)" in result.stdout and "where-last-seen accuracy" in result.stdout
    assert "against the baselines at its bytes" in result.stdout
    data = json.loads((out / "results.json").read_text())
    assert data["policy"]["name"] == "table1-6" and data["settings"]["every_s"] == 0.5
    res = data["results"]
    assert res["policy"]["method"] == "table1-6" and res["uniform"]["method"] == "uniform"
    assert [r["params"]["seed"] for r in res["reservoir"]] == [0, 1, 2, 3, 4]
    assert res["policy"]["bytes_exact"] and 0 < res["policy"]["share_bytes"] < 1
    # The same stored bytes, entity by entity, within one snapshot (at the raw mean size).
    for eid, e in data["entities"].items():
        one = e["mean_raw_bytes_per_snapshot"] + 1
        kept = res["policy"]["kept_bytes"][eid]
        assert kept == e["kept_bytes"]
        assert abs(res["uniform"]["kept_bytes"][eid] - kept) <= one, eid
        for r in res["reservoir"]:
            assert abs(r["kept_bytes"][eid] - kept) <= one, (eid, r["params"])
        assert e["kept_snapshots"] + e["never_stored"] + e["deleted_at_a_sleep"] \
            == e["raw_snapshots"]
    n_entities = len(data["entities"])
    slack = sum(e["mean_raw_bytes_per_snapshot"] + 1 for e in data["entities"].values())
    total = sum(res["policy"]["kept_bytes"].values())
    assert abs(sum(res["uniform"]["kept_bytes"].values()) - total) <= slack
    assert n_entities == 3
    # Every query kind, for every method; the same where-last-seen queries of each.
    asked = res["policy"]["where_last_seen"]["queries"]
    assert asked > 0
    for r in (res["policy"], res["uniform"], *res["reservoir"]):
        assert r["where_last_seen"]["queries"] == asked
        assert {"precision", "recall"} <= set(r["scene_at_t"])
        assert {"median_m", "p95_m"} <= set(r["pose_at_t"])
        assert len(r["where_last_seen"]["by_age"]) == 4
    where = res["policy"]["where_last_seen"]
    assert len(data["failures"]) == where["incorrect"] + where["not_found"]
    paired = data["paired_where"]["uniform"]
    assert sum(paired.values()) == asked
    assert paired["policy_only"] + paired["both"] == where["correct"]
    keys = {m["key"] for m in data["comparison"]}
    assert {"where", "where_end", "scene_precision", "scene_recall", "pose_p95_m"} <= keys
    for m in data["comparison"]:
        assert m["vs_uniform"] in ("better", "worse", "same", "n/a")
    report = (out / "report.md").read_text()
    for needle in ("## What was kept", "## Queries", "error distribution",
                   "By age of the sighting", "timeline.png", "accuracy.png",
                   "does not know how this policy's parameters were chosen"):
        assert needle in report, needle


def test_none_answers_every_query_correctly(episode: Path, tmp_path: Path) -> None:
    out = tmp_path / "none"
    data = evaluate(episode, out, "none")
    pol = data["results"]["policy"]
    where = pol["where_last_seen"]
    assert where["queries"] > 0 and where["correct"] == where["queries"]
    assert where["incorrect"] == where["not_found"] == 0 and data["failures"] == []
    assert pol["share_bytes"] == pol["share_snapshots"] == 1.0
    assert pol["pose_at_t"]["missing"] == 0 and pol["pose_at_t"]["max_m"] == 0.0
    scene = pol["scene_at_t"]
    assert scene["true_positive"] == scene["method_objects"] == scene["raw_objects"]
    # At a share of 1 both baselines keep everything too, and tie.
    for r in (data["results"]["uniform"], *data["results"]["reservoir"]):
        assert r["share_snapshots"] == 1.0
        assert r["where_last_seen"]["correct"] == where["queries"]
    assert {m["vs_uniform"] for m in data["comparison"]} <= {"same", "n/a"}
    assert data["sleeps_s"] == [] and data["online_s"] == 0.0


def test_default_output_folder_and_the_sleeps_of_an_offline_policy(
        episode: Path, tmp_path: Path) -> None:
    with contextlib.chdir(tmp_path):
        result = invoke("evaluate", episode, "--policy", "table1-4", "--every", EVERY,
                        "--sleep-every", "1", "--reservoir-draws", "2", "-q")
    assert result.exit_code == 0, result.output
    out = tmp_path / "reports" / "evaluate" / f"{episode.name}-table1-4"
    for name in FILES:
        assert (out / name).is_file(), name
    data = json.loads((out / "results.json").read_text())
    # Sleeps at 1, 2 and 3 s of episode time and at its end.
    assert [round(s) for s in data["sleeps_s"][:3]] == [1, 2, 3] and len(data["sleeps_s"]) == 4
    assert data["settings"]["sleep_every_s"] == 1.0 and len(data["results"]["reservoir"]) == 2
    assert data["offline_s"] > 0
    deleted = sum(e["deleted_at_a_sleep"] for e in data["entities"].values())
    assert deleted > 0  # decay forgot at the sleeps (it has no online filter)
    assert sum(e["never_stored"] for e in data["entities"].values()) == 0
    assert "slept every 1 s" in (out / "report.md").read_text()


def _assert_refused(result: Result, *needles: str) -> None:
    assert result.exit_code == 2, result.output
    lines = [line for line in stderr_of(result).split("\n") if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), lines
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])


def test_anything_but_an_episode_is_refused_in_one_line(episode: Path, tmp_path: Path) -> None:
    ltm = tmp_path / "elsewhere.ltm"
    shutil.copy2(episode / "raw.ltm", ltm)
    no_meta = tmp_path / "no-meta"
    no_meta.mkdir()
    shutil.copy2(episode / "raw.ltm", no_meta / "raw.ltm")
    empty = tmp_path / "empty"
    empty.mkdir()
    out = tmp_path / "out"
    for path, needle in ((ltm, "is an LTM file, not an episode folder"),
                         (episode / "raw.ltm", "not an episode folder"),
                         (no_meta, "no episode.json"), (empty, "no raw.ltm"),
                         (tmp_path / "missing", "no such episode folder")):
        result = invoke("evaluate", path, "--policy", "table1-6", "-o", out)
        _assert_refused(result, needle, "robolethe simulate", "object")
    assert not out.exists()


@pytest.mark.parametrize("option,value", [
    ("--every", "0"), ("--every", "-2"), ("--every", "nan"), ("--every", "inf"),
    ("--every", "0.01"), ("--every", "abc"), ("--every", "1e9"),
    ("--sleep-every", "0"), ("--sleep-every", "-60"), ("--sleep-every", "nan"),
    ("--sleep-every", "0.5"), ("--sleep-every", "1e400"), ("--sleep-every", ""),
])
def test_bad_every_and_sleep_every_are_refused(episode: Path, tmp_path: Path, option: str,
                                               value: str) -> None:
    out = tmp_path / "out"
    result = invoke("evaluate", episode, "--policy", "table1-4", option, value, "-o", out)
    assert result.exit_code == 2, result.output
    lines = [line for line in stderr_of(result).split("\n") if line.strip()]
    assert lines[0].startswith("error: ") and option in lines[0], lines
    assert lines[1:] == ["usage: robolethe evaluate --help"] or lines[1:] == [], lines
    assert not out.exists()


def test_a_policy_that_encodes_needs_an_encoder(episode: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    _assert_refused(invoke("evaluate", episode, "--policy", "table1-16", "-o", out),
                    "--encoder")
    _assert_refused(invoke("evaluate", episode, "--policy", "nope", "-o", out), "nope")
    assert not out.exists()


@pytest.mark.slow
def test_the_household_demo_puts_a_budget_beside_uniform_and_the_paper(tmp_path):
    """`make demo` in small: a 4 s episode, the budget and a paper row without an encoder."""
    from robolethe.demo.household import DEMO_BUDGET, run_household_demo

    report = run_household_demo(tmp_path / "demo", "table1-6", duration_s=4.0)
    text = report.read_text()
    assert f"budget-{100 * DEMO_BUDGET:g}pct" in text and "table1-6" in text
    assert "uniform subsampling at its bytes" in text and "reservoir sampling" in text
    for sub in ("budget", "table1-6"):
        assert (tmp_path / "demo" / sub / "report.md").is_file()
        assert (tmp_path / "demo" / sub / "timeline.png").stat().st_size > 5_000
    data = json.loads((tmp_path / "demo" / "budget" / "results.json").read_text())
    # The budget holds: at most its share of the raw bytes at the end (after the last sleep).
    assert data["results"]["policy"]["share_bytes"] <= DEMO_BUDGET + 1e-9
    assert data["results"]["policy"]["peak_over_end"] >= 1.0
