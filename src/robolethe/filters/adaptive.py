"""Similarity forgetting with a budget-following cut-off: Eq. 1's novelty against a moving θ_t.

The novelty of a snapshot x is the right side of Eq. 1, unchanged
(:mod:`robolethe.filters.similarity`)::

    s(x) = (1/m) · Σ_{i=1..m} D(x, x_i)    over the last m = min(n, kept) kept snapshots

and x is kept when ``s(x) ≥ θ_t``. The cut-off is the output of a controller that makes the
kept rate follow the budget (``d_min = "auto"``; docs/ARCHITECTURE.md §Budgets)::

    R    = min(snapshots_per_hour, bytes_per_hour / b̂) / 3600   target, snapshots per second
    ρ̂    = offered snapshots per second over the last window_s of data
    r*   = R / ρ̂                (or keep_share; the smaller one where both are set)
    S    = kept − Σ target       surplus so far, in snapshots, never below −r*·ρ̂·H
    θ_t  = Q_{1−r*}(novelties offered over the last window_s) · exp(clip(S / (r*·ρ̂·H), ±4))

with H = ``horizon_s``; θ_t = 0 (keep) while r* ≥ 1 or fewer than two novelties are known.

Time coverage. The score compared with θ_t (and kept in the window) is the novelty times a
time-gap factor, and a snapshot too soon after the last kept one is never kept::

    Δt_u = 1 / (r*·ρ̂)            the spacing uniform sampling would have at the target
    v(x) = s(x) · (Δt / Δt_u)^γ   Δt: time since the newest kept snapshot (γ = gap_exponent)
    keep iff v(x) ≥ θ_t and Δt ≥ min_gap · Δt_u     (the decided score is 0 when too soon)

so a long hole makes even a "similar" view worth keeping, and a burst (a rest, where every
novelty is ~0 and θ_t falls to its floor, then motion) is capped at 1/min_gap × the target
rate instead of spending a minute's budget in a second and starving the entity afterwards.
Defaults γ = 1, min_gap = 0.25 (why and how they were chosen:
docs/decisions/017_online_budget_gap_and_burst_ceiling.md).

The quantile Q is the fast, feed-forward part: it tracks the distribution of novelties, so a
new room (novelties shift up) is kept densely until its novelties fill the window, and a dull
stretch sparsely. Alone it would keep ``r*`` of a stationary stream only if the novelties did
not depend on θ; they do (a higher cut-off keeps older references, so later frames look more
novel), and it cannot rise above the window's largest novelty. The integral term removes
both: it scales θ_t by ``e`` per horizon's target of surplus (a multiplicative step, so it
works in the novelty's own units whatever they are), which pays a surplus back within about
H seconds and makes the kept total over any long stretch R·T up to a bounded number of
snapshots. The deficit that counts is bounded by one horizon's target, so a long pause (or
frames the frequency ceiling refused) cannot bank budget for a burst later.

``b̂``, the stored bytes of a kept snapshot, starts at its uncompressed size (so the filter
errs towards keeping less) and follows the sizes the writer reports through
:meth:`AdaptiveSimilarityFilter.observe_stored` (``Memory``'s consolidation thread does so).

Costs per snapshot: Eq. 1's distances as the fixed filter, two array stores and, every
``every`` decisions, one ``np.partition`` of the window (a few thousand floats).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robolethe.budget import MAX_SIZE, MAX_SNAPSHOTS_PER_HOUR, MIN_SHARE, MIN_SNAPSHOTS_PER_HOUR
from robolethe.filters.base import (
    Decision,
    check_count,
    check_duration,
    check_number,
)
from robolethe.filters.similarity import SimilarityFilter, SimilarityState

#: Most novelties the window holds (a 100 Hz stream fills 3000 in 30 s); older ones drop out.
WINDOW_CAPACITY = 4096
#: Bound on the integral term's exponent: θ_t moves at most e⁴ away from the quantile.
_MAX_CORRECTION = 4.0
#: The smallest cut-off while a target holds.
_TINY = 1e-12
#: Default γ of the time-gap factor (Δt / Δt_u)^γ.
GAP_EXPONENT = 1.0
#: Default share of Δt_u under which nothing is kept (a burst ceiling).
MIN_GAP = 0.25
#: Weight of the newest size report in b̂ (an exponential mean over reports, per snapshot).
_SIZE_WEIGHT = 0.02
#: Largest ``gap_exponent`` γ: the gap Δt / Δt_u stays below 4e22 (Δt < 2**63 ns; Δt_u >
#: 1 ns / 4096, the window holding at most 4096 offers at least 1 ns apart), and
#: (4e22)^10 ≈ 1e226 is still a float; γ = 1 by default.
MAX_GAP_EXPONENT = 10.0


@dataclass(slots=True)
class AdaptiveState:
    """Per-entity state: Eq. 1's references, the window of novelties and the controller's.

    Attributes:
        similarity: the references and candidate of Eq. 1 (as for the fixed filter).
        novelties, times_ns: ring buffers of the offered novelties and their times.
        size: how many entries the ring holds; ``head``: where the next one goes.
        theta: the cut-off in force.
        surplus: S, kept minus target so far, in snapshots.
        last_ns: time of the last evaluated snapshot (the target accrues between them).
        evaluated_ns: time of the snapshot evaluated last, so accept() counts only kept ones
            (not those a reopened LTM primes the references with).
        since_update: decisions since θ was last recomputed.
        bytes_per_kept: b̂; ``None`` until the first snapshot (its uncompressed size) is seen.
        reported: whether a size report has replaced the uncompressed first guess.
        rate: R with the current b̂ (``None``: a share only).
        floor: the most negative S may get (−one horizon's target).
        offered, kept: counts since the state was made.
        last_kept_ns: time of the newest kept snapshot (the gap factor's Δt starts there).
        spacing_s: Δt_u, the spacing of uniform sampling at the target (0: no target yet).
    """

    similarity: SimilarityState
    novelties: np.ndarray = field(default_factory=lambda: np.zeros(WINDOW_CAPACITY))
    times_ns: np.ndarray = field(
        default_factory=lambda: np.zeros(WINDOW_CAPACITY, dtype=np.int64))
    size: int = 0
    head: int = 0
    theta: float = 0.0
    surplus: float = 0.0
    last_ns: int | None = None
    evaluated_ns: int | None = None
    since_update: int = 0
    bytes_per_kept: float | None = None
    reported: bool = False
    rate: float | None = None
    floor: float = 0.0
    offered: int = 0
    kept: int = 0
    last_kept_ns: int | None = None
    spacing_s: float = 0.0


@dataclass(frozen=True)
class AdaptiveSimilarityFilter:
    """Keep x if Eq. 1's novelty ``(1/m)·Σ D(x, x_i)`` is at least θ_t, the cut-off that makes
    the kept rate follow a budget (module docstring).

    At least one target must be set; the policy loader takes them from the rule's (or the
    top-level) budget for ``d_min = "auto"``. The rates hold per entity.

    Args:
        n, distance, fields: as for :class:`~robolethe.filters.similarity.SimilarityFilter`.
        snapshots_per_hour: target kept snapshots per hour of data time, in
            [:data:`~robolethe.budget.MIN_SNAPSHOTS_PER_HOUR`,
            :data:`~robolethe.budget.MAX_SNAPSHOTS_PER_HOUR`] (one in 2**63 ns to one per ns).
        bytes_per_hour: target stored bytes per hour of data time (1 to 2**63 − 1).
        keep_share: target share of the offered snapshots to keep, in
            [:data:`~robolethe.budget.MIN_SHARE`, 1] (2**-63 to 1; the controller's spacing
            1 / (share · offered rate) then stays finite).
        window_s: seconds of data time whose novelties set the quantile (and ρ̂); a
            duration from 1 ns to 2**63 ns (about 292 years: it is subtracted, in integer
            ns, from snapshot times).
        horizon_s: seconds over which a surplus or deficit is paid back (H); a duration
            from 1 ns to 2**63 ns.
        every: recompute θ every this many decisions (at every one until the window holds
            this many): an integer from 1 to :data:`WINDOW_CAPACITY` (the window never
            holds more, so a larger interval would recompute at every decision).
        gap_exponent: γ of the time-gap factor ``(Δt / Δt_u)^γ`` that multiplies the
            novelty (module docstring), in [0, :data:`MAX_GAP_EXPONENT`]; 0 is Eq. 1's
            novelty alone.
        min_gap: in [0, 1): nothing is kept less than ``min_gap · Δt_u`` after the last kept
            snapshot (a ceiling on bursts at 1 / min_gap times the target rate; 0: none).

    Raises:
        ValueError: naming the parameter, for any value out of type or range, or no target.
    """

    n: int = 1
    distance: str = "mse"
    fields: tuple[str, ...] | None = None
    snapshots_per_hour: float | None = None
    bytes_per_hour: float | None = None
    keep_share: float | None = None
    window_s: float = 30.0
    horizon_s: float = 30.0
    every: int = 16
    gap_exponent: float = GAP_EXPONENT
    min_gap: float = MIN_GAP
    _eq1: SimilarityFilter = field(init=False, repr=False, compare=False)

    mechanism = "similarity"
    cost = 10

    def __post_init__(self) -> None:
        # The fixed filter checks n, distance and fields, and computes Eq. 1 for this one.
        eq1 = SimilarityFilter(0.0, self.n, self.distance, self.fields)
        object.__setattr__(self, "_eq1", eq1)
        object.__setattr__(self, "n", eq1.n)
        object.__setattr__(self, "fields", eq1.fields)
        if self.snapshots_per_hour is not None:
            rate = check_number(self.snapshots_per_hour, "snapshots_per_hour", minimum=0,
                                exclusive=True, maximum=MAX_SNAPSHOTS_PER_HOUR)
            if rate < MIN_SNAPSHOTS_PER_HOUR:
                raise ValueError(f"`snapshots_per_hour` must be at least "
                                 f"{MIN_SNAPSHOTS_PER_HOUR:.3g} (one snapshot in 2**63 ns), "
                                 f"got {rate:g}")
            object.__setattr__(self, "snapshots_per_hour", rate)
        if self.bytes_per_hour is not None:
            object.__setattr__(self, "bytes_per_hour", check_number(
                self.bytes_per_hour, "bytes_per_hour", minimum=1, maximum=MAX_SIZE))
        if self.keep_share is not None:
            share = check_number(self.keep_share, "keep_share", minimum=0, exclusive=True)
            if not MIN_SHARE <= share <= 1:
                raise ValueError(f"`keep_share` must be in [2**-63, 1], got {share:g}")
            object.__setattr__(self, "keep_share", share)
        if self.snapshots_per_hour is None and self.bytes_per_hour is None \
                and self.keep_share is None:
            raise ValueError("an adaptive similarity threshold needs a target: "
                             "snapshots_per_hour, bytes_per_hour or keep_share")
        object.__setattr__(self, "window_s",
                           check_duration(self.window_s, "window_s", positive=True))
        object.__setattr__(self, "horizon_s",
                           check_duration(self.horizon_s, "horizon_s", positive=True))
        object.__setattr__(self, "every", check_count(self.every, "every", WINDOW_CAPACITY))
        object.__setattr__(self, "gap_exponent", check_number(
            self.gap_exponent, "gap_exponent", minimum=0, maximum=MAX_GAP_EXPONENT))
        gap = check_number(self.min_gap, "min_gap", minimum=0)
        if gap >= 1:
            raise ValueError(f"`min_gap` must be in [0, 1), got {self.min_gap!r}")
        object.__setattr__(self, "min_gap", gap)

    # --- the OnlineFilter protocol -------------------------------------------------------

    def new_state(self) -> AdaptiveState:
        return AdaptiveState(self._eq1.new_state())

    def compared_fields(self) -> tuple[str, ...] | None:
        return self.fields

    def evaluate(self, state: AdaptiveState, time_ns: int, fields: dict[str, Any]) -> Decision:
        """Judge x against θ_t; record its novelty and the target it accrues."""
        score, x = self._eq1.score(state.similarity, fields)
        state.similarity.candidate = (time_ns, x)  # as the fixed filter: reused if kept
        last, state.last_ns = state.last_ns, time_ns
        state.evaluated_ns = time_ns
        state.offered += 1
        if last is None:
            if state.bytes_per_kept is None:
                state.bytes_per_kept = float(_nbytes(fields))
            state.rate = self.target_rate(state)
        # S accrues the target of the time since the last offer (or this snapshot's share).
        due = self.keep_share if self.keep_share is not None else 0.0
        if state.rate is not None and last is not None:
            accrued = state.rate * (time_ns - last) * 1e-9
            due = min(due, accrued) if self.keep_share is not None else accrued
        surplus = state.surplus - due
        state.surplus = surplus if surplus > state.floor else state.floor
        if score is None:  # nothing to compare with yet: always kept
            return Decision(self.mechanism, True, None, state.theta)
        if self.gap_exponent > 0 and state.spacing_s > 0 and state.last_kept_ns is not None:
            gap = (time_ns - state.last_kept_ns) * 1e-9 / state.spacing_s
            score = score * (gap ** self.gap_exponent if gap > 0 else 0.0)
        if self.min_gap > 0 and state.spacing_s > 0 and state.last_kept_ns is not None \
                and (time_ns - state.last_kept_ns) * 1e-9 < self.min_gap * state.spacing_s:
            too_soon = True
        else:
            too_soon = False
        i = state.head
        state.novelties[i] = score
        state.times_ns[i] = time_ns
        state.head = i + 1 if i + 1 < WINDOW_CAPACITY else 0
        if state.size < WINDOW_CAPACITY:
            state.size += 1
        state.since_update += 1
        if state.since_update >= self.every or state.size < self.every:
            state.since_update = 0
            self._update(state, time_ns)
        theta = state.theta
        if too_soon:  # the gate is a factor 0 of the decided score (not of the window's)
            score = 0.0
        return Decision(self.mechanism, score >= theta, score, theta)

    def accept(self, state: AdaptiveState, time_ns: int, fields: dict[str, Any]) -> None:
        if state.evaluated_ns == time_ns:  # not a reference primed from a reopened LTM
            state.kept += 1
            state.surplus += 1.0
        if state.last_kept_ns is None or time_ns > state.last_kept_ns:
            state.last_kept_ns = time_ns
        self._eq1.accept(state.similarity, time_ns, fields)

    # --- feedback from the writer --------------------------------------------------------

    @property
    def wants_sizes(self) -> bool:
        """Whether stored sizes matter (a byte rate is converted to snapshots with them)."""
        return self.bytes_per_hour is not None

    def observe_stored(self, state: AdaptiveState, snapshots: int, stored_bytes: int) -> None:
        """Fold the stored size of ``snapshots`` kept snapshots (``stored_bytes`` in all) into
        b̂; the first report replaces the uncompressed guess."""
        if snapshots < 1 or stored_bytes < 1:
            return
        per = stored_bytes / snapshots
        if not state.reported or state.bytes_per_kept is None:
            state.bytes_per_kept, state.reported = per, True
        else:
            w = 1.0 - (1.0 - _SIZE_WEIGHT) ** min(snapshots, 1000)
            state.bytes_per_kept += w * (per - state.bytes_per_kept)
        state.rate = self.target_rate(state)

    # --- the controller ------------------------------------------------------------------

    def target_rate(self, state: AdaptiveState) -> float | None:
        """R, target kept snapshots per second of data (``None``: only a share is set)."""
        rate = None
        if self.snapshots_per_hour is not None:
            rate = self.snapshots_per_hour / 3600.0
        if self.bytes_per_hour is not None and state.bytes_per_kept:
            by_bytes = self.bytes_per_hour / 3600.0 / state.bytes_per_kept
            rate = by_bytes if rate is None else min(rate, by_bytes)
        return rate

    def _update(self, state: AdaptiveState, time_ns: int) -> None:
        """Recompute θ_t from the window's novelties, r* and S."""
        values, oldest_ns = self._window(state, time_ns - round(self.window_s * 1e9))
        count = len(values)
        span_s = (time_ns - oldest_ns) * 1e-9
        if count < 2 or span_s <= 0:
            state.theta = 0.0  # nothing to learn from yet (or since a pause): keep
            return
        offered_rate = (count - 1) / span_s
        share = state.rate / offered_rate if state.rate is not None else 1.0
        if self.keep_share is not None:
            share = min(share, self.keep_share)
        if share >= 1.0:
            state.theta, state.floor = 0.0, -offered_rate * self.horizon_s
            state.spacing_s = 0.0
            return
        state.spacing_s = 1.0 / (share * offered_rate)
        due = share * offered_rate * self.horizon_s  # the target of one horizon, snapshots
        # Unused budget of more than one horizon is not banked (a pause, a frequency ceiling).
        state.floor = -due
        correction = state.surplus / due
        correction = -_MAX_CORRECTION if correction < -_MAX_CORRECTION else (
            _MAX_CORRECTION if correction > _MAX_CORRECTION else correction)
        rank = min(count - 1, round((1.0 - share) * count))
        theta = float(np.partition(values, rank)[rank]) * math.exp(correction)
        # A cut-off of 0 would keep exact repeats; they are never worth a byte of budget.
        state.theta = theta if theta > _TINY else _TINY


    @staticmethod
    def _window(state: AdaptiveState, cutoff_ns: int) -> tuple[np.ndarray, int]:
        """The novelties offered at or after ``cutoff_ns``, oldest first, and the oldest's
        time; older ones leave the ring for good (times only grow, so each half of the ring
        is sorted and a binary search finds the cut)."""
        times, novelties, head, size = state.times_ns, state.novelties, state.head, state.size
        if size <= head:  # one stretch: [head - size, head)
            start = head - size
            cut = start + int(np.searchsorted(times[start:head], cutoff_ns))
            values = novelties[cut:head]
        else:  # wrapped: [capacity - (size - head), capacity) then [0, head)
            start = WINDOW_CAPACITY - (size - head)
            cut = start + int(np.searchsorted(times[start:], cutoff_ns))
            if cut < WINDOW_CAPACITY:
                values = np.concatenate((novelties[cut:], novelties[:head]))
            else:
                cut = int(np.searchsorted(times[:head], cutoff_ns))
                values = novelties[cut:head]
        state.size = len(values)
        return values, int(times[cut]) if state.size else cutoff_ns


def _nbytes(fields: dict[str, Any]) -> int:
    """Uncompressed bytes of a snapshot, counted as the writer counts what it is offered."""
    return sum(v.nbytes if isinstance(v, np.ndarray) else 8 for v in fields.values())
