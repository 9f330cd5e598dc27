"""Storage tiers: codecs and their tiers, the tiers step of sleep, compact latents, encoders
kept in a shared model file, an old-format LTM, and compressed bag streams kept as they came."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from robolethe import Memory, open_ltm
from robolethe.cli import cli
from robolethe.errors import PolicyError, StoreError
from robolethe.offline.sleep import sleep
from robolethe.policy import Policy
from robolethe.snapshot import FieldSpec
from robolethe.store import SQLiteWriter, codec
from robolethe.store.check import check_ltm
from robolethe.store.schema import VERSION

CAM = "Vision/ImageRGB/cam/rgb"
POSE = "RobotState/Localization/bot/pose"
S = 10**9


def _frame(i: int, h: int = 48, w: int = 64) -> np.ndarray:
    """A textured RGB frame (smooth gradients + a moving square), different per i."""
    y, x = np.mgrid[0:h, 0:w]
    img = np.stack([(x * 4 + i * 7) % 256, (y * 5 + i * 3) % 256, (x + y + i) % 256],
                   axis=-1).astype(np.uint8)
    img[10:20, (i * 3) % (w - 10):(i * 3) % (w - 10) + 10] = (250, 30, 30)
    # sensor noise, so that lossless codecs do not beat lossy ones (as on real cameras)
    noise = np.random.default_rng(i).integers(-6, 7, img.shape)
    return np.clip(img.astype(int) + noise, 0, 255).astype(np.uint8)


def _policy(tiers: str, extra: str = "") -> Policy:
    return Policy.from_toml(f'name = "t"\n[[rule]]\nmatch = "Vision"\n{extra}'
                            f"[rule.offline.tiers]\n{tiers}\n")


def _record(path: Path, n: int = 20) -> None:
    with Memory(path, policy="none", capacity=0, background=False) as mem:
        for i in range(n):
            mem.commit(CAM, i * S, {"image": _frame(i)})
            mem.commit(POSE, i * S, {"pose": np.array([i, 0.0, 0.0])})


@pytest.mark.parametrize("shape", [(48, 64, 3), (48, 64), (48, 64, 1), (48, 64, 4)])
def test_lossless_webp_round_trips_exactly_and_lossy_codecs_stay_close(shape: tuple[int, ...]
                                                                       ) -> None:
    rng = np.random.default_rng(1)
    img = cv2.GaussianBlur(rng.integers(0, 256, shape, np.uint8), (5, 5), 0).reshape(shape)
    spec = FieldSpec("array", "|u1", shape)
    data = codec.encode_image(spec, img, "webp-lossless")
    np.testing.assert_array_equal(codec.decode(spec, "webp-lossless", data), img)
    assert codec.tier_of("webp-lossless") == "raw" and codec.tier_of("png") == "raw"
    for name in ("webp", "jpeg"):
        if not codec.supports(spec, name):
            assert name == "jpeg" and shape[-1] == 4  # JPEG has no alpha
            continue
        back = codec.decode(spec, name, codec.encode_image(spec, img, name, quality=90))
        assert back.shape == img.shape and back.dtype == np.uint8
        assert np.abs(back.astype(int) - img).mean() < 10  # blurred noise: a hard case
        assert codec.tier_of(name) == "lossy"
    deep = FieldSpec("array", "<u2", (48, 64))
    assert codec.supports(deep, "png") and not codec.supports(deep, "webp")
    with pytest.raises(StoreError, match="unknown codec"):
        codec.tier_of("gif")


def test_compressed_pixels_are_stored_as_their_bytes_and_cannot_drift() -> None:
    img = _frame(3)
    jpeg = cv2.imencode(".jpg", img[:, :, ::-1])[1].tobytes()
    pixels = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_UNCHANGED)[:, :, ::-1]
    marked = codec.with_original(pixels, jpeg)
    spec = FieldSpec("array", "|u1", img.shape)
    assert codec.encode(spec, marked) == ("jpeg", jpeg)
    assert not marked.flags.writeable
    assert codec.original_of(marked + 1) is None  # derived pixels are plain pixels
    # A PNG with alpha whose alpha the ingest dropped is not these pixels' bytes.
    rgba = cv2.imencode(".png", np.dstack([img, np.full(img.shape[:2], 9, np.uint8)]))[1]
    assert codec.original_of(codec.with_original(pixels, rgba.tobytes())) is None
    assert codec.original_of(codec.with_original(pixels, b"not an image")) is None


@pytest.mark.parametrize("dtype", ["float16", "int8"])
def test_compact_latents_keep_vectors_and_eq3_decisions(dtype: str) -> None:
    from robolethe.offline.latent import LatentFilter

    rng = np.random.default_rng(2)
    walk = np.cumsum(rng.normal(size=(400, 32)).astype(np.float32), axis=0)
    packed = codec.pack_latents(walk, dtype)
    back = np.stack([codec.unpack_latent(b, dtype, s) for b, s in packed])
    rel = np.abs(back - walk).max(axis=1) / np.abs(walk).max(axis=1)
    assert rel.max() < (2e-3 if dtype == "float16" else 5e-3)
    f = LatentFilter(a_min_latent=0.002)
    kept32, _ = f.judge(walk, None)
    kept, _ = f.judge(back, None)
    if dtype == "float16":
        np.testing.assert_array_equal(kept, kept32)  # the same kept set
    else:
        # int8 moves cosine distances by up to ~3e-3, as large as the thresholds our latents
        # need (a_min,latent 0.002-0.005): some decisions change (10 of 400 here).
        assert 0 < (kept != kept32).sum() <= 0.05 * len(walk)
    assert len(packed[0][0]) == walk.shape[1] * (2 if dtype == "float16" else 1)


def test_tiers_step_demotes_by_age_with_ledger_rows_and_fidelity(tmp_path: Path) -> None:
    path = tmp_path / "m.ltm"
    _record(path)
    raw_bytes = open_ltm(path).info(CAM).stored_nbytes
    report = sleep(path, _policy('lossy_after = "10 s"\ncodec = "jpeg"\nquality = 60'),
                   progress=False)
    cam = next(e for e in report.entities if str(e.id) == CAM)
    with open_ltm(path) as ltm:
        info = ltm.info(CAM)
        snaps = ltm.range(CAM, 0, 19 * S)
        ledger = [r for r in ltm.ledger(CAM) if r.mechanism == "tier"]
        pose = ltm.latest(POSE)
    # newest = 19 s: frames at age >= 10 s (t <= 9 s) are lossy, the rest raw
    assert [s.fidelity("image") for s in snaps] == ["lossy"] * 10 + ["raw"] * 10
    assert info.field_tiers["image"] == {"lossy": 10, "raw": 10}
    assert info.lossy_fields == ["image"] and info.codecs["image"]["jpeg"] == 10
    assert info.stored_nbytes < raw_bytes and cam.tier_bytes_saved > 0
    assert info.recorded_nbytes == raw_bytes  # the base of budget shares stays the recording
    assert info.bytes_per_tier["lossy"] > 0 and info.bytes_per_tier["raw"] > 0
    assert [r.time_ns for r in ledger] == [i * S for i in range(10)]
    assert all(r.kept and r.threshold == 10.0 and r.score and r.score > 0 for r in ledger)
    assert ledger[0].detail == "image raw→lossy jpeg q60"
    assert np.abs(snaps[0]["image"].astype(int) - _frame(0)).mean() < 12
    np.testing.assert_array_equal(snaps[-1]["image"], _frame(19))  # raw is exact
    assert pose is not None and pose.fidelity("pose") == "raw"
    assert check_ltm(path, deep=True).ok
    with Memory(path, policy="none") as mem:  # the user's API says the same
        first = mem.at_or_before(CAM, 0)
        assert first is not None and first.fidelity("image") == "lossy"
        assert first.tiers == {"image": "lossy"} and not first.reconstructed
    # A second sleep moves nothing up or again, and adds no ledger rows.
    again = sleep(path, _policy('lossy_after = "10 s"\ncodec = "jpeg"\nquality = 60'),
                  progress=False)
    assert next(e for e in again.entities if str(e.id) == CAM).tiers["lossy"] == 0
    with open_ltm(path) as ltm:
        assert sum(r.mechanism == "tier" for r in ltm.ledger(CAM)) == 10


def test_raw_pngs_become_lossless_webp_exactly(tmp_path: Path) -> None:
    path = tmp_path / "m.ltm"
    _record(path, n=6)
    before = open_ltm(path).info(CAM).stored_nbytes
    report = sleep(path, _policy('raw_codec = "webp-lossless"'), progress=False)
    with open_ltm(path) as ltm:
        info = ltm.info(CAM)
        assert info.codecs["image"] == {"webp-lossless": 6} and info.lossy_fields == []
        for snap in ltm.range(CAM, 0, 5 * S):
            np.testing.assert_array_equal(snap["image"], _frame(snap.time_ns // S))
            assert snap.fidelity("image") == "raw"
        assert not [r for r in ltm.ledger(CAM) if r.mechanism == "tier"]
    assert info.stored_nbytes < before
    assert next(e for e in report.entities if str(e.id) == CAM).tiers["recoded"] == 6


def test_tiers_policy_is_checked_at_load() -> None:
    with pytest.raises(PolicyError, match="needs an encoding step"):
        _policy("latent_after = 5")
    with pytest.raises(PolicyError, match=r"offline\.tiers: `quality`"):
        _policy("quality = 101")
    with pytest.raises(PolicyError, match="must not be younger"):
        _policy('lossy_after = "1 h"\nlatent_after = "10 min"')
    assert Policy.preset("tiers-lossy").rule_for(CAM).offline.tiers is not None


def _tiny_encoder(tmp_path: Path) -> Path:
    from robolethe.encoders.wae import TrainedEncoder, WAEConfig

    model = TrainedEncoder.untrained(WAEConfig(image_size=16, latent_dim=8))
    model_path = tmp_path / "tiny.model"
    model.save(model_path)
    return model_path


def test_latent_tier_with_compact_latents_and_a_referenced_encoder(tmp_path: Path) -> None:
    path = tmp_path / "m.ltm"
    _record(path, n=8)
    model_path = _tiny_encoder(tmp_path)
    pol = _policy('lossy_after = 2\nlatent_after = 5\nlatent_dtype = "int8"',
                  extra="[rule.offline.encoding]\n")
    sleep(path, pol, encoder=model_path, encoder_storage="reference", progress=False)
    with open_ltm(path) as ltm:
        snaps = ltm.range(CAM, 0, 7 * S)
        assert [s.fidelity("image") for s in snaps] == ["latent"] * 3 + ["lossy"] * 3 + ["raw"] * 2
        assert snaps[0].reconstructed == {"image"} and snaps[0]["image"].shape == (48, 64, 3)
        assert ltm.encoders()[0].source == str(model_path.resolve())
        assert ltm.info(CAM).field_tiers["image"]["latent"] == 3
        weights = sqlite3.connect(path).execute("SELECT length(weights) FROM encoders").fetchone()
        assert weights == (0,)  # only referenced: the LTM holds no weights
        dtypes = {r[0] for r in sqlite3.connect(path).execute("SELECT dtype FROM latents")}
        assert dtypes == {"int8"}
    assert check_ltm(path, deep=True).ok
    model_path.rename(tmp_path / "moved.model")
    with open_ltm(path) as ltm, \
            pytest.raises(StoreError, match="shared model file .* cannot be read"):
        ltm.latest(CAM) and ltm.at_or_before(CAM, 0)
    (tmp_path / "moved.model").write_bytes(b"something else")
    model_path.write_bytes(b"something else")
    with open_ltm(path) as ltm, pytest.raises(StoreError, match="SHA-256 changed"):
        ltm.at_or_before(CAM, 0)


def test_float16_encoder_storage_halves_the_weights(tmp_path: Path) -> None:
    path = tmp_path / "m.ltm"
    _record(path, n=3)
    model_path = _tiny_encoder(tmp_path)
    pol = _policy("latent_dtype = \"float16\"", extra="[rule.offline.encoding]\n")
    sleep(path, pol, encoder=model_path, encoder_storage="float16", progress=False)
    (stored,) = sqlite3.connect(path).execute("SELECT length(weights) FROM encoders").fetchone()
    assert stored < 0.6 * model_path.stat().st_size
    with open_ltm(path) as ltm:
        assert ltm.latents(CAM)[1].shape == (3, 8)


def _downgrade_to_version_1(path: Path) -> None:
    con = sqlite3.connect(path)
    for table, column in (("ledger", "detail"), ("encoders", "source"), ("latents", "dtype"),
                          ("latents", "scale"), ("snapshots", "recorded_nbytes")):
        con.execute(f"ALTER TABLE {table} DROP COLUMN {column}")
    con.execute("UPDATE meta SET value = '1' WHERE key = 'version'")
    con.commit()
    con.close()


def test_a_version_1_file_is_read_unchanged_and_migrated_by_a_writer(tmp_path: Path) -> None:
    path = tmp_path / "old.ltm"
    _record(path, n=4)
    sleep(path, "table1-4", progress=False)  # decay: ledger rows in the old layout
    _downgrade_to_version_1(path)
    before = path.read_bytes()
    with open_ltm(path) as ltm:
        assert len(ltm.range(CAM, 0, 10 * S)) >= 1
        rows = list(ltm.ledger(CAM))
        assert rows and all(r.detail is None for r in rows)
        assert ltm.info(CAM).bytes_per_tier["raw"] > 0
    assert check_ltm(path, deep=True).ok
    assert path.read_bytes() == before  # a reader changed nothing
    SQLiteWriter(path, create=False).close()
    con = sqlite3.connect(path)
    assert con.execute("SELECT value FROM meta WHERE key = 'version'").fetchone() == (str(VERSION),)
    assert "detail" in {r[1] for r in con.execute("PRAGMA table_info(ledger)")}
    con.close()
    sleep(path, _policy('lossy_after = 0\ncodec = "jpeg"'), progress=False)
    with open_ltm(path) as ltm:
        assert {s.fidelity("image") for s in ltm.range(CAM, 0, 10 * S)} == {"lossy"}


def test_a_jpeg_stream_is_stored_and_exported_as_it_came(tmp_path: Path) -> None:
    from robolethe.io import convert as C
    from robolethe.io import types as T
    from robolethe.io.export import export
    from robolethe.io.ingest import ingest
    from robolethe.io.reader import BagReader
    from robolethe.io.writer import BagWriter

    bag = tmp_path / "cam.mcap"
    sent = []
    with BagWriter(bag) as w:
        conn = w.add_topic("/cam/image/compressed", T.COMPRESSED_IMAGE)
        for i in range(5):
            t = 10 * S + i * 10**8
            jpeg = cv2.imencode(".jpg", _frame(i)[:, :, ::-1])[1].reshape(-1)
            sent.append(jpeg.tobytes())
            w.write_msg(conn, t, w.typestore.types[T.COMPRESSED_IMAGE](
                header=C.header(w.typestore, t, "cam"), format="jpeg", data=jpeg))
    ingest([bag], tmp_path / "cam.ltm")
    with open_ltm(tmp_path / "cam.ltm") as ltm:
        (eid,) = ltm.entities()
        info = ltm.info(eid)
        assert info.codecs["image"] == {"jpeg": 5} and info.lossy_fields == ["image"]
        # the JPEGs as they came, and each message's `ros` field ("{}": stamped at log time)
        assert info.stored_nbytes == sum(len(b) for b in sent) + 5 * len("{}")
        assert ltm.latest(eid).fidelity("image") == "lossy"  # type: ignore[union-attr]
    result = CliRunner().invoke(cli, ["info", str(tmp_path / "cam.ltm")])
    assert result.exception is None and "image (stored lossy): 5 lossy" in result.output
    export(tmp_path / "cam.ltm", tmp_path / "out.mcap")
    with BagReader(tmp_path / "out.mcap") as b:
        got = [bytes(b.deserialize(d, c).data) for c, _, d in b.messages()
               if c.msgtype == T.COMPRESSED_IMAGE]
    assert got == sent


def test_tier_lossy_frames_export_as_compressed_images(tmp_path: Path) -> None:
    from robolethe.io import types as T
    from robolethe.io.export import export

    path = tmp_path / "m.ltm"
    _record(path, n=6)
    sleep(path, _policy('lossy_after = 3\ncodec = "jpeg"'), progress=False)
    report = export(path, tmp_path / "out.mcap")
    assert report.compressed == 3
    assert report.topics["/cam/rgb/compressed"][1:] == (T.COMPRESSED_IMAGE, 3)
    assert report.topics["/cam/rgb"][1:] == (T.IMAGE, 3)


def test_check_finds_inconsistent_tiers(tmp_path: Path) -> None:
    path = tmp_path / "m.ltm"
    _record(path, n=6)
    sleep(path, _policy('lossy_after = 3\ncodec = "jpeg"'), progress=False)
    assert check_ltm(path).ok
    con = sqlite3.connect(path)
    first, last = con.execute("SELECT min(s.id), max(s.id) FROM snapshots s JOIN blobs b ON "
                              "b.snapshot = s.id WHERE b.field = 'image'").fetchone()
    # the demoted first frame gets a raw PNG back; a pose blob claims a lossy codec
    con.execute("UPDATE blobs SET codec = 'png', data = (SELECT data FROM blobs WHERE "
                "snapshot = ? AND field = 'image') WHERE snapshot = ? AND field = 'image'",
                (last, first))
    con.execute("UPDATE blobs SET codec = 'webp' WHERE field = 'pose' AND rowid = "
                "(SELECT min(rowid) FROM blobs WHERE field = 'pose')")
    con.commit()
    con.close()
    problems = check_ltm(path).problems
    assert any("the ledger demoted it to lossy, but it is stored raw" in p for p in problems)
    assert any("field 'pose' is not an image but 1 blobs are webp" in p for p in problems)
    result = CliRunner().invoke(cli, ["check", str(path)])
    assert isinstance(result.exception, SystemExit) and result.exit_code == 1


def test_the_budget_demotes_before_it_deletes(tmp_path: Path) -> None:
    def run(tiers: bool) -> tuple[int, list[str], list[str]]:
        path = tmp_path / f"m{tiers}.ltm"
        _record(path)
        with open_ltm(path) as ltm:
            target = int(ltm.info(CAM).stored_nbytes * 0.7)
        text = (f'name = "b"\n[[rule]]\nmatch = "Vision"\n[rule.budget]\nbytes = {target}\n'
                'protect_recent = "2 s"\n'
                + ('[rule.offline.tiers]\ncodec = "jpeg"\nquality = 50\n' if tiers else ""))
        sleep(path, Policy.from_toml(text), progress=False)
        with open_ltm(path) as ltm:
            details = [r.detail or "" for r in ltm.ledger(CAM) if r.mechanism == "tier"]
            assert ltm.info(CAM).stored_nbytes <= target
            assert check_ltm(path, deep=True).ok
            newest = [s.fidelity("image") for s in ltm.range(CAM, 18 * S, 19 * S)]
            return ltm.count(CAM), details, newest

    kept_plain, plain_rows, _ = run(False)
    kept, rows, recent = run(True)
    assert not plain_rows and kept_plain < 20
    assert rows and all(d.endswith("raw→lossy jpeg q50 (budget)") for d in rows)
    assert kept > kept_plain  # fewer forgotten: the budget kept coarser frames instead
    assert recent == ["raw", "raw"]  # protect_recent holds for demotions too


def test_flat_frames_stay_lossless_and_are_judged_once(tmp_path: Path) -> None:
    path = tmp_path / "flat.ltm"
    with Memory(path, policy="none", capacity=0, background=False) as mem:
        for i in range(4):  # rendered-like: flat colours, where lossless WebP beats lossy
            img = np.full((48, 64, 3), (40, 90, 200), np.uint8)
            img[8:20, 4 + 8 * i:16 + 8 * i] = (250, 250, 20)
            mem.commit(CAM, i * S, {"image": img})
    pol = _policy('lossy_after = 0\ncodec = "webp"\nquality = 90')
    sleep(path, pol, progress=False)
    with open_ltm(path) as ltm:
        rows = [r for r in ltm.ledger(CAM) if r.mechanism == "tier"]
        assert {s.fidelity("image") for s in ltm.range(CAM, 0, 3 * S)} == {"raw"}
        assert ltm.info(CAM).codecs["image"] == {"webp-lossless": 4}
    assert len(rows) == 4 and all((r.detail or "").startswith("image stays raw: ") for r in rows)
    sleep(path, pol, progress=False)  # judged already: no second verdict, nothing re-encoded
    with open_ltm(path) as ltm:
        assert sum(r.mechanism == "tier" for r in ltm.ledger(CAM)) == 4
    assert check_ltm(path, deep=True).ok


def test_the_command_line_shows_tiers(tmp_path: Path) -> None:
    path = tmp_path / "m.ltm"
    _record(path, n=12)
    runner = CliRunner()
    done = runner.invoke(cli, ["sleep", str(path), "--policy", "tiers-lossy", "-q"])
    assert done.exception is None, done.output
    assert "tiers Vision/ImageRGB/cam/rgb: 2 lossy" in done.output
    query = runner.invoke(cli, ["query", str(path), CAM, "--at", "0s"])
    assert query.exception is None and "[lossy]" in query.output
    ledger = runner.invoke(cli, ["ledger", str(path), "--entity", CAM])
    assert ledger.exception is None and "image raw→lossy webp q75" in ledger.output
    info = runner.invoke(cli, ["info", str(path), "--json"])
    assert info.exception is None and '"lossy_fields": [\n        "image"' in info.output
    bad = runner.invoke(cli, ["sleep", str(path), "--policy", "tiers-lossy",
                              "--encoder-storage", "zip"])
    assert isinstance(bad.exception, SystemExit) and bad.exit_code == 2


def test_sleep_command_stores_a_referenced_encoder(tmp_path: Path) -> None:
    path = tmp_path / "m.ltm"
    _record(path, n=3)
    model = _tiny_encoder(tmp_path)
    policy = tmp_path / "enc.toml"
    policy.write_text('name = "enc"\n[[rule]]\nmatch = "Vision"\n[rule.offline.encoding]\n'
                      '[rule.offline.tiers]\nlatent_dtype = "float16"\n')
    done = CliRunner().invoke(cli, ["sleep", str(path), "-p", str(policy), "--encoder",
                                    str(model), "--encoder-storage", "reference", "-q"])
    assert done.exception is None, done.output
    with open_ltm(path) as ltm:
        (enc,) = ltm.encoders()
        assert enc.source == str(model.resolve())
        assert ltm.latents(CAM)[1].shape == (3, 8)


def test_a_share_budget_counts_the_raw_data_as_recorded_not_as_demoted(tmp_path: Path) -> None:
    """Demoting frames to a lossy tier shrinks the stored bytes; a budget of "x %" of the
    raw data must still mean x % of what was recorded (its target must not fall with it)."""
    from robolethe.offline.evict import budgets

    path = tmp_path / "m.ltm"
    _record(path, 30)
    share = Policy.from_toml('name = "b"\n[budget]\nbytes = "50%"\n')
    with open_ltm(path) as ltm:
        before = budgets(ltm, share)[0]
    sleep(path, _policy('lossy_after = 0\ncodec = "jpeg"\nquality = 40'), progress=False)
    with open_ltm(path) as ltm:
        info = ltm.info(CAM)
        assert info.stored_nbytes < 0.8 * info.recorded_nbytes  # demoted: far smaller
        after = budgets(ltm, share)[0]
    assert before.target_bytes is not None and after.target_bytes is not None
    assert after.raw_bytes_estimate == pytest.approx(before.raw_bytes_estimate, rel=0.02)
    assert after.target_bytes == pytest.approx(before.target_bytes, rel=0.02)
