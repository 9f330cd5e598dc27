"""Similarity for laser scans: Eq. 1 on the ranges, with invalid readings handled.

A ``sensor_msgs/LaserScan`` marks a beam without a return as NaN, ±inf, or a value outside
``[range_min, range_max]`` (drivers differ). Compared as they are, one NaN makes every
distance NaN, and the generic similarity filter refuses NaN in a compared field. This filter
counts every invalid beam as ``range_max`` (nothing seen up to the sensor's reach, the same
whatever the driver wrote), clips valid ones into the range, and compares the scans beam by
beam in metres: MSE (m²) or MAE (m), the mean over the last ``n`` kept scans, as
:class:`~robolethe.filters.similarity.SimilarityFilter` does for images. Policy key:
``[rule.online.scan]``.

The scan's limits come from its ``params`` field (``angle_min … range_max``, as ingest stores
a LaserScan: docs/guide/streams.md); ``range_max`` there wins over the ``range_max`` given
here, which serves scans without that field.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robolethe.filters.base import MAX_REFERENCES, Decision, check_count, check_number

__all__ = ["ScanSimilarityFilter", "clean_ranges"]

#: Index of range_min and range_max in a LaserScan snapshot's ``params``.
_RANGE_MIN, _RANGE_MAX = 5, 6


def clean_ranges(ranges: Any, range_min: float, range_max: float) -> np.ndarray:
    """Ranges as float64 with every invalid beam (NaN, ±inf, below ``range_min`` or above
    ``range_max``) set to ``range_max``."""
    r = np.asarray(ranges, dtype=np.float64).reshape(-1)
    with np.errstate(invalid="ignore"):
        bad = ~np.isfinite(r) | (r < range_min) | (r > range_max)
    return np.where(bad, range_max, r)


@dataclass
class ScanState:
    #: The last ``n`` kept scans, cleaned, oldest first.
    references: deque[np.ndarray] = field(default_factory=deque)
    candidate: tuple[int, np.ndarray] | None = None


@dataclass(frozen=True)
class ScanSimilarityFilter:
    """Keep a scan if its mean distance to the last ``m = min(n, kept)`` kept scans is at
    least ``d_min``; the first scan is always kept, and so is one with another beam count.

    Args:
        d_min: the least mean distance to keep a scan: m² for ``"mse"``, m for ``"mae"``
            (finite, >= 0).
        n: how many of the last kept scans to compare with (1 to 64).
        distance: ``"mse"`` or ``"mae"``.
        field: the ranges field.
        range_max: the reach used for invalid beams of a scan without ``params`` (m).

    Raises:
        ValueError: naming the parameter, for any value out of type or range.
    """

    d_min: float
    n: int = 1
    distance: str = "mse"
    field: str = "ranges"
    range_max: float = 30.0

    mechanism = "scan"
    cost = 10

    def __post_init__(self) -> None:
        if self.distance not in ("mse", "mae"):
            raise ValueError(f"unknown distance {self.distance!r} for `distance`; choose mse "
                             "or mae")
        if not isinstance(self.field, str) or not self.field:
            raise ValueError(f"`field` must be a field name, got {self.field!r}")
        object.__setattr__(self, "d_min", check_number(self.d_min, "d_min", minimum=0))
        object.__setattr__(self, "n", check_count(self.n, "n", MAX_REFERENCES))
        object.__setattr__(self, "range_max",
                           check_number(self.range_max, "range_max", minimum=0, exclusive=True))

    def new_state(self) -> ScanState:
        return ScanState(deque(maxlen=self.n))

    def compared_fields(self) -> tuple[str, ...]:
        # () : the chain's commit-time checks (no NaN in a compared field) must not refuse a
        # scan's invalid beams, which this filter handles itself.
        return ()

    def clean(self, fields: dict[str, Any]) -> np.ndarray:
        """The scan's ranges with invalid beams at its range_max."""
        lo, hi = 0.0, self.range_max
        params = fields.get("params")
        if isinstance(params, np.ndarray) and params.size > _RANGE_MAX:
            lo, hi = float(params.flat[_RANGE_MIN]), float(params.flat[_RANGE_MAX])
            if not (np.isfinite(hi) and hi > 0):
                hi = self.range_max
            if not np.isfinite(lo):
                lo = 0.0
        if self.field not in fields:
            raise ValueError(f"the scan filter compares field {self.field!r}, which this "
                             "snapshot lacks")
        return clean_ranges(fields[self.field], lo, hi)

    def score(self, state: ScanState, fields: dict[str, Any]) -> tuple[float | None, np.ndarray]:
        """Mean distance to the references (``None``: none, or of another beam count)."""
        x = self.clean(fields)
        refs = [r for r in state.references if r.shape == x.shape]
        if not refs:
            return None, x
        if self.distance == "mse":
            dists = [float(np.mean((x - r) ** 2)) for r in refs]
        else:
            dists = [float(np.mean(np.abs(x - r))) for r in refs]
        return sum(dists) / len(dists), x

    def evaluate(self, state: ScanState, time_ns: int, fields: dict[str, Any]) -> Decision:
        score, x = self.score(state, fields)
        state.candidate = (time_ns, x)
        return Decision(self.mechanism, score is None or self.d_min <= score, score, self.d_min)

    def accept(self, state: ScanState, time_ns: int, fields: dict[str, Any]) -> None:
        if state.candidate is not None and state.candidate[0] == time_ns:
            state.references.append(state.candidate[1])
        else:
            state.references.append(self.clean(fields))
        state.candidate = None
