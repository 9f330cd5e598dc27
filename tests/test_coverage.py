"""The budget's coverage trace: every stretch of an entity's past keeps a snapshot, coarser
with age, within the same bytes; the ledger names it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from robolethe.budget import COVERAGE_SHARE, Budget, coverage_edges
from robolethe.errors import PolicyError
from robolethe.feed import SleepSchedule, feed
from robolethe.memory import Memory
from robolethe.offline.sleep import sleep
from robolethe.policy import Policy
from robolethe.recall import open_ltm

S = 1_000_000_000
JOINTS = "RobotState/Proprioception/robot/joints"


@pytest.mark.parametrize(("age_s", "ratio", "cap"), [(40, 0.1, 4), (40, 0.1, 20),
                                                     (8 * 3600, 0.1, 100),
                                                     (8 * 3600, 0.25, 8000), (1, 1.0, 2)])
def test_spans_cover_the_past_grow_with_age_and_fit_the_cap(age_s: int, ratio: float,
                                                            cap: int) -> None:
    edges = coverage_edges(age_s * S, ratio, cap)
    assert edges is not None
    spans = np.diff(edges)
    assert edges[0] == 0 and edges[-1] > age_s * S
    assert 1 <= spans.size <= cap
    assert bool(np.all(spans[1:] >= spans[:-1] - 1))  # never shorter with age (ceil: ±1 ns)
    # each span is max(s0, ratio × its start age)
    s0 = spans[0]
    assert np.allclose(spans[1:], np.maximum(s0, ratio * np.asarray(edges[1:-1])), atol=2)


def test_nothing_to_cover() -> None:
    assert coverage_edges(10 * S, 0.1, 1) is None
    assert coverage_edges(0, 0.1, 50) is None


@pytest.mark.parametrize("bad", [0, -0.1, 11, float("inf"), float("nan"), True, "0.1"])
def test_a_bad_ratio_is_one_line_naming_the_key(bad: object) -> None:
    with pytest.raises(PolicyError, match="coverage"):
        Budget.from_table({"bytes": "1%", "coverage": bad}, "[budget]")


def test_false_turns_it_off_and_policy_show_says_it() -> None:
    assert Budget.from_table({"bytes": "1%", "coverage": False}, "b").coverage is None
    on = Budget.from_table({"bytes": "1%", "coverage": 0.1}, "b")
    assert on.coverage == 0.1
    assert "a trace of every stretch of the past" in on.describe()


def _policy(coverage: str) -> Policy:
    return Policy.from_toml(f"""
name = "joints-budget"
[[rule]]
match = "RobotState"
[rule.budget]
bytes = "4%"
{coverage}
""", origin="test")


def _joints(n: int, every_ns: int) -> list[tuple[str, int, dict[str, np.ndarray]]]:
    rng = np.random.default_rng(0)
    # the recent past changes fastest: the value keeps it and thins the old stretch
    return [(JOINTS, i * every_ns, {"positions": rng.normal(size=6) * (1 + 9 * i / n)})
            for i in range(n)]


def _kept_and_ledger(path: Path) -> tuple[np.ndarray, list[tuple[int, str, bool]]]:
    with open_ltm(path) as store:
        return store.times(JOINTS), [(r.time_ns, r.mechanism, r.kept)
                                     for r in store.ledger(JOINTS)]


def test_every_span_keeps_a_snapshot_within_the_same_budget(tmp_path: Path) -> None:
    items = _joints(2000, S // 10)  # 200 s at 10 Hz
    for name, cov in (("off", ""), ("on", "coverage = 0.1")):
        with Memory(tmp_path / f"{name}.ltm", policy=_policy(cov), capacity=0) as mem:
            feed(mem, items, schedule=SleepSchedule.every(20.0, start_ns=0))
    off, _ = _kept_and_ledger(tmp_path / "off.ltm")
    on, ledger = _kept_and_ledger(tmp_path / "on.ltm")
    with open_ltm(tmp_path / "on.ltm") as a, open_ltm(tmp_path / "off.ltm") as b:
        on_bytes, off_bytes = a.info(JOINTS).stored_nbytes, b.info(JOINTS).stored_nbytes
    raw_bytes = off_bytes * 2000 / off.size
    assert on_bytes <= 0.04 * raw_bytes * 1.05  # the same budget (estimated raw bytes)

    newest = int(items[-1][1])
    cap = int(COVERAGE_SHARE * on.size)  # about: half the entity's budget, in snapshots
    edges = coverage_edges(newest, 0.1, cap)
    assert edges is not None
    spans_on = np.unique(np.searchsorted(edges, newest - on, side="right") - 1)
    spans_off = np.unique(np.searchsorted(edges, newest - off, side="right") - 1)
    n_spans = len(edges) - 1
    assert spans_on.size >= n_spans - 1  # every span but at most the one the cap shifted
    assert spans_off.size < spans_on.size  # the value alone leaves stretches empty
    covered = [t for t, m, kept in ledger if m == "coverage"]
    assert covered and all(kept for _, m, kept in ledger if m == "coverage")
    assert set(covered) & set(on.tolist())  # the ledger names kept snapshots


def test_the_sleep_report_counts_what_coverage_kept(tmp_path: Path) -> None:
    with Memory(tmp_path / "m.ltm", policy=_policy("coverage = 0.1"), capacity=0) as mem:
        feed(mem, _joints(1500, S // 10))
    report = sleep(tmp_path / "m.ltm", _policy("coverage = 0.1"), progress=False)
    assert report.covered[JOINTS] > 0
    assert report.to_json()["budget"]["covered"] == report.covered


@pytest.mark.parametrize("bad", [-0.5, 11, float("nan"), True, "0"])
def test_a_bad_age_decay_is_one_line_naming_the_key(bad: object) -> None:
    with pytest.raises(PolicyError, match="age_decay"):
        Budget.from_table({"bytes": "1%", "age_decay": bad}, "[budget]")


def test_age_decay_zero_weighs_every_age_alike(tmp_path: Path) -> None:
    """d = 0 keeps more of the far past than the default d = 0.5, at the same budget."""
    items = _joints(2000, S // 10)
    old_share = {}
    for name, extra in (("default", ""), ("flat", "age_decay = 0")):
        with Memory(tmp_path / f"{name}.ltm", policy=_policy(extra), capacity=0) as mem:
            feed(mem, items, schedule=SleepSchedule.every(20.0, start_ns=0))
        kept, _ = _kept_and_ledger(tmp_path / f"{name}.ltm")
        old_share[name] = float(np.mean(kept < 100 * S))  # the first half of the 200 s
    assert old_share["flat"] > old_share["default"]
    assert "every age alike" in Budget.from_table({"bytes": "1%", "age_decay": 0},
                                                  "b").describe()


def test_sleep_says_what_the_trace_kept(tmp_path: Path) -> None:
    from click.testing import CliRunner

    from robolethe.cli import cli

    toml = tmp_path / "p.toml"
    toml.write_text('name = "joints-budget"\n[[rule]]\nmatch = "RobotState"\n[rule.budget]\n'
                    'bytes = "4%"\ncoverage = 0.1\n')
    with Memory(tmp_path / "m.ltm", policy="none", capacity=0) as mem:
        feed(mem, _joints(1500, S // 10))
    result = CliRunner().invoke(cli, ["sleep", str(tmp_path / "m.ltm"), "--policy", str(toml)])
    assert result.exception is None, result.output
    assert result.exit_code == 0
    assert f"coverage {JOINTS}: kept " in result.output
    assert "the value alone would have evicted" in result.output
