"""End-of-episode failures put in categories (robolethe.eval.end_failures), on a hand-made
episode where each object fails for one known reason."""

from __future__ import annotations

import numpy as np
import pytest

from robolethe.episode import POSE_ID, VISION_ID
from robolethe.eval import queries as Q
from robolethe.eval.end_failures import CATEGORIES, diagnose, summary_lines

S = 1_000_000_000
N = 20  # frames, one per second; the robot drives 0.2 m per frame along x
OBJECTS = ("ok", "glimpse", "missed", "false", "moved", "pose")
KEPT = [4, 5, 7, 14, 19]  # frames the method holds at the end
EVICTED = 10  # stored, then deleted at frame 12's time


def _episode() -> tuple[Q.RawEpisode, Q.FrameDetections, np.ndarray, Q.Lifetimes]:
    times = np.arange(N, dtype=np.int64) * S
    xy = np.stack([np.arange(N) * 0.2, np.zeros(N)], axis=1)
    raw = Q.RawEpisode(None, {VISION_ID: times, POSE_ID: times.copy()},
                       {VISION_ID: N * 1000, POSE_ID: N * 24}, xy)
    found = np.zeros((N, len(OBJECTS)), bool)
    visible = np.zeros((N, len(OBJECTS)), np.int32)

    def obj(name: str, detected: list[int], seen: list[int]) -> None:
        k = OBJECTS.index(name)
        found[detected, k] = True
        visible[seen, k] = 50

    obj("ok", [2, 3, 4], [2, 3, 4])                       # kept frame 4 is the reference
    obj("glimpse", [5, 10, 11], [5, 10, 11])              # last sighting 10-11: nothing kept
    obj("missed", [16], [13, 14, 15, 16])                 # kept 14 in the run, not detected
    obj("false", [6, 7, 18], [6, 7])                      # 18: one frame, nothing visible
    obj("moved", [0, 1, 2, 3, 4, 5, 9], list(range(10)))  # kept 5 in the run, 0.8 m from 9
    obj("pose", [19], [17, 18, 19])                       # frame 19 kept; its poses are not
    det = Q.FrameDetections(times, OBJECTS, found)

    stored = np.zeros(N, bool)
    stored[KEPT + [EVICTED]] = True
    died = np.full(N, Q.NEVER, np.int64)
    died[EVICTED] = times[12]
    pose_stored = np.zeros(N, bool)
    pose_stored[:12] = True  # the poses after 11 s were never kept
    life = Q.Lifetimes("hand", {}, {
        VISION_ID: Q.EntityLifetime(times, stored, died),
        POSE_ID: Q.EntityLifetime(times, pose_stored, np.full(N, Q.NEVER, np.int64))},
        {VISION_ID: 5000, POSE_ID: 12 * 24}, False)
    return raw, det, visible, life


def test_each_failure_gets_its_category() -> None:
    raw, det, visible, life = _episode()
    d = diagnose(life, raw, det, visible, OBJECTS, episode="hand")
    got = {f.obj: f for f in d.failures}
    assert d.asked == len(OBJECTS)
    assert d.correct == 1 and "ok" not in got
    assert {o: f.category for o, f in got.items()} == {
        "glimpse": "glimpse", "missed": "missed", "false": "false-reference",
        "moved": "moved", "pose": "pose"}
    g = got["glimpse"]
    assert g.run_s == (10.0, 11.0) and g.run_frames == 2
    assert (g.stored, g.kept, g.evicted_showing) == (1, 0, 1)  # the eviction lost it
    assert g.evicted_correct == 1  # frame 10 is 0.2 m from the reference frame 11
    assert g.answer_s == 5.0 and g.error_m == pytest.approx(1.2)
    assert got["missed"].outcome == "not found" and got["missed"].kept == 1
    assert got["false"].run_s is None and got["false"].reference_s == 18.0
    assert got["moved"].answer_s == 5.0 and got["moved"].moved_m == pytest.approx(0.8)
    assert got["pose"].answer_s == 19.0 and got["pose"].moved_m == 0.0
    assert got["pose"].error_m == pytest.approx(1.6)  # placed by the pose at 11 s
    assert d.counts() == {"glimpse": 1, "missed": 1, "false-reference": 1, "moved": 1,
                          "false-reference-run": 0, "pose": 1}
    assert list(d.counts()) == list(CATEGORIES)


def test_correct_count_is_the_end_query_of_evaluate() -> None:
    raw, det, visible, life = _episode()
    end = Q.evaluate(life, raw, det, every_s=5.0).where.per_query[-1]
    d = diagnose(life, raw, det, visible, OBJECTS)
    assert (d.asked, d.correct) == (int(end[0]), int(end[1]))
    # The raw memory answers everything itself.
    full = diagnose(raw.lifetimes(), raw, det, visible, OBJECTS)
    assert full.correct == full.asked and not full.failures


def test_summary_table_totals() -> None:
    raw, det, visible, life = _episode()
    d = diagnose(life, raw, det, visible, OBJECTS, episode="a")
    lines = summary_lines([d, d])
    assert lines[2].startswith("| a | 1/6 | 1 | 1 | 1 | 1 | 0 | 1 |")
    assert lines[-1] == "| all | 2/12 | 2 | 2 | 2 | 2 | 0 | 2 |"


def test_ground_truth_of_another_shape_is_refused() -> None:
    raw, det, visible, life = _episode()
    with pytest.raises(ValueError, match="visible_pixels"):
        diagnose(life, raw, det, visible[:-1], OBJECTS)
    with pytest.raises(ValueError, match="lacks the detected objects"):
        diagnose(life, raw, det, visible, ("a", "b", "c", "d", "e", "f"))


def test_a_memory_without_poses_fails_as_pose_not_as_glimpse() -> None:
    raw, det, visible, life = _episode()
    times = raw.times[POSE_ID]
    no_pose = Q.EntityLifetime(times, np.zeros(N, bool), np.full(N, Q.NEVER, np.int64))
    life.entities[POSE_ID] = no_pose
    d = diagnose(life, raw, det, visible, OBJECTS)
    got = {f.obj: f for f in d.failures}
    assert d.correct == 0 and all(f.outcome == "not found" for f in d.failures)
    # A kept frame shows "ok" (frame 4) and "pose" (frame 19): only the poses are missing.
    assert got["ok"].category == "pose" and got["pose"].category == "pose"
    assert got["glimpse"].category == "glimpse"  # frame 5 shows it, outside its last sighting
