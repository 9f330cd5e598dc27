"""The online filters' fast paths decide exactly as the plain OpenCV path did (issue 15).

Small float vectors (poses, joint vectors) are compared in Python floats rather than with
``cv2.norm``, which releases the GIL on every call. Patching ``SMALL`` to 0 sends everything
through the OpenCV path again, the code as it was before: the kept sets must be identical.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from robolethe import Memory
from robolethe.filters import distance as dist
from robolethe.testing.synthetic import IMAGE_ID, JOINTS_ID, StreamConfig, generate

POSE_ID = "RobotState/Localization/robot/global_pose"
ROWS = ("table1-2", "table1-3", "table1-6")


def _stream(noise: float, seed: int) -> list[tuple[str, int, dict[str, np.ndarray]]]:
    """Camera frames and joints from the generator, plus a 3-value pose derived from joints."""
    cfg = StreamConfig(duration_s=6, width=64, height=48, noise=noise, joints_hz=50,
                       seed=seed)
    out = []
    for eid, t, fields in generate(cfg):
        out.append((eid, t, fields))
        if eid == JOINTS_ID:
            q = fields["positions"]
            out.append((POSE_ID, t, {"pose": np.array([q[0], q[1] * 0.5, q[2] - q[0]])}))
    return out


def _kept(tmp: Path, policy: str, stream: list[tuple[str, int, dict[str, np.ndarray]]]
          ) -> tuple[dict[str, list[int]], dict[str, list[bool]]]:
    """Kept times per entity and the ledger's verdicts, after replaying ``stream``."""
    path = tmp / f"{policy}.ltm"
    with Memory(path, policy=policy, capacity=5) as mem:
        for eid, t, fields in stream:
            mem.commit(eid, t, fields)
        mem.flush()
        kept = {str(e): mem.store.times(e).tolist() for e in mem.store.entities()}
        verdicts = {str(e): [r.kept for r in mem.store.ledger(e)] for e in mem.store.entities()}
    path.unlink()
    return kept, verdicts


@pytest.mark.parametrize("policy", ROWS)
@pytest.mark.parametrize(("noise", "seed"), [(2.0, 3), (0.0, 5)],
                         ids=["generated-noisy", "rendered-like"])
def test_kept_sets_match_the_opencv_path(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                         policy: str, noise: float, seed: int) -> None:
    stream = _stream(noise, seed)
    fast = _kept(tmp_path, policy, stream)
    monkeypatch.setattr(dist, "SMALL", 0)  # every comparison through cv2.norm, as before
    before = _kept(tmp_path, policy, stream)
    assert fast == before
    kept, _ = fast
    # The stream exercises both verdicts on the float entities, not only "keep everything".
    for eid in (JOINTS_ID, POSE_ID):
        n_offered = sum(1 for e, _, _ in stream if e == eid)
        assert 0 < len(kept[eid]) < n_offered
    assert len(kept[IMAGE_ID]) >= 1


@pytest.mark.parametrize("kind", dist.DISTANCES)
@pytest.mark.parametrize("size", [1, 3, 15, dist.SMALL])
def test_small_vectors_score_as_opencv(kind: str, size: int) -> None:
    rng = np.random.default_rng(size)
    for _ in range(50):
        x = rng.normal(size=size) * rng.uniform(1e-3, 1e3)
        refs = [x + rng.normal(size=size) * 1e-2 for _ in range(2)]
        px = dist.Prepared.of({"v": x}, ("v",))
        prs = [dist.Prepared.of({"v": r}, ("v",)) for r in refs]
        assert px.small is not None
        fast = dist.mean_distance(kind, px, prs)
        norm = {"mse": cv2.NORM_L2SQR, "mae": cv2.NORM_L1, "cosine": cv2.NORM_L2SQR}[kind]
        ds = [cv2.norm(x.reshape(1, -1), r.reshape(1, -1), norm) for r in refs]
        if kind == "cosine":
            xx = cv2.norm(x.reshape(1, -1), cv2.NORM_L2SQR)
            slow = sum(dist._cosine(d, xx, cv2.norm(r.reshape(1, -1), cv2.NORM_L2SQR))
                       for d, r in zip(ds, refs, strict=True)) / 2
            assert fast == pytest.approx(slow, rel=1e-9, abs=1e-12)
        else:
            assert fast == pytest.approx(sum(ds) / (2 * size), rel=1e-12)
        # Against the obvious float64 NumPy definition, reference by reference.
        for r, pr in zip(refs, prs, strict=True):
            assert dist.distance(kind, px, pr) == pytest.approx(
                dist.reference_distance(kind, x, r), rel=1e-9, abs=1e-12)


def test_large_or_integer_fields_stay_on_opencv() -> None:
    big = dist.Prepared.of({"v": np.zeros(dist.SMALL + 1)}, ("v",))
    ints = dist.Prepared.of({"v": np.arange(3, dtype=np.int32)}, ("v",))
    image = dist.Prepared.of({"v": np.zeros((4, 4, 3), np.uint8)}, ("v",))
    assert big.small is None and ints.small is None and image.small is None
    both = dist.Prepared.of({"a": np.ones(2), "b": np.ones(3, np.float32)}, ("a", "b"))
    assert both.small == [1.0] * 5



def _nice_of(thread_name: str) -> int:
    import os
    import threading

    for t in threading.enumerate():
        if t.name.startswith(thread_name) and t.native_id is not None:
            return os.getpriority(os.PRIO_PROCESS, t.native_id)
    raise AssertionError(f"no thread {thread_name!r} running")


@pytest.mark.skipif(not __import__("sys").platform.startswith("linux"),
                    reason="a nice value per thread is Linux's")
def test_consolidation_runs_at_a_lower_priority_than_the_committing_thread(
        tmp_path: Path) -> None:
    import os

    own = os.getpriority(os.PRIO_PROCESS, 0)
    image = np.zeros((8, 8, 3), np.uint8)
    with Memory(tmp_path / "a.ltm") as mem:
        for t in range(3):  # two images in one write: encoded on the pool
            mem.commit(IMAGE_ID, t + 1, {"image": image + t})
        mem.flush()
        assert _nice_of("robolethe-consolidate") == min(19, own + 10)
        assert mem.store.info(IMAGE_ID).stored == 3
    assert os.getpriority(os.PRIO_PROCESS, 0) == own  # the caller's thread is untouched
    with Memory(tmp_path / "b.ltm", background_niceness=0) as mem:
        mem.commit(IMAGE_ID, 1, {"image": image})
        mem.flush()
        assert _nice_of("robolethe-consolidate") == own


@pytest.mark.parametrize("bad", [-1, 20, 2.5, True, "10"])
def test_background_niceness_is_checked(tmp_path: Path, bad: object) -> None:
    with pytest.raises(ValueError, match="background_niceness"):
        Memory(tmp_path / "x.ltm", background_niceness=bad)  # type: ignore[arg-type]
    assert not (tmp_path / "x.ltm").exists() or (tmp_path / "x.ltm").stat().st_size == 0
