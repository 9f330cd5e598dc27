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

Presets ship in ``robolethe/policies/`` (``none`` and ``table1-1`` … ``table1-16``).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

from robolethe.errors import InvalidIDError, PolicyError
from robolethe.filters import FilterChain, FrequencyFilter, SimilarityFilter
from robolethe.filters.base import OnlineFilter
from robolethe.ids import IDLike, MemoryID, entity_id

_ONLINE_KEYS = {
    "frequency": {"delta_wait_ms"},
    "similarity": {"distance", "d_min", "n", "fields"},
}
#: Offline steps and their parameters; the offline pass (``sleep``) interprets them.
_OFFLINE_KEYS = {
    "decay": {"mode", "function", "a_min", "tau_s", "d"},
    "encoding": {"encoder", "fields"},
    "latent": {"distance", "a_min_latent", "n"},
}
_OFFLINE_FLAGS = {"keep_raw"}
_DECAY_MODES = {"normalized": {"exponential", "ebbinghaus"},
                "age": {"exponential", "ebbinghaus", "actr"}}


@dataclass(frozen=True)
class Rule:
    """The mechanisms for the entities under ``match`` (``None`` matches every entity)."""

    match: MemoryID | None
    online: tuple[OnlineFilter, ...] = ()
    offline: Mapping[str, Any] = field(default_factory=dict)

    def specificity(self) -> int:
        return 0 if self.match is None else 1 + sum(n is not None for n in self.match.names[1:])


@dataclass(frozen=True)
class Policy:
    """A named set of rules. Build with :meth:`load`, :meth:`from_toml` or :meth:`preset`."""

    name: str
    description: str = ""
    rules: tuple[Rule, ...] = ()
    text: str = ""

    def rule_for(self, entity: IDLike) -> Rule:
        """The most specific rule matching ``entity`` (an empty rule if none matches)."""
        eid = entity_id(entity)
        best: Rule | None = None
        for rule in self.rules:
            if rule.match is None or rule.match.contains(eid):
                if best is None or rule.specificity() > best.specificity():
                    best = rule
        return best if best is not None else Rule(None)

    def chain_for(self, entity: IDLike) -> FilterChain:
        """A fresh online filter chain (with fresh per-entity state) for ``entity``."""
        return FilterChain(self.rule_for(entity).online)

    @property
    def has_online(self) -> bool:
        return any(r.online for r in self.rules)

    @property
    def has_offline(self) -> bool:
        return any(any(k in r.offline for k in _OFFLINE_KEYS) for r in self.rules)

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
            return cls.from_toml(source, origin=str(path))
        raise PolicyError(f"unknown policy {text!r}: not a preset "
                          f"({', '.join(preset_names())}) and not a .toml file")

    @classmethod
    def preset(cls, name: str) -> Policy:
        if name not in preset_names():
            raise PolicyError(f"unknown preset {name!r}; presets: {', '.join(preset_names())}")
        text = (resources.files("robolethe") / "policies" / f"{name}.toml").read_text("utf-8")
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
        unknown = set(doc) - {"name", "description", "rule", "paper_row"}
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
        return cls(name, str(doc.get("description", "")), rules, text)

    def describe(self) -> str:
        """One line per rule: what it does, in words."""
        lines = []
        for r in self.rules or (Rule(None),):
            parts = []
            for f in r.online:
                if isinstance(f, FrequencyFilter):
                    parts.append(f"frequency δ_wait={f.delta_wait_ms:g} ms")
                elif isinstance(f, SimilarityFilter):
                    fields = ",".join(f.fields) if f.fields else "all fields"
                    parts.append(f"similarity {f.distance} d_min={f.d_min:g} n={f.n} on {fields}")
            for step in ("decay", "encoding", "latent"):
                if step in r.offline:
                    params = " ".join(f"{k}={v}" for k, v in r.offline[step].items())
                    parts.append(f"offline {step} {params}".rstrip())
            if "keep_raw" in r.offline:
                parts.append(f"keep_raw={r.offline['keep_raw']}")
            target = "*" if r.match is None else str(r.match)
            lines.append(f"{target}: {'; '.join(parts) if parts else 'keep everything'}")
        return "\n".join(lines)


def _parse_rule(doc: Any, where: str) -> Rule:
    if not isinstance(doc, dict):
        raise PolicyError(f"{where}: a rule must be a table")
    unknown = set(doc) - {"match", "online", "offline"}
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
        if kind not in _ONLINE_KEYS:
            raise PolicyError(f"{where}: unknown online filter {kind!r} "
                              f"(known: {', '.join(_ONLINE_KEYS)})")
        _check_keys(params, _ONLINE_KEYS[kind], f"{where}, online.{kind}")
        try:
            if kind == "frequency":
                online.append(FrequencyFilter(_number(params, "delta_wait_ms", where)))
            else:
                fields = params.get("fields")
                if fields is not None and (not isinstance(fields, list)
                                           or not all(isinstance(x, str) for x in fields)):
                    raise PolicyError(f"{where}: online.similarity.fields must be a list of names")
                online.append(SimilarityFilter(
                    d_min=_number(params, "d_min", where),
                    n=params.get("n", 1),
                    distance=params.get("distance", "mse"),
                    fields=tuple(fields) if fields is not None else None,
                ))
        except (ValueError, TypeError) as err:
            if isinstance(err, PolicyError):
                raise
            raise PolicyError(f"{where}, online.{kind}: {err}") from err
    offline_doc = doc.get("offline", {})
    if not isinstance(offline_doc, dict):
        raise PolicyError(f"{where}: `offline` must be a table")
    for step, params in offline_doc.items():
        if step in _OFFLINE_FLAGS:
            if not isinstance(params, bool):
                raise PolicyError(f"{where}: offline.{step} must be true or false")
            continue
        if step not in _OFFLINE_KEYS:
            raise PolicyError(f"{where}: unknown offline step {step!r} "
                              f"(known: {', '.join([*_OFFLINE_KEYS, *_OFFLINE_FLAGS])})")
        _check_keys(params, _OFFLINE_KEYS[step], f"{where}, offline.{step}")
    if "decay" in offline_doc:
        decay = offline_doc["decay"]
        mode = decay.get("mode", "normalized")
        function = decay.get("function", "exponential")
        if mode not in _DECAY_MODES or function not in _DECAY_MODES[mode]:
            raise PolicyError(f"{where}: offline.decay mode={mode!r} function={function!r} is "
                              "not one of normalized:{exponential,ebbinghaus}, "
                              "age:{exponential,ebbinghaus,actr}")
        _number(decay, "a_min", where)
    if "latent" in offline_doc:
        _number(offline_doc["latent"], "a_min_latent", where)
    return Rule(match, tuple(online), offline_doc)


def _check_keys(params: Any, allowed: set[str], where: str) -> None:
    if not isinstance(params, dict):
        raise PolicyError(f"{where}: must be a table")
    unknown = set(params) - allowed
    if unknown:
        raise PolicyError(f"{where}: unknown keys {sorted(unknown)} "
                          f"(allowed: {', '.join(sorted(allowed))})")


def _number(params: Mapping[str, Any], key: str, where: str) -> float:
    if key not in params:
        raise PolicyError(f"{where}: missing `{key}`")
    value = params[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise PolicyError(f"{where}: `{key}` must be a number, got {value!r}")
    return float(value)


def preset_names() -> list[str]:
    """Names of the shipped presets, ``none`` first, Table I rows in order."""
    folder = resources.files("robolethe") / "policies"
    names = [p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml")]

    def order(name: str) -> tuple[int, int, str]:
        if name == "none":
            return (0, 0, name)
        if name.startswith("table1-") and name[7:].isdigit():
            return (1, int(name[7:]), name)
        return (2, 0, name)

    return sorted(names, key=order)
