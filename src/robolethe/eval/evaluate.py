"""One policy on one recorded episode, beside uniform and reservoir sampling at its bytes.

``robolethe evaluate EPISODE --policy P`` is what a user runs to judge a policy:

1. the raw episode is read (:func:`~robolethe.eval.queries.load_raw`) and the pixel
   detector of its objects runs on every raw frame (cached in the episode folder);
2. the episode is replayed through the policy's online stage into a fresh
   :class:`~robolethe.Memory` and, if the policy has offline steps, slept every
   ``sleep_every_s`` seconds of episode time and once at its end
   (:func:`~robolethe.eval.queries.policy_lifetimes`);
3. the three queries over time are asked of what the memory held at each query time
   (:func:`~robolethe.eval.queries.evaluate`);
4. the same queries are asked of the two baselines at **the same stored bytes, entity by
   entity**: each entity's byte share is the policy's (its kept stored bytes over the raw
   LTM's), and uniform subsampling (:func:`~robolethe.eval.queries.uniform_lifetimes`) and
   entity-balanced reservoir sampling (:func:`~robolethe.eval.queries.reservoir_lifetimes`,
   ``reservoir_draws`` seeds) keep that share of the entity's snapshots. Their bytes are
   estimated with the raw mean bytes per snapshot, so they match the policy's within one
   snapshot per entity.

Every where-last-seen query is the same (time, object) pair for all three methods (which
pairs are asked depends on the raw episode only), so the comparison is also paired: how many
queries the policy answered and a baseline did not, and the reverse.

:func:`run_evaluation` does the work and returns an :class:`Evaluation`;
:mod:`robolethe.eval.evaluate_report` writes its report.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, Literal

import numpy as np
from numpy.typing import NDArray

from robolethe.episode import EPISODE_JSON, RAW_LTM
from robolethe.errors import RoboletheError
from robolethe.eval import queries as Q
from robolethe.policy import Policy

__all__ = [
    "DEFAULT_EVERY_S",
    "DEFAULT_SLEEP_EVERY_S",
    "EVERY_RANGE_S",
    "RESERVOIR_DRAWS",
    "SLEEP_EVERY_RANGE_S",
    "Evaluation",
    "Failure",
    "Measure",
    "asked_pairs",
    "byte_shares",
    "check_recording",
    "needs_encoder",
    "run_evaluation",
]

#: Seconds between query times (finer than the experiment's 10 s: one episode, cheap).
DEFAULT_EVERY_S: Final[float] = 2.0
#: Episode seconds between sleeps of a policy with offline steps.
DEFAULT_SLEEP_EVERY_S: Final[float] = 60.0
#: Allowed ``every_s``: finer than 0.1 s asks a query per few frames (slow, no more to learn).
EVERY_RANGE_S: Final[tuple[float, float]] = (0.1, 86_400.0)
#: Allowed ``sleep_every_s``: each sleep is a full offline pass over the memory.
SLEEP_EVERY_RANGE_S: Final[tuple[float, float]] = (1.0, 86_400.0)
#: Reservoir sampling is random: this many seeds are drawn.
RESERVOIR_DRAWS: Final[int] = 5

_NS_PER_S: Final[int] = 1_000_000_000

_NOT_AN_EPISODE = ("evaluate scores a policy against the raw recording of an episode of "
                   "`robolethe simulate`, whose episode.json names the objects the detector "
                   "looks for; an LTM recorded elsewhere carries no such models and no "
                   "ground truth to score against (record one with `robolethe simulate`)")


def check_recording(path: str | os.PathLike[str]) -> Path:
    """Refuse anything but a whole episode folder of ``robolethe simulate``, cheaply.

    Returns:
        The folder.

    Raises:
        RoboletheError: one line naming the path, what is wrong and why only episodes do.
    """
    from robolethe.eval.experiment import check_episode

    folder = Path(path)
    if not folder.exists():
        raise RoboletheError(f"{folder}: no such episode folder; {_NOT_AN_EPISODE}")
    if not folder.is_dir():
        kind = "an LTM file" if folder.suffix == ".ltm" else "a file"
        raise RoboletheError(f"{folder} is {kind}, not an episode folder: {_NOT_AN_EPISODE}")
    try:
        check_episode(folder)
    except RoboletheError as err:
        raise RoboletheError(f"{err} — {_NOT_AN_EPISODE}") from err
    try:
        meta = json.loads((folder / EPISODE_JSON).read_text())
        objects = meta["objects"]
        if not isinstance(objects, list) or not objects:
            raise ValueError("no objects")
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise RoboletheError(f"{folder}: {EPISODE_JSON} names no objects for the detector "
                             f"({err}); {_NOT_AN_EPISODE}") from err
    return folder


def needs_encoder(policy: Policy) -> bool:
    """Whether a sleep of ``policy`` encodes images (and so needs a trained encoder)."""
    return any(r.offline.encoding is not None for r in policy.rules)


def byte_shares(result: Q.QueryResult) -> dict[str, float]:
    """Per entity, the policy's kept stored bytes over the raw LTM's, in [0, 1]."""
    return {e: min(1.0, max(0.0, result.kept_bytes.get(e, 0) / n)) if n else 0.0
            for e, n in result.raw_bytes.items()}


def asked_pairs(raw: Q.RawEpisode, detections: Q.FrameDetections, queries: Q.Times
                ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.intp]]:
    """The where-last-seen queries :func:`~robolethe.eval.queries.evaluate` asks, in its
    (query time, object) order: query index, object index and the raw frame the raw memory
    answers from (its newest frame at or before the query that shows the object).

    A pair is asked when the raw memory has seen the object by then and holds a pose.
    """
    found = detections.found
    frames = raw.times[raw.vision_id]
    n_frames, n_obj = found.shape
    rows = np.arange(n_frames, dtype=np.intp)[:, None]
    last = np.maximum.accumulate(np.where(found, rows, -1), axis=0) if n_frames else \
        np.zeros((0, n_obj), np.intp)
    at = np.searchsorted(frames, queries, side="right") - 1
    ref = np.full((queries.size, n_obj), -1, np.intp)
    if n_frames:
        ref = np.where((at >= 0)[:, None], last[np.maximum(at, 0)], -1)
    poses = raw.times[raw.pose_id]
    has_pose = (queries >= poses[0]) if poses.size else np.zeros(queries.size, bool)
    asked = (ref >= 0) & has_pose[:, None]
    qi, oi = np.nonzero(asked)
    return qi.astype(np.intp), oi.astype(np.intp), ref[qi, oi].astype(np.intp)


@dataclass(frozen=True)
class Failure:
    """A where-last-seen query the policy did not answer correctly.

    Attributes:
        time_ns: the query time.
        obj: the object asked about.
        outcome: ``"incorrect"`` (answered, too far) or ``"not found"``.
        reference_ns: the raw frame the raw memory answered from.
        error_m: the answer's distance from the raw answer (``None`` if not found).
        answer_ns: the frame the policy's memory answered from (``None`` if not found).
            The same frame as ``reference_ns`` means the error is the pose memory's.
    """

    time_ns: int
    obj: str
    outcome: str
    reference_ns: int
    error_m: float | None
    answer_ns: int | None = None

    @property
    def cause(self) -> str:
        """``"not found"``, ``"older frame"`` (the policy's newest sighting is older than the
        raw memory's) or ``"pose"`` (the same frame, placed by a pose the memory lacked)."""
        if self.answer_ns is None:
            return "not found"
        return "pose" if self.answer_ns == self.reference_ns else "older frame"

    def to_json(self, start_ns: int) -> dict[str, Any]:
        return {"query_s": round((self.time_ns - start_ns) / _NS_PER_S, 3), "object": self.obj,
                "outcome": self.outcome,
                "raw_answer_frame_s": round((self.reference_ns - start_ns) / _NS_PER_S, 3),
                "answer_frame_s": None if self.answer_ns is None else
                round((self.answer_ns - start_ns) / _NS_PER_S, 3),
                "cause": self.cause,
                "error_m": None if self.error_m is None else round(self.error_m, 3)}


@dataclass(frozen=True)
class Measure:
    """One number of the comparison: the policy's, the baselines', who wins."""

    key: str
    label: str
    higher_is_better: bool
    policy: float
    uniform: float
    reservoir: tuple[float, ...]

    @property
    def reservoir_mean(self) -> float:
        vals = [v for v in self.reservoir if math.isfinite(v)]
        return float(np.mean(vals)) if vals else math.nan

    def verdict(self, other: float) -> str:
        """``better``, ``worse`` or ``same`` for the policy against ``other`` (``n/a`` if
        either is not a number)."""
        a, b = self.policy, other
        if not (math.isfinite(a) and math.isfinite(b)):
            return "n/a"
        if math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12):
            return "same"
        return "better" if (a > b) == self.higher_is_better else "worse"

    @property
    def draws_beaten(self) -> int:
        """Reservoir draws the policy is strictly better than."""
        return sum(self.verdict(v) == "better" for v in self.reservoir)

    def to_json(self) -> dict[str, Any]:
        def num(x: float) -> float | None:
            return x if math.isfinite(x) else None

        res = [v for v in self.reservoir if math.isfinite(v)]
        return {"key": self.key, "label": self.label,
                "higher_is_better": self.higher_is_better, "policy": num(self.policy),
                "uniform": num(self.uniform), "reservoir_mean": num(self.reservoir_mean),
                "reservoir_min": min(res) if res else None,
                "reservoir_max": max(res) if res else None,
                "reservoir_draws": [num(v) for v in self.reservoir],
                "vs_uniform": self.verdict(self.uniform),
                "vs_reservoir_mean": self.verdict(self.reservoir_mean),
                "reservoir_draws_beaten": self.draws_beaten}


View = Literal["live", "history"]


def _end_accuracy(r: Q.QueryResult) -> float:
    """Where-last-seen at the last query time (the episode's end): the paper's task."""
    pq = r.where.per_query
    return float(pq[-1, 1] / pq[-1, 0]) if pq.size and pq[-1, 0] else math.nan


#: The measures compared, with their direction. Each is read from the live view (the memory
#: as it was at each query time) or the history view (the final memory asked about every past
#: query time, :func:`~robolethe.eval.queries.history_lifetimes`).
_MEASURES: Final[tuple[tuple[str, str, bool, Callable[[Q.QueryResult], float], View], ...]] = (
    ("where", "where-last-seen accuracy (all query times)", True, lambda r: r.where.accuracy,
     "live"),
    ("where_end", "where-last-seen at the end (the paper's task)", True, _end_accuracy, "live"),
    ("scene_precision", "scene-at-t precision", True, lambda r: r.scene.precision, "live"),
    ("scene_recall", "scene-at-t recall", True, lambda r: r.scene.recall, "live"),
    ("pose_median_m", "pose-at-t median error (m)", False, lambda r: r.pose.median_m, "live"),
    ("pose_p95_m", "pose-at-t 95th-percentile error (m)", False, lambda r: r.pose.p95_m,
     "live"),
    ("pose_missing", "pose-at-t queries without a pose", False,
     lambda r: float(r.pose.missing), "live"),
    ("history_where", "history: where-last-seen at every past time, from the final memory",
     True, lambda r: r.where.accuracy, "history"),
    ("history_scene_recall", "history: scene-at-t recall", True, lambda r: r.scene.recall,
     "history"),
    ("history_pose_p95_m", "history: pose-at-t 95th-percentile error (m)", False,
     lambda r: r.pose.p95_m, "history"),
)


@dataclass
class Evaluation:
    """One policy on one episode, with both baselines at its bytes.

    Attributes:
        episode: the episode's name (its folder's).
        episode_dir: the folder.
        policy: the policy run.
        policy_source: what the user named (a preset or a TOML path).
        raw: the raw episode.
        detections: the detector's findings on every raw frame.
        lifetimes: the policy's (kept, deleted at a sleep, never stored).
        result: the policy's queries (the live view: the memory as it was at each time).
        uniform: uniform subsampling at the policy's byte share per entity.
        reservoirs: reservoir sampling at the same shares, one per seed ``0 .. n − 1``.
            Each result carries its history view (``.history``: the final memory asked
            about every past time).
        failures: the policy's where-last-seen queries that were not correct.
        settings: what was asked (every_s, sleep_every_s, tolerance_m, capacity, draws).
        timings: wall seconds per stage.
        encoder_hash: the encoder's content hash, if one was used.
        meta: the episode's seed, profile, duration and objects (from episode.json).
    """

    episode: str
    episode_dir: Path
    policy: Policy
    policy_source: str
    raw: Q.RawEpisode
    detections: Q.FrameDetections
    lifetimes: Q.Lifetimes
    result: Q.QueryResult
    uniform: Q.QueryResult
    reservoirs: list[Q.QueryResult]
    failures: list[Failure]
    settings: dict[str, Any]
    timings: dict[str, float] = field(default_factory=dict)
    encoder_hash: str | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def shares(self) -> dict[str, float]:
        """Per entity, the byte share both baselines were given."""
        return byte_shares(self.result)

    @property
    def size_bias(self) -> float:
        """The policy's stored bytes at the end over its kept snapshots at the raw mean bytes
        per snapshot: above 1 it keeps larger snapshots than the average (the estimated
        byte shares over time understate it), below 1 smaller ones (latents, say)."""
        est = sum(self.raw.mean_nbytes(e) * n for e, n in self.result.kept_snapshots.items())
        return sum(self.result.kept_bytes.values()) / est if est else math.nan

    @property
    def methods(self) -> dict[str, Q.QueryResult]:
        """The policy, uniform and the first reservoir draw, by role."""
        return {"policy": self.result, "uniform": self.uniform, "reservoir": self.reservoirs[0]}

    def measures(self) -> list[Measure]:
        """Every compared number, policy against uniform and the reservoir draws."""
        out = []
        for key, label, higher, f, view in _MEASURES:
            policy, uniform, draws = self.result, self.uniform, list(self.reservoirs)
            if view == "history":
                if policy.history is None or uniform.history is None or any(
                        r.history is None for r in draws):
                    continue
                policy, uniform = policy.history, uniform.history
                draws = [r.history for r in draws if r.history is not None]
            out.append(Measure(key, label, higher, f(policy), f(uniform),
                               tuple(f(r) for r in draws)))
        return out

    def paired(self, other: Q.QueryResult) -> dict[str, int]:
        """Where-last-seen query by query: correct for the policy only, for ``other`` only,
        for both, for neither (the same (time, object) pairs are asked of every method)."""
        a, b = self.result.where.outcomes == 0, other.where.outcomes == 0
        if a.shape != b.shape:
            raise ValueError("the methods were asked different where-last-seen queries")
        return {"policy_only": int((a & ~b).sum()), "baseline_only": int((~a & b).sum()),
                "both": int((a & b).sum()), "neither": int((~a & ~b).sum())}

    def to_json(self) -> dict[str, Any]:
        """Every number of the report."""
        raw = self.raw
        start = raw.start_ns
        lt = self.lifetimes
        entities: dict[str, Any] = {}
        for eid, life in lt.entities.items():
            n = int(life.times.size)
            entities[eid] = {
                "raw_snapshots": n, "raw_bytes": raw.nbytes[eid],
                "kept_snapshots": int(life.kept.sum()),
                "never_stored": int((~life.stored).sum()),
                "deleted_at_a_sleep": int((life.stored & (life.died != Q.NEVER)).sum()),
                "kept_bytes": self.result.kept_bytes.get(eid, 0),
                "baseline_share_bytes": self.shares[eid],
                "uniform_kept_snapshots": self.uniform.kept_snapshots.get(eid, 0),
                "uniform_kept_bytes": self.uniform.kept_bytes.get(eid, 0),
                "reservoir_kept_snapshots": self.reservoirs[0].kept_snapshots.get(eid, 0),
                "reservoir_kept_bytes": self.reservoirs[0].kept_bytes.get(eid, 0),
                "mean_raw_bytes_per_snapshot": raw.mean_nbytes(eid)}
        return {
            "episode": {"name": self.episode, "dir": str(self.episode_dir),
                        "duration_s": (raw.end_ns - raw.start_ns) / _NS_PER_S,
                        "objects": len(self.detections.objects),
                        "objects_seen": int(self.detections.found.any(axis=0).sum()),
                        "raw_snapshots": raw.n_snapshots, "raw_bytes": raw.total_nbytes,
                        **self.meta},
            "policy": {"name": self.policy.name, "source": self.policy_source,
                       "description": self.policy.description,
                       "describe": self.policy.describe().splitlines(),
                       "toml": self.policy.text,
                       "has_online": self.policy.has_online,
                       "has_offline": self.policy.has_offline,
                       "encoder": self.encoder_hash},
            "settings": dict(self.settings),
            "sleeps_s": [round((t - start) / _NS_PER_S, 3) for t in lt.sleeps_ns],
            "online_s": lt.online_s, "offline_s": lt.offline_s,
            "entities": entities,
            "results": {"policy": self.result.to_json(), "uniform": self.uniform.to_json(),
                        "reservoir": [r.to_json() for r in self.reservoirs]},
            "comparison": [m.to_json() for m in self.measures()],
            "policy_size_bias": self.size_bias,
            "paired_where": {"uniform": self.paired(self.uniform),
                             "reservoir": [self.paired(r) for r in self.reservoirs]},
            "failures": [f.to_json(start) for f in self.failures],
            "timings_s": {k: round(v, 3) for k, v in self.timings.items()},
        }


def _answer_frame(life: Q.Lifetimes, raw: Q.RawEpisode, detections: Q.FrameDetections,
                  t_ns: int, k: int) -> int | None:
    """The newest frame the memory holds at ``t_ns`` that shows object ``k`` (its time)."""
    vision = life.entities[raw.vision_id]
    shows = detections.found[:, k].copy()
    rebuilt = life.rebuilt
    if rebuilt is not None:
        as_rebuilt = rebuilt.since <= t_ns
        shows[as_rebuilt] = rebuilt.found[as_rebuilt, k]
    hit = np.flatnonzero(vision.alive(t_ns) & shows)
    return int(vision.times[hit[-1]]) if hit.size else None


def _failures(raw: Q.RawEpisode, detections: Q.FrameDetections, result: Q.QueryResult,
              life: Q.Lifetimes) -> list[Failure]:
    """The policy's where-last-seen queries that were not correct, with the raw answer frame.

    Raises:
        ValueError: the pairs rebuilt here are not the ones :func:`~Q.evaluate` asked.
    """
    where = result.where
    qi, oi, ref = asked_pairs(raw, detections, result.query_times_ns)
    frames = raw.times[raw.vision_id]
    per_time = np.bincount(qi, minlength=result.query_times_ns.size)
    ages = (result.query_times_ns[qi] - frames[ref]) / _NS_PER_S
    if (qi.size != where.outcomes.size or not np.array_equal(per_time, where.per_query[:, 0])
            or not np.allclose(ages, where.ages_s, atol=1e-6)):
        raise ValueError("the where-last-seen queries rebuilt for the report are not the "
                         "ones evaluate() asked (eval.queries changed?)")
    answered = where.outcomes != 2
    err = np.full(where.outcomes.size, np.nan)
    err[answered] = where.errors_m  # errors_m: the answered ones, in the same order
    out = []
    for k in np.flatnonzero(where.outcomes != 0).tolist():
        found = bool(answered[k])
        t = int(result.query_times_ns[qi[k]])
        out.append(Failure(t, detections.objects[oi[k]], "incorrect" if found else "not found",
                           int(frames[ref[k]]), float(err[k]) if found else None,
                           _answer_frame(life, raw, detections, t, int(oi[k])) if found
                           else None))
    return out


#: Where a sightings policy's frame names come from (:func:`run_evaluation`'s ``names``).
NAMES = ("detector", "ground-truth")
#: A frame names an object, with ``names = "ground-truth"``, if it shows this many of its
#: pixels (the detector check's threshold for a visible object).
NAMES_MIN_PIXELS = 10


def ground_truth_names(folder: Path, raw: Q.RawEpisode) -> Q.FrameDetections:
    """Per raw frame, the objects the renderer's segmentation shows with at least
    :data:`NAMES_MIN_PIXELS` pixels (``ground_truth.npz``), as detections.

    Raises:
        RoboletheError: the episode has no ground truth, or its frames are not the raw LTM's.
    """
    path = folder / "ground_truth.npz"
    if not path.is_file():
        raise RoboletheError(f"{folder} has no ground_truth.npz to name what its frames show")
    with np.load(path, allow_pickle=False) as gt:
        times = gt["frame_times_ns"].astype(np.int64)
        objects = tuple(str(o) for o in gt["object_names"])
        seen = gt["visible_pixels"] >= NAMES_MIN_PIXELS
    if not np.array_equal(times, raw.times[raw.vision_id]):
        raise RoboletheError(f"{path}: its frame times are not those of the raw recording")
    return Q.FrameDetections(times, objects, seen)


def run_evaluation(episode: str | os.PathLike[str], policy: str | os.PathLike[str] | Policy,
                   *, encoder: Any = None, every_s: float = DEFAULT_EVERY_S,
                   sleep_every_s: float = DEFAULT_SLEEP_EVERY_S, tolerance_m: float = 0.5,
                   capacity: int = 100, reservoir_draws: int = RESERVOIR_DRAWS,
                   names: str = "detector", progress: bool = True,
                   log: Callable[[str], Any] | None = None) -> Evaluation:
    """Record ``episode`` through ``policy`` (online, sleeping), query it, run the baselines.

    Args:
        episode: an episode folder of ``robolethe simulate`` (checked with
            :func:`check_recording`).
        policy: preset name, TOML path or :class:`~robolethe.Policy`.
        encoder: the trained encoder (object or model file) if the policy encodes images.
        every_s: seconds between query times.
        sleep_every_s: episode seconds between sleeps (policies with offline steps).
        tolerance_m: where-last-seen's tolerance (m).
        capacity: working-memory capacity per entity (snapshots).
        reservoir_draws: seeds of reservoir sampling (0 .. n − 1).
        names: for a policy with ``[rule.sightings]``, what names each replayed frame: the
            evaluation's own ``"detector"`` (the one that answers the queries), or
            ``"ground-truth"``: the objects the renderer's segmentation shows with at least
            :data:`NAMES_MIN_PIXELS` pixels (a perception unlike the one judging).
        progress: progress bars for the detector and the replay.
        log: called with a line per stage.

    Raises:
        RoboletheError: not an episode, a bad policy, a policy that encodes without an
            encoder.
        ValueError: out-of-range ``every_s``, ``sleep_every_s``, ``tolerance_m`` or draws, an
            unknown ``names``.
    """
    if names not in NAMES:
        raise ValueError(f"names must be one of {', '.join(NAMES)}, got {names!r}")
    lo, hi = EVERY_RANGE_S
    if not (lo <= every_s <= hi):
        raise ValueError(f"every_s must lie in [{lo:g}, {hi:g}] s, got {every_s!r}")
    lo, hi = SLEEP_EVERY_RANGE_S
    if not (lo <= sleep_every_s <= hi):
        raise ValueError(f"sleep_every_s must lie in [{lo:g}, {hi:g}] s, got {sleep_every_s!r}")
    if not (tolerance_m > 0 and math.isfinite(tolerance_m)):
        raise ValueError(f"tolerance_m must be a positive number, got {tolerance_m!r}")
    if reservoir_draws < 1:
        raise ValueError(f"reservoir_draws must be at least 1, got {reservoir_draws!r}")
    say = log if log is not None else (lambda _: None)
    folder = check_recording(episode)
    pol = Policy.load(policy if isinstance(policy, Policy) else os.fspath(policy))
    source = os.fspath(policy) if not isinstance(policy, Policy) else pol.name
    if needs_encoder(pol) and encoder is None:
        raise RoboletheError(f"policy {pol.name} encodes images at its sleeps: give a trained "
                             "encoder (--encoder MODEL, from `robolethe train-encoder`)")
    encoder_hash = None
    if needs_encoder(pol) and isinstance(encoder, (str, os.PathLike)):
        from robolethe.encoders.wae import TrainedEncoder

        encoder = TrainedEncoder.load(encoder)
    if needs_encoder(pol):
        encoder_hash = getattr(encoder, "content_hash", None)
    else:
        encoder = None

    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    start = t0
    raw = Q.load_raw(folder)
    meta = json.loads((folder / EPISODE_JSON).read_text())
    from robolethe.eval.detector import ObjectModel

    detector = Q.FrameDetector.colour_pairs([ObjectModel.from_json(o) for o in meta["objects"]])
    timings["load_s"] = time.perf_counter() - start

    start = time.perf_counter()
    say(f"detecting objects in {raw.times[raw.vision_id].size} frames of {folder / RAW_LTM} "
        "(cached in the episode folder) ...")
    cached = (folder / "cache" / f"detections-{detector.digest}.npz").is_file()
    detections = Q.detect_frames(raw, detector, progress=progress)
    timings["detect_s"] = time.perf_counter() - start

    start = time.perf_counter()
    stages = "online filters" + (f", sleeping every {sleep_every_s:g} s" if pol.has_offline
                                 else "")
    say(f"replaying {raw.n_snapshots} snapshots through {pol.name} ({stages}) ...")
    sightings = detections if names == "detector" else ground_truth_names(folder, raw)
    life = Q.policy_lifetimes(raw, pol, sleep_every_s=sleep_every_s, encoder=encoder,
                              capacity=capacity, detector=detector, sightings=sightings,
                              progress=progress)
    timings["replay_s"] = time.perf_counter() - start

    start = time.perf_counter()
    result = Q.evaluate(life, raw, detections, every_s=every_s, tolerance_m=tolerance_m,
                        episode=folder.name, history=True)
    timings["queries_s"] = time.perf_counter() - start

    start = time.perf_counter()
    shares = byte_shares(result)
    uniform = Q.evaluate(Q.uniform_lifetimes(raw, shares), raw, detections, every_s=every_s,
                         tolerance_m=tolerance_m, episode=folder.name, history=True)
    reservoirs = [Q.evaluate(Q.reservoir_lifetimes(raw, shares, seed=seed), raw, detections,
                             every_s=every_s, tolerance_m=tolerance_m, episode=folder.name,
                             history=True)
                  for seed in range(reservoir_draws)]
    timings["baselines_s"] = time.perf_counter() - start

    failures = _failures(raw, detections, result, life)
    timings["total_s"] = time.perf_counter() - t0
    settings = {"every_s": every_s, "sleep_every_s": sleep_every_s if pol.has_offline else None,
                "tolerance_m": tolerance_m, "capacity": capacity,
                "reservoir_draws": reservoir_draws, "detections_cache_found": cached,
                "sightings_names": (names if pol.rule_for(raw.vision_id).sightings is not None
                                    else None),
                "baseline_bytes": "the policy's stored-byte share, entity by entity"}
    facts = {k: meta[k] for k in ("seed", "profile", "n_objects", "generator_version")
             if k in meta}
    return Evaluation(folder.name, folder, pol, source, raw, detections, life, result, uniform,
                      reservoirs, failures, settings, timings, encoder_hash, facts)


def summary_rows(ev: Evaluation) -> list[tuple[str, str, str, str]]:
    """The stdout table: label, policy, uniform, reservoir (mean over draws)."""
    def pct(x: float) -> str:
        return f"{100 * x:.2f} %" if math.isfinite(x) else "–"

    def metres(x: float) -> str:
        return f"{x:.3f} m" if math.isfinite(x) else "–"

    r, u, rs = ev.result, ev.uniform, ev.reservoirs
    rows = [("kept bytes", pct(r.share_bytes), pct(u.share_bytes),
             pct(float(np.mean([x.share_bytes for x in rs])))),
            ("kept snapshots", pct(r.share_snapshots), pct(u.share_snapshots),
             pct(float(np.mean([x.share_snapshots for x in rs]))))]
    for m in ev.measures():
        fmt: Callable[[float], str] = (metres if m.key.endswith("_m") else
                                       (lambda x: f"{x:.0f}") if m.key == "pose_missing"
                                       else pct)
        rows.append((m.label, fmt(m.policy), fmt(m.uniform), fmt(m.reservoir_mean)))
    return rows


def verdict_lines(ev: Evaluation) -> list[str]:
    """Plain sentences: did the policy beat each baseline, per query kind."""
    by_key = {m.key: m for m in ev.measures()}
    n = len(ev.reservoirs)
    undefined = {"scene_recall": "no object was in the raw frames at the query times",
                 "scene_precision": "its frames held at the query times showed no object",
                 "where": "no object had been seen at any query time",
                 "where_end": "no object had been seen by the end",
                 "pose_p95_m": "it held no pose at any query time",
                 "history_where": "no object had been seen at any query time",
                 "history_pose_p95_m": "it kept no pose"}
    lines = []
    for key, what in (("where", "where-last-seen"), ("where_end", "the end-of-episode task"),
                      ("scene_recall", "scene-at-t recall"),
                      ("scene_precision", "scene-at-t precision"),
                      ("pose_p95_m", "pose-at-t (95th-percentile error)"),
                      ("history_where", "history (the final memory asked about every past "
                                        "time): where-last-seen"),
                      ("history_pose_p95_m", "history: pose-at-t (95th-percentile error)")):
        if key not in by_key:
            continue
        m = by_key[key]
        if not math.isfinite(m.policy):
            lines.append(f"{what}: not defined for the policy on this recording "
                         f"({undefined[key]}; --every asks more often)")
            continue
        vu, vr = m.verdict(m.uniform), m.verdict(m.reservoir_mean)
        draws = (f"mean of {n} draws; strictly better than {m.draws_beaten} of {n}" if n > 1
                 else "one draw")
        lines.append(f"{what}: {_word(vu)} uniform, {_word(vr)} reservoir ({draws})")
    held = float(np.mean([r.mean_alive_share_bytes for r in ev.reservoirs]))
    bias = ev.size_bias
    note = (f"; the policy's kept snapshots are {bias:.2f}× the raw mean size, so its figure "
            "is understated" if bias > 1.05 else
            f"; the policy's kept snapshots are {bias:.2f}× the raw mean size, so its figure "
            "is overstated" if bias < 0.95 else "")
    lines.append(f"storage: the same bytes at the end; averaged over the query times the "
                 f"memories held {100 * ev.result.mean_alive_share_bytes:.1f} % (policy), "
                 f"{100 * ev.uniform.mean_alive_share_bytes:.1f} % (uniform) and "
                 f"{100 * held:.1f} % (reservoir) of the bytes recorded by then (estimated "
                 f"at the raw mean bytes per snapshot{note})")
    return lines


def _word(verdict: str) -> str:
    return {"better": "beat", "worse": "lost to", "same": "tied with",
            "n/a": "is not comparable (undefined) with"}[verdict]


def episode_seconds(raw: Q.RawEpisode, times_ns: Sequence[int] | NDArray[np.int64]
                    ) -> NDArray[np.float64]:
    """Times as seconds since the episode's first snapshot."""
    return (np.asarray(times_ns, np.int64) - raw.start_ns) / _NS_PER_S


def short_entity(eid: str) -> str:
    """``Vision/ImageRGB/head_camera/rgb`` → ``ImageRGB/rgb`` (the kind and the stream)."""
    parts = eid.split("/")
    return f"{parts[1]}/{parts[-1]}" if len(parts) >= 3 else eid


def default_out(episode: str | os.PathLike[str], policy_name: str) -> Path:
    """``reports/evaluate/<episode>-<policy>`` (odd characters of either replaced by ``_``)."""
    name = Path(os.path.abspath(episode)).name or "episode"
    safe = "".join(c if c.isascii() and (c.isalnum() or c in "._-") else "_"
                   for c in f"{name}-{policy_name}")
    return Path("reports") / "evaluate" / safe


def shares_of(result: Q.QueryResult) -> Mapping[str, float]:
    """Per entity, kept snapshots over raw ones."""
    return {e: result.kept_snapshots.get(e, 0) / n if n else math.nan
            for e, n in result.raw_snapshots.items()}
