"""Training frames from recorded episodes: find their LTMs, sample images evenly, hold out some.

An episode is a folder holding ``raw.ltm`` (the LTM recorded with policy ``none``) or an LTM
file itself. Training uses a sample of the frames (docs/ARCHITECTURE.md §Equations: a WAE trains
at a few hundred images/s on two cores), spread evenly over the time of all episodes so that
every part of every episode is represented.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from robolethe.encoders.wae import (
    PIXEL_KINDS,
    EncoderError,
    TrainedEncoder,
    WAEConfig,
    _check_frame,
    frame_kind,
    resize_batch,
    train_wae,
)
from robolethe.episode import RAW_LTM, VISION_ID
from robolethe.errors import RoboletheError

__all__ = [
    "IMAGE_ENTITY",
    "IMAGE_FIELD",
    "EpisodeFrames",
    "episode_ltm",
    "find_image_entity",
    "sample_episode_frames",
    "split_holdout",
    "train_on_episodes",
]

#: The simulator's head camera entity, and the field holding the image (what a bag's image
#: topics and the simulator both call it). Not assumed: :func:`find_image_entity` finds the
#: entity of a recording.
IMAGE_ENTITY = VISION_ID
IMAGE_FIELD = "image"


@dataclass(frozen=True)
class EpisodeFrames:
    """Frames sampled from episodes, resized for the encoder.

    Attributes:
        images: ``(n, S, S, C)`` of the kind's dtype, in episode order then time order.
        episode: index into the episode list of each frame, ``(n,)``.
        time_ns: snapshot time of each frame in ns, ``(n,)``.
        available: image snapshots stored in all episodes together.
    """

    images: np.ndarray
    episode: np.ndarray
    time_ns: np.ndarray
    available: int
    kind: str = "rgb8"


def episode_ltm(path: str | os.PathLike[str]) -> Path:
    """The LTM file of an episode: ``path/raw.ltm`` for a folder, else ``path`` itself.

    Raises:
        EncoderError: nothing at ``path``, or a folder without ``raw.ltm``.
    """
    p = Path(path)
    if p.is_dir():
        ltm = p / RAW_LTM
        if not ltm.is_file():
            raise EncoderError(f"episode folder {p} holds no {RAW_LTM}")
        return ltm
    if not p.exists():
        raise EncoderError(f"episode {p} does not exist (want a folder with {RAW_LTM} or an "
                           f"LTM file)")
    return p


def _image_fields(schema: dict[str, object]) -> list[str]:
    from robolethe.snapshot import FieldSpec

    return [name for name, spec in schema.items()
            if isinstance(spec, FieldSpec) and spec.is_pixels and min(spec.shape[:2]) >= 4]


def find_image_entity(episodes: Sequence[str | os.PathLike[str]], entity: str | None = None,
                      field: str | None = None) -> tuple[str, str]:
    """The image entity and field to train on: the given ones, checked, or the one there is.

    Args:
        episodes: episode folders or LTM files.
        entity: the entity (text form); ``None``: the one entity with an image field in every
            episode.
        field: its image field; ``None``: the entity's one image field.

    Returns:
        ``(entity, field)``.

    Raises:
        EncoderError: no image entity, several (listed: choose with ``--entity``), an entity
            or field missing from an episode, or several image fields (listed).
    """
    from robolethe.store import open_ltm

    paths = [episode_ltm(p) for p in episodes]
    if not paths:
        raise EncoderError("no episodes given")
    per_episode: list[dict[str, list[str]]] = []
    for p in paths:
        try:
            with open_ltm(p) as ltm:
                found = {}
                for e in ltm.entities():
                    fields = _image_fields(dict(ltm.schema(e)))
                    if fields and ltm.count(e):
                        found[str(e)] = fields
        except RoboletheError as err:
            raise EncoderError(f"cannot read episode {p}: {err}") from err
        per_episode.append(found)
    if entity is None:
        common = sorted(set.intersection(*(set(f) for f in per_episode)))
        if not common:
            seen = sorted(set().union(*per_episode))
            raise EncoderError(
                "no image entity is in every episode" + (
                    f" (image entities: {', '.join(seen)}; pass --entity)" if seen else
                    f" ({', '.join(str(p) for p in paths)} hold no images)"))
        if len(common) > 1:
            raise EncoderError(f"the recordings have {len(common)} image entities: "
                               f"{', '.join(common)}; choose one with --entity")
        entity = common[0]
    for p, found in zip(paths, per_episode, strict=True):
        if entity not in found:
            others = ", ".join(sorted(found)) or "none"
            raise EncoderError(f"{p} has no image entity {entity} (its image entities: "
                               f"{others})")
    fields = per_episode[0][entity]
    if field is None:
        if len(fields) > 1:
            raise EncoderError(f"{entity} has {len(fields)} image fields: {', '.join(fields)}; "
                               "choose one with --field")
        field = fields[0]
    elif field not in fields:
        raise EncoderError(f"{entity} has no image field {field!r} (its image fields: "
                           f"{', '.join(fields)})")
    return entity, field


def sample_episode_frames(episodes: Sequence[str | os.PathLike[str]], n: int, image_size: int,
                          entity: str = IMAGE_ENTITY, field: str = IMAGE_FIELD,
                          progress: bool = False) -> EpisodeFrames:
    """Read ``n`` image snapshots spread evenly over all episodes, resized to ``image_size``.

    Only the chosen snapshots are decoded, so sampling from long episodes stays cheap.

    Args:
        episodes: episode folders or LTM files.
        n: frames wanted; all of them if the episodes hold fewer.
        image_size: side the frames are resized to (area interpolation).
        entity: the image entity (text form of its MemoryID).
        field: the field of that entity holding an image of a kind the encoder takes
            (colour, grey or depth; every snapshot the same kind, see
            :data:`robolethe.encoders.wae.PIXEL_KINDS`).
        progress: show a tqdm bar while reading.

    Returns:
        The :class:`EpisodeFrames`.

    Raises:
        EncoderError: a missing episode, a file that is not an LTM, no such entity or field,
            no images at all, or a field that is not an image of a known kind.
    """
    from robolethe.store import open_ltm  # the store is only needed when reading episodes

    if n < 1:
        raise EncoderError(f"need at least one frame, asked for {n}")
    paths = [episode_ltm(p) for p in episodes]
    if not paths:
        raise EncoderError("no episodes given")
    times: list[np.ndarray] = []
    for p in paths:
        try:
            with open_ltm(p) as ltm:
                if not any(str(e) == entity for e in ltm.entities()):
                    raise EncoderError(f"{p} has no image entity {entity}")
                times.append(ltm.times(entity))
        except RoboletheError as err:
            if isinstance(err, EncoderError):
                raise
            raise EncoderError(f"cannot read episode {p}: {err}") from err
    counts = np.array([len(t) for t in times])
    available = int(counts.sum())
    if available == 0:
        raise EncoderError(f"the episodes hold no {entity} snapshots")
    take = min(n, available)
    # Even spacing over the concatenated timelines: deterministic, and covers every episode
    # in proportion to its length.
    picks = np.unique(np.linspace(0, available - 1, take).round().astype(np.int64))
    starts = np.concatenate([[0], np.cumsum(counts)])
    ep_of = np.searchsorted(starts, picks, side="right") - 1
    images: np.ndarray | None = None
    kind = "rgb8"
    chosen_t = np.empty(len(picks), np.int64)
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=len(picks), desc="read frames", unit="frame", dynamic_ncols=True)
    try:
        k = 0
        for e, p in enumerate(paths):
            local = picks[ep_of == e] - starts[e]
            if not len(local):
                continue
            with open_ltm(p) as ltm:
                for t in times[e][local]:
                    snap = ltm.at_or_after(entity, int(t), with_data=True)
                    if snap is None or snap.fields is None or field not in snap.fields:
                        raise EncoderError(f"{p}: snapshot {entity}@{t} has no field {field!r}")
                    img = snap[field]
                    if images is None:  # the first frame fixes the kind (an entity keeps it)
                        got = frame_kind(img)
                        if got is None:
                            _check_frame(img, f"{p}: {entity} field {field!r}")
                        kind = str(got)
                        channels, dtype, _ = PIXEL_KINDS[kind]
                        _check_memory(len(picks), image_size, channels * np.dtype(dtype).itemsize)
                        images = np.empty((len(picks), image_size, image_size, channels), dtype)
                    frame = _check_frame(img, f"{p}: {entity}@{t} field {field!r}", kind)
                    resize_batch([frame], image_size, out=images[k:k + 1])
                    chosen_t[k] = snap.time_ns
                    k += 1
                    if bar is not None:
                        bar.update(1)
    except RoboletheError as err:
        if isinstance(err, EncoderError):
            raise
        raise EncoderError(f"cannot read episode frames: {err}") from err
    finally:
        if bar is not None:
            bar.close()
    assert images is not None  # picks is never empty
    return EpisodeFrames(images, ep_of.astype(np.int64), chosen_t, available, kind)


def _check_memory(n: int, image_size: int, pixel_bytes: int = 3) -> None:
    """Refuse a frame array larger than the memory available now (before allocating it).

    Raises:
        EncoderError: ``n`` frames of ``image_size``² pixels of ``pixel_bytes`` do not fit.
    """
    import psutil

    need = n * image_size * image_size * pixel_bytes
    free = psutil.virtual_memory().available
    if need > free:
        raise EncoderError(f"{n} frames at {image_size}×{image_size} need {need / 2**30:.1f} GiB "
                           f"of memory, {free / 2**30:.1f} GiB are available: use a smaller "
                           "image size or fewer frames")


def split_holdout(n: int, val_fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """Split ``n`` time-ordered frames into training and validation indices.

    Every ``k``-th frame (``k ≈ 1/val_fraction``, starting mid-stride) is held out, so the
    validation frames lie between training frames in time, like the unsampled frames of an
    episode that the trained encoder will later encode.

    Args:
        n: number of frames.
        val_fraction: share held out, in [0, 0.5].

    Returns:
        ``(train_idx, val_idx)``, both ascending int64 arrays.

    Raises:
        EncoderError: ``val_fraction`` out of range, or fewer than 2 training frames remain.
    """
    if not 0 <= val_fraction <= 0.5:
        raise EncoderError(f"val_fraction must be in [0, 0.5], got {val_fraction}")
    idx = np.arange(n, dtype=np.int64)
    if val_fraction == 0 or n < 3:
        val = np.empty(0, np.int64)
    else:
        k = max(2, round(1 / val_fraction))
        val = idx[k // 2::k]
    train = np.setdiff1d(idx, val)
    if len(train) < 2:
        raise EncoderError(f"too few frames to train on: {len(train)} (need at least 2)")
    return train, val


def train_on_episodes(episodes: Sequence[str | os.PathLike[str]], config: WAEConfig,
                      val_fraction: float = 0.1, entity: str | None = None,
                      field: str | None = None, progress: bool = False,
                      num_threads: int | None = None) -> TrainedEncoder:
    """Train a WAE on frames sampled from episodes (what ``robolethe train-encoder`` runs).

    ``config.max_frames`` frames are trained on; ``val_fraction`` more are held out between
    them and their reconstruction PSNR at ``image_size`` goes to ``train_info["val_psnr"]``.

    Args:
        episodes: episode folders or LTM files.
        config: the :class:`WAEConfig`.
        val_fraction: share of sampled frames held out for validation, in [0, 0.5].
        entity: the image entity; ``None``: the one image entity of the episodes
            (:func:`find_image_entity`).
        field: its image field; ``None``: the entity's one image field.
        progress: show progress bars.
        num_threads: training threads (default: all cores this process may use); the
            content hash is reproducible for a given thread count.

    Returns:
        The trained :class:`TrainedEncoder`; ``train_info`` also records the episodes,
        the entity and field, and how many frames were available.

    Raises:
        EncoderError: bad episodes, no images, no or several image entities (without
            ``entity``), bad sizes or bad parameters.
    """
    if not 0 <= val_fraction <= 0.5:
        raise EncoderError(f"val_fraction must be in [0, 0.5], got {val_fraction}")
    entity, field = find_image_entity(episodes, entity, field)
    wanted = math.ceil(config.max_frames / (1 - val_fraction))
    frames = sample_episode_frames(episodes, wanted, config.image_size, entity, field, progress)
    train_idx, val_idx = split_holdout(len(frames.images), val_fraction)
    model = train_wae(frames.images[train_idx], config, progress=progress,
                      val_images=frames.images[val_idx] if len(val_idx) else None,
                      num_threads=num_threads)
    model.train_info.update({
        "episodes": [str(episode_ltm(p)) for p in episodes],
        "entity": entity,
        "field": field,
        "frames_available": frames.available,
    })
    return model
