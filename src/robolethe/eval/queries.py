"""Queries over time: what a robot can still recall at any moment, about anything it saw.

The paper's task (Section IV) asks once, at the end of an episode, where each object was
last seen. A robot asks its memory at any time, and uniform subsampling at the same kept
share passes that one end-of-episode question as well as content-based forgetting does
(docs/decisions/015_judging_by_queries_over_time.md). This module asks many questions over
the whole episode instead.

**Lifetimes.** A method's effect on an episode is described per entity by the raw episode's
snapshot times, whether each snapshot was ever stored, and when it was deleted (``died``,
int64 ns; :data:`NEVER` if it never was). The memory *as of* ``t`` holds

    {x : stored(x) and t(x) <= t < died(x)}.

For online filters this is exact up to working memory: their decisions are causal (the
filters see the snapshots in the same order, working memory only delays the verdict), so a
snapshot is dated by its own time. The ``capacity`` newest snapshots that a live
:class:`~robolethe.Memory` would also answer from, raw, before their verdict, are not
modelled: the LTM is what is measured. A snapshot deleted by an offline pass ("sleep") at
``T`` has ``died = T``, so a query *at* ``T`` already sees the memory after that sleep.
Lifetimes are built for a policy (:func:`policy_lifetimes`, by replaying the episode through a
:class:`~robolethe.Memory` and sleeping every ``sleep_every_s``), for uniform subsampling
(:func:`uniform_lifetimes`) and for per-entity reservoir sampling
(:func:`reservoir_lifetimes`), and for the raw episode itself (:meth:`RawEpisode.lifetimes`).

**Detections.** The detector runs once per raw frame (:func:`detect_frames`, cached in the
episode folder). A kept frame whose image survives only as a latent (``keep_raw = false``)
is detected on its reconstruction, which :func:`policy_lifetimes` decodes at the sleep that
dropped the raw image (:class:`Rebuilt`): before that sleep the frame was raw.

**Queries** at every ``every_s`` seconds of episode time and at its end (:func:`evaluate`):

* where-last-seen: for every object the raw memory has seen by ``t``, the robot's (x, y) at the
  newest frame alive at ``t`` that shows it, against the same on the raw episode;
* scene-at-t: the objects in the newest frame alive at ``t`` against the raw frame's;
* pose-at-t: the newest pose alive at ``t`` against the raw pose at ``t``.

They are answered with sorted times and boolean matrices, no per-frame Python.
:func:`storage_auc` condenses families of settings into the area under accuracy against kept
bytes, relative to uniform subsampling.

Times are int64 nanoseconds throughout; distances metres; shares fractions in [0, 1].
"""

from __future__ import annotations

import math
import os
import tempfile
import zlib
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Final, TypeVar

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from robolethe.episode import POSE_ID, RAW_LTM, VISION_ID
from robolethe.eval.detector import FrameDetections, FrameDetector
from robolethe.feed import SleepSchedule, feed
from robolethe.memory import Memory
from robolethe.policy import Policy
from robolethe.snapshot import Snapshot
from robolethe.store import remove_ltm
from robolethe.store.codec import tier_of

if TYPE_CHECKING:
    from robolethe.offline.sleep import Encoders

__all__ = [
    "AGE_EDGES_S",
    "NEVER",
    "CurveArea",
    "EntityLifetime",
    "FrameDetections",
    "FrameDetector",
    "Lifetimes",
    "PoseStats",
    "QueryResult",
    "RawEpisode",
    "Rebuilt",
    "SceneStats",
    "WhereStats",
    "detect_frames",
    "evaluate",
    "history_lifetimes",
    "load_raw",
    "peak_alive_nbytes",
    "policy_lifetimes",
    "query_times",
    "reservoir_lifetimes",
    "share_bytes_of",
    "storage_auc",
    "uniform_keep",
    "uniform_lifetimes",
    "where_accuracy",
]

Times = NDArray[np.int64]
Mask = NDArray[np.bool_]
#: What :func:`storage_auc` condenses: query results, or anything ``metric`` and ``size`` read.
_R = TypeVar("_R")

#: ``died`` of a snapshot that is never deleted (int64 max, ns).
NEVER: Final[int] = int(np.iinfo(np.int64).max)

#: Largest boolean block (bytes) the vectorised queries build at once.
_BLOCK_BYTES: Final[int] = 1 << 25

_NS_PER_S: Final[int] = 1_000_000_000

#: Bin edges (s) of :meth:`WhereStats.by_age`.
AGE_EDGES_S: Final[tuple[float, ...]] = (1.0, 10.0, 30.0)


# --- lifetimes -------------------------------------------------------------------------------


@dataclass(frozen=True)
class EntityLifetime:
    """What a method did to one entity's raw snapshots.

    Attributes:
        times: the raw episode's snapshot times, strictly ascending (int64 ns).
        stored: per snapshot, whether the method ever stored it.
        died: per snapshot, when it was deleted (int64 ns); :data:`NEVER` if never. Only
            meaningful where ``stored``; a snapshot is alive at ``t`` iff
            ``stored and times <= t < died``.
    """

    times: Times
    stored: Mask
    died: Times

    def __post_init__(self) -> None:
        n = self.times.shape
        if self.stored.shape != n or self.died.shape != n or self.times.ndim != 1:
            raise ValueError(f"times, stored and died must be 1-D of one length, got "
                             f"{self.times.shape}, {self.stored.shape}, {self.died.shape}")
        if self.times.size > 1 and not bool(np.all(np.diff(self.times) > 0)):
            raise ValueError("times must be strictly ascending")
        if bool(np.any(self.stored & (self.died < self.times))):
            raise ValueError("a stored snapshot cannot die before its own time")

    @classmethod
    def forever(cls, times: Times) -> EntityLifetime:
        """Every snapshot stored, none ever deleted (the raw memory)."""
        t = np.asarray(times, np.int64)
        return cls(t, np.ones(t.shape, bool), np.full(t.shape, NEVER, np.int64))

    def alive(self, t_ns: int) -> Mask:
        """Which snapshots the memory holds as of ``t_ns``."""
        return self.stored & (self.times <= t_ns) & (t_ns < self.died)

    @property
    def kept(self) -> Mask:
        """The snapshots still held at the end (stored, never deleted)."""
        kept: Mask = self.stored & (self.died == NEVER)
        return kept

    def until(self, end_ns: int) -> EntityLifetime:
        """The snapshots up to ``end_ns`` (their fate as decided by then)."""
        n = int(np.searchsorted(self.times, end_ns, side="right"))
        died = np.where(self.died[:n] <= end_ns, self.died[:n], NEVER)
        return EntityLifetime(self.times[:n], self.stored[:n], died)


@dataclass(frozen=True)
class Rebuilt:
    """Kept frames whose image became a reconstruction (``keep_raw = false``).

    Attributes:
        since: per raw frame, the time (ns) from which the memory holds only its
            reconstruction; :data:`NEVER` where it stays raw.
        found: per raw frame and object, what the detector finds in the reconstruction
            (only meaningful where ``since < NEVER``).
        objects: the column names of ``found``.
    """

    since: Times
    found: Mask
    objects: tuple[str, ...]


@dataclass
class Lifetimes:
    """One method's lifetimes on one episode, with what it cost.

    Attributes:
        method: a name for the method ("table1-6", "uniform", ...).
        params: its parameters (JSON-able).
        entities: entity ID text → :class:`EntityLifetime` (every raw entity).
        final_nbytes: entity → stored bytes at the end of the episode.
        bytes_exact: ``final_nbytes`` was read from the method's LTM; ``False``: estimated
            as kept snapshots × the raw entity's mean stored bytes per snapshot.
        online_s: wall seconds in the online filters.
        offline_s: wall seconds in the offline passes.
        sleeps_ns: times of the offline passes (ns).
        rebuilt: reconstructed frames of the vision entity, if any.
    """

    method: str
    params: dict[str, Any]
    entities: dict[str, EntityLifetime]
    final_nbytes: dict[str, int]
    bytes_exact: bool
    online_s: float = 0.0
    offline_s: float = 0.0
    sleeps_ns: tuple[int, ...] = ()
    rebuilt: Rebuilt | None = None

    @property
    def total_nbytes(self) -> int:
        """Stored bytes at the end, all entities."""
        return sum(self.final_nbytes.values())


@dataclass(frozen=True)
class RawEpisode:
    """What the queries need of a raw episode (read once by :func:`load_raw`).

    Attributes:
        path: the episode folder (``raw.ltm`` and the detection cache), if any.
        times: entity ID text → raw snapshot times, ascending (ns).
        nbytes: entity → stored bytes in the raw LTM.
        pose_xy: ``(n_poses, 2)`` robot (x, y) in metres, one row per ``times[pose_id]``.
        vision_id, pose_id: the camera and the global-pose entities.
    """

    path: Path | None
    times: dict[str, Times]
    nbytes: dict[str, int]
    pose_xy: NDArray[np.float64]
    vision_id: str = VISION_ID
    pose_id: str = POSE_ID

    def __post_init__(self) -> None:
        for eid in (self.vision_id, self.pose_id):
            if eid not in self.times:
                raise ValueError(f"the episode has no entity {eid}")
        if self.pose_xy.shape != (self.times[self.pose_id].size, 2):
            raise ValueError(f"pose_xy must be ({self.times[self.pose_id].size}, 2), "
                             f"got {self.pose_xy.shape}")

    @property
    def start_ns(self) -> int:
        """The oldest snapshot time of any entity."""
        return min(int(t[0]) for t in self.times.values() if t.size)

    @property
    def end_ns(self) -> int:
        """The newest snapshot time of any entity."""
        return max(int(t[-1]) for t in self.times.values() if t.size)

    @property
    def total_nbytes(self) -> int:
        return sum(self.nbytes.values())

    @property
    def n_snapshots(self) -> int:
        return sum(int(t.size) for t in self.times.values())

    def mean_nbytes(self, entity: str) -> float:
        """Mean stored bytes per raw snapshot of ``entity`` (the store has no per-snapshot
        sizes in its public reader)."""
        n = self.times[entity].size
        return self.nbytes[entity] / n if n else 0.0

    def lifetimes(self) -> Lifetimes:
        """The raw memory: every snapshot kept forever."""
        return Lifetimes("none", {}, {e: EntityLifetime.forever(t) for e, t in self.times.items()},
                         dict(self.nbytes), True)

    def until(self, end_ns: int) -> RawEpisode:
        """The episode cut after ``end_ns`` (byte totals scaled by the kept counts' means)."""
        times = {e: t[:int(np.searchsorted(t, end_ns, side="right"))]
                 for e, t in self.times.items()}
        nbytes = {e: round(self.mean_nbytes(e) * times[e].size) for e in times}
        return replace(self, times=times, nbytes=nbytes,
                       pose_xy=self.pose_xy[:times[self.pose_id].size])


def load_raw(episode_dir: str | os.PathLike[str], vision_id: str = VISION_ID,
             pose_id: str = POSE_ID, pose_field: str = "pose") -> RawEpisode:
    """Read an episode folder's raw LTM: times and bytes per entity, the robot's (x, y).

    Args:
        episode_dir: a folder holding ``raw.ltm`` (an episode of ``robolethe simulate``).
        pose_field: the pose entity's field; its first two values are x and y (m).
    """
    from robolethe.recall import open_ltm

    folder = Path(episode_dir)
    with open_ltm(folder / RAW_LTM) as ltm:
        ids = [str(e) for e in ltm.entities()]
        times = {e: ltm.times(e) for e in ids}
        nbytes = {e: ltm.info(e).stored_nbytes for e in ids}
        if pose_id not in times:
            raise ValueError(f"{folder / RAW_LTM} has no entity {pose_id}")
        rows = [np.asarray(v, np.float64).ravel()[:2] for _, v in
                ltm.data_arrays(pose_id, pose_field)]
    xy = np.stack(rows) if rows else np.zeros((0, 2))
    return RawEpisode(folder, times, nbytes, xy, vision_id, pose_id)


def _lifetime_from_sets(raw: Times, final: Times, deaths: Sequence[tuple[Times, int]],
                        entity: str) -> EntityLifetime:
    """An entity's lifetime from the times still stored and those deleted at each sleep."""
    stored = np.zeros(raw.shape, bool)
    died = np.full(raw.shape, NEVER, np.int64)

    def index(t: Times) -> NDArray[np.intp]:
        i = np.searchsorted(raw, t)
        if t.size and (int(i.max()) >= raw.size or not np.array_equal(raw[i], t)):
            raise ValueError(f"{entity}: the method stored times the raw episode lacks")
        return i

    stored[index(final)] = True
    for times, when in deaths:
        i = index(times)
        stored[i] = True
        died[i] = when
    return EntityLifetime(raw, stored, died)


def policy_lifetimes(raw: RawEpisode, policy: str | Path | Policy, *,
                     sleep_every_s: float = 60.0, encoder: Encoders = None, capacity: int = 100,
                     stream: Iterable[tuple[str, Snapshot]] | None = None,
                     ltm_path: str | os.PathLike[str] | None = None,
                     detector: FrameDetector | None = None, image_field: str = "image",
                     sightings: FrameDetections | None = None,
                     shortcut: bool = True, progress: bool = False) -> Lifetimes:
    """Replay the raw episode through ``policy``, sleeping every ``sleep_every_s``.

    Snapshots are committed in time order across entities (as
    :func:`~robolethe.eval.experiment.replay_stream` does) to a fresh
    :class:`~robolethe.Memory`. If the policy has offline steps, at every episode time
    ``T = start + k · sleep_every_s`` (before the first snapshot after ``T``) and once at the
    end the memory is flushed and :func:`~robolethe.offline.sleep.sleep` runs on its open writer
    (``now_ns = T``, no vacuum); what that sleep deleted (the entity's stored times before
    minus after) dies at ``T``.

    Args:
        raw: the episode (:func:`load_raw`).
        policy: preset name, TOML path or :class:`~robolethe.Policy`.
        sleep_every_s: episode seconds between offline passes (> 0).
        encoder: the trained encoder (object or model file) for an encoding step.
        capacity: working-memory capacity per entity (snapshots).
        stream: the episode's snapshots in time order, if already loaded (default: read from
            ``raw.path``).
        ltm_path: where the method's LTM is written (replaced if it exists); default: a
            temporary file, removed afterwards.
        detector: needed when the policy drops raw images (``keep_raw = false``): the
            reconstructions are detected at the sleep that made them.
        image_field: the vision entity's image field.
        sightings: what the detector finds in every raw frame (:func:`detect_frames`); needed
            when the vision entity's rule has ``[rule.sightings]``: each frame is replayed
            with the names of the objects found in it in the rule's field, as a robot whose
            perception names what it sees would commit it (the same detector that answers
            the queries: say so where the result is reported).
        shortcut: a policy without online filters or offline steps (``none``) keeps every
            snapshot: return the raw lifetimes without replaying (``False``: replay anyway).
        progress: show a progress bar.

    Returns:
        The lifetimes; ``final_nbytes`` from the LTM (exact), the online filter seconds and
        the summed sleep seconds.

    Raises:
        ValueError: a bad ``sleep_every_s``, no stream and no episode folder, a policy that
            drops raw images without a ``detector``, a sightings rule without ``sightings``.
    """
    from robolethe.offline.sleep import sleep

    if not (sleep_every_s > 0 and math.isfinite(sleep_every_s)):
        raise ValueError(f"sleep_every_s must be a positive number, got {sleep_every_s!r}")
    pol = Policy.load(policy)
    offline = pol.has_offline
    if shortcut and not pol.has_online and not offline:
        # Nothing to decide: the memory is the raw episode (its bytes are the raw LTM's, the
        # same codec storing the same data).
        everything = raw.lifetimes()
        everything.method, everything.params = pol.name, {"policy": pol.name}
        return everything
    named = pol.rule_for(raw.vision_id).sightings
    if named is not None and sightings is None:
        raise ValueError(f"{pol.name} keeps sightings ([rule.sightings]): pass sightings= "
                         "(the detections of every raw frame) to name what each frame shows")
    vision_offline = pol.rule_for(raw.vision_id).offline
    tiers = vision_offline.tiers
    # Frames a sleep stores below raw (latent only, or lossy by the storage tiers: by age, or
    # by a budget that demotes before it deletes) are detected again on what is stored.
    demotes = tiers is not None and (tiers.lossy_after is not None
                                     or tiers.latent_after is not None
                                     or pol.budget is not None
                                     or pol.budget_for(raw.vision_id) is not None)
    rebuilds = offline and ((vision_offline.encoding is not None and not vision_offline.keep_raw)
                            or demotes)
    if rebuilds and detector is None:
        raise ValueError(f"{pol.name} keeps some images only as latents: pass detector= to "
                         "detect their reconstructions")
    if stream is None:
        if raw.path is None:
            raise ValueError("the episode has no folder to read its snapshots from; pass stream=")
        from robolethe.episode import iter_episode

        stream = iter_episode(raw.path, with_data=True)
    if named is not None:
        assert sightings is not None
        stream = _with_labels(stream, raw.vision_id, sightings, named.field)
    if isinstance(encoder, (str, os.PathLike)):
        from robolethe.encoders.wae import TrainedEncoder

        encoder = TrainedEncoder.load(encoder)

    deaths: dict[str, list[tuple[Times, int]]] = {e: [] for e in raw.times}
    n_frames = raw.times[raw.vision_id].size
    since = np.full(n_frames, NEVER, np.int64)
    rebuilt_found = np.zeros((n_frames, len(detector.objects) if detector else 0), bool)
    schedule = (SleepSchedule.every(sleep_every_s, start_ns=raw.start_ns, until_ns=raw.end_ns)
                if offline else None)

    with tempfile.TemporaryDirectory(prefix="robolethe-queries-") as tmp:
        path = Path(ltm_path) if ltm_path is not None else Path(tmp) / "method.ltm"
        remove_ltm(path)
        with Memory(path, policy=pol, capacity=capacity, ledger=False) as mem:
            store = mem.store

            def stored_times() -> dict[str, Times]:
                return {str(e): store.times(e) for e in store.entities()}

            def sleep_at(t_ns: int) -> float:
                before = stored_times()
                report = sleep(store, pol, encoder=encoder, now_ns=t_ns, reclaim=False,
                               progress=False)
                after = stored_times()
                for eid, times in before.items():
                    if eid not in deaths:
                        raise ValueError(f"the method stored {eid}, which the raw episode lacks")
                    gone = np.setdiff1d(times, after.get(eid, times[:0]))
                    if gone.size:
                        deaths[eid].append((gone, t_ns))
                if rebuilds and detector is not None and store.has_entity(raw.vision_id):
                    _detect_rebuilt(store, raw, after, t_ns, detector, image_field, demotes,
                                    since, rebuilt_found)
                return report.total_seconds

            fed = feed(mem, ((eid, snap.time_ns, snap.fields or {}) for eid, snap in stream),
                       schedule=schedule, sleep=sleep_at, progress=progress,
                       total=raw.n_snapshots, desc=f"replay {pol.name}")
            final = stored_times()
            nbytes = {e: store.info(e).stored_nbytes for e in final}
            online_s = mem.filter_seconds
        if ltm_path is None:
            remove_ltm(path)
    sleeps, offline_s = fed.sleeps, fed.sleep_seconds

    entities = {e: _lifetime_from_sets(t, final.get(e, t[:0]), deaths[e], e)
                for e, t in raw.times.items()}
    rebuilt = None
    if detector is not None and bool(np.any(since != NEVER)):
        rebuilt = Rebuilt(since, rebuilt_found, detector.objects)
    params: dict[str, Any] = {"policy": pol.name, "capacity": capacity}
    if offline:
        params["sleep_every_s"] = sleep_every_s
    return Lifetimes(pol.name, params, entities, {e: nbytes.get(e, 0) for e in raw.times}, True,
                     online_s, offline_s, tuple(sleeps), rebuilt)


def _detect_rebuilt(store: Any, raw: RawEpisode, after: dict[str, Times], t_ns: int,
                    detector: FrameDetector, image_field: str, demotes: bool,
                    since: NDArray[np.int64], rebuilt_found: Mask) -> None:
    """Detect the vision frames a sleep at ``t_ns`` left stored below raw (latent only, or
    lossy), once each: ``since`` gets ``t_ns`` and ``rebuilt_found`` what the detector
    finds in what is stored."""
    latent_times = store.latents(raw.vision_id)[0]
    kept_now = after.get(raw.vision_id, latent_times[:0])
    raw_frames = raw.times[raw.vision_id]
    if demotes:  # every kept frame not stored raw (no data read for this)
        stored_raw = {t for t, c in store.field_codecs(raw.vision_id, image_field)
                      if tier_of(c) == "raw"}
        candidates = np.array([t for t in kept_now.tolist() if t not in stored_raw], np.int64)
    else:
        candidates = np.intersect1d(latent_times, kept_now)
    for t in candidates:
        i = int(np.searchsorted(raw_frames, t))
        if since[i] != NEVER:
            continue
        snap = store.at_or_before(raw.vision_id, int(t), with_data=True)
        if snap is None or snap.time_ns != t:
            raise ValueError(f"{raw.vision_id}@{int(t)}: kept but unreadable")
        if snap.fidelity(image_field) != "raw":
            since[i] = t_ns
            rebuilt_found[i] = detector.row(snap[image_field])


def _with_labels(stream: Iterable[tuple[str, Snapshot]], vision_id: str,
                 sightings: FrameDetections, field_name: str
                 ) -> Iterator[tuple[str, Snapshot]]:
    """``stream`` with each vision frame's detected objects in ``field_name`` (text)."""
    from robolethe.filters.sightings import format_labels

    row = {int(t): i for i, t in enumerate(sightings.times.tolist())}
    names = np.array(sightings.objects, dtype=object)
    for eid, snap in stream:
        if str(eid) == vision_id:
            i = row.get(snap.time_ns)
            if i is None:
                raise ValueError(f"{vision_id}@{snap.time_ns}: no detections for this frame")
            fields = dict(snap.fields or {})
            fields[field_name] = format_labels(names[sightings.found[i]].tolist())
            snap = replace(snap, fields=fields)
        yield eid, snap


def _entity_shares(raw: RawEpisode, share: float | Mapping[str, float]) -> dict[str, float]:
    shares = ({e: float(share) for e in raw.times} if isinstance(share, (int, float))
              else {e: float(share.get(e, 0.0)) for e in raw.times})
    for eid, s in shares.items():
        if not (0.0 <= s <= 1.0):
            raise ValueError(f"{eid}: a kept share must lie in [0, 1], got {s!r}")
    return shares


def _estimated_bytes(raw: RawEpisode, entities: Mapping[str, EntityLifetime]) -> dict[str, int]:
    return {e: round(raw.mean_nbytes(e) * int(lt.kept.sum())) for e, lt in entities.items()}


def uniform_keep(n: int, share: float) -> Mask:
    """Evenly spaced snapshots: keep snapshot ``i`` iff ``floor(i·share) > floor((i−1)·share)``.

    A fixed (fractional) stride of ``1/share`` snapshots, starting with the first: causal
    (snapshot ``i``'s fate depends on ``i`` alone) and exact for any share, which an integer
    stride is not (it can only keep 1/2, 1/3, ...). Keeps ``floor((n−1)·share) + 1`` of ``n``
    (none if ``share`` is 0).
    """
    if n == 0 or share <= 0:
        return np.zeros(n, bool)
    i = np.arange(n, dtype=np.float64)
    return np.floor(i * share) > np.floor((i - 1.0) * share)


def uniform_lifetimes(raw: RawEpisode, share: float | Mapping[str, float],
                      method: str = "uniform") -> Lifetimes:
    """Uniform subsampling at a byte share: per entity, evenly spaced raw snapshots.

    Each entity keeps the share ``share`` of its snapshots (:func:`uniform_keep`), so with
    the raw entity's mean bytes per snapshot it keeps that share of its bytes, and the total
    kept bytes are ``share`` of the raw LTM's. Per-snapshot stored sizes are not exposed by
    the LTM reader, so ``final_nbytes`` is that estimate (``bytes_exact = False``). Nothing
    is deleted later.

    Args:
        share: the target byte share, or entity → share (entities left out keep nothing).
    """
    shares = _entity_shares(raw, share)
    entities: dict[str, EntityLifetime] = {}
    for eid, times in raw.times.items():
        keep = uniform_keep(times.size, shares[eid])
        entities[eid] = EntityLifetime(times, keep, np.full(times.shape, NEVER, np.int64))
    params: dict[str, Any] = {"share_bytes": share if isinstance(share, (int, float))
                              else dict(share)}
    return Lifetimes(method, params, entities, _estimated_bytes(raw, entities), False)


def history_lifetimes(lifetimes: Lifetimes) -> Lifetimes:
    """The memory as it is at the end, asked about its own past (the history view).

    Each snapshot kept at the end counts from its own time on and never dies; a snapshot
    deleted at any sleep, or never stored, is not there at all. So :func:`evaluate` on the
    result asks the final memory "where did I last see X at or before t", "what did I see at
    t", "where was I at t" for every past query time ``t``. A frame kept only as a
    reconstruction is a reconstruction at every ``t`` (that is what the end holds).
    """
    entities = {e: EntityLifetime(life.times, life.kept, np.full(life.times.shape, NEVER,
                                                                  np.int64))
                for e, life in lifetimes.entities.items()}
    rebuilt = lifetimes.rebuilt
    if rebuilt is not None:
        since = np.where(rebuilt.since != NEVER, np.iinfo(np.int64).min, NEVER)
        rebuilt = Rebuilt(since.astype(np.int64), rebuilt.found, rebuilt.objects)
    params = {**lifetimes.params, "view": "history"}
    return Lifetimes(lifetimes.method, params, entities, dict(lifetimes.final_nbytes),
                     lifetimes.bytes_exact, lifetimes.online_s, lifetimes.offline_s,
                     lifetimes.sleeps_ns, rebuilt)


def _never_forgets(lifetimes: Lifetimes) -> bool:
    """Whether no stored snapshot ever died and none became a reconstruction: then
    :func:`history_lifetimes` holds what the live view held at every time."""
    rebuilt = lifetimes.rebuilt
    return (all(bool(np.all(life.died[life.stored] == NEVER))
                for life in lifetimes.entities.values())
            and (rebuilt is None or bool(np.all(rebuilt.since == NEVER))))


def _reservoir(times: Times, size: int, rng: np.random.Generator) -> EntityLifetime:
    """Vitter's algorithm R over one entity, with replacements dated."""
    n = times.size
    stored = np.zeros(n, bool)
    died = np.full(n, NEVER, np.int64)
    if size >= n:
        stored[:] = True
        return EntityLifetime(times, stored, died)
    if size <= 0:
        return EntityLifetime(times, stored, died)
    stored[:size] = True
    # One uniform draw per snapshot, in order (a prefix of the stream draws a prefix).
    slot_of = np.floor(rng.random(n) * np.arange(1, n + 1)).astype(np.int64)
    arrivals = np.flatnonzero((np.arange(n) >= size) & (slot_of < size))
    stored[arrivals] = True
    owner = np.arange(size)
    for i in arrivals.tolist():  # the replacements only, ~size·ln(n/size) of them
        j = int(slot_of[i])
        died[owner[j]] = times[i]
        owner[j] = i
    return EntityLifetime(times, stored, died)


def reservoir_lifetimes(raw: RawEpisode, share: float | Mapping[str, float], seed: int = 0,
                        sizes: Mapping[str, int] | None = None,
                        method: str = "reservoir") -> Lifetimes:
    """Entity-balanced reservoir sampling (Vitter's algorithm R) at a byte share.

    Each entity has its own reservoir of ``round(share · n_entity)`` snapshots (so its byte
    share, at the raw mean bytes per snapshot, is ``share``): the first ``size`` snapshots
    fill it; snapshot ``i`` (0-based) then replaces a uniformly drawn slot with probability
    ``size / (i + 1)``, and the snapshot it replaces dies at snapshot ``i``'s time. Causal by
    construction: a snapshot's fate depends only on the draws up to it. The draws are seeded
    per (``seed``, entity ID), so adding or cutting an entity changes no other.

    Args:
        share: the target byte share, or entity → share.
        sizes: reservoir sizes per entity (snapshots), instead of deriving them from
            ``share`` and the episode's counts (a robot's budget is fixed beforehand).
    """
    shares = _entity_shares(raw, share)
    entities: dict[str, EntityLifetime] = {}
    for eid, times in raw.times.items():
        size = int(sizes[eid]) if sizes is not None else round(shares[eid] * times.size)
        rng = np.random.default_rng([seed, zlib.crc32(eid.encode())])
        entities[eid] = _reservoir(times, size, rng)
    params: dict[str, Any] = {"share_bytes": share if isinstance(share, (int, float))
                              else dict(share), "seed": seed}
    return Lifetimes(method, params, entities, _estimated_bytes(raw, entities), False)


# --- detections ------------------------------------------------------------------------------


def detect_frames(raw: RawEpisode, detector: FrameDetector, *, image_field: str = "image",
                  cache: bool = True, progress: bool = True) -> FrameDetections:
    """Run ``detector`` once on every raw frame, cached in the episode folder.

    The cache is ``EPISODE/cache/detections-<digest of the detector and its objects>.npz``;
    it is used only if its frame times and the raw vision entity's byte count match the
    episode's (a re-rendered episode misses), and it is written atomically.
    """
    from robolethe.recall import open_ltm

    times = raw.times[raw.vision_id]
    fingerprint = np.array([times.size, raw.nbytes[raw.vision_id]], np.int64)
    target = None
    if cache and raw.path is not None:
        target = raw.path / "cache" / f"detections-{detector.digest}.npz"
        if target.is_file():
            with np.load(target, allow_pickle=False) as got:
                if (np.array_equal(got["times"], times)
                        and np.array_equal(got["fingerprint"], fingerprint)
                        and tuple(str(o) for o in got["objects"]) == detector.objects
                        and str(got["key"]) == detector.key):
                    return FrameDetections(times, detector.objects, got["found"].astype(bool))
    if raw.path is None:
        raise ValueError("the episode has no folder to read its frames from")
    found = np.zeros((times.size, len(detector.objects)), bool)
    with open_ltm(raw.path / RAW_LTM) as ltm:
        frames = ltm.iter_forward(raw.vision_id, with_data=True)
        for i, snap in enumerate(tqdm(frames, total=times.size, desc="detect", unit="frame",
                                      disable=not progress)):
            if snap.time_ns != times[i]:
                raise ValueError(f"{raw.vision_id}: the raw LTM changed while detecting")
            found[i] = detector.row(snap[image_field])
    if target is not None:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=".detections-", suffix=".npz")
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez_compressed(f, times=times, found=found, fingerprint=fingerprint,
                                    objects=np.array(detector.objects), key=np.array(detector.key))
            os.replace(tmp, target)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    return FrameDetections(times, detector.objects, found)


# --- the queries -----------------------------------------------------------------------------


def query_times(raw: RawEpisode, every_s: float = 10.0) -> Times:
    """``start + k · every_s`` for k = 1, 2, ... before the end, and the end itself (ns)."""
    if not (every_s > 0 and math.isfinite(every_s)):
        raise ValueError(f"every_s must be a positive number, got {every_s!r}")
    start, end = raw.start_ns, raw.end_ns
    step = round(every_s * _NS_PER_S)
    inner = np.arange(start + step, end, step, dtype=np.int64)
    return np.append(inner, np.int64(end))


def _blocks(n_rows: int, row_bytes: int) -> Iterable[slice]:
    rows = max(1, _BLOCK_BYTES // max(1, row_bytes))
    for start in range(0, n_rows, rows):
        yield slice(start, min(n_rows, start + rows))


def _last_true(hit: Mask, axis: int) -> NDArray[np.intp]:
    """Index of the last ``True`` along ``axis`` (−1 where none)."""
    n = hit.shape[axis]
    if n == 0:
        shape = hit.shape[:axis] + hit.shape[axis + 1:]
        return np.full(shape, -1, np.intp)
    last = n - 1 - np.argmax(np.flip(hit, axis=axis), axis=axis)
    return np.where(hit.any(axis=axis), last, -1)


def _frame_found(found: Mask, rebuilt: Rebuilt | None, idx: NDArray[np.intp],
                 queries: Times) -> Mask:
    """Detections of frames ``idx`` as the memory holds them at each query:
    ``(len(queries), len(idx), n_objects)`` (broadcast, not copied, without rebuilt frames)."""
    raw_rows = found[idx][None]
    if rebuilt is None:
        return raw_rows
    as_raw = (queries[:, None] < rebuilt.since[idx][None])[..., None]
    return np.where(as_raw, raw_rows, rebuilt.found[idx][None])


def _found_as_of(found: Mask, rebuilt: Rebuilt | None, idx: NDArray[np.intp],
                 queries: Times) -> Mask:
    """Detections of frame ``idx[k]`` as the memory holds it at ``queries[k]``:
    ``(len(idx), n_objects)``."""
    rows = found[idx]
    if rebuilt is None:
        return rows
    as_raw = queries < rebuilt.since[idx]
    return np.where(as_raw[:, None], rows, rebuilt.found[idx])


def _newest_alive(life: EntityLifetime, queries: Times) -> NDArray[np.intp]:
    """Per query, the raw index of the newest snapshot alive then (−1: none)."""
    idx = np.flatnonzero(life.stored)
    t, died = life.times[idx], life.died[idx]
    out = np.full(queries.size, -1, np.intp)
    if idx.size == 0:  # the method stored nothing of this entity
        return out
    for rows in _blocks(queries.size, idx.size):
        q = queries[rows, None]
        last = _last_true((t[None] <= q) & (q < died[None]), axis=1)
        out[rows] = np.where(last >= 0, idx[np.maximum(last, 0)], -1)
    return out


def _last_sightings(vision: EntityLifetime, found: Mask, rebuilt: Rebuilt | None,
                    queries: Times) -> NDArray[np.intp]:
    """Per query and object, the raw index of the newest frame alive then that shows the
    object (−1: none)."""
    idx = np.flatnonzero(vision.stored)
    t, died = vision.times[idx], vision.died[idx]
    n_obj = found.shape[1]
    out = np.full((queries.size, n_obj), -1, np.intp)
    if idx.size == 0:  # no frame stored: nothing was seen
        return out
    for rows in _blocks(queries.size, idx.size * max(1, n_obj)):
        q = queries[rows]
        alive = (t[None] <= q[:, None]) & (q[:, None] < died[None])
        hit = alive[..., None] & _frame_found(found, rebuilt, idx, q)
        last = _last_true(hit, axis=1)
        out[rows] = np.where(last >= 0, idx[np.maximum(last, 0)], -1)
    return out


def _positions_at(pose: EntityLifetime, xy: NDArray[np.float64], queries: Times,
                  at_ns: Times, valid: Mask) -> tuple[NDArray[np.float64], Mask]:
    """The robot's (x, y) at times ``at_ns[q, k]`` from the poses alive at ``queries[q]``:
    the newest at or before, else the first after (as
    :func:`~robolethe.eval.localization.robot_position`). Returns ``(xy, has_position)``."""
    out = np.full(at_ns.shape + (2,), np.nan)
    has = np.zeros(at_ns.shape, bool)
    for i, q in enumerate(queries.tolist()):
        if not valid[i].any():
            continue
        alive = np.flatnonzero(pose.alive(q))
        if alive.size == 0:
            continue
        j = np.searchsorted(pose.times[alive], at_ns[i], side="right") - 1
        picked = alive[np.maximum(j, 0)]
        out[i] = np.where(valid[i][:, None], xy[picked], np.nan)
        has[i] = valid[i]
    return out, has


@dataclass
class WhereStats:
    """Where-last-seen over all query times (Fig. 4's three classes).

    Attributes:
        queries: (query time, object) pairs asked: the raw memory had seen the object by then.
        correct: answers within the tolerance of the raw episode's answer.
        incorrect: answers farther away.
        not_found: no frame alive at the query shows the object (or no pose is alive).
        errors_m: the distance (m) of every answer found, in (time, object) order.
        ages_s: per query, how old the reference answer is: query time minus the time of the
            raw episode's last sighting (s). Recent sightings are easy (the robot still sees
            the object); forgetting shows on old ones.
        outcomes: per query, 0 correct, 1 incorrect, 2 not found (same order as ``ages_s``).
        per_query: per query time, ``[queries, correct]``.
    """

    queries: int = 0
    correct: int = 0
    incorrect: int = 0
    not_found: int = 0
    errors_m: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    ages_s: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))
    outcomes: NDArray[np.int8] = field(default_factory=lambda: np.zeros(0, np.int8))
    per_query: NDArray[np.int64] = field(default_factory=lambda: np.zeros((0, 2), np.int64))

    @property
    def accuracy(self) -> float:
        return self.correct / self.queries if self.queries else float("nan")

    def by_age(self, edges_s: Sequence[float] = AGE_EDGES_S) -> list[dict[str, Any]]:
        """Queries and correct answers per age of the reference sighting,
        ``[0, e0), [e0, e1), ..., [e_last, inf)`` seconds."""
        bounds = [0.0, *edges_s, math.inf]
        out = []
        for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
            sel = (self.ages_s >= lo) & (self.ages_s < hi)
            n, ok = int(sel.sum()), int((sel & (self.outcomes == 0)).sum())
            out.append({"age_s": [lo, None if hi == math.inf else hi], "queries": n,
                        "correct": ok, "accuracy": ok / n if n else None})
        return out

    def to_json(self) -> dict[str, Any]:
        e = self.errors_m
        return {"queries": self.queries, "correct": self.correct, "incorrect": self.incorrect,
                "not_found": self.not_found, "accuracy": self.accuracy,
                "error_median_m": float(np.median(e)) if e.size else None,
                "error_p95_m": float(np.percentile(e, 95)) if e.size else None,
                "error_max_m": float(e.max()) if e.size else None,
                "errors_m": [round(float(v), 4) for v in e],
                "by_age": self.by_age(), "per_query": self.per_query.tolist()}


@dataclass
class SceneStats:
    """Scene-at-t, micro-averaged over query times.

    Attributes:
        queries: query times asked.
        true_positive: objects in both the method's and the raw frame.
        method_objects: objects in the method's frames (precision's denominator).
        raw_objects: objects in the raw frames (recall's denominator).
        no_frame: query times at which the method held no frame at all.
    """

    queries: int = 0
    true_positive: int = 0
    method_objects: int = 0
    raw_objects: int = 0
    no_frame: int = 0

    @property
    def precision(self) -> float:
        return self.true_positive / self.method_objects if self.method_objects else float("nan")

    @property
    def recall(self) -> float:
        return self.true_positive / self.raw_objects if self.raw_objects else float("nan")

    def to_json(self) -> dict[str, Any]:
        return {"queries": self.queries, "precision": self.precision, "recall": self.recall,
                "true_positive": self.true_positive, "method_objects": self.method_objects,
                "raw_objects": self.raw_objects, "no_frame": self.no_frame}


@dataclass
class PoseStats:
    """Pose-at-t: the method's newest pose against the raw one.

    Attributes:
        queries: query times at which the raw memory had a pose.
        missing: of those, the times the method had none.
        errors_m: (x, y) distances (m) of the others.
    """

    queries: int = 0
    missing: int = 0
    errors_m: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0))

    @property
    def median_m(self) -> float:
        return float(np.median(self.errors_m)) if self.errors_m.size else float("nan")

    @property
    def p95_m(self) -> float:
        return float(np.percentile(self.errors_m, 95)) if self.errors_m.size else float("nan")

    def to_json(self) -> dict[str, Any]:
        e = self.errors_m
        return {"queries": self.queries, "missing": self.missing, "median_m": self.median_m,
                "p95_m": self.p95_m, "max_m": float(e.max()) if e.size else None}


@dataclass
class QueryResult:
    """One method on one episode: what it kept and how the queries went.

    Attributes:
        kept_snapshots, raw_snapshots: per entity, snapshots held at the end / raw.
        kept_bytes, raw_bytes: per entity, stored bytes at the end / in the raw LTM.
        bytes_exact: ``kept_bytes`` read from the method's LTM (else estimated, see
            :class:`Lifetimes`).
        alive_share_bytes: per query time, the bytes alive then over the raw bytes recorded
            by then, both estimated with the raw mean bytes per snapshot of each entity. The
            kept shares above are the end's; this is the storage the queries were answered
            from (a reservoir is full from early on; uniform and online filters grow).
        peak_over_end: the most bytes the memory ever held (at any instant, between sleeps
            included) over what it holds at the end, both estimated the same way
            (:func:`peak_alive_nbytes`): 1 for a memory that only grows; above 1 where a
            budget was overshot between two sleeps.
    """

    episode: str
    method: str
    params: dict[str, Any]
    every_s: float
    tolerance_m: float
    kept_snapshots: dict[str, int]
    raw_snapshots: dict[str, int]
    kept_bytes: dict[str, int]
    raw_bytes: dict[str, int]
    bytes_exact: bool
    where: WhereStats
    scene: SceneStats
    pose: PoseStats
    online_s: float
    offline_s: float
    query_times_ns: Times = field(default_factory=lambda: np.zeros(0, np.int64), repr=False)
    alive_share_bytes: NDArray[np.float64] = field(default_factory=lambda: np.zeros(0),
                                                   repr=False)
    peak_over_end: float = float("nan")
    #: The history view of the same memory (:func:`history_lifetimes`), where asked for.
    history: QueryResult | None = field(default=None, repr=False)

    @property
    def mean_alive_share_bytes(self) -> float:
        """The byte share the memory held, averaged over the query times (estimated)."""
        a = self.alive_share_bytes
        return float(a.mean()) if a.size else float("nan")

    @property
    def share_snapshots(self) -> float:
        """Kept snapshots over raw ones, all entities."""
        raw = sum(self.raw_snapshots.values())
        return sum(self.kept_snapshots.values()) / raw if raw else float("nan")

    @property
    def share_bytes(self) -> float:
        """Kept stored bytes over the raw LTM's, all entities."""
        raw = sum(self.raw_bytes.values())
        return sum(self.kept_bytes.values()) / raw if raw else float("nan")

    def to_json(self) -> dict[str, Any]:
        def share(kept: Mapping[str, int], raw: Mapping[str, int]) -> dict[str, float]:
            return {e: kept.get(e, 0) / n if n else float("nan") for e, n in raw.items()}

        return {"episode": self.episode, "method": self.method, "params": self.params,
                "every_s": self.every_s, "tolerance_m": self.tolerance_m,
                "share_snapshots": self.share_snapshots, "share_bytes": self.share_bytes,
                "bytes_exact": self.bytes_exact,
                "share_snapshots_per_entity": share(self.kept_snapshots, self.raw_snapshots),
                "share_bytes_per_entity": share(self.kept_bytes, self.raw_bytes),
                "kept_snapshots": self.kept_snapshots, "kept_bytes": self.kept_bytes,
                "query_times_s": [round(int(t) / _NS_PER_S, 6) for t in self.query_times_ns],
                "alive_share_bytes": [round(float(v), 6) for v in self.alive_share_bytes],
                "mean_alive_share_bytes": self.mean_alive_share_bytes,
                "peak_over_end": self.peak_over_end,
                "where_last_seen": self.where.to_json(), "scene_at_t": self.scene.to_json(),
                "pose_at_t": self.pose.to_json(),
                "online_s": self.online_s, "offline_s": self.offline_s,
                "history": None if self.history is None else self.history.to_json()}


def evaluate(lifetimes: Lifetimes, raw: RawEpisode, detections: FrameDetections, *,
             every_s: float = 10.0, tolerance_m: float = 0.5,
             episode: str | None = None, history: bool = False) -> QueryResult:
    """Ask the three queries at every :func:`query_times` of the memory ``lifetimes`` leaves.

    * where-last-seen: at each time ``t``, for every object detected in a raw frame at or
      before ``t``: the newest frame alive at ``t`` in which the detector finds the object
      (on its reconstruction from the time it became one), then the robot's (x, y) from the
      newest pose alive at ``t`` at or before that frame's time, else the first alive after.
      The reference is the same on the raw episode. Correct within ``tolerance_m``
      (inclusive), incorrect farther, not found without an answer.
    * scene-at-t: the objects detected in the method's newest frame alive at ``t`` against
      those in the raw frame at or before ``t``; precision and recall summed over ``t``.
    * pose-at-t: the method's newest pose alive at ``t`` against the raw pose at or before
      ``t``: distances in (x, y).

    Args:
        lifetimes: the method's (any builder of this module, or by hand).
        raw: the episode.
        detections: :func:`detect_frames` of the episode.
        every_s: seconds between query times.
        tolerance_m: where-last-seen's tolerance (m).
        episode: a name for the result (default: the episode folder's).
        history: also ask the memory as it is at the end about every past query time (the
            same three queries on :func:`history_lifetimes`), in ``result.history``.
    """
    if history:
        result = evaluate(lifetimes, raw, detections, every_s=every_s,
                          tolerance_m=tolerance_m, episode=episode)
        past = history_lifetimes(lifetimes)
        if _never_forgets(lifetimes):  # its past is what it held live: the same answers
            result.history = replace(result, params=dict(past.params))
        else:
            result.history = evaluate(past, raw, detections, every_s=every_s,
                                      tolerance_m=tolerance_m, episode=episode)
        return result
    vid, pid = raw.vision_id, raw.pose_id
    frames = raw.times[vid]
    if not np.array_equal(detections.times, frames):
        raise ValueError("the detections are of another episode (frame times differ)")
    if set(lifetimes.entities) != set(raw.times):
        raise ValueError("the lifetimes cover other entities than the episode's")
    for eid, life in lifetimes.entities.items():
        if not np.array_equal(life.times, raw.times[eid]):
            raise ValueError(f"{eid}: the lifetimes' times are not the episode's")
    rebuilt = lifetimes.rebuilt
    if rebuilt is not None and rebuilt.objects != detections.objects:
        raise ValueError("the reconstructions were detected with other objects")
    found = detections.found
    queries = query_times(raw, every_s)
    vision, pose = lifetimes.entities[vid], lifetimes.entities[pid]
    reference = raw.lifetimes().entities

    # where-last-seen
    ref_idx = _last_sightings(reference[vid], found, None, queries)
    got_idx = _last_sightings(vision, found, rebuilt, queries)
    asked = ref_idx >= 0
    ref_xy, ref_has = _positions_at(reference[pid], raw.pose_xy, queries,
                                    frames[np.maximum(ref_idx, 0)], asked)
    asked &= ref_has
    got_xy, got_has = _positions_at(pose, raw.pose_xy, queries,
                                    frames[np.maximum(got_idx, 0)], asked & (got_idx >= 0))
    answered = asked & got_has
    err = np.hypot(*np.moveaxis(got_xy - ref_xy, -1, 0))
    ok = answered & (err <= tolerance_m)
    ages = (queries[:, None] - frames[np.maximum(ref_idx, 0)]) / _NS_PER_S
    outcome = np.where(ok, 0, np.where(answered, 1, 2)).astype(np.int8)
    where = WhereStats(int(asked.sum()), int(ok.sum()), int((answered & ~ok).sum()),
                       int((asked & ~answered).sum()), err[answered].astype(np.float64),
                       ages[asked].astype(np.float64), outcome[asked],
                       np.stack([asked.sum(axis=1), ok.sum(axis=1)], axis=1).astype(np.int64))

    # scene-at-t
    raw_frame = np.searchsorted(frames, queries, side="right") - 1
    has_raw = raw_frame >= 0
    raw_scene = np.where(has_raw[:, None], found[np.maximum(raw_frame, 0)], False)
    got_frame = _newest_alive(vision, queries)
    got_scene = np.zeros_like(raw_scene)
    held = got_frame >= 0
    got_scene[held] = _found_as_of(found, rebuilt, got_frame[held], queries[held])
    scene = SceneStats(int(has_raw.sum()), int((got_scene & raw_scene)[has_raw].sum()),
                       int(got_scene[has_raw].sum()), int(raw_scene[has_raw].sum()),
                       int((has_raw & ~held).sum()))

    # pose-at-t
    raw_pose = np.searchsorted(raw.times[pid], queries, side="right") - 1
    got_pose = _newest_alive(pose, queries)
    have = raw_pose >= 0
    both = have & (got_pose >= 0)
    d = raw.pose_xy[got_pose[both]] - raw.pose_xy[raw_pose[both]]
    pose_stats = PoseStats(int(have.sum()), int((have & ~both).sum()),
                           np.hypot(d[:, 0], d[:, 1]))

    alive_bytes = np.zeros(queries.size)
    raw_bytes = np.zeros(queries.size)
    for eid, life in lifetimes.entities.items():
        mean = raw.mean_nbytes(eid)
        for rows in _blocks(queries.size, life.times.size):
            q = queries[rows, None]
            alive = life.stored[None] & (life.times[None] <= q) & (q < life.died[None])
            alive_bytes[rows] += mean * alive.sum(axis=1)
        raw_bytes += mean * np.searchsorted(life.times, queries, side="right")
    alive_share = np.divide(alive_bytes, raw_bytes, out=np.full(queries.size, np.nan),
                            where=raw_bytes > 0)

    kept = {e: int(lt.kept.sum()) for e, lt in lifetimes.entities.items()}
    end_bytes = sum(raw.mean_nbytes(e) * n for e, n in kept.items())
    peak = peak_alive_nbytes(lifetimes, raw)
    name = episode if episode is not None else (raw.path.name if raw.path else "")
    return QueryResult(name, lifetimes.method, dict(lifetimes.params), every_s, tolerance_m,
                       kept, {e: int(t.size) for e, t in raw.times.items()},
                       {e: int(lifetimes.final_nbytes.get(e, 0)) for e in raw.times},
                       dict(raw.nbytes), lifetimes.bytes_exact, where, scene, pose_stats,
                       lifetimes.online_s, lifetimes.offline_s, queries, alive_share,
                       peak / end_bytes if end_bytes > 0 else float("nan"))


def peak_alive_nbytes(lifetimes: Lifetimes, raw: RawEpisode) -> float:
    """The most bytes the memory held at any instant, estimated at each entity's raw mean
    bytes per snapshot (as ``alive_share_bytes``): exact over the events, a snapshot counting
    from its time until it dies (a death at ``t`` counts before a birth at ``t``)."""
    times: list[NDArray[np.int64]] = []
    deltas: list[NDArray[np.float64]] = []
    for eid, life in lifetimes.entities.items():
        mean = raw.mean_nbytes(eid)
        born = life.times[life.stored]
        died = life.died[life.stored]
        died = died[died != NEVER]
        times += [born, died]
        deltas += [np.full(born.size, mean), np.full(died.size, -mean)]
    if not times:
        return 0.0
    t = np.concatenate(times)
    d = np.concatenate(deltas)
    order = np.lexsort((d, t))  # at equal times the deaths (negative) first
    level = np.cumsum(d[order])
    return float(level.max()) if level.size else 0.0


# --- accuracy against storage ----------------------------------------------------------------


@dataclass(frozen=True)
class CurveArea:
    """One method's accuracy–storage curve condensed (see :func:`storage_auc`).

    Attributes:
        area: the mean metric over log10(kept byte share) in ``[lo_share, hi_share]``.
        relative: ``area`` over the baseline's ``area`` on the same range.
        points: the curve's ``(share_bytes, metric)`` points, ascending in share.
    """

    method: str
    area: float
    relative: float
    lo_share: float
    hi_share: float
    points: tuple[tuple[float, float], ...]

    def to_json(self) -> dict[str, Any]:
        return {"method": self.method, "area": self.area, "relative": self.relative,
                "lo_share": self.lo_share, "hi_share": self.hi_share,
                "points": [list(p) for p in self.points]}


def where_accuracy(result: QueryResult) -> float:
    """The default metric of :func:`storage_auc`: where-last-seen accuracy."""
    return result.where.accuracy


def share_bytes_of(result: QueryResult) -> float:
    """The default size of :func:`storage_auc`: the kept byte share at the end."""
    return result.share_bytes


def _curve(results: Sequence[_R], metric: Callable[[_R], float],
           size: Callable[[_R], float]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    pts: dict[float, list[float]] = {}
    for r in results:
        s, m = size(r), metric(r)
        if s > 0 and math.isfinite(s) and math.isfinite(m):
            pts.setdefault(s, []).append(m)
    shares = np.array(sorted(pts), np.float64)
    return shares, np.array([float(np.mean(pts[s])) for s in sorted(pts)], np.float64)


def storage_auc(families: Mapping[str, Sequence[_R]], baseline: str = "uniform",
                metric: Callable[[_R], float] = where_accuracy,  # type: ignore[assignment]
                size: Callable[[_R], float] = share_bytes_of,  # type: ignore[assignment]
                ) -> dict[str, CurveArea]:
    """Area under metric-vs-kept-bytes for families of settings, relative to a baseline.

    Definition. For each method ``m`` (a family of settings, e.g. a threshold sweep), its
    points are ``(s, a)`` with ``s`` = ``size`` (> 0; default :attr:`QueryResult.share_bytes`,
    the kept bytes at the end; the curves also use the most bytes held at any time) and ``a`` =
    ``metric`` (where-last-seen accuracy by default); points at the same share are averaged.
    Its curve ``c_m(x)`` is the piecewise-linear interpolation of ``a`` in ``x = log10(s)``
    through those points, not extrapolated. The range is common to all methods:
    ``lo = max over methods of their smallest share``, ``hi = min over methods of their
    largest``. Then

        area_m = 1 / (log10 hi − log10 lo) · ∫ c_m(x) dx over [log10 lo, log10 hi],

    computed exactly by trapezoids over ``m``'s own points inside the range plus ``lo`` and
    ``hi`` (the curve is linear between them): the mean metric over the log-share range, in
    the metric's units (0–1 for accuracy). ``relative_m = area_m / area_baseline``; 1 means
    as good as uniform subsampling over the same storage range, above 1 better. If
    ``lo == hi`` the area is the curve's value there.

    Raises:
        ValueError: no ``baseline`` family, a family without a usable point, or no common
            range (``lo > hi``).
    """
    if baseline not in families:
        raise ValueError(f"no {baseline!r} family to compare with")
    curves = {name: _curve(rs, metric, size) for name, rs in families.items()}
    for name, (s, _) in curves.items():
        if s.size == 0:
            raise ValueError(f"{name}: no result with a positive share and a finite metric")
    lo = max(float(s[0]) for s, _ in curves.values())
    hi = min(float(s[-1]) for s, _ in curves.values())
    if lo > hi:
        raise ValueError(f"the methods' kept shares do not overlap (lo {lo:g} > hi {hi:g})")
    x_lo, x_hi = math.log10(lo), math.log10(hi)
    areas: dict[str, float] = {}
    for name, (s, a) in curves.items():
        x = np.log10(s)
        if x_hi == x_lo:
            areas[name] = float(np.interp(x_lo, x, a))
            continue
        grid = np.concatenate([[x_lo], x[(x > x_lo) & (x < x_hi)], [x_hi]])
        y = np.interp(grid, x, a)
        areas[name] = float(np.sum((y[1:] + y[:-1]) * np.diff(grid)) / 2.0 / (x_hi - x_lo))
    base = areas[baseline]
    return {name: CurveArea(name, areas[name], areas[name] / base if base else float("nan"),
                            lo, hi, tuple(zip(curves[name][0].tolist(), curves[name][1].tolist(),
                                              strict=True)))
            for name in families}

