"""``robolethe train-encoder``: train the Deep Episodic Memory autoencoder on raw episodes.

PyTorch is imported inside the command, so ``robolethe --help`` does not load it. The
defaults the options show are spelled out here for the same reason; ``tests/test_cli.py``
checks that they are :class:`~robolethe.encoders.wae.WAEConfig`'s and
:mod:`robolethe.encoders.episodes`'.
"""

from __future__ import annotations

from pathlib import Path

import click

from robolethe.cli_util import FiniteFloat, OutputPath, fail
from robolethe.episode import VISION_ID
from robolethe.errors import RoboletheError
from robolethe.extras import require

#: The :class:`~robolethe.encoders.wae.WAEConfig` defaults of the options below.
WAE_DEFAULTS: dict[str, int | float] = {
    "steps": 400, "max_frames": 4000, "seed": 0, "latent_dim": 64, "image_size": 64,
    "lambda_mmd": 100.0, "batch_size": 100,
}
#: :data:`robolethe.encoders.episodes.IMAGE_ENTITY` and ``IMAGE_FIELD``: the simulator's
#: camera, named in --help; the default --entity is found in the episodes, not assumed.
IMAGE_ENTITY = VISION_ID
IMAGE_FIELD = "image"
#: The largest --image-size: far above the cameras' frames, and a network that still fits.
MAX_IMAGE_SIZE = 1024


@click.command("train-encoder")
@click.argument("episodes", nargs=-1, required=True, metavar="EPISODE...")
@click.option("-o", "--output", "output", required=True, metavar="MODEL",
              type=OutputPath(dir_okay=False, path_type=Path, suffix_room=4),
              help="Model file to write (weights, config and content hash).")
@click.option("--overwrite", is_flag=True, help="Replace an existing MODEL.")
@click.option("--steps", type=click.IntRange(min=0), default=WAE_DEFAULTS["steps"],
              show_default=True,
              help="Optimiser steps.")
@click.option("--max-frames", type=click.IntRange(min=2), default=WAE_DEFAULTS["max_frames"],
              show_default=True, help="Frames to train on, sampled evenly over all episodes.")
@click.option("--seed", type=click.IntRange(0, 2**63 - 1), default=WAE_DEFAULTS["seed"],
              show_default=True,
              help="Seed of weight init, batch order and prior samples.")
@click.option("--latent-dim", type=click.IntRange(1, 4096), default=WAE_DEFAULTS["latent_dim"],
              show_default=True, help="Size of the latent vector.")
@click.option("--image-size", type=click.IntRange(8, MAX_IMAGE_SIZE),
              default=WAE_DEFAULTS["image_size"], show_default=True,
              help=f"Side the frames are resized to (a multiple of 4, 8 to {MAX_IMAGE_SIZE}).")
@click.option("--lambda-mmd", type=FiniteFloat(min=0), default=WAE_DEFAULTS["lambda_mmd"],
              show_default=True, help="Weight of the MMD penalty.")
@click.option("--batch-size", type=click.IntRange(min=2), default=WAE_DEFAULTS["batch_size"],
              show_default=True, help="Images per step.")
@click.option("--val-fraction", type=FiniteFloat(0, 0.5), default=0.1, show_default=True,
              help="Share of sampled frames held out to measure reconstruction PSNR.")
@click.option("--entity", default=None, metavar="ENTITY",
              help="Image entity to train on [default: the one image entity of the episodes; "
                   "with several, they are listed].")
@click.option("--field", default=None, metavar="FIELD",
              help="Its image field [default: the entity's one image field].")
@click.option("--depth-scale", type=FiniteFloat(min=0, min_open=True), default=None,
              help="Depth images: the raw value mapped to 1.0, e.g. 5000 for 16UC1 depth in mm "
                   "up to 5 m [default: the 99.5 % quantile of the sampled frames' valid "
                   "pixels]. Recorded in the model.")
@click.option("--threads", type=click.IntRange(1, 1024), default=None,
              help="Training threads [default: all cores]. The content hash is reproducible "
                   "for a given thread count.")
@click.option("-q", "--quiet", is_flag=True, help="No progress bars.")
def train_encoder_cmd(episodes: tuple[str, ...], output: Path, overwrite: bool, steps: int,
                      max_frames: int, seed: int, latent_dim: int, image_size: int,
                      lambda_mmd: float, batch_size: int, val_fraction: float,
                      entity: str | None, field: str | None, depth_scale: float | None,
                      threads: int | None, quiet: bool) -> None:
    """Train the image encoder (a Wasserstein autoencoder) on raw episodes.

    EPISODE is an episode folder holding raw.ltm, or an LTM file (a simulated episode or an
    ingested bag). Frames of the image entity (colour, grey or 16-bit/float depth, any
    resolution) are sampled evenly over all episodes; some between them are held out, and
    their reconstruction PSNR is printed at the end. The model records the image kind (and
    its channel count and depth normalisation); sleep refuses to encode another kind with
    it. Training is deterministic per seed: the same episodes and options give the same
    content hash on the same machine and thread count. MODEL must not exist (unless
    --overwrite) and must not be one of the episodes.

    \b
    Examples:
      robolethe train-encoder data/episodes/seed1 data/episodes/seed2 -o wae.model
      robolethe train-encoder visp.ltm -o mono.model \\
          --entity Vision/ImageMono/camera/image_raw
    """
    require("encoder", "robolethe train-encoder")
    from robolethe.episode import RAW_LTM
    from robolethe.paths import OverlapError, refuse_overlap

    # Checked before PyTorch loads: the model may replace neither an input LTM (a file, or an
    # episode folder's raw.ltm) nor its SQLite log, and an existing model only on request.
    reads = [Path(e) for e in episodes] + [Path(e) / RAW_LTM for e in episodes]
    try:
        refuse_overlap(output, [*reads, *(f"{p}{s}" for p in reads for s in ("-wal", "-shm"))])
    except OverlapError as err:
        fail(err)
    if not output.parent.is_dir():
        fail(f"output folder {output.parent} does not exist")
    if output.exists() and not overwrite:
        fail(f"{output} exists already; choose another name, remove it or pass --overwrite")

    from robolethe.encoders.episodes import train_on_episodes
    from robolethe.encoders.wae import WAEConfig

    try:
        config = WAEConfig(image_size=image_size, latent_dim=latent_dim, lambda_mmd=lambda_mmd,
                           batch_size=batch_size, steps=steps, max_frames=max_frames, seed=seed,
                           depth_scale=depth_scale)
        model = train_on_episodes(episodes, config, val_fraction=val_fraction, entity=entity,
                                  field=field, progress=not quiet, num_threads=threads)
        model.save(output)
    except RoboletheError as err:  # EncoderError, and the store's errors on a bad LTM
        fail(err)
    info = model.train_info
    click.echo(f"{info['entity']} field {info['field']!r}: {model.describe_input()}")
    click.echo(f"trained on {info['n_frames']} of {info['frames_available']} frames, "
               f"{info['steps']} steps in {info['train_time_s']:.1f} s "
               f"({info['images_per_s'] or 0:.0f} images/s, {info['threads']} threads)")
    if info.get("final_loss") is not None:
        click.echo(f"final loss {info['final_loss']:.3f} (reconstruction "
                   f"{info['final_recon']:.3f}, MMD {info['final_mmd']:.5f})")
    if "val_psnr" in info:
        click.echo(f"held-out PSNR {info['val_psnr']:.2f} dB on {info['n_val_frames']} frames "
                   f"at {image_size}×{image_size}")
    click.echo(f"wrote {output} (content hash {model.content_hash})")


COMMANDS = [train_encoder_cmd]
