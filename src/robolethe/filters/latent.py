"""Latent-space similarity, Eq. 3 of the paper: offline, over an encoded timeline."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def standardise(vectors: np.ndarray) -> np.ndarray:
    """Per-dimension zero mean, unit variance (constant dimensions become 0): the "latent" of
    entities without an image encoder."""
    v = np.asarray(vectors, dtype=np.float64)
    std = v.std(axis=0)
    return (v - v.mean(axis=0)) / np.where(std > 0, std, 1.0)


@dataclass(frozen=True)
class LatentFilter:
    """Keep x if ``a_min,latent ≤ (1/m)·Σ D_C(enc(x), enc(x_j))`` over the last ``m = min(n,
    kept)`` kept latents, in time order; the first is kept.

    Args:
        a_min_latent: minimum mean cosine distance to the references.
        n: how many of the last kept latents to compare against.
    """

    a_min_latent: float
    n: int = 1

    mechanism = "latent"

    def __post_init__(self) -> None:
        if isinstance(self.n, bool) or not isinstance(self.n, int) or self.n < 1:
            raise ValueError(f"n must be an integer >= 1, got {self.n!r}")
        if not self.a_min_latent >= 0:
            raise ValueError(f"a_min_latent must be >= 0, got {self.a_min_latent}")

    def judge(self, latents: np.ndarray, history: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
        """``(kept mask, scores)``; ``history`` holds already-kept latents (oldest first) to
        compare the first ones against. Scores are NaN where there was nothing to compare."""
        z = np.asarray(latents, dtype=np.float64)
        norms = np.linalg.norm(z, axis=1)
        unit = np.divide(z, norms[:, None], out=np.zeros_like(z), where=norms[:, None] > 0)
        refs: list[np.ndarray] = []
        if history is not None and len(history):
            h = np.asarray(history, dtype=np.float64)[-self.n:]
            hn = np.linalg.norm(h, axis=1)
            refs = list(np.divide(h, hn[:, None], out=np.zeros_like(h), where=hn[:, None] > 0))
        kept = np.zeros(len(z), bool)
        scores = np.full(len(z), np.nan)
        # Sequential by nature: whether x is kept depends on which earlier ones were.
        for i in range(len(z)):
            if refs:
                r = np.asarray(refs)
                cos = r @ unit[i]
                # Zero vectors: distance 0 to another zero vector, 1 to anything else.
                zero_r = np.linalg.norm(r, axis=1) == 0
                dist = np.where(zero_r | (norms[i] == 0),
                                np.where(zero_r & (norms[i] == 0), 0.0, 1.0), 1.0 - cos)
                scores[i] = float(dist.mean())
                keep = self.a_min_latent <= scores[i]
            else:
                keep = True
            if keep:
                kept[i] = True
                refs.append(unit[i])
                if len(refs) > self.n:
                    refs.pop(0)
        return kept, scores
