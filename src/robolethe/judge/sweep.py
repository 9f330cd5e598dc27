"""Sweep: what a policy would keep of a recording, for many values of its parameters at once.

``robolethe sweep run.mcap --param Vision:similarity.d_min=5,10,25,50,100`` answers "how much
would each threshold keep of my recording?" per entity, in snapshots and stored bytes, with a
table, JSON and a plot, without writing an LTM per value.

A parameter is ``[MATCH:]MECHANISM.KEY=V1,V2,...``:

- ``MECHANISM`` is ``frequency`` or ``similarity`` (online, Eq. 1) or ``decay`` (offline,
  Eq. 2); ``KEY`` a parameter of that filter (``delta_wait_ms``; ``d_min``, ``n``,
  ``distance``; ``a_min``, ``mode``, ``function``, ``tau_s``, ``d``).
- ``MATCH`` (optional) is the part of the hierarchy it applies to (``Vision``,
  ``RobotState/Localization``); without it, every entity. The rules of the base policy
  (``--policy``, default ``none``) under ``MATCH`` are changed, and a rule for ``MATCH`` is
  added (a copy of the rule that applied there) if there is none; a mechanism the rule lacks
  is added with the library's defaults (a new similarity filter compares every field against
  the last ``n = 2`` kept snapshots by MSE).

Several parameters form a grid (every combination) or, with ``one_at_a_time``, vary one at a
time with the others at the base policy's values.

How it is fast: the recording is decoded once (a bag once, through ingest with policy
``none``), and each entity's snapshots are read once, in time order, and offered to one
:class:`~robolethe.filters.FilterChain` per grid point, the chain a :class:`~robolethe.Memory`
would run. The bytes are the stored bytes of the kept snapshots (a memory with the policy
stores each snapshot as the recording's LTM did). Decay is applied to each grid point's kept
timeline with the same :class:`~robolethe.offline.decay.DecayFilter` ``sleep`` runs (for a
first sleep, as ``replay`` does). So the figures equal a ``replay`` per value, except for what
cannot be predicted without running it: the encoding and latent steps, storage tiers and
byte budgets (``sleep`` evictions) are not applied, and ``d_min = "auto"`` follows stored
sizes in a slightly different rhythm than a live memory (both said in the notes).
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
import re
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from robolethe.errors import PolicyError, SnapshotError
from robolethe.filters.adaptive import AdaptiveSimilarityFilter
from robolethe.filters.frequency import FrequencyFilter
from robolethe.filters.similarity import SimilarityFilter
from robolethe.ids import MemoryID
from robolethe.io.errors import BagError
from robolethe.judge.recording import RecordingLike, open_recording, recording_name, recording_paths
from robolethe.offline.decay import DecayFilter
from robolethe.policy import OfflineSteps, Policy, Rule
from robolethe.store import SQLiteReader, open_ltm

__all__ = ["GridPoint", "Param", "SweepResult", "apply_params", "parse_param", "sweep"]

#: Mechanisms a sweep can vary, and the filter class that holds each one's parameters.
MECHANISMS: dict[str, type[Any]] = {"frequency": FrequencyFilter,
                                    "similarity": SimilarityFilter, "decay": DecayFilter}
#: Reference count of a similarity filter the sweep adds (as the presets use).
NEW_SIMILARITY_N = 2
#: Grid points at most: each holds a filter chain per entity, run on every snapshot.
MAX_POINTS = 1000

_PARAM = re.compile(r"^(?:(?P<match>[^:=]+):)?(?P<mech>[A-Za-z_]+)\.(?P<key>[A-Za-z_]+)"
                    r"=(?P<values>.+)$")


@dataclass(frozen=True)
class Param:
    """One swept parameter: where it applies, which mechanism and key, and its values."""

    text: str
    match: MemoryID | None
    mechanism: str
    key: str
    values: tuple[Any, ...]

    @property
    def label(self) -> str:
        scope = f"{self.match}:" if self.match is not None else ""
        return f"{scope}{self.mechanism}.{self.key}"


def _value(text: str) -> Any:
    t = text.strip()
    if re.fullmatch(r"[+-]?\d{1,18}", t):  # longer ones as floats (int() caps digits)
        return int(t)
    try:
        number = float(t)
    except ValueError:
        return {"true": True, "false": False}.get(t.lower(), t)
    return number


def parse_param(text: str) -> Param:
    """``[MATCH:]MECHANISM.KEY=V1,V2,...`` (module docstring).

    Each value is read as an integer (up to 18 digits), a float (``1e308``; longer integers
    too), ``true``/``false`` or else text. What a value means depends on the rule it changes
    (``decay.function=actr`` needs an age-mode decay), so :func:`apply_params` checks it, by
    the filter's constructor and against the same bounds as a policy file, before a sweep
    does any work: ``frequency.delta_wait_ms=1e308`` is refused there, naming the parameter.

    Raises:
        PolicyError: naming the parameter, for a malformed one, an unknown mechanism or key,
            or an empty or repeated value.
    """
    m = _PARAM.match(text.strip())
    if not m:
        raise PolicyError(f"--param {text!r}: expected [MATCH:]MECHANISM.KEY=V1,V2,... (e.g. "
                          "Vision:similarity.d_min=5,10,25)")
    mech, key = m.group("mech"), m.group("key")
    cls = MECHANISMS.get(mech)
    if cls is None:
        raise PolicyError(f"--param {text!r}: cannot sweep {mech!r}; choose one of "
                          f"{', '.join(MECHANISMS)} (encoding and the latent filter need "
                          "`robolethe replay` per value)")
    # The constructor's parameters (not what it derives, such as the wait in ns).
    keys = [f.name for f in dataclasses.fields(cls) if f.init and f.name != "fields"]
    if key not in keys:
        raise PolicyError(f"--param {text!r}: {mech} has no parameter {key!r} (it has "
                          f"{', '.join(keys)})")
    match = None
    if m.group("match") is not None and m.group("match").strip() not in ("", "*"):
        try:
            match = MemoryID.parse(m.group("match").strip())
        except ValueError as err:
            raise PolicyError(f"--param {text!r}: {err}") from err
    raw = [v for v in m.group("values").split(",")]
    if any(not v.strip() for v in raw):
        raise PolicyError(f"--param {text!r}: an empty value in the list")
    values = tuple(_value(v) for v in raw)
    if len(set(map(repr, values))) != len(values):
        raise PolicyError(f"--param {text!r}: a value is given twice")
    return Param(text, match, mech, key, values)


_REQUIRED = {"frequency": "delta_wait_ms", "similarity": "d_min", "decay": "a_min"}


def _changed_filter(current: Any, param: Param, value: Any) -> Any:
    """``current`` (a filter of ``param``'s mechanism, or ``None``: a new one) with
    ``key = value``; ``None`` if there is none and a new one cannot be made from this key."""
    if current is None and param.key != _REQUIRED[param.mechanism]:
        return None
    try:
        if param.mechanism == "similarity" and isinstance(current, AdaptiveSimilarityFilter):
            if param.key == "d_min":
                return SimilarityFilter(d_min=value, n=current.n, distance=current.distance,
                                        fields=current.fields)
            return dataclasses.replace(current, **{param.key: value})
        if current is not None:
            return dataclasses.replace(current, **{param.key: value})
        kw: dict[str, Any] = {param.key: value}
        if param.mechanism == "similarity":
            kw["n"] = NEW_SIMILARITY_N
        return MECHANISMS[param.mechanism](**kw)
    except (ValueError, TypeError) as err:
        raise PolicyError(f"--param {param.text!r}, value {value!r}: {err}") from err


def _set(rule: Rule, param: Param, value: Any) -> Rule | None:
    """``rule`` with the parameter set; ``None`` if the rule lacks the mechanism and it
    cannot be added from this key."""
    if param.mechanism == "decay":
        decay = _changed_filter(rule.offline.decay, param, value)
        if decay is None:
            return None
        return dataclasses.replace(rule, offline=dataclasses.replace(rule.offline, decay=decay))
    kinds: tuple[type[Any], ...] = (FrequencyFilter,) if param.mechanism == "frequency" else (
        SimilarityFilter, AdaptiveSimilarityFilter)
    online = list(rule.online)
    at = next((i for i, f in enumerate(online) if isinstance(f, kinds)), None)
    changed = _changed_filter(None if at is None else online[at], param, value)
    if changed is None:
        return None
    if at is None:
        online.append(changed)
    else:
        online[at] = changed
    return dataclasses.replace(rule, online=tuple(online))


def apply_params(policy: Policy, settings: Sequence[tuple[Param, Any]]) -> Policy:
    """``policy`` with each ``(param, value)`` set (module docstring), as a new policy.

    A key other than the one a new filter needs (``similarity.n``) changes only the rules
    that have that filter.

    Raises:
        PolicyError: a value the filter refuses, or no rule the parameter could change.
    """
    rules = list(policy.rules)
    for param, value in settings:
        scope = param.match
        added = None
        if not any(r.match == scope for r in rules):
            base = _covering(rules, scope) if scope is not None else Rule(None)
            # Its own budget stays with the rule it came from: a copy would be a second one.
            added = Rule(scope, base.online, base.offline, None)
            rules.append(added)
        changed = 0
        out = []
        for r in rules:
            inside = scope is None or (r.match is not None and scope.contains(r.match))
            new = _set(r, param, value) if inside else r
            if new is None:
                if r is added:
                    continue  # nothing to change there: the copy is not needed
                new = r
            elif inside:
                changed += 1
            out.append(new)
        if not changed:
            need = _REQUIRED[param.mechanism]
            raise PolicyError(f"--param {param.text!r}: the policy {policy.name} has no "
                              f"{param.mechanism} filter{' under ' + str(scope) if scope else ''} "
                              f"to change, and adding one needs `{need}`: sweep "
                              f"{param.mechanism}.{need} too, or use a --policy that has one")
        rules = out
    name = policy.name + "".join(f" {p.label}={v}" for p, v in settings)
    return Policy(name, policy.description, tuple(rules), policy.text, policy.budget)


def _covering(rules: list[Rule], scope: MemoryID) -> Rule:
    """The most specific rule that applies to all of ``scope`` (an empty rule if none)."""
    covering = [r for r in rules if r.match is None or r.match.contains(scope)]
    return max(covering, key=Rule.specificity, default=Rule(None))


@dataclass
class EntityKept:
    """What one grid point keeps of one entity."""

    kept_online: int = 0
    kept: int = 0
    kept_bytes: int = 0
    refused: int = 0


@dataclass
class GridPoint:
    """One combination of values and what its policy keeps, per entity."""

    settings: dict[str, Any]
    policy: Policy
    entities: dict[str, EntityKept] = field(default_factory=dict)

    @property
    def kept(self) -> int:
        return sum(e.kept for e in self.entities.values())

    @property
    def kept_bytes(self) -> int:
        return sum(e.kept_bytes for e in self.entities.values())


@dataclass
class SweepResult:
    """A sweep: the recording's entities (snapshots, stored bytes) and every grid point."""

    recording: str
    base_policy: str
    params: list[Param]
    one_at_a_time: bool
    snapshots: dict[str, int] = field(default_factory=dict)
    bytes: dict[str, int] = field(default_factory=dict)
    points: list[GridPoint] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    #: the paths of the recording (several for a bag split into files)
    sources: list[Path] = field(default_factory=list)

    @property
    def total_snapshots(self) -> int:
        return sum(self.snapshots.values())

    @property
    def total_bytes(self) -> int:
        return sum(self.bytes.values())

    def to_json(self) -> dict[str, Any]:
        return {
            "recording": self.recording, "base_policy": self.base_policy,
            "params": [p.label for p in self.params], "one_at_a_time": self.one_at_a_time,
            "snapshots": self.snapshots, "bytes": self.bytes, "seconds": self.seconds,
            "notes": self.notes,
            "points": [{"settings": p.settings, "policy": p.policy.describe().splitlines(),
                        "kept": p.kept, "kept_bytes": p.kept_bytes,
                        "kept_share": p.kept / self.total_snapshots if self.total_snapshots
                        else 0.0,
                        "bytes_share": p.kept_bytes / self.total_bytes if self.total_bytes
                        else 0.0,
                        "entities": {e: {"kept_online": k.kept_online, "kept": k.kept,
                                         "kept_bytes": k.kept_bytes, "refused": k.refused,
                                         "kept_share": k.kept / self.snapshots[e]
                                         if self.snapshots[e] else 0.0,
                                         "bytes_share": k.kept_bytes / self.bytes[e]
                                         if self.bytes[e] else 0.0}
                                     for e, k in p.entities.items()}}
                       for p in self.points]}

    def table(self) -> str:
        """One row per grid point and entity: kept snapshots and bytes, and their shares."""
        from robolethe.cli_util import human_bytes

        labels = [p.label for p in self.params]
        head = [*labels, "entity", "kept", "kept share", "bytes", "bytes share"]
        rows: list[list[str]] = []
        for point in self.points:
            values = [_show(point.settings.get(label, "base")) for label in labels]
            for i, (name, k) in enumerate(sorted(point.entities.items())):
                n, b = self.snapshots[name], self.bytes[name]
                rows.append([*(values if i == 0 else [""] * len(values)), name,
                             f"{k.kept} of {n}", _pct(k.kept, n), human_bytes(k.kept_bytes),
                             _pct(k.kept_bytes, b)])
            if len(point.entities) > 1:
                rows.append([*[""] * len(values), "all",
                             f"{point.kept} of {self.total_snapshots}",
                             _pct(point.kept, self.total_snapshots),
                             human_bytes(point.kept_bytes),
                             _pct(point.kept_bytes, self.total_bytes)])
        widths = [max(len(r[i]) for r in [head, *rows]) for i in range(len(head))]
        entity_col = len(labels)
        out = []
        for cells in [head, *rows]:
            out.append("  ".join(c.ljust(w) if i == entity_col else c.rjust(w)
                                 for i, (c, w) in enumerate(zip(cells, widths, strict=True))))
        return "\n".join(out)

    def summary(self) -> str:
        from robolethe.cli_util import human_bytes

        stages = ", ".join(f"{k} {v:.1f} s" for k, v in self.seconds.items())
        lines = [f"{self.recording}: {self.total_snapshots} snapshots "
                 f"({human_bytes(self.total_bytes)} stored) of {len(self.snapshots)} entities, "
                 f"{len(self.points)} policies from {self.base_policy} ({stages})", "",
                 self.table()]
        lines += [f"note: {n}" for n in self.notes]
        return "\n".join(lines)


def _show(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _pct(part: float, whole: float) -> str:
    return f"{100 * part / whole:.2f} %" if whole else "-"


def grid(params: Sequence[Param], one_at_a_time: bool = False) -> list[list[tuple[Param, Any]]]:
    """The combinations to try: every one (a grid), or one parameter at a time."""
    if one_at_a_time:
        return [[(p, v)] for p in params for v in p.values]
    return [list(zip(params, combo, strict=True))
            for combo in itertools.product(*(p.values for p in params))]


def sweep(recording: RecordingLike, params: Sequence[Param | str],
          policy: str | Path | Policy = "none", *, one_at_a_time: bool = False,
          topic_map: str | Path | None = None, progress: bool = False) -> SweepResult:
    """Kept snapshots and bytes per entity for every grid point (module docstring).

    Args:
        recording: an LTM, an episode folder or a bag (or several bags of one recording
            split into files, in time order).
        params: parameters (:func:`parse_param` texts or :class:`Param`).
        policy: the base policy the parameters change.
        one_at_a_time: vary one parameter at a time instead of every combination.
        topic_map: the topic map for a bag.
        progress: show progress bars.

    Raises:
        PolicyError: a bad parameter or policy.
        BagError: not a recording, or one that cannot be read.
    """
    if not params:
        raise PolicyError("give at least one --param (e.g. similarity.d_min=5,10,25,50,100)")
    parsed = [p if isinstance(p, Param) else parse_param(p) for p in params]
    labels = [p.label for p in parsed]
    if len(set(labels)) != len(labels):
        raise PolicyError("a parameter is given twice: "
                          + ", ".join(sorted({x for x in labels if labels.count(x) > 1})))
    base = Policy.load(policy)
    size = (sum(len(p.values) for p in parsed) if one_at_a_time
            else math.prod(len(p.values) for p in parsed))
    if size > MAX_POINTS:
        raise PolicyError(f"the grid has {size} combinations, more than {MAX_POINTS}: give "
                          "fewer values, or vary them one at a time (--one-at-a-time)")
    combos = grid(parsed, one_at_a_time)
    points = [GridPoint({p.label: v for p, v in combo}, apply_params(base, combo))
              for combo in combos]
    result = SweepResult(recording_name(recording), base.name, parsed, one_at_a_time,
                         sources=recording_paths(recording))
    start = time.perf_counter()
    with open_recording(recording, progress=progress, topic_map=topic_map) as rec:
        if rec.kind == "bag":
            result.seconds["decode"] = time.perf_counter() - start
        start = time.perf_counter()
        with open_ltm(rec.ltm) as store:
            _run(store, points, result, progress)
        result.seconds["filters"] = time.perf_counter() - start
    result.points = points
    _notes(result)
    return result


def _run(store: SQLiteReader, points: list[GridPoint], result: SweepResult,
         progress: bool) -> None:
    entities = store.entities()
    stored = {e: store.sizes(e) for e in entities}
    for e in entities:
        result.snapshots[str(e)] = int(stored[e][0].size)
        result.bytes[str(e)] = int(stored[e][1].sum())
    total = sum(result.snapshots.values())
    if not total:
        raise BagError(f"{result.recording} holds no snapshot to sweep")
    masks: dict[MemoryID, np.ndarray] = {}
    with tqdm(total=total, unit="snap", unit_scale=True, disable=not progress, desc="sweep",
              leave=False) as bar:
        for e in entities:
            masks[e] = _entity_pass(store, e, stored[e][1], points, bar)
    # Decay is judged per entity on its kept timeline; age mode needs the memory's "now":
    # the newest kept snapshot of any entity, as sleep takes it.
    for g, point in enumerate(points):
        newest = [int(stored[e][0][masks[e][g]].max()) for e in entities if masks[e][g].any()]
        now_ns = max(newest) if newest else 0
        for e in entities:
            times, sizes = stored[e]
            keep = masks[e][g].copy()
            k = point.entities[str(e)]
            k.kept_online = int(keep.sum())
            decay = point.policy.rule_for(e).offline.decay
            if decay is not None and keep.any():
                idx = np.flatnonzero(keep)
                judged, _ = decay.judge(times[idx], now_ns)
                keep[idx[~judged]] = False
            k.kept, k.kept_bytes = int(keep.sum()), int(sizes[keep].sum())


def _entity_pass(store: SQLiteReader, eid: MemoryID, sizes: np.ndarray,
                 points: list[GridPoint], bar: Any) -> np.ndarray:
    """One read of the entity's snapshots through every grid point's chain: kept masks."""
    chains = [p.policy.chain_for(eid) for p in points]
    for p in points:
        p.entities[str(eid)] = EntityKept()
    kept = np.zeros((len(points), sizes.size), dtype=bool)
    needs_data = any(f.compared_fields() != () for c in chains for f in c.filters)
    where = str(eid)
    for i, snap in enumerate(store.iter_forward(eid, with_data=needs_data)):
        bar.update()
        fields = snap.fields or {}
        for g, chain in enumerate(chains):
            if needs_data:
                try:
                    chain.validate(where, fields)
                except SnapshotError:
                    # A Memory refuses it at commit (e.g. NaN in a compared field).
                    points[g].entities[where].refused += 1
                    continue
            ok, _ = chain.decide(snap.time_ns, fields)
            if ok:
                kept[g, i] = True
                if chain.wants_sizes:
                    chain.observe_stored(1, int(sizes[i]))
    return kept


def _notes(result: SweepResult) -> None:
    steps = set()
    auto = False
    for point in result.points:
        for rule in point.policy.rules:
            off: OfflineSteps = rule.offline
            if off.encoding is not None or off.latent is not None:
                steps.add("the encoding and latent steps")
            if off.tiers is not None or not off.keep_raw:
                steps.add("storage tiers (re-encoded, lossy or latent-only bytes)")
            if rule.budget is not None and (rule.budget.bytes is not None
                                            or rule.budget.bytes_share is not None):
                steps.add("byte budgets")
            auto = auto or any(isinstance(f, AdaptiveSimilarityFilter) for f in rule.online)
        if point.policy.budget is not None:
            steps.add("byte budgets")
    if steps:
        result.notes.append(f"not applied: {', '.join(sorted(steps))} of the offline pass "
                            "(`robolethe replay` runs them)")
    if auto:
        result.notes.append('d_min = "auto" learns stored sizes snapshot by snapshot here, in '
                            "batches in a live memory: a replay may keep a little more or less")
    refused = sum(k.refused for p in result.points for k in p.entities.values())
    if refused:
        result.notes.append(f"{refused} snapshot decisions were refusals (a compared field "
                            "holds NaN or inf): the memory would not store those")


def write_outputs(result: SweepResult, folder: str | os.PathLike[str]) -> list[Path]:
    """``sweep.json``, ``sweep.md`` (the table) and ``sweep.png`` in ``folder``."""
    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "sweep.json", out / "sweep.md", out / "sweep.png"]
    paths[0].write_text(json.dumps(result.to_json(), indent=2, ensure_ascii=False) + "\n",
                        encoding="utf-8")
    paths[1].write_text(f"# Sweep of {result.recording}\n\n```\n{result.summary()}\n```\n",
                        encoding="utf-8")
    plot(result, paths[2])
    return paths


def plot(result: SweepResult, path: Path) -> None:
    """Kept share (left) and kept bytes (right) per entity against each swept parameter."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter

    from robolethe.cli_util import human_bytes

    groups = _groups(result)
    fig, axes = plt.subplots(len(groups), 2, figsize=(11, 3.6 * len(groups)), squeeze=False)
    entities = sorted(result.snapshots)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    styles = ["-", "--", ":", "-."]
    for row, (param, series) in enumerate(groups):
        share_ax, bytes_ax = axes[row]
        numeric = all(isinstance(v, (int, float)) for v in param.values)
        for s, (label, points) in enumerate(series):
            xs = [p.settings[param.label] for p in points]
            pos = xs if numeric else list(range(len(xs)))
            for c, name in enumerate(entities):
                n, b = result.snapshots[name], result.bytes[name]
                share = [100 * p.entities[name].kept / n if n else 0 for p in points]
                kept_b = [p.entities[name].kept_bytes for p in points]
                tag = name + (f" ({label})" if label else "")
                style = styles[s % len(styles)]
                colour = colours[c % len(colours)]
                share_ax.plot(pos, share, style, marker="o", color=colour, label=tag)
                bytes_ax.plot(pos, kept_b, style, marker="o", color=colour,
                              label=tag if b else None)
            if len(entities) > 1:
                bytes_ax.plot(pos, [p.kept_bytes for p in points], styles[s % len(styles)],
                              marker=".", color="black",
                              label="all" + (f" ({label})" if label else ""))
            if not numeric:
                for ax in (share_ax, bytes_ax):
                    ax.set_xticks(pos, [str(x) for x in xs])
        positive = numeric and all(v > 0 for v in param.values)
        spread = positive and max(param.values) / min(param.values) >= 20
        for ax in (share_ax, bytes_ax):
            ax.set_xlabel(param.label)
            if spread:
                ax.set_xscale("log")
            if numeric:  # the swept values, not the scale's round numbers
                ax.set_xticks(list(param.values), [_show(v) for v in param.values])
                ax.minorticks_off()
            ax.grid(alpha=0.3)
        share_ax.set_ylabel("kept snapshots (% of recorded)")
        bytes_ax.set_ylabel("kept stored bytes")
        sizes = [p.entities[e].kept_bytes for p in result.points for e in entities]
        sizes = [v for v in sizes if v > 0]
        if sizes and max(sizes) / min(sizes) >= 100:  # entities of very different sizes
            bytes_ax.set_yscale("log")
        bytes_ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: human_bytes(v)))
        share_ax.legend(fontsize=7)
        if len(entities) > 1:
            bytes_ax.legend(fontsize=7)
    names = ", ".join(p.name for p in result.sources) or result.recording
    fig.suptitle(f"sweep of {names} from policy {result.base_policy}",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _groups(result: SweepResult) -> list[tuple[Param, list[tuple[str, list[GridPoint]]]]]:
    """Per plotted parameter, its series: points that differ only in that parameter."""
    if result.one_at_a_time:
        return [(p, [("", [pt for pt in result.points if set(pt.settings) == {p.label}])])
                for p in result.params]
    first, rest = result.params[0], result.params[1:]
    series: dict[str, list[GridPoint]] = {}
    for pt in result.points:
        label = ", ".join(f"{p.label}={_show(pt.settings[p.label])}" for p in rest)
        series.setdefault(label, []).append(pt)
    return [(first, list(series.items()))]

