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

from robolethe.budget import shown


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

#: The most references Eq. 1 compares a snapshot with (its ``n``): the one-pass kernels
#: compare an 8-bit frame with at most 64 references at once.
MAX_REFERENCES = 64
#: The largest count any other parameter may hold: a signed 64-bit integer, as SQLite and
#: NumPy hold counts and indices.
MAX_COUNT = 2**63 - 1
#: Nanoseconds per unit of the durations parameters give.
_NS_PER = {"s": 1e9, "ms": 1e6}


def check_number(value: object, key: str, *, minimum: float | None = None,
                 exclusive: bool = False, maximum: float | None = None) -> float:
    """``value`` as a finite float, at least (or, with ``exclusive``, above) ``minimum`` and at
    most ``maximum``.

    Booleans are refused: ``true`` is not a number in a policy. An integer too large for a
    float counts as infinite; an integer is compared with ``maximum`` exactly.

    Raises:
        ValueError: naming ``key``, if ``value`` is not a real number, is NaN or infinite, or
            is out of range.
    """
    given = value  # as given: an int is compared exactly
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"`{key}` must be a number, got {shown(value)}")
    try:
        number = float(value)
    except (OverflowError, ValueError):
        number = math.inf
    bound = "" if minimum is None else f" {'>' if exclusive else '>='} {minimum:g}"
    if (not math.isfinite(number) or minimum is not None
            and (number <= minimum if exclusive else number < minimum)):
        raise ValueError(f"`{key}` must be a finite number{bound}, got {shown(value)}")
    if maximum is not None and (given if isinstance(given, int) else number) > maximum:
        raise ValueError(f"`{key}` must be at most {maximum:g}, got {shown(value)}")
    return number


def check_count(value: object, key: str, maximum: int = MAX_COUNT) -> int:
    """``value`` as an ``int`` from 1 to ``maximum`` (booleans and floats such as 2.0 are
    refused).

    Raises:
        ValueError: naming ``key`` otherwise.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
        raise ValueError(f"`{key}` must be an integer >= 1, got {shown(value)}")
    count = int(value)
    if count > maximum:
        raise ValueError(f"`{key}` must be an integer from 1 to {maximum}, got {shown(value)}")
    return count


def check_duration(value: object, key: str, *, unit: str = "s", positive: bool = False) -> float:
    """``value``, a duration in ``unit`` (``"s"`` or ``"ms"``), as a finite float whose
    integer nanoseconds (``round(value × ns per unit)``, as the filters convert it) fit
    :data:`~robolethe.budget.MAX_NS` (2**63 − 1, about 292 years: durations are set against
    snapshot times, which lie in [0, 2**63) ns); with ``positive``, at least 1 ns (a shorter
    one would round to 0), else at least 0.

    Raises:
        ValueError: naming ``key`` and the bound, for anything else.
    """
    per = _NS_PER[unit]
    number = check_number(value, key, minimum=0, exclusive=positive)
    if not number * per < 2.0**63:  # then round(number * per) <= 2**63 - 1
        raise ValueError(f"`{key}` must be at most {2.0**63 / per:.4g} {unit} (2**63 ns, "
                         f"about 292 years), got {shown(value)}")
    if positive and round(number * per) < 1:
        raise ValueError(f"`{key}` must be at least 1 ns ({1 / per:g} {unit}), "
                         f"got {shown(value)}")
    return number


def check_names(value: object, key: str) -> tuple[str, ...] | None:
    """``value`` (``None``, or a non-empty list or tuple of field names) as a tuple.

    Raises:
        ValueError: naming ``key`` otherwise.
    """
    if value is None:
        return None
    if (not isinstance(value, (list, tuple)) or not value
            or not all(isinstance(name, str) and name for name in value)):
        raise ValueError(f"`{key}` must be a non-empty list of field names, got {shown(value)}")
    return tuple(value)
