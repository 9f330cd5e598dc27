"""What every online filter shares: a decision record and the filter protocol.

A filter is a small object holding only its parameters (scikit-learn style); the state it
needs per entity (last kept time, reference snapshots) lives in a separate state object that
the filter creates, so one filter instance serves every entity a policy rule matches.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol


class Decision(NamedTuple):
    """The verdict of one mechanism on one snapshot (one forgetting-ledger row).

    Attributes:
        mechanism: e.g. ``"frequency"``, ``"similarity"``, ``"decay"``, ``"latent"``.
        kept: whether the snapshot passed this mechanism.
        score: the value compared (elapsed ms, mean dissimilarity, activation), or ``None``
            where there was nothing to compare against (the first snapshot is always kept).
        threshold: the parameter the score was compared with.
    """

    mechanism: str
    kept: bool
    score: float | None = None
    threshold: float | None = None
    # A NamedTuple rather than a dataclass: one is built per snapshot on the hot path.


class OnlineFilter(Protocol):
    """A filter applied while snapshots leave working memory for the LTM."""

    #: Name written to the ledger.
    mechanism: str
    #: Relative cost per snapshot; chains run the cheapest filter first.
    cost: int

    def new_state(self) -> Any:
        """Fresh per-entity state."""

    def compared_fields(self) -> tuple[str, ...] | None:
        """Fields the filter reads (``None``: all array and number fields; ``()``: none)."""

    def evaluate(self, state: Any, time_ns: int, fields: dict[str, Any]) -> Decision:
        """Judge a snapshot without changing ``state``."""

    def accept(self, state: Any, time_ns: int, fields: dict[str, Any]) -> None:
        """Update ``state`` after the whole chain kept the snapshot."""
