"""Queries over time (eval.queries): lifetimes, detections, the three queries, the curve."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from helpers import JOINTS, MODELS, Built
from robolethe import Policy, open_ltm
from robolethe.episode import POSE_ID, VISION_ID
from robolethe.eval import queries as Q
from robolethe.eval.localization import last_seen

S = 1_000_000_000  # ns per second


@pytest.fixture(scope="module")
def episode(tiny_episode: Built, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """helpers.write_episode's tiny raw episode (seed 0)."""
    return tiny_episode(tmp_path_factory.mktemp("q") / "ep", 0)


@pytest.fixture(scope="module")
def detector() -> Q.FrameDetector:
    return Q.FrameDetector.colour_pairs(MODELS)


def _by_hand(times_s: dict[str, list[float]], xy: list[tuple[float, float]] | None = None
             ) -> Q.RawEpisode:
    times = {e: np.array([round(t * S) for t in ts], np.int64) for e, ts in times_s.items()}
    poses = np.array(xy if xy is not None else [(t, 0.0) for t in times_s[POSE_ID]], float)
    return Q.RawEpisode(None, times, {e: 100 * t.size for e, t in times.items()}, poses)


def _life(times: np.ndarray, stored: list[bool], died_s: dict[int, float] | None = None
          ) -> Q.EntityLifetime:
    died = np.full(times.shape, Q.NEVER, np.int64)
    for i, t in (died_s or {}).items():
        died[i] = round(t * S)
    return Q.EntityLifetime(times, np.array(stored), died)


# --- lifetimes -------------------------------------------------------------------------------


def test_none_keeps_everything_forever(episode: Path) -> None:
    raw = Q.load_raw(episode)
    replayed = Q.policy_lifetimes(raw, "none", shortcut=False)
    assert replayed.sleeps_ns == () and replayed.rebuilt is None and replayed.bytes_exact
    for eid, times in raw.times.items():
        life = replayed.entities[eid]
        assert np.array_equal(life.times, times)
        assert life.stored.all() and (life.died == Q.NEVER).all()
    # Storing the same data with the same codec gives the raw LTM's bytes, so the shortcut
    # (no replay) is exact.
    assert replayed.final_nbytes == raw.nbytes
    short = Q.policy_lifetimes(raw, "none")
    assert short.final_nbytes == raw.nbytes
    for eid in raw.times:
        assert np.array_equal(short.entities[eid].stored, replayed.entities[eid].stored)
        assert np.array_equal(short.entities[eid].died, replayed.entities[eid].died)


def _synthetic_raw(n_frames: int = 1800, n_poses: int = 6000) -> Q.RawEpisode:
    frames = np.arange(n_frames, dtype=np.int64) * (S // 30)
    poses = np.arange(n_poses, dtype=np.int64) * (S // 100)
    times = {VISION_ID: frames, POSE_ID: poses, JOINTS: poses.copy()}
    nbytes = {VISION_ID: 7400 * n_frames, POSE_ID: 24 * n_poses, JOINTS: 120 * n_poses}
    return Q.RawEpisode(None, times, nbytes, np.zeros((n_poses, 2)))


@pytest.mark.parametrize("share", [0.02, 0.0313, 0.1, 0.37, 0.77, 1.0])
def test_uniform_and_reservoir_hit_the_byte_target(share: float) -> None:
    raw = _synthetic_raw()
    for lifetimes in (Q.uniform_lifetimes(raw, share), Q.reservoir_lifetimes(raw, share, seed=3)):
        assert not lifetimes.bytes_exact
        got = lifetimes.total_nbytes / raw.total_nbytes
        # One snapshot per entity of rounding, at most.
        slack = sum(raw.mean_nbytes(e) for e in raw.times) / raw.total_nbytes
        assert abs(got - share) <= slack, (lifetimes.method, got, share)
        for eid, life in lifetimes.entities.items():
            assert abs(life.kept.sum() - share * raw.times[eid].size) <= 1
    # Uniform: evenly spaced, the stride varying by at most one snapshot.
    keep = Q.uniform_keep(1000, share)
    gaps = np.diff(np.flatnonzero(keep))
    assert keep[0] and (gaps.size == 0 or gaps.max() - gaps.min() <= 1)


def test_uniform_and_reservoir_are_causal() -> None:
    raw = _synthetic_raw(900, 3000)
    share = 0.08
    full_u = Q.uniform_lifetimes(raw, share)
    full_r = Q.reservoir_lifetimes(raw, share, seed=7)
    sizes = {e: int(life.kept.sum()) for e, life in full_r.entities.items()}
    for cut_s in (0.5, 3.3, 17.0, 29.9):
        cut = round(cut_s * S)
        short = raw.until(cut)
        cut_u = Q.uniform_lifetimes(short, share)
        # The budget is the robot's, fixed beforehand: the truncated run gets the same sizes.
        cut_r = Q.reservoir_lifetimes(short, share, seed=7, sizes=sizes)
        for full, part in ((full_u, cut_u), (full_r, cut_r)):
            for eid in raw.times:
                want = full.entities[eid].until(cut)
                got = part.entities[eid]
                assert np.array_equal(got.times, want.times)
                assert np.array_equal(got.stored, want.stored), (full.method, eid, cut_s)
                assert np.array_equal(got.died, want.died), (full.method, eid, cut_s)
    # The reservoir holds its size at every moment once full, and replacement is a death at
    # the replacing snapshot's own time.
    life = full_r.entities[VISION_ID]
    size = sizes[VISION_ID]
    for t in life.times[size::50]:
        assert life.alive(int(t)).sum() == size
    dead = life.stored & (life.died != Q.NEVER)
    assert np.isin(life.died[dead], life.times[life.stored]).all()


def test_reservoir_is_a_uniform_sample() -> None:
    times = np.arange(400, dtype=np.int64) * S
    kept = np.zeros(400)
    for seed in range(300):
        life = Q._reservoir(times, 40, np.random.default_rng(seed))
        kept += life.kept
    # Every position is kept with probability 40/400 = 0.1 (300 draws: sd ≈ 0.017 per
    # position; by quarter, sd ≈ 0.0017).
    quarters = kept.reshape(4, 100).mean(axis=1) / 300
    assert np.allclose(quarters, 0.1, atol=0.01), quarters


def test_an_offline_policy_dies_at_its_sleeps(episode: Path, tmp_path: Path) -> None:
    raw = Q.load_raw(episode)
    ltm = tmp_path / "m.ltm"
    # table1-7: frequency (online) + normalised exponential decay (offline).
    lifetimes = Q.policy_lifetimes(raw, "table1-7", sleep_every_s=2.5, ltm_path=ltm)
    start, end = raw.start_ns, raw.end_ns
    assert lifetimes.sleeps_ns == (start + round(2.5 * S), start + 5 * S,
                                   start + round(7.5 * S), end)
    sleeps = np.array(lifetimes.sleeps_ns)
    died_somewhere = 0
    with open_ltm(ltm) as store:
        for eid, life in lifetimes.entities.items():
            gone = life.stored & (life.died != Q.NEVER)
            died_somewhere += int(gone.sum())
            assert np.isin(life.died[gone], sleeps).all()
            # A sleep judges only what the memory held: nothing dies before it was stored, and
            # each death is at the first sleep after the snapshot's time (normalised decay
            # judges each stretch once).
            first_sleep = sleeps[np.searchsorted(sleeps, life.times[gone])]
            assert np.array_equal(life.died[gone], first_sleep)
            assert np.array_equal(life.times[life.kept], store.times(eid)), eid
            assert lifetimes.final_nbytes[eid] == store.info(eid).stored_nbytes
    assert died_somewhere > 0
    # What was stored is the online filter's verdict alone (table1-1: the same 200 ms
    # frequency filter, no offline step): flushing and sleeping every 2.5 s change nothing.
    online = Q.policy_lifetimes(raw, "table1-1")
    assert online.sleeps_ns == () and online.method == "table1-1"
    for eid in raw.times:
        assert np.array_equal(lifetimes.entities[eid].stored, online.entities[eid].stored)
        assert (online.entities[eid].died == Q.NEVER).all()


def _red_cup_detector(seen: list[tuple[int, ...]]) -> Q.FrameDetector:
    """A detector that finds "cup" where a frame has bright red pixels, noting each frame's
    shape in ``seen``."""

    def detect(image: np.ndarray) -> set[str]:
        seen.append(image.shape)
        return {"cup"} if bool(((image[..., 0] > 200) & (image[..., 1] < 60)).any()) else set()

    return Q.FrameDetector(detect, ("cup",), "fake-red")


def test_reconstructed_frames_are_detected_on_the_reconstruction(episode: Path,
                                                                  tiny_encoder: Any) -> None:
    raw = Q.load_raw(episode)
    seen: list[tuple[int, ...]] = []
    # Raw frames are noisy grey with coloured blocks; an untrained decoder's output is not
    # bright red anywhere.
    det = _red_cup_detector(seen)
    policy = Policy.from_toml("""
name = "latent-only"
[[rule]]
match = "Vision"
[rule.offline]
keep_raw = false
[rule.offline.encoding]
encoder = "wae"
""")
    enc = tiny_encoder  # untrained, 16 px, 8-d
    with pytest.raises(ValueError, match="detector"):
        Q.policy_lifetimes(raw, policy, encoder=enc)
    lifetimes = Q.policy_lifetimes(raw, policy, encoder=enc, detector=det, sleep_every_s=4.0)
    rebuilt = lifetimes.rebuilt
    assert rebuilt is not None and rebuilt.objects == ("cup",)
    frames = raw.times[VISION_ID]
    first_sleep = lifetimes.sleeps_ns[0]
    # Every frame is kept and becomes a reconstruction at the first sleep after it.
    sleeps = np.array(lifetimes.sleeps_ns)
    assert np.array_equal(rebuilt.since, sleeps[np.searchsorted(sleeps, frames)])
    assert all(shape == (48, 64, 3) for shape in seen) and len(seen) == frames.size
    assert not rebuilt.found.any()
    detections = Q.detect_frames(raw, det, cache=False, progress=False)
    assert detections.found.any()
    result = Q.evaluate(lifetimes, raw, detections, every_s=3.0)
    assert Q.query_times(raw, 3.0).tolist() == [3 * S, 6 * S, raw.end_ns]
    # t = 3 s: before the first sleep (4 s) every frame is raw: the cup (0–2 s) is found.
    # t = 6 s: the frames up to 4 s are reconstructions now, but the cup's second window
    #          (5–5.6 s) is still raw until the sleep at the end: found.
    # end: every frame is a reconstruction: not found.
    assert first_sleep == 4 * S
    assert result.where.per_query.tolist() == [[1, 1], [1, 1], [1, 0]]
    assert result.where.outcomes.tolist() == [0, 0, 2]


# --- detections ------------------------------------------------------------------------------


def test_detections_are_cached_in_the_episode(episode: Path, detector: Q.FrameDetector) -> None:
    raw = Q.load_raw(episode)
    first = Q.detect_frames(raw, detector, progress=False)
    files = list((episode / "cache").glob("detections-*.npz"))
    assert len(files) == 1 and detector.digest in files[0].name
    assert first.found.shape == (raw.times[VISION_ID].size, 3) and first.found.any()
    calls = []
    counting = Q.FrameDetector(lambda img: calls.append(1) or detector.detect(img),
                               detector.objects, detector.key)
    again = Q.detect_frames(raw, counting, progress=False)
    assert calls == [] and np.array_equal(again.found, first.found)
    # Another configuration is another file; the cached one is the detector's own result.
    other = Q.FrameDetector.colour_pairs(MODELS, min_pixels=5)
    assert other.digest != detector.digest
    uncached = Q.detect_frames(raw, detector, cache=False, progress=False)
    assert np.array_equal(uncached.found, first.found)
    # The objects the detector sees are the ones drawn (cup at 0–2 s and 5–5.6 s, etc.).
    frames_s = raw.times[VISION_ID] / S
    cup = first.found[:, 0]
    assert cup[(frames_s < 2.0)].all() and not cup[(frames_s >= 2.0) & (frames_s < 5.0)].any()


# --- the queries -----------------------------------------------------------------------------


def test_where_last_seen_by_hand() -> None:
    seconds = [float(t) for t in range(1, 11)]
    raw = _by_hand({VISION_ID: seconds, POSE_ID: seconds})
    frames, poses = raw.times[VISION_ID], raw.times[POSE_ID]
    found = np.zeros((10, 2), bool)
    found[[1, 4], 0] = True  # "a" in the frames at 2 s and 5 s
    found[6, 1] = True       # "b" at 7 s
    detections = Q.FrameDetections(frames, ("a", "b"), found)
    vision_stored = [t in (2, 5) for t in range(1, 11)]
    # The 5 s frame dies at a sleep at 8 s; poses only at 3, 4, 6, 8 and 10 s.
    lifetimes = Q.Lifetimes(
        "hand", {}, {VISION_ID: _life(frames, vision_stored, {4: 8.0}),
                     POSE_ID: _life(poses, [t in (3, 4, 6, 8, 10) for t in range(1, 11)])},
        {}, True)
    assert Q.query_times(raw, 3.0).tolist() == [4 * S, 7 * S, 10 * S]
    result = Q.evaluate(lifetimes, raw, detections, every_s=3.0, tolerance_m=1.0)
    w = result.where
    # t = 4: a (raw: 2 s, x = 2) → method frame 2 s, no pose at or before it: the first
    #        after, 3 s → x = 3, error 1 (correct: the tolerance is inclusive).
    # t = 7: a (raw 5 s) → frame 5 s, pose 4 s: error 1, correct; b (raw 7 s) not stored:
    #        not found.
    # t = 10: a (raw 5 s) → the 5 s frame died at 8 s: frame 2 s, pose 3 s: error 2,
    #        incorrect; b not found.
    assert (w.queries, w.correct, w.incorrect, w.not_found) == (5, 2, 1, 2)
    assert w.errors_m.tolist() == [1.0, 1.0, 2.0]
    assert w.per_query.tolist() == [[1, 1], [2, 1], [2, 0]]
    assert w.ages_s.tolist() == [2.0, 2.0, 0.0, 5.0, 3.0]
    assert w.outcomes.tolist() == [0, 0, 2, 1, 2]
    strict = Q.evaluate(lifetimes, raw, detections, every_s=3.0, tolerance_m=0.5).where
    assert (strict.correct, strict.incorrect, strict.not_found) == (0, 3, 2)
    # A death at a query's own time: the query already sees the memory after that sleep.
    at_query = replace(lifetimes, entities={**lifetimes.entities,
                                            VISION_ID: _life(frames, vision_stored, {4: 10.0})})
    assert Q.evaluate(at_query, raw, detections, every_s=3.0,
                      tolerance_m=1.0).where.outcomes.tolist() == [0, 0, 2, 1, 2]
    # The frame at 2 s became a reconstruction, in which "a" is not found, at the sleep at
    # 10 s: at t = 4 and 7 it was raw; at t = 10 a is not found at all.
    lifetimes.rebuilt = Q.Rebuilt(np.where(frames == 2 * S, 10 * S, Q.NEVER).astype(np.int64),
                                  np.zeros((10, 2), bool), ("a", "b"))
    rebuilt = Q.evaluate(lifetimes, raw, detections, every_s=3.0, tolerance_m=1.0).where
    assert rebuilt.outcomes.tolist() == [0, 0, 2, 2, 2]
    # The raw memory answers itself.
    reference = Q.evaluate(raw.lifetimes(), raw, detections, every_s=3.0).where
    assert reference.correct == reference.queries == 5 and not reference.errors_m.any()


def test_the_history_view_asks_the_final_memory_about_the_past() -> None:
    seconds = [float(t) for t in range(1, 11)]
    raw = _by_hand({VISION_ID: seconds, POSE_ID: seconds})
    frames, poses = raw.times[VISION_ID], raw.times[POSE_ID]
    found = np.zeros((10, 2), bool)
    found[[1, 4], 0] = True  # "a" at 2 s and 5 s
    found[6, 1] = True       # "b" at 7 s
    detections = Q.FrameDetections(frames, ("a", "b"), found)
    # Live, the 2 s frame answers "a" at t = 4 until a sleep at 6 s deletes it; the 5 s and
    # 7 s frames are kept to the end. Every pose is kept.
    vision = _life(frames, [t in (2, 5, 7) for t in range(1, 11)], {1: 6.0})
    lifetimes = Q.Lifetimes("hand", {}, {VISION_ID: vision,
                                         POSE_ID: _life(poses, [True] * 10)}, {}, True)
    history = Q.history_lifetimes(lifetimes)
    h = history.entities[VISION_ID]
    assert h.stored.tolist() == vision.kept.tolist()
    assert bool(np.all(h.died == Q.NEVER))
    assert history.params["view"] == "history"
    both = Q.evaluate(lifetimes, raw, detections, every_s=3.0, tolerance_m=0.5, history=True)
    # t = 4: a (raw 2 s). Live: the 2 s frame is still there (correct). History: it is gone
    # at the end, and no kept frame at or before 4 s shows a: not found.
    assert both.where.outcomes.tolist() == [0, 0, 0, 0, 0]
    assert both.history is not None
    assert both.history.where.outcomes.tolist() == [2, 0, 0, 0, 0]
    assert both.to_json()["history"]["where_last_seen"]["correct"] == 4
    # A memory that never deletes answers its past as it answered live.
    forever = Q.uniform_lifetimes(raw, 0.5)
    live_u = Q.evaluate(forever, raw, detections, every_s=3.0, history=True)
    assert live_u.history is not None
    assert live_u.history.where.outcomes.tolist() == live_u.where.outcomes.tolist()
    # A reconstruction at the end is a reconstruction at every past time.
    lifetimes.rebuilt = Q.Rebuilt(np.where(frames == 5 * S, 9 * S, Q.NEVER).astype(np.int64),
                                  np.zeros((10, 2), bool), ("a", "b"))
    past = Q.history_lifetimes(lifetimes).rebuilt
    assert past is not None and int(past.since[4]) < int(frames[0])


def test_scene_and_pose_by_hand() -> None:
    seconds = [float(t) for t in range(1, 7)]
    raw = _by_hand({VISION_ID: seconds, POSE_ID: seconds})
    frames, poses = raw.times[VISION_ID], raw.times[POSE_ID]
    found = np.array([[1, 0], [1, 1], [0, 1], [0, 0], [1, 0], [1, 1]], bool)
    detections = Q.FrameDetections(frames, ("a", "b"), found)
    lifetimes = Q.Lifetimes(
        "hand", {}, {VISION_ID: _life(frames, [True, True, False, False, False, True],
                                      {1: 4.5}),
                     POSE_ID: _life(poses, [False, False, False, True, False, False])},
        {}, True)
    assert Q.query_times(raw, 2.0).tolist() == [3 * S, 5 * S, 6 * S]
    result = Q.evaluate(lifetimes, raw, detections, every_s=2.0)
    s = result.scene
    # t = 3: method frame 2 s {a, b} vs raw 3 s {b}; t = 5: frame 1 s (2 s died at 4.5) {a}
    # vs {a}; t = 6: {a, b} vs {a, b}.
    assert (s.queries, s.true_positive, s.method_objects, s.raw_objects) == (3, 4, 5, 4)
    assert s.precision == pytest.approx(0.8) and s.recall == 1.0 and s.no_frame == 0
    p = result.pose
    # t = 3: no pose yet (missing); t = 5: pose 4 s vs 5 s; t = 6: pose 4 s vs 6 s.
    assert (p.queries, p.missing) == (3, 1)
    assert p.errors_m.tolist() == [1.0, 2.0] and p.median_m == 1.5
    data = json.loads(json.dumps(result.to_json()))
    assert data["scene_at_t"]["precision"] == pytest.approx(0.8)
    # The 6 s frame becomes a reconstruction showing only "a" at a sleep at 6 s: the query at
    # 6 s sees the reconstruction (t = 6: {a} vs {a, b}).
    rebuilt_found = np.zeros((6, 2), bool)
    rebuilt_found[5, 0] = True
    lifetimes.rebuilt = Q.Rebuilt(np.where(frames == 6 * S, 6 * S, Q.NEVER).astype(np.int64),
                                  rebuilt_found, ("a", "b"))
    s = Q.evaluate(lifetimes, raw, detections, every_s=2.0).scene
    assert (s.true_positive, s.method_objects, s.raw_objects) == (3, 4, 4)
    assert data["pose_at_t"]["missing"] == 1 and data["query_times_s"] == [3.0, 5.0, 6.0]
    # Held at t = 3: frames 1, 2 and no pose of 3 + 3 snapshots (100 bytes each); at t = 5:
    # frame 1 and the 4 s pose of 5 + 5; at t = 6: frames 1, 6 and the pose of 6 + 6.
    assert result.alive_share_bytes.tolist() == pytest.approx([2 / 6, 2 / 10, 3 / 12])


def test_the_last_query_agrees_with_the_end_of_episode_task(
        episode: Path, detector: Q.FrameDetector, tmp_path: Path) -> None:
    raw = Q.load_raw(episode)
    detections = Q.detect_frames(raw, detector, progress=False)
    ltm = tmp_path / "m.ltm"
    lifetimes = Q.policy_lifetimes(raw, "table1-6", ltm_path=ltm)
    result = Q.evaluate(lifetimes, raw, detections, every_s=2.0)
    with open_ltm(ltm) as store:
        answers = last_seen(store, detector.detect, detector.objects)
    with open_ltm(episode / "raw.ltm") as store:
        reference = last_seen(store, detector.detect, detector.objects)
    seen = [name for name in detector.objects if reference[name] is not None]
    # The end query asks exactly about the objects the reference found, with the same verdicts.
    n_end, correct_end = result.where.per_query[-1].tolist()
    assert n_end == len(seen) == 3
    expected = 0
    for name in seen:
        got, ref = answers[name], reference[name]
        assert ref is not None and ref.position is not None
        if got is not None and got.position is not None and np.hypot(
                got.position[0] - ref.position[0], got.position[1] - ref.position[1]) <= 0.5:
            expected += 1
    assert correct_end == expected
    shares = result.to_json()
    assert 0 < shares["share_bytes"] < 1 and shares["bytes_exact"]
    assert shares["where_last_seen"]["queries"] == result.where.queries > n_end
    assert result.kept_bytes == {str(e): store_bytes for e, store_bytes in
                                 lifetimes.final_nbytes.items()}


# --- accuracy against storage ----------------------------------------------------------------


def _result(method: str, share: float, accuracy: float) -> Q.QueryResult:
    where = Q.WhereStats(queries=100, correct=round(100 * accuracy))
    return Q.QueryResult("ep", method, {}, 10.0, 0.5, {"e": 1}, {"e": 1},
                         {"e": round(share * 1_000_000)}, {"e": 1_000_000}, True, where,
                         Q.SceneStats(), Q.PoseStats(), 0.0, 0.0)


def test_storage_auc_by_hand() -> None:
    families = {
        # linear in log10(share) from 0.2 at 1 % to 1.0 at 100 %: mean 0.6 over [1 %, 100 %]
        "uniform": [_result("uniform", s, a) for s, a in ((0.01, 0.2), (0.1, 0.6), (1.0, 1.0))],
        "good": [_result("good", s, a) for s, a in ((0.001, 0.5), (0.01, 0.6), (1.0, 1.0))],
    }
    areas = Q.storage_auc(families)
    assert areas["uniform"].lo_share == pytest.approx(0.01)
    assert areas["uniform"].hi_share == pytest.approx(1.0)
    assert areas["uniform"].area == pytest.approx(0.6) and areas["uniform"].relative == 1.0
    assert areas["good"].area == pytest.approx(0.8)
    assert areas["good"].relative == pytest.approx(0.8 / 0.6)
    # A third family narrows the common range to [10 %, 100 %]: uniform runs 0.6 → 1.0 there
    # (mean 0.8); good, interpolated, 0.8 → 1.0 (mean 0.9).
    families["narrow"] = [_result("narrow", s, 0.5) for s in (0.1, 1.0)]
    narrow = Q.storage_auc(families)
    assert narrow["uniform"].area == pytest.approx(0.8)
    assert narrow["good"].area == pytest.approx(0.9)
    assert narrow["narrow"].relative == pytest.approx(0.5 / 0.8)
    with pytest.raises(ValueError, match="uniform"):
        Q.storage_auc({"good": families["good"]})
    with pytest.raises(ValueError, match="overlap"):
        Q.storage_auc({"uniform": families["uniform"][:1],
                       "far": [_result("far", 0.5, 1.0)]})


def test_a_method_that_stores_no_frame_answers_nothing() -> None:
    assert Q._last_true(np.zeros((3, 0), bool), axis=1).tolist() == [-1, -1, -1]
    life = Q.EntityLifetime(np.array([1, 2, 3], np.int64), np.zeros(3, bool),
                            np.full(3, Q.NEVER, np.int64))
    queries = np.array([1, 5], np.int64)
    assert Q._newest_alive(life, queries).tolist() == [-1, -1]
    assert Q._last_sightings(life, np.ones((3, 2), bool), None, queries).tolist() == [[-1, -1]] * 2


def test_frames_a_budget_demotes_are_detected_on_what_is_stored(episode: Path,
                                                                tmp_path: Path) -> None:
    """A tiers step without an age for its lossy tier still stores frames lossy when a budget
    demotes them before deleting: those are detected again on the lossy pixels."""
    from robolethe.store import open_ltm
    from robolethe.store.codec import tier_of

    raw = Q.load_raw(episode)
    seen: list[tuple[int, ...]] = []
    det = _red_cup_detector(seen)
    policy = Policy.from_toml("""
name = "demoting-budget"
[[rule]]
match = "Vision"
[rule.budget]
bytes = "30%"
[rule.offline.tiers]
codec = "jpeg"
quality = 30
""")
    path = tmp_path / "m.ltm"
    lifetimes = Q.policy_lifetimes(raw, policy, detector=det, sleep_every_s=4.0, ltm_path=path)
    with open_ltm(path) as ltm:
        lossy = [t for t, c in ltm.field_codecs(VISION_ID, "image") if tier_of(c) == "lossy"]
    assert lossy, "the budget demoted no frame: the test proves nothing"
    rebuilt = lifetimes.rebuilt
    assert rebuilt is not None
    frames = raw.times[VISION_ID]
    marked = set(frames[rebuilt.since != Q.NEVER].tolist())
    assert set(lossy) <= marked
    assert len(seen) == len(marked)  # detected once each, on the stored (lossy) pixels


def test_a_sightings_policy_keeps_every_end_answer_where_a_budget_alone_does_not(
        episode: Path, detector: Q.FrameDetector, tmp_path: Path) -> None:
    """Replayed with the detector's names in each frame, a 5 % camera budget with
    [rule.sightings] keeps the newest frame of every object (and the pose before it), so the
    end-of-episode answers are the raw episode's; the same budget without it loses some."""
    from robolethe.store import open_ltm

    raw = Q.load_raw(episode)
    detections = Q.detect_frames(raw, detector, progress=False)
    text = """
name = "{name}"
[[rule]]
match = "Vision"
[rule.budget]
bytes = "5%"
[rule.online.similarity]
d_min = "auto"
distance = "mse"
n = 2
fields = ["image"]
{extra}
[[rule]]
match = "RobotState"
[rule.budget]
bytes = "5%"
[rule.online.similarity]
d_min = "auto"
distance = "mse"
n = 2
"""
    sighted = Policy.from_toml(text.format(
        name="sighted", extra=f'[rule.sightings]\npose = "{POSE_ID}"'))
    plain = Policy.from_toml(text.format(name="plain", extra=""))
    path = tmp_path / "s.ltm"
    with_names = Q.policy_lifetimes(raw, sighted, sleep_every_s=1.0, sightings=detections,
                                    ltm_path=path)
    without = Q.policy_lifetimes(raw, plain, sleep_every_s=1.0)
    with open_ltm(path) as ltm:
        labels = dict(ltm.data_arrays(VISION_ID, "labels"))
        assert set(labels.values()) >= {"toy"}  # the names went in with the frames
    ends = {}
    for name, life in (("sighted", with_names), ("plain", without)):
        result = Q.evaluate(life, raw, detections, every_s=1.0)
        queries, correct = result.where.per_query[-1].tolist()  # the last query: the end
        ends[name] = (int(correct), int(queries))
        assert result.share_bytes <= 0.051  # both hold their budget
        if name == "sighted":
            assert result.where.correct == result.where.queries  # every query over time
    assert ends["sighted"] == (3, 3)
    assert ends["plain"][0] < 3, "the budget alone kept every answer: the test proves nothing"
