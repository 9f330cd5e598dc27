"""How long an object's last sighting lasts, from an episode's ground truth.

The evaluation asks, per object, where the robot last saw it. A forgetting policy that keeps
every k-th frame answers as well as any other when every last sighting lasts seconds: some
kept frame always falls inside it. This module measures that property of an episode: per
object, the final contiguous run of frames in which the object is visible (by the renderer's
segmentation mask, ``visible_pixels`` in ``ground_truth.npz``), ending at the episode's end
or at any chosen time, and a summary over the objects.

A run is a maximal stretch of consecutive frames that each show at least ``min_pixels``
pixels of the object; ``max_gap`` lets a run bridge that many invisible frames in a row (a
hand passing in front, say). Its duration is its frame count times the frame period, so one
frame at 30 Hz lasts 1/30 s.

Run as a script to print the numbers for episodes::

    python -m robolethe.sim.sightings data/episodes/ep1 [more episodes] [--before 300]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from robolethe.episode import EpisodeError
from robolethe.sim.errors import SimError

NS = 1_000_000_000
#: The summary's "short" threshold, seconds.
SHORT_S = 0.5


@dataclass(frozen=True)
class LastSighting:
    """One object's last sighting before a time.

    Attributes:
        name: the object.
        frames: length of the final run of visible frames (0: never seen by then).
        seconds: ``frames`` times the frame period, seconds.
        first_ns: time of the run's first frame (None if never seen).
        last_ns: time of the run's last frame (None if never seen).
    """

    name: str
    frames: int
    seconds: float
    first_ns: int | None
    last_ns: int | None

    @property
    def seen(self) -> bool:
        return self.frames > 0


@dataclass(frozen=True)
class SightingSummary:
    """Last-sighting durations over an episode's objects (only objects seen at all).

    Attributes:
        objects: objects in the episode.
        seen: objects seen at least once by the chosen time.
        median_s: median last-sighting duration, seconds (nan if none seen).
        p10_s: 10th percentile, seconds.
        p90_s: 90th percentile, seconds.
        mean_s: mean, seconds.
        short_s: the threshold of ``share_short``, seconds.
        share_short: share of the seen objects whose last sighting lasts under ``short_s``.
        median_frames: median last-sighting length, frames.
    """

    objects: int
    seen: int
    median_s: float
    p10_s: float
    p90_s: float
    mean_s: float
    short_s: float
    share_short: float
    median_frames: float

    def to_json(self) -> dict[str, Any]:
        return {k: (None if isinstance(v, float) and math.isnan(v) else
                    round(v, 4) if isinstance(v, float) else v)
                for k, v in asdict(self).items()}


def frame_period_ns(frame_times_ns: np.ndarray) -> int:
    """The frame period (median spacing of the frame times), nanoseconds.

    Raises:
        SimError: fewer than two frames, or times not increasing.
    """
    times = np.asarray(frame_times_ns, dtype=np.int64)
    if times.ndim != 1 or len(times) < 2:
        raise SimError("need at least two frame times to know the frame period")
    steps = np.diff(times)
    if (steps <= 0).any():
        raise SimError("frame times must be strictly increasing")
    return int(np.median(steps))


def _bridge_gaps(visible: np.ndarray, max_gap: int) -> np.ndarray:
    """``visible`` [F] with invisible stretches of at most ``max_gap`` frames between two
    visible frames filled in."""
    if max_gap <= 0 or not visible.any():
        return visible
    out = visible.copy()
    idx = np.flatnonzero(visible)
    gaps = np.diff(idx) - 1
    for a, g in zip(idx[:-1], gaps, strict=True):
        if 0 < g <= max_gap:
            out[a + 1:a + 1 + g] = True
    return out


def last_sightings(visible_pixels: np.ndarray, frame_times_ns: np.ndarray,
                   names: Sequence[str], before_ns: int | None = None, min_pixels: int = 1,
                   max_gap: int = 0) -> list[LastSighting]:
    """Per object, the final run of visible frames at or before ``before_ns``.

    A run still going on at ``before_ns`` is cut there: only frames up to that time count.

    Args:
        visible_pixels: [F, N] visible pixels per frame and object (``ground_truth.npz``).
        frame_times_ns: [F] frame times, nanoseconds, increasing.
        names: the N object names.
        before_ns: only frames at or before this time, nanoseconds (None: the whole episode).
        min_pixels: a frame shows an object when it has at least this many of its pixels.
        max_gap: a run may bridge up to this many invisible frames in a row.

    Returns:
        One :class:`LastSighting` per object, in ``names`` order.

    Raises:
        SimError: shapes that do not match, ``min_pixels`` < 1 or ``max_gap`` < 0.
    """
    pixels = np.asarray(visible_pixels)
    times = np.asarray(frame_times_ns, dtype=np.int64)
    if pixels.ndim != 2 or pixels.shape != (len(times), len(names)):
        raise SimError(f"visible_pixels has shape {pixels.shape}; expected "
                       f"({len(times)} frames, {len(names)} objects)")
    if min_pixels < 1:
        raise SimError(f"min_pixels must be at least 1, got {min_pixels}")
    if max_gap < 0:
        raise SimError(f"max_gap must be non-negative, got {max_gap}")
    period = frame_period_ns(times)
    end = len(times) if before_ns is None else int(np.searchsorted(times, before_ns, "right"))
    out = []
    for k, name in enumerate(names):
        visible = _bridge_gaps(pixels[:end, k] >= min_pixels, max_gap)
        shown = np.flatnonzero(visible)
        if len(shown) == 0:
            out.append(LastSighting(str(name), 0, 0.0, None, None))
            continue
        last = int(shown[-1])
        hidden = np.flatnonzero(~visible[:last + 1])
        first = int(hidden[-1]) + 1 if len(hidden) else 0
        frames = last - first + 1
        out.append(LastSighting(str(name), frames, frames * period / NS, int(times[first]),
                                int(times[last])))
    return out


def summarize(sightings: Sequence[LastSighting], short_s: float = SHORT_S) -> SightingSummary:
    """Median, 10th/90th percentile and share under ``short_s`` (seconds) of the seen objects'
    last-sighting durations."""
    seen = [s for s in sightings if s.seen]
    seconds = np.array([s.seconds for s in seen], dtype=np.float64)
    frames = np.array([s.frames for s in seen], dtype=np.float64)
    if len(seen) == 0:
        nan = math.nan
        return SightingSummary(len(sightings), 0, nan, nan, nan, nan, short_s, nan, nan)
    return SightingSummary(
        objects=len(sightings), seen=len(seen),
        median_s=float(np.median(seconds)), p10_s=float(np.percentile(seconds, 10)),
        p90_s=float(np.percentile(seconds, 90)), mean_s=float(seconds.mean()),
        short_s=short_s, share_short=float((seconds < short_s).mean()),
        median_frames=float(np.median(frames)))


def seen_moves(visible_pixels: np.ndarray, object_poses: np.ndarray, names: Sequence[str],
               min_pixels: int = 1, min_distance_m: float = 0.5) -> dict[str, int]:
    """Per object, how often the camera sees it somewhere new: in a visible frame at least
    ``min_distance_m`` (metres) from where it was in the previous visible frame. That many
    times its last-seen place changed.

    Args:
        visible_pixels: [F, N] visible pixels per frame and object.
        object_poses: [F, N, 7] object poses (``ground_truth.npz``); only x, y, z are used.
        names: the N object names.
        min_pixels: a frame shows an object when it has at least this many of its pixels.
        min_distance_m: metres.

    Raises:
        SimError: shapes that do not match.
    """
    pixels = np.asarray(visible_pixels)
    poses = np.asarray(object_poses)
    if pixels.ndim != 2 or poses.shape[:2] != pixels.shape or pixels.shape[1] != len(names):
        raise SimError(f"visible_pixels {pixels.shape} and object_poses {poses.shape} do not "
                       f"match {len(names)} objects")
    out = {}
    for k, name in enumerate(names):
        seen = poses[pixels[:, k] >= min_pixels, k, :3]
        steps = np.linalg.norm(np.diff(seen, axis=0), axis=1)
        out[str(name)] = int((steps >= min_distance_m).sum())
    return out


def episode_last_sightings(episode_dir: str | Path, before_s: float | None = None,
                           min_pixels: int = 1, max_gap: int = 0) -> list[LastSighting]:
    """:func:`last_sightings` of an episode directory's ground truth.

    Args:
        episode_dir: a simulated episode.
        before_s: only frames at or before this time, seconds from the start (None: all).
        min_pixels: see :func:`last_sightings`.
        max_gap: see :func:`last_sightings`.

    Raises:
        SimError: no ground truth in the directory.
    """
    from robolethe.episode import load_ground_truth

    gt = load_ground_truth(episode_dir)
    before_ns = None if before_s is None else round(before_s * NS)
    return last_sightings(gt["visible_pixels"], gt["frame_times_ns"],
                          [str(n) for n in gt["object_names"]], before_ns, min_pixels, max_gap)


def main(argv: Sequence[str] | None = None) -> int:
    """Print each episode's last-sighting summary as one JSON line."""
    parser = argparse.ArgumentParser(prog="python -m robolethe.sim.sightings",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("episodes", nargs="+", help="episode directories")
    parser.add_argument("--before", type=float, default=None,
                        help="only frames up to this time, seconds")
    parser.add_argument("--min-pixels", type=int, default=1)
    parser.add_argument("--max-gap", type=int, default=0)
    parser.add_argument("--per-object", action="store_true",
                        help="also print each object's last sighting")
    args = parser.parse_args(argv)
    try:
        for episode in args.episodes:
            found = episode_last_sightings(episode, args.before, args.min_pixels, args.max_gap)
            from robolethe.episode import load_ground_truth

            gt = load_ground_truth(episode)
            end = len(gt["frame_times_ns"]) if args.before is None else int(np.searchsorted(
                gt["frame_times_ns"], round(args.before * NS), "right"))
            moves = seen_moves(gt["visible_pixels"][:end], gt["object_poses"][:end],
                               [s.name for s in found], args.min_pixels)
            counts = np.array(list(moves.values()))
            print(json.dumps({"episode": str(episode), **summarize(found).to_json(),
                              "seen_moves": int(counts.sum()),
                              "objects_seen_moved": int((counts > 0).sum()),
                              "objects_seen_moved_2plus": int((counts >= 2).sum()),
                              "most_seen_moves": int(counts.max(initial=0))}))
            if args.per_object:
                for s in found:
                    print(f"  {s.name:24s} {s.frames:5d} frames {s.seconds:7.3f} s"
                          + ("" if s.last_ns is None else f"  ends at {s.last_ns / NS:8.3f} s"))
    except (SimError, EpisodeError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
