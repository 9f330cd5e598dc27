from __future__ import annotations

import bisect
import itertools
import threading
import time

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from robolethe import (
    InvalidIDError,
    Memory,
    OutOfOrderError,
    Policy,
    SnapshotError,
    UnknownEntityError,
    open_ltm,
)

IMG = "Vision/ImageRGB/cam/rgb"
JOINTS = "RobotState/Proprioception/robot/joints"

SIM_POLICY = Policy.from_toml("""
name = "test-sim"
[[rule]]
match = "*"
[rule.online.similarity]
d_min = 4.0
n = 2
""")


def test_wm_holds_capacity_and_oldest_leaves_first(tmp_path):
    with Memory(tmp_path / "m.ltm", capacity=3, background=False) as mem:
        for i in range(5):
            mem.commit(JOINTS, i, {"q": np.full(3, float(i))})
        assert mem.store.count(JOINTS) == 2  # t=0 and t=1 left WM into the LTM
        assert [s.source for s in mem.iter_backward(JOINTS)] == ["wm", "wm", "wm", "ltm", "ltm"]
        mem.flush()
        assert mem.store.count(JOINTS) == 5


def test_capacity_per_core_segment(tmp_path):
    with Memory(tmp_path / "m.ltm", capacity=10, capacities={"Vision/ImageRGB": 1},
                background=False) as mem:
        for i in range(4):
            mem.commit(IMG, i, {"image": np.full((8, 8, 3), i, np.uint8)})
            mem.commit(JOINTS, i, {"q": np.zeros(2)})
        assert mem.store.count(IMG) == 3
        assert not mem.store.has_entity(JOINTS)


def test_close_offers_the_rest_through_the_policy(tmp_path):
    path = tmp_path / "m.ltm"
    with Memory(path, policy=SIM_POLICY, capacity=100) as mem:
        for i in range(20):
            mem.commit(JOINTS, i, {"q": np.full(4, float(i // 5) * 10)})
    with open_ltm(path) as ltm:
        # Four plateaus; with n = 2 the first two snapshots of each new plateau differ enough
        # on average from the last two kept (100 and 50 > d_min), the rest do not.
        assert ltm.times(JOINTS).tolist() == [0, 5, 6, 10, 11, 15, 16]
        assert ltm.info(JOINTS).offered == 20
        verdicts = [r.kept for r in ltm.ledger(JOINTS)]
        assert len(verdicts) == 20 and sum(verdicts) == 7


def test_background_and_synchronous_consolidation_agree(tmp_path):
    rng = np.random.default_rng(3)
    frames = [rng.integers(0, 3, (16, 16, 3), dtype=np.uint8) * (i // 7) for i in range(60)]
    stored = []
    for background in (True, False):
        path = tmp_path / f"{background}.ltm"
        with Memory(path, policy="table1-6", capacity=4, background=background) as mem:
            for i, f in enumerate(frames):
                mem.commit(IMG, i * 40_000_000, {"image": f})
        with open_ltm(path) as ltm:
            stored.append(ltm.times(IMG).tolist())
    assert stored[0] == stored[1] and 0 < len(stored[0]) < 60


def test_reopened_memory_continues_the_filters(tmp_path):
    path = tmp_path / "m.ltm"
    with Memory(path, policy=SIM_POLICY, capacity=0) as mem:
        mem.commit(JOINTS, 0, {"q": np.zeros(3)})
    with Memory(path, policy=SIM_POLICY, capacity=0) as mem:
        mem.commit(JOINTS, 1, {"q": np.zeros(3)})  # same as what was kept: forgotten
        mem.commit(JOINTS, 2, {"q": np.full(3, 9.0)})
    with open_ltm(path) as ltm:
        assert ltm.times(JOINTS).tolist() == [0, 2]


def test_commits_from_several_threads(tmp_path):
    path = tmp_path / "m.ltm"
    n = 300
    joints_done = threading.Event()
    start = threading.Barrier(3)  # all three at once: the reader starts before the entity exists
    with Memory(path, capacity=5) as mem:
        def camera():
            start.wait()
            for i in range(n):
                mem.commit(IMG, i * 33, {"image": np.full((8, 8, 3), i % 256, np.uint8)})

        def joints():
            try:
                start.wait()
                for i in range(n * 3):
                    mem.commit(JOINTS, i * 10, {"q": np.array([i, 0.0])})
            finally:
                joints_done.set()

        def reader(errors, reads):
            # Reads while the joints are committed; the entity may not exist yet at first.
            deadline = time.monotonic() + 120
            try:
                start.wait()
                while not joints_done.is_set() or not reads:
                    assert time.monotonic() < deadline, "no snapshot could be read"
                    try:
                        s = mem.latest(JOINTS)
                    except UnknownEntityError:
                        s = None
                    if s is None:
                        time.sleep(0)
                        continue
                    # a whole snapshot, never an older one than already seen
                    assert s.time_ns % 10 == 0 and s["q"][0] * 10 == s.time_ns
                    assert not reads or s.time_ns >= reads[-1]
                    reads.append(s.time_ns)
            except Exception as err:  # noqa: BLE001 - reported below
                errors.append(err)

        errors: list[Exception] = []
        reads: list[int] = []
        threads = [threading.Thread(target=camera), threading.Thread(target=joints),
                   threading.Thread(target=reader, args=(errors, reads))]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert not errors, errors
        assert reads, "the reader read nothing"
    with open_ltm(path) as ltm:
        assert ltm.times(IMG).tolist() == [i * 33 for i in range(n)]
        assert ltm.times(JOINTS).tolist() == [i * 10 for i in range(n * 3)]


# --- bad input: a clear error naming the snapshot, and nothing stored is harmed ---------

def _stored(path):
    with open_ltm(path) as ltm:
        return {str(e): ltm.times(e).tolist() for e in ltm.entities()}


@pytest.mark.parametrize("entity,time_ns,fields,error,match", [
    ("Vision/ImageRGB", 5, {"image": np.zeros((8, 8, 3), np.uint8)}, InvalidIDError, "entity"),
    ("Vision/Image RGB/cam/rgb", 5, {"q": 1.0}, InvalidIDError, "invalid"),
    (IMG, 5, {"image": np.zeros((9, 8, 3), np.uint8)}, SnapshotError, "stores it as"),
    (IMG, 5, {"image": np.zeros((8, 8, 3), np.float32)}, SnapshotError, "stores it as"),
    (IMG, 1, {"image": np.zeros((8, 8, 3), np.uint8)}, OutOfOrderError, "not newer"),
    (IMG, 2, {"image": np.zeros((8, 8, 3), np.uint8)}, OutOfOrderError, "not newer"),
    (IMG, 5, {"image": np.zeros((0, 3), np.uint8)}, SnapshotError, "empty"),
    (IMG, 5, {"image": [1, 2, 3]}, SnapshotError, "unsupported type list"),
    (IMG, 5, {"image": np.array(["a"])}, SnapshotError, "dtype"),
    (IMG, 5, {}, SnapshotError, "at least one field"),
    (IMG, 5, "not a dict", SnapshotError, "mapping"),
    (IMG, 5, {"bad name": 1.0}, SnapshotError, "field name"),
    (IMG, 5.0, {"image": np.zeros((8, 8, 3), np.uint8)}, SnapshotError, "integer nanoseconds"),
    (IMG, -1, {"image": np.zeros((8, 8, 3), np.uint8)}, SnapshotError, "time"),
    (JOINTS, 5, {"q": np.array([1.0, np.nan])}, SnapshotError, "NaN or inf"),
    (JOINTS, 5, {"q": np.array([1.0, np.inf])}, SnapshotError, "NaN or inf"),
    (JOINTS, 5, {"other": 1.0}, SnapshotError, "lacks field 'q'"),
    (JOINTS, 5, {"q": np.zeros(2), "extra": 1.0}, SnapshotError, "new field 'extra'"),
])
def test_bad_input_is_refused_and_nothing_is_harmed(tmp_path, entity, time_ns, fields, error,
                                                    match):
    path = tmp_path / "m.ltm"
    with Memory(path, policy=SIM_POLICY, capacity=1, background=False) as mem:
        mem.commit(IMG, 1, {"image": np.zeros((8, 8, 3), np.uint8)})
        mem.commit(IMG, 2, {"image": np.ones((8, 8, 3), np.uint8) * 50})
        mem.commit(JOINTS, 1, {"q": np.zeros(2)})
        before = _stored(path)
        with pytest.raises(error, match=match) as err:
            mem.commit(entity, time_ns, fields)
        if error is not InvalidIDError:
            assert "@" in str(err.value)  # names the snapshot
        assert _stored(path) == before
        assert mem.latest(IMG).time_ns == 2
        mem.commit(IMG, 3, {"image": np.ones((8, 8, 3), np.uint8) * 100})  # still usable
    assert _stored(path)[IMG] == [1, 2, 3]


def test_out_of_order_drop_mode_records_it(tmp_path):
    path = tmp_path / "m.ltm"
    with Memory(path, on_out_of_order="drop") as mem:
        mem.commit(JOINTS, 10, {"q": np.zeros(2)})
        mem.commit(JOINTS, 5, {"q": np.zeros(2)})
    with open_ltm(path) as ltm:
        assert ltm.times(JOINTS).tolist() == [10]
        assert [(r.time_ns, r.mechanism, r.kept) for r in ltm.ledger(JOINTS)] == [
            (5, "out_of_order", False), (10, "none", True)]
        assert ltm.info(JOINTS).offered == 2


def test_unknown_entity_query(tmp_path):
    with Memory(tmp_path / "m.ltm") as mem:
        with pytest.raises(UnknownEntityError):
            mem.latest(JOINTS)


# --- queries agree with a brute-force reference over WM + LTM -------------------------

def _sim_policy_verdicts(levels: list[int]) -> list[bool]:
    """SIM_POLICY's verdict on each snapshot in commit order, from Eq. 1 written out.

    Keep x if the mean MSE to the last n = 2 kept snapshots is at least d_min = 4 (the first
    is always kept); snapshot i is ``q = [3·level, 3·level]``.
    """
    kept: list[np.ndarray] = []
    verdicts = []
    for level in levels:
        x = np.full(2, 3.0 * level)
        keep = not kept or np.mean([np.mean((x - r) ** 2) for r in kept]) >= 4.0
        if keep:
            kept = [*kept, x][-2:]
        verdicts.append(bool(keep))
    return verdicts


def _check_queries(mem, ref: list[int], q_of: dict[int, float], q: int, a: int, b: int,
                   nearest: bool = True) -> None:
    """Every query on ``mem`` answers as a brute-force search of the timeline ``ref``."""
    assert [s.time_ns for s in mem.iter_backward(JOINTS, with_data=False)] == ref[::-1]
    assert mem.latest(JOINTS).time_ns == ref[-1]
    i = bisect.bisect_right(ref, q)
    got = mem.at_or_before(JOINTS, q, with_data=False)
    assert (got.time_ns if got else None) == (ref[i - 1] if i else None)
    i = bisect.bisect_left(ref, q)
    got = mem.at_or_after(JOINTS, q, with_data=False)
    assert (got.time_ns if got else None) == (ref[i] if i < len(ref) else None)
    if nearest:
        assert mem.nearest(JOINTS, q).time_ns == min(ref, key=lambda x: (abs(x - q), x))
    got = mem.range(JOINTS, a, b)
    assert [s.time_ns for s in got] == [x for x in ref if a <= x <= b]
    for s in got:
        np.testing.assert_array_equal(s["q"], np.full(2, q_of[s.time_ns]))


@given(st.lists(st.tuples(st.integers(1, 50), st.integers(0, 3)), min_size=1, max_size=40),
       st.integers(0, 6), st.integers(-5, 1300), st.integers(0, 1300), st.integers(0, 400))
def test_queries_match_brute_force(tmp_path_factory, steps, capacity, q, a, span):
    path = tmp_path_factory.mktemp("q") / "m.ltm"
    times = list(itertools.accumulate(gap for gap, _ in steps))
    q_of = {t: 3.0 * level for t, (_, level) in zip(times, steps, strict=True)}
    # The reference comes from the committed stream alone: the newest `capacity` snapshots
    # are in WM; every older one left WM in commit order and the policy judged it.
    verdicts = _sim_policy_verdicts([level for _, level in steps])
    left_wm = max(0, len(times) - capacity)
    in_session = [t for t, keep in zip(times[:left_wm], verdicts, strict=False) if keep]
    in_session += times[left_wm:]
    b = a + span
    with Memory(path, policy=SIM_POLICY, capacity=capacity) as mem:
        for t in times:
            mem.commit(JOINTS, t, {"q": np.full(2, q_of[t])})
        _check_queries(mem, in_session, q_of, q, a, b)
    # After close the policy has judged the rest of WM too, everything is in the LTM, and
    # queries see that timeline there: through the LTM reader and a reopened Memory.
    final = [t for t, keep in zip(times, verdicts, strict=True) if keep]
    with open_ltm(path) as ltm:
        assert ltm.times(JOINTS).tolist() == final
        assert [(r.time_ns, r.kept) for r in ltm.ledger(JOINTS)] == list(
            zip(times, verdicts, strict=True))
        _check_queries(ltm, final, q_of, q, a, b, nearest=False)
    with Memory(path, policy=SIM_POLICY, capacity=capacity) as mem:
        _check_queries(mem, final, q_of, q, a, b)
