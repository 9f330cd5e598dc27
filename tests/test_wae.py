"""The Deep Episodic Memory autoencoder (WAE-MMD): training, encoding, storage, CLI."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from click.testing import CliRunner

from helpers import write_frames_episode
from robolethe.encoders.wae import (
    EncoderError,
    TrainedEncoder,
    WAEConfig,
    imq_mmd,
    psnr,
    resize_batch,
    train_wae,
)
from robolethe.testing.synthetic import synthetic_frames

# Tiny model: 16×16 images, 8-d latent, narrow convs: trains in seconds on two cores.
TINY = WAEConfig(image_size=16, latent_dim=8, lambda_mmd=10.0, batch_size=64, steps=300,
                 base_channels=16, max_frames=2000, seed=0)


@pytest.fixture(scope="module")
def frames() -> np.ndarray:
    """An ego-centric-like sequence at 48×64 (not square, not the model's size)."""
    return synthetic_frames(900, height=48, width=64, seed=3, speed=3.0)


@pytest.fixture(scope="module")
def split(frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    held_out = np.zeros(len(frames), bool)
    held_out[5::10] = True  # between training frames in time, never trained on
    return frames[~held_out], frames[held_out]


@pytest.fixture(scope="module")
def trained(split: tuple[np.ndarray, np.ndarray]) -> TrainedEncoder:
    # One thread: a model this small gains nothing from two, and one thread does not stall
    # when other processes share the cores.
    return train_wae(split[0], TINY, num_threads=1)


def small(images: np.ndarray, size: int = 16) -> np.ndarray:
    return resize_batch(images, size)


# --- learning -------------------------------------------------------------------------------


def test_training_reconstructs_clearly_better_than_untrained(
        trained: TrainedEncoder, split: tuple[np.ndarray, np.ndarray]) -> None:
    val = small(split[1])
    untrained = TrainedEncoder.untrained(TINY)
    before, after = psnr(val, untrained.reconstruct(val)), psnr(val, trained.reconstruct(val))
    # +4 dB is an MSE 2.5× lower, on frames the model never saw (measured: about +6.8 dB;
    # the muted grey rooms give even the untrained model's grey output some 16 dB).
    assert after > before + 4.0, (before, after)
    assert after > 20.0


def test_latents_follow_the_prior(trained: TrainedEncoder,
                                  split: tuple[np.ndarray, np.ndarray]) -> None:
    z = trained.encode(split[1])
    assert abs(float(z.mean())) < 0.3
    assert 0.5 < float(z.std(axis=0).mean()) < 1.5


def test_train_info(trained: TrainedEncoder, split: tuple[np.ndarray, np.ndarray]) -> None:
    info = trained.train_info
    assert info["steps"] == TINY.steps and info["seed"] == TINY.seed
    assert info["n_frames"] == len(split[0])
    assert info["train_time_s"] > 0 and np.isfinite(info["final_loss"])
    assert len(info["loss_history"]) == TINY.steps
    # Loss goes down: the last tenth averages well below the first tenth.
    hist = np.array(info["loss_history"])
    assert hist[-30:].mean() < 0.5 * hist[:30].mean()


def test_val_images_give_val_psnr(split: tuple[np.ndarray, np.ndarray]) -> None:
    model = train_wae(split[0][:100], TINY.replace(steps=2), val_images=split[1][:10])
    assert model.train_info["n_val_frames"] == 10
    # Measured at the model's resolution, where the latent's loss of detail shows alone.
    val = small(split[1][:10])
    assert model.train_info["val_psnr"] == pytest.approx(psnr(val, model.reconstruct(val)))


# --- determinism ----------------------------------------------------------------------------


def test_same_images_and_seed_give_same_hash(split: tuple[np.ndarray, np.ndarray]) -> None:
    cfg = TINY.replace(steps=15)
    a = train_wae(split[0], cfg)
    b = train_wae(iter(list(split[0])), cfg)  # a stream of frames trains the same model
    c = train_wae(split[0], cfg.replace(seed=1))
    assert a.content_hash == b.content_hash
    assert np.array_equal(a.encode(split[1]), b.encode(split[1]))
    assert c.content_hash != a.content_hash


def test_thread_count_is_recorded_and_reproducible(
        split: tuple[np.ndarray, np.ndarray]) -> None:
    cfg = TINY.replace(steps=5)
    a = train_wae(split[0][:200], cfg, num_threads=1)
    b = train_wae(split[0][:200], cfg, num_threads=1)
    assert a.train_info["threads"] == 1
    assert a.content_hash == b.content_hash
    with pytest.raises(EncoderError, match="num_threads"):
        train_wae(split[0][:200], cfg, num_threads=0)


def test_training_leaves_caller_state_alone(split: tuple[np.ndarray, np.ndarray]) -> None:
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    threads = torch.get_num_threads()
    train_wae(split[0][:50], TINY.replace(steps=2))
    assert torch.equal(torch.rand(3), expected)
    assert not torch.are_deterministic_algorithms_enabled()
    assert torch.get_num_threads() == threads


def test_max_frames_subsamples_evenly(split: tuple[np.ndarray, np.ndarray]) -> None:
    model = train_wae(split[0], TINY.replace(steps=1, max_frames=40))
    assert model.train_info["n_frames"] == 40


# --- encode / decode ------------------------------------------------------------------------


def test_encode_decode_shapes(trained: TrainedEncoder, frames: np.ndarray) -> None:
    z = trained.encode(frames[:7])
    assert z.shape == (7, 8) and z.dtype == np.float32
    assert trained.decode(z).shape == (7, 16, 16, 3)
    out = trained.decode(z, size=(48, 64))
    assert out.shape == (7, 48, 64, 3) and out.dtype == np.uint8
    assert trained.reconstruct(frames[:3]).shape == (3, 48, 64, 3)
    assert trained.encode(np.empty((0, 48, 64, 3), np.uint8)).shape == (0, 8)
    assert trained.decode(np.empty((0, 8), np.float32)).shape == (0, 16, 16, 3)


def test_encode_accepts_any_size_and_frame_lists(trained: TrainedEncoder,
                                                 frames: np.ndarray) -> None:
    z = trained.encode(frames[:5])
    as_list = trained.encode(list(frames[:5]))
    np.testing.assert_array_equal(z, as_list)
    # Already at the model's size: no resize, same latents as resizing first.
    np.testing.assert_array_equal(trained.encode(small(frames[:5])), z)
    big = np.stack([cv2.resize(f, (320, 240)) for f in frames[:2]])
    assert trained.encode(big).shape == (2, 8)


def test_encoding_does_not_depend_on_the_batch(trained: TrainedEncoder,
                                               frames: np.ndarray) -> None:
    together = trained.encode(frames[:40], batch_size=16)
    alone = np.concatenate([trained.encode(frames[i:i + 1]) for i in range(40)])
    np.testing.assert_allclose(together, alone, rtol=1e-4, atol=1e-4)


def test_batched_resize_equals_per_frame_resize(frames: np.ndarray) -> None:
    one_by_one = np.stack([cv2.resize(f, (16, 16), interpolation=cv2.INTER_AREA)
                           for f in frames[:50]])
    np.testing.assert_array_equal(resize_batch(frames[:50], 16), one_by_one)


# --- storage --------------------------------------------------------------------------------


def test_bytes_round_trip_is_exact(trained: TrainedEncoder, frames: np.ndarray) -> None:
    data = trained.to_bytes()
    back = TrainedEncoder.from_bytes(data)
    assert back.content_hash == trained.content_hash
    assert back.config == trained.config
    assert back.train_info == trained.train_info
    assert back.to_bytes() == data
    np.testing.assert_array_equal(back.encode(frames[:20]), trained.encode(frames[:20]))
    z = trained.encode(frames[:5])
    np.testing.assert_array_equal(back.decode(z), trained.decode(z))


def test_save_and_load(trained: TrainedEncoder, tmp_path: Path) -> None:
    path = tmp_path / "wae.model"
    trained.save(path)
    assert TrainedEncoder.load(path).content_hash == trained.content_hash
    with pytest.raises(EncoderError, match="cannot read"):
        TrainedEncoder.load(tmp_path / "missing.model")


def test_corrupt_model_is_refused(trained: TrainedEncoder) -> None:
    data = bytearray(trained.to_bytes())
    data[-5] ^= 0xFF  # one weight byte
    with pytest.raises(EncoderError, match="hash mismatch"):
        TrainedEncoder.from_bytes(bytes(data))
    with pytest.raises(EncoderError, match="magic"):
        TrainedEncoder.from_bytes(b"not a model at all")
    with pytest.raises(EncoderError, match="truncated"):
        TrainedEncoder.from_bytes(trained.to_bytes()[:200])


def test_hash_covers_config(trained: TrainedEncoder) -> None:
    other = TrainedEncoder(trained.config.replace(lambda_mmd=11.0), trained.encoder,
                           trained.decoder)
    assert other.content_hash != trained.content_hash


def test_config_json_round_trip() -> None:
    cfg = WAEConfig(image_size=32, latent_dim=16, lambda_mmd=50, steps=7, seed=4)
    assert WAEConfig.from_json(cfg.to_json()) == cfg
    import json

    assert WAEConfig.from_json(json.dumps(cfg.to_json())) == cfg
    with pytest.raises(EncoderError, match="unknown"):
        WAEConfig.from_json({"image_size": 32, "colour": "red"})


# --- bad input ------------------------------------------------------------------------------


@pytest.mark.parametrize("changes", [
    {"image_size": 30}, {"image_size": 4}, {"latent_dim": 0}, {"batch_size": 1},
    {"steps": -1}, {"lr": 0.0}, {"beta1": 1.0}, {"recon_loss": "l3"}, {"lambda_mmd": "x"},
    {"kernel_scales": ()}, {"image_size": 64.0},
])
def test_bad_config_is_refused(changes: dict) -> None:
    with pytest.raises(EncoderError):
        WAEConfig(**changes)


def test_bad_images_are_refused(trained: TrainedEncoder, frames: np.ndarray) -> None:
    with pytest.raises(EncoderError, match="uint8"):
        trained.encode(frames.astype(np.float32)[:2])
    with pytest.raises(EncoderError, match="uint8"):
        trained.encode(frames[0])  # one frame, not a batch
    with pytest.raises(EncoderError, match="uint8"):
        trained.encode(frames[:2, :, :, :1])  # one channel
    with pytest.raises(EncoderError, match="uint8"):
        trained.encode([frames[0], np.zeros((4, 4), np.uint8)])
    with pytest.raises(EncoderError, match="batch_size"):
        trained.encode(frames[:2], batch_size=0)
    with pytest.raises(EncoderError, match="at least 2 frames"):
        train_wae(frames[:1], TINY)
    with pytest.raises(EncoderError):
        train_wae("frames.png", TINY)


def test_bad_latents_are_refused(trained: TrainedEncoder) -> None:
    with pytest.raises(EncoderError, match="latents"):
        trained.decode(np.zeros((2, 9), np.float32))
    with pytest.raises(EncoderError, match="NaN"):
        trained.decode(np.full((1, 8), np.nan, np.float32))
    with pytest.raises(EncoderError, match="size"):
        trained.decode(np.zeros((1, 8), np.float32), size=(0, 5))


# --- helpers --------------------------------------------------------------------------------


def test_mmd_tells_matching_from_shifted_samples() -> None:
    g = torch.Generator().manual_seed(0)
    d = 8
    scales = torch.tensor([2.0 * d * s for s in (0.1, 0.2, 0.5, 1, 2, 5, 10)])
    prior = torch.randn(200, d, generator=g)
    same = imq_mmd(torch.randn(200, d, generator=g), prior, scales)
    shifted = imq_mmd(torch.randn(200, d, generator=g) + 1.0, prior, scales)
    # Unbiased: near zero (either sign) for matching samples; about 0.85 for a unit shift.
    assert abs(float(same)) < 0.05
    assert float(shifted) > 0.5


def test_psnr() -> None:
    a = np.zeros((2, 4, 4, 3), np.uint8)
    assert psnr(a, a) == float("inf")
    b = a.copy()
    b[...] = 1  # MSE 1
    assert psnr(a, b) == pytest.approx(20 * np.log10(255))
    with pytest.raises(EncoderError):
        psnr(a, b[:1])


# --- CLI ------------------------------------------------------------------------------------


def test_cli_trains_on_episodes(tmp_path: Path, frames: np.ndarray) -> None:
    from robolethe.cli import cli

    ep1 = write_frames_episode(tmp_path / "ep1", frames[:40])
    ep2 = write_frames_episode(tmp_path / "ep2", frames[40:70])
    out = tmp_path / "wae.model"
    args = ["train-encoder", str(ep1), str(ep2 / "raw.ltm"), "-o", str(out), "--steps", "3",
            "--max-frames", "30", "--image-size", "16", "--latent-dim", "4", "--seed", "2",
            "--lambda-mmd", "10", "-q"]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 0, result.output
    assert "held-out PSNR" in result.output
    model = TrainedEncoder.load(out)
    assert model.config.latent_dim == 4 and model.config.image_size == 16
    assert model.config.seed == 2
    assert model.train_info["frames_available"] == 70
    assert model.content_hash in result.output
    # Same episodes, same options: same model.
    again = CliRunner().invoke(cli, [*args[:4], str(tmp_path / "again.model"), *args[5:]])
    assert again.exit_code == 0, again.output
    assert TrainedEncoder.load(tmp_path / "again.model").content_hash == model.content_hash


def test_cli_reports_bad_input(tmp_path: Path, frames: np.ndarray) -> None:
    from robolethe.cli import cli

    runner = CliRunner()
    out = str(tmp_path / "m.model")

    def refused(*args: str) -> str:
        """Run train-encoder; it must refuse with an error message, not crash."""
        result = runner.invoke(cli, ["train-encoder", *args, "-o", out])
        # CliRunner turns a crash into exit code 1 too: only a SystemExit is a refusal.
        assert isinstance(result.exception, SystemExit), repr(result.exception)
        assert result.exit_code != 0
        return result.output

    assert "does not exist" in refused(str(tmp_path / "nope"))
    (tmp_path / "empty").mkdir()
    assert "raw.ltm" in refused(str(tmp_path / "empty"))
    other = write_frames_episode(tmp_path / "other", frames[:3], entity="Vision/ImageRGB/hand/rgb")
    # A named entity the episode lacks is refused, naming the image entities it has.
    text = refused(str(other), "--entity", "Vision/ImageRGB/head_camera/rgb")
    assert "no image entity Vision/ImageRGB/head_camera/rgb" in text
    assert "Vision/ImageRGB/hand/rgb" in text
    assert "image_size" in refused(str(other), "--image-size", "30")
    not_ltm = tmp_path / "junk.ltm"
    not_ltm.write_bytes(b"junk" * 100)
    assert "not a robolethe LTM" in refused(str(not_ltm))
    assert not (tmp_path / "m.model").exists()
