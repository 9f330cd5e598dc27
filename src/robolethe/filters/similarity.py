"""Similarity-based online forgetting, Eq. 1 of the paper."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any

from robolethe.filters.base import (
    MAX_REFERENCES,
    Decision,
    check_count,
    check_names,
    check_number,
)
from robolethe.filters.distance import DISTANCES, Prepared, mean_distance


@dataclass
class SimilarityState:
    #: The last ``n`` kept snapshots' compared fields, oldest first.
    references: deque[Prepared] = field(default_factory=deque)
    #: The last evaluated snapshot (time, prepared fields), reused if the chain keeps it, so
    #: a kept frame's squared norm is not computed twice.
    candidate: tuple[int, Prepared] | None = None
    #: With ``fields = None``: the keys of the last snapshot seen and the compared names
    #: derived from them (an entity's fields rarely change; recomputed when they do).
    keys: tuple[str, ...] = ()
    names: tuple[str, ...] = ()


@dataclass(frozen=True)
class SimilarityFilter:
    """Keep x if ``d_min ≤ (1/m)·Σ D(x, x_i)`` over the last ``m = min(n, kept)`` kept snapshots.

    The first snapshot of an entity is always kept.

    Args:
        d_min: minimum mean dissimilarity to the references for x to be kept (finite, >= 0;
            in the fields' own units: squared for MSE, e.g. 8-bit intensity² for images).
        n: how many of the last kept snapshots to compare against: an integer from 1 to
            :data:`~robolethe.filters.base.MAX_REFERENCES` (64; the one-pass kernels
            compare a frame with at most that many references at once).
        distance: ``"mse"``, ``"mae"`` or ``"cosine"`` (cosine distance = 1 − cos).
        fields: names of the compared fields, flattened to one vector; ``None`` compares
            every array and number field.

    Raises:
        ValueError: naming the parameter, for any value out of type or range.
    """

    d_min: float
    n: int = 1
    distance: str = "mse"
    fields: tuple[str, ...] | None = None

    mechanism = "similarity"
    cost = 10

    def __post_init__(self) -> None:
        if not isinstance(self.distance, str) or self.distance not in DISTANCES:
            raise ValueError(f"unknown distance {self.distance!r} for `distance`; "
                             f"choose one of {', '.join(DISTANCES)}")
        object.__setattr__(self, "d_min", check_number(self.d_min, "d_min", minimum=0))
        object.__setattr__(self, "n", check_count(self.n, "n", MAX_REFERENCES))
        object.__setattr__(self, "fields", check_names(self.fields, "fields"))

    def new_state(self) -> SimilarityState:
        return SimilarityState(deque(maxlen=self.n))

    def compared_fields(self) -> tuple[str, ...] | None:
        return self.fields

    def field_names(self, fields: dict[str, Any]) -> tuple[str, ...]:
        if self.fields is not None:
            return self.fields
        return tuple(k for k, v in fields.items() if not isinstance(v, str))

    def _names(self, state: SimilarityState, fields: dict[str, Any]) -> tuple[str, ...]:
        """:meth:`field_names`, remembered per entity while its keys stay the same."""
        if self.fields is not None:
            return self.fields
        keys = tuple(fields)
        if keys != state.keys:
            state.keys, state.names = keys, self.field_names(fields)
        return state.names

    def score(self, state: SimilarityState,
              fields: dict[str, Any]) -> tuple[float | None, Prepared]:
        """Mean dissimilarity to the references (``None`` if there are none) and the prepared x."""
        x = Prepared.of(fields, self._names(state, fields))
        if not state.references:
            return None, x
        return mean_distance(self.distance, x, state.references), x

    def evaluate(self, state: SimilarityState, time_ns: int, fields: dict[str, Any]) -> Decision:
        score, x = self.score(state, fields)
        state.candidate = (time_ns, x)
        # tuple.__new__ is Decision(...) without the NamedTuple's Python-level __new__
        # (this runs once per snapshot).
        return tuple.__new__(Decision, (self.mechanism, score is None or self.d_min <= score,
                                        score, self.d_min))

    def accept(self, state: SimilarityState, time_ns: int, fields: dict[str, Any]) -> None:
        if state.candidate is not None and state.candidate[0] == time_ns:
            state.references.append(state.candidate[1])
        else:
            state.references.append(Prepared.of(fields, self._names(state, fields)))
        state.candidate = None
