"""Latent-space similarity, Eq. 3 of the paper: offline, over an encoded timeline."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from robolethe.filters.base import check_count, check_number
from robolethe.filters.distance import cosine_distance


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
        n: how many of the last kept latents to compare against (integer >= 1).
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
        compare the first ones against. Scores are NaN where there was nothing to compare."""
        z = np.asarray(latents, dtype=np.float64)
        unit, sq = _units(z)
        refs: list[np.ndarray] = []
        ref_sq: list[float] = []  # ‖unit‖²: 1, or 0 for a zero vector
        if history is not None and len(history):
            h_unit, h_sq = _units(np.asarray(history, dtype=np.float64)[-self.n:])
            refs, ref_sq = list(h_unit), h_sq.tolist()
        kept = np.zeros(len(z), bool)
        scores = np.full(len(z), np.nan)
        # Sequential by nature: whether x is kept depends on which earlier ones were.
        for i in range(len(z)):
            if refs:
                cos = (np.asarray(refs) @ unit[i]).tolist()
                xx = float(sq[i])
                scores[i] = float(np.mean([cosine_distance(c, yy, xx)
                                           for c, yy in zip(cos, ref_sq, strict=True)]))
                keep = self.a_min_latent <= scores[i]
            else:
                keep = True
            if keep:
                kept[i] = True
                refs.append(unit[i])
                ref_sq.append(float(sq[i]))
                if len(refs) > self.n:
                    refs.pop(0)
                    ref_sq.pop(0)
        return kept, scores


def _units(vectors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each row scaled to unit length (zero rows stay zero), and each unit row's squared norm
    (1.0, or 0.0 for a zero row), as :func:`cosine_distance` takes them."""
    norms = np.linalg.norm(vectors, axis=1)
    nonzero = norms > 0
    unit = np.divide(vectors, norms[:, None], out=np.zeros_like(vectors),
                     where=nonzero[:, None])
    return unit, nonzero.astype(np.float64)
