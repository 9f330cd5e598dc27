"""Accuracy–storage curves and a held-out protocol.

The paper's end-of-episode task cannot tell content-based forgetting from uniform
subsampling, and "the most aggressive setting that stays 100 % correct" chosen on the episode
it is reported on is an oracle. This module measures every method with the queries over time
of :mod:`robolethe.eval.queries` and chooses parameters on training episodes only
(docs/decisions/015_judging_by_queries_over_time.md).

**Settings** (:class:`Setting`) are grouped in *families*, one curve each:

* ``uniform`` and ``reservoir`` (entity-balanced reservoir sampling), swept over byte shares
  (:data:`DEFAULT_SHARES`, log-spaced);
* ``table1-1`` … ``table1-5``: each mechanism of the paper over its grid
  (:data:`~robolethe.eval.rows.GRIDS`, plus the paper's value);
* ``table1-6`` … ``table1-16``: the combination rows, moved along their *diagonal*: every
  mechanism takes the grid value ``k`` steps from the paper's (``k`` in :data:`COMBO_STEPS`,
  ``k = 0`` is the paper's setting, positive is more aggressive);
* ``policy:NAME``: any extra policy (preset name or TOML; the budget presets plug in here),
  one point each, or a named family of them (:func:`policy_settings`);
* ``budget fill=C``: budgeted forgetting as a robot owner runs it (:func:`budget_settings`,
  :func:`fill_policy`): the memory may hold ``share`` of the episode's raw bytes (absolute
  caps, as "this robot may use 20 GB", split per entity as the recording splits its bytes);
  the online stage keeps ``C · share`` of each entity's snapshots (adaptive similarity at
  that rate), and a sleep every :data:`BUDGET_SLEEP_S` seconds evicts the least valuable
  snapshots down to the caps. ``C = 1`` is a pure rate (the memory grows as uniform's does);
  ``C > 1`` fills the caps early and then forgets by value, as a reservoir fills and then
  forgets at random. Between two sleeps the memory may exceed its cap by up to ``C · share``
  of that interval's raw bytes; each point reports the peak it reached (``peak_over_end``).

**One episode** (:func:`run_episode`, the unit a process pool parallelises) is read once:
the raw times and poses (:func:`~robolethe.eval.queries.load_raw`), the detector's matrix
(:func:`~robolethe.eval.queries.detect_frames`, cached in the episode folder) and, if any
setting replays, the decoded stream. Every setting becomes lifetimes and one
:func:`~robolethe.eval.queries.evaluate` (queries every ``every_s``; policies with offline
steps sleep every ``sleep_every_s``), plus uniform subsampling at the same kept bytes on the
same episode. A Table I row runs in two stages that are exactly its full replay
(:func:`row_lifetimes`): the online filters once per distinct online setting (their verdicts
do not depend on sleeps or flushes), then the offline steps on the stream of what the online
stage stored, sleeping at the same times. Latent rows need a trained encoder; without one
they are skipped and listed as such. The encoder is wrapped so that each distinct frame is
encoded once per process (:func:`caching_encoder`).

**Across episodes** (:func:`combine`, pure: it reads only the points): the area under each
metric against kept bytes relative to uniform's (:func:`~robolethe.eval.queries.storage_auc`
per episode, method against uniform on their common range), and the held-out protocol
(:func:`choose`, :func:`held_out`, :func:`table1`): for each family and criterion the most
aggressive setting (smallest mean kept share of snapshots on the training episodes, the
paper's size measure) that reaches the target on *every* training episode; reported on each
test episode beside uniform at the same bytes. For Table I also the per-episode "oracle" and
leave-one-episode-out.

Shares are fractions in [0, 1]; times in the results are wall seconds.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np

from robolethe.eval import queries as Q
from robolethe.eval.rows import GRIDS, OFFLINE, ONLINE, ROWS, policy_for
from robolethe.policy import Policy

__all__ = [
    "AUC_METRICS",
    "BUDGET_FILLS",
    "BUDGET_SHARES",
    "BUDGET_SLEEP_S",
    "COMBO_STEPS",
    "CURVE_ROWS",
    "DEFAULT_SHARES",
    "METRICS",
    "TARGETS",
    "Metric",
    "Setting",
    "budget_settings",
    "caching_encoder",
    "choose",
    "combine",
    "default_settings",
    "fill_policy",
    "fill_rates",
    "held_out",
    "metrics_of",
    "peak_auc",
    "policy_settings",
    "row_lifetimes",
    "row_settings",
    "run_curves",
    "run_episode",
    "share_caps",
    "share_settings",
    "table1",
]

_NS_PER_S: Final[int] = 1_000_000_000

#: Byte shares of uniform and reservoir: 0.25 % to 100 %, log-spaced (14 points). The upper
#: end reaches decay's shares (~50 %), so every family overlaps uniform's curve.
DEFAULT_SHARES: Final[tuple[float, ...]] = tuple(
    float(f"{s:.4g}") for s in np.geomspace(0.0025, 1.0, 14))
#: Grid steps of a combination row's diagonal around the paper's values (+ = more aggressive).
COMBO_STEPS: Final[tuple[int, ...]] = (-2, -1, 0, 1, 2)
#: Table I rows drawn as curves (the other rows are marked at the paper's setting).
CURVE_ROWS: Final[tuple[int, ...]] = (1, 2, 3, 4, 5, 16)
#: Default held-out criteria: where-last-seen over time ≥ 99 %, the paper's task at 100 %.
TARGETS: Final[dict[str, float]] = {"where": 0.99, "end": 1.0}
#: The kept-share measure "most aggressive" minimises (the paper counts snapshots).
SIZE: Final[str] = "share_snapshots"
#: Byte budgets of the budget families (shares of the episode's raw bytes): 0.25 % to 20 %.
BUDGET_SHARES: Final[tuple[float, ...]] = (0.0025, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2)
#: Fill factors C of the budget families: online keeps C × the budget's share; the report
#: picks one on the training episodes (C = 1 would be the plain rate: the memory grows as
#: uniform's; docs/decisions/009_one_cap_per_entity.md).
BUDGET_FILLS: Final[tuple[float, ...]] = (2.0, 4.0)
#: Episode seconds between the trimming sleeps of a budget setting. Between two sleeps the
#: memory holds its cap plus what the online stage kept since the last one, so the longer
#: the interval, the higher its peak (docs/decisions/009_one_cap_per_entity.md).
BUDGET_SLEEP_S: Final[float] = 2.0


# --- metrics ---------------------------------------------------------------------------------


def _end(r: Q.QueryResult) -> float:
    """The paper's task: where-last-seen at the episode's end (the last query time)."""
    pq = r.where.per_query
    if pq.shape[0] == 0 or int(pq[-1, 0]) == 0:
        return float("nan")
    return int(pq[-1, 1]) / int(pq[-1, 0])


def _scene_f1(r: Q.QueryResult) -> float:
    s = r.scene
    denominator = s.method_objects + s.raw_objects
    return 2 * s.true_positive / denominator if denominator else float("nan")


@dataclass(frozen=True)
class Metric:
    """A number per :class:`~robolethe.eval.queries.QueryResult`.

    Attributes:
        key: its name in the results.
        label: for plots and tables.
        higher_is_better: ``False`` for errors (a target is then a maximum).
        of: the function.
    """

    key: str
    label: str
    higher_is_better: bool
    of: Callable[[Q.QueryResult], float]

    def passes(self, value: float, target: float) -> bool:
        """Whether ``value`` reaches ``target`` (NaN never does)."""
        if not math.isfinite(value):
            return False
        return value >= target if self.higher_is_better else value <= target


METRICS: Final[dict[str, Metric]] = {m.key: m for m in (
    Metric("where", "where-last-seen accuracy (queries over time)", True,
           lambda r: r.where.accuracy),
    Metric("end", "end-of-episode task accuracy (the paper's)", True, _end),
    Metric("scene_f1", "scene-at-t F1", True, _scene_f1),
    Metric("scene_recall", "scene-at-t recall", True, lambda r: r.scene.recall),
    Metric("scene_precision", "scene-at-t precision", True, lambda r: r.scene.precision),
    Metric("pose_median_m", "pose-at-t median error (m)", False, lambda r: r.pose.median_m),
    Metric("pose_p95_m", "pose-at-t 95th-percentile error (m)", False, lambda r: r.pose.p95_m),
    Metric("history_where", "history: where-last-seen at every past time, final memory", True,
           lambda r: r.history.where.accuracy if r.history else float("nan")),
    Metric("history_pose_p95_m", "history: pose-at-t 95th-percentile error (m)", False,
           lambda r: r.history.pose.p95_m if r.history else float("nan")),
)}
#: The metrics condensed into an area relative to uniform's.
AUC_METRICS: Final[tuple[str, ...]] = ("where", "end", "scene_f1", "pose_p95_m",
                                       "history_where")


def metrics_of(result: Q.QueryResult) -> dict[str, float]:
    """Every :data:`METRICS` value of one result."""
    return {k: float(m.of(result)) for k, m in METRICS.items()}


# --- settings --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Setting:
    """One point of a family's curve.

    Attributes:
        family: the curve it belongs to (``uniform``, ``reservoir``, ``table1-N``,
            ``policy:NAME``).
        key: unique over all settings (a point's name in the results).
        kind: ``uniform``, ``reservoir``, ``row``, ``policy`` or ``budget``.
        params: ``{"share": s}`` for uniform and reservoir; mechanism → value for a row;
            ``{"share": s, "fill": C}`` for a budget (:func:`fill_policy`).
        row: the Table I row (kind ``row``).
        policy: preset name or TOML path (kind ``policy``).
        paper: the paper's Table I setting of its row.
        seed: the reservoir's seed.
    """

    family: str
    key: str
    kind: str
    params: Mapping[str, float] = field(default_factory=dict)
    row: int | None = None
    policy: str | None = None
    paper: bool = False
    seed: int = 0

    def __post_init__(self) -> None:
        if self.kind not in ("uniform", "reservoir", "row", "policy", "budget"):
            raise ValueError(f"{self.key}: unknown kind {self.kind!r}")
        if self.kind == "budget" and not (0 < self.params.get("share", -1) <= 1
                                          and self.params.get("fill", 0) >= 1):
            raise ValueError(f"{self.key}: a budget needs a share in (0, 1] and a fill >= 1")
        if self.kind == "row" and self.row not in ROWS:
            raise ValueError(f"{self.key}: a row setting needs a Table I row, got {self.row!r}")
        if self.kind == "policy" and not self.policy:
            raise ValueError(f"{self.key}: a policy setting needs a policy")
        if self.kind in ("uniform", "reservoir") and not 0 <= self.params.get("share", -1) <= 1:
            raise ValueError(f"{self.key}: a share in [0, 1] is needed")

    def needs_encoder(self) -> bool:
        """Whether the setting encodes images (a latent row, a policy with encoding)."""
        if self.kind == "row":
            return "latent" in ROWS[self.row or 0].params
        if self.kind == "policy":
            pol = Policy.load(self.policy or "")
            return any(r.offline.encoding is not None for r in pol.rules)
        return False

    def to_json(self) -> dict[str, Any]:
        return {"family": self.family, "key": self.key, "kind": self.kind,
                "params": dict(self.params), "row": self.row, "policy": self.policy,
                "paper": self.paper, "seed": self.seed}

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> Setting:
        return cls(d["family"], d["key"], d["kind"], dict(d.get("params", {})), d.get("row"),
                   d.get("policy"), bool(d.get("paper", False)), int(d.get("seed", 0)))


def share_settings(kind: str, shares: Iterable[float] = DEFAULT_SHARES, seed: int = 0,
                   family: str | None = None) -> list[Setting]:
    """Uniform (``kind="uniform"``) or reservoir (``"reservoir"``) at each byte share."""
    fam = family or kind
    out = []
    for s in sorted({float(x) for x in shares}):
        out.append(Setting(fam, f"{fam} share={s:.4g}", kind, {"share": s}, seed=seed))
    return out


def budget_settings(shares: Iterable[float] = BUDGET_SHARES,
                    fills: Iterable[float] = BUDGET_FILLS,
                    sleep_s: float = BUDGET_SLEEP_S) -> list[Setting]:
    """Budgeted forgetting at each byte budget, one family per fill factor
    (:func:`fill_policy`), sleeping every ``sleep_s`` seconds of the episode."""
    out = []
    extra = "" if sleep_s == BUDGET_SLEEP_S else f" sleep={sleep_s:g}s"
    for c in sorted({float(x) for x in fills}):
        fam = f"budget fill={c:g}{extra}"
        for s in sorted({float(x) for x in shares}):
            params = {"share": s, "fill": c}
            if extra:
                params["sleep_s"] = float(sleep_s)
            out.append(Setting(fam, f"{fam} share={s:.4g}", "budget", params))
    return out


def fill_rates(raw: Q.RawEpisode) -> dict[str, float]:
    """Per entity, its recording rate (Hz): what a robot owner knows of the sensors (the
    camera's frame rate, the state's publish rate)."""
    rates: dict[str, float] = {}
    for eid, times in raw.times.items():
        if times.size > 1:
            rates[str(eid)] = (times.size - 1) / ((int(times[-1]) - int(times[0])) / _NS_PER_S)
    return rates


def fill_policy(caps: Mapping[str, int], online_share: float, rates_hz: Mapping[str, float],
                name: str = "budget", coverage: float | None = None,
                age_decay: float | None = None, last_seen: float | None = None) -> Policy:
    """A budget policy: entity ``e`` may store at most ``caps[e]`` bytes (the whole memory
    their sum); online, each entity keeps ``online_share`` of its snapshots by novelty (Eq. 1
    with ``d_min = "auto"``: MSE against the last two kept; the ``image`` field of a
    ``Vision`` entity, every field of another), given as its rule's rate ``online_share ×
    rates_hz[e] × 3600`` snapshots per hour; a sleep evicts by value down to each cap.

    One cap per entity, not one for the whole memory: under a single cap the eviction weighs
    a joint state against a camera frame in units of each one's mean snapshot, so it thins
    the robot state as readily as the images while that frees almost no bytes, and answers
    land far off for want of a pose near the frame (docs/decisions/009_one_cap_per_entity.md).

    ``coverage``, ``age_decay``: each cap's coverage trace ratio and the eviction value's age
    decay (:class:`robolethe.budget.Budget`; ``None``: off, and the default 0.5);
    ``last_seen``: a ``Vision`` cap's place size for eviction by what a frame last shows
    (``None``: off).

    Raises:
        ValueError: a cap below one byte, a share outside (0, 1], no entity, an entity
            without a rate, a bad rate.
    """
    if not 0 < online_share <= 1:
        raise ValueError(f"need an online share in (0, 1], got {online_share!r}")
    if not caps:
        raise ValueError("no entity to keep: give each entity's cap")
    rules = []
    for eid, cap in sorted(caps.items()):
        hz = rates_hz.get(eid)
        if cap < 1:
            raise ValueError(f"{eid}: a cap must be at least one byte, got {cap!r}")
        if hz is None or not (hz > 0 and math.isfinite(hz)):
            raise ValueError(f"{eid}: a recording rate must be a positive number, got {hz!r}")
        compared = '\nfields = ["image"]' if eid.startswith("Vision") else ""
        cover = (f"\ncoverage = {coverage!r}" if coverage is not None else "") + (
            f"\nage_decay = {age_decay!r}" if age_decay is not None else "") + (
            f"\nlast_seen = {last_seen!r}" if last_seen is not None and eid.startswith("Vision")
            else "")
        rules.append(f"""
[[rule]]
match = "{eid}"
[rule.budget]
bytes = {int(cap)}
snapshots_per_hour = {online_share * hz * 3600.0:.6g}{cover}
[rule.online.similarity]
d_min = "auto"
distance = "mse"
n = 2{compared}
""")
    total = sum(int(c) for c in caps.values())
    text = (f'name = "{name}"\n'
            f'description = "at most {total} bytes, split per entity; online keeps '
            f'{100 * online_share:.3g} % of each stream by novelty; sleep forgets by value '
            'down to each cap"\n'
            f"[budget]\nbytes = {total}\n" + "".join(rules))
    return Policy.from_toml(text, origin=name)


def _cap_below_a_snapshot(raw: Q.RawEpisode, share: float) -> str | None:
    """Why a budget at ``share`` cannot run on this episode (an entity's cap smaller than its
    mean snapshot: only an empty memory would meet it), or None."""
    for eid, cap in share_caps(raw, share).items():
        mean = raw.mean_nbytes(eid)
        if cap < mean:
            return (f"the cap of {eid} ({cap} B) is smaller than one of its snapshots "
                    f"({mean:.0f} B on average): the episode is too short for this budget")
    return None


def share_caps(raw: Q.RawEpisode, share: float) -> dict[str, int]:
    """Per entity, ``share`` of its raw bytes (at least one byte): the cap split as the
    recording splits its bytes."""
    return {str(e): max(1, round(share * n)) for e, n in raw.nbytes.items()}


def _params_text(params: Mapping[str, float]) -> str:
    return " ".join(f"{k}={v:g}" for k, v in params.items())


def row_settings(number: int, grids: Mapping[str, Sequence[float]] = GRIDS,
                 steps: Sequence[int] = COMBO_STEPS) -> list[Setting]:
    """The settings of Table I row ``number``.

    A single mechanism (rows 1–5) takes every grid value and the paper's. A combination
    (rows 6–16) moves along its diagonal: with each mechanism's values ``grid ∪ {paper}``
    sorted, step ``k`` takes for every mechanism the value ``k`` places from the paper's
    (clipped at the grid's ends; duplicates dropped). ``k = 0`` is the paper's setting.
    """
    row = ROWS[number]
    family = f"table1-{number}"
    values = {m: sorted({float(v) for v in grids[m]} | {float(row.params[m])})
              for m in row.mechanisms}
    combos: list[dict[str, float]] = []
    if len(row.mechanisms) == 1:
        (mech,) = row.mechanisms
        combos = [{mech: v} for v in values[mech]]
    else:
        for k in sorted(set(steps) | {0}):
            combo = {}
            for m in row.mechanisms:
                i = values[m].index(float(row.params[m])) + k
                combo[m] = values[m][min(max(i, 0), len(values[m]) - 1)]
            if combo not in combos:
                combos.append(combo)
    paper = {m: float(v) for m, v in row.params.items()}
    return [Setting(family, f"{family} {_params_text(c)}", "row", c, number, paper=c == paper)
            for c in combos]


def policy_settings(policies: Iterable[str | os.PathLike[str]], family: str | None = None
                    ) -> list[Setting]:
    """Extra policies: each its own family ``policy:NAME``, or all in ``family`` (e.g. one
    budget policy at several budgets)."""
    out = []
    for p in policies:
        name = Policy.load(str(p)).name
        fam = family or f"policy:{name}"
        out.append(Setting(fam, f"{fam} {name}" if family else fam, "policy", {},
                           policy=str(p)))
    return out


def default_settings(*, shares: Iterable[float] = DEFAULT_SHARES,
                     rows: Iterable[int] = tuple(ROWS),
                     grids: Mapping[str, Sequence[float]] = GRIDS,
                     steps: Sequence[int] = COMBO_STEPS,
                     policies: Iterable[str | os.PathLike[str]] = (),
                     reservoir_seed: int = 0,
                     budget_shares: Iterable[float] = BUDGET_SHARES,
                     budget_fills: Iterable[float] = BUDGET_FILLS) -> list[Setting]:
    """Uniform, reservoir, the Table I rows ``rows``, the budget families (none if
    ``budget_shares`` or ``budget_fills`` is empty) and the extra ``policies``."""
    shares = tuple(shares)
    out = share_settings("uniform", shares) + share_settings("reservoir", shares,
                                                               reservoir_seed)
    for number in sorted(set(rows)):
        out += row_settings(number, grids, steps)
    budget_shares, budget_fills = tuple(budget_shares), tuple(budget_fills)
    if budget_shares and budget_fills:
        out += budget_settings(budget_shares, budget_fills)
    out += policy_settings(policies)
    keys = [s.key for s in out]
    if len(set(keys)) != len(keys):
        raise ValueError("two settings have the same key")
    return out


# --- lifetimes -------------------------------------------------------------------------------


def caching_encoder(model: Any) -> Any:
    """``model`` (a :class:`~robolethe.encoders.wae.TrainedEncoder` or its file) that encodes
    each distinct frame once: every latent setting's sleeps encode the same raw frames.

    The cache is keyed by the frame's bytes, so it holds only identical inputs; a frame's
    latent is the one of the batch that first encoded it (eval-mode networks: a frame's
    encoding does not depend on its batch, up to floating-point summation order).
    """
    from robolethe.encoders.wae import TrainedEncoder

    base = model if isinstance(model, TrainedEncoder) else TrainedEncoder.load(model)

    class CachingEncoder(TrainedEncoder):
        def __init__(self, inner: TrainedEncoder) -> None:
            super().__init__(inner.config, inner.encoder, inner.decoder, inner.train_info,
                             inner.num_threads)
            self.cache: dict[bytes, np.ndarray] = {}
            self.encoded = 0
            self.reused = 0

        def encode(self, images: np.ndarray | Sequence[np.ndarray],
                   batch_size: int = 256) -> np.ndarray:
            frames = [np.ascontiguousarray(f) for f in images]
            keys = [hashlib.blake2b(f.tobytes(), digest_size=16,
                                    person=str(f.shape).encode()[:16]).digest()
                    for f in frames]
            first: dict[bytes, int] = {}
            for i, k in enumerate(keys):
                if k not in self.cache:
                    first.setdefault(k, i)
            if first:
                z = super().encode([frames[i] for i in first.values()], batch_size)
                for k, row in zip(first, z, strict=True):
                    self.cache[k] = row
            self.encoded += len(first)
            self.reused += len(frames) - len(first)
            if not frames:
                return np.zeros((0, self.latent_dim), np.float32)
            return np.stack([self.cache[k] for k in keys])

    return CachingEncoder(base)


Stream = Sequence[tuple[str, Any]]


@dataclass
class _OnlineStage:
    lifetimes: Q.Lifetimes
    wall_s: float
    uses: int = 0


def row_lifetimes(raw: Q.RawEpisode, stream: Stream, number: int, params: Mapping[str, float],
                  *, sleep_every_s: float = 60.0, encoder: Any = None, capacity: int = 100,
                  detector: Q.FrameDetector | None = None,
                  online_cache: dict[str, _OnlineStage] | None = None,
                  method: str | None = None) -> tuple[Q.Lifetimes, str | None]:
    """Table I row ``number`` with ``params`` on an episode, in two stages.

    1. The online filters (``policy_for(row, params, only=ONLINE)``) replay the whole stream
       once per distinct online policy (cached in ``online_cache``): their verdicts depend on
       the snapshots alone, not on flushes or sleeps.
    2. The offline steps (``policy_for(row, params, only=OFFLINE)``) run on the stream of
       what stage 1 stored, through :func:`~robolethe.eval.queries.policy_lifetimes`, which
       sleeps every ``sleep_every_s`` as the full replay does (also after the last stored
       snapshot, up to the episode's end).

    The result equals ``policy_lifetimes(raw, policy_for(row, params))`` (a test checks it);
    ``online_s`` is stage 1's filter time, ``offline_s`` the sleeps'.

    Returns:
        The lifetimes and the online stage's key in ``online_cache`` (``None`` if the row has
        no online mechanism or the full policy replayed).
    """
    row = ROWS[number]
    p = {m: float(v) for m, v in params.items()}
    name = method or f"table1-{number} {_params_text(p)}"
    cache = online_cache if online_cache is not None else {}
    common: dict[str, Any] = {"row": number, "params": p, "capacity": capacity}
    if row.offline:
        common["sleep_every_s"] = sleep_every_s

    sub: Stream = stream
    on: Q.Lifetimes | None = None
    key = None
    if row.online:
        on_policy = policy_for(row, p, only=ONLINE)
        key = on_policy.signature()
        if key not in cache:
            start = time.perf_counter()
            life = Q.policy_lifetimes(raw, on_policy, stream=stream, capacity=capacity,
                                      shortcut=False)
            cache[key] = _OnlineStage(life, time.perf_counter() - start)
        stage = cache[key]
        stage.uses += 1
        on = stage.lifetimes
        if not row.offline:
            return Q.Lifetimes(name, common, dict(on.entities), dict(on.final_nbytes), True,
                               on.online_s, 0.0), key
        kept = {e: set(life.times[life.stored].tolist()) for e, life in on.entities.items()}
        sub = [(e, s) for e, s in stream if s.time_ns in kept[e]]
    off = Q.policy_lifetimes(raw, policy_for(row, p, only=OFFLINE), stream=sub,
                             sleep_every_s=sleep_every_s, encoder=encoder, capacity=capacity,
                             detector=detector)
    return Q.Lifetimes(name, common, off.entities, off.final_nbytes, True,
                       on.online_s if on is not None else 0.0, off.offline_s, off.sleeps_ns,
                       off.rebuilt), key


# --- one episode -----------------------------------------------------------------------------


def _detector_for(directory: Path) -> Q.FrameDetector:
    from robolethe.episode import EPISODE_JSON
    from robolethe.eval.detector import ObjectModel

    meta = json.loads((directory / EPISODE_JSON).read_text())
    return Q.FrameDetector.colour_pairs([ObjectModel.from_json(o) for o in meta["objects"]])


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _point(setting: Setting, result: Q.QueryResult, wall: Mapping[str, Any],
           uniform: Q.QueryResult | None) -> dict[str, Any]:
    w = result.where
    end_q, end_ok = (int(w.per_query[-1, 0]), int(w.per_query[-1, 1])) if w.per_query.size \
        else (0, 0)
    data = result.to_json()
    return {
        "episode": result.episode, "family": setting.family, "key": setting.key,
        "kind": setting.kind, "row": setting.row, "params": dict(setting.params),
        "policy": setting.policy, "paper": setting.paper,
        "share_bytes": result.share_bytes, "share_snapshots": result.share_snapshots,
        "mean_alive_share_bytes": _finite(result.mean_alive_share_bytes),
        "peak_over_end": _finite(result.peak_over_end),
        "bytes_exact": result.bytes_exact,
        "share_snapshots_per_entity": data["share_snapshots_per_entity"],
        "share_bytes_per_entity": data["share_bytes_per_entity"],
        "metrics": {k: _finite(v) for k, v in metrics_of(result).items()},
        "where": {k: v for k, v in data["where_last_seen"].items() if k != "errors_m"},
        "end": {"queries": end_q, "correct": end_ok},
        "scene": data["scene_at_t"], "pose": data["pose_at_t"],
        "online_s": result.online_s, "offline_s": result.offline_s,
        "wall": dict(wall),
        "uniform_same_bytes": None if uniform is None else {
            "share_bytes": uniform.share_bytes, "share_snapshots": uniform.share_snapshots,
            "metrics": {k: _finite(v) for k, v in metrics_of(uniform).items()}},
    }


def _auc(by_family: Mapping[str, Sequence[Q.QueryResult]]) -> dict[str, dict[str, Any]]:
    """Per metric and family: storage_auc of the family against uniform on their overlap."""
    out: dict[str, dict[str, Any]] = {}
    uniform = by_family.get("uniform")
    for key in AUC_METRICS:
        metric = METRICS[key].of
        per: dict[str, Any] = {}
        for family, results in by_family.items():
            if uniform is None:
                per[family] = {"error": "no uniform family to compare with"}
                continue
            pair = {"uniform": uniform} if family == "uniform" else \
                {"uniform": uniform, family: results}
            try:
                areas = Q.storage_auc(pair, metric=metric)
            except ValueError as err:
                per[family] = {"error": str(err)}
                continue
            area, base = areas[family], areas["uniform"]
            # An error metric's uniform area can be 0 (relative undefined): the difference
            # (method minus uniform, in the metric's units) is always defined.
            per[family] = {**area.to_json(), "relative": _finite(area.relative),
                           "uniform_area": base.area, "difference": area.area - base.area}
            reservoir = by_family.get("reservoir")
            if reservoir is not None and family not in ("uniform", "reservoir"):
                # The same against reservoir sampling, on the overlap of those two curves.
                try:
                    vs = Q.storage_auc({"reservoir": reservoir, family: results},
                                       baseline="reservoir", metric=metric)
                except ValueError:
                    continue
                per[family]["relative_reservoir"] = _finite(vs[family].relative)
                per[family]["difference_reservoir"] = vs[family].area - vs["reservoir"].area
        out[key] = per
    return out


def run_episode(episode: str | os.PathLike[str], settings: Sequence[Setting], *,
                encoder: Any = None, detector: Q.FrameDetector | None = None,
                every_s: float = 10.0, sleep_every_s: float = 60.0, tolerance_m: float = 0.5,
                capacity: int = 100, progress: bool = False,
                log: Callable[[str], Any] | None = None) -> dict[str, Any]:
    """Every setting on one episode: its points, the areas against uniform, the timings.

    Args:
        episode: an episode folder (``raw.ltm``; ``episode.json`` for the detector unless
            ``detector`` is given).
        settings: what to run (:func:`default_settings`).
        encoder: trained encoder (object or model file) for latent rows; ``None`` skips them,
            each listed under ``skipped`` with the reason.
        detector: default: a colour-pair detector of the episode's objects.
        every_s: seconds between query times.
        sleep_every_s: episode seconds between sleeps of policies with offline steps.
        tolerance_m: where-last-seen's tolerance.
        capacity: working-memory capacity (snapshots per entity) of the replays.
        log: called with a line per setting.

    Returns:
        A JSON-able part: ``episode`` (facts), ``points`` (one per setting run),
        ``skipped``, ``auc`` (metric → family → area, per :func:`_auc`) and ``timings``.
        :func:`combine` merges the parts of several episodes.
    """
    t_start, cpu_start = time.perf_counter(), time.process_time()
    folder = Path(episode)
    timings: dict[str, Any] = {}
    start = time.perf_counter()
    raw = Q.load_raw(folder)
    timings["load_raw_s"] = time.perf_counter() - start
    det = detector if detector is not None else _detector_for(folder)
    start = time.perf_counter()
    detections = Q.detect_frames(raw, det, progress=progress)
    timings["detect_s"] = time.perf_counter() - start

    skipped: list[dict[str, Any]] = []
    runnable: list[Setting] = []
    for s in settings:
        if encoder is None and s.needs_encoder():
            skipped.append({"family": s.family, "key": s.key,
                            "reason": "needs a trained encoder (none given)"})
        elif s.kind == "budget" and (small := _cap_below_a_snapshot(raw, s.params["share"])):
            skipped.append({"family": s.family, "key": s.key, "reason": small})
        else:
            runnable.append(s)
    model = caching_encoder(encoder) if encoder is not None and any(
        s.needs_encoder() for s in runnable) else None

    stream: list[tuple[str, Any]] = []
    if any(s.kind in ("row", "policy", "budget") for s in runnable):
        from robolethe.episode import iter_episode

        start = time.perf_counter()
        stream = list(iter_episode(folder, with_data=True))
        timings["stream_s"] = time.perf_counter() - start

    name = folder.name
    online: dict[str, _OnlineStage] = {}
    points: list[dict[str, Any]] = []
    by_family: dict[str, list[Q.QueryResult]] = {}
    for s in runnable:
        start, cpu = time.perf_counter(), time.process_time()
        online_key = None
        if s.kind == "uniform":
            life = Q.uniform_lifetimes(raw, s.params["share"], method=s.key)
        elif s.kind == "reservoir":
            life = Q.reservoir_lifetimes(raw, s.params["share"], seed=s.seed, method=s.key)
        elif s.kind == "row":
            life, online_key = row_lifetimes(
                raw, stream, s.row or 0, s.params, sleep_every_s=sleep_every_s,
                encoder=model, capacity=capacity, detector=det, online_cache=online,
                method=s.key)
        elif s.kind == "budget":
            share, fill = s.params["share"], s.params["fill"]
            pol = fill_policy(share_caps(raw, share), min(1.0, fill * share),
                              fill_rates(raw), name=s.key)
            life = Q.policy_lifetimes(raw, pol, stream=stream,
                                      sleep_every_s=s.params.get("sleep_s", BUDGET_SLEEP_S),
                                      encoder=model, capacity=capacity, detector=det)
            life.method = s.key
        else:
            life = Q.policy_lifetimes(raw, s.policy or "", stream=stream,
                                      sleep_every_s=sleep_every_s, encoder=model,
                                      capacity=capacity, detector=det, sightings=detections)
            life.method = s.key
        life_s, life_cpu = time.perf_counter() - start, time.process_time() - cpu
        start = time.perf_counter()
        result = Q.evaluate(life, raw, detections, every_s=every_s, tolerance_m=tolerance_m,
                            episode=name, history=True)
        eval_s = time.perf_counter() - start
        uniform = None
        uniform_s = 0.0
        if s.kind != "uniform":
            start = time.perf_counter()
            share = min(1.0, max(0.0, result.share_bytes))
            uniform = Q.evaluate(Q.uniform_lifetimes(raw, share), raw, detections,
                                 every_s=every_s, tolerance_m=tolerance_m, episode=name)
            uniform_s = time.perf_counter() - start
        first_use = online_key is not None and online[online_key].uses == 1
        wall = {"lifetimes_s": life_s, "lifetimes_cpu_s": life_cpu, "evaluate_s": eval_s,
                "uniform_s": uniform_s,
                "online_stage": online_key,
                "online_stage_s": online[online_key].wall_s if online_key else 0.0,
                "online_stage_shared": online_key is not None and not first_use}
        points.append(_point(s, result, wall, uniform))
        by_family.setdefault(s.family, []).append(result)
        if log is not None:
            m = metrics_of(result)
            log(f"{name}: {s.key:<46} bytes {100 * result.share_bytes:7.3f} % snaps "
                f"{100 * result.share_snapshots:7.3f} % where {100 * m['where']:6.2f} % end "
                f"{100 * m['end']:6.2f} % ({life_s:.1f} s + {eval_s:.2f} s)")
    stream.clear()
    timings["online_stages"] = {k: {"wall_s": v.wall_s, "uses": v.uses,
                                    "online_s": v.lifetimes.online_s}
                                for k, v in online.items()}
    if model is not None:
        timings["encoder_frames_encoded"] = model.encoded
        timings["encoder_frames_reused"] = model.reused
    timings["total_s"] = time.perf_counter() - t_start
    timings["total_cpu_s"] = time.process_time() - cpu_start
    timings["load_average"] = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    return {
        "episode": {"name": name, "dir": str(folder),
                    "duration_s": (raw.end_ns - raw.start_ns) / _NS_PER_S,
                    "objects": len(det.objects),
                    "objects_seen": int(detections.found.any(axis=0).sum()),
                    "raw_snapshots": {e: int(t.size) for e, t in raw.times.items()},
                    "raw_bytes": dict(raw.nbytes)},
        "settings": [s.to_json() for s in settings],
        "points": points, "skipped": skipped, "auc": {name: _auc(by_family)},
        "timings": {name: timings},
    }


# --- several episodes ------------------------------------------------------------------------


def _run_part(args: tuple[str, list[dict[str, Any]], dict[str, Any]]) -> dict[str, Any]:
    directory, settings, options = args
    return run_episode(directory, [Setting.from_json(s) for s in settings], **options)


def run_curves(episodes: Sequence[str | os.PathLike[str]], settings: Sequence[Setting], *,
               train: Sequence[str] | None = None, test: Sequence[str] | None = None,
               targets: Mapping[str, float] = TARGETS, jobs: int = 1,
               encoder: str | os.PathLike[str] | None = None,
               parts_dir: str | os.PathLike[str] | None = None,
               every_s: float = 10.0, sleep_every_s: float = 60.0, tolerance_m: float = 0.5,
               capacity: int = 100, progress: bool = False,
               log: Callable[[str], Any] | None = None) -> dict[str, Any]:
    """:func:`run_episode` on each episode (``jobs`` processes at once), then :func:`combine`.

    ``train`` and ``test`` name episodes by folder name (default: all are training episodes).
    With ``parts_dir``, each episode's part is written to ``parts_dir/<name>.json`` as it
    finishes, and a part already there (from an interrupted run with the same settings and
    options) is reused.
    """
    options: dict[str, Any] = {"encoder": None if encoder is None else str(encoder),
                               "every_s": every_s, "sleep_every_s": sleep_every_s,
                               "tolerance_m": tolerance_m, "capacity": capacity}
    spec = [s.to_json() for s in settings]
    names = [Path(e).name for e in episodes]
    if len(set(names)) != len(names):
        raise ValueError("two episodes have the same folder name")
    folder = Path(parts_dir) if parts_dir is not None else None
    parts: dict[str, dict[str, Any]] = {}
    todo = []
    for ep, name in zip(episodes, names, strict=True):
        path = folder / f"{name}.json" if folder is not None else None
        if path is not None and path.is_file():
            got = json.loads(path.read_text())
            if got.get("settings") == spec and got.get("options") == options:
                parts[name] = got
                if log is not None:
                    log(f"{name}: reusing {path}")
                continue
        todo.append((str(ep), name))

    def keep(name: str, part: dict[str, Any]) -> None:
        part["options"] = options
        parts[name] = part
        if folder is not None:
            folder.mkdir(parents=True, exist_ok=True)
            tmp = folder / f".{name}.json.tmp"
            tmp.write_text(json.dumps(part))
            tmp.replace(folder / f"{name}.json")
        if log is not None:
            log(f"{name}: done in {part['timings'][name]['total_s']:.1f} s")

    if jobs <= 1 or len(todo) <= 1:
        for ep, name in todo:
            keep(name, run_episode(ep, settings, progress=progress, log=log, **options))
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
            futures = {pool.submit(_run_part, (ep, spec, options)): name for ep, name in todo}
            for future in as_completed(futures):
                keep(futures[future], future.result())
    results = combine([parts[n] for n in names], train=train, test=test, targets=targets)
    results["options"] = options
    return results


def _mean(values: Iterable[float | None]) -> float | None:
    vs = [v for v in values if v is not None and math.isfinite(v)]
    return float(np.mean(vs)) if vs else None


def _value(point: Mapping[str, Any], criterion: str) -> float:
    v = point["metrics"].get(criterion)
    return float("nan") if v is None else float(v)


def choose(points: Iterable[Mapping[str, Any]], family: str, episodes: Sequence[str],
           criterion: str = "end", target: float = 1.0, size: str = SIZE) -> str | None:
    """The most aggressive setting of ``family`` that reaches ``target`` on every episode.

    Only the points of ``episodes`` are read (the held-out protocol passes the training
    episodes: nothing of a test episode can change the choice). A setting is a candidate if
    it has a point on each of ``episodes`` and ``criterion`` (a :data:`METRICS` key) reaches
    ``target`` on each (``≥``, or ``≤`` for errors); the chosen one has the smallest mean
    ``size`` (kept share of snapshots by default) over ``episodes``, then of bytes, then the
    key.

    Returns:
        The setting's key, or ``None`` if no setting reaches the target everywhere (or
        ``episodes`` is empty).
    """
    wanted = list(dict.fromkeys(episodes))
    if not wanted:
        return None
    metric = METRICS[criterion]
    inside = set(wanted)
    by_key: dict[str, dict[str, Mapping[str, Any]]] = {}
    for p in points:
        if p["family"] == family and p["episode"] in inside:
            by_key.setdefault(p["key"], {})[p["episode"]] = p
    best: tuple[float, float, str] | None = None
    for key, per in by_key.items():
        if set(per) != inside or not all(metric.passes(_value(per[e], criterion), target)
                                          for e in wanted):
            continue
        rank = (float(np.mean([per[e][size] for e in wanted])),
                float(np.mean([per[e]["share_bytes"] for e in wanted])), key)
        if best is None or rank < best:
            best = rank
    return None if best is None else best[2]


def _report(point: Mapping[str, Any], criterion: str, target: float) -> dict[str, Any]:
    metric = METRICS[criterion]
    uniform = point.get("uniform_same_bytes") or {}
    u_metrics = uniform.get("metrics") or {}
    u_value = u_metrics.get(criterion)
    return {"episode": point["episode"], "share_snapshots": point["share_snapshots"],
            "share_bytes": point["share_bytes"], "metrics": point["metrics"],
            "value": point["metrics"].get(criterion),
            "passes": metric.passes(_value(point, criterion), target),
            "end": point["end"],
            "uniform_same_bytes": {"share_bytes": uniform.get("share_bytes"),
                                   "metrics": u_metrics, "value": u_value,
                                   "passes": u_value is not None
                                   and metric.passes(float(u_value), target)}
            if uniform else None}


def _families(points: Iterable[Mapping[str, Any]]) -> list[str]:
    return list(dict.fromkeys(p["family"] for p in points))


def held_out(points: Sequence[Mapping[str, Any]], train: Sequence[str], test: Sequence[str],
             targets: Mapping[str, float] = TARGETS, families: Sequence[str] | None = None,
             size: str = SIZE) -> list[dict[str, Any]]:
    """For each family and criterion: the setting chosen on ``train`` (:func:`choose`), its
    numbers on each training episode, and on each ``test`` episode beside uniform at the same
    bytes there."""
    index = {(p["episode"], p["key"]): p for p in points}
    out = []
    for family in families if families is not None else _families(points):
        for criterion, target in targets.items():
            key = choose(points, family, train, criterion, target, size)
            params = next((p["params"] for p in points if p["key"] == key), None)
            entry: dict[str, Any] = {
                "family": family, "criterion": criterion, "target": target, "setting": key,
                "params": params, "train": [], "test": []}
            if key is not None:
                entry["train"] = [_report(index[(e, key)], criterion, target) for e in train]
                entry["test"] = [_report(index[(e, key)], criterion, target) for e in test
                                 if (e, key) in index]
            out.append(entry)
    return out


def table1(points: Sequence[Mapping[str, Any]], train: Sequence[str], test: Sequence[str],
           targets: Mapping[str, float] = TARGETS, size: str = SIZE) -> list[dict[str, Any]]:
    """Table I's rows three ways, per criterion.

    * ``oracle``: on each episode (training and test), the setting chosen on that episode
      itself (the reference experiment's protocol).
    * ``loo``: on each training episode, the setting chosen on the *other* training episodes
      (none with fewer than two).
    * ``held_out``: chosen on all training episodes, reported on each test episode.
    """
    index = {(p["episode"], p["key"]): p for p in points}
    out = []
    for family in _families(points):
        if not family.startswith("table1-"):
            continue
        number = int(family.split("-", 1)[1])
        for criterion, target in targets.items():
            oracle = []
            for e in [*train, *test]:
                key = choose(points, family, [e], criterion, target, size)
                oracle.append({"episode": e, "setting": key, "split": "train" if e in train
                               else "test", **({} if key is None else
                                               _report(index[(e, key)], criterion, target))})
            loo = []
            for e in train:
                others = [o for o in train if o != e]
                key = choose(points, family, others, criterion, target, size) if others \
                    else None
                loo.append({"episode": e, "setting": key, "chosen_on": others,
                            **({} if key is None or (e, key) not in index else
                               _report(index[(e, key)], criterion, target))})
            key = choose(points, family, train, criterion, target, size)
            held = [{"episode": e, "setting": key,
                     **_report(index[(e, key)], criterion, target)}
                    for e in test if key is not None and (e, key) in index]
            out.append({"row": number, "label": ROWS[number].label(), "criterion": criterion,
                        "target": target, "oracle": oracle, "loo": loo, "held_out_setting": key,
                        "held_out": held})
    return out


def _peak_share(point: Mapping[str, Any]) -> float:
    """The most bytes a point's memory held at any time, as a share of the raw bytes (its
    kept share at the end times ``peak_over_end``; NaN if unknown)."""
    peak = point.get("peak_over_end")
    return float(point["share_bytes"]) * float(peak) if peak is not None else float("nan")


def peak_auc(points: Sequence[Mapping[str, Any]], metric: str = "where"
             ) -> dict[str, dict[str, dict[str, float | None]]]:
    """Per episode and family: the area under ``metric`` against the *most* bytes the memory
    held at any time (:func:`_peak_share`), relative to uniform's and to reservoir's on their
    overlaps (:func:`~robolethe.eval.queries.storage_auc` on the points).

    The kept bytes at the end flatter a method that holds more between its sleeps than after
    them (a budget that fills its cap and trims it, a decay row that forgets only at a
    sleep); uniform and reservoir never hold more than at the end.
    """
    def value(p: Mapping[str, Any]) -> float:
        v = p["metrics"].get(metric)
        return float("nan") if v is None else float(v)

    out: dict[str, dict[str, dict[str, float | None]]] = {}
    for episode in dict.fromkeys(p["episode"] for p in points):
        fams: dict[str, list[Mapping[str, Any]]] = {}
        for p in points:
            if p["episode"] == episode:
                fams.setdefault(p["family"], []).append(p)
        per: dict[str, dict[str, float | None]] = {}
        for family, pts in fams.items():
            got: dict[str, float | None] = {}
            for base in ("uniform", "reservoir"):
                if base not in fams or family == base:
                    continue
                try:
                    areas = Q.storage_auc({base: fams[base], family: pts}, baseline=base,
                                          metric=value, size=_peak_share)
                except ValueError:
                    got[f"relative_{base}"] = None
                    continue
                got[f"relative_{base}"] = _finite(areas[family].relative)
            per[family] = got
        out[episode] = per
    return out


def combine(parts: Sequence[Mapping[str, Any]], train: Sequence[str] | None = None,
            test: Sequence[str] | None = None, targets: Mapping[str, float] = TARGETS,
            size: str = SIZE) -> dict[str, Any]:
    """Merge episode parts (:func:`run_episode`) into the results (``results.json``).

    Adds ``auc_mean`` (per metric and family: the mean relative area over the test episodes,
    or all episodes if there are none, with the per-episode values), ``held_out`` and
    ``table1``. Reads nothing but ``parts``.

    Raises:
        ValueError: a train or test episode without a part, an episode in both, or two parts
            of one episode.
    """
    names = [p["episode"]["name"] for p in parts]
    if len(set(names)) != len(names):
        raise ValueError("two parts of the same episode")
    train_eps = list(train) if train is not None else [n for n in names
                                                       if test is None or n not in test]
    test_eps = list(test) if test is not None else []
    unknown = [e for e in (*train_eps, *test_eps) if e not in names]
    if unknown:
        raise ValueError(f"no results for episode(s) {', '.join(unknown)}")
    both = set(train_eps) & set(test_eps)
    if both:
        raise ValueError(f"episode(s) both in train and test: {', '.join(sorted(both))}")
    points = [pt for p in parts for pt in p["points"]]
    settings: dict[str, Any] = {}
    for p in parts:
        for s in p.get("settings", []):
            settings.setdefault(s["key"], s)
    skipped: dict[str, Any] = {}
    for p in parts:
        for s in p["skipped"]:
            skipped.setdefault(s["key"], s)
    auc = {e: a for p in parts for e, a in p["auc"].items()}
    report_eps = test_eps or train_eps
    auc_mean: dict[str, dict[str, Any]] = {}
    for metric in AUC_METRICS:
        per_family: dict[str, Any] = {}
        for family in _families(points):
            rel = {e: auc[e][metric].get(family, {}).get("relative") for e in report_eps
                   if e in auc}
            area = {e: auc[e][metric].get(family, {}).get("area") for e in report_eps
                    if e in auc}
            diff = {e: auc[e][metric].get(family, {}).get("difference") for e in report_eps
                    if e in auc}
            res = {e: auc[e][metric].get(family, {}).get("relative_reservoir")
                   for e in report_eps if e in auc}
            per_family[family] = {"relative": _mean(rel.values()), "area": _mean(area.values()),
                                  "difference": _mean(diff.values()), "per_episode": rel,
                                  "difference_per_episode": diff, "episodes": report_eps,
                                  "relative_reservoir": _mean(res.values()),
                                  "relative_reservoir_per_episode": res}
        auc_mean[metric] = per_family
    at_peak = peak_auc(points)
    peak_mean: dict[str, dict[str, float | None]] = {}
    for family in _families(points):
        peak_mean[family] = {
            key: _mean(at_peak.get(e, {}).get(family, {}).get(key) for e in report_eps)
            for key in ("relative_uniform", "relative_reservoir")}
    return {
        "kind": "robolethe-curves", "version": 1,
        "train": train_eps, "test": test_eps, "targets": dict(targets), "size": size,
        "episodes": [p["episode"] for p in parts],
        "settings": list(settings.values()),
        "skipped": list(skipped.values()),
        "points": points,
        "auc": auc, "auc_mean": auc_mean,
        "auc_peak": at_peak, "auc_peak_mean": peak_mean,
        "held_out": held_out(points, train_eps, test_eps, targets, size=size),
        "table1": table1(points, train_eps, test_eps, targets, size),
        "timings": {e: t for p in parts for e, t in p["timings"].items()},
    }
