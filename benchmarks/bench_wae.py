"""Benchmark of the Deep Episodic Memory autoencoder (WAE-MMD) on this machine's CPU.

Reports, in one run:
- training throughput (images/s) with the default config at 64×64, over the whole run and
  in the best of five short bursts (closest to an idle machine when others share it);
- encoding throughput for 320×240 head-camera frames, resize included, and the time to
  encode one reference episode (512 s × 30 Hz = 15,360 frames) as a share of the offline
  budget (10 % of the episode, 51.2 s; docs/ARCHITECTURE.md §Yardsticks);
- reconstruction PSNR on frames not trained on (between training frames in time, and from
  another room), against the untrained model.

Frames come from an episode LTM (``--episode``) when given, else from synthetic
ego-centric scenes (:mod:`robolethe.testing.synthetic`).

Usage::

    .venv/bin/python benchmarks/bench_wae.py [--steps N] [--episode DIR_OR_LTM] [--threads N]
                                             [--json OUT]

On a machine that other processes load, two torch threads stall on each other (every
parallel region waits for the slower, descheduled thread); ``--threads 1`` then measures
faster. The robot's idle-time machine is not shared, so the default uses every core.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from robolethe.encoders.wae import TrainedEncoder, WAEConfig, psnr, resize_batch, train_wae
from robolethe.testing.synthetic import synthetic_frames

EPISODE_S = 512.0
FRAME_HZ = 30
EPISODE_FRAMES = int(EPISODE_S * FRAME_HZ)  # 15,360
OFFLINE_BUDGET_S = 0.10 * EPISODE_S  # 51.2 s
REPEATS = 5  # rates are the best of this many runs: the least disturbed by neighbours


def best_rate(fn: Callable[[], Any], n: int, repeats: int = REPEATS) -> float:
    """Items per second of the fastest of ``repeats`` runs (least disturbed by neighbours)."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return n / best


def episode_frames(path: str, n: int) -> np.ndarray:
    """``n`` raw head-camera frames spread evenly over an episode LTM (no resize)."""
    from robolethe.encoders.episodes import IMAGE_ENTITY, IMAGE_FIELD, episode_ltm
    from robolethe.store import open_ltm

    with open_ltm(episode_ltm(path)) as ltm:
        times = ltm.times(IMAGE_ENTITY)
        picks = np.unique(np.linspace(0, len(times) - 1, min(n, len(times))).round().astype(int))
        return np.stack([ltm.at_or_after(IMAGE_ENTITY, int(times[i]))[IMAGE_FIELD]
                         for i in picks])


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=WAEConfig().steps,
                        help="training steps (default: the WAEConfig default)")
    parser.add_argument("--frames", type=int, default=6000,
                        help="frames of the sequence: training frames plus held-out ones")
    parser.add_argument("--episode", help="episode folder or LTM file to take frames from")
    parser.add_argument("--encode-frames", type=int, default=1536,
                        help="frames per encoding-speed run")
    parser.add_argument("--threads", type=int, help="torch threads (default: all cores)")
    parser.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    args = parser.parse_args(argv)

    cfg = WAEConfig(steps=args.steps)
    if args.episode:
        seq = episode_frames(args.episode, args.frames)
        other = None
        source = f"episode {args.episode}"
    else:
        seq = synthetic_frames(args.frames, 240, 320, seed=1)
        other = synthetic_frames(300, 240, 320, seed=2)  # a room never seen in training
        source = "synthetic 320×240 scenes"
    held_out = np.zeros(len(seq), bool)
    held_out[5::10] = True  # between training frames in time, like the frames sampling skips
    train, val = seq[~held_out], seq[held_out]
    print(f"robolethe WAE benchmark: {source}, {len(train)} train / {len(val)} held-out frames "
          f"{seq.shape[2]}×{seq.shape[1]}, torch {torch.__version__}, "
          f"{args.threads or torch.get_num_threads()} threads, "
          f"load average {os.getloadavg()[0]:.1f} "
          f"(others' load slows every figure; rates are the best of {REPEATS} runs)")
    print(f"config: {cfg.image_size}×{cfg.image_size} → d={cfg.latent_dim}, channels "
          f"{list(cfg.channels)}, λ={cfg.lambda_mmd:g}, batch {cfg.batch_size}, "
          f"{cfg.steps} steps, max {cfg.max_frames} frames")

    model = train_wae(train, cfg, progress=sys.stderr.isatty(), num_threads=args.threads)
    info = model.train_info
    print(f"training: {info['images_per_s']:.0f} images/s, {info['train_time_s']:.1f} s for "
          f"{cfg.steps} steps on {info['n_frames']} frames (final loss {info['final_loss']:.2f})")

    # Short bursts as well: on a shared machine the best burst is the closest to an idle one.
    burst_frames = resize_batch(train[:500], cfg.image_size)
    burst_steps = 5
    burst_rate = best_rate(
        lambda: train_wae(burst_frames, cfg.replace(steps=burst_steps), num_threads=args.threads),
        burst_steps * min(cfg.batch_size, len(burst_frames)))
    print(f"training, best {burst_steps}-step burst: {burst_rate:.0f} images/s")

    # Encoding speed on full-size frames: this is the offline pass's cost per snapshot.
    n_enc = min(args.encode_frames, len(seq))
    enc_in = np.ascontiguousarray(np.resize(seq, (n_enc, *seq.shape[1:])))
    encode_rate = best_rate(lambda: model.encode(enc_in), n_enc)
    small = resize_batch(enc_in, cfg.image_size)
    resize_rate = best_rate(lambda: resize_batch(enc_in, cfg.image_size), n_enc)
    net_rate = best_rate(lambda: model.encode(small), n_enc)
    z = model.encode(enc_in)
    decode_rate = best_rate(lambda: model.decode(z), n_enc)
    episode_s = EPISODE_FRAMES / encode_rate
    print(f"encode {seq.shape[2]}×{seq.shape[1]} → {cfg.latent_dim}: {encode_rate:.0f} images/s "
          f"(resize alone {resize_rate:.0f}/s, network alone {net_rate:.0f}/s); "
          f"decode {decode_rate:.0f}/s")
    print(f"one episode ({EPISODE_FRAMES} frames): encode {episode_s:.1f} s = "
          f"{episode_s / OFFLINE_BUDGET_S:.2f}× the offline budget of {OFFLINE_BUDGET_S:.1f} s "
          f"({100 * episode_s / EPISODE_S:.2f} % of the episode)")

    untrained = TrainedEncoder.untrained(cfg)
    untrained.num_threads = model.num_threads
    val_small = resize_batch(val, cfg.image_size)
    figures: dict[str, Any] = {
        "source": source,
        "config": cfg.to_json(),
        "train_images_per_s": info["images_per_s"],
        "train_time_s": info["train_time_s"],
        "train_burst_images_per_s": burst_rate,
        "encode_images_per_s": encode_rate,
        "encode_resize_images_per_s": resize_rate,
        "encode_network_images_per_s": net_rate,
        "decode_images_per_s": decode_rate,
        "episode_encode_s": episode_s,
        "episode_encode_vs_budget": episode_s / OFFLINE_BUDGET_S,
        "psnr_heldout": psnr(val_small, model.reconstruct(val_small)),
        "psnr_heldout_full_size": psnr(val, model.reconstruct(val)),
        "psnr_heldout_untrained": psnr(val_small, untrained.reconstruct(val_small)),
        "psnr_train": psnr(resize_batch(train[::10], cfg.image_size),
                           model.reconstruct(resize_batch(train[::10], cfg.image_size))),
        "content_hash": model.content_hash,
        "model_bytes": len(model.to_bytes()),
    }
    print(f"PSNR at {cfg.image_size}×{cfg.image_size}: held-out {figures['psnr_heldout']:.2f} dB "
          f"(train {figures['psnr_train']:.2f}, "
          f"untrained {figures['psnr_heldout_untrained']:.2f}); "
          f"held-out decoded back to {seq.shape[2]}×{seq.shape[1]}: "
          f"{figures['psnr_heldout_full_size']:.2f} dB")
    if other is not None:
        other_small = resize_batch(other, cfg.image_size)
        figures["psnr_unseen_room"] = psnr(other_small, model.reconstruct(other_small))
        print(f"PSNR on a room never trained on: {figures['psnr_unseen_room']:.2f} dB")
    print(f"model: {figures['model_bytes'] / 1e6:.2f} MB, hash {model.content_hash[:16]}…; "
          f"load average now {os.getloadavg()[0]:.1f}")
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
