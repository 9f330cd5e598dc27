"""The Deep Episodic Memory autoencoder: a Wasserstein autoencoder (WAE-MMD).

Offline forgetting (docs/ARCHITECTURE.md §Equations) encodes each image that survived time-based
decay into a latent vector, filters on latent similarity (Eq. 3), and can decode latents back
into images when a forgotten-in-raw snapshot is recalled. This module holds that model:

- :class:`ConvEncoder` and :class:`ConvDecoder`, a strided-conv encoder and its mirror image,
  usable on their own;
- :func:`train_wae`, which trains both with the WAE-MMD objective of Tolstikhin et al. (2018):
  reconstruction cost plus ``λ·MMD(q(z), p(z))`` with an inverse multiquadratic (IMQ) kernel
  and a Gaussian prior ``p(z) = N(0, σ²I)``;
- :class:`TrainedEncoder`, the trained pair with its :class:`WAEConfig`, a content hash that
  names it, and a pickle-free byte format that an LTM can store beside its latents (one trained
  encoder can serve many LTMs).

Every image kind a bag ingests is an input kind (:data:`PIXEL_KINDS`): ``rgb8`` (uint8
H×W×3; H×W×4 loses its alpha), ``mono8`` (uint8 H×W), ``depth16`` (uint16 H×W, e.g. 16UC1
depth in mm) and ``depth32f`` (float32 H×W, depth in m). A model is trained on one kind, takes
that kind's channel count (3 or 1), records the kind and, for depth, its normalisation
(``depth_scale``: the raw value that becomes 1.0) in its config, and refuses frames of another
kind with an :class:`EncoderError` that names both.

Training is deterministic per seed on one machine and thread count: the same images and
config give the same weights and the same :attr:`TrainedEncoder.content_hash`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import os
import struct
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch import nn

from robolethe.errors import RoboletheError
from robolethe.machine import usable_cores

__all__ = [
    "ConvDecoder",
    "ConvEncoder",
    "PIXEL_KINDS",
    "EncoderError",
    "TrainedEncoder",
    "WAEConfig",
    "frame_kind",
    "imq_mmd",
    "psnr",
    "resize_batch",
    "train_wae",
]


class EncoderError(RoboletheError, ValueError):
    """An encoder config, its input images or latents, or a stored model is invalid."""


#: The WAE paper's IMQ kernel scales: ``C = 2·d·σ²·s`` for each ``s``.
IMQ_SCALES = (0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0)

RECON_LOSSES = ("l2sq", "l1")

#: Input kinds: name → (channels, dtype, what it is). 8-bit kinds are scaled by 1/255, depth
#: kinds by 1/``depth_scale`` (clipped to [0, 1]; 0, "no reading", stays 0).
PIXEL_KINDS: dict[str, tuple[int, type, str]] = {
    "rgb8": (3, np.uint8, "uint8 H×W×3 colour"),
    "mono8": (1, np.uint8, "uint8 H×W grey"),
    "depth16": (1, np.uint16, "uint16 H×W depth"),
    "depth32f": (1, np.float32, "float32 H×W depth"),
}
#: The quantile of a depth training set's valid (> 0) pixels that ``depth_scale`` maps to 1.0:
#: robust to the few far or spurious readings a depth camera gives.
DEPTH_QUANTILE = 0.995

# Byte format of a stored model: magic, little-endian u64 header length, JSON header, raw
# tensor bytes. No pickle, so loading a model from an untrusted LTM cannot run code.
_MAGIC = b"RLTHWAE1"
_FORMAT = "robolethe-wae"
_FORMAT_VERSION = 1


@dataclass(frozen=True)
class WAEConfig:
    """Everything that determines a trained WAE (apart from the training images).

    Attributes:
        image_size: side in pixels of the square images the network sees; frames of any size
            are resized to it. A multiple of 4, at least 8.
        latent_dim: size ``d`` of the latent vector.
        lambda_mmd: weight ``λ`` of the MMD penalty (WAE paper: 10 for MNIST with d = 8,
            100 for CelebA 64×64 with d = 64).
        lr: Adam learning rate.
        beta1: Adam β1 (the WAE paper uses 0.5).
        beta2: Adam β2.
        lr_final: learning rate at the last step as a fraction of ``lr`` (cosine decay);
            1.0 keeps it constant.
        batch_size: images per step (capped at the number of training frames).
        steps: optimiser steps.
        max_frames: most frames trained on; more are subsampled evenly (keeps training to
            minutes whatever the episode length).
        seed: seeds weight init, batch order and prior samples.
        base_channels: channels of the first conv layer; each further layer doubles them.
        max_channels: cap on the channels of any layer.
        recon_loss: ``"l2sq"`` (squared L2, summed per image, as in the WAE paper) or
            ``"l1"`` (absolute error, summed per image).
        prior_sigma: standard deviation ``σ`` of the Gaussian prior.
        kernel_scales: the ``s`` of the IMQ kernel scales ``C = 2·d·σ²·s``.
        pixel_kind: the input kind (:data:`PIXEL_KINDS`); ``None`` before training means
            "the training frames' kind" (a trained model always has one; a model saved
            before kinds existed reads as ``rgb8``).
        depth_scale: for depth kinds, the raw value mapped to 1.0 (values above clip);
            ``None`` before training means "the :data:`DEPTH_QUANTILE` of the training
            frames' valid pixels". 8-bit kinds have none.
    """

    image_size: int = 64
    latent_dim: int = 64
    lambda_mmd: float = 100.0
    lr: float = 1e-3
    beta1: float = 0.5
    beta2: float = 0.999
    lr_final: float = 0.1
    batch_size: int = 100
    steps: int = 400
    max_frames: int = 4000
    seed: int = 0
    base_channels: int = 32
    max_channels: int = 256
    recon_loss: str = "l2sq"
    prior_sigma: float = 1.0
    kernel_scales: tuple[float, ...] = IMQ_SCALES
    pixel_kind: str | None = None
    depth_scale: float | None = None

    def __post_init__(self) -> None:
        # Normalise so that a config read back from JSON (lists, ints for floats) is equal to,
        # and hashes like, the one that was written.
        try:
            object.__setattr__(self, "kernel_scales",
                               tuple(float(s) for s in self.kernel_scales))
            if self.depth_scale is not None:
                if isinstance(self.depth_scale, (bool, str)):
                    raise TypeError(f"depth_scale must be a number, got {self.depth_scale!r}")
                object.__setattr__(self, "depth_scale", float(self.depth_scale))
            for name in ("lambda_mmd", "lr", "beta1", "beta2", "lr_final", "prior_sigma"):
                value = getattr(self, name)
                if isinstance(value, (bool, str)):
                    raise TypeError(f"{name} must be a number, got {value!r}")
                object.__setattr__(self, name, float(value))
        except (TypeError, ValueError) as err:
            raise EncoderError(f"WAEConfig is invalid: {err}") from err
        self.validate()

    def validate(self) -> None:
        """Check every field.

        Raises:
            EncoderError: a field is out of range.
        """
        ints = ("image_size", "latent_dim", "batch_size", "steps", "max_frames", "seed",
                "base_channels", "max_channels")
        for name in ints:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise EncoderError(f"WAEConfig.{name} must be an int, got {value!r}")
        if self.image_size < 8 or self.image_size % 4:
            raise EncoderError(
                "WAEConfig.image_size must be a multiple of 4 and at least 8, "
                f"got {self.image_size}"
            )
        checks = [
            ("latent_dim", self.latent_dim >= 1),
            ("batch_size", self.batch_size >= 2),  # the unbiased MMD needs two samples
            ("steps", self.steps >= 0),
            ("max_frames", self.max_frames >= 2),
            ("seed", self.seed >= 0),
            ("base_channels", self.base_channels >= 1),
            ("max_channels", self.max_channels >= self.base_channels),
            ("lambda_mmd", self.lambda_mmd >= 0 and math.isfinite(self.lambda_mmd)),
            ("lr", self.lr > 0 and math.isfinite(self.lr)),
            ("beta1", 0 <= self.beta1 < 1),
            ("beta2", 0 <= self.beta2 < 1),
            ("lr_final", 0 < self.lr_final <= 1),
            ("prior_sigma", self.prior_sigma > 0 and math.isfinite(self.prior_sigma)),
            ("kernel_scales", len(self.kernel_scales) > 0
             and all(s > 0 and math.isfinite(s) for s in self.kernel_scales)),
        ]
        for name, ok in checks:
            if not ok:
                raise EncoderError(f"WAEConfig.{name} is out of range: {getattr(self, name)!r}")
        if self.pixel_kind is not None and self.pixel_kind not in PIXEL_KINDS:
            raise EncoderError(f"WAEConfig.pixel_kind must be one of {', '.join(PIXEL_KINDS)}, "
                               f"got {self.pixel_kind!r}")
        if self.depth_scale is not None:
            if not (self.depth_scale > 0 and math.isfinite(self.depth_scale)):
                raise EncoderError(f"WAEConfig.depth_scale must be positive and finite, got "
                                   f"{self.depth_scale!r}")
            if self.pixel_kind in ("rgb8", "mono8"):
                raise EncoderError(f"WAEConfig.depth_scale is for depth images; {self.pixel_kind} "
                                   "images are scaled by 1/255")
        if self.recon_loss not in RECON_LOSSES:
            raise EncoderError(
                f"WAEConfig.recon_loss must be one of {RECON_LOSSES}, got {self.recon_loss!r}"
            )

    @property
    def in_channels(self) -> int:
        """Channels the network takes: 3 for ``rgb8`` (and an unset kind), 1 otherwise."""
        return PIXEL_KINDS[self.pixel_kind or "rgb8"][0]

    @property
    def depth(self) -> int:
        """Number of stride-2 conv layers: halve while the feature map stays at least 4 wide."""
        side, depth = self.image_size, 0
        while side % 2 == 0 and side // 2 >= 4:
            side //= 2
            depth += 1
        return depth

    @property
    def channels(self) -> tuple[int, ...]:
        """Output channels of each encoder conv layer (the decoder mirrors them)."""
        return tuple(min(self.base_channels * 2**i, self.max_channels) for i in range(self.depth))

    @property
    def feature_side(self) -> int:
        """Side of the smallest feature map, between the conv stack and the linear layer."""
        side: int = self.image_size // 2**self.depth  # int ** int is typed Any (may be float)
        return side

    def replace(self, **changes: Any) -> WAEConfig:
        """A copy with some fields changed (validated).

        Raises:
            EncoderError: an unknown field or a value out of range.
        """
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            raise EncoderError(f"unknown WAEConfig field(s): {sorted(unknown)}")
        return dataclasses.replace(self, **changes)

    def to_json(self) -> dict[str, Any]:
        """The config as a JSON-compatible dict (lists for tuples)."""
        d = dataclasses.asdict(self)
        d["kernel_scales"] = list(self.kernel_scales)
        return d

    def hash_json(self) -> dict[str, Any]:
        """What the content hash covers: :meth:`to_json` less the input-kind fields at the
        values every model had before kinds existed (``rgb8``, no depth scale), so that
        those models keep their content hash.
        """
        d = self.to_json()
        if d["pixel_kind"] in (None, "rgb8"):
            del d["pixel_kind"]
        if d["depth_scale"] is None:
            del d["depth_scale"]
        return d

    @classmethod
    def from_json(cls, d: Mapping[str, Any] | str) -> WAEConfig:
        """Read a config written by :meth:`to_json` (a dict or its JSON text).

        Fields missing from ``d`` take their defaults.

        Raises:
            EncoderError: malformed JSON, unknown fields or values out of range.
        """
        if isinstance(d, str):
            try:
                d = json.loads(d)
            except json.JSONDecodeError as err:
                raise EncoderError(f"WAEConfig JSON is malformed: {err}") from err
        if not isinstance(d, Mapping):
            raise EncoderError(f"WAEConfig JSON must be an object, got {type(d).__name__}")
        unknown = set(d) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise EncoderError(f"unknown WAEConfig field(s): {sorted(unknown)}")
        try:
            return cls(**d)
        except TypeError as err:
            raise EncoderError(f"WAEConfig JSON is invalid: {err}") from err


# --------------------------------------------------------------------------------------------
# Networks


class ConvEncoder(nn.Module):
    """Image → latent: stride-2 4×4 convs with BatchNorm and ReLU, then one linear layer.

    Input: float tensor ``(N, C, S, S)`` in [0, 1], ``C = config.in_channels``.
    Output: ``(N, latent_dim)``.
    """

    def __init__(self, config: WAEConfig) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        c_in = config.in_channels
        for c_out in config.channels:
            # bias is redundant before BatchNorm
            layers += [nn.Conv2d(c_in, c_out, 4, 2, 1, bias=False), nn.BatchNorm2d(c_out),
                       nn.ReLU(inplace=True)]
            c_in = c_out
        self.features = nn.Sequential(*layers)
        self.to_latent = nn.Linear(c_in * config.feature_side**2, config.latent_dim)
        # oneDNN's CPU convolutions run faster channels-last, and frames
        # arrive as N×H×W×3 anyway; init happened above, so weights are the same either way.
        # Module.to accepts memory_format (documented), but its typed overloads omit it.
        self.to(memory_format=torch.channels_last)  # type: ignore[call-overload]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        z: torch.Tensor = self.to_latent(torch.flatten(self.features(x), 1))
        return z


class ConvDecoder(nn.Module):
    """Latent → image: the mirror of :class:`ConvEncoder`, with a sigmoid output in [0, 1].

    Input: ``(N, latent_dim)``. Output: float tensor ``(N, C, S, S)``, ``C = config.in_channels``.
    """

    def __init__(self, config: WAEConfig) -> None:
        super().__init__()
        channels = config.channels[::-1]
        self._side = config.feature_side
        self._c0 = channels[0]
        self.from_latent = nn.Linear(config.latent_dim, channels[0] * self._side**2)
        layers: list[nn.Module] = [nn.BatchNorm2d(channels[0]), nn.ReLU(inplace=True)]
        for c_in, c_out in zip(channels, channels[1:], strict=False):  # consecutive pairs
            layers += [nn.ConvTranspose2d(c_in, c_out, 4, 2, 1, bias=False),
                       nn.BatchNorm2d(c_out), nn.ReLU(inplace=True)]
        layers += [nn.ConvTranspose2d(channels[-1], config.in_channels, 4, 2, 1), nn.Sigmoid()]
        self.features = nn.Sequential(*layers)
        # as in ConvEncoder; Module.to's typed overloads omit its documented memory_format
        self.to(memory_format=torch.channels_last)  # type: ignore[call-overload]

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        h = self.from_latent(z).view(-1, self._c0, self._side, self._side)
        x: torch.Tensor = self.features(h.contiguous(memory_format=torch.channels_last))
        return x


def imq_mmd(z: torch.Tensor, prior: torch.Tensor, scales: torch.Tensor) -> torch.Tensor:
    """Unbiased estimate of MMD² between two samples with a sum of IMQ kernels.

    ``k(x, y) = Σ_C C / (C + ‖x − y‖²)``; within-sample sums leave out the diagonal
    (the unbiased U-statistic of the WAE paper).

    Args:
        z: encoded sample ``(n, d)``, n ≥ 2.
        prior: prior sample ``(n, d)``.
        scales: the kernel constants ``C``, shape ``(k,)``.

    Returns:
        A scalar tensor (may be slightly negative: the estimate is unbiased, not clipped).
    """
    n = z.shape[0]
    c = scales.view(-1, 1, 1)

    def sq_dists(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        # Expanded form is one matmul; clamp the tiny negatives it leaves from rounding.
        d = (a * a).sum(1, keepdim=True) + (b * b).sum(1) - 2.0 * a @ b.T
        return d.clamp_min(0.0)

    k_zz = (c / (c + sq_dists(z, z))).sum(0)
    k_pp = (c / (c + sq_dists(prior, prior))).sum(0)
    k_zp = (c / (c + sq_dists(z, prior))).sum(0)
    off = 1.0 - torch.eye(n, dtype=z.dtype)
    return ((k_zz * off).sum() + (k_pp * off).sum()) / (n * (n - 1)) - 2.0 * k_zp.mean()


# --------------------------------------------------------------------------------------------
# Image helpers


@contextlib.contextmanager
def _torch_threads(n: int) -> Iterator[None]:
    """Use ``n`` intra-op threads inside the block, then restore the caller's setting."""
    before = torch.get_num_threads()
    if n != before:
        torch.set_num_threads(n)
    try:
        yield
    finally:
        if n != before:
            torch.set_num_threads(before)


def frame_kind(frame: Any) -> str | None:
    """The input kind (:data:`PIXEL_KINDS`) of one frame, or ``None`` if it is none of them.

    uint8 H×W×3 or H×W×4 is ``rgb8``; uint8 H×W or H×W×1 ``mono8``; uint16 H×W(×1)
    ``depth16``; float32 H×W(×1) ``depth32f``.
    """
    if not isinstance(frame, np.ndarray) or frame.ndim not in (2, 3) or frame.size == 0:
        return None
    channels = frame.shape[2] if frame.ndim == 3 else 1
    if frame.dtype == np.uint8:
        return "rgb8" if channels in (3, 4) else "mono8" if channels == 1 else None
    if channels != 1:
        return None
    return {np.dtype(np.uint16): "depth16", np.dtype(np.float32): "depth32f"}.get(frame.dtype)


def _describe(frame: Any) -> str:
    if not isinstance(frame, np.ndarray):
        return type(frame).__name__
    size = "×".join(str(n) for n in frame.shape)
    kind = frame_kind(frame)
    return f"{kind} ({frame.dtype} {size})" if kind else f"{frame.dtype} array of shape {size}"


def _kind_text(kind: str) -> str:
    channels, _, what = PIXEL_KINDS[kind]
    return f"{kind} images ({what}, {channels} channel{'s' if channels > 1 else ''})"


def _check_frame(frame: Any, what: str, kind: str | None = None) -> np.ndarray:
    """One frame as H×W×C of its kind (alpha dropped), checked against ``kind`` if given.

    Raises:
        EncoderError: not an image of a known kind, or not of ``kind``.
    """
    got = frame_kind(frame)
    if got is None or (kind is not None and got != kind):
        wanted = _kind_text(kind) if kind else ("an image: " + ", ".join(
            f"{k} ({v[2]})" for k, v in PIXEL_KINDS.items()))
        raise EncoderError(f"{what} is {_describe(frame)}; the encoder takes {wanted}")
    arr: np.ndarray = frame
    if arr.ndim == 2:
        return arr[:, :, None]
    return arr[:, :, :3] if arr.shape[2] == 4 else arr


def _as_batch(images: Any, what: str = "images", kind: str | None = None
              ) -> tuple[np.ndarray | list[np.ndarray], str | None]:
    """Validate frames of one kind: an N×H×W×C array or a sequence of frames.

    Args:
        images: the frames.
        what: how errors name them.
        kind: the kind they must be; ``None``: the first frame's, which all must share.

    Returns:
        ``(frames, kind)``: an N×H×W×C array (alpha dropped) or a list of H×W×C frames, and
        their kind (``kind`` for an empty input).

    Raises:
        EncoderError: frames of another or an unknown kind, or of mixed kinds.
    """
    if isinstance(images, np.ndarray):
        if images.ndim != 4:
            raise EncoderError(
                f"{what} must be an N×H×W×C array (C = 3 for uint8 colour, 1 for grey or "
                f"depth) or a list of frames, got a {images.dtype} array of shape "
                f"{images.shape}" + (f"; the encoder takes {_kind_text(kind)}" if kind else ""))
        if not len(images):
            return images, kind
        first = _check_frame(images[0], f"{what}[0]", kind)
        got = frame_kind(images[0])
        return (images if first.shape[2] == images.shape[3] else images[..., :3]), got
    if isinstance(images, (str, bytes)) or not isinstance(images, Iterable):
        raise EncoderError(f"{what} must be an N×H×W×C array or frames, "
                           f"got {type(images).__name__}")
    out: list[np.ndarray] = []
    for i, f in enumerate(images):
        out.append(_check_frame(f, f"{what}[{i}]", kind))
        kind = kind or frame_kind(f)
    return out, kind


def resize_batch(frames: np.ndarray | Sequence[np.ndarray], size: int,
                 out: np.ndarray | None = None) -> np.ndarray:
    """Resize frames to ``size``×``size`` with area interpolation (the right filter for
    downscaling: it averages, so small objects are not aliased away).

    Args:
        frames: N×H×W×C array or a sequence of H×W×C frames (sizes may differ; C = 1 or 3;
            any dtype OpenCV resizes: uint8, uint16, float32).
        size: output side in pixels.
        out: optional preallocated array ``(N, size, size, C)`` of the frames' dtype to fill.

    Returns:
        array ``(N, size, size, C)`` (``out`` if given); uint8 ``(0, size, size, 3)`` for no
        frames.
    """
    n = len(frames)
    if out is None:
        if not n:
            return np.empty((0, size, size, 3), np.uint8)
        first = frames[0]
        out = np.empty((n, size, size, first.shape[2]), first.dtype)
    c = out.shape[3]
    if isinstance(frames, np.ndarray) and n and frames.shape[1] >= size \
            and frames.shape[2] >= size and frames.flags.c_contiguous and out.flags.c_contiguous:
        h, w = frames.shape[1:3]
        if (h, w) == (size, size):
            out[...] = frames
            return out
        # One call on the frames stacked into a tall image: area cells never straddle two
        # frames (frame k starts at input row k·h = output row k·size exactly), so this equals
        # resizing each frame on its own, and cv2 parallelises it.
        # (One channel goes as a 2-D image: OpenCV has no H×W×1 shape.)
        tall = (n * h, w, c) if c > 1 else (n * h, w)
        cv2.resize(frames.reshape(tall), (size, n * size),
                   dst=out.reshape((n * size, size, c) if c > 1 else (n * size, size)),
                   interpolation=cv2.INTER_AREA)
        return out
    for i in range(n):
        f = frames[i]
        if f.shape[0] == size and f.shape[1] == size:
            out[i] = f
        else:
            # Upscaling with INTER_AREA degenerates to nearest; linear is the better choice.
            interp = cv2.INTER_AREA if f.shape[0] >= size and f.shape[1] >= size \
                else cv2.INTER_LINEAR
            src = np.ascontiguousarray(f if c > 1 else f[:, :, 0])
            dst = cv2.resize(src, (size, size), interpolation=interp)
            out[i] = dst.reshape(size, size, c)
    return out


def _check_batch_size(batch_size: int) -> None:
    if isinstance(batch_size, bool) or not isinstance(batch_size, int) or batch_size < 1:
        raise EncoderError(f"batch_size must be a positive int, got {batch_size!r}")


def _to_tensor(batch: np.ndarray, depth_scale: float | None = None) -> torch.Tensor:
    """N×S×S×C frames → float N×C×S×S in [0, 1] (channels-last strides, no copy of layout).

    uint8 is divided by 255; depth by ``depth_scale`` and clipped (NaN and inf → 0).
    """
    if batch.dtype == np.uint8:
        return torch.from_numpy(batch).permute(0, 3, 1, 2).float().div_(255.0)
    x = torch.from_numpy(batch.astype(np.float32)).permute(0, 3, 1, 2)
    if depth_scale is None:
        raise EncoderError("depth images need a depth_scale")
    return torch.nan_to_num_(x, nan=0.0, posinf=0.0, neginf=0.0).div_(depth_scale).clamp_(0, 1)


def _from_unit(x: np.ndarray, kind: str, depth_scale: float | None) -> np.ndarray:
    """Float N×S×S×C in [0, 1] → the kind's dtype and range (the inverse of :func:`_to_tensor`)."""
    if kind in ("rgb8", "mono8"):
        return np.rint(x * 255.0).astype(np.uint8)
    assert depth_scale is not None
    if kind == "depth16":
        return np.clip(np.rint(x * depth_scale), 0, 65535).astype(np.uint16)
    return (x * depth_scale).astype(np.float32)


def depth_scale_of(frames: np.ndarray) -> float:
    """The :data:`DEPTH_QUANTILE` of the valid (finite, > 0) pixels: what becomes 1.0.

    1.0 when no pixel is valid (all "no reading").
    """
    flat = frames.reshape(-1)
    if len(flat) > 4_000_000:  # a quantile needs no more than this many samples
        flat = flat[:: len(flat) // 4_000_000]
    valid = flat[np.isfinite(flat) & (flat > 0)] if flat.dtype.kind == "f" else flat[flat > 0]
    if not valid.size:
        return 1.0
    return max(float(np.quantile(valid, DEPTH_QUANTILE)), float(np.finfo(np.float32).tiny))


def psnr(a: np.ndarray, b: np.ndarray, data_range: float = 255.0) -> float:
    """Peak signal-to-noise ratio in dB between two arrays, over all their elements.

    ``10·log10(data_range² / MSE)`` with the MSE taken over every pixel of every image, so a
    batch gives one figure. Identical arrays give ``inf``.

    Args:
        a, b: arrays of equal shape (e.g. uint8 N×H×W×3 originals and reconstructions).
        data_range: the largest possible value difference (255 for uint8 images).

    Returns:
        PSNR in decibels.

    Raises:
        EncoderError: the shapes differ or the arrays are empty.
    """
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape or a.size == 0:
        raise EncoderError(f"psnr needs two non-empty arrays of equal shape, got {a.shape} "
                           f"and {b.shape}")
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return math.inf if mse == 0.0 else 10.0 * math.log10(data_range**2 / mse)


# --------------------------------------------------------------------------------------------
# The trained model


def _state_items(encoder: nn.Module, decoder: nn.Module) -> list[tuple[str, torch.Tensor]]:
    items = [(f"encoder.{k}", v) for k, v in encoder.state_dict().items()]
    items += [(f"decoder.{k}", v) for k, v in decoder.state_dict().items()]
    return sorted(items, key=lambda kv: kv[0])


def _tensor_bytes(t: torch.Tensor) -> np.ndarray:
    arr = t.detach().cpu().contiguous().numpy()
    return arr.astype(arr.dtype.newbyteorder("<"), copy=False)  # fixed byte order on disk


def _content_hash(config: WAEConfig, items: list[tuple[str, torch.Tensor]]) -> str:
    h = hashlib.sha256()
    h.update(_MAGIC)
    h.update(json.dumps(config.hash_json(), sort_keys=True, separators=(",", ":")).encode())
    for name, t in items:
        arr = _tensor_bytes(t)
        # Name, dtype and shape go in too, so two layouts with equal bytes never collide.
        h.update(f"\0{name}\0{arr.dtype.str}\0{list(arr.shape)}\0".encode())
        h.update(arr.tobytes())
    return h.hexdigest()


class TrainedEncoder:
    """A trained WAE: encoder and decoder, their config, training facts and content hash.

    Both networks are kept in eval mode (BatchNorm uses its running statistics), so encoding
    a frame does not depend on what else is in the batch.

    Attributes:
        config: the :class:`WAEConfig` it was built and trained with.
        encoder: the :class:`ConvEncoder` (usable on its own).
        decoder: the :class:`ConvDecoder` (usable on its own).
        train_info: facts about training (steps, final loss, train time in s, frames, seed, …);
            not part of the content hash, since timings differ between runs.
        num_threads: intra-op threads used by :meth:`encode` and :meth:`decode` (defaults to
            the cores this process may use).
    """

    def __init__(self, config: WAEConfig, encoder: ConvEncoder, decoder: ConvDecoder,
                 train_info: Mapping[str, Any] | None = None,
                 num_threads: int | None = None) -> None:
        if config.pixel_kind is None:  # untrained, or saved before kinds existed: RGB
            config = config.replace(pixel_kind="rgb8")
        if str(config.pixel_kind).startswith("depth") and config.depth_scale is None:
            raise EncoderError(f"a {config.pixel_kind} encoder needs a depth_scale")
        self.config = config
        self.encoder = encoder.eval()
        self.decoder = decoder.eval()
        self.train_info: dict[str, Any] = dict(train_info or {})
        self.num_threads = num_threads or usable_cores()
        # Weights are treated as frozen from here on; the hash names exactly these bytes.
        self._hash = _content_hash(config, _state_items(encoder, decoder))

    @classmethod
    def untrained(cls, config: WAEConfig) -> TrainedEncoder:
        """The freshly initialised networks training would start from (seeded by
        ``config.seed``): the baseline a trained model must beat.
        """
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(config.seed)
            enc, dec = ConvEncoder(config), ConvDecoder(config)
        return cls(config, enc, dec, {"steps": 0, "seed": config.seed})

    @property
    def content_hash(self) -> str:
        """Hex SHA-256 over the config and every weight's name, dtype, shape and bytes."""
        return self._hash

    @property
    def latent_dim(self) -> int:
        return self.config.latent_dim

    @property
    def pixel_kind(self) -> str:
        """The input kind it was trained on (:data:`PIXEL_KINDS`); frames must be of it."""
        kind: str = self.config.pixel_kind  # type: ignore[assignment]  # set in __init__
        return kind

    @property
    def in_channels(self) -> int:
        """Channels of the frames it takes (3 for rgb8, 1 for mono8 and depth)."""
        return self.config.in_channels

    def describe_input(self) -> str:
        """What frames it takes, e.g. ``depth16 images (uint16 H×W depth, 1 channel),
        normalised by 4000``."""
        text = _kind_text(self.pixel_kind)
        if self.config.depth_scale is not None:
            text += f", depth normalised by {self.config.depth_scale:g} (→ 1.0)"
        return text

    def check_kind(self, sample: np.ndarray, what: str) -> None:
        """Refuse frames of another kind than the model's before any work starts.

        Args:
            sample: one frame (e.g. the first of an entity's field).
            what: how the error names it (entity and field).

        Raises:
            EncoderError: naming the frame's kind, the model's, and how to get a fitting one.
        """
        got = frame_kind(sample)
        if got != self.pixel_kind:
            raise EncoderError(
                f"{what} is {_describe(sample)}, but the encoder {self._hash[:12]} was trained "
                f"on {self.describe_input()}; train one on this entity (robolethe "
                "train-encoder LTM --entity ENTITY -o MODEL)")

    def __repr__(self) -> str:
        c = self.config
        return (f"TrainedEncoder({c.image_size}×{c.image_size} → {c.latent_dim}, "
                f"hash={self._hash[:12]})")

    # -- inference -------------------------------------------------------------------------

    def prepare(self, frame: np.ndarray, what: str = "frame") -> np.ndarray:
        """One frame as the network takes it, ``image_size``×``image_size``×C: the per-frame
        part of :meth:`encode` (kind checked, alpha dropped, area-resized).

        :meth:`encode` of prepared frames stacked gives exactly the latents of the frames
        themselves (a resize of frames stacked equals one of each frame). OpenCV releases
        the GIL here, so decoding threads can prepare frames while the network runs.

        Raises:
            EncoderError: the frame is not of :attr:`pixel_kind`.
        """
        checked = _check_frame(frame, what, self.pixel_kind)
        small: np.ndarray = resize_batch([checked], self.config.image_size)[0]
        return small

    def encode(self, images: np.ndarray | Sequence[np.ndarray],
               batch_size: int = 256) -> np.ndarray:
        """Encode frames of the model's kind into latent vectors.

        Args:
            images: N×H×W×C array (any H, W; resized to ``config.image_size``), or a
                sequence of frames (H×W or H×W×C), all of :attr:`pixel_kind`.
            batch_size: frames resized and encoded together (bounds memory, not results).

        Returns:
            float32 array ``(N, latent_dim)``.

        Raises:
            EncoderError: the images are not of the model's kind, or a bad ``batch_size``.
        """
        _check_batch_size(batch_size)
        frames, _ = _as_batch(images, kind=self.pixel_kind)
        n, s = len(frames), self.config.image_size
        dtype = PIXEL_KINDS[self.pixel_kind][1]
        out = np.empty((n, self.latent_dim), np.float32)
        buf: np.ndarray = np.empty((max(1, min(batch_size, n)), s, s, self.in_channels), dtype)
        with _torch_threads(self.num_threads), torch.inference_mode():
            for start in range(0, n, batch_size):
                chunk = frames[start:start + batch_size]
                if isinstance(chunk, np.ndarray) and chunk.shape[1:] == buf.shape[1:] \
                        and chunk.dtype == buf.dtype and chunk.flags.c_contiguous:
                    small = chunk  # prepared frames (see prepare): the tensor copies them
                else:
                    small = resize_batch(chunk, s, out=buf[:len(chunk)])
                x = _to_tensor(small, self.config.depth_scale)
                out[start:start + len(chunk)] = self.encoder(x).numpy()
        return out

    def decode(self, z: np.ndarray, size: tuple[int, int] | None = None,
               batch_size: int = 256) -> np.ndarray:
        """Decode latent vectors into reconstructions of the model's kind.

        Args:
            z: array ``(N, latent_dim)`` (any float dtype).
            size: ``(H, W)`` to resize the reconstructions to; ``None`` keeps
                ``image_size``×``image_size``.
            batch_size: latents decoded together.

        Returns:
            array ``(N, H, W, C)`` of the kind's dtype and range (``rgb8``: uint8, C = 3;
            ``mono8``: uint8, C = 1; ``depth16``: uint16; ``depth32f``: float32).

        Raises:
            EncoderError: ``z`` has the wrong shape or non-finite values, or ``size`` is bad.
        """
        _check_batch_size(batch_size)
        z = np.asarray(z)
        if z.ndim != 2 or z.shape[1] != self.latent_dim or z.dtype.kind not in "fiu":
            raise EncoderError(f"latents must be a numeric (N, {self.latent_dim}) array, got "
                               f"{z.dtype} array of shape {z.shape}")
        if not np.isfinite(z).all():
            raise EncoderError("latents contain NaN or infinity")
        s = self.config.image_size
        if size is None:
            h, w = s, s
        else:
            try:
                h, w = (int(v) for v in size)
            except (TypeError, ValueError) as err:
                raise EncoderError(f"size must be (H, W), got {size!r}") from err
            if h < 1 or w < 1:
                raise EncoderError(f"size must be positive, got {size!r}")
        kind, scale, c = self.pixel_kind, self.config.depth_scale, self.in_channels
        out: np.ndarray = np.empty((len(z), h, w, c), PIXEL_KINDS[kind][1])
        zt = torch.from_numpy(np.ascontiguousarray(z, dtype=np.float32))
        with _torch_threads(self.num_threads), torch.inference_mode():
            for start in range(0, len(z), batch_size):
                x = self.decoder(zt[start:start + batch_size])
                small = _from_unit(x.permute(0, 2, 3, 1).numpy(), kind, scale)
                if (h, w) == (s, s):
                    out[start:start + len(small)] = small
                else:
                    interp = cv2.INTER_AREA if h <= s and w <= s else cv2.INTER_LINEAR
                    for i, img in enumerate(small):
                        big = cv2.resize(img if c > 1 else img[:, :, 0], (w, h),
                                         interpolation=interp)
                        out[start + i] = big.reshape(h, w, c)
        return out

    def reconstruct(self, images: np.ndarray | Sequence[np.ndarray]) -> np.ndarray:
        """Encode then decode frames, back at their own size.

        Args:
            images: N×H×W×C array of the model's kind (all frames one size).

        Returns:
            array of the same shape and dtype as ``images`` (RGBA: its RGB).

        Raises:
            EncoderError: the images are not of the model's kind.
        """
        frames, _ = _as_batch(images, kind=self.pixel_kind)
        if not isinstance(frames, np.ndarray):
            frames = np.stack(frames) if frames else np.empty(
                (0, 1, 1, self.in_channels), PIXEL_KINDS[self.pixel_kind][1])
        return self.decode(self.encode(frames), size=frames.shape[1:3])

    # -- storage ---------------------------------------------------------------------------

    def rounded_to_float16(self) -> TrainedEncoder:
        """A copy whose floating-point weights are rounded to float16 (computed in float32):
        what ``to_bytes(float16=True)`` stores in half the bytes. A different model, with
        its own content hash."""
        import copy

        encoder, decoder = copy.deepcopy(self.encoder), copy.deepcopy(self.decoder)
        with torch.no_grad():
            for module in (encoder, decoder):
                for t in module.state_dict().values():
                    if t.is_floating_point():
                        t.copy_(t.half().float())
        return type(self)(self.config, encoder, decoder,
                          {**self.train_info, "weights": "float16"}, self.num_threads)

    def to_bytes(self, float16: bool = False) -> bytes:
        """Serialise config, train info, hash and weights (no pickle).

        Args:
            float16: store floating-point weights as float16 (the model is rounded first,
                see :meth:`rounded_to_float16`, unless it already is).

        Returns:
            Bytes that :meth:`from_bytes` turns back into an identical model.
        """
        items = _state_items(self.encoder, self.decoder)
        if float16 and any(t.is_floating_point() and not torch.equal(t, t.half().float())
                           for _, t in items):
            return self.rounded_to_float16().to_bytes(float16=True)
        tensors, blobs, offset = [], [], 0
        for name, t in items:
            arr = _tensor_bytes(t)
            if float16 and arr.dtype.kind == "f":
                arr = arr.astype("<f2")
            raw = arr.tobytes()
            tensors.append({"name": name, "dtype": arr.dtype.str, "shape": list(arr.shape),
                            "offset": offset, "nbytes": len(raw)})
            blobs.append(raw)
            offset += len(raw)
        header = {
            "format": _FORMAT,
            "version": _FORMAT_VERSION,
            "config": self.config.to_json(),
            "content_hash": self._hash,
            "train_info": self.train_info,
            "tensors": tensors,
        }
        head = json.dumps(header, sort_keys=True, separators=(",", ":")).encode()
        return b"".join([_MAGIC, struct.pack("<Q", len(head)), head, *blobs])

    @classmethod
    def from_bytes(cls, data: bytes) -> TrainedEncoder:
        """Read a model written by :meth:`to_bytes`, verifying its content hash.

        Raises:
            EncoderError: not a model, corrupt, or its weights do not match its hash.
        """
        data = bytes(data)
        if len(data) < 16 or data[:8] != _MAGIC:
            raise EncoderError("not a robolethe WAE model (bad magic)")
        (head_len,) = struct.unpack("<Q", data[8:16])
        if 16 + head_len > len(data):
            raise EncoderError("WAE model is truncated (header)")
        try:
            header = json.loads(data[16:16 + head_len])
            if header["format"] != _FORMAT:
                raise EncoderError(f"not a robolethe WAE model (format {header['format']!r})")
            if header["version"] > _FORMAT_VERSION:
                raise EncoderError(f"WAE model format version {header['version']} is newer "
                                   f"than this robolethe reads ({_FORMAT_VERSION})")
            config = WAEConfig.from_json(header["config"])
            body = memoryview(data)[16 + head_len:]
            state: dict[str, dict[str, torch.Tensor]] = {"encoder": {}, "decoder": {}}
            for t in header["tensors"]:
                start, end = t["offset"], t["offset"] + t["nbytes"]
                if end > len(body):
                    raise EncoderError(f"WAE model is truncated (tensor {t['name']})")
                arr = np.frombuffer(body[start:end], dtype=np.dtype(t["dtype"]))
                arr = arr.reshape(t["shape"]).astype(arr.dtype.newbyteorder("="))
                part, _, key = t["name"].partition(".")
                state[part][key] = torch.from_numpy(arr.copy())
        except EncoderError:
            raise
        except (KeyError, TypeError, ValueError) as err:
            raise EncoderError(f"WAE model is corrupt: {err}") from err
        encoder, decoder = ConvEncoder(config), ConvDecoder(config)
        try:
            encoder.load_state_dict(state["encoder"], strict=True)
            decoder.load_state_dict(state["decoder"], strict=True)
        except RuntimeError as err:
            raise EncoderError(f"WAE model weights do not fit its config: {err}") from err
        model = cls(config, encoder, decoder, header.get("train_info"))
        if model.content_hash != header["content_hash"]:
            raise EncoderError(
                f"WAE model content hash mismatch: stored {header['content_hash'][:12]}…, "
                f"weights give {model.content_hash[:12]}… (corrupt file?)"
            )
        return model

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the model file atomically (a crash never leaves half a model).

        Raises:
            EncoderError: the file cannot be written.
        """
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        try:
            tmp.write_bytes(self.to_bytes())
            os.replace(tmp, path)
        except OSError as err:
            tmp.unlink(missing_ok=True)
            raise EncoderError(f"cannot write WAE model {path}: {err}") from err

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> TrainedEncoder:
        """Read a model file written by :meth:`save`.

        Raises:
            EncoderError: the file is missing, unreadable or not a valid model.
        """
        try:
            data = Path(path).read_bytes()
        except OSError as err:
            raise EncoderError(f"cannot read WAE model {path}: {err}") from err
        return cls.from_bytes(data)


# --------------------------------------------------------------------------------------------
# Training


def _collect(images: Any, config: WAEConfig) -> tuple[np.ndarray, str]:
    """Validate, subsample evenly to ``max_frames`` and resize training frames of one kind.

    Returns:
        ``(frames N×S×S×C, kind)``.
    """
    s = config.image_size
    if isinstance(images, np.ndarray):
        frames, kind = _as_batch(images, kind=config.pixel_kind)
        n = len(frames)
        if n > config.max_frames:
            frames = frames[np.linspace(0, n - 1, config.max_frames).round().astype(int)]
        return resize_batch(frames, s), kind or config.pixel_kind or "rgb8"
    if isinstance(images, (str, bytes)) or not isinstance(images, Iterable):
        raise EncoderError(f"images must be an N×H×W×C array or an iterable of frames, "
                           f"got {type(images).__name__}")
    # A stream has no length to subsample from, so keep every frame (small, resized at once)
    # and subsample afterwards: still the same even spacing as for an array.
    kind = config.pixel_kind
    small = []
    for i, f in enumerate(images):
        small.append(resize_batch([_check_frame(f, f"images[{i}]", kind)], s)[0])
        kind = kind or frame_kind(f)
    if len(small) > config.max_frames:
        keep = np.linspace(0, len(small) - 1, config.max_frames).round().astype(int)
        small = [small[i] for i in keep]
    return (np.stack(small) if small else np.empty((0, s, s, 3), np.uint8)), kind or "rgb8"


@contextlib.contextmanager
def _deterministic() -> Iterator[None]:
    """Deterministic kernels inside the block, restoring the caller's setting after."""
    before = torch.are_deterministic_algorithms_enabled()
    before_warn = torch.is_deterministic_algorithms_warn_only_enabled()
    torch.use_deterministic_algorithms(True)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(before, warn_only=before_warn)


def train_wae(images: np.ndarray | Iterable[np.ndarray], config: WAEConfig | None = None,
              progress: bool = False,
              val_images: np.ndarray | Sequence[np.ndarray] | None = None,
              num_threads: int | None = None) -> TrainedEncoder:
    """Train a WAE-MMD on frames of one kind (colour, grey or depth).

    The loss per batch is ``mean_i c(x_i, G(E(x_i))) + λ·MMD²_IMQ({E(x_i)}, {z_i ~ N(0, σ²I)})``
    with ``c`` the summed squared (or absolute) pixel error in [0, 1] units, optimised with
    Adam. Batches are drawn epoch by epoch from a seeded permutation, so the same frames and
    config give the same weights and content hash on the same CPU with the same thread count
    (threads split the gradient sums differently, so 1 and 2 threads give different bits).

    Args:
        images: N×H×W×C array (any H, W) or an iterable of frames (H×W or H×W×C), all of
            one kind (:data:`PIXEL_KINDS`); more than ``config.max_frames`` frames are
            subsampled evenly.
        config: the :class:`WAEConfig`; defaults to ``WAEConfig()``. Its ``pixel_kind``
            (if set) must be the frames' kind; the trained model's config records the kind
            and, for depth, the ``depth_scale`` (from the frames unless set).
        progress: show a tqdm progress bar with the running loss (on stderr).
        val_images: optional held-out frames; their reconstruction PSNR (dB) at
            ``image_size``×``image_size`` is recorded in ``train_info["val_psnr"]``.
        num_threads: intra-op threads for training; default: the cores this process may
            use. Recorded in ``train_info["threads"]``.

    Returns:
        The :class:`TrainedEncoder`.

    Raises:
        EncoderError: fewer than two frames, frames of no known or of mixed kinds, or of
            another kind than ``config.pixel_kind``.
    """
    config = config or WAEConfig()
    threads = usable_cores() if num_threads is None else num_threads
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise EncoderError(f"num_threads must be a positive int, got {num_threads!r}")
    data, kind = _collect(images, config)
    n = len(data)
    if n < 2:
        raise EncoderError(f"training a WAE needs at least 2 frames, got {n}")
    depth_scale = config.depth_scale
    if kind.startswith("depth") and depth_scale is None:
        depth_scale = depth_scale_of(data)
    config = config.replace(pixel_kind=kind, depth_scale=depth_scale)
    batch = min(config.batch_size, n)
    t0 = time.perf_counter()
    history: list[float] = []
    recon = mmd = float("nan")
    with contextlib.ExitStack() as stack:
        stack.enter_context(torch.random.fork_rng(devices=[]))  # leave the caller's RNG alone
        stack.enter_context(_deterministic())
        stack.enter_context(_torch_threads(threads))
        torch.manual_seed(config.seed)
        encoder, decoder = ConvEncoder(config), ConvDecoder(config)
        encoder.train()
        decoder.train()
        params = [*encoder.parameters(), *decoder.parameters()]
        opt = torch.optim.Adam(params, lr=config.lr, betas=(config.beta1, config.beta2))
        prior_gen = torch.Generator().manual_seed(config.seed + 1)
        order_rng = np.random.default_rng(config.seed)
        scales = torch.tensor([2.0 * config.latent_dim * config.prior_sigma**2 * s
                               for s in config.kernel_scales])
        bar = None
        if progress:
            from tqdm import tqdm

            bar = stack.enter_context(tqdm(total=config.steps, desc="train WAE", unit="step",
                                           dynamic_ncols=True))
        perm, pos = order_rng.permutation(n), 0
        for step in range(config.steps):
            if pos + batch > n:
                perm, pos = order_rng.permutation(n), 0
            idx = perm[pos:pos + batch]
            pos += batch
            # Cosine decay from lr to lr·lr_final: big steps first, fine detail last.
            frac = step / max(1, config.steps - 1)
            scale = config.lr_final + (1 - config.lr_final) * 0.5 * (1 + math.cos(math.pi * frac))
            for g in opt.param_groups:
                g["lr"] = config.lr * scale
            x = _to_tensor(data[idx], config.depth_scale)  # per batch: memory stays small
            z = encoder(x)
            x_hat = decoder(z)
            diff = x_hat - x
            per_pixel = diff * diff if config.recon_loss == "l2sq" else diff.abs()
            recon_t = per_pixel.flatten(1).sum(1).mean()
            prior = torch.randn(z.shape, generator=prior_gen) * config.prior_sigma
            mmd_t = imq_mmd(z, prior, scales)
            loss = recon_t + config.lambda_mmd * mmd_t
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            loss_v, recon, mmd = loss.item(), recon_t.item(), mmd_t.item()
            if not math.isfinite(loss_v):
                raise EncoderError(f"WAE training diverged at step {step} (loss {loss_v}); "
                                   f"try a smaller lr or lambda_mmd")
            history.append(loss_v)
            if bar is not None:
                bar.set_postfix(loss=f"{loss_v:.2f}", recon=f"{recon:.2f}", mmd=f"{mmd:.4f}",
                                refresh=False)
                bar.update(1)
    train_time = time.perf_counter() - t0
    info: dict[str, Any] = {
        "steps": config.steps,
        "final_loss": history[-1] if history else None,
        "final_recon": recon if history else None,
        "final_mmd": mmd if history else None,
        "train_time_s": train_time,
        "images_per_s": config.steps * batch / train_time if config.steps else None,
        "n_frames": n,
        "batch_size": batch,
        "seed": config.seed,
        "threads": threads,
        "pixel_kind": kind,
        "torch": torch.__version__,
        "loss_history": history,
    }
    model = TrainedEncoder(config, encoder, decoder, info, num_threads=threads)
    if val_images is not None:
        val, _ = _as_batch(val_images, "val_images", kind=kind)
        if len(val):
            # At the model's own resolution: what the latent keeps, not upscaling blur.
            val = resize_batch(val, config.image_size)
            info["val_psnr"] = psnr(val, model.decode(model.encode(val)),
                                    data_range=config.depth_scale or 255.0)
            info["n_val_frames"] = len(val)
        model.train_info = info
    return model
