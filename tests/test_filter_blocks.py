"""Blocks of snapshots decided at once give the verdicts the one-by-one chain gives (issue 15).

:mod:`robolethe.filters.batch` decides the frequency and similarity filters for small float
vectors a block at a time. Each test runs the same stream through two fresh chains, one
snapshot at a time and in blocks of varying size, and compares every decision.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from robolethe import Memory
from robolethe.filters import FilterChain, FrequencyFilter, SimilarityFilter
from robolethe.filters import distance as dist
from robolethe.filters.adaptive import AdaptiveSimilarityFilter
from robolethe.filters.base import Decision
from robolethe.testing.synthetic import JOINTS_ID, StreamConfig, generate


def _walk(n: int, dims: int, seed: int, dtype: type = np.float64) -> list[np.ndarray]:
    """A joint-like random walk with rests (repeats) and jumps, 10 ms apart."""
    rng = np.random.default_rng(seed)
    q = rng.normal(size=dims)
    out = []
    for i in range(n):
        phase = (i // 40) % 3
        if phase == 1:
            q = q + rng.normal(scale=0.05, size=dims)
        elif phase == 2 and rng.random() < 0.05:
            q = q + rng.normal(scale=1.0, size=dims)
        out.append(q.astype(dtype))
    return out


def _same(a: list[tuple[bool, list]], b: list[tuple[bool, list]]) -> None:
    assert len(a) == len(b)
    for (ka, da), (kb, db) in zip(a, b, strict=True):
        assert ka == kb
        assert all(type(d) is Decision for d in da + db)
        assert [(d.mechanism, d.kept, d.threshold) for d in da] == \
            [(d.mechanism, d.kept, d.threshold) for d in db]
        # the same floats, bit for bit: both go through distance.small_distances
        assert [d.score for d in da] == [d.score for d in db]


def _in_random_blocks(chain: FilterChain, times: list[int], fields: list[dict[str, Any]],
                      smallest: int) -> list[tuple[bool, list[Decision]]]:
    """The chain's verdicts, decided in consecutive blocks of random sizes (smallest to 69)."""
    got: list[tuple[bool, list[Decision]]] = []
    rng = np.random.default_rng(smallest)
    i = 0
    while i < len(times):
        size = int(rng.integers(smallest, 70))
        got.extend(chain.decide_many(times[i:i + size], fields[i:i + size]))
        i += size
    return got


def _count_one_by_one(chain: FilterChain, monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """The times the chain decides one by one from now on (its ``decide``), in a list."""
    calls: list[int] = []

    def counted(t: int, f: dict) -> tuple[bool, list]:
        calls.append(t)
        return FilterChain.decide(chain, t, f)

    monkeypatch.setattr(chain, "decide", counted)
    return calls


CHAINS = {
    "frequency": lambda: [FrequencyFilter(30)],
    "mse n=1": lambda: [SimilarityFilter(0.003, n=1)],
    "mse n=2": lambda: [SimilarityFilter(0.003, n=2)],
    "mse n=3": lambda: [SimilarityFilter(0.003, n=3)],
    "mae n=1": lambda: [SimilarityFilter(0.02, n=1, distance="mae")],
    "mae n=2": lambda: [SimilarityFilter(0.02, n=2, distance="mae")],
    "cosine n=3": lambda: [SimilarityFilter(1e-4, n=3, distance="cosine")],
    "freq + mse": lambda: [FrequencyFilter(50), SimilarityFilter(0.003, n=1)],
    "freq + cosine, named field": lambda: [FrequencyFilter(20),
                                           SimilarityFilter(1e-4, n=2, distance="cosine",
                                                            fields=("q",))],
}


@pytest.mark.parametrize("name", CHAINS)
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("in_c", [True, False], ids=["C", "Python"])
def test_blocks_decide_as_one_by_one(name: str, dtype: type, in_c: bool,
                                     monkeypatch: pytest.MonkeyPatch) -> None:
    """With the C extension (MSE in ``_kernels``) and without it (``math.dist``)."""
    if in_c and dist.STATE_KERNELS is None:
        pytest.skip("the C extension is not built")
    if not in_c:
        monkeypatch.setattr(dist, "STATE_KERNELS", None)
    values = _walk(900, 7, seed=len(name), dtype=dtype)
    times = [10_000_000 * (i + 1) for i in range(len(values))]
    fields = [{"q": v, "label": "arm"} for v in values]
    one, block = FilterChain(CHAINS[name]()), FilterChain(CHAINS[name]())
    assert block.decides_blocks
    expected = [one.decide(t, f) for t, f in zip(times, fields, strict=True)]
    _same(expected, _in_random_blocks(block, times, fields, smallest=1))
    kept = sum(k for k, _ in expected)
    assert 1 < kept < len(times)  # both verdicts occur


def _frames(n: int, seed: int) -> list[np.ndarray]:
    """Small 8-bit camera frames: still stretches, rows that change, cuts, black frames."""
    rng = np.random.default_rng(seed)
    frame = rng.integers(0, 256, size=(12, 16, 3), dtype=np.uint8)
    out = []
    for i in range(n):
        if (i // 25) % 2:
            frame = frame.copy()
            frame[rng.integers(0, 12)] = rng.integers(0, 256, size=(16, 3))
        if rng.random() < 0.02:
            frame = rng.integers(0, 256, size=frame.shape, dtype=np.uint8)
        out.append(np.zeros_like(frame) if i % 97 in (40, 41) else frame)
    return out


FRAME_CHAINS = {
    "mse n=1": lambda: [SimilarityFilter(300.0, n=1, fields=("image",))],
    "mse n=2": lambda: [SimilarityFilter(300.0, n=2, fields=("image",))],
    "mse n=3": lambda: [SimilarityFilter(300.0, n=3, fields=("image",))],
    "mae n=2": lambda: [SimilarityFilter(6.0, n=2, distance="mae", fields=("image",))],
    "cosine n=2": lambda: [SimilarityFilter(0.003, n=2, distance="cosine",
                                            fields=("image",))],
    "cosine n=3, every field": lambda: [SimilarityFilter(0.003, n=3, distance="cosine")],
    "freq + mse": lambda: [FrequencyFilter(50), SimilarityFilter(300.0, n=2,
                                                                 fields=("image",))],
    "freq + cosine": lambda: [FrequencyFilter(30), SimilarityFilter(0.003, n=1,
                                                                    distance="cosine")],
}


@pytest.mark.parametrize("name", FRAME_CHAINS)
@pytest.mark.parametrize("in_c", [True, False], ids=["C", "one by one"])
def test_frame_blocks_decide_as_one_by_one(name: str, in_c: bool,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """A camera's 8-bit frames in blocks (``_kernels.frame_scan``) get the verdicts,
    decisions and scores the one-by-one chain gives; without the kernels a block of frames
    is decided one by one."""
    if in_c and dist.KERNELS is None:
        pytest.skip("the C extension's vector kernels are not built or not run here")
    if not in_c:
        monkeypatch.setattr(dist, "KERNELS", None)
    frames = _frames(600, seed=len(name))
    times = [33_000_000 * (i + 1) for i in range(len(frames))]
    fields = [{"image": f} for f in frames]
    one, block = FilterChain(FRAME_CHAINS[name]()), FilterChain(FRAME_CHAINS[name]())
    expected = [one.decide(t, f) for t, f in zip(times, fields, strict=True)]
    calls = _count_one_by_one(block, monkeypatch)
    _same(expected, _in_random_blocks(block, times, fields, smallest=2))
    kept = sum(k for k, _ in expected)
    assert 5 < kept < len(times) - 5
    if in_c:
        assert len(calls) <= 1  # only the first frame (nothing to compare with) one by one
    else:
        assert len(calls) == len(times)


def test_unpickled_vectors_are_decided_in_blocks(monkeypatch: pytest.MonkeyPatch) -> None:
    """An unpickled array's dtype equals float64 but is another object: still a block."""
    values = pickle.loads(pickle.dumps(_walk(200, 5, seed=3)))
    assert values[0].dtype is not np.dtype(np.float64)
    times = [10_000_000 * (i + 1) for i in range(len(values))]
    fields = [{"q": v} for v in values]
    one = FilterChain([SimilarityFilter(0.003, n=2)])
    block = FilterChain([SimilarityFilter(0.003, n=2)])
    expected = [one.decide(t, f) for t, f in zip(times, fields, strict=True)]
    calls = _count_one_by_one(block, monkeypatch)
    got = block.decide_many(times, fields)
    _same(expected, got)
    assert len(calls) <= 1  # only the first snapshot (nothing to compare with) one by one


def test_blocks_fall_back_where_they_do_not_fit() -> None:
    big = [{"v": np.full(100, float(i % 5))} for i in range(30)]  # above SMALL: OpenCV path
    ints = [{"v": np.arange(3, dtype=np.int32) * (i % 4)} for i in range(30)]
    for stream in (big, ints):
        one = FilterChain([SimilarityFilter(0.01, n=2)])
        block = FilterChain([SimilarityFilter(0.01, n=2)])
        times = list(range(1, 31))
        _same([one.decide(t, f) for t, f in zip(times, stream, strict=True)],
              block.decide_many(times, stream))
    assert not FilterChain([AdaptiveSimilarityFilter(n=1, keep_share=0.1)]).decides_blocks
    assert not FilterChain([]).decides_blocks


def test_a_memory_keeps_the_same_snapshots_with_and_without_blocks(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = StreamConfig(duration_s=4, width=32, height=24, noise=2.0, joints_hz=200, seed=9)
    stream = list(generate(cfg))

    def kept(path: Path) -> tuple[dict[str, list[int]], list[tuple[str, bool]]]:
        with Memory(path, policy="table1-6") as mem:
            for eid, t, f in stream:
                mem.commit(eid, t, f)
            mem.flush()
            times = {str(e): mem.store.times(e).tolist() for e in mem.store.entities()}
            ledger = [(r.mechanism, r.kept) for r in mem.store.ledger(JOINTS_ID)]
        return times, ledger

    fast = kept(tmp_path / "blocks.ltm")
    monkeypatch.setattr(FilterChain, "decides_blocks", property(lambda self: False))
    slow = kept(tmp_path / "one.ltm")
    assert fast == slow
    n_joints = sum(1 for e, _, _ in stream if str(e) == JOINTS_ID)
    assert 0 < len(fast[0][JOINTS_ID]) < n_joints


@pytest.mark.parametrize("policy", ["table1-2", "table1-3", "table1-6", "sightings-budget-1pct"])
def test_deciding_on_arrival_keeps_what_deciding_on_leaving_keeps(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, policy: str) -> None:
    """Snapshots decided as they enter WM (EntityState.on_arrival) get the verdicts, ledger
    rows and scores they get when decided as they leave it."""
    cfg = StreamConfig(duration_s=3, width=32, height=24, noise=2.0, joints_hz=200, seed=5)
    stream = list(generate(cfg))

    def kept(path: Path) -> tuple[dict[str, list[int]], list[tuple]]:
        with Memory(path, policy=policy, capacity=7) as mem:
            for eid, t, f in stream:
                mem.commit(eid, t, f)
            mem.flush()
            times = {str(e): mem.store.times(e).tolist() for e in mem.store.entities()}
            ledger = [(str(e), r.time_ns, r.mechanism, r.kept, r.score)
                      for e in mem.store.entities() for r in mem.store.ledger(e)]
        return times, ledger

    early = kept(tmp_path / "arrival.ltm")
    original = Memory._new_state

    def on_leaving(self: Memory, eid: object) -> object:
        state = original(self, eid)  # type: ignore[arg-type]
        state.on_arrival = False
        return state

    monkeypatch.setattr(Memory, "_new_state", on_leaving)
    late = kept(tmp_path / "leaving.ltm")
    assert early == late
    assert any(not k for *_, k, _ in early[1])  # something was forgotten


def test_more_references_than_the_extension_holds_are_decided_as_one_by_one(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """n above the extension's MAX_REFS: vectors go through the Python loop, frames one by
    one, with the same verdicts either way."""
    n = dist.STATE_MAX_REFS + 1 if dist.STATE_KERNELS is not None else 9
    vectors = [{"q": v} for v in _walk(400, 5, seed=4)]
    frames = [{"image": f} for f in _frames(300, seed=4)]
    for stream, d_min in ((vectors, 0.003), (frames, 300.0)):
        times = [10_000_000 * (i + 1) for i in range(len(stream))]
        one = FilterChain([SimilarityFilter(d_min, n=n)])
        block = FilterChain([SimilarityFilter(d_min, n=n)])
        expected = [one.decide(t, f) for t, f in zip(times, stream, strict=True)]
        _same(expected, _in_random_blocks(block, times, stream, smallest=2))
        assert 5 < sum(k for k, _ in expected) < len(times) - 5
