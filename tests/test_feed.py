"""The one replay core (robolethe.feed): commit order, the sleep schedule, refusals."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from robolethe.errors import OutOfOrderError, SnapshotError
from robolethe.feed import Item, SleepSchedule, feed
from robolethe.memory import Memory

S = 1_000_000_000


def _joints(n: int, start_ns: int = 0, every_ns: int = S // 10) -> list[Item]:
    return [("RobotState/Proprioception/robot/joints", start_ns + i * every_ns,
             {"positions": np.full(3, float(i), np.float64)}) for i in range(n)]


def test_every_snapshot_is_committed_and_flushed(tmp_path: Path) -> None:
    with Memory(tmp_path / "m.ltm", policy="none", capacity=5) as mem:
        report = feed(mem, _joints(12))
        assert report.committed == 12
        assert report.sleeps == []
        assert mem.store.count("RobotState/Proprioception/robot/joints") == 12


def test_sleeps_at_every_period_before_the_next_snapshot_and_at_the_end(tmp_path: Path) -> None:
    seen: list[tuple[int, int]] = []
    with Memory(tmp_path / "m.ltm", policy="none", capacity=100) as mem:
        def sleep(now_ns: int) -> float:
            # the working memory was flushed: every snapshot up to now is in the store
            seen.append((now_ns, mem.store.count("RobotState/Proprioception/robot/joints")))
            return 0.25

        report = feed(mem, _joints(25), sleep=sleep,  # 0 … 2.4 s
                      schedule=SleepSchedule.every(1.0, start_ns=0, until_ns=4 * S))
    # periodic at 1, 2 s (reached), 3 s (after the stream, up to until_ns), then the end
    assert report.sleeps == [1 * S, 2 * S, 3 * S, 4 * S]
    assert [n for _, n in seen] == [11, 21, 25, 25]
    assert report.sleep_seconds == pytest.approx(1.0)


def test_without_until_the_end_pass_is_at_the_newest_snapshot(tmp_path: Path) -> None:
    with Memory(tmp_path / "m.ltm", policy="none") as mem:
        report = feed(mem, _joints(25), sleep=lambda now: 0.0,
                      schedule=SleepSchedule.every(1.0, start_ns=0))
    assert report.sleeps == [1 * S, 2 * S, 24 * S // 10]


def test_default_sleep_runs_the_policys_offline_pass(tmp_path: Path) -> None:
    # table1-13 (time decay, fixed share) forgets at each sleep
    with Memory(tmp_path / "m.ltm", policy="table1-13", capacity=0) as mem:
        report = feed(mem, _joints(40), schedule=SleepSchedule.every(1.0, start_ns=0))
        kept = mem.store.count("RobotState/Proprioception/robot/joints")
    assert len(report.sleeps) == 4
    assert 0 < kept < 40


@pytest.mark.parametrize("seconds", [0.0, -1.0, float("nan"), float("inf")])
def test_a_bad_interval_is_refused(seconds: float) -> None:
    with pytest.raises(ValueError, match="positive"):
        SleepSchedule.every(seconds, start_ns=0)


def test_refused_snapshots_are_counted_or_raised(tmp_path: Path) -> None:
    bad = _joints(6)
    bad[3] = (bad[3][0], bad[3][1], {"positions": np.array([np.nan, 0.0, 0.0])})
    with Memory(tmp_path / "a.ltm", policy="table1-2") as mem, \
            pytest.raises(SnapshotError):
        feed(mem, bad)
    calls: list[Item] = []
    with Memory(tmp_path / "b.ltm", policy="table1-2") as mem:
        report = feed(mem, bad, on_refused="count", refused=lambda item, err: calls.append(item))
    assert report.committed == 5
    assert sum(report.refused.values()) == 1
    assert list(report.refused_by_entity()) == ["RobotState/Proprioception/robot/joints"]
    assert calls == [bad[3]]


def test_out_of_order_follows_the_memory(tmp_path: Path) -> None:
    items = _joints(4)
    items.append(items[1])  # not newer than the newest
    with Memory(tmp_path / "a.ltm", policy="none", on_out_of_order="raise") as mem, \
            pytest.raises(OutOfOrderError):
        feed(mem, items, on_refused="count")
    with Memory(tmp_path / "b.ltm", policy="none", on_out_of_order="drop") as mem:
        feed(mem, items, on_refused="count")
        assert mem.store.count("RobotState/Proprioception/robot/joints") == 4
