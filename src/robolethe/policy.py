"""Forgetting policies: which mechanisms, with which parameters, for which entities.

A policy is a small TOML file. Each ``[[rule]]`` matches a part of the memory hierarchy by
ID prefix (``"*"`` matches everything); an entity gets the most specific matching rule.
A rule lists its online filters (run while snapshots leave working memory) and its offline
steps (run by ``robolethe sleep``)::

    name = "table1-6"
    description = "Frequency 200 ms + MSE similarity"

    [[rule]]
    match = "Vision"
    [rule.online.frequency]
    delta_wait_ms = 200
    [rule.online.similarity]
    distance = "mse"
    d_min = 50.0
    n = 2
    fields = ["image"]
    [rule.offline.decay]
    a_min = 1.679
    [rule.offline.encoding]
    encoder = "wae"
    [rule.offline.latent]
    a_min_latent = 0.1

A ``[budget]`` table caps the whole memory and a ``[rule.budget]`` table the entities its
rule matches (:mod:`robolethe.budget` has the keys and units)::

    [budget]
    bytes = "20 GB"
    [[rule]]
    match = "Vision"
    [rule.budget]
    bytes = "15 GiB"
    floor = "200 MB"

An entity's budget is that of the most specific matching rule that has one
(:meth:`Policy.budget_for`); the top-level budget (:attr:`Policy.budget`) holds for the whole
memory on top of it. Sizes (``bytes``) are shared by the entities a rule matches.

Online rates (``bytes_per_hour``, ``snapshots_per_hour``, per hour of data time) hold per
entity and are followed only by the adaptive similarity threshold,
``[rule.online.similarity] d_min = "auto"`` (:mod:`robolethe.filters.adaptive`): it follows
the most specific budget with a rate or a share (``bytes = "1%"``: keep that share of what is
offered) among its rule's, the less specific rules' and the top level's, and is refused at
load if there is none. A rule budget with a rate is refused unless that rule has a
``d_min = "auto"`` filter, and a top-level rate unless some such filter follows it: nothing
else online would honour a rate (a fixed ``d_min`` ignores it; a frequency filter, where
configured, stays a hard ceiling on top of the adaptive threshold)::

    [[rule]]
    match = "Vision"
    [rule.online.frequency]
    delta_wait_ms = 100           # never more than 10 Hz, whatever the budget allows
    [rule.online.similarity]
    d_min = "auto"                # θ_t follows the rate below
    n = 2
    fields = ["image"]
    [rule.budget]
    bytes_per_hour = "50 MB"

A ``[rule.sightings]`` table (:mod:`robolethe.filters.sightings`) uses what the robot's
perception named in each frame (a text field, ``labels = "cup,plate"``): online, a frame
naming something no kept frame showed within ``min_interval_s`` is kept whatever the filters
say; offline, a budget never evicts the newest ``protect`` frames of each name (nor, with
``pose``, the robot's pose before each)::

    [rule.sightings]
    field = "labels"
    min_interval_s = 0.5
    protect = 1
    pose = "RobotState/Localization/tiago/global_pose"

Each table's keys are the parameters of its mechanism's class (e.g. ``[rule.offline.decay]``
→ :class:`~robolethe.offline.decay.DecayFilter`), which holds their defaults and ranges; a
policy is parsed into those objects when it loads, so a bad value (NaN, a string, a negative
count) is refused then, naming the file, the rule and the key.

Presets ship in ``robolethe/policies/`` (``none`` and ``table1-1`` … ``table1-16``).
"""

from __future__ import annotations

import inspect
import tomllib
import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from robolethe.budget import Budget
from robolethe.errors import InvalidIDError, PolicyError
from robolethe.filters import FilterChain, FrequencyFilter, SimilarityFilter
from robolethe.filters.adaptive import AdaptiveSimilarityFilter
from robolethe.filters.base import OnlineFilter
from robolethe.filters.scan import ScanSimilarityFilter
from robolethe.filters.sightings import Sightings
from robolethe.ids import IDLike, MemoryID, entity_id
from robolethe.offline.decay import DecayFilter
from robolethe.offline.encoding import EncodingStep
from robolethe.offline.latent import LatentFilter
from robolethe.offline.tiers import TierStep
from robolethe.policies import preset_names, preset_text
from robolethe.units import format_size

__all__ = ["OfflineSteps", "Policy", "PolicyWarning", "Rule"]

#: Online filters by policy key; each class's constructor parameters are its TOML keys.
_ONLINE: dict[str, Callable[..., OnlineFilter]] = {
    "frequency": FrequencyFilter,
    "similarity": SimilarityFilter,
    "scan": ScanSimilarityFilter,  # laser scans, invalid beams handled (filters/scan.py)
}
#: Offline steps by policy key, in the order ``sleep`` runs them (see :class:`OfflineSteps`).
_OFFLINE_STEPS = ("decay", "encoding", "latent", "tiers")
_OFFLINE_FLAGS = ("keep_raw",)

_T = TypeVar("_T")


@dataclass(frozen=True)
class OfflineSteps:
    """A rule's offline steps, run by ``robolethe sleep`` in this order; ``None``: skipped.

    Args:
        decay: time-based decay (Eq. 2 and the lifelong variants).
        encoding: encode images into latents.
        latent: the latent filter (Eq. 3).
        keep_raw: keep raw images once encoded (``False``: drop them; recall decodes the
            latent instead).
        tiers: storage tiers by age (raw → lossy → latent only; :mod:`robolethe.offline.tiers`),
            after the latent filter, before the budget.
    """

    decay: DecayFilter | None = None
    encoding: EncodingStep | None = None
    latent: LatentFilter | None = None
    keep_raw: bool = True
    tiers: TierStep | None = None

    def __post_init__(self) -> None:
        for name, kind in (("decay", DecayFilter), ("encoding", EncodingStep),
                           ("latent", LatentFilter), ("tiers", TierStep)):
            value = getattr(self, name)
            if value is not None and not isinstance(value, kind):
                raise ValueError(f"`{name}` must be a {kind.__name__} or None, got {value!r}")
        if not isinstance(self.keep_raw, bool):
            raise ValueError(f"`keep_raw` must be true or false, got {self.keep_raw!r}")
        if self.tiers is not None and self.tiers.needs_latents and self.encoding is None:
            raise ValueError("tiers: `latent_after` keeps images as latents only, so the rule "
                             "needs an encoding step ([rule.offline.encoding])")

    @property
    def has_steps(self) -> bool:
        """Whether any step is set (``keep_raw`` alone does nothing: it needs encoding)."""
        return (self.decay is not None or self.encoding is not None or self.latent is not None
                or self.tiers is not None)

    def describe(self) -> list[str]:
        """Each step and its parameters, in words."""
        parts = []
        if self.decay is not None:
            d = self.decay
            text = f"offline decay {d.mode} {d.function} a_min={d.a_min:g}"
            if d.tau_s is not None:
                text += f" tau={d.tau_s:g} s"
            if d.function == "actr":
                text += f" d={d.d:g}"
            parts.append(text)
        if self.encoding is not None:
            e = self.encoding
            target = ",".join(e.fields) if e.fields else "the image field"
            parts.append(f"offline encoding {e.encoder} on {target}")
        if self.latent is not None:
            lat = self.latent
            parts.append(f"offline latent {lat.distance} a_min_latent={lat.a_min_latent:g} "
                         f"n={lat.n}")
        if not self.keep_raw:
            parts.append("keep_raw=false (recall decodes latents)")
        if self.tiers is not None:
            parts.append(self.tiers.describe())
        return parts


class PolicyWarning(UserWarning):
    """A policy does something other than it looks like (e.g. a rule that matches nothing)."""


@dataclass(frozen=True)
class Rule:
    """The mechanisms for the entities under ``match`` (``None`` matches every entity).

    ``budget`` (from ``[rule.budget]``) is shared by the entities the rule matches; ``None``:
    the rule sets no budget of its own. ``sightings`` (from ``[rule.sightings]``,
    :mod:`robolethe.filters.sightings`): the names its snapshots carry keep the newest view of
    each, online and from the budget.
    """

    match: MemoryID | None
    online: tuple[OnlineFilter, ...] = ()
    offline: OfflineSteps = field(default_factory=OfflineSteps)
    budget: Budget | None = None
    sightings: Sightings | None = None

    def specificity(self) -> int:
        return _specificity(self.match)


@dataclass(frozen=True)
class Policy:
    """A named set of rules. Build with :meth:`load`, :meth:`from_toml` or :meth:`preset`.

    ``budget`` (from the top-level ``[budget]``) caps the whole memory; ``None``: no cap.
    """

    name: str
    description: str = ""
    rules: tuple[Rule, ...] = ()
    text: str = ""
    budget: Budget | None = None

    def rule_for(self, entity: IDLike) -> Rule:
        """The most specific rule matching ``entity`` (an empty rule if none matches)."""
        eid = entity_id(entity)
        best: Rule | None = None
        for rule in self.rules:
            if rule.match is None or rule.match.contains(eid):
                if best is None or rule.specificity() > best.specificity():
                    best = rule
        return best if best is not None else Rule(None)

    def unmatched(self, entities: Iterable[IDLike]) -> list[str]:
        """The ``match`` of every rule that matches none of ``entities`` (a misspelt match,
        ``"Vison"``, would otherwise do nothing without a word)."""
        ids = [entity_id(e) for e in entities]
        return [("*" if r.match is None else str(r.match)) for r in self.rules
                if not any(r.match is None or r.match.contains(e) for e in ids)]

    def unmatched_texts(self, entities: Iterable[IDLike], where: object) -> list[str]:
        """What :meth:`warn_unmatched` says, without warning (for reports).

        Nothing for a shipped preset: its rules cover the usual hierarchy (Vision,
        RobotState), and a recording need not have every part of it.
        """
        ids = list(entities)
        if not ids or (self.name in preset_names() and self.text == preset_text(self.name)):
            return []
        names = sorted(map(str, ids))
        shown = ", ".join(names[:6]) + (f", … ({len(names)} in all)" if len(names) > 6 else "")
        return [f"policy {self.name}: rule match = {m!r} matches no entity of {where} (its "
                f"entities: {shown}); that rule did nothing" for m in self.unmatched(ids)]

    def warn_unmatched(self, entities: Iterable[IDLike], where: object) -> list[str]:
        """Warn (:class:`PolicyWarning`) of each rule that matches none of ``entities``.

        Args:
            entities: the entities the policy was applied to (nothing is said for none).
            where: what they are, for the message (an LTM path, a bag).

        Returns:
            The warnings' texts.
        """
        texts = self.unmatched_texts(entities, where)
        for text in texts:
            warnings.warn(text, PolicyWarning, stacklevel=2)
        return texts

    def budget_for(self, entity: IDLike) -> Budget | None:
        """The budget of the most specific rule matching ``entity`` that has one.

        ``None`` if no matching rule has a budget; the top-level :attr:`budget` is not
        returned here (it caps the whole memory, not one rule's entities).
        """
        eid = entity_id(entity)
        best: Rule | None = None
        for rule in self.rules:
            if rule.budget is not None and (rule.match is None or rule.match.contains(eid)):
                if best is None or rule.specificity() > best.specificity():
                    best = rule
        return best.budget if best is not None else None

    def chain_for(self, entity: IDLike) -> FilterChain:
        """A fresh online filter chain (with fresh per-entity state) for ``entity``."""
        rule = self.rule_for(entity)
        return FilterChain(rule.online, rule.sightings)

    @property
    def has_online(self) -> bool:
        return any(r.online for r in self.rules)

    @property
    def has_offline(self) -> bool:
        """Whether ``sleep`` has work: an offline step, or a byte budget to evict to."""
        budgets = [self.budget, *(r.budget for r in self.rules)]
        return (any(r.offline.has_steps for r in self.rules)
                or any(b is not None and (b.bytes is not None or b.bytes_share is not None)
                       for b in budgets))

    def signature(self) -> str:
        """A short digest of the policy's text without its ``name`` line: two policies with
        the same rules have the same signature (the experiments share work between them)."""
        import hashlib

        text = "\n".join(line for line in self.text.splitlines() if not line.startswith("name"))
        return hashlib.sha1(text.encode()).hexdigest()[:16]

    @property
    def has_budget(self) -> bool:
        """Whether the policy has a budget anywhere (top level or any rule)."""
        return self.budget is not None or any(r.budget is not None for r in self.rules)

    # --- loading -------------------------------------------------------------------------

    @property
    def extras(self) -> list[str]:
        """The extras this policy's offline steps need: ``["encoder"]`` where a rule encodes
        images (``[rule.offline.encoding]``; storage tiers that keep latents only need one
        too), else none. Online filters, decay, the latent filter on raw vectors, storage
        tiers without latents and budgets are core."""
        if any(rule.offline.encoding is not None for rule in self.rules):
            return ["encoder"]
        return []

    def check_extras(self, what: str | None = None) -> None:
        """Say which of :attr:`extras` are not installed.

        Args:
            what: ``None`` (loading the policy): warn with a :class:`PolicyWarning`, since
                online filtering works without them; else the feature about to run the
                offline steps (``"robolethe sleep"``): raise.

        Raises:
            MissingExtraError: with ``what``, an extra is missing.
        """
        from robolethe.extras import (
            MissingExtraError,
            describe_extras,
            install_hint,
            missing_extras,
        )

        missing = missing_extras(self.extras)
        if not missing:
            return
        if what is not None:
            raise MissingExtraError(missing, f"{what} with policy {self.name!r} (it encodes "
                                    "images)")
        warnings.warn(f"policy {self.name!r} encodes images at its sleeps, which needs "
                      f"{describe_extras(missing)} ({install_hint(missing)}); its online "
                      "filters work without it", PolicyWarning, stacklevel=4)

    @classmethod
    def load(cls, name_or_path: str | Path | Policy) -> Policy:
        """A preset by name, or a TOML file by path."""
        if isinstance(name_or_path, Policy):
            return name_or_path
        text = str(name_or_path)
        if text in preset_names():
            return cls.preset(text)
        path = Path(text)
        if path.suffix == ".toml" or path.exists():
            try:
                source = path.read_text(encoding="utf-8")
            except OSError as err:
                raise PolicyError(f"cannot read policy file {path}: {err}") from err
            except UnicodeDecodeError as err:
                raise PolicyError(f"policy file {path} is not UTF-8 text: {err}") from err
            return cls.from_toml(source, origin=str(path))
        raise PolicyError(f"unknown policy {text!r}: not a preset "
                          f"({', '.join(preset_names())}) and not a .toml file")

    @classmethod
    def preset(cls, name: str) -> Policy:
        if name not in preset_names():
            raise PolicyError(f"unknown preset {name!r}; presets: {', '.join(preset_names())}")
        text = preset_text(name)
        return cls.from_toml(text, origin=f"preset {name}")

    @classmethod
    def from_toml(cls, text: str, origin: str = "policy") -> Policy:
        """Parse and validate policy TOML.

        Every numeric key is checked against what the implementation holds (durations fit
        2**63 ns, counts and sizes 2**63 − 1, thresholds are finite; docs/ARCHITECTURE.md
        §Policy keys and their limits), so a policy that loads runs.

        A policy whose sleeps encode images while the ``encoder`` extra is missing loads
        (its online filters work without it) with a :class:`PolicyWarning` naming the extra.

        Raises:
            PolicyError: naming ``origin`` and the offending key, for any invalid content
                (one line: TOML nested too deeply for the parser included).
        """
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as err:
            raise PolicyError(f"{origin}: not valid TOML: {err}") from err
        except RecursionError:  # tomllib recurses once per level of nested arrays and tables
            raise PolicyError(f"{origin}: nested too deeply (arrays or inline tables within "
                              "each other, more levels than the TOML parser can follow)") from None
        except ValueError as err:  # an integer of more digits than int() converts (4300)
            raise PolicyError(f"{origin}: not valid TOML: {err}") from err
        unknown = set(doc) - {"name", "description", "rule", "paper_row", "budget"}
        if unknown:
            raise PolicyError(f"{origin}: unknown top-level keys {sorted(unknown)}")
        name = doc.get("name")
        if not isinstance(name, str) or not name:
            raise PolicyError(f"{origin}: a policy needs a `name`")
        rules_doc = doc.get("rule", [])
        if not isinstance(rules_doc, list):
            raise PolicyError(f"{origin}: `rule` must be an array of tables ([[rule]])")
        budget = (Budget.from_table(doc["budget"], f"{origin}, budget") if "budget" in doc
                  else None)
        wheres = [f"{origin}, rule {i + 1}" for i in range(len(rules_doc))]
        heads = [_parse_head(r, where) for r, where in zip(rules_doc, wheres, strict=True)]
        seen: set[str] = set()
        for match, _ in heads:
            key = str(match) if match is not None else "*"
            if key in seen:
                raise PolicyError(f"{origin}: two rules match {key!r}")
            seen.add(key)
        # Budgets with an online target, for d_min = "auto": the rules' then the top level's.
        targets = [(_specificity(match), match, b, where)
                   for (match, b), where in zip(heads, wheres, strict=True)
                   if b is not None and _has_target(b)]
        if budget is not None and _has_target(budget):
            targets.append((-1, None, budget, f"{origin}, budget"))
        followed: set[str] = set()

        def target_for(match: MemoryID | None) -> tuple[Budget, str] | None:
            """The most specific budget with an online target over every entity of
            ``match`` (its rule's, a less specific rule's, or the top level's)."""
            best: tuple[int, Budget, str] | None = None
            for rank, other, b, where in targets:
                covers = other is None or (match is not None and other.contains(match))
                if covers and (best is None or rank > best[0]):
                    best = (rank, b, where)
            if best is None:
                return None
            followed.add(best[2])
            return best[1], best[2]

        rules = tuple(_parse_rule(r, where, head, target_for)
                      for r, where, head in zip(rules_doc, wheres, heads, strict=True))
        _check_rates(budget, rules, origin, followed)
        policy = cls(name, str(doc.get("description", "")), rules, text, budget)
        policy.check_extras()  # a warning naming the extra its sleeps would need
        return policy

    def describe(self) -> str:
        """One line per rule: what it does, in words (a first line for a top-level budget)."""
        lines = []
        if self.budget is not None:
            lines.append(f"whole memory: budget {self.budget.describe()}")
        for r in self.rules or (Rule(None),):
            parts = []
            for f in r.online:
                if isinstance(f, FrequencyFilter):
                    parts.append(f"frequency δ_wait={f.delta_wait_ms:g} ms")
                elif isinstance(f, SimilarityFilter):
                    fields = ",".join(f.fields) if f.fields else "all fields"
                    parts.append(f"similarity {f.distance} d_min={f.d_min:g} n={f.n} on {fields}")
                elif isinstance(f, AdaptiveSimilarityFilter):
                    parts.append(_describe_auto(f))
                elif isinstance(f, ScanSimilarityFilter):
                    parts.append(f"scan {f.distance} d_min={f.d_min:g} n={f.n} on {f.field} "
                                 "(invalid beams as range_max)")
            parts += r.offline.describe()
            if r.sightings is not None:
                parts.append(r.sightings.describe())
            if r.budget is not None:
                b = r.budget
                scope = [text for text, has in (
                    ("sizes for its entities together", b.bytes is not None
                     or b.bytes_share is not None),
                    ("rates per entity", b.has_rate)) if has]
                parts.append(f"budget {b.describe()}"
                             + (f" ({', '.join(scope)})" if scope else ""))
            target = "*" if r.match is None else str(r.match)
            lines.append(f"{target}: {'; '.join(parts) if parts else 'keep everything'}")
        return "\n".join(lines)


def _describe_auto(f: AdaptiveSimilarityFilter) -> str:
    fields = ",".join(f.fields) if f.fields else "all fields"
    goals = []
    if f.snapshots_per_hour is not None:
        goals.append(f"{f.snapshots_per_hour:g} snapshots")
    if f.bytes_per_hour is not None:
        goals.append(format_size(f.bytes_per_hour))
    goal = " and ".join(goals) + " per hour per entity" if goals else ""
    if f.keep_share is not None:
        goal += (", at most " if goal else "") + f"{f.keep_share:.3g} of the snapshots offered"
    return (f"similarity {f.distance} d_min=auto n={f.n} on {fields} (θ keeps {goal}; "
            f"the quantile of {f.window_s:g} s of novelties, surplus repaid over "
            f"{f.horizon_s:g} s)")


def _specificity(match: MemoryID | None) -> int:
    return 0 if match is None else 1 + sum(n is not None for n in match.names[1:])


def _has_target(budget: Budget) -> bool:
    """Whether ``budget`` gives the adaptive similarity threshold something to follow."""
    return budget.has_rate or budget.bytes_share is not None


def _parse_head(doc: object, where: str) -> tuple[MemoryID | None, Budget | None]:
    """A rule's match and budget (what other rules' ``d_min = "auto"`` may need)."""
    if not isinstance(doc, dict):
        raise PolicyError(f"{where}: a rule must be a table")
    unknown = set(doc) - {"match", "online", "offline", "budget", "sightings"}
    if unknown:
        raise PolicyError(f"{where}: unknown keys {sorted(unknown)}")
    match_text = doc.get("match", "*")
    try:
        match = None if match_text == "*" else MemoryID.parse(match_text)
    except InvalidIDError as err:
        raise PolicyError(f"{where}: bad match {match_text!r}: {err}") from err
    if match is not None and match.time_ns is not None:
        raise PolicyError(f"{where}: match {match_text!r} must not carry a time")
    budget = Budget.from_table(doc["budget"], f"{where}, budget") if "budget" in doc else None
    return match, budget


def _parse_rule(doc: dict[str, Any], where: str,
                head: tuple[MemoryID | None, Budget | None],
                target_for: Callable[[MemoryID | None], tuple[Budget, str] | None]) -> Rule:
    match, budget = head
    online_doc = doc.get("online", {})
    if not isinstance(online_doc, dict):
        raise PolicyError(f"{where}: `online` must be a table")
    online: list[OnlineFilter] = []
    for kind, params in online_doc.items():
        if kind not in _ONLINE:
            raise PolicyError(f"{where}: unknown online filter {kind!r} "
                              f"(known: {', '.join(_ONLINE)})")
        if kind == "similarity":
            online.append(_similarity(params, f"{where}, online.{kind}",
                                      lambda: target_for(match)))
        else:
            online.append(_build(_ONLINE[kind], params, f"{where}, online.{kind}"))
    offline_doc = doc.get("offline", {})
    if not isinstance(offline_doc, dict):
        raise PolicyError(f"{where}: `offline` must be a table")
    unknown_steps = [k for k in offline_doc if k not in (*_OFFLINE_STEPS, *_OFFLINE_FLAGS)]
    if unknown_steps:
        raise PolicyError(f"{where}: unknown offline step {unknown_steps[0]!r} "
                          f"(known: {', '.join([*_OFFLINE_STEPS, *_OFFLINE_FLAGS])})")
    keep_raw = offline_doc.get("keep_raw", True)
    if not isinstance(keep_raw, bool):
        raise PolicyError(f"{where}, offline: `keep_raw` must be true or false, "
                          f"got {keep_raw!r}")

    def step(cls: Callable[..., _T], key: str) -> _T | None:
        if key not in offline_doc:
            return None
        return _build(cls, offline_doc[key], f"{where}, offline.{key}")

    try:
        offline = OfflineSteps(decay=step(DecayFilter, "decay"),
                               encoding=step(EncodingStep, "encoding"),
                               latent=step(LatentFilter, "latent"), keep_raw=keep_raw,
                               tiers=step(TierStep, "tiers"))
    except ValueError as err:  # a combination of steps that cannot work (PolicyError passes)
        if isinstance(err, PolicyError):
            raise
        raise PolicyError(f"{where}, offline: {err}") from err
    sightings = (_build(Sightings, doc["sightings"], f"{where}, sightings")
                 if "sightings" in doc else None)
    return Rule(match, tuple(online), offline, budget, sightings)


#: Keys of ``[rule.online.similarity]`` with ``d_min = "auto"`` (the targets come from budgets).
_AUTO_KEYS = ("d_min", "n", "distance", "fields", "window_s", "horizon_s", "gap_exponent",
              "min_gap")


def _similarity(params: object, where: str,
                target: Callable[[], tuple[Budget, str] | None]) -> OnlineFilter:
    """A fixed-threshold :class:`SimilarityFilter`, or for ``d_min = "auto"`` an
    :class:`AdaptiveSimilarityFilter` following the budget ``target()`` finds.

    Raises:
        PolicyError: naming ``where`` and the key, for a bad table or no budget to follow.
    """
    d_min = params.get("d_min") if isinstance(params, dict) else None
    if d_min != "auto":
        if isinstance(d_min, str):
            raise PolicyError(f"{where}: `d_min` must be a number or \"auto\", got {d_min!r}")
        return _build(SimilarityFilter, params, where)
    assert isinstance(params, dict)
    unknown = set(params) - set(_AUTO_KEYS)
    if unknown:
        raise PolicyError(f"{where}: unknown keys {sorted(unknown)} with d_min = \"auto\" "
                          f"(allowed: {', '.join(_AUTO_KEYS)}; the targets come from budgets)")
    found = target()
    if found is None:
        raise PolicyError(f"{where}: d_min = \"auto\" needs a budget to follow: "
                          "`snapshots_per_hour`, `bytes_per_hour` or `bytes` as a share "
                          "(\"1%\") in this rule's [rule.budget], a less specific rule's, or "
                          "the top-level [budget]")
    budget, _ = found
    kw = {k: v for k, v in params.items() if k != "d_min"}
    kw.update(snapshots_per_hour=budget.snapshots_per_hour,
              bytes_per_hour=budget.bytes_per_hour, keep_share=budget.online_share)
    try:
        return AdaptiveSimilarityFilter(**kw)
    except (ValueError, TypeError) as err:
        raise PolicyError(f"{where}: {err}") from err


def _check_rates(top: Budget | None, rules: tuple[Rule, ...], origin: str,
                 followed: set[str]) -> None:
    """Refuse an online rate that no filter follows: a rule's own rate needs a
    ``d_min = "auto"`` filter in that rule; the top level's, one anywhere that follows it.

    Raises:
        PolicyError: naming the budget and its rate key.
    """
    for i, r in enumerate(rules):
        if r.budget is not None and r.budget.has_rate and not any(
                isinstance(f, AdaptiveSimilarityFilter) for f in r.online):
            raise PolicyError(f"{origin}, rule {i + 1}, budget: `{_rate_key(r.budget)}` is an "
                              "online rate, which only an adaptive similarity filter follows "
                              "(`d_min = \"auto\"` in [rule.online.similarity]); this rule has "
                              "none, and a fixed d_min or the frequency filter ignores rates")
    if top is not None and top.has_rate and f"{origin}, budget" not in followed:
        raise PolicyError(f"{origin}, budget: `{_rate_key(top)}` is an online rate, which only "
                          "an adaptive similarity filter follows (`d_min = \"auto\"` in "
                          "[rule.online.similarity]); no rule has one that follows it")


def _rate_key(budget: Budget) -> str:
    return "bytes_per_hour" if budget.bytes_per_hour is not None else "snapshots_per_hour"


def _build(cls: Callable[..., _T], params: object, where: str) -> _T:
    """``cls(**params)`` for a policy table: its keys are ``cls``'s parameter names.

    Raises:
        PolicyError: naming ``where`` and the key, for a non-table, an unknown or missing key,
            or a value the constructor refuses.
    """
    if not isinstance(params, dict):
        raise PolicyError(f"{where}: must be a table")
    signature = inspect.signature(cls).parameters
    unknown = set(params) - set(signature)
    if unknown:
        raise PolicyError(f"{where}: unknown keys {sorted(unknown)} "
                          f"(allowed: {', '.join(signature)})")
    for name, parameter in signature.items():
        if parameter.default is inspect.Parameter.empty and name not in params:
            raise PolicyError(f"{where}: missing `{name}`")
    try:
        return cls(**params)
    except (ValueError, TypeError) as err:
        raise PolicyError(f"{where}: {err}") from err
