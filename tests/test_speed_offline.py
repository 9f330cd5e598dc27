"""The faster offline pass (issue 15) decides exactly as the per-frame one did.

The speed-ups: images decoded and resized on a thread pool in batches (store/bulk.py,
``TrainedEncoder.prepare``), latents written every few thousand frames, the latent filter
scoring runs of latents as one matrix product, numeric fields read as one matrix. Each is
compared here with the straightforward per-frame version it replaced; the speed itself is
measured by ``benchmarks/bench_core.py --part offline``, not here.
"""

from __future__ import annotations

import shutil
import sqlite3
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from robolethe import Memory, Policy, open_ltm
from robolethe.encoders.wae import EncoderError, TrainedEncoder, WAEConfig
from robolethe.episode import POSE_ID, VISION_ID
from robolethe.errors import StoreError
from robolethe.eval.localization import DetectionCache, SearchStats, last_seen
from robolethe.filters.distance import cosine_distance, cosine_distances
from robolethe.offline import sleep as sleep_module
from robolethe.offline.latent import LatentFilter
from robolethe.offline.sleep import sleep
from robolethe.store import bulk
from robolethe.testing.synthetic import IMAGE_ID, JOINTS_ID, StreamConfig, generate

POSE = "RobotState/Localization/robot/pose"

POLICY = """
name = "speed-check"
[[rule]]
match = "Vision"
[rule.offline.decay]
a_min = 1.2
[rule.offline.encoding]
encoder = "wae"
[rule.offline.latent]
a_min_latent = 0.0005
n = 2
[[rule]]
match = "RobotState"
[rule.offline.decay]
a_min = 1.2
[rule.offline.latent]
a_min_latent = 0.001
"""


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 6 s generated stream (160×120 camera at 30 Hz, joints) plus a pose with scalars."""
    path = tmp_path_factory.mktemp("speed") / "raw.ltm"
    with Memory(path, ledger=False) as mem:
        for e, t, f in generate(StreamConfig(duration_s=6, seed=2)):
            mem.commit(e, t, f)
        for i in range(300):
            mem.commit(POSE, i * 20_000_000, {"pose": np.array([np.sin(i / 9), i * 0.01, 0.2]),
                                              "speed": float(i % 7), "lap": i // 50,
                                              "moving": i % 3 == 0})
    return path


@pytest.fixture(scope="module")
def encoder(small_encoder: TrainedEncoder) -> TrainedEncoder:
    """Untrained, 32 px, 16-d (conftest.py)."""
    return small_encoder


def _reference_judge(self: LatentFilter, latents: np.ndarray,
                     history: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 3 one latent at a time, as the filter judged before it scored runs at once."""
    z = np.asarray(latents, dtype=np.float64)
    norms = np.linalg.norm(z, axis=1)
    unit = np.divide(z, norms[:, None], out=np.zeros_like(z), where=norms[:, None] > 0)
    sq = (norms > 0).astype(np.float64)
    refs: list[tuple[np.ndarray, float]] = []
    if history is not None and len(history):
        h = np.asarray(history, dtype=np.float64)[-self.n:]
        hn = np.linalg.norm(h, axis=1)
        hu = np.divide(h, hn[:, None], out=np.zeros_like(h), where=hn[:, None] > 0)
        refs = [(u, float(n > 0)) for u, n in zip(hu, hn, strict=True)]
    kept = np.zeros(len(z), bool)
    scores = np.full(len(z), np.nan)
    for i in range(len(z)):
        keep = True
        if refs:
            scores[i] = np.mean([cosine_distance(float(r @ unit[i]), float(sq[i]), rs)
                                 for r, rs in refs])
            keep = self.a_min_latent <= scores[i]
        if keep:
            kept[i] = True
            refs = (refs + [(unit[i], float(sq[i]))])[-self.n:]
    return kept, scores


def _reference_batches(reader: Any, entity: Any, field: str, times: Any, batch_size: int = 256,
                       prepare: Any = None, workers: Any = None
                       ) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """One frame after another on this thread, full size (the encoder resizes the stack)."""
    pairs = list(reader.data_arrays(entity, field, times))
    for start in range(0, len(pairs), batch_size):
        chunk = pairs[start:start + batch_size]
        yield np.array([t for t, _ in chunk], np.int64), np.stack([f for _, f in chunk])


def test_decoded_batches_yield_what_data_arrays_yields(recorded: Path) -> None:
    with open_ltm(recorded) as ltm:
        times = ltm.times(IMAGE_ID)
        wanted = times[::3].tolist() + [int(times[-1]) + 1]  # one time that is not stored
        expected = list(ltm.data_arrays(IMAGE_ID, "image", wanted))
        for workers in (1, 3):
            got = list(bulk.decoded_batches(ltm, IMAGE_ID, "image", wanted, batch_size=7,
                                            workers=workers))
            assert [len(t) for t, _ in got[:-1]] == [7] * (len(got) - 1)
            flat_t = np.concatenate([t for t, _ in got]).tolist()
            assert flat_t == [t for t, _ in expected]
            frames = np.concatenate([f for _, f in got])
            assert np.array_equal(frames, np.stack([f for _, f in expected]))
        # prepare runs on each frame; a generator left early stops cleanly.
        half = bulk.decoded_batches(ltm, IMAGE_ID, "image", wanted, batch_size=5,
                                    prepare=lambda f: f[::2, ::4].copy())
        t0, small = next(half)
        half.close()
        assert small.shape == (5, 60, 40, 3)
        assert np.array_equal(small[2], expected[2][1][::2, ::4])
        assert t0.tolist() == [t for t, _ in expected[:5]]
        assert list(bulk.decoded_batches(ltm, IMAGE_ID, "image", [])) == []
        with pytest.raises(ValueError, match="batch_size"):
            next(bulk.decoded_batches(ltm, IMAGE_ID, "image", wanted, batch_size=0))


def test_every_image_kind_decodes_as_the_store_decodes_it(tmp_path: Path) -> None:
    """The fast PNG decoder (imagecodecs) gives the store codec's pixels, channel order
    included, for every layout the writer stores as PNG."""
    rng = np.random.default_rng(5)
    kinds = {"Vision/ImageRGB/cam/rgb": rng.integers(0, 256, (6, 30, 40, 3), dtype=np.uint8),
             "Vision/ImageRGB/cam/rgba": rng.integers(0, 256, (6, 30, 40, 4), dtype=np.uint8),
             "Vision/Grey/cam/mono": rng.integers(0, 256, (6, 30, 40), dtype=np.uint8),
             "Vision/Grey/cam/mono1": rng.integers(0, 256, (6, 30, 40, 1), dtype=np.uint8),
             "Vision/Depth/cam/depth": rng.integers(0, 65536, (6, 30, 40), dtype=np.uint16)}
    path = tmp_path / "kinds.ltm"
    with Memory(path, ledger=False) as mem:
        for eid, frames in kinds.items():
            for i, frame in enumerate(frames):
                mem.commit(eid, i * 1_000_000, {"image": frame})
    with open_ltm(path) as ltm:
        for eid, frames in kinds.items():
            assert {c for _, c in ltm.field_codecs(eid, "image")} == {"png"}
            (times, got), = bulk.decoded_batches(ltm, eid, "image", ltm.times(eid).tolist())
            want = np.stack([f for _, f in ltm.data_arrays(eid, "image")])
            assert got.dtype == want.dtype and np.array_equal(got, want), eid
            assert np.array_equal(got, frames), eid


def test_a_damaged_image_is_a_store_error(recorded: Path, tmp_path: Path) -> None:
    path = tmp_path / "damaged.ltm"
    shutil.copy(recorded, path)
    with open_ltm(path) as ltm:
        victim = int(ltm.times(IMAGE_ID)[10])
    conn = sqlite3.connect(path)
    with conn:
        conn.execute("UPDATE blobs SET data = x'89504e47' WHERE field = 'image' AND snapshot = "
                     "(SELECT id FROM snapshots WHERE t = ?)", (victim,))
    conn.close()
    with open_ltm(path) as ltm, pytest.raises(StoreError, match="damaged"):
        list(bulk.decoded_batches(ltm, IMAGE_ID, "image", ltm.times(IMAGE_ID).tolist(),
                                  batch_size=4, workers=2))


def test_prepared_frames_encode_exactly_as_the_frames(encoder: TrainedEncoder) -> None:
    rng = np.random.default_rng(3)
    rgb = rng.integers(0, 256, (9, 120, 160, 3), dtype=np.uint8)
    rgba = np.concatenate([rgb, np.full((9, 120, 160, 1), 255, np.uint8)], axis=3)
    small = rng.integers(0, 256, (9, 20, 24, 3), dtype=np.uint8)  # upscaled, not area
    for frames in (rgb, rgba, small):
        prepared = np.stack([encoder.prepare(f) for f in frames])
        assert prepared.shape == (9, 32, 32, 3)
        assert np.array_equal(encoder.encode(prepared),
                              encoder.encode(frames))
    grey = TrainedEncoder.untrained(WAEConfig(image_size=32, latent_dim=8, base_channels=8,
                                              pixel_kind="mono8"))
    mono = rng.integers(0, 256, (4, 48, 64), dtype=np.uint8)
    assert grey.prepare(mono[0]).shape == (32, 32, 1)
    assert np.array_equal(grey.encode(np.stack([grey.prepare(f) for f in mono])),
                          grey.encode(list(mono)))
    with pytest.raises(EncoderError, match="mono8 .*rgb8"):
        encoder.prepare(mono[0])


def test_latent_filter_decides_as_one_latent_at_a_time() -> None:
    rng = np.random.default_rng(1)
    for trial in range(150):
        n, size, dim = int(rng.integers(1, 4)), int(rng.integers(0, 500)), int(rng.integers(1, 12))
        z = np.cumsum(rng.normal(size=(size, dim)) * rng.uniform(0.01, 0.6), axis=0)
        z += rng.normal(size=dim)
        if size and trial % 3 == 0:
            z[rng.integers(0, size, 4)] = 0.0  # zero vectors: distance 0 to zero, 1 to others
        history = None if trial % 2 else rng.normal(size=(int(rng.integers(0, 4)), dim))
        a_min = float(rng.choice([0.0, 1e-4, 0.005, 0.1, 0.3, 1.0, 2.5]))
        f = LatentFilter(a_min, n)
        kept, scores = f.judge(z, history)
        want_kept, want_scores = _reference_judge(f, z, history)
        assert np.array_equal(kept, want_kept), (trial, n, size, a_min)
        assert np.array_equal(np.isnan(scores), np.isnan(want_scores))
        np.testing.assert_allclose(scores, want_scores, rtol=0, atol=1e-12)


def test_cosine_distances_apply_the_one_rule() -> None:
    dots = np.array([0.5, -0.25, 0.0, 0.0, 0.3])
    xx = np.array([1.0, 4.0, 0.0, 0.0, 2.0])
    yy = np.array([1.0, 1.0, 0.0, 3.0, 0.5])
    want = [cosine_distance(d, x, y) for d, x, y in zip(dots, xx, yy, strict=True)]
    assert cosine_distances(dots, xx, yy).tolist() == want
    assert cosine_distances(0.5, 1.0, np.array([1.0, 0.0])).tolist() == [0.5, 1.0]


def _per_field_raw_vectors(store: Any, eid: Any) -> tuple[np.ndarray, np.ndarray]:
    """The reference: every numeric field read snapshot by snapshot through the reader."""
    schema = store.schema(eid)
    numeric = [n for n, s in schema.items() if s.kind in ("array", "int", "float", "bool")]
    if not numeric:
        return np.zeros(0, np.int64), np.zeros((0, 0))
    columns = []
    times = np.zeros(0, np.int64)
    for name in numeric:
        pairs = list(store.data_arrays(eid, name))
        times = np.array([t for t, _ in pairs], dtype=np.int64)
        columns.append(np.stack([np.asarray(v, dtype=np.float64).ravel() for _, v in pairs])
                       if pairs else np.zeros((0, 0)))
    if not times.size:
        return times, np.zeros((0, 0))
    return times, np.concatenate(columns, axis=1)


def test_numeric_fields_read_in_bulk_as_one_by_one(recorded: Path) -> None:
    with open_ltm(recorded) as ltm:
        for eid in (POSE, JOINTS_ID, IMAGE_ID):
            times, vectors = bulk.raw_vectors(ltm, eid)
            want_t, want_v = _per_field_raw_vectors(ltm, eid)
            assert np.array_equal(times, want_t) and np.array_equal(vectors, want_v)
        assert bulk.raw_vectors(ltm, POSE)[1].shape == (300, 6)  # pose 3 + three scalars


def _ledger(path: Path) -> tuple[list[tuple[str, int, str, bool]], np.ndarray]:
    """Every decision (entity, time, mechanism, kept) in order, and the scores (NaN: none)."""
    with open_ltm(path) as ltm:
        rows = sorted((str(r.entity), r.time_ns, r.mechanism, r.kept,
                       np.nan if r.score is None else r.score) for r in ltm.ledger())
    return [r[:4] for r in rows], np.array([r[4] for r in rows])


def test_sleep_decides_as_the_per_frame_pass(recorded: Path, encoder: TrainedEncoder,
                                             tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    before, after = tmp_path / "before.ltm", tmp_path / "after.ltm"
    shutil.copy(recorded, before)
    shutil.copy(recorded, after)
    policy = Policy.from_toml(POLICY)
    monkeypatch.setattr(sleep_module, "ENCODE_BATCH", 32)  # several batches, prefetched
    with monkeypatch.context() as old:
        old.setattr(bulk, "decoded_batches", _reference_batches)
        old.setattr(bulk, "raw_vectors", _per_field_raw_vectors)
        old.setattr(LatentFilter, "judge", _reference_judge)
        want = sleep(before, policy, encoder=encoder, progress=False)
    monkeypatch.setattr(sleep_module, "LATENT_WRITE_EVERY", 50)  # several latent writes
    got = sleep(after, policy, encoder=encoder, progress=False)
    for w, g in zip(want.entities, got.entities, strict=True):
        assert (g.id, g.before, g.after, g.forgotten, g.encoded) == \
            (w.id, w.before, w.after, w.forgotten, w.encoded)
    image = next(e for e in got.entities if str(e.id) == IMAGE_ID)
    assert image.encoded > 0 and image.forgotten["decay"] > 0 and image.forgotten["latent"] > 0
    assert 0 < image.after < image.before
    decisions, scores = _ledger(after)
    want_decisions, want_scores = _ledger(before)
    assert decisions == want_decisions and len(decisions) > 1000
    np.testing.assert_allclose(scores, want_scores, rtol=0, atol=1e-12)
    with open_ltm(before) as a, open_ltm(after) as b:
        for eid in a.entities():
            assert np.array_equal(a.times(eid), b.times(eid))
        ta, za, _ = a.latents(IMAGE_ID)
        tb, zb, _ = b.latents(IMAGE_ID)
        assert np.array_equal(ta, tb) and len(ta) == image.after
        np.testing.assert_allclose(zb, za, rtol=0, atol=1e-5)


def test_backward_search_on_threads_answers_as_on_one(tmp_path: Path) -> None:
    """``last_seen(workers=3)`` detects frames on a thread pool: the same answers, counters
    and cache as one thread, and each answer is the newest frame showing the object."""
    rng = np.random.default_rng(7)
    shown = rng.random((120, 12)) < 0.08  # frame i shows object j
    shown[:, 11] = False  # never seen: the search runs to the oldest frame
    path = tmp_path / "search.ltm"
    with Memory(path, ledger=False) as mem:
        for i in range(120):
            image = np.zeros((16, 16, 3), np.uint8)
            image[0, :12, 0] = shown[i] * 255
            mem.commit(VISION_ID, i * 10**8, {"image": image})
            mem.commit(POSE_ID, i * 10**8, {"pose": np.array([i * 0.1, -i * 0.1, 0.0])})

    def detect(image: np.ndarray) -> set[str]:
        return {f"o{j}" for j in np.flatnonzero(image[0, :12, 0])}

    names = [f"o{j}" for j in range(12)]
    results = []
    for workers in (1, 3):
        stats, cache = SearchStats(), DetectionCache()
        with open_ltm(path) as ltm:
            answers = last_seen(ltm, detect, names, cache=cache, stats=stats, workers=workers)
            again = last_seen(ltm, detect, names, cache=cache, workers=workers)
        assert again == answers
        results.append((answers, stats, len(cache)))
    assert results[0] == results[1]
    answers, stats, cached = results[0]
    assert stats.frames_searched == stats.frames_detected == cached == 120
    for j, name in enumerate(names):
        seen = np.flatnonzero(shown[:, j])
        if seen.size:
            i = int(seen[-1])
            assert answers[name] is not None and answers[name].time_ns == i * 10**8
            assert answers[name].position == pytest.approx((i * 0.1, -i * 0.1))
        else:
            assert answers[name] is None
    with open_ltm(path) as ltm:  # found early: the search stops there
        few = SearchStats()
        last_seen(ltm, detect, ["o0"], stats=few, workers=3)
        assert few.frames_searched == 120 - int(np.flatnonzero(shown[:, 0])[-1])
        with pytest.raises(ValueError, match="workers"):
            last_seen(ltm, detect, names, workers=0)
