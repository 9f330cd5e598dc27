"""The value of a stored snapshot, for budgeted forgetting (:mod:`robolethe.offline.evict`).

Per entity, over its stored timeline, with ``x⁻`` and ``x⁺`` the nearest snapshots before
and after ``x`` that are still kept::

    value(x)      = redundancy(x) · gap_weight(x) · age_weight(x) · use_weight(x)

    redundancy(x) = ε + D(x, x⁺) / m              (D(x⁻, x) for the newest, which has no x⁺)
    gap_weight(x) = ((t(x⁺) − t(x⁻)) / Δ̄)^γ                 (twice the one side at an end)
    age_weight(x) = ((T + Δ̄) / (t_last − t(x) + Δ̄))^d        in [1, ≈ √n], d = 0.5
    use_weight(x) = 1 + (number of recorded recalls of x)

- ``D`` is the cosine distance of the latent vectors (Eq. 3's D_C) where the entity's
  snapshots are all encoded; otherwise the mean squared difference of a cheap feature of the
  raw data: for an image entity, each image field as a 16×12 grey thumbnail scaled to [0, 1]
  (OpenCV, area interpolation; computed once per snapshot and sleep); for any other entity,
  its numeric fields as one vector, standardised per dimension over the entity's timeline
  (:func:`robolethe.offline.latent.standardise`), at most :data:`MAX_DIMS` evenly spaced
  dimensions of it.
- Redundancy against the *newer* kept neighbour: x is redundant when a later kept snapshot
  repeats it, so of a run of similar views the newest stays, the one that answers "where
  did I last see it?"; the last view before a change stays too, since what follows it
  differs (why not both neighbours, and what it answers:
  docs/decisions/008_eviction_value.md).
- ``m`` normalises: the entity's mean distance between consecutive stored snapshots when
  the pass begins (1 where every distance is 0), so ``redundancy − ε`` is x's change to its
  newer neighbour over the entity's mean change: 1 is "as much change as this entity's
  average snapshot", whatever its distance or modality, and values of entities under one
  budget compare.
  ``m`` is fixed for the pass: values after evictions keep its scale. Not the median: a
  robot rests about as often as it moves, so the median falls on the sensor-noise floor and
  motion rates many times "typical", by a factor that depends on each sensor's noise, which
  makes entities incomparable.
- ``ε`` = :data:`EPSILON`: exact duplicates (distance 0) still order by age and use.
- ``gap_weight``: the hole in time that evicting x opens, over the entity's mean spacing
  ``Δ̄`` of stored snapshots when the pass begins, to the power γ = :data:`GAP_EXPONENT`
  (as the online budget filter's time-gap factor, :mod:`robolethe.filters.adaptive`). Without
  it the pass thins the quiet stretches to nothing and keeps the transitions (where every
  frame differs from the next).
- ``age_weight`` is ACT-R's power-law recency (the decay half of its base-level activation,
  t^−d with d = :data:`AGE_DECAY`), with ages measured from the newest stored snapshot and
  shifted by one mean spacing Δ̄ so the newest is finite; normalised so the oldest weighs 1
  (``T`` = t_last − t_first, the stored span): the newest of n evenly spaced snapshots
  weighs about √n. A power law keeps the recent past much denser than the far past over a
  long life; the paper's normalised exponential (Eq. 2) weighs the newest only e times the
  oldest whatever the span.
- ``use_weight`` is the frequency half of ACT-R's base-level activation: each recorded recall
  (:meth:`~robolethe.store.SQLiteWriter.record_uses`) adds one. Recency is the age weight's.

The greedy eviction orders snapshots by value per byte saved, in units of the entity's mean
snapshot (see :mod:`robolethe.offline.evict`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import cv2
import numpy as np

from robolethe.filters.distance import cosine_distance
from robolethe.offline.latent import standardise

#: Added to every normalised redundancy, so that exact duplicates still rank by age and use.
EPSILON = 1e-3
#: γ of the gap weight ((t⁺ − t⁻) / Δ̄)^γ (0: Eq. 1-like redundancy alone).
GAP_EXPONENT = 1.0
#: Thumbnail size (width, height) for images without latents.
THUMBNAIL = (16, 12)
#: Raw vectors longer than this are sampled at evenly spaced dimensions (a cheap feature).
MAX_DIMS = 1024

#: d of the power-law age weight (ACT-R's customary decay).
AGE_DECAY = 0.5


def thumbnail(image: np.ndarray) -> np.ndarray:
    """A 16×12 grey thumbnail of ``image`` (H×W, H×W×1, ×3 RGB or ×4), float32 in [0, 1],
    flattened."""
    img = np.asarray(image)
    scale = 1.0
    if img.dtype == np.uint8:
        scale = 255.0
    elif img.dtype == np.uint16:
        scale = 65535.0
    if img.ndim == 3 and img.shape[-1] == 1:
        img = img[..., 0]
    work = img if img.dtype in (np.uint8, np.uint16, np.float32) else img.astype(np.float32)
    if work.ndim == 3:
        work = cv2.cvtColor(np.ascontiguousarray(work[..., :3]), cv2.COLOR_RGB2GRAY)
    small = cv2.resize(np.ascontiguousarray(work), THUMBNAIL, interpolation=cv2.INTER_AREA)
    out: np.ndarray = small.astype(np.float32).ravel() / np.float32(scale)
    return out


def raw_feature(vectors: np.ndarray) -> np.ndarray:
    """The standardised raw vectors (rows) of a non-image entity, at most :data:`MAX_DIMS`
    evenly spaced dimensions, float32."""
    v = np.asarray(vectors, dtype=np.float64)
    if v.ndim != 2:
        v = v.reshape(len(v), -1)
    if v.shape[1] > MAX_DIMS:
        v = v[:, np.linspace(0, v.shape[1] - 1, MAX_DIMS).round().astype(np.int64)]
    out: np.ndarray = standardise(v).astype(np.float32)
    return out


def age_weights(times_ns: np.ndarray, decay: float | None = None) -> np.ndarray:
    """``((T + Δ̄) / (t_last − t + Δ̄))^d`` per stored time (ascending): 1 for the oldest,
    about √n for the newest of n evenly spaced ones (d = 0.5); all 1 for a single instant,
    or for ``d = 0``. ``decay``: d (default :data:`AGE_DECAY`; a budget's ``age_decay``)."""
    t = np.asarray(times_ns, dtype=np.float64)
    if t.size < 2 or t[-1] <= t[0]:
        return np.ones(t.size)
    span = t[-1] - t[0]
    step = span / (t.size - 1)
    d = AGE_DECAY if decay is None else decay
    out: np.ndarray = ((span + step) / (t[-1] - t + step)) ** d
    return out


def use_weights(times_ns: np.ndarray, uses: Mapping[int, Sequence[int]]) -> np.ndarray:
    """``1 + number of recorded recalls`` per stored time."""
    return np.array([1.0 + len(uses.get(int(t), ())) for t in times_ns], dtype=np.float64)


class EntityValues:
    """The value terms of one entity's stored snapshots, for one eviction pass.

    Args:
        times_ns: stored times, ascending.
        features: one row per time: latent vectors (``metric = "cosine"``) or cheap features
            (``"mse"``).
        metric: ``"cosine"`` or ``"mse"``.
        uses: snapshot time → recall times (:meth:`~robolethe.store.SQLiteReader.uses`).
        age_decay: d of the age weight (:func:`age_weights`; ``None``: :data:`AGE_DECAY`).
    """

    def __init__(self, times_ns: np.ndarray, features: np.ndarray, metric: str,
                 uses: Mapping[int, Sequence[int]] | None = None,
                 age_decay: float | None = None) -> None:
        if metric not in ("cosine", "mse"):
            raise ValueError(f"metric must be 'cosine' or 'mse', got {metric!r}")
        self.times = np.asarray(times_ns, dtype=np.int64)
        feats = np.asarray(features, dtype=np.float32).reshape(len(self.times), -1)
        self.metric = metric
        # A row with NaN has no usable feature (say, its raw image was dropped): it is rated
        # at the mean distance m from its neighbours.
        self.known: np.ndarray = np.asarray(~np.isnan(feats).any(axis=1))
        if not self.known.all():
            feats = np.where(self.known[:, None], feats, np.float32(0.0))
        if metric == "cosine":
            norms = np.linalg.norm(feats.astype(np.float64), axis=1)
            nonzero = norms > 0
            self._sq: np.ndarray = nonzero.astype(np.float64)  # ‖unit‖²: 1, or 0 for a zero row
            feats = np.divide(feats, norms[:, None].astype(np.float32),
                              out=np.zeros_like(feats), where=nonzero[:, None])
        self.features = feats
        self.age = age_weights(self.times, age_decay)
        self.use = use_weights(self.times, uses or {})
        n = int(self.times.size)
        span = int(self.times[-1] - self.times[0]) if n > 1 else 0
        #: Δ̄: mean spacing of the stored snapshots, ns (1 where there is no span).
        self.spacing_ns = span / (n - 1) if span > 0 else 1.0
        self.scale = 1.0
        d = self._pairs()
        self.scale = _scale(d[np.isfinite(d)])

    def __len__(self) -> int:
        return int(self.times.size)

    def consecutive(self) -> np.ndarray:
        """``D(x_i, x_{i+1})`` for every pair of consecutive stored snapshots."""
        d = self._pairs()
        d[~np.isfinite(d)] = self.scale
        return d

    def _pairs(self) -> np.ndarray:
        """Consecutive distances, NaN where a row is unknown."""
        d = self._raw_pairs()
        if not self.known.all():
            d[~(self.known[1:] & self.known[:-1])] = np.nan
        return d

    def _raw_pairs(self) -> np.ndarray:
        f = self.features
        if len(f) < 2:
            return np.zeros(0)
        if self.metric == "mse":
            diff = f[1:].astype(np.float64) - f[:-1]
            out: np.ndarray = np.mean(diff * diff, axis=1) if f.shape[1] else np.zeros(len(diff))
            return out
        dots = np.einsum("ij,ij->i", f[1:].astype(np.float64), f[:-1].astype(np.float64))
        return np.array([min(2.0, max(0.0, cosine_distance(d, a, b)))
                         for d, a, b in zip(dots.tolist(), self._sq[1:].tolist(),
                                            self._sq[:-1].tolist(), strict=True)])

    def distance(self, i: int, j: int) -> float:
        """``D(x_i, x_j)`` (``m`` where either has no usable feature)."""
        if not (self.known[i] and self.known[j]):
            return self.scale
        a, b = self.features[i], self.features[j]
        if self.metric == "mse":
            if not a.size:
                return 0.0
            d = a.astype(np.float64) - b
            return float(np.dot(d, d) / d.size)
        dot = float(np.dot(a.astype(np.float64), b.astype(np.float64)))
        return min(2.0, max(0.0, cosine_distance(dot, float(self._sq[i]), float(self._sq[j]))))

    def gap_weight(self, hole_ns: float) -> float:
        """``(hole / Δ̄)^γ`` for the hole in time an eviction would open."""
        return float((max(hole_ns, 0.0) / self.spacing_ns) ** GAP_EXPONENT)

    def value(self, i: int, before: float | None, after: float | None,
              hole_ns: float | None = None) -> float:
        """``value(x_i)`` from its distances to the kept neighbours before and after (``None``
        where it has none on that side; the one after counts, the one before only for the
        newest; with neither, it is the only one left: ``inf``) and
        the hole its eviction opens (``None``: a gap weight of 1)."""
        near = after if after is not None else before
        if near is None:
            return float("inf")
        redundancy = EPSILON + near / self.scale
        gap = 1.0 if hole_ns is None else self.gap_weight(hole_ns)
        return float(redundancy * gap * (self.age[i] * self.use[i]))

    def terms(self, i: int, before: float | None, after: float | None,
              hole_ns: float | None = None) -> dict[str, Any]:
        """The factors of ``value(x_i)``, for explanations and tests."""
        near = after if after is not None else before
        return {"redundancy": EPSILON + near / self.scale if near is not None else float("inf"),
                "gap_weight": 1.0 if hole_ns is None else self.gap_weight(hole_ns),
                "age_weight": float(self.age[i]), "use_weight": float(self.use[i]),
                "value": self.value(i, before, after, hole_ns)}


def _scale(distances: np.ndarray) -> float:
    """The normaliser ``m``: the mean consecutive distance (1 where there is none, or all 0)."""
    if distances.size:
        mean = float(np.mean(distances))
        if mean > 0:
            return mean
    return 1.0
