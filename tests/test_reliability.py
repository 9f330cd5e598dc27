from __future__ import annotations

import random
import threading

import numpy as np
import pytest

from robolethe import Memory
from robolethe.testing.crash import crash_trial


@pytest.mark.slow
def test_killed_consolidation_keeps_every_acknowledged_snapshot(tmp_path):
    rng = random.Random(7)
    for _ in range(3):
        result = crash_trial("consolidate", tmp_path, rng, max_delay_s=1.5)
        assert result.ok, result.problems
        assert not result.finished


def test_killed_sleep_leaves_no_entity_half_forgotten(tmp_path):
    rng = random.Random(8)
    for _ in range(3):
        result = crash_trial("sleep", tmp_path, rng, max_delay_s=3.0)
        assert result.ok, result.problems


def test_concurrent_commits_and_queries_stay_consistent(tmp_path):
    entities = [f"RobotState/Proprioception/robot/j{i}" for i in range(4)]
    errors: list[BaseException] = []
    n = 400
    with Memory(tmp_path / "m.ltm", policy="table1-6", capacity=8) as mem:
        def produce(eid: str) -> None:
            try:
                for i in range(n):
                    mem.commit(eid, i * 10_000_000, {"q": np.full(3, float(i // 20))})
            except BaseException as err:  # noqa: BLE001
                errors.append(err)

        def query() -> None:
            try:
                for _ in range(300):
                    for eid in entities:
                        if eid not in map(str, mem.entities()):
                            continue
                        times = [s.time_ns for s in mem.iter_backward(eid, with_data=False)]
                        assert times == sorted(times, reverse=True)
                        assert len(set(times)) == len(times)
                        latest = mem.latest(eid, with_data=False)
                        assert latest is None or latest.time_ns >= (times[0] if times else 0)
                        got = mem.range(eid, 0, 10**12, with_data=True)
                        assert all(s["q"].shape == (3,) for s in got)
            except BaseException as err:  # noqa: BLE001
                errors.append(err)

        threads = [threading.Thread(target=produce, args=(e,)) for e in entities]
        threads += [threading.Thread(target=query) for _ in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert not errors, errors
        mem.flush()
        for eid in entities:
            info = mem.store.info(eid)
            assert info.offered == n and 0 < info.stored < n


def test_full_disk_is_a_clear_error_and_the_ltm_stays_intact(tmp_path):
    import pytest

    from robolethe import StoreError, open_ltm
    from robolethe.store.check import check_ltm

    path = tmp_path / "m.ltm"
    rng = np.random.default_rng(0)
    image = "Vision/ImageRGB/cam/rgb"
    mem = Memory(path, capacity=0, max_bytes=2_000_000)
    mem.commit(image, 0, {"image": rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)})
    mem.flush()
    with pytest.raises(StoreError, match="full") as err:
        for i in range(1, 400):
            mem.commit(image, i, {"image": rng.integers(0, 255, (64, 64, 3), dtype=np.uint8)})
        mem.flush()
    assert "not stored" in str(err.value)
    # What did not fit is still answered from RAM ...
    assert mem.latest(image, with_data=False).time_ns > 0
    # ... and closing says again that it is lost, rather than dropping it silently.
    with pytest.raises(StoreError, match="not stored"):
        mem.close()
    assert check_ltm(path, deep=True).ok
    with open_ltm(path) as ltm:
        assert 0 in ltm.times(image).tolist()
