"""Frequency-based online forgetting (the paper's δ_wait filter)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from robolethe.filters.base import Decision, check_duration


@dataclass
class FrequencyState:
    last_kept_ns: int | None = None


@dataclass(frozen=True)
class FrequencyFilter:
    """Keep a snapshot only if ``t(x) − t(last kept) ≥ δ_wait``; the first is always kept.

    The paper prints ``δ_wait ≤ t(x_i) − t_now`` with the sides swapped; this is what it means.

    Args:
        delta_wait_ms: minimum time between two kept snapshots of an entity, milliseconds:
            a finite number from 0 to 9.223e12 (δ_wait is compared in integer ns with the
            time between two snapshot times, which lie in [0, 2**63) ns, so it must fit
            2**63 ns, about 292 years; a longer wait would keep nothing after the first
            either).

    Raises:
        ValueError: naming the parameter, if it is not a number in that range.
    """

    delta_wait_ms: float
    # δ_wait in integer ns, computed once: evaluate() runs for every snapshot.
    _wait_ns: int = field(init=False, repr=False, compare=False)

    mechanism = "frequency"
    cost = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "delta_wait_ms",
                           check_duration(self.delta_wait_ms, "delta_wait_ms", unit="ms"))
        object.__setattr__(self, "_wait_ns", round(self.delta_wait_ms * 1e6))

    @property
    def delta_wait_ns(self) -> int:
        return self._wait_ns

    def new_state(self) -> FrequencyState:
        return FrequencyState()

    def compared_fields(self) -> tuple[str, ...]:
        return ()

    def evaluate(self, state: FrequencyState, time_ns: int, fields: dict[str, Any]) -> Decision:
        if state.last_kept_ns is None:
            return Decision(self.mechanism, True, None, self.delta_wait_ms)
        elapsed_ns = time_ns - state.last_kept_ns
        # Compare in integer ns so that exactly δ_wait apart is kept, without float rounding.
        return Decision(self.mechanism, elapsed_ns >= self._wait_ns,
                        elapsed_ns / 1e6, self.delta_wait_ms)

    def accept(self, state: FrequencyState, time_ns: int, fields: dict[str, Any]) -> None:
        state.last_kept_ns = time_ns
