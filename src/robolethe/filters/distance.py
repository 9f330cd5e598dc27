"""Dissimilarity measures D for the similarity filters: MSE, MAE and cosine distance.

All three read each array once with OpenCV's SIMD ``cv2.norm`` on flat views, so a 320×240
RGB frame against two references costs about as much as copying those bytes (DESIGN.md §9);
a naive float conversion costs 20–40× more. Cosine distance reuses squared norms:
``x·y = (‖x‖² + ‖y‖² − ‖x − y‖²) / 2``, and a reference's ‖y‖² is computed once, when it is
kept. Fields are compared as one flattened vector in their own scale (images 0–255).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable

import cv2
import numpy as np

DISTANCES = ("mse", "mae", "cosine")

# dtypes cv2.norm handles natively; anything else is converted to float64 once.
_CV_DTYPES = frozenset(np.dtype(t) for t in
                       (np.uint8, np.int8, np.uint16, np.int16, np.int32, np.float32, np.float64))


def _flat(value: Any) -> np.ndarray:
    if isinstance(value, np.ndarray):
        arr = value
        if arr.dtype not in _CV_DTYPES or not arr.dtype.isnative:
            arr = arr.astype(np.float64)
    else:
        arr = np.array([float(value)], dtype=np.float64)
    return np.ascontiguousarray(arr).reshape(1, -1)


@dataclass
class Prepared:
    """A snapshot's compared fields as flat views, with its squared norm once needed."""

    parts: tuple[np.ndarray, ...]
    size: int
    _sq_norm: float | None = None

    @classmethod
    def of(cls, fields: dict[str, Any], names: Iterable[str]) -> Prepared:
        parts = tuple(_flat(fields[name]) for name in names)
        return cls(parts, sum(p.shape[1] for p in parts))

    @property
    def sq_norm(self) -> float:
        if self._sq_norm is None:
            self._sq_norm = sum(cv2.norm(p, cv2.NORM_L2SQR) for p in self.parts)
        return self._sq_norm


def distance(kind: str, x: Prepared, ref: Prepared) -> float:
    """D(x, ref) for ``kind`` in :data:`DISTANCES`."""
    if kind == "mse":
        return sum(cv2.norm(a, b, cv2.NORM_L2SQR) for a, b in zip(x.parts, ref.parts)) / x.size
    if kind == "mae":
        return sum(cv2.norm(a, b, cv2.NORM_L1) for a, b in zip(x.parts, ref.parts)) / x.size
    if kind == "cosine":
        d2 = sum(cv2.norm(a, b, cv2.NORM_L2SQR) for a, b in zip(x.parts, ref.parts))
        xx, yy = x.sq_norm, ref.sq_norm
        if xx == 0.0 or yy == 0.0:
            # The angle to a zero vector is undefined: equal if both are zero, else maximal.
            return 0.0 if xx == yy else 1.0
        dot = (xx + yy - d2) / 2.0
        return min(2.0, max(0.0, 1.0 - dot / math.sqrt(xx * yy)))
    raise ValueError(f"unknown distance {kind!r}; choose one of {', '.join(DISTANCES)}")


def reference_distance(kind: str, a: np.ndarray, b: np.ndarray) -> float:
    """Plain float64 NumPy D(a, b): the slow, obvious definition, for tests and checks."""
    x = np.asarray(a, dtype=np.float64).ravel()
    y = np.asarray(b, dtype=np.float64).ravel()
    if kind == "mse":
        return float(np.mean((x - y) ** 2))
    if kind == "mae":
        return float(np.mean(np.abs(x - y)))
    if kind == "cosine":
        nx, ny = np.linalg.norm(x), np.linalg.norm(y)
        if nx == 0.0 or ny == 0.0:
            return 0.0 if nx == ny else 1.0
        return float(1.0 - np.dot(x, y) / (nx * ny))
    raise ValueError(f"unknown distance {kind!r}")
