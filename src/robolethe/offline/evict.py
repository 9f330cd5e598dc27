"""Budgeted forgetting, offline: evict the least valuable snapshots until the memory fits.

The last forgetting step of :func:`robolethe.offline.sleep.sleep` (after decay, encoding, the
latent filter and ``keep_raw``, so it counts the bytes that will stay; before the vacuum).
Budgets (:mod:`robolethe.budget`) bound stored bytes, the snapshots' stored data with latents
(:meth:`~robolethe.store.SQLiteReader.sizes`): the top-level ``[budget]`` over every entity,
a ``[rule.budget]`` over the entities whose most specific rule with a budget is that rule
(:meth:`~robolethe.policy.Policy.budget_for`). Rule budgets are met first (their entities are
disjoint), then the whole memory's over what is left: meeting both at once would take joint
states that the camera's own budget was about to free.

- Targets: ``bytes`` as given; a share (``bytes = "1%"``) of the raw bytes, per entity
  ``offered × mean sampled bytes`` from the size sample (``EntityInfo.sampled``) once it
  holds :data:`MIN_SAMPLED` snapshots, else ``offered × mean stored bytes`` (uncompressed
  offered bytes for an entity with nothing stored), re-estimated over what is kept until it
  stands still (at most :data:`MAX_ROUNDS` rounds), so the next sleep with nothing new
  evicts nothing. The report has both estimates (``raw_bytes_first``,
  ``raw_bytes_estimate``).
- Never evicted: a snapshot within ``protect_recent`` of its entity's newest (the newest
  always), one a ``[rule.sightings]`` protects (:mod:`robolethe.filters.sightings`), anything
  that would take an entity below its ``floor``, and with ``coverage`` the last kept snapshot
  of a span of the entity's past (:func:`robolethe.budget.coverage_edges`; ledger mechanism
  ``coverage`` where the value alone would have evicted it). Several budgets over one
  entity: the longest protection and the highest floor hold.
- Order: lowest value (:mod:`robolethe.offline.value`) per byte saved first, the bytes in
  units of the entity's mean snapshot at the pass start, so entities compare by their own
  change; ties to the older. A heap with lazy deletion (an eviction revalues only its two
  neighbours): O(n log n). With ``last_seen`` an image entity's value is the loss of
  :mod:`robolethe.offline.lastseen` (what forgetting a frame would change of the answers to
  "where did I last see this?"), and an eviction also revalues the frame's neighbours in
  each of its words.
- Stop: as soon as every budget is met (so at most one snapshot past what a budget needs).
  An unmeetable budget is reported (``met: false``) with a :class:`BudgetWarning`; an
  absolute budget below the smallest snapshot it covers is a :class:`BudgetError` before
  anything is forgotten; a share below one snapshot, or a rule budget covering no entity, is
  a warning and evicts nothing.
- Writes: every eviction is planned in memory, then written one transaction per entity and
  :class:`Eviction` step with its ledger rows (mechanism ``budget``, score = the value,
  threshold = the pass's cut-off): a kill leaves each entity untouched or done. Kept
  snapshots get no row (every sleep re-judges every stored snapshot) and no sleep mark.
- Steps, in ``steps`` order: :class:`Delete` forgets; with a tiers step
  :class:`robolethe.offline.demote.BudgetDemotion` first keeps the image lossy. A step with
  ``removes = False`` lowers the candidate's bytes and pushes it again, keyed by its value
  over what the next step would save.

Why these choices, and what they were measured against: docs/decisions/008_eviction_value.md
and docs/decisions/010_share_versus_cap.md; the formula in full: docs/internals.md,
"Budgets".
"""

from __future__ import annotations

import heapq
import time
import warnings
import weakref
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from tqdm import tqdm

from robolethe import budget as budgets_module
from robolethe.budget import Budget, coverage_edges
from robolethe.errors import RoboletheError
from robolethe.filters.sightings import newest_sightings, poses_before
from robolethe.ids import MemoryID, entity_id
from robolethe.offline import lastseen
from robolethe.offline.value import (
    EPSILON,
    GAP_EXPONENT,
    EntityValues,
    raw_feature,
    thumbnail,
)
from robolethe.policy import Policy
from robolethe.store import LedgerRow, SQLiteWriter, bulk
from robolethe.store.reader import SQLiteReader
from robolethe.units import format_size

MECHANISM = "budget"
#: The ledger's mechanism for a snapshot the coverage trace kept that the value alone would
#: have evicted (kept = true, score = its value, threshold = the pass's cut-off).
COVERAGE = "coverage"
#: The name of the top-level budget in reports.
WHOLE = "whole memory"
#: At most this many rounds of evicting and re-estimating a share's raw bytes.
MAX_ROUNDS = 20
#: An entity's size sample (``EntityInfo.sampled``) estimates its raw bytes once it holds this
#: many snapshots; before, the stored snapshots' mean does.
MIN_SAMPLED = 8


class BudgetError(RoboletheError):
    """A budget cannot be honoured without emptying the memory (smaller than one snapshot)."""


class BudgetWarning(UserWarning):
    """A budget is not met (protected snapshots and floors hold more), or covers nothing."""


@dataclass
class Candidate:
    """A stored snapshot the pass may evict.

    Attributes:
        entity, time_ns: which snapshot.
        nbytes: its stored bytes now (lower after a demotion).
        value: its value when last computed (:mod:`robolethe.offline.value`).
        stage: how many eviction steps it has had.
    """

    entity: MemoryID
    time_ns: int
    nbytes: int
    value: float
    stage: int = 0


class Eviction(Protocol):
    """One way to make a stored snapshot cost fewer bytes (or none).

    ``evict`` plans (it must not touch the store); ``commit`` applies what was planned for one
    entity in one transaction, with the ledger rows.
    """

    #: The ledger's mechanism for snapshots this step affects.
    mechanism: str
    #: ``True``: the snapshot is gone (its neighbours' values change); ``False``: it stays,
    #: smaller, and may get the next step later.
    removes: bool

    def evict(self, candidate: Candidate) -> int:
        """The bytes this step saves on ``candidate`` (0: it does not apply to it)."""
        ...

    def commit(self, store: SQLiteWriter, entity: MemoryID, chosen: Sequence[Candidate],
               ledger: Sequence[LedgerRow]) -> int:
        """Apply the step to ``chosen`` snapshots of ``entity``, with ``ledger``, in one
        transaction; returns how many snapshots it affected."""
        ...


class Delete:
    """Forget the snapshot for good (:meth:`SQLiteWriter.delete`): saves all its bytes."""

    mechanism = MECHANISM
    removes = True

    def evict(self, candidate: Candidate) -> int:
        return candidate.nbytes

    def commit(self, store: SQLiteWriter, entity: MemoryID, chosen: Sequence[Candidate],
               ledger: Sequence[LedgerRow]) -> int:
        return store.delete(entity, sorted(c.time_ns for c in chosen), ledger)


@dataclass
class BudgetOutcome:
    """One budget's part in a sleep (a row of the report's ``budget`` section).

    Attributes:
        name: ``"whole memory"`` or the rule's match (``"*"`` for a catch-all rule).
        budget: the budget as parsed.
        entities: the entities it covers (stored in the LTM).
        target_bytes: the bytes it allows now (``None``: it sets no byte budget).
        raw_bytes_estimate: for a share, the raw data's bytes it is a share of, estimated
            over what the step kept (the target's base, and what the next sleep will see).
        raw_bytes_first: ... estimated over what was stored when the step began.
        bytes_before, bytes_after: stored bytes of its entities before and after the step.
        evicted, bytes_evicted: what the step forgot of its entities.
        cutoff_value: the largest value it evicted (``None``: nothing).
        protected_bytes: bytes within ``protect_recent`` or protected by sightings (never
            evicted) when the step began.
        met: ``bytes_after <= target_bytes``.
        warning: why not, or why it did nothing.
    """

    name: str
    budget: Budget
    entities: list[MemoryID] = field(default_factory=list)
    target_bytes: int | None = None
    raw_bytes_estimate: int | None = None
    raw_bytes_first: int | None = None
    bytes_before: int = 0
    bytes_after: int = 0
    evicted: int = 0
    bytes_evicted: int = 0
    cutoff_value: float | None = None
    protected_bytes: int = 0
    met: bool = True
    warning: str | None = None
    #: Per entity: snapshots and uncompressed bytes offered, and its raw bytes' estimate
    #: when the step began (for a share's estimate).
    offered: dict[MemoryID, tuple[int, int, int]] = field(default_factory=dict, repr=False)
    #: Per entity: bytes as consolidation stored them over bytes stored now (≥ 1 once storage
    #: tiers demoted some), so a share's raw estimate does not fall with every demotion.
    recorded_ratio: dict[MemoryID, float] = field(default_factory=dict, repr=False)
    #: Per entity with a size sample: its raw bytes estimated from the sample (fixed through
    #: the pass: it does not depend on what is kept).
    sampled_raw: dict[MemoryID, int] = field(default_factory=dict, repr=False)

    @property
    def active(self) -> bool:
        """Whether this budget drives evictions in this pass."""
        return self.target_bytes is not None and self.warning is None and bool(self.entities)

    def to_json(self) -> dict[str, Any]:
        return {"budget": self.name, "describe": self.budget.describe(),
                "entities": len(self.entities), "target_bytes": self.target_bytes,
                "share": self.budget.bytes_share, "raw_bytes_estimate": self.raw_bytes_estimate,
                "raw_bytes_first": self.raw_bytes_first,
                "bytes_before": self.bytes_before, "bytes_after": self.bytes_after,
                "evicted": self.evicted, "bytes_evicted": self.bytes_evicted,
                "cutoff_value": self.cutoff_value, "protected_bytes": self.protected_bytes,
                "met": self.met, "warning": self.warning}


@dataclass
class BudgetPass:
    """What one eviction pass did (``covered``: per entity, snapshots the coverage trace kept
    that the value alone would have evicted)."""

    budgets: list[BudgetOutcome] = field(default_factory=list)
    evicted: dict[MemoryID, int] = field(default_factory=dict)
    cutoff_value: float | None = None
    seconds: dict[str, float] = field(default_factory=dict)
    covered: dict[MemoryID, int] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"cutoff_value": self.cutoff_value,
                "evicted": sum(self.evicted.values()),
                "covered": sum(self.covered.values()),
                "seconds": self.seconds,
                "budgets": [b.to_json() for b in self.budgets]}


# --- budgets and their targets ------------------------------------------------------------


def sample_estimate(offered: int, sampled: int, sampled_nbytes: int) -> int | None:
    """An entity's raw bytes from its size sample (``offered × mean sampled bytes``), or
    ``None`` while the sample holds fewer than :data:`MIN_SAMPLED` snapshots."""
    if sampled < MIN_SAMPLED:
        return None
    return int(round(offered * sampled_nbytes / sampled))


def raw_bytes_of(offered: int, stored: int, stored_bytes: int, offered_nbytes: int,
                 sampled: int = 0, sampled_nbytes: int = 0) -> int:
    """An entity's raw bytes (what policy none would store of what it was offered): exact if
    it stores everything it was offered, else :func:`sample_estimate`, else
    :func:`raw_estimate` over what it stores."""
    if stored >= offered:
        return int(stored_bytes)
    est = sample_estimate(offered, sampled, sampled_nbytes)
    return est if est is not None else raw_estimate(offered, stored, stored_bytes,
                                                    offered_nbytes)


def raw_estimate(offered: int, stored: int, stored_bytes: int, offered_nbytes: int) -> int:
    """An entity's raw data's bytes: ``offered × mean stored bytes per stored snapshot``
    (rounded); with nothing stored, its uncompressed offered bytes."""
    return int(round(offered * stored_bytes / stored)) if stored else offered_nbytes


def budgets(store: SQLiteReader, policy: Policy, strict: bool = True) -> list[BudgetOutcome]:
    """The policy's budgets over this LTM: which entities each covers, its target now and
    its stored bytes. Warns (:class:`BudgetWarning`) of a rule budget that covers no entity
    and of a share smaller than one snapshot.

    Args:
        strict: refuse an absolute budget smaller than one snapshot (``False``: warn, and
            that budget evicts nothing).

    Raises:
        BudgetError: (``strict``) an absolute budget is smaller than the smallest snapshot it
            covers.
    """
    entities = store.entities()
    out: list[BudgetOutcome] = []
    if policy.budget is not None:
        out.append(BudgetOutcome(WHOLE, policy.budget, list(entities)))
    for rule in policy.rules:
        if rule.budget is None:
            continue
        name = "*" if rule.match is None else str(rule.match)
        covered = [e for e in entities if policy.budget_for(e) is rule.budget]
        out.append(BudgetOutcome(name, rule.budget, covered))
    stats: dict[MemoryID, tuple[int, int, int]] = {}  # stored bytes, smallest, raw estimate
    offered: dict[MemoryID, tuple[int, int, int]] = {}
    ratios: dict[MemoryID, float] = {}
    sampled_raw: dict[MemoryID, int] = {}
    for group in out:
        smallest = None
        raw = 0
        for e in group.entities:
            if e not in stats:
                info = store.info(e)
                _, sizes = store.sizes(e)
                stored_sum = int(sizes.sum())
                # The raw data as recorded, not as demoted since (storage tiers shrink it).
                recorded = info.recorded_nbytes if info.recorded_nbytes > stored_sum \
                    else stored_sum
                ratios[e] = recorded / stored_sum if stored_sum else 1.0
                sample = sample_estimate(info.offered, info.sampled, info.sampled_nbytes)
                if sample is not None:
                    est = sampled_raw[e] = sample
                else:
                    est = raw_estimate(info.offered, int(sizes.size), recorded,
                                       info.offered_nbytes)
                stats[e] = (int(sizes.sum()), int(sizes.min()) if sizes.size else -1, est)
                offered[e] = (info.offered, info.offered_nbytes, est)
            nbytes, least, est = stats[e]
            group.bytes_before += nbytes
            group.offered[e] = offered[e]
            group.recorded_ratio[e] = ratios[e]
            if e in sampled_raw:
                group.sampled_raw[e] = sampled_raw[e]
            raw += est
            if least >= 0:
                smallest = least if smallest is None else min(smallest, least)
        group.bytes_after = group.bytes_before
        b = group.budget
        if b.bytes is not None:
            group.target_bytes = b.bytes
        elif b.bytes_share is not None:
            group.raw_bytes_estimate = group.raw_bytes_first = raw
            group.target_bytes = int(b.bytes_share * raw)
        if group.target_bytes is None:
            continue
        if not group.entities:
            group.warning = (f"budget of {group.name!r} ({b.describe()}) covers no entity of "
                             f"{store.path}: nothing to evict")
            warnings.warn(group.warning, BudgetWarning, stacklevel=2)
        elif smallest is not None and group.target_bytes < smallest:
            what = (f"budget of {group.name!r} ({b.describe()}) is "
                    f"{format_size(group.target_bytes)}, smaller than the smallest snapshot it "
                    f"covers ({format_size(smallest)}): only an empty memory would meet it")
            if b.bytes is not None and strict:
                raise BudgetError(f"{store.path}: {what}; nothing was forgotten")
            group.warning = (f"{what}; nothing evicted" if b.bytes is not None else
                             f"{what}; the raw data ({format_size(raw)}) is too little for "
                             "the share yet, nothing evicted")
            group.met = False
            warnings.warn(group.warning, BudgetWarning, stacklevel=2)
        group.met = group.met and group.bytes_before <= group.target_bytes
    return out


# --- the pass -------------------------------------------------------------------------------


class _Entity:
    """One entity's timeline during the pass: a doubly linked list over its stored snapshots
    (plain lists: the loop below touches them one element at a time)."""

    def __init__(self, eid: MemoryID, times: np.ndarray, nbytes: np.ndarray,
                 groups: list[int]) -> None:
        self.eid = eid
        self.times: list[int] = [int(t) for t in times.tolist()]
        self.nbytes: list[int] = [int(b) for b in nbytes.tolist()]
        self.groups = groups
        n = len(self.times)
        self.prev = list(range(-1, n - 1))
        self.next = [*range(1, n), -1]
        self.alive = [True] * n
        self.stage = [0] * n
        self.version = [0] * n
        self.candidate = [False] * n
        self.saving = [0] * n  # what the candidate's next step would save
        self.bytes = sum(self.nbytes)
        self.count = n  # snapshots still kept
        #: Bytes of the entity's mean snapshot at the pass start: savings are counted in it.
        self.unit = self.bytes / n if n else 1.0
        self.floor = 0
        self.values: EntityValues | None = None
        self.weight: list[float] = []  # age weight × use weight
        self.scale = 1.0
        self.spacing = 1.0  # Δ̄ of the gap weight, ns
        self.d_next: list[float | None] = []  # distance to the next kept snapshot
        self.chosen: list[list[tuple[Candidate, float]]] = []  # per step
        #: The coverage trace: per snapshot its span (``None``: no coverage), snapshots
        #: still kept per span, and those coverage kept that the value would have evicted.
        self.span: list[int] | None = None
        self.span_alive: list[int] = []
        self.held: dict[int, float] = {}
        #: With ``last_seen``: the loss terms that replace the value (offline/lastseen.py).
        self.lastseen: lastseen.LastSeen | None = None

    def load(self, values: EntityValues) -> None:
        self.values = values
        self.weight = (values.age * values.use).tolist()
        self.scale = values.scale
        self.spacing = values.spacing_ns
        self.d_next = [*values.consecutive().tolist(), None]

    def value(self, i: int) -> float:
        """:meth:`EntityValues.value` of snapshot ``i`` between its kept neighbours; with
        ``last_seen``, the loss of :mod:`robolethe.offline.lastseen` with that value as the
        tie."""
        if self.lastseen is not None:
            return self.lastseen.value(i, self.classic(i))
        return self.classic(i)

    def classic(self, i: int) -> float:
        """:meth:`EntityValues.value` of snapshot ``i`` between its kept neighbours."""
        p, n = self.prev[i], self.next[i]
        before = self.d_next[p] if p >= 0 else None
        after = self.d_next[i]
        # the newer kept neighbour (filters/value.py): the older one only for the newest
        near = after if after is not None else before
        if near is None:
            return float("inf")
        # The hole evicting it opens (twice the one side at either end), over Δ̄, to the γ.
        t = self.times
        hole = (t[n] - t[p]) if p >= 0 and n >= 0 else 2 * abs(t[n if n >= 0 else p] - t[i])
        gap = hole / self.spacing
        gap = gap if GAP_EXPONENT == 1.0 else gap ** GAP_EXPONENT
        return (EPSILON + near / self.scale) * gap * self.weight[i]

    def candidate_of(self, i: int, value: float) -> Candidate:
        return Candidate(self.eid, self.times[i], self.nbytes[i], value, self.stage[i])


def evict_to_budget(store: SQLiteWriter, policy: Policy,
                    steps: Sequence[Eviction] = (Delete(),),
                    progress: bool = False, strict: bool = True) -> BudgetPass:
    """Evict the least valuable snapshots (per byte saved) until every budget of ``policy``
    is met, honouring ``protect_recent`` and floors (see the module's docstring).

    Args:
        steps: what evicting means, tried in order per snapshot (the last must remove it).
        progress: show a progress bar while the entities' features load.
        strict: as for :func:`budgets`.

    Raises:
        BudgetError: (``strict``) an absolute budget is smaller than the smallest snapshot it
            covers; nothing is evicted.
    """
    return _BudgetEviction(store, policy, steps, progress).run(strict)


class _BudgetEviction:
    """One budget pass: :meth:`plan` loads every candidate's value, :meth:`evict` takes the
    least valuable per byte saved until a set of budgets is met, :meth:`refresh` lowers the
    shares' targets to their estimate over what is kept, :meth:`write` commits the choices
    with their ledger rows."""

    def __init__(self, store: SQLiteWriter, policy: Policy, steps: Sequence[Eviction],
                 progress: bool) -> None:
        self.store, self.policy, self.steps, self.progress = store, policy, steps, progress
        self.result = BudgetPass()
        self.groups: list[BudgetOutcome] = []
        self.ents: list[_Entity] = []
        self.bytes_now: list[int] = []
        self.targets: list[int | None] = []
        self.cutoff: float | None = None
        self.group_cut: list[float | None] = []
        #: The pose entity that places a ``last_seen`` entity's frames (None: none).
        self.pose: MemoryID | None = None
        #: Its stored times and (x, y), read once per pass (None: not read yet).
        self._track: tuple[np.ndarray, np.ndarray] | None = None

    def run(self, strict: bool) -> BudgetPass:
        result = self.result
        start = time.perf_counter()
        groups = self.groups = budgets(self.store, self.policy, strict)
        result.budgets = groups
        over = [g for g in groups if g.active and g.target_bytes is not None
                and g.bytes_before > g.target_bytes]
        if not over:
            result.seconds = {"plan": time.perf_counter() - start}
            return result
        self.plan(over)
        loaded = time.perf_counter()
        # Rule budgets first (disjoint; what they evict is forced), then the whole memory's
        # over what is left: evicting for both at once would take joint states for the whole
        # memory that the camera's own budget was about to free anyway. Rounds until the
        # shares' estimates stand still (one or two).
        rules = {k for k, g in enumerate(groups) if g.name != WHOLE}
        # The cameras evicted by what they last show go first: the pose at each frame they
        # keep is what places its answers, so it is kept before the pose budget is met.
        placed = {k for ent in self.ents if ent.lastseen is not None for k in ent.groups} & rules
        for _ in range(MAX_ROUNDS):
            if placed:
                self.evict(placed)
                self._guard_poses()
            self.evict(rules - placed)
            self.evict(set(range(len(groups))) - rules)
            if not self.refresh():
                break
        planned = time.perf_counter()
        self.write()
        result.seconds = {"load": loaded - start, "plan": planned - loaded,
                          "write": time.perf_counter() - planned}
        return result

    # --- plan ------------------------------------------------------------------------------

    def plan(self, over: list[BudgetOutcome]) -> None:
        """Every entity under a budget that is over gets candidates; the protection and
        floor of each entity come from every budget covering it."""
        groups, store = self.groups, self.store
        index = {id(g): k for k, g in enumerate(groups)}
        cover: dict[MemoryID, list[int]] = {}
        for g in groups:
            for e in g.entities:
                cover.setdefault(e, []).append(index[id(g)])
        wanted = sorted({e for g in over for e in g.entities})
        guarded = sighting_guards(store, self.policy)
        for eid in tqdm(wanted, desc="budget", unit="entity", disable=not self.progress,
                        leave=False):
            times, nbytes = store.sizes(eid)
            if times.size == 0:
                continue
            ent = _Entity(eid, times, nbytes, cover[eid])
            protect_s = max(groups[k].budget.protect_recent_s for k in ent.groups)
            protect_ns = int(round(protect_s * 1e9))
            ent.floor = max(groups[k].budget.floor_for(groups[k].target_bytes)
                            for k in ent.groups)
            protected = times >= times[-1] - protect_ns
            if eid in guarded:
                protected |= np.isin(times, guarded[eid])
            for k in ent.groups:
                groups[k].protected_bytes += int(nbytes[protected].sum())
            candidate = ~protected & (nbytes > 0)
            ent.candidate = candidate.tolist()
            self._cover(ent, times)
            if candidate.any():
                over_it = self._budgets_of(ent)
                decay = next((g.budget.age_decay for g in over_it
                              if g.budget.age_decay is not None), None)
                place_m = next((g.budget.last_seen_m for g in over_it
                                if g.budget.last_seen_m is not None), None)
                names = _names_field(store, self.policy, eid) if place_m is not None else None
                ent.load(_values(store, eid, times, decay,
                                 words=place_m is not None and names is None))
                words = _words(store, eid, times, names) if place_m is not None else None
                if words is not None and place_m is not None:
                    ent.lastseen = lastseen.LastSeen(times, words, self._frame_xy(times),
                                                     place_m, int(times[-1]))
            ent.chosen = [[] for _ in self.steps]
            self.ents.append(ent)
        self.bytes_now = [g.bytes_before for g in groups]
        self.targets = [g.target_bytes if g.active else None for g in groups]
        self.group_cut = [None] * len(groups)
        for ent in self.ents:
            for i in range(len(ent.times)):
                if ent.candidate[i]:
                    self._stage_in(ent, i)

    def _frame_xy(self, times: np.ndarray) -> np.ndarray | None:
        """The robot's (x, y) at each frame time (:func:`robolethe.offline.lastseen.
        positions_at`) from the LTM's pose entity, read once per pass; ``None`` without
        one."""
        if self._track is None:
            self.pose, self._track = _pose_track(self.store)
        if self.pose is None:
            return None
        return lastseen.positions_at(*self._track, times)

    def _guard_poses(self) -> None:
        """Take the pose at or before each frame a ``last_seen`` entity still keeps out of
        the candidates (:func:`robolethe.filters.sightings.poses_before`)."""
        if self.pose is None:
            return
        pose = next((e for e in self.ents if e.eid == self.pose), None)
        if pose is None:
            return
        frames = [t for ent in self.ents if ent.lastseen is not None
                  for i, t in enumerate(ent.times) if ent.alive[i]]
        if not frames:
            return
        keep = poses_before(np.asarray(pose.times, np.int64), np.asarray(frames, np.int64))
        for j in np.flatnonzero(keep).tolist():
            if pose.candidate[j] and pose.alive[j]:
                pose.candidate[j] = False
                for gk in pose.groups:
                    self.groups[gk].protected_bytes += pose.nbytes[j]

    def _budgets_of(self, ent: _Entity) -> list[BudgetOutcome]:
        """The budgets over the entity, its rule's before the whole memory's: the first that
        sets ``age_decay`` or ``coverage`` gives it."""
        return sorted((self.groups[k] for k in ent.groups), key=lambda g: g.name == WHOLE)

    def _cover(self, ent: _Entity, times: np.ndarray) -> None:
        """The entity's coverage spans (:func:`robolethe.budget.coverage_edges`), from the
        first budget over it with ``coverage`` (rule budgets before the whole memory's),
        sized so that one snapshot per span takes at most
        :data:`~robolethe.budget.COVERAGE_SHARE` of the entity's part of that budget's
        target (its part: the target times its share of the budget's bytes now)."""
        for g in self._budgets_of(ent):
            ratio = g.budget.coverage
            if ratio is None or g.target_bytes is None or g.bytes_before <= 0:
                continue
            part = g.target_bytes * ent.bytes / g.bytes_before
            share = budgets_module.COVERAGE_SHARE  # read here: experiments vary it
            cap = int(share * part / ent.unit) if ent.unit > 0 else 0
            edges = coverage_edges(int(times[-1] - times[0]), ratio, cap)
            if edges is None:
                return
            ages = times[-1] - times
            span = np.searchsorted(np.asarray(edges, np.int64), ages, side="right") - 1
            ent.span = span.tolist()
            ent.span_alive = np.bincount(span, minlength=len(edges)).tolist()
            return

    def _is_over(self, k: int) -> bool:
        t = self.targets[k]
        return t is not None and self.bytes_now[k] > t

    def _push(self, heap: list[tuple[float, int, int, int, int]], k: int, i: int) -> None:
        """Push candidate ``i`` of entity ``k`` keyed by its value per byte saved (in units
        of the entity's mean snapshot); ties: the older first."""
        ent = self.ents[k]
        saving = ent.saving[i]
        if saving > 0:
            heapq.heappush(heap, (ent.value(i) * ent.unit / saving, ent.times[i], k, i,
                                  ent.version[i]))

    def _stage_in(self, ent: _Entity, i: int) -> None:
        """Ask the candidate's next step what it would save (once per step, not per push)."""
        steps, n_steps = self.steps, len(self.steps)
        stage = ent.stage[i]
        ent.saving[i] = (steps[stage].evict(ent.candidate_of(i, ent.value(i)))
                         if stage < n_steps else 0)
        # --- storage tiers hook: a step that does not apply to this snapshot (a demotion of
        # a snapshot with no image, or one already lossy) passes it on to the next step.
        while ent.saving[i] <= 0 and not steps[stage].removes and stage + 1 < n_steps:
            stage = ent.stage[i] = stage + 1
            ent.saving[i] = steps[stage].evict(ent.candidate_of(i, ent.value(i)))

    # --- evict -----------------------------------------------------------------------------

    def evict(self, phase: set[int]) -> None:
        """Evict for the budgets in ``phase`` until they are met (or nothing is left)."""
        groups, ents, bytes_now, group_cut = self.groups, self.ents, self.bytes_now, \
            self.group_cut
        n_over = sum(self._is_over(k) for k in phase)
        heap: list[tuple[float, int, int, int, int]] = []
        for k, ent in enumerate(ents):
            if any(gk in phase and self._is_over(gk) for gk in ent.groups):
                for i in range(len(ent.times)):
                    if ent.candidate[i] and ent.alive[i] and ent.saving[i] > 0:
                        heap.append((ent.value(i) * ent.unit / ent.saving[i], ent.times[i],
                                     k, i, ent.version[i]))
        heapq.heapify(heap)
        while n_over and heap:
            _, _, k, i, ver = heapq.heappop(heap)
            ent = ents[k]
            if ver != ent.version[i] or not ent.alive[i]:
                continue  # stale: its value changed since
            binding = [gk for gk in ent.groups if gk in phase and self._is_over(gk)]
            if not binding:
                continue  # its budgets are met; bytes only fall, so they stay met
            saving = ent.saving[i]
            if ent.bytes - saving < ent.floor:
                continue  # the floor only gets closer
            stage = ent.stage[i]
            step = self.steps[stage]
            value = ent.value(i)
            if step.removes and ent.span is not None and ent.span_alive[ent.span[i]] <= 1:
                ent.held[i] = value  # the last of its span: the coverage trace keeps it
                continue
            ent.chosen[stage].append((ent.candidate_of(i, value), value))
            ent.bytes -= saving
            for gk in ent.groups:
                bytes_now[gk] -= saving
                groups[gk].bytes_evicted += saving
                if step.removes:
                    groups[gk].evicted += 1
                cut = group_cut[gk]
                group_cut[gk] = value if cut is None else max(cut, value)
            n_over -= sum(not self._is_over(gk) for gk in binding)
            self.cutoff = value if self.cutoff is None else max(self.cutoff, value)
            if step.removes:
                touched = {ent.prev[i], ent.next[i]}
                _remove(ent, i)
                if ent.span is not None:
                    ent.span_alive[ent.span[i]] -= 1
                if ent.lastseen is not None:  # its words' neighbours answer for it now
                    touched |= ent.lastseen.remove(i)
                for j in touched:
                    if j >= 0 and ent.candidate[j]:
                        ent.version[j] += 1
                        self._push(heap, k, j)
            else:
                ent.nbytes[i] -= saving
                ent.stage[i] += 1
                ent.version[i] += 1
                self._stage_in(ent, i)
                self._push(heap, k, i)

    # --- refresh ---------------------------------------------------------------------------

    def refresh(self) -> bool:
        """Lower each share's target to its estimate over what is kept now; whether any
        fell. The estimate follows the kept snapshots' mean bytes, so a pass that stopped
        at the first estimate would leave the next sleep a lower target with nothing new."""
        by_id = {ent.eid: ent for ent in self.ents}
        changed = False
        for k, g in enumerate(self.groups):
            t, share = self.targets[k], g.budget.bytes_share
            if t is None or share is None:
                continue
            raw = 0
            for e in g.entities:
                n_off, n_bytes, first = g.offered[e]
                ent = by_id.get(e)
                if e in g.sampled_raw:  # the size sample's estimate does not follow evictions
                    raw += g.sampled_raw[e]
                    continue
                raw += first if ent is None else raw_estimate(
                    n_off, ent.count, round(ent.bytes * g.recorded_ratio.get(e, 1.0)), n_bytes)
            new = int(share * raw)
            if new < t:
                self.targets[k] = g.target_bytes = new
                g.raw_bytes_estimate = raw
                changed = True
        return changed

    # --- write -----------------------------------------------------------------------------

    def write(self) -> None:
        """Per entity, per step, one transaction with its ledger rows; then each budget's
        outcome (a warning where one is not met)."""
        result, cutoff = self.result, self.cutoff
        for ent in self.ents:
            total = 0
            for step, chosen in zip(self.steps, ent.chosen, strict=True):
                if not chosen:
                    continue
                rows = [LedgerRow(ent.eid, c.time_ns, step.mechanism, v, cutoff, False)
                        for c, v in sorted(chosen, key=lambda cv: cv[0].time_ns)]
                n = step.commit(self.store, ent.eid, [c for c, _ in chosen], rows)
                if step.removes:
                    total += n
            if total:
                result.evicted[ent.eid] = total
            if ent.held:  # never evicted later: a span's count of kept snapshots only falls
                self.store.write(ledger=[LedgerRow(ent.eid, ent.times[i], COVERAGE,
                                                   ent.held[i], cutoff, True)
                                         for i in sorted(ent.held)])
                result.covered[ent.eid] = len(ent.held)
        result.cutoff_value = cutoff
        for k, g in enumerate(self.groups):
            g.bytes_after = self.bytes_now[k]
            g.cutoff_value = self.group_cut[k]
            if g.target_bytes is not None and g.warning is None:
                g.met = g.bytes_after <= g.target_bytes
                if not g.met and g.entities:
                    g.warning = (f"budget of {g.name!r} ({g.budget.describe()}) not met: "
                                 f"{format_size(g.bytes_after)} stored, target "
                                 f"{format_size(g.target_bytes)}; what is left is protected "
                                 f"({format_size(g.protected_bytes)} within protect_recent "
                                 f"{_protect_text(g.budget)} or kept for sightings) or held "
                                 "by floors")
                    warnings.warn(g.warning, BudgetWarning, stacklevel=4)


def sighting_guards(store: SQLiteReader, policy: Policy) -> dict[MemoryID, np.ndarray]:
    """Per entity, the stored times its rule's sightings protect from the budget: the newest
    ``protect`` frames of each name, and for a ``pose`` entity (``"auto"``: the LTM's pose
    entity, :func:`robolethe.recall.pose_entity`) the newest pose at or before each of them
    (:mod:`robolethe.filters.sightings`)."""
    out: dict[MemoryID, list[np.ndarray]] = {}
    if not any(r.sightings is not None for r in policy.rules):
        return {}
    for eid in store.entities():
        sightings = policy.rule_for(eid).sightings
        if sightings is None or sightings.field not in store.schema(eid):
            continue
        times = store.times(eid)
        if times.size == 0:
            continue
        labels = _labels(store, eid, sightings.field, times)
        frames = times[newest_sightings(times, labels, sightings.protect)]
        out.setdefault(eid, []).append(frames)
        pose: MemoryID | None = None
        if sightings.pose == "auto":
            from robolethe.recall import pose_entity

            pose = pose_entity(store)
        elif sightings.pose is not None and store.has_entity(sightings.pose):
            pose = entity_id(sightings.pose)
        if pose is not None:
            pt = store.times(pose)
            out.setdefault(pose, []).append(pt[poses_before(pt, frames)])
    return {e: np.unique(np.concatenate(parts)) for e, parts in out.items()}


def _protect_text(b: Budget) -> str:
    return f"{b.protect_recent_s:g} s" if b.protect_recent_s else "0 s (the newest)"


def _remove(ent: _Entity, i: int) -> None:
    """Unlink snapshot ``i``; its neighbours become each other's."""
    assert ent.values is not None
    p, n = ent.prev[i], ent.next[i]
    ent.alive[i] = False
    ent.count -= 1
    if p >= 0:
        ent.next[p] = n
        ent.d_next[p] = ent.values.distance(p, n) if n >= 0 else None
    if n >= 0:
        ent.prev[n] = p


# --- features -----------------------------------------------------------------------------


#: Thumbnails per open store, entity and image field, by snapshot time: a memory that sleeps
#: often (a budget trimmed every few seconds) decodes each stored frame once, not at every
#: pass. Held only while the store object lives; a forgotten snapshot's entry goes at the next
#: pass. A frame demoted to a lossy tier keeps its lossless thumbnail.
_THUMBNAILS: weakref.WeakKeyDictionary[
    SQLiteReader, dict[tuple[MemoryID, str], dict[int, np.ndarray]]] = \
    weakref.WeakKeyDictionary()
#: The same for the frames' colour words (offline/lastseen.py), for ``last_seen`` budgets.
_WORDS: weakref.WeakKeyDictionary[
    SQLiteReader, dict[tuple[MemoryID, str], dict[int, np.ndarray]]] = \
    weakref.WeakKeyDictionary()


def _cached(cache: dict[tuple[MemoryID, str], dict[int, np.ndarray]], eid: MemoryID, name: str,
            row: dict[int, int]) -> dict[int, np.ndarray]:
    """The entity's entries for ``name``, those of snapshots forgotten since dropped."""
    known = cache.setdefault((eid, name), {})
    for gone in set(known) - row.keys():
        del known[gone]
    return known


def _labels(store: SQLiteReader, eid: MemoryID, field: str, times: np.ndarray) -> list[Any]:
    """The text field ``field`` of each stored time (``None`` where a snapshot has none)."""
    labels: list[Any] = [None] * times.size
    where = {int(t): i for i, t in enumerate(times.tolist())}
    for t, value in store.data_arrays(eid, field):
        labels[where[int(t)]] = value
    return labels


def _names_field(store: SQLiteReader, policy: Policy, eid: MemoryID) -> str | None:
    """The entity's ``[rule.sightings]`` field if it holds one: its names are its words."""
    sightings = policy.rule_for(eid).sightings
    return (sightings.field if sightings is not None and sightings.field in store.schema(eid)
            else None)


def _known_empty(known: dict[int, np.ndarray], read: list[int]) -> None:
    """Frames read for their colour words that gave no image (kept as a latent only) have
    none: known as such, so the next pass does not read them again."""
    for t in read:
        known.setdefault(t, np.zeros(lastseen.N_WORDS, bool))


def _words(store: SQLiteReader, eid: MemoryID, times: np.ndarray,
           names: str | None) -> np.ndarray | None:
    """The words of each stored frame (offline/lastseen.py): the names the text field
    ``names`` gives it (:func:`_names_field`), else the colour words over every image field,
    decoded once per frame and cached (``None``: the entity has neither)."""
    if names is not None:
        return lastseen.name_words(_labels(store, eid, names, times))
    images = [n for n, s in store.schema(eid).items() if s.is_image]
    if not images:
        return None
    row = {int(t): i for i, t in enumerate(times.tolist())}
    out = np.zeros((times.size, lastseen.N_WORDS), bool)
    cache = _WORDS.setdefault(store, {})
    for name in images:
        known = _cached(cache, eid, name, row)
        missing = [t for t in row if t not in known]
        if missing:
            for t, img in store.data_arrays(eid, name, missing
                                            if len(missing) < len(row) else None):
                known[int(t)] = lastseen.colour_words(img)
            _known_empty(known, missing)
        for t, words in known.items():
            out[row[t]] |= words
    return out


def _pose_track(store: SQLiteReader) -> tuple[MemoryID | None, tuple[np.ndarray, np.ndarray]]:
    """The LTM's pose entity (:func:`robolethe.recall.pose_entity`) and its stored times and
    (x, y) (its planar ``pose`` or its ``position``); ``None`` without one that has either."""
    from robolethe.recall import pose_entity

    empty = (np.zeros(0, np.int64), np.zeros((0, 2)))
    pose = pose_entity(store)
    if pose is None:
        return None, empty
    schema = store.schema(pose)
    name = "pose" if "pose" in schema else "position" if "position" in schema else None
    if name is None:
        return None, empty
    pt: list[int] = []
    xy: list[tuple[float, float]] = []
    for t, value in store.data_arrays(pose, name):
        v = np.asarray(value, np.float64).ravel()
        if v.size >= 2:
            pt.append(int(t))
            xy.append((float(v[0]), float(v[1])))
    if not pt:
        return None, empty
    return pose, (np.asarray(pt, np.int64), np.asarray(xy))


def _values(store: SQLiteReader, eid: MemoryID, times: np.ndarray,
            age_decay: float | None = None, words: bool = False) -> EntityValues:
    """The entity's value terms: latents (cosine) where every stored snapshot has one,
    otherwise thumbnails of its images, otherwise its standardised raw vector (MSE).
    ``words``: also cache the colour words of the frames it decodes (for :func:`_words`)."""
    uses = store.uses(eid)
    lt, lv, _ = store.latents(eid)
    if lt.size == times.size and np.array_equal(lt, times):
        return EntityValues(times, lv, "cosine", uses, age_decay)
    schema = store.schema(eid)
    images = [n for n, s in schema.items() if s.is_image]
    row = {int(t): i for i, t in enumerate(times.tolist())}
    if images:
        parts: list[np.ndarray] = []
        cache = _THUMBNAILS.setdefault(store, {})
        word_cache = _WORDS.setdefault(store, {})
        for name in images:
            block: np.ndarray | None = None
            known = _cached(cache, eid, name, row)
            known_words = _cached(word_cache, eid, name, row) if words else None
            missing = [t for t in row if t not in known]
            if missing:
                for t, img in store.data_arrays(eid, name, missing
                                                if len(missing) < len(row) else None):
                    known[int(t)] = thumbnail(img)
                    if known_words is not None:  # the same decoded frame, not read again
                        known_words[int(t)] = lastseen.colour_words(img)
                if known_words is not None:
                    _known_empty(known_words, missing)
            for t, thumb in known.items():
                if block is None:
                    block = np.full((times.size, thumb.size), np.nan, np.float32)
                block[row[t]] = thumb
            if block is not None:
                parts.append(block)
        if parts:
            # A row left NaN (its raw image dropped, kept as a latent only, while other
            # snapshots are not encoded) is rated as typical by EntityValues.
            return EntityValues(times, np.concatenate(parts, axis=1), "mse", uses, age_decay)
        return EntityValues(times, np.zeros((times.size, 0), np.float32), "mse", uses,
                            age_decay)
    vt, vectors = bulk.raw_vectors(store, eid)
    feats = np.zeros((times.size, 0), np.float32)
    if vectors.size:
        got = raw_feature(vectors)
        feats = np.full((times.size, got.shape[1]), np.nan, np.float32)
        for t, v in zip(vt.tolist(), got, strict=True):
            feats[row[int(t)]] = v
    return EntityValues(times, feats, "mse", uses, age_decay)
