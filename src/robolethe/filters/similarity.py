"""Similarity-based online forgetting, Eq. 1 of the paper."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any

from robolethe.filters.base import Decision
from robolethe.filters.distance import DISTANCES, Prepared, mean_distance


@dataclass
class SimilarityState:
    #: The last ``n`` kept snapshots' compared fields, oldest first.
    references: deque[Prepared] = field(default_factory=deque)
    #: The last evaluated snapshot (time, prepared fields), reused if the chain keeps it, so
    #: a kept frame's squared norm is not computed twice.
    candidate: tuple[int, Prepared] | None = None


@dataclass(frozen=True)
class SimilarityFilter:
    """Keep x if ``d_min ≤ (1/m)·Σ D(x, x_i)`` over the last ``m = min(n, kept)`` kept snapshots.

    The first snapshot of an entity is always kept.

    Args:
        d_min: minimum mean dissimilarity to the references for x to be kept.
        n: how many of the last kept snapshots to compare against.
        distance: ``"mse"``, ``"mae"`` or ``"cosine"`` (cosine distance = 1 − cos).
        fields: names of the compared fields, flattened to one vector; ``None`` compares
            every array and number field.
    """

    d_min: float
    n: int = 1
    distance: str = "mse"
    fields: tuple[str, ...] | None = None

    mechanism = "similarity"
    cost = 10

    def __post_init__(self) -> None:
        if self.distance not in DISTANCES:
            raise ValueError(f"unknown distance {self.distance!r}; "
                             f"choose one of {', '.join(DISTANCES)}")
        if isinstance(self.n, bool) or not isinstance(self.n, int) or self.n < 1:
            raise ValueError(f"n must be an integer >= 1, got {self.n!r}")
        if not (self.d_min >= 0 and self.d_min != float("inf")):
            raise ValueError(f"d_min must be a finite number >= 0, got {self.d_min}")
        if self.fields is not None:
            object.__setattr__(self, "fields", tuple(self.fields))
            if not self.fields:
                raise ValueError("fields must name at least one field, or be None for all")

    def new_state(self) -> SimilarityState:
        return SimilarityState(deque(maxlen=self.n))

    def compared_fields(self) -> tuple[str, ...] | None:
        return self.fields

    def field_names(self, fields: dict[str, Any]) -> tuple[str, ...]:
        if self.fields is not None:
            return self.fields
        return tuple(k for k, v in fields.items() if not isinstance(v, str))

    def score(self, state: SimilarityState, fields: dict[str, Any]) -> tuple[float | None, Prepared]:
        """Mean dissimilarity to the references (``None`` if there are none) and the prepared x."""
        x = Prepared.of(fields, self.fields or self.field_names(fields))
        if not state.references:
            return None, x
        return mean_distance(self.distance, x, state.references), x

    def evaluate(self, state: SimilarityState, time_ns: int, fields: dict[str, Any]) -> Decision:
        score, x = self.score(state, fields)
        state.candidate = (time_ns, x)
        kept = score is None or self.d_min <= score
        return Decision(self.mechanism, kept, score, self.d_min)

    def accept(self, state: SimilarityState, time_ns: int, fields: dict[str, Any]) -> None:
        if state.candidate is not None and state.candidate[0] == time_ns:
            state.references.append(state.candidate[1])
        else:
            state.references.append(Prepared.of(fields, self.field_names(fields)))
        state.candidate = None
