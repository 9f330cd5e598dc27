"""Why an end-of-episode answer fails: each wrong "where did I last see X?" put in a category.

The paper's task asks once, at the end of the episode, where each object was last seen. The
reference answer is the detector's newest detection on the raw memory
(:mod:`robolethe.eval.localization`); the method answers from the frames it kept. When the
two disagree by more than the tolerance, the ground truth (``visible_pixels`` of
``ground_truth.npz``, as :mod:`robolethe.sim.sightings` reads it) says why. With ``r`` the
reference frame and ``[a, b]`` the run of consecutive frames around ``r`` in which the
object is visible (at least ``min_pixels`` pixels; the last sighting the reference answers
from), each failure is one of:

``false-reference``
    (iii) the reference is a single-frame detection (the detector finds the object in ``r``
    but in neither neighbour) and the ground truth shows nothing of the object in ``r``: the
    raw memory's answer is the detector's mistake, not the method's.
``false-reference-run``
    the same for a detection of several frames (other).
``glimpse``
    (i) no kept frame lies in ``[a, b]``: a sighting no stored frame covers.
``missed``
    (ii) kept frames lie in ``[a, b]``, but the detector finds the object in none of them.
``moved``
    (iv) a kept frame in ``[a, b]`` shows the object (the method answers from the last
    sighting) but the robot moved more than the tolerance between that frame and ``r``.
``pose``
    (other) the answer's frame is in ``[a, b]`` and within the tolerance of ``r``'s place,
    but the pose memory placed it elsewhere (the poses near that frame were forgotten).

Each failure also says how the method treated the run's frames: how many it ever stored
(the online stage), how many it still holds at the end, and of those it stored, how many
show the object to the detector and were evicted later (by a sleep): the eviction could have
saved those answers, the online stage could not have been overruled for the others.

:func:`diagnose` works on any lifetimes (:mod:`robolethe.eval.queries`), so it explains a
policy, uniform subsampling or reservoir sampling alike; ``experiments/end_answers.py`` runs
it on episodes and prints :func:`summary_lines`.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from robolethe.eval import queries as Q

__all__ = ["CATEGORIES", "EndDiagnosis", "EndFailure", "diagnose", "summary_lines"]

_NS_PER_S: Final[int] = 1_000_000_000

#: Category → what it means, in the order reports list them.
CATEGORIES: Final[dict[str, str]] = {
    "glimpse": "(i) no kept frame covers the last sighting",
    "missed": "(ii) kept frames cover it; the detector misses the object in all of them",
    "false-reference": "(iii) the reference is a single-frame detection ground truth calls "
                       "wrong",
    "moved": "(iv) covered and detected, but the robot moved beyond the tolerance between "
             "the kept frame and the reference frame",
    "false-reference-run": "other: the reference is a detection of several frames ground "
                           "truth calls wrong",
    "pose": "other: the kept frame is near the reference's place; the pose memory lacks "
            "the poses near it",
}


@dataclass(frozen=True)
class EndFailure:
    """One object the method answers wrongly (or not at all) at the end of the episode.

    Attributes:
        obj: the object.
        outcome: ``"incorrect"`` (answered, too far) or ``"not found"``.
        category: a key of :data:`CATEGORIES`.
        reference_s: the reference frame's time, seconds from the episode's start.
        answer_s: the method's answer frame (``None``: not found).
        error_m: the answer's distance from the reference answer (``None``: not found).
        run_s: the last sighting ``[a, b]`` around the reference frame, seconds from the
            start (``None`` where the ground truth shows nothing in the reference frame).
        run_frames: its length in frames (0: none).
        stored: frames of the run the method ever stored.
        kept: ... it still holds at the end.
        evicted_showing: stored frames of the run in which the detector finds the object
            and which the method deleted later.
        evicted_correct: of those, the frames whose place (raw pose) is within the
            tolerance of the reference's: keeping any one of them would have kept the
            answer (given the poses).
        moved_m: the robot's displacement (raw poses) between the answer frame and the
            reference frame (``None``: not found).
    """

    obj: str
    outcome: str
    category: str
    reference_s: float
    answer_s: float | None
    error_m: float | None
    run_s: tuple[float, float] | None
    run_frames: int
    stored: int
    kept: int
    evicted_showing: int
    evicted_correct: int
    moved_m: float | None

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        return {k: round(v, 3) if isinstance(v, float) else v for k, v in d.items()}


@dataclass
class EndDiagnosis:
    """All end-of-episode answers of one method on one episode.

    Attributes:
        episode: a name.
        asked: objects the raw memory has seen by the end (and holds a pose for).
        correct: of those, answered within the tolerance.
        failures: the others, explained.
    """

    episode: str
    asked: int
    correct: int
    failures: list[EndFailure] = field(default_factory=list)

    def counts(self) -> dict[str, int]:
        """Failures per category (every category, in :data:`CATEGORIES` order)."""
        got = Counter(f.category for f in self.failures)
        return {c: got.get(c, 0) for c in CATEGORIES}

    def to_json(self) -> dict[str, Any]:
        return {"episode": self.episode, "asked": self.asked, "correct": self.correct,
                "counts": self.counts(), "failures": [f.to_json() for f in self.failures]}


def _run_around(visible: NDArray[np.bool_], r: int) -> tuple[int, int] | None:
    """The maximal run of ``True`` containing index ``r`` (``None`` if ``visible[r]`` is
    false)."""
    if not visible[r]:
        return None
    hidden_before = np.flatnonzero(~visible[:r])
    hidden_after = np.flatnonzero(~visible[r + 1:])
    a = int(hidden_before[-1]) + 1 if hidden_before.size else 0
    b = r + int(hidden_after[0]) if hidden_after.size else visible.size - 1
    return a, b


def _position(raw: Q.RawEpisode, frame_ns: int) -> NDArray[np.float64]:
    """The robot's raw (x, y) at a frame time: the newest pose at or before, else the first."""
    poses = raw.times[raw.pose_id]
    j = int(np.searchsorted(poses, frame_ns, side="right")) - 1
    return np.asarray(raw.pose_xy[max(j, 0)], np.float64)


def diagnose(life: Q.Lifetimes, raw: Q.RawEpisode, detections: Q.FrameDetections,
             visible_pixels: NDArray[Any], object_names: Sequence[str], *,
             tolerance_m: float = 0.5, min_pixels: int = 1,
             episode: str | None = None) -> EndDiagnosis:
    """Explain every wrong end-of-episode where-last-seen answer of ``life``.

    The answers are :func:`~robolethe.eval.queries.evaluate`'s at the episode's last query
    time (the end), so the correct count equals its last ``per_query`` row.

    Args:
        life: the method's lifetimes on ``raw``.
        raw: the episode.
        detections: the detector on every raw frame.
        visible_pixels: ``(n_frames, n_objects)`` ground-truth visible pixels, frames as
            ``detections.times``, objects as ``object_names``.
        object_names: the columns of ``visible_pixels``.
        tolerance_m: where-last-seen's tolerance.
        min_pixels: a frame shows an object (ground truth) with at least this many pixels.

    Raises:
        ValueError: ground truth of another shape or lacking a detected object.
    """
    frames = raw.times[raw.vision_id]
    pixels = np.asarray(visible_pixels)
    if pixels.shape != (frames.size, len(object_names)):
        raise ValueError(f"visible_pixels is {pixels.shape}; expected ({frames.size} frames, "
                         f"{len(object_names)} objects)")
    column = {str(n): i for i, n in enumerate(object_names)}
    missing = [o for o in detections.objects if o not in column]
    if missing:
        raise ValueError(f"the ground truth lacks the detected objects {missing}")
    # Only the end: one query time.
    every = (raw.end_ns - raw.start_ns) / _NS_PER_S + 1.0
    result = Q.evaluate(life, raw, detections, every_s=every, tolerance_m=tolerance_m,
                        episode=episode)
    where = result.where
    end_ns = int(result.query_times_ns[-1])
    found = detections.found
    # The reference: the newest raw frame showing each object; asked where one exists (and
    # a pose: evaluate's order is the objects' order).
    has_pose = raw.times[raw.pose_id].size > 0 and int(raw.times[raw.pose_id][0]) <= end_ns
    ref_of = [int(np.flatnonzero(found[:, k])[-1]) if found[:, k].any() and has_pose else -1
              for k in range(found.shape[1])]
    asked = [k for k, r in enumerate(ref_of) if r >= 0]
    if len(asked) != where.queries:
        raise ValueError("the end-of-episode queries differ from evaluate()'s")
    vision = life.entities[raw.vision_id]
    kept = vision.kept
    stored = vision.stored
    evicted = stored & ~kept
    errors = iter(where.errors_m.tolist())
    out = EndDiagnosis(result.episode, where.queries, where.correct)
    for k, outcome in zip(asked, where.outcomes.tolist(), strict=True):
        err = next(errors) if outcome != 2 else None
        if outcome == 0:
            continue
        r = ref_of[k]
        shows = found[:, k]
        answer = np.flatnonzero(kept & shows)
        f = int(answer[-1]) if answer.size else None
        visible = pixels[:, column[detections.objects[k]]] >= min_pixels
        run = _run_around(visible, r)
        moved = None if f is None else float(np.hypot(
            *(_position(raw, int(frames[f])) - _position(raw, int(frames[r])))))
        if run is None:
            a = b = r
            isolated = not ((r > 0 and shows[r - 1]) or (r + 1 < shows.size and shows[r + 1]))
            category = "false-reference" if isolated else "false-reference-run"
        else:
            a, b = run
            # f is the kept frame that shows the object, also where the memory lacks any
            # pose to place it (not found): the frame decides the category.
            if f is not None and a <= f <= b:
                category = "moved" if moved is not None and moved > tolerance_m else "pose"
            elif kept[a:b + 1].any():
                category = "missed"
            else:
                category = "glimpse"
        start = raw.start_ns
        lost = np.flatnonzero((evicted & shows)[a:b + 1]) + a
        ref_xy = _position(raw, int(frames[r]))
        near = sum(float(np.hypot(*(_position(raw, int(frames[i])) - ref_xy))) <= tolerance_m
                   for i in lost.tolist())
        out.failures.append(EndFailure(
            obj=detections.objects[k], outcome="incorrect" if outcome == 1 else "not found",
            category=category, reference_s=(int(frames[r]) - start) / _NS_PER_S,
            answer_s=None if f is None or outcome == 2 else (int(frames[f]) - start) / _NS_PER_S,
            error_m=err,
            run_s=None if run is None else ((int(frames[a]) - start) / _NS_PER_S,
                                            (int(frames[b]) - start) / _NS_PER_S),
            run_frames=0 if run is None else b - a + 1,
            stored=int(stored[a:b + 1].sum()), kept=int(kept[a:b + 1].sum()),
            evicted_showing=int(lost.size), evicted_correct=int(near), moved_m=moved))
    return out


def summary_lines(diagnoses: Sequence[EndDiagnosis],
                  labels: Mapping[str, str] = CATEGORIES) -> list[str]:
    """A Markdown table: per episode, the answers kept and the failures per category."""
    head = "| episode | correct | " + " | ".join(labels) + " |"
    lines = [head, "|" + "---|" * (2 + len(labels))]
    total: Counter[str] = Counter()
    asked = correct = 0
    for d in diagnoses:
        c = d.counts()
        total.update(c)
        asked += d.asked
        correct += d.correct
        lines.append(f"| {d.episode} | {d.correct}/{d.asked} | "
                     + " | ".join(str(c[k]) for k in labels) + " |")
    if len(diagnoses) > 1:
        lines.append(f"| all | {correct}/{asked} | "
                     + " | ".join(str(total[k]) for k in labels) + " |")
    return lines
