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


@pytest.mark.skipif(dist.STATE_KERNELS is None, reason="the C extension is not built")
@pytest.mark.parametrize("n", [1, 2, 3])
def test_state_scan_keeps_as_one_by_one(n: int) -> None:
    """mse_scan's scores and kept rows are those of scoring each row with small_mse against
    the last n kept ones."""
    kernel = dist.STATE_KERNELS
    assert kernel is not None
    rng = np.random.default_rng(n)
    rows = np.cumsum(rng.normal(scale=0.05, size=(300, 7)), axis=0)
    first = rows[:1]
    scores, kept = kernel.mse_scan(rows[1:], first, n, 0.004)
    refs, want_scores, want_kept = [first[0].tolist()], [], []
    for i, row in enumerate(rows[1:].tolist()):
        score = kernel.small_mse(row, refs)
        assert score == _plain_mse(row, refs)
        want_scores.append(score)
        if 0.004 <= score:
            want_kept.append(i)
            refs = (refs + [row])[-n:]
    assert scores == want_scores
    assert kept == want_kept
    assert 5 < len(kept) < 250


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
    rows = np.zeros((4, 3))
    with pytest.raises(ValueError, match="float64"):
        kernel.mse_scan(rows, np.zeros((1, 2)), 2, 0.1)
    with pytest.raises(ValueError, match="float64"):
        kernel.mse_scan(rows.astype(np.float32), np.zeros((1, 3)), 2, 0.1)
    with pytest.raises(ValueError, match="r <= n"):
        kernel.mse_scan(rows, np.zeros((3, 3)), 2, 0.1)
    with pytest.raises(ValueError, match="n: 1 to"):
        kernel.mse_scan(rows, np.zeros((1, 3)), 9, 0.1)
