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
memory on top of it. An online rate (``bytes_per_hour``, ``snapshots_per_hour``) is a target
for the adaptive similarity threshold only (``d_min = "auto"``): a rule or top-level budget
with a rate that no ``d_min = "auto"`` filter follows is refused at load, since nothing
online would honour it (a fixed ``d_min`` ignores rates; the frequency filter is a fixed
ceiling, not a rate).

Each table's keys are the parameters of its mechanism's class (e.g. ``[rule.offline.decay]``
→ :class:`~robolethe.filters.decay.DecayFilter`), which holds their defaults and ranges; a
policy is parsed into those objects when it loads, so a bad value (NaN, a string, a negative
count) is refused then, naming the file, the rule and the key.

Presets ship in ``robolethe/policies/`` (``none`` and ``table1-1`` … ``table1-16``).
"""

from __future__ import annotations

import inspect
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

from robolethe.budget import Budget
from robolethe.errors import InvalidIDError, PolicyError
from robolethe.filters import (
    DecayFilter,
    EncodingStep,
    FilterChain,
    FrequencyFilter,
    LatentFilter,
    SimilarityFilter,
)
from robolethe.filters.base import OnlineFilter
from robolethe.ids import IDLike, MemoryID, entity_id
from robolethe.policies import preset_names, preset_text

#: Online filters by policy key; each class's constructor parameters are its TOML keys.
_ONLINE: dict[str, Callable[..., OnlineFilter]] = {
    "frequency": FrequencyFilter,
    "similarity": SimilarityFilter,
}
#: Offline steps by policy key, in the order ``sleep`` runs them (see :class:`OfflineSteps`).
_OFFLINE_STEPS = ("decay", "encoding", "latent")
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
    """

    decay: DecayFilter | None = None
    encoding: EncodingStep | None = None
    latent: LatentFilter | None = None
    keep_raw: bool = True

    def __post_init__(self) -> None:
        for name, kind in (("decay", DecayFilter), ("encoding", EncodingStep),
                           ("latent", LatentFilter)):
            value = getattr(self, name)
            if value is not None and not isinstance(value, kind):
                raise ValueError(f"`{name}` must be a {kind.__name__} or None, got {value!r}")
        if not isinstance(self.keep_raw, bool):
            raise ValueError(f"`keep_raw` must be true or false, got {self.keep_raw!r}")

    @property
    def has_steps(self) -> bool:
        """Whether any step is set (``keep_raw`` alone does nothing: it needs encoding)."""
        return self.decay is not None or self.encoding is not None or self.latent is not None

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
        return parts


@dataclass(frozen=True)
class Rule:
    """The mechanisms for the entities under ``match`` (``None`` matches every entity).

    ``budget`` (from ``[rule.budget]``) is shared by the entities the rule matches; ``None``:
    the rule sets no budget of its own.
    """

    match: MemoryID | None
    online: tuple[OnlineFilter, ...] = ()
    offline: OfflineSteps = field(default_factory=OfflineSteps)
    budget: Budget | None = None

    def specificity(self) -> int:
        return 0 if self.match is None else 1 + sum(n is not None for n in self.match.names[1:])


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
        return FilterChain(self.rule_for(entity).online)

    @property
    def has_online(self) -> bool:
        return any(r.online for r in self.rules)

    @property
    def has_offline(self) -> bool:
        return any(r.offline.has_steps for r in self.rules)

    @property
    def has_budget(self) -> bool:
        """Whether the policy has a budget anywhere (top level or any rule)."""
        return self.budget is not None or any(r.budget is not None for r in self.rules)

    # --- loading -------------------------------------------------------------------------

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

        Raises:
            PolicyError: naming ``origin`` and the offending key, for any invalid content.
        """
        try:
            doc = tomllib.loads(text)
        except tomllib.TOMLDecodeError as err:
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
        rules = tuple(_parse_rule(r, f"{origin}, rule {i + 1}") for i, r in enumerate(rules_doc))
        seen: set[str] = set()
        for r in rules:
            key = str(r.match) if r.match is not None else "*"
            if key in seen:
                raise PolicyError(f"{origin}: two rules match {key!r}")
            seen.add(key)
        budget = (Budget.from_table(doc["budget"], f"{origin}, budget") if "budget" in doc
                  else None)
        _check_rates(budget, rules, origin)
        return cls(name, str(doc.get("description", "")), rules, text, budget)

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
            parts += r.offline.describe()
            if r.budget is not None:
                parts.append(f"budget shared by the entities it matches: {r.budget.describe()}")
            target = "*" if r.match is None else str(r.match)
            lines.append(f"{target}: {'; '.join(parts) if parts else 'keep everything'}")
        return "\n".join(lines)


def _parse_rule(doc: object, where: str) -> Rule:
    if not isinstance(doc, dict):
        raise PolicyError(f"{where}: a rule must be a table")
    unknown = set(doc) - {"match", "online", "offline", "budget"}
    if unknown:
        raise PolicyError(f"{where}: unknown keys {sorted(unknown)}")
    match_text = doc.get("match", "*")
    try:
        match = None if match_text == "*" else MemoryID.parse(match_text)
    except InvalidIDError as err:
        raise PolicyError(f"{where}: bad match {match_text!r}: {err}") from err
    if match is not None and match.time_ns is not None:
        raise PolicyError(f"{where}: match {match_text!r} must not carry a time")
    online_doc = doc.get("online", {})
    if not isinstance(online_doc, dict):
        raise PolicyError(f"{where}: `online` must be a table")
    online: list[OnlineFilter] = []
    for kind, params in online_doc.items():
        if kind not in _ONLINE:
            raise PolicyError(f"{where}: unknown online filter {kind!r} "
                              f"(known: {', '.join(_ONLINE)})")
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

    offline = OfflineSteps(decay=step(DecayFilter, "decay"),
                           encoding=step(EncodingStep, "encoding"),
                           latent=step(LatentFilter, "latent"), keep_raw=keep_raw)
    budget = Budget.from_table(doc["budget"], f"{where}, budget") if "budget" in doc else None
    return Rule(match, tuple(online), offline, budget)


def _check_rates(top: Budget | None, rules: tuple[Rule, ...], origin: str) -> None:
    """Refuse an online rate that no filter follows.

    Raises:
        PolicyError: naming the budget and its rate key.
    """
    for i, r in enumerate(rules):
        if r.budget is not None and r.budget.has_rate:
            raise PolicyError(f"{origin}, rule {i + 1}, budget: `{_rate_key(r.budget)}` is an "
                              "online rate, which only an adaptive similarity filter follows "
                              "(`d_min = \"auto\"` in [rule.online.similarity]); this rule has "
                              "none, and a fixed d_min or the frequency filter ignores rates")
    if top is not None and top.has_rate:
        raise PolicyError(f"{origin}, budget: `{_rate_key(top)}` is an online rate, which only "
                          "an adaptive similarity filter follows (`d_min = \"auto\"` in "
                          "[rule.online.similarity]); no rule has one")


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
