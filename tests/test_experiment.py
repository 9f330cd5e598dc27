"""The experiment pipeline on a short rendered episode (seconds, 160×120)."""

from __future__ import annotations

import json

import pytest

from robolethe.eval.experiment import (
    Config,
    Runner,
    detector_for_episode,
    load_episode,
    run_experiment,
)
from robolethe.eval.report import write_report
from robolethe.eval.rows import ROWS


@pytest.fixture(scope="module")
def episode(tmp_path_factory):
    from robolethe.sim import simulate

    out = tmp_path_factory.mktemp("ep") / "ep"
    simulate(6.0, 3, 40, out, resolution=(160, 120), progress=False, workers=1,
             contact_sheet=False)
    return out


def test_cached_detections_give_the_same_answers(episode, tmp_path):
    results = {}
    for cached in (True, False):
        ep = load_episode(episode)
        runner = Runner(tmp_path / str(cached), None, detector_for_episode, progress=False,
                        cache_detections=cached)
        results[cached] = [runner.run(ep, ROWS[r], p).score.to_json()
                           for r, p in ((1, {"frequency": 400.0}), (2, {"mse": 100.0}),
                                        (4, {"decay": 1.679}),
                                        (6, {"frequency": 200.0, "mse": 50.0}))]
        if cached:
            assert len(ep.cache) > 0
    assert results[True] == results[False]


def test_experiment_runs_rows_and_writes_the_report(episode, tmp_path):
    ep = load_episode(episode)
    runner = Runner(tmp_path, None, detector_for_episode, progress=False)
    config = Config(grids={"frequency": (200.0, 800.0), "mse": (50.0, 400.0), "cosine": (0.05,),
                           "decay": (1.5, 2.1), "latent": (0.1,)},
                    rows=(1, 2, 4, 6), end_to_end=True)
    results = run_experiment([ep], runner, config, log=lambda _: None)
    assert [m["row"] for m in results["final"]] == [1, 2, 4, 6]
    for m in results["final"]:
        swept = [s for s in results["sweep"] if s["row"] == m["row"]]
        all_correct = [s for s in swept if s["score"]["correct"] == s["score"]["total"] > 0]
        # "final": the sweep found a setting that localises every object, and the row reports
        # the most aggressive one; otherwise the paper's setting, marked as not 100 %.
        if all_correct:
            assert m["stage"] == "final"
            best = min(all_correct, key=lambda s: (s["share"]["total"],
                                                   s["share"].get("Vision", 0)))
            assert m["params"] == best["params"]
            assert m["score"]["correct"] == m["score"]["total"] > 0
        else:
            assert m["stage"] == "final-not-100"
            assert m["params"] == dict(ROWS[m["row"]].params)
            assert m["score"]["correct"] < m["score"]["total"]
        # The end-to-end rerun reproduces the staged run of the same setting.
        staged = next(s for s in swept if s["params"] == m["params"])
        assert (m["kept"], m["score"]) == (staged["kept"], staged["score"])
        assert 0 < m["share"]["total"] <= 1
    # Not vacuous: on this episode a 200 ms frequency filter alone, and with MSE, still finds
    # every object the reference does.
    stages = {m["row"]: m["stage"] for m in results["final"]}
    assert stages[1] == stages[6] == "final", stages
    assert len(results["uniform"]) == 4
    report = write_report(results, tmp_path / "out")
    text = report.read_text()
    assert "| 6 | freq + MSE |" in text and "Fig. 4" in text
    assert (tmp_path / "out" / "fig4_mse_dmin.png").exists()
    assert json.loads((tmp_path / "out" / "results.json").read_text())["final"]
