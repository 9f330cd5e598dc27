"""What every online filter shares: a decision record and the filter protocol.

A filter is a small object holding only its parameters (scikit-learn style); the state it
needs per entity (last kept time, reference snapshots) lives in a separate state object that
the filter creates, so one filter instance serves every entity a policy rule matches.
Constructors validate their parameters with the checks at the end of this module, so a
mechanism cannot be built with a NaN threshold, whether from a policy file or from code.
"""

from __future__ import annotations

import math
import numbers
from typing import Any, NamedTuple, Protocol, runtime_checkable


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
        """Judge a snapshot without changing what ``state`` compares against.

        A filter may record what it was offered (the adaptive threshold learns from every
        snapshot it judges); what the snapshot changes if kept waits for :meth:`accept`.
        """

    def accept(self, state: Any, time_ns: int, fields: dict[str, Any]) -> None:
        """Update ``state`` after the whole chain kept the snapshot."""


@runtime_checkable
class SizeFeedback(Protocol):
    """A filter that learns what kept snapshots cost on disk (a byte rate is converted to
    snapshots with it); ``Memory``'s consolidation thread reports the sizes it stored."""

    @property
    def wants_sizes(self) -> bool:
        """Whether this filter, as configured, uses the reports."""

    def observe_stored(self, state: Any, snapshots: int, stored_bytes: int) -> None:
        """``snapshots`` kept snapshots took ``stored_bytes`` on disk in all."""


# --- parameter checks shared by every mechanism's constructor ------------------------------
# Each raises ValueError naming the parameter in backticks, e.g. "`a_min` must be a finite
# number, got nan"; the policy loader prefixes where the parameter came from.


def check_number(value: object, key: str, *, minimum: float | None = None,
                 exclusive: bool = False) -> float:
    """``value`` as a finite float, at least (or, with ``exclusive``, above) ``minimum``.

    Booleans are refused: ``true`` is not a number in a policy.

    Raises:
        ValueError: naming ``key``, if ``value`` is not a real number, is NaN or infinite, or
            is out of range.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"`{key}` must be a number, got {value!r}")
    try:
        number = float(value)
    except (OverflowError, ValueError):
        number = math.inf
    bound = "" if minimum is None else f" {'>' if exclusive else '>='} {minimum:g}"
    if (not math.isfinite(number) or minimum is not None
            and (number <= minimum if exclusive else number < minimum)):
        raise ValueError(f"`{key}` must be a finite number{bound}, got {value!r}")
    return number


def check_count(value: object, key: str) -> int:
    """``value`` as an ``int`` of at least 1 (booleans and floats such as 2.0 are refused).

    Raises:
        ValueError: naming ``key`` otherwise.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise ValueError(f"`{key}` must be an integer >= 1, got {value!r}")
    return int(value)


def check_names(value: object, key: str) -> tuple[str, ...] | None:
    """``value`` (``None``, or a non-empty list or tuple of field names) as a tuple.

    Raises:
        ValueError: naming ``key`` otherwise.
    """
    if value is None:
        return None
    if (not isinstance(value, (list, tuple)) or not value
            or not all(isinstance(name, str) and name for name in value)):
        raise ValueError(f"`{key}` must be a non-empty list of field names, got {value!r}")
    return tuple(value)
