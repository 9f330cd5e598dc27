"""Latent-space similarity, Eq. 3 of the paper: offline, over an encoded timeline."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robolethe.filters.base import check_count, check_number
from robolethe.filters.distance import cosine_distances


def standardise(vectors: np.ndarray) -> np.ndarray:
    """Per-dimension zero mean, unit variance (constant dimensions become 0): the "latent" of
    entities without an image encoder."""
    v = np.asarray(vectors, dtype=np.float64)
    std = v.std(axis=0)
    out: np.ndarray = (v - v.mean(axis=0)) / np.where(std > 0, std, 1.0)
    return out


@dataclass(frozen=True)
class LatentFilter:
    """Keep x if ``a_min,latent ≤ (1/m)·Σ D_C(enc(x), enc(x_j))`` over the last ``m = min(n,
    kept)`` kept latents, in time order; the first is kept.

    Args:
        a_min_latent: minimum mean cosine distance to the references (finite, >= 0; cosine
            distance is unitless, 0 to 2).
        n: how many of the last kept latents to compare against: an integer from 1 to
            2**63 − 1 (:data:`~robolethe.filters.base.MAX_COUNT`; the references are the
            kept latents themselves, so nothing is allocated per unit of ``n``, and a larger
            ``n`` than the timeline holds compares with all of it).
        distance: ``"cosine"``, the only distance of Eq. 3 (accepted so that a policy may
            say so).

    Raises:
        ValueError: naming the parameter, for any value out of type or range.
    """

    a_min_latent: float
    n: int = 1
    distance: str = "cosine"

    mechanism = "latent"

    def __post_init__(self) -> None:
        object.__setattr__(self, "a_min_latent",
                           check_number(self.a_min_latent, "a_min_latent", minimum=0))
        object.__setattr__(self, "n", check_count(self.n, "n"))
        if self.distance != "cosine":
            raise ValueError(f"`distance` must be \"cosine\" (Eq. 3 compares latents by cosine "
                             f"distance), got {self.distance!r}")

    def judge(self, latents: np.ndarray, history: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
        """``(kept mask, scores)``; ``history`` holds already-kept latents (oldest first) to
        compare the first ones against. Scores are NaN where there was nothing to compare.

        Sequential by nature (whether x is kept depends on which earlier ones were), but the
        references change only where a latent is kept, so each run of latents judged
        against the same references is scored as one matrix product; the Python loop turns
        once per kept latent, not per latent.
        """
        z = np.asarray(latents, dtype=np.float64)
        unit, sq = _units(z)
        refs: list[np.ndarray] = []
        ref_sq: list[float] = []  # ‖unit‖²: 1, or 0 for a zero vector
        if history is not None and len(history):
            h_unit, h_sq = _units(np.asarray(history, dtype=np.float64)[-self.n:])
            refs, ref_sq = list(h_unit), h_sq.tolist()
        total = len(z)
        kept = np.zeros(total, bool)
        scores = np.full(total, np.nan)
        i = 0
        while i < total:
            if not refs:
                keep_at = i  # nothing to compare against: kept
            else:
                keep_at = -1
                ref_unit, ref_norm = np.asarray(refs), np.asarray(ref_sq)
                window = _WINDOW
                while i < total:  # score ever longer runs until one is kept
                    stop = min(total, i + window)
                    run = _mean_cosine(unit[i:stop], sq[i:stop], ref_unit, ref_norm)
                    over = np.flatnonzero(self.a_min_latent <= run)
                    if over.size:
                        keep_at = i + int(over[0])
                        scores[i:keep_at + 1] = run[:over[0] + 1]
                        break
                    scores[i:stop] = run
                    i = stop
                    window *= 4
                if keep_at < 0:
                    break
            kept[keep_at] = True
            refs.append(unit[keep_at])
            ref_sq.append(float(sq[keep_at]))
            if len(refs) > self.n:
                refs.pop(0)
                ref_sq.pop(0)
            i = keep_at + 1
        return kept, scores


#: Latents scored at once before the window grows (4× each time nothing in it is kept).
_WINDOW = 64


def _mean_cosine(unit: np.ndarray, sq: np.ndarray, refs: np.ndarray, ref_sq: np.ndarray
                 ) -> np.ndarray:
    """Each unit row's mean cosine distance (:func:`cosine_distances`) to the unit ``refs``
    (m rows); ``sq`` and ``ref_sq`` are the rows' squared norms (1, or 0 for a zero row)."""
    dist = cosine_distances(unit @ refs.T, sq[:, None], ref_sq[None, :])
    out: np.ndarray = dist.mean(axis=1)
    return out


def _units(vectors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each row scaled to unit length (zero rows stay zero), and each unit row's squared norm
    (1.0, or 0.0 for a zero row), as :func:`cosine_distances` takes them."""
    norms = np.linalg.norm(vectors, axis=1)
    nonzero = norms > 0
    unit = np.divide(vectors, norms[:, None], out=np.zeros_like(vectors),
                     where=nonzero[:, None])
    return unit, nonzero.astype(np.float64)
