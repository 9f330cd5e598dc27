"""Accuracy–storage curves and the held-out protocol (eval.curves, eval.curves_report)."""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from helpers import JOINTS, MODELS, Built
from robolethe.episode import POSE_ID, VISION_ID
from robolethe.eval import curves as C
from robolethe.eval import queries as Q
from robolethe.eval.curves_report import markdown, write_curves_report
from robolethe.eval.rows import ROWS, policy_for

S = 1_000_000_000


@pytest.fixture(scope="module")
def episodes(tiny_episode: Built, tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """helpers.write_episode's tiny raw episodes of seeds 0 and 1."""
    root = tmp_path_factory.mktemp("curves")
    return [tiny_episode(root / f"ep{seed}", seed) for seed in (0, 1)]


@pytest.fixture(scope="module")
def detector() -> Q.FrameDetector:
    return Q.FrameDetector.colour_pairs(MODELS)


def _same(a: Q.Lifetimes, b: Q.Lifetimes) -> bool:
    return set(a.entities) == set(b.entities) and all(
        np.array_equal(a.entities[e].stored, b.entities[e].stored)
        and np.array_equal(a.entities[e].died, b.entities[e].died) for e in a.entities)


# --- settings and lifetimes ------------------------------------------------------------------


def test_row_settings_sweep_the_grid_and_walk_the_diagonal() -> None:
    one = C.row_settings(1, {"frequency": (100.0, 400.0)})
    assert [s.params for s in one] == [{"frequency": 100.0}, {"frequency": 200.0},
                                       {"frequency": 400.0}]
    assert [s.paper for s in one] == [False, True, False]  # the paper's value is added
    grids = {"frequency": (50.0, 200.0, 800.0), "mse": (50.0, 100.0, 200.0),
             "decay": (1.3, 1.679), "latent": (0.1,)}
    diag = C.row_settings(16, grids, steps=(-1, 0, 1, 2))
    assert [s.params for s in diag] == [
        {"frequency": 50.0, "mse": 50.0, "decay": 1.3, "latent": 0.1},
        {"frequency": 200.0, "mse": 100.0, "decay": 1.679, "latent": 0.1},
        {"frequency": 800.0, "mse": 200.0, "decay": 1.679, "latent": 0.1},  # clipped
    ]  # step 2 clips to step 1's values: dropped
    assert [s.paper for s in diag] == [False, True, False]
    assert all(s.needs_encoder() for s in diag) and not one[0].needs_encoder()
    every = C.default_settings(shares=(0.01, 0.1), rows=(1, 16), grids=grids)
    assert {s.family for s in every} == {"uniform", "reservoir", "table1-1", "table1-16",
                                         "budget fill=2", "budget fill=4"}
    assert [s.params["share"] for s in every if s.family == "budget fill=4"] == list(
        C.BUDGET_SHARES)
    assert {s.family for s in C.default_settings(shares=(0.01,), rows=(1,), grids=grids,
                                                 budget_fills=())} == {
        "uniform", "reservoir", "table1-1"}
    assert len({s.key for s in every}) == len(every)
    assert C.Setting.from_json(json.loads(json.dumps(diag[0].to_json()))) == diag[0]


@pytest.mark.parametrize(("number", "params"), [
    (7, {"frequency": 200.0, "decay": 1.679}),
    (12, {"mse": 100.0, "decay": 1.5}),
    # δ_wait 3.2 s: the last stored snapshot (6.4 s) is before the sleep at 7.5 s, which the
    # replay of only the stored snapshots still makes (it sleeps up to the episode's end).
    (7, {"frequency": 3200.0, "decay": 1.3}),
])
def test_staged_rows_equal_the_full_replay(episodes: list[Path], detector: Q.FrameDetector,
                                           number: int, params: dict[str, float]) -> None:
    raw = Q.load_raw(episodes[0])
    from robolethe.episode import iter_episode

    stream = list(iter_episode(episodes[0]))
    cache: dict[str, Any] = {}
    staged, key = C.row_lifetimes(raw, stream, number, params, sleep_every_s=2.5,
                                  online_cache=cache, detector=detector)
    full = Q.policy_lifetimes(raw, policy_for(ROWS[number], params), stream=stream,
                              sleep_every_s=2.5)
    assert _same(staged, full) and staged.final_nbytes == full.final_nbytes
    assert staged.online_s > 0 and staged.sleeps_ns == full.sleeps_ns
    assert key is not None  # the online stage is shared, never replayed in full
    if params.get("frequency") == 3200.0:
        assert staged.sleeps_ns[-2] > max(int(life.times[life.stored][-1])
                                          for life in staged.entities.values()
                                          if life.stored.any())
        return
    assert any(life.died.min() < Q.NEVER for life in staged.entities.values())
    # Another decay on the same online filters reuses the online stage.
    again, key2 = C.row_lifetimes(raw, stream, number, {**params, "decay": 2.1},
                                  sleep_every_s=2.5, online_cache=cache, detector=detector)
    assert key2 == key and cache[key].uses == 2
    assert _same(again, Q.policy_lifetimes(raw, policy_for(ROWS[number],
                                                           {**params, "decay": 2.1}),
                                           stream=stream, sleep_every_s=2.5))


def test_the_caching_encoder_encodes_each_frame_once(tiny_encoder: Any) -> None:
    from robolethe.encoders.wae import TrainedEncoder

    base = tiny_encoder  # untrained, 16 px, 8-d
    model = C.caching_encoder(base)
    assert isinstance(model, TrainedEncoder) and model.content_hash == base.content_hash
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 255, (5, 24, 32, 3), dtype=np.uint8)
    first = model.encode(frames[:3])
    both = model.encode(np.concatenate([frames[1:3], frames[1:2], frames[3:]]))
    assert model.encoded == 5 and model.reused == 3
    assert np.allclose(first, base.encode(frames[:3]), atol=1e-5)
    assert np.allclose(both[3:], base.encode(frames[3:]), atol=1e-5)
    assert np.array_equal(both[0], first[1]) and np.array_equal(both[2], first[1])


# --- the held-out protocol -------------------------------------------------------------------


def _pt(episode: str, key: str, share: float, end: float, where: float | None = None,
        family: str = "f") -> dict[str, Any]:
    metrics = {k: None for k in C.METRICS}
    metrics.update(end=end, where=end if where is None else where)
    return {"episode": episode, "family": family, "key": key, "kind": "row", "row": None,
            "params": {"x": share}, "paper": False, "share_bytes": share,
            "share_snapshots": share, "metrics": metrics, "end": {"queries": 1, "correct": 1},
            "uniform_same_bytes": {"share_bytes": share, "share_snapshots": share,
                                   "metrics": {**metrics, "end": 0.5, "where": 0.5}},
            "wall": {"lifetimes_s": 0.0, "evaluate_s": 0.0, "uniform_s": 0.0}}


class _Sealed(dict[str, Any]):
    """A point whose values (all but its episode and family) must not be read."""

    def __getitem__(self, key: str) -> Any:
        if key not in ("episode", "family"):
            raise AssertionError(f"read {key!r} of a test episode's point")
        return super().__getitem__(key)

    def get(self, key: str, default: Any = None) -> Any:
        return self[key]


def test_the_held_out_choice_never_looks_at_test_episodes() -> None:
    train = [_pt(e, k, s, a) for e, k, s, a in (
        ("tr1", "a", 0.5, 1.0), ("tr1", "b", 0.3, 1.0), ("tr1", "c", 0.1, 0.9),
        ("tr2", "a", 0.5, 1.0), ("tr2", "b", 0.3, 1.0), ("tr2", "c", 0.1, 1.0))]
    # On the test episode the more aggressive c would pass and the chosen b fails.
    test = [_pt("te", k, s, a) for k, s, a in (("a", 0.5, 1.0), ("b", 0.3, 0.8),
                                               ("c", 0.1, 1.0))]
    assert C.choose(train, "f", ["tr1", "tr2"]) == "b"
    assert C.choose(train + test, "f", ["tr1", "tr2"]) == "b"
    sealed = train + [_Sealed(p) for p in test]
    assert C.choose(sealed, "f", ["tr1", "tr2"]) == "b"
    # ... and the oracle on the test episode would have chosen c.
    assert C.choose(train + test, "f", ["te"]) == "c"
    (end, where) = C.held_out(train + test, ["tr1", "tr2"], ["te"],
                              targets={"end": 1.0, "where": 0.9})
    assert where["setting"] == "c"  # c's 0.9 on tr1 reaches 0.9
    assert end["setting"] == "b" and [r["passes"] for r in end["test"]] == [False]
    assert end["test"][0]["uniform_same_bytes"]["value"] == 0.5
    assert [r["episode"] for r in end["train"]] == ["tr1", "tr2"]
    # A setting missing on one training episode is no candidate; none passing: None.
    assert C.choose(train[:-1], "f", ["tr1", "tr2"]) == "b"
    assert C.choose(train, "f", ["tr1", "tr2"], target=1.01) is None
    assert C.choose(train, "f", []) is None


def test_leave_one_out_chooses_on_the_other_episodes() -> None:
    # Each episode tolerates a different most aggressive setting: a ≥ b ≥ c in kept share.
    ok = {"e1": {"a", "b", "c"}, "e2": {"a", "b"}, "e3": {"a"}}
    shares = {"a": 0.5, "b": 0.3, "c": 0.1}
    points = [_pt(e, k, shares[k], 1.0 if k in ok[e] else 0.0, family="table1-1")
              for e in ok for k in shares]
    points += [_pt("te", k, shares[k], 1.0, family="table1-1") for k in shares]
    (t_where, t_end) = C.table1(points, ["e1", "e2", "e3"], ["te"])
    assert t_end["row"] == 1 and t_end["criterion"] == "end"
    oracle = {o["episode"]: o["setting"] for o in t_end["oracle"]}
    assert oracle == {"e1": "c", "e2": "b", "e3": "a", "te": "c"}
    loo = {r["episode"]: (r["setting"], r["chosen_on"], r["passes"]) for r in t_end["loo"]}
    assert loo == {"e1": ("a", ["e2", "e3"], True), "e2": ("a", ["e1", "e3"], True),
                   "e3": ("b", ["e1", "e2"], False)}
    assert t_end["held_out_setting"] == "a" and t_end["held_out"][0]["passes"]
    # One training episode: no LOO choice.
    (_, single) = C.table1(points, ["e1"], ["te"])
    assert [r["setting"] for r in single["loo"]] == [None]


# --- end to end on tiny episodes -------------------------------------------------------------


def _settings() -> list[C.Setting]:
    return (C.share_settings("uniform", (0.02, 0.1, 0.5, 1.0))
            + C.share_settings("reservoir", (0.02, 0.1, 0.5), seed=1)
            + C.row_settings(1, {"frequency": (400.0, 1600.0)})
            + C.row_settings(7, {"frequency": (200.0, 800.0), "decay": (1.3, 1.679)},
                             steps=(0, 1))
            + C.row_settings(5, {"latent": (0.1,)})
            + C.budget_settings((0.2,), (1.0, 3.0))
            + C.policy_settings(["table1-6"]))


@pytest.fixture(scope="module")
def curves(episodes: list[Path], detector: Q.FrameDetector) -> dict[str, Any]:
    parts = [C.run_episode(ep, _settings(), detector=detector, every_s=1.0,
                           sleep_every_s=2.5) for ep in episodes]
    return C.combine(parts, train=["ep0"], test=["ep1"])


def test_curves_hold_every_method(curves: dict[str, Any], tmp_path: Path) -> None:
    settings = _settings()
    latent = {s.key for s in settings if s.family == "table1-5"}
    assert {s["key"] for s in curves["skipped"]} == latent  # no encoder given
    assert all("encoder" in s["reason"] for s in curves["skipped"])
    ran = [s for s in settings if s.key not in latent]
    for ep in ("ep0", "ep1"):
        keys = [p["key"] for p in curves["points"] if p["episode"] == ep]
        assert keys == [s.key for s in ran]
    families = {s.family for s in ran}
    assert families == {"uniform", "reservoir", "table1-1", "table1-7", "policy:table1-6",
                        "budget fill=1", "budget fill=3"}
    for metric in C.AUC_METRICS:
        assert set(curves["auc_mean"][metric]) == families
    by_key = {(p["episode"], p["key"]): p for p in curves["points"]}
    full = by_key[("ep0", "uniform share=1")]
    assert full["share_bytes"] == 1.0 and full["metrics"]["where"] == 1.0
    assert full["uniform_same_bytes"] is None
    paper7 = by_key[("ep0", "table1-7 frequency=200 decay=1.679")]
    assert paper7["paper"] and paper7["uniform_same_bytes"]["share_bytes"] == pytest.approx(
        paper7["share_bytes"], abs=0.02)
    assert paper7["offline_s"] > 0 and 0 < paper7["share_bytes"] < 1

    path = write_curves_report(curves, tmp_path, {"note": "tiny"})
    data = json.loads((tmp_path / "results.json").read_text())
    assert {p["key"] for p in data["points"]} == {s.key for s in ran}
    assert {p["family"] for p in data["points"]} == families
    assert data["extra"] == {"note": "tiny"}
    assert (tmp_path / "curves.png").stat().st_size > 10_000
    assert (tmp_path / "curves-ep0.png").is_file() and (tmp_path / "curves-ep1.png").is_file()
    text = path.read_text()
    assert text == markdown(data)
    for family in families:
        assert f"| {family} |" in text
    assert "table1-5" in text and "encoder" in text  # listed as skipped


def test_budget_settings_hold_their_cap_after_every_sleep(curves: dict[str, Any],
                                                          episodes: list[Path]) -> None:
    raw = Q.load_raw(episodes[1])
    for fill in (1.0, 3.0):
        p = next(p for p in curves["points"]
                 if p["episode"] == "ep1" and p["family"] == f"budget fill={fill:g}")
        assert p["kind"] == "budget" and p["params"] == {"share": 0.2, "fill": fill}
        # The cap is 20 % of the raw bytes; at the end (after the last sleep) it holds.
        assert 0 < p["share_bytes"] <= 0.2 + 1e-9
        assert p["peak_over_end"] >= 1.0
        assert p["uniform_same_bytes"]["share_bytes"] == pytest.approx(p["share_bytes"],
                                                                       abs=0.02)
    fill3 = next(p for p in curves["points"]
                 if p["episode"] == "ep1" and p["family"] == "budget fill=3")
    # Keeping 3 × the budget online and evicting at the sleeps overshoots the cap between
    # two sleeps (reported, not hidden).
    assert fill3["peak_over_end"] > 1.05
    assert raw.total_nbytes > 0
    rates = C.fill_rates(raw)
    assert rates == pytest.approx({VISION_ID: 10.0, POSE_ID: 20.0, JOINTS: 10.0}, rel=1e-3)
    caps = C.share_caps(raw, 0.1)
    assert caps == {e: round(0.1 * n) for e, n in raw.nbytes.items()}
    pol = C.fill_policy(caps, 0.05, rates, name="b")
    assert pol.budget is not None and pol.budget.bytes == sum(caps.values()) and pol.has_offline
    for eid, hz in rates.items():
        b = pol.budget_for(eid)
        assert b is not None and b.snapshots_per_hour == pytest.approx(0.05 * hz * 3600)
        assert b.bytes == caps[eid]
    with pytest.raises(ValueError, match="online share"):
        C.fill_policy(caps, 0.0, rates)
    with pytest.raises(ValueError, match="recording rate"):
        C.fill_policy(caps, 0.1, {VISION_ID: 0.0})
    with pytest.raises(ValueError, match="at least one byte"):
        C.fill_policy({VISION_ID: 0}, 0.1, rates)
    with pytest.raises(ValueError, match="budget needs"):
        C.Setting("budget fill=0.5", "x", "budget", {"share": 0.1, "fill": 0.5})
    text = markdown(curves)
    assert "## Budgets on the report episodes" in text and "budget fill=3" in text
    assert "where-last-seen rel. reservoir" in text
    rel = curves["auc"]["ep1"]["where"]["budget fill=3"]
    assert "relative_reservoir" in rel
    # At the most bytes held at any time, the budget's points move right (peak > end): its
    # area relative to uniform there is not above the one at the end bytes.
    at_peak = curves["auc_peak"]["ep1"]["budget fill=3"]
    assert set(at_peak) == {"relative_uniform", "relative_reservoir"}
    assert set(C.peak_auc(curves["points"])["ep1"]["uniform"]) == {"relative_reservoir"}
    full = [p for p in curves["points"] if p["family"] == "uniform"]
    assert all(p["peak_over_end"] == pytest.approx(1.0) for p in full)
    assert "at peak bytes: rel. uniform" in text


def test_auc_relative_to_uniform_is_one_for_uniform(curves: dict[str, Any]) -> None:
    for ep, per_metric in curves["auc"].items():
        for metric, per in per_metric.items():
            u = per["uniform"]
            if metric == "pose_p95_m" and not u["area"]:
                assert u["relative"] is None and u["difference"] == 0.0
            else:
                assert u["relative"] == 1.0, (ep, metric)
            assert u["difference"] == 0.0
    assert curves["auc_mean"]["where"]["uniform"]["relative"] == 1.0
    assert curves["auc_mean"]["where"]["uniform"]["episodes"] == ["ep1"]
    # A method's relative area is its area over uniform's on the same range.
    r = curves["auc"]["ep1"]["where"]["reservoir"]
    assert r["relative"] == pytest.approx(r["area"] / r["uniform_area"])


def test_the_held_out_tables_come_from_the_training_episode(curves: dict[str, Any]) -> None:
    for h in curves["held_out"]:
        if h["setting"] is None:
            continue
        assert [r["episode"] for r in h["train"]] == ["ep0"]
        assert all(r["passes"] for r in h["train"])
        assert [r["episode"] for r in h["test"]] == ["ep1"]
        assert h["setting"] == C.choose(curves["points"], h["family"], ["ep0"],
                                        h["criterion"], h["target"])
    rows = {(t["row"], t["criterion"]) for t in curves["table1"]}
    assert rows == {(1, "where"), (1, "end"), (7, "where"), (7, "end")}


def test_combine_refuses_bad_splits(curves: dict[str, Any]) -> None:
    part = {"episode": {"name": "x"}, "points": [], "skipped": [], "auc": {}, "timings": {}}
    with pytest.raises(ValueError, match="both"):
        C.combine([part, {**part, "episode": {"name": "y"}}], train=["x"], test=["x"])
    with pytest.raises(ValueError, match="no results"):
        C.combine([part], train=["x"], test=["z"])
    with pytest.raises(ValueError, match="same episode"):
        C.combine([part, part])


def _sealed_points(points: Iterable[Mapping[str, Any]], sealed: str) -> list[Any]:
    return [_Sealed(p) if p["episode"] == sealed else p for p in points]


def test_held_out_reads_test_points_only_to_report(curves: dict[str, Any]) -> None:
    # Sealing the test episode's points breaks only the report of the choice, never the
    # choice: choose() on the training episode with sealed test points gives the same keys.
    sealed = _sealed_points(curves["points"], "ep1")
    for h in curves["held_out"]:
        assert C.choose(sealed, h["family"], ["ep0"], h["criterion"], h["target"]) \
            == h["setting"]


def test_run_curves_writes_and_reuses_episode_parts(episodes: list[Path],
                                                    tmp_path: Path) -> None:
    for ep in episodes:  # the default detector reads the objects from episode.json
        (ep / "episode.json").write_text(json.dumps({"objects": [
            {"name": m.name, "primary_rgb": list(m.primary_rgb),
             "secondary_rgb": list(m.secondary_rgb)} for m in MODELS]}))
    settings = C.share_settings("uniform", (0.1, 1.0)) + C.row_settings(
        1, {"frequency": (800.0,)})
    logged: list[str] = []
    first = C.run_curves(episodes, settings, train=["ep0"], test=["ep1"], every_s=1.0,
                         parts_dir=tmp_path / "parts", log=logged.append)
    assert sorted(p.name for p in (tmp_path / "parts").iterdir()) == ["ep0.json", "ep1.json"]
    assert not any("reusing" in line for line in logged)
    again = C.run_curves(episodes, settings, train=["ep0"], test=["ep1"], every_s=1.0,
                         parts_dir=tmp_path / "parts", log=logged.append)
    assert sum("reusing" in line for line in logged) == 2
    assert again["points"] == first["points"] and again["held_out"] == first["held_out"]
    # Other options are another run: the parts are not reused.
    other = C.run_curves(episodes, settings, every_s=2.0, parts_dir=tmp_path / "parts")
    assert other["train"] == ["ep0", "ep1"] and other["test"] == []
    assert {p["episode"] for p in other["points"]} == {"ep0", "ep1"}
    assert all(p["where"]["per_query"] != q["where"]["per_query"]
               for p, q in zip(other["points"], first["points"], strict=True)
               if p["key"] == "uniform share=0.1")


@pytest.mark.slow
def test_experiment_curves_through_the_cli(tmp_path: Path) -> None:
    import subprocess
    import sys

    from robolethe.sim import simulate

    episodes = [simulate(6.0, seed, 6, tmp_path / f"sim{seed}", resolution=(64, 48),
                         progress=False, workers=1) for seed in (1, 2)]
    out = tmp_path / "out"
    done = subprocess.run(
        [sys.executable, "-m", "robolethe.cli", "experiment", "--curves", "--train",
         str(episodes[0]), "--test", str(episodes[1]), "--rows", "1,2", "--quick",
         "--every", "2", "--sleep-every", "4", "--encoder-steps", "5", "-o", str(out), "-q"],
        capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "Traceback" not in done.stderr
    results = json.loads((out / "results.json").read_text())
    assert (out / "curves.png").stat().st_size > 0 and (out / "curves.md").exists()
    text = json.dumps(results)
    for family in ("uniform", "reservoir", "table1-1", "table1-2", "budget fill=4"):
        assert family in text
    # The smallest caps of a 6 s episode hold less than one frame: listed, not run.
    small = [s for s in results["skipped"] if s["family"].startswith("budget ")]
    assert small and all("too short for this budget" in s["reason"] for s in small)
    assert any(p["kind"] == "budget" for p in results["points"])
    bad = subprocess.run([sys.executable, "-m", "robolethe.cli", "experiment", "--train",
                          str(episodes[0]), "-o", str(tmp_path / "x")],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and bad.stderr.startswith("error:"), bad.stderr
