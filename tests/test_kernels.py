"""The one-pass 8-bit kernels (``robolethe.filters._kernels``, issue 15): exact sums, clear
errors, and the same verdicts as OpenCV's path."""

from __future__ import annotations

import platform
import sys
from pathlib import Path

import numpy as np
import pytest

from robolethe.filters import FilterChain, SimilarityFilter
from robolethe.filters import distance as dist
from robolethe.filters.base import Decision


def _has_avx2() -> bool:
    cpuinfo = Path("/proc/cpuinfo")
    return cpuinfo.is_file() and " avx2" in cpuinfo.read_text()


needs_kernels = pytest.mark.skipif(dist.KERNELS is None, reason="the C extension is not built")


def test_the_kernels_are_built_where_ci_runs() -> None:
    """On x86-64 Linux with AVX2 (the CI machine) the extension must have been built: a
    silent fallback to OpenCV would hide a broken build."""
    if not (sys.platform == "linux" and platform.machine() == "x86_64" and _has_avx2()):
        pytest.skip("only checked on x86-64 Linux with AVX2")
    assert dist.KERNELS is not None
    assert dist.KERNELS.SIMD is True


# lengths around the 32-byte vector, the 4096-vector chunk, a QVGA and a VGA RGB frame
LENGTHS = [1, 31, 32, 33, 1000, 32 * 4096, 32 * 4096 + 1, 3 * 32 * 4096 + 31, 230_400, 921_600]


@needs_kernels
@pytest.mark.parametrize("n", LENGTHS)
def test_sums_are_exact(n: int) -> None:
    assert dist.KERNELS is not None
    rng = np.random.default_rng(n)
    x, a, b, c = (rng.integers(0, 256, n, dtype=np.uint8) for _ in range(4))
    wide = x.astype(np.int64)
    sq = tuple(int(((wide - r) ** 2).sum()) for r in (a, b, c))
    assert dist.KERNELS.sq_diffs_u8(x, [a, b, c], False) == sq
    assert dist.KERNELS.sq_diffs_u8(x, (a, b, c), True) == sq + (int((wide ** 2).sum()),)
    assert dist.KERNELS.sq_diffs_u8(x, [], True) == (int((wide ** 2).sum()),)
    assert dist.KERNELS.abs_diffs_u8(x, [a, b]) == tuple(int(np.abs(wide - r).sum())
                                                        for r in (a, b))


@needs_kernels
def test_the_largest_differences_do_not_overflow() -> None:
    """Every byte 0 against 255 on a 1280×720 RGB frame: 4.3·10^10, far above 32 bits."""
    assert dist.KERNELS is not None
    n = 1280 * 720 * 3
    zero, full = np.zeros(n, np.uint8), np.full(n, 255, np.uint8)
    assert dist.KERNELS.sq_diffs_u8(zero, [full, zero], True) == (255 ** 2 * n, 0, 0)
    assert dist.KERNELS.sq_diffs_u8(full, [zero], True) == (255 ** 2 * n, 255 ** 2 * n)
    assert dist.KERNELS.abs_diffs_u8(full, [zero]) == (255 * n,)


@needs_kernels
def test_bad_input_is_refused_with_a_clear_error() -> None:
    assert dist.KERNELS is not None
    frame = np.zeros((24, 32, 3), np.uint8)
    with pytest.raises(TypeError, match="unsigned bytes"):
        dist.KERNELS.sq_diffs_u8(frame.astype(np.uint16), [frame], False)
    with pytest.raises(TypeError, match="refs"):
        dist.KERNELS.sq_diffs_u8(frame, [frame.astype(np.float32)], False)
    with pytest.raises(ValueError, match="length"):
        dist.KERNELS.sq_diffs_u8(frame, [frame[:10]], False)
    with pytest.raises(TypeError, match="C-contiguous"):
        dist.KERNELS.abs_diffs_u8(frame[:, ::2], [frame[:, ::2]])
    with pytest.raises(ValueError, match="at most 64"):
        dist.KERNELS.sq_diffs_u8(frame, [frame] * 65, False)
    with pytest.raises(TypeError):
        dist.KERNELS.sq_diffs_u8(frame, 3, False)


def _frames(count: int, seed: int, dtype: type = np.uint8) -> list[np.ndarray]:
    """A camera-like stream: a slowly drifting scene with noise and a few cuts."""
    rng = np.random.default_rng(seed)
    base = rng.integers(0, 200, (24, 32, 3)).astype(np.int64)
    out = []
    for i in range(count):
        if i % 37 == 0:
            base = rng.integers(0, 200, (24, 32, 3)).astype(np.int64)
        base = base + (rng.random((24, 32, 3)) < 0.02) * 20
        frame = np.clip(base + rng.normal(0, 3, base.shape), 0, 255)
        out.append(frame.astype(dtype))
    return out


@needs_kernels
@pytest.mark.parametrize("distance", ["mse", "mae", "cosine"])
@pytest.mark.parametrize("n", [1, 2, 3])
def test_verdicts_match_opencv(monkeypatch: pytest.MonkeyPatch, distance: str, n: int) -> None:
    frames = _frames(300, seed=n)
    times = [33_000_000 * (i + 1) for i in range(len(frames))]
    # a threshold on the stream's own scale: frames n apart, 90th percentile of their distance
    steps = [dist.reference_distance(distance, a, b)
             for a, b in zip(frames[:-n], frames[n:], strict=True)]
    d_min = float(np.percentile(steps, 90))

    def run() -> list[tuple[bool, list]]:
        chain = FilterChain([SimilarityFilter(d_min, n=n, distance=distance)])
        return [chain.decide(t, {"image": f}) for t, f in zip(times, frames, strict=True)]

    fast = run()
    monkeypatch.setattr(dist, "KERNELS", None)
    slow = run()
    assert [k for k, _ in fast] == [k for k, _ in slow]
    assert 5 < sum(k for k, _ in fast) < len(frames) - 5  # both verdicts occur
    for (_, a), (_, b) in zip(fast, slow, strict=True):
        for x, y in zip(a, b, strict=True):
            if x.score is None:
                assert y.score is None
            else:
                assert x.score == pytest.approx(y.score, rel=1e-12, abs=1e-15)


@needs_kernels
def test_scores_are_the_exact_means() -> None:
    """MSE and MAE of 8-bit frames through the kernels: the float64 mean of exact sums."""
    a, b, c = _frames(3, seed=7)
    x, refs = dist.Prepared.of({"v": a}, ("v",)), [dist.Prepared.of({"v": f}, ("v",))
                                                   for f in (b, c)]
    for kind in ("mse", "mae"):
        want = (dist.reference_distance(kind, a, b) + dist.reference_distance(kind, a, c)) / 2
        assert dist.mean_distance(kind, x, refs) == pytest.approx(want, rel=1e-15)
    assert x.sq_norm == float((a.astype(np.int64) ** 2).sum())


def test_other_image_types_keep_the_opencv_path() -> None:
    """16-bit depth and float frames are compared by OpenCV, with or without the kernels."""
    for dtype in (np.uint16, np.float32):
        a, b = _frames(2, seed=3, dtype=dtype)
        x, ref = dist.Prepared.of({"d": a}, ("d",)), dist.Prepared.of({"d": b}, ("d",))
        assert dist.mean_distance("mse", x, [ref]) == pytest.approx(
            dist.reference_distance("mse", a, b), rel=1e-9)


def _plain_mse(x: list[float], refs: list[list[float]]) -> float:
    """Eq. 1's MSE in plain double arithmetic, every sum left to right."""
    total = 0.0
    for r in refs:
        s = 0.0
        for a, b in zip(x, r, strict=True):
            d = a - b
            s += d * d
        total += s
    return total / (len(refs) * len(x))


@pytest.mark.skipif(dist.STATE_KERNELS is None, reason="the C extension is not built")
def test_state_kernels_take_every_small_vector() -> None:
    """The C buffers fit what distance compares as a small vector, and the references
    STATE_MAX_REFS lets through."""
    assert dist.STATE_KERNELS is not None
    assert dist.STATE_KERNELS.MAX_SMALL >= dist.SMALL
    assert dist.STATE_MAX_REFS == dist.STATE_KERNELS.MAX_REFS >= 2
    x = [0.5] * dist.SMALL
    assert dist.STATE_KERNELS.small_mse(x, [[0.0] * dist.SMALL] * dist.STATE_MAX_REFS) == 0.25


@pytest.mark.skipif(dist.STATE_KERNELS is None, reason="the C extension is not built")
def test_state_mse_is_plain_double_arithmetic() -> None:
    kernel = dist.STATE_KERNELS
    assert kernel is not None
    rng = np.random.default_rng(2)
    for k in (1, 3, 15, 64):
        x = rng.normal(scale=3.0, size=k).tolist()
        refs = [rng.normal(scale=3.0, size=k).tolist() for _ in range(3)]
        for m in (1, 2, 3):
            assert kernel.small_mse(x, refs[:m]) == _plain_mse(x, refs[:m])


def _spec(n: int, d_min: float, wait_ns: int | None = None) -> tuple:
    """state_scan's spec for MSE similarity (and a frequency filter where wait_ns is given)."""
    return (Decision, np.ndarray, "frequency" if wait_ns is not None else None, wait_ns or 0,
            wait_ns / 1e6 if wait_ns is not None else None, "similarity", n, d_min, 0)


@pytest.mark.skipif(dist.STATE_KERNELS is None, reason="the C extension is not built")
@pytest.mark.parametrize("n", [1, 2, 3])
def test_state_scan_keeps_as_one_by_one(n: int) -> None:
    """state_scan's scores and kept rows are those of scoring each row with small_mse against
    the last n kept ones; its decisions are Decision tuples."""
    kernel = dist.STATE_KERNELS
    assert kernel is not None
    rng = np.random.default_rng(n)
    rows = np.cumsum(rng.normal(scale=0.05, size=(300, 7)), axis=0)
    values = list(rows[1:])
    times = list(range(1, len(values) + 1))
    got = kernel.state_scan(times, values, [rows[0].tolist()], 0, _spec(n, 0.004))
    assert got is not None
    verdicts, kept = got
    refs, want_kept = [rows[0].tolist()], []
    for i, row in enumerate(rows[1:].tolist()):
        score = kernel.small_mse(row, refs)
        assert score == _plain_mse(row, refs)
        keep, (d,) = verdicts[i]
        assert type(d) is Decision
        assert d == Decision("similarity", keep, score, 0.004)
        # made as tuple.__new__ makes it: it hashes as the equal decision built in Python
        assert hash(d) == hash(Decision("similarity", keep, score, 0.004))
        assert keep == (0.004 <= score)
        if keep:
            want_kept.append(i)
            refs = (refs + [row])[-n:]
    assert kept == want_kept
    assert 5 < len(kept) < 250


@pytest.mark.skipif(dist.STATE_KERNELS is None, reason="the C extension is not built")
def test_state_scan_frequency_first() -> None:
    """With a frequency filter, a snapshot too soon after the last kept one has that one
    decision (elapsed ms against δ_wait); one in time is then compared."""
    kernel = dist.STATE_KERNELS
    assert kernel is not None
    values = [np.full(3, float(i)) for i in range(6)]
    times = [100, 150, 250, 260, 400, 401]
    got = kernel.state_scan(times, values, [[-1.0, -1.0, -1.0]], 0, _spec(1, 0.5, wait_ns=100))
    assert got is not None
    verdicts, kept = got
    assert kept == [0, 2, 4]
    assert verdicts[1] == (False, [Decision("frequency", False, 50 / 1e6, 100 / 1e6)])
    assert verdicts[2][0] is True
    assert verdicts[2][1] == [Decision("frequency", True, 150 / 1e6, 100 / 1e6),
                              Decision("similarity", True, 4.0, 0.5)]
    only = (Decision, np.ndarray, "frequency", 100, 1e-4, None, 1, None, 0)
    freq_only = kernel.state_scan(times, None, None, 0, only)
    assert freq_only is not None and freq_only[1] == [0, 2, 4]
    assert all(len(row) == 1 for _, row in freq_only[0])


@pytest.mark.skipif(dist.STATE_KERNELS is None, reason="the C extension is not built")
def test_state_kernels_refuse_bad_input() -> None:
    kernel = dist.STATE_KERNELS
    assert kernel is not None
    with pytest.raises(ValueError, match="one length"):
        kernel.small_mse([1.0, 2.0], [[1.0]])
    with pytest.raises(ValueError, match="references"):
        kernel.small_mse([1.0], [])
    with pytest.raises(TypeError):
        kernel.small_mse([1.0, "a"], [[1.0, 2.0]])
    rows = list(np.zeros((4, 3)))
    times = [1, 2, 3, 4]
    ref = [[0.0, 0.0, 0.0]]
    with pytest.raises(ValueError, match="n: 1 to"):
        kernel.state_scan(times, rows, ref, 0, _spec(9, 0.1))
    with pytest.raises(ValueError, match="1 to n"):
        kernel.state_scan(times, rows, [], 0, _spec(2, 0.1))
    with pytest.raises(ValueError, match="1 to n"):
        kernel.state_scan(times, rows, ref * 3, 0, _spec(2, 0.1))
    with pytest.raises(TypeError, match="tuple subclass"):
        kernel.state_scan(times, rows, ref, 0, (dict,) + _spec(2, 0.1)[1:])
    with pytest.raises(TypeError, match="MSE"):
        kernel.state_scan(times, rows, ref, 0, _spec(2, 0.1)[:-1] + (2,))
    # values it does not take: nothing judged (None), for the chain to decide one by one
    others = {
        "another length than the references": [np.zeros(2)] * 4,
        "lengths that differ": [np.zeros(3), np.zeros(4)] * 2,
        "integers": [np.zeros(3, dtype=np.int64)] * 4,
        "dtypes that differ": [np.zeros(3), np.zeros(3, dtype=np.float32)] * 2,
        "not contiguous": [np.zeros(6)[::2]] * 4,
        "not 1-D": [np.zeros((1, 3))] * 4,
        "a list": [[0.0, 0.0, 0.0]] * 4,
        "big-endian": [np.zeros(3, dtype=">f8")] * 4,
        "too long": [np.zeros(dist.STATE_KERNELS.MAX_SMALL + 1)] * 4,
    }
    for what, values in others.items():
        assert kernel.state_scan(times, values, ref, 0, _spec(2, 0.1)) is None, what


@needs_kernels
@pytest.mark.parametrize("kind", ["mse", "mae", "cosine"])
@pytest.mark.parametrize("n", [1, 2, 3])
def test_frame_scan_scores_as_mean_distance(kind: str, n: int) -> None:
    """frame_scan's scores are mean_distance's for each frame against the last n kept ones,
    bit for bit (the same exact sums, then the same double operations), with a black frame
    for cosine's zero-vector rule; a kept frame's ||x||^2 comes back for cosine."""
    kernel = dist.STATE_KERNELS
    assert kernel is not None
    rng = np.random.default_rng(n)
    frames = [rng.integers(0, 256, size=(12, 16, 3), dtype=np.uint8)]
    for i in range(120):
        f = frames[-1].copy()
        if rng.random() < 0.4:  # a change in a few pixels of one row
            f[rng.integers(0, 12), :rng.integers(1, 17), :] = rng.integers(0, 256, size=3)
        frames.append(np.zeros_like(f) if i in (30, 31, 70) else f)
    d_min = {"mse": 100.0, "mae": 1.0, "cosine": 0.004}[kind]
    spec = (Decision, np.ndarray, None, 0, None, "similarity", n, d_min,
            {"mse": 0, "mae": 1, "cosine": 2}[kind])
    first = dist.Prepared.of({"image": frames[0]}, ("image",))
    norms = [first.sq_norm] if kind == "cosine" else None
    got = kernel.frame_scan(list(range(1, len(frames))), frames[1:], [first.parts[0]], norms,
                            0, spec)
    assert got is not None
    verdicts, kept, kept_norms = got
    refs, want = [first], []
    for i, frame in enumerate(frames[1:]):
        x = dist.Prepared.of({"image": frame}, ("image",))
        score = dist.mean_distance(kind, x, refs)
        assert verdicts[i] == (d_min <= score, [Decision("similarity", d_min <= score, score,
                                                         d_min)])
        if d_min <= score:
            want.append(i)
            if kind == "cosine":
                assert kept_norms[len(want) - 1] == x.sq_norm
            refs = (refs + [x])[-n:]
    assert kept == want
    assert 5 < len(kept) < 110


@needs_kernels
def test_frame_scan_takes_only_what_fits() -> None:
    """Frames it cannot compare come back as None (nothing judged): another size, another
    dtype, not contiguous, not an ndarray; a bad spec or reference count is an error."""
    kernel = dist.STATE_KERNELS
    assert kernel is not None
    ref = [np.zeros(12, dtype=np.uint8)]
    spec = (Decision, np.ndarray, None, 0, None, "similarity", 2, 1.0, 0)
    ok = [np.ones(12, dtype=np.uint8)] * 3
    assert kernel.frame_scan([1, 2, 3], ok, ref, None, 0, spec) is not None
    for what, frames in {
        "another size": [np.zeros(13, dtype=np.uint8)] * 3,
        "16-bit": [np.zeros(12, dtype=np.uint16)] * 3,
        "not contiguous": [np.zeros(24, dtype=np.uint8)[::2]] * 3,
        "bytes": [bytes(12)] * 3,
    }.items():
        assert kernel.frame_scan([1, 2, 3], frames, ref, None, 0, spec) is None, what
    assert kernel.frame_scan([1, 2, 3], ok, [np.zeros(12, dtype=np.int8)], None, 0,
                             spec) is None
    with pytest.raises(ValueError, match="1 to n"):
        kernel.frame_scan([1, 2, 3], ok, ref * 3, None, 0, spec)
    with pytest.raises(ValueError, match="one per time"):
        kernel.frame_scan([1, 2], ok, ref, None, 0, spec)
    with pytest.raises(TypeError, match="kind"):
        kernel.frame_scan([1, 2, 3], ok, ref, None, 0, spec[:-1] + (3,))
    with pytest.raises(ValueError, match="ref_sq_norms"):
        kernel.frame_scan([1, 2, 3], ok, ref, [], 0, spec[:-1] + (2,))


@needs_kernels
def test_the_scans_leave_no_references_behind() -> None:
    """Every object the scans borrow (mechanism names, thresholds, frames, references) has
    the reference count it had before, after verdicts, refusals (None) and errors."""
    kernel = dist.STATE_KERNELS
    assert kernel is not None
    mech, wait_ms, d_min = "similarity-under-test", 0.1, 0.5
    spec = (Decision, np.ndarray, "frequency", 100, wait_ms, mech, 2, d_min, 0)
    vectors = [np.random.default_rng(i).normal(size=7) for i in range(64)]
    times = list(range(0, 64 * 150, 150))
    frames = [np.random.default_rng(i).integers(0, 256, 300, dtype=np.uint8) for i in range(64)]
    ref = np.full(300, 3, dtype=np.uint8)
    frame_spec = spec[:-2] + (500.0, 2)
    watched = (mech, wait_ms, d_min, ref, frames[0], vectors[0], Decision)
    before = [sys.getrefcount(o) for o in watched]
    for _ in range(200):
        verdicts = kernel.state_scan(times, vectors, [[0.0] * 7], -1000, spec)
        assert verdicts is not None and len(verdicts[0]) == 64
        verdicts = kernel.frame_scan(times, frames, [ref], [2700.0], -1000, frame_spec)
        assert verdicts is not None and len(verdicts[0]) == 64
        del verdicts
        assert kernel.state_scan(times, vectors[:-1] + [np.zeros(3)], [[0.0] * 7], -1000,
                                 spec) is None
        assert kernel.frame_scan(times, frames[:-1] + [np.zeros(5, np.uint8)], [ref],
                                 [2700.0], -1000, frame_spec) is None
        with pytest.raises(ValueError):
            kernel.frame_scan(times, frames, [ref] * 3, [1.0] * 3, -1000, frame_spec)
        bad_times: list = times[:40] + ["late"] + times[41:]  # an error half-way through
        with pytest.raises(TypeError):
            kernel.frame_scan(bad_times, frames, [ref], [2700.0], -1000, frame_spec)
        with pytest.raises(TypeError):
            kernel.state_scan(bad_times, vectors, [[0.0] * 7], -1000, spec)
    assert [sys.getrefcount(o) for o in watched] == before
