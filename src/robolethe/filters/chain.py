"""A chain of online filters for one entity: cheapest first, a snapshot must pass all (or,
with sightings, name something whose newest kept view is too old:
:mod:`robolethe.filters.sightings`)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from robolethe.errors import SnapshotError
from robolethe.filters.base import Decision, OnlineFilter, SizeFeedback
from robolethe.filters.batch import BlockDecider
from robolethe.filters.sightings import Sightings, SightingState
from robolethe.snapshot import check_finite

#: The decision recorded when a policy has no online filter for an entity.
KEEP_ALL = Decision("none", True)


@dataclass
class FilterChain:
    """Per-entity online filter chain with its state.

    Args:
        filters: the filters; they run in order of increasing ``cost``, and the first that
            rejects stops the chain (later, costlier filters are not evaluated).
        sightings: the rule's ``[rule.sightings]``: a snapshot the filters reject is kept if
            it names something no kept snapshot named within its ``min_interval_s``.
    """

    filters: Sequence[OnlineFilter]
    sightings: Sightings | None = None
    _seen: SightingState | None = field(init=False, repr=False, compare=False)
    states: list[Any] = field(init=False)
    # (filter, its state), built once: the per-snapshot loops iterate it without a zip.
    _pairs: list[tuple[OnlineFilter, Any]] = field(init=False, repr=False, compare=False)
    # The filters that learn from stored sizes (SizeFeedback), with their states.
    _sized: list[tuple[SizeFeedback, Any]] = field(init=False, repr=False, compare=False)
    # Decides blocks at once where the chain allows it (None: one by one).
    _block: BlockDecider | None = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self.filters = sorted(self.filters, key=lambda f: f.cost)
        self.states = [f.new_state() for f in self.filters]
        self._pairs = list(zip(self.filters, self.states, strict=True))
        self._sized = [(f, s) for f, s in self._pairs
                       if isinstance(f, SizeFeedback) and f.wants_sizes]
        self._seen = self.sightings.new_state() if self.sightings is not None else None
        # blocks are decided from the filters alone; a sightings override needs each verdict
        self._block = BlockDecider.for_chain(self._pairs) if self._seen is None else None

    def validate(self, where: str, fields: dict[str, Any]) -> None:
        """Check at commit time what the filters will need when the snapshot leaves WM.

        Raises:
            SnapshotError: a compared field is missing, is a string, or holds NaN/inf.
        """
        for f in self.filters:
            names = f.compared_fields()
            if names == ():
                continue
            if names is None:
                names = tuple(k for k, v in fields.items() if not isinstance(v, str))
                if not names:
                    raise SnapshotError(f"{where}: the {f.mechanism} filter needs an array or "
                                        "number field to compare, but there is none")
            for name in names:
                if name not in fields:
                    raise SnapshotError(f"{where}: the {f.mechanism} filter compares field "
                                        f"{name!r}, which this snapshot lacks")
                if isinstance(fields[name], str):
                    raise SnapshotError(f"{where}: the {f.mechanism} filter cannot compare "
                                        f"string field {name!r}")
                check_finite(fields[name], where, name)

    def decide(self, time_ns: int, fields: dict[str, Any]) -> tuple[bool, list[Decision]]:
        """Run the chain; update state if kept. Returns (kept, one decision per filter run)."""
        if not self.filters:
            if self._seen is not None:
                self._seen.accept(time_ns, fields)
            return True, [KEEP_ALL]
        decisions = []
        for f, state in self._pairs:
            d = f.evaluate(state, time_ns, fields)
            decisions.append(d)
            if not d.kept:
                seen = self._seen
                renew = seen.renews(time_ns, fields) if seen is not None else None
                if renew is None:
                    return False, decisions
                # The sightings row replaces the rejecting filter's: a snapshot's ledger rows
                # all say kept or one says forgotten, as every reader of the ledger expects.
                decisions[-1] = renew
                break
        for f, state in self._pairs:
            f.accept(state, time_ns, fields)
        if self._seen is not None:
            self._seen.accept(time_ns, fields)
        return True, decisions

    @property
    def decides_blocks(self) -> bool:
        """Whether :meth:`decide_many` can decide a block at once (frequency and similarity
        filters on a small float vector, :mod:`robolethe.filters.batch`); it may still fall
        back to one by one for a block whose snapshots do not fit."""
        return self._block is not None

    def decide_many(self, times: Sequence[int], fields: Sequence[dict[str, Any]]
                    ) -> list[tuple[bool, list[Decision]]]:
        """:meth:`decide` for consecutive snapshots, oldest first: the same verdicts, in
        order, computed for the whole block at once where the chain allows it."""
        if self._block is not None and len(times) > 1:
            verdicts = self._block.decide(times, fields, self.decide)
            if verdicts is not None:
                return verdicts
        return [self.decide(t, f) for t, f in zip(times, fields, strict=True)]

    def prime(self, time_ns: int, fields: dict[str, Any]) -> None:
        """Feed an already-kept snapshot (from a reopened LTM) into every filter's state."""
        for f, state in self._pairs:
            f.accept(state, time_ns, fields)
        if self._seen is not None:
            self._seen.accept(time_ns, fields)

    @property
    def wants_sizes(self) -> bool:
        """Whether a filter needs the stored sizes of kept snapshots (:meth:`observe_stored`)."""
        return bool(self._sized)

    def observe_stored(self, snapshots: int, stored_bytes: int) -> None:
        """Report that ``snapshots`` kept snapshots took ``stored_bytes`` on disk in all
        (call with the entity's lock held, as for :meth:`decide`)."""
        for f, state in self._sized:
            f.observe_stored(state, snapshots, stored_bytes)

    @property
    def history_needed(self) -> int:
        """How many of the newest kept snapshots priming needs (0: times only)."""
        return max([getattr(f, "n", 1) for f in self.filters], default=0)
