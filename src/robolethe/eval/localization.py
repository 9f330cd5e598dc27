"""The task that proves the memory works: where did I last see object X? (Section IV)

For each object, search the vision timeline backward from the newest snapshot until the
detector finds the object; then ask the robot-state memory where the robot was at that time.
The answer is the robot's global position then. Scoring compares it with the answer from the
same episode with no forgetting: correct (within ``tolerance_m``), incorrect (found, farther),
not found.
"""

from __future__ import annotations

import hashlib
import itertools
from collections.abc import Callable, Iterable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robolethe.episode import POSE_ID, VISION_ID
from robolethe.timeline import Timeline

Detect = Callable[[np.ndarray], Iterable[str]]


@dataclass(frozen=True)
class Sighting:
    """Where the robot was when it last saw an object.

    Attributes:
        time_ns: time of the frame the detector found the object in.
        position: robot's global (x, y) then, or ``None`` if robot state had nothing.
        reconstructed: the frame was decoded from a latent, not the recorded image.
    """

    time_ns: int
    position: tuple[float, float] | None
    reconstructed: bool = False


@dataclass
class SearchStats:
    frames_searched: int = 0
    frames_detected: int = 0
    cache_hits: int = 0


class DetectionCache:
    """Detections per recorded frame, reused across policies of one episode.

    Safe because forgetting never alters a kept raw frame: the store is lossless, so a kept
    frame has exactly the recorded bytes and a deterministic detector returns the same
    objects. The key includes a digest of the pixels, so a frame that differs in any byte
    (a reconstruction, another episode) never hits. Reconstructed frames are never cached.
    """

    def __init__(self) -> None:
        self._hits: dict[tuple[int, bytes], frozenset[str]] = {}

    @staticmethod
    def key(time_ns: int, image: np.ndarray) -> tuple[int, bytes]:
        digest = hashlib.blake2b(np.ascontiguousarray(image).data, digest_size=16).digest()
        return time_ns, digest

    def get(self, time_ns: int, image: np.ndarray) -> frozenset[str] | None:
        return self._hits.get(self.key(time_ns, image))

    def put(self, time_ns: int, image: np.ndarray, found: Iterable[str]) -> frozenset[str]:
        value = frozenset(found)
        self._hits[self.key(time_ns, image)] = value
        return value

    def __len__(self) -> int:
        return len(self._hits)


def robot_position(memory: Timeline, time_ns: int, pose_id: str = POSE_ID,
                   field_name: str = "pose") -> tuple[float, float] | None:
    """The robot's (x, y) at ``time_ns``: the newest state at or before it, else the first after."""
    snap = memory.at_or_before(pose_id, time_ns)
    if snap is None:
        snap = memory.at_or_after(pose_id, time_ns)
    if snap is None:
        return None
    pose = np.asarray(snap[field_name], dtype=np.float64)
    return float(pose[0]), float(pose[1])


def last_seen(memory: Timeline, detect: Detect, objects: Iterable[str],
              vision_id: str = VISION_ID, pose_id: str = POSE_ID, image_field: str = "image",
              cache: DetectionCache | None = None, stats: SearchStats | None = None,
              workers: int = 1) -> dict[str, Sighting | None]:
    """For each object, the robot's position at the newest frame showing it.

    One backward pass serves every object: it stops once all have been found.

    Args:
        memory: where to search (WM + LTM, or an LTM).
        detect: image → names of the objects found in it; with ``workers`` > 1 it is called
            from several threads at once (the pixel detector is safe so).
        objects: the names to look for.
        cache: optional :class:`DetectionCache` (raw frames only).
        stats: optional counters, filled in.
        workers: detect this many frames at once on a thread pool (OpenCV and NumPy release
            the GIL, so the detections really run in parallel). The answers, the counters
            and the cache are those of one thread; only up to ``4 × workers`` frames beyond
            the one that ends the search may be detected in vain.

    Returns:
        name → :class:`Sighting`, or ``None`` if no stored frame shows the object.
    """
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    wanted = set(objects)
    found_at: dict[str, tuple[int, bool]] = {}
    stats = stats if stats is not None else SearchStats()
    frames = memory.iter_backward(vision_id, with_data=True)
    pool = ThreadPoolExecutor(workers, thread_name_prefix="robolethe-detect") if workers > 1 \
        else None
    try:
        while wanted:
            chunk = list(itertools.islice(frames, 4 * workers))
            if not chunk:
                break
            images = [snap[image_field] for snap in chunk]
            rebuilt = [image_field in snap.reconstructed for snap in chunk]
            cached = [None if (cache is None or r) else cache.get(s.time_ns, image)
                      for s, image, r in zip(chunk, images, rebuilt, strict=True)]
            todo = [image for image, hits in zip(images, cached, strict=True) if hits is None]
            detected = iter(pool.map(detect, todo) if pool is not None and len(todo) > 1
                            else map(detect, todo))
            for snap, image, was_rebuilt, hits in zip(chunk, images, rebuilt, cached,
                                                      strict=True):
                if not wanted:
                    break
                stats.frames_searched += 1
                if hits is None:
                    hits = frozenset(next(detected))
                    stats.frames_detected += 1
                    if cache is not None and not was_rebuilt:
                        cache.put(snap.time_ns, image, hits)
                else:
                    stats.cache_hits += 1
                for name in hits & wanted:
                    found_at[name] = (snap.time_ns, was_rebuilt)
                wanted -= hits
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    out: dict[str, Sighting | None] = {name: None for name in wanted}
    for name, (t, was_rebuilt) in found_at.items():
        out[name] = Sighting(t, robot_position(memory, t, pose_id), was_rebuilt)
    return out


@dataclass
class Score:
    """Fig. 4's three classes, over the objects the no-forgetting reference found."""

    correct: int = 0
    incorrect: int = 0
    not_found: int = 0
    per_object: dict[str, str] = field(default_factory=dict)
    errors_m: dict[str, float] = field(default_factory=dict)
    #: objects the reference itself never saw (left out of the score)
    unseen_in_reference: list[str] = field(default_factory=list)

    @property
    def total(self) -> int:
        return self.correct + self.incorrect + self.not_found

    @property
    def accuracy(self) -> float:
        return self.correct / self.total if self.total else float("nan")

    @property
    def all_correct(self) -> bool:
        return self.total > 0 and self.correct == self.total

    def to_json(self) -> dict[str, Any]:
        return {"correct": self.correct, "incorrect": self.incorrect,
                "not_found": self.not_found, "total": self.total, "accuracy": self.accuracy,
                "per_object": self.per_object, "errors_m": self.errors_m,
                "unseen_in_reference": self.unseen_in_reference}


def score(answers: Mapping[str, Sighting | None], reference: Mapping[str, Sighting | None],
          tolerance_m: float = 0.5) -> Score:
    """Score ``answers`` against the no-forgetting ``reference`` (same episode)."""
    result = Score()
    for name in sorted(reference):
        ref = reference[name]
        if ref is None or ref.position is None:
            result.unseen_in_reference.append(name)
            continue
        got = answers.get(name)
        if got is None or got.position is None:
            result.not_found += 1
            result.per_object[name] = "not_found"
            continue
        err = float(np.hypot(got.position[0] - ref.position[0], got.position[1] - ref.position[1]))
        result.errors_m[name] = err
        if err <= tolerance_m:
            result.correct += 1
            result.per_object[name] = "correct"
        else:
            result.incorrect += 1
            result.per_object[name] = "incorrect"
    return result
