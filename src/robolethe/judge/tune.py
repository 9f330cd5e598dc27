"""``robolethe tune``: a static policy that meets a storage budget, derived from past recordings.

The online budget (``d_min = "auto"``, :mod:`robolethe.filters.adaptive`) moves Eq. 1's
threshold while the robot runs; ``tune`` instead fixes it, per entity, from recordings of the
robot's past (LTMs recorded with policy ``none``, simulator episode folders holding
``raw.ltm``, or ROS bags, read with policy ``none`` and the default topic map), so that a
user gets a plain policy with numbers to read and edit::

    robolethe tune ep1/ ep2/raw.ltm --budget 1% -o policy.toml

For each entity:

1. Its share of the budget. A budget ``B`` is given for the recordings together (a size, or a
   share of their raw bytes: ``"1%"``); every entity is given the same share of its own raw
   bytes, ``B_e = B · raw_e / raw``, so that no entity starves another. The raw bytes are the
   stored bytes of a recording made with policy ``none`` (for a recording that forgot, the
   estimate :func:`robolethe.offline.evict.raw_bytes_of`: from its size sample, else offered × mean
   stored bytes per snapshot).
2. Its threshold. Each recording's stored snapshots of the entity are replayed, in time order,
   through the library's similarity filter (:class:`~robolethe.filters.similarity.
   SimilarityFilter`: Eq. 1's novelty, the mean distance to the last ``n`` kept snapshots,
   :mod:`robolethe.filters.distance`), and ``d_min`` is chosen as the byte-weighted quantile
   of the novelties that keeps ``B_e`` bytes. Which snapshots are kept changes the novelties
   (a higher threshold keeps older references, so later snapshots look more novel), so the
   quantile is taken again over the novelties of a replay with the new threshold, a few
   times, and then bisected between the best thresholds found above and below ``B_e``.
3. What it predicts: the kept share (snapshots) and bytes of that replay, from the stored
   bytes of the kept snapshots in the recordings (a memory recorded with the policy
   compresses each snapshot as the recording did).

Entities are compared on their image field where they have one (MSE, 8-bit intensity²), on
every numeric field otherwise (MSE, in their own units), against the last ``n = 2`` kept.
An entity whose share is the whole of it gets no filter; one the budget cannot hold even one
snapshot of keeps only its first (a warning says so).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from robolethe.budget import parse_percent, parse_size
from robolethe.errors import PolicyError, RoboletheError
from robolethe.filters.similarity import SimilarityFilter
from robolethe.ids import MemoryID
from robolethe.units import format_size

__all__ = ["EntityTune", "TuneResult", "TuneWarning", "tune", "write_policy"]

#: Compared fields of one recording's snapshots are held in memory up to this many bytes in
#: all; above it, every replay reads them from the recordings again.
CACHE_BYTES = 1 << 30
#: File names read as bags (ingested with policy none before tuning).
BAG_SUFFIXES = (".bag", ".mcap", ".db3")
#: Replays per entity at most (quantile steps, then bisection).
MAX_PASSES = 24
#: Quantile steps before bisecting.
QUANTILE_PASSES = 4
#: A replay within this share of the entity's budget ends the search.
TOLERANCE = 0.02


class TuneWarning(UserWarning):
    """A budget ``tune`` cannot meet as asked (an entity too small for one snapshot)."""


@dataclass
class EntityTune:
    """What ``tune`` chose for one entity, and what it predicts.

    Attributes:
        entity: the entity.
        fields: the compared fields (``None``: every numeric field).
        distance, n: Eq. 1's distance and reference count.
        snapshots: snapshots in the recordings; ``raw_bytes``: their stored bytes.
        budget_bytes: the entity's share of the budget.
        d_min: the threshold chosen (``None``: no filter, everything is kept).
        kept, kept_bytes: what a replay with ``d_min`` keeps.
        passes: replays it took; ``how``: where ``d_min`` came from, in words.
    """

    entity: MemoryID
    fields: tuple[str, ...] | None
    distance: str
    n: int
    snapshots: int
    raw_bytes: int
    budget_bytes: float
    d_min: float | None = None
    kept: int = 0
    kept_bytes: int = 0
    passes: int = 0
    how: str = ""

    @property
    def kept_share(self) -> float:
        return self.kept / self.snapshots if self.snapshots else 0.0

    def to_json(self) -> dict[str, Any]:
        return {"entity": str(self.entity), "fields": list(self.fields) if self.fields else None,
                "distance": self.distance, "n": self.n, "snapshots": self.snapshots,
                "raw_bytes": self.raw_bytes, "budget_bytes": self.budget_bytes,
                "d_min": self.d_min, "kept": self.kept, "kept_share": self.kept_share,
                "kept_bytes": self.kept_bytes, "passes": self.passes, "how": self.how}


@dataclass
class TuneResult:
    """A tuned policy: the budget, the recordings it came from, one :class:`EntityTune` each."""

    budget_text: str
    budget_bytes: float
    share: float | None
    recordings: list[str]
    raw_bytes: int
    entities: list[EntityTune] = field(default_factory=list)

    @property
    def kept_bytes(self) -> int:
        return sum(e.kept_bytes for e in self.entities)

    def to_json(self) -> dict[str, Any]:
        return {"budget": self.budget_text, "budget_bytes": self.budget_bytes,
                "share": self.share, "recordings": self.recordings,
                "raw_bytes": self.raw_bytes, "kept_bytes": self.kept_bytes,
                "entities": [e.to_json() for e in self.entities]}


def _ltm_path(recording: str | Path) -> Path:
    path = Path(recording)
    if path.is_dir():
        raw = path / "raw.ltm"
        if not raw.is_file():
            raise RoboletheError(f"{path}: a folder must be a simulator episode holding raw.ltm "
                                 "or a ROS 2 bag (metadata.yaml)")
        return raw
    if not path.is_file():
        raise RoboletheError(f"{path}: no such recording (an LTM or an episode folder)")
    return path


def _is_bag(recording: str | Path) -> bool:
    """A ROS 1 .bag, a .mcap or .db3 file, or a ROS 2 bag folder (metadata.yaml, no raw.ltm)."""
    path = Path(recording)
    if path.is_dir():
        return (path / "metadata.yaml").is_file() and not (path / "raw.ltm").exists()
    return path.suffix in BAG_SUFFIXES


def parse_budget(text: str) -> tuple[int | None, float | None]:
    """``"2 GB"`` → (bytes, None); ``"1%"`` → (None, 0.01).

    Raises:
        PolicyError: for anything else.
    """
    stripped = str(text).strip()
    if stripped.endswith("%"):
        return None, parse_percent(stripped, "--budget")
    size = parse_size(stripped, "--budget")
    if size < 1:
        raise PolicyError(f"--budget: must be at least 1 byte, got {text!r}")
    return size, None


def tune(recordings: Sequence[str | Path], budget: str, n: int = 2, distance: str = "mse",
         progress: Callable[[str], None] | None = None) -> TuneResult:
    """Choose a fixed similarity threshold per entity so that the recordings, replayed, keep
    ``budget`` (module docstring).

    Raises:
        RoboletheError: no recordings, one that is not an LTM or episode folder, a bad budget,
            recordings holding no snapshot.
    """
    from robolethe.offline.evict import raw_bytes_of
    from robolethe.store.reader import open_ltm

    if not recordings:
        raise RoboletheError("give at least one recording (an LTM or an episode folder)")
    size, share = parse_budget(budget)
    if any(_is_bag(r) for r in recordings):
        import tempfile

        from robolethe.io.ingest import ingest

        with tempfile.TemporaryDirectory(prefix="robolethe-tune-") as folder:
            converted: list[str | Path] = []
            for i, r in enumerate(recordings):
                if _is_bag(r):
                    target = Path(folder) / f"bag{i}.ltm"
                    if progress is not None:
                        progress(f"reading {r} (policy none)")
                    ingest([r], target, policy="none", ledger=False)
                    converted.append(target)
                else:
                    converted.append(r)
            result = tune(converted, budget, n=n, distance=distance, progress=progress)
        result.recordings = [str(r) for r in recordings]
        return result
    paths = [_ltm_path(r) for r in recordings]
    stores = []
    try:
        for p in paths:
            stores.append(open_ltm(p))
        per_entity: dict[MemoryID, list[tuple[Any, np.ndarray, np.ndarray]]] = {}
        raw: dict[MemoryID, int] = {}
        for store in stores:
            for e in store.entities():
                times, sizes = store.sizes(e)
                if not times.size:
                    continue
                info = store.info(e)
                per_entity.setdefault(e, []).append((store, times, sizes))
                raw[e] = raw.get(e, 0) + raw_bytes_of(
                    info.offered, int(times.size), int(sizes.sum()), info.offered_nbytes,
                    info.sampled, info.sampled_nbytes)
        total_raw = sum(raw.values())
        if not total_raw:
            raise RoboletheError(f"{', '.join(map(str, paths))}: no stored snapshot to tune on")
        budget_bytes = float(size) if size is not None else float(share or 0.0) * total_raw
        smallest = min(int(s.min()) for parts in per_entity.values() for _, _, s in parts)
        if budget_bytes < smallest:
            raise RoboletheError(f"--budget {budget} ({format_size(budget_bytes)}) is smaller "
                                 f"than the smallest snapshot ({format_size(smallest)}): only "
                                 "an empty memory would meet it")
        result = TuneResult(budget, budget_bytes, share, [str(p) for p in paths], total_raw)
        for e in sorted(per_entity, key=str):
            entity_budget = budget_bytes * raw[e] / total_raw
            if progress is not None:
                progress(f"tuning {e} for {format_size(entity_budget)}")
            result.entities.append(_tune_entity(e, per_entity[e], raw[e], entity_budget, n,
                                                distance))
        return result
    finally:
        for store in stores:
            store.close()


def _compared_fields(store: Any, entity: MemoryID) -> tuple[str, ...] | None:
    schema = store.schema(entity)
    if "image" in schema:
        return ("image",)
    return None


class _Source:
    """One entity's snapshots over the recordings, as Eq. 1 compares them: per recording,
    ``(times, stored bytes, fields iterable)``; cached in memory while small enough."""

    def __init__(self, entity: MemoryID, parts: list[tuple[Any, np.ndarray, np.ndarray]],
                 fields: tuple[str, ...] | None) -> None:
        self.entity, self.parts, self.fields = entity, parts, fields
        self.cache: list[list[dict[str, Any]]] | None = []
        held = 0
        for store, times, _ in parts:
            rows: list[dict[str, Any]] = []
            for snap in store.iter_forward(entity, with_data=True):
                kept = self._fields(snap.fields or {})
                held += sum(v.nbytes if isinstance(v, np.ndarray) else 8 for v in kept.values())
                if held > CACHE_BYTES:
                    self.cache = None
                    return
                rows.append(kept)
            if len(rows) != times.size:
                raise RoboletheError(f"{store.path}: {entity} changed while being read")
            self.cache.append(rows)

    def _fields(self, fields: dict[str, Any]) -> dict[str, Any]:
        if self.fields is not None:
            return {k: fields[k] for k in self.fields}
        return {k: v for k, v in fields.items() if not isinstance(v, (str, bytes))}

    def recordings(self) -> Iterator[tuple[np.ndarray, np.ndarray, Iterable[dict[str, Any]]]]:
        for i, (store, times, sizes) in enumerate(self.parts):
            if self.cache is not None:
                yield times, sizes, self.cache[i]
            else:
                yield times, sizes, (self._fields(s.fields or {})
                                     for s in store.iter_forward(self.entity, with_data=True))


def _replay(source: _Source, flt: SimilarityFilter) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every snapshot's novelty (inf for a recording's first), whether it was kept, its bytes:
    one replay of the recordings through ``flt`` (a fresh state per recording)."""
    novelties, kept, nbytes = [], [], []
    for times, sizes, rows in source.recordings():
        state = flt.new_state()
        for t, fields in zip(times.tolist(), rows, strict=True):
            decision = flt.evaluate(state, t, fields)
            novelties.append(math.inf if decision.score is None else float(decision.score))
            kept.append(decision.kept)
            if decision.kept:
                flt.accept(state, t, fields)
        nbytes.append(sizes)
    return (np.asarray(novelties, dtype=np.float64), np.asarray(kept, dtype=bool),
            np.concatenate(nbytes).astype(np.int64))


def _quantile(novelties: np.ndarray, nbytes: np.ndarray, target: float) -> float:
    """The threshold that keeps the most novel snapshots holding at most ``target`` bytes
    (byte-weighted; each recording's first, novelty inf, counts first)."""
    order = np.argsort(-novelties, kind="stable")
    cum = np.cumsum(nbytes[order])
    k = max(1, int(np.searchsorted(cum, target, side="right")))  # the k most novel fit
    if k >= novelties.size:
        return 0.0
    finite = novelties[np.isfinite(novelties)]
    lo = float(novelties[order[k]])  # the most novel one left out
    if not math.isfinite(lo):
        lo = float(finite.max()) if finite.size else 0.0
    return float(np.nextafter(lo, math.inf))  # Eq. 1 keeps d_min <= novelty: lo is not kept


def _tune_entity(entity: MemoryID, parts: list[tuple[Any, np.ndarray, np.ndarray]],
                 raw_bytes: int, budget: float, n: int, distance: str) -> EntityTune:
    fields = _compared_fields(parts[0][0], entity)
    count = sum(int(t.size) for _, t, _ in parts)
    stored = sum(int(s.sum()) for _, _, s in parts)
    out = EntityTune(entity, fields, distance, n, count, raw_bytes, budget)
    if budget >= stored:
        out.kept, out.kept_bytes = count, stored
        out.how = "its share of the budget holds every snapshot: no filter"
        return out
    source = _Source(entity, parts, fields)
    first_bytes = sum(int(s[0]) for _, _, s in parts)
    if budget < first_bytes:
        warnings.warn(f"{entity}: its share of the budget ({format_size(budget)}) is below its "
                      f"first snapshot per recording ({format_size(first_bytes)}); it keeps "
                      "only those", TuneWarning, stacklevel=3)
    # Pass 0: d_min = 0 keeps everything, so each novelty is against the previous snapshots.
    tried: list[tuple[float, int, int]] = []  # (d_min, kept bytes, kept)

    def run(d_min: float) -> tuple[np.ndarray, np.ndarray]:
        flt = SimilarityFilter(d_min=d_min, n=n, distance=distance, fields=fields)
        novelties, kept, nbytes = _replay(source, flt)
        tried.append((d_min, int(nbytes[kept].sum()), int(kept.sum())))
        out.passes += 1
        return novelties, nbytes

    novelties, nbytes = run(0.0)
    theta = _quantile(novelties, nbytes, budget)
    for _ in range(QUANTILE_PASSES):
        novelties, nbytes = run(theta)
        if abs(tried[-1][1] - budget) <= TOLERANCE * budget:
            break
        new = _quantile(novelties, nbytes, budget)
        if new == theta:
            break
        theta = new
    how = (f"the byte-weighted quantile of Eq. 1's novelties that keeps "
           f"{format_size(budget)}, re-taken over {len(tried) - 1} replays")
    while len(tried) < MAX_PASSES and abs(_best(tried, budget)[1] - budget) > TOLERANCE * budget:
        under = [t for t in tried if t[1] <= budget and t[0] > 0]
        over = [t for t in tried if t[1] > budget]
        if not under or not over:
            step = 2.0 if not under else 0.5
            base = max(over, key=lambda t: t[0])[0] if not under else min(
                under, key=lambda t: t[0])[0]
            theta = base * step if base > 0 else float(np.nextafter(0, 1))
        else:
            hi = min(under, key=lambda t: t[0])[0]
            lo = max(over, key=lambda t: t[0])[0]
            if not lo < hi or hi / max(lo, 1e-300) < 1 + 1e-9:
                break
            theta = math.sqrt(lo * hi) if lo > 0 else hi / 2
        run(theta)
        how = (f"bisected over {len(tried)} replays of Eq. 1 for the threshold that keeps "
               f"{format_size(budget)} (quantile steps first)")
    best = _best(tried, budget)
    out.d_min, out.kept_bytes, out.kept = best
    out.how = how
    return out


def _best(tried: list[tuple[float, int, int]], budget: float) -> tuple[float, int, int]:
    """The replay nearest the budget, preferring one within it at equal distance."""
    return min(tried, key=lambda t: (abs(t[1] - budget), t[1] > budget, -t[0]))


def write_policy(result: TuneResult, name: str = "tuned") -> str:
    """The tuned policy as commented TOML (every number says where it came from)."""
    lines = [
        f"name = {_toml_str(name)}",
        f"description = {_toml_str(_description(result))}",
        "",
        "# Written by `robolethe tune` from:",
        *(f"#   {r}" for r in result.recordings),
        f"# raw bytes (what policy none stores for them): {result.raw_bytes} "
        f"({format_size(result.raw_bytes)})",
        f"# budget {result.budget_text!r} = {result.budget_bytes:.0f} bytes "
        f"({format_size(result.budget_bytes)}) for these recordings together;",
        "# each entity is given the same share of its own raw bytes.",
        f"# predicted: {result.kept_bytes} bytes kept "
        f"({format_size(result.kept_bytes)}, "
        f"{100 * result.kept_bytes / result.raw_bytes:.3g} % of the raw bytes).",
        "#",
        "# The thresholds are fixed (a static policy): on data unlike these recordings the",
        "# memory may keep more or less. To have `robolethe sleep` enforce the budget",
        "# exactly, uncomment the [budget] table below (a share is re-estimated per memory).",
        "# [budget]",
        f"# bytes = {_toml_str(_budget_value(result))}",
    ]
    for e in result.entities:
        lines += ["", "[[rule]]", f"match = {_toml_str(str(e.entity))}",
                  f"# {e.snapshots} snapshots, {format_size(e.raw_bytes)} raw; share of the "
                  f"budget {format_size(e.budget_bytes)}",
                  f"# predicted: keeps {e.kept} of {e.snapshots} snapshots "
                  f"({100 * e.kept_share:.3g} %), {format_size(e.kept_bytes)} "
                  f"({100 * e.kept_bytes / max(e.budget_bytes, 1):.1f} % of its share)"]
        if e.d_min is None:
            lines.append(f"# {e.how}")
            continue
        lines += ["[rule.online.similarity]",
                  f"# d_min: {e.how}; raise it to keep less, lower it to keep more",
                  f"d_min = {e.d_min!r}",
                  f"distance = {_toml_str(e.distance)}",
                  f"n = {e.n}  # compared against the last {e.n} kept snapshots (Eq. 1)"]
        if e.fields is not None:
            lines.append("fields = [" + ", ".join(map(_toml_str, e.fields)) + "]")
    return "\n".join(lines) + "\n"


def _budget_value(result: TuneResult) -> str:
    if result.share is not None:
        return f"{100 * result.share:g}%"
    return f"{round(result.budget_bytes)} B"


def _description(result: TuneResult) -> str:
    return (f"tuned for {result.budget_text} of {len(result.recordings)} recording(s): fixed "
            f"Eq. 1 thresholds per entity, predicted {format_size(result.kept_bytes)}")


def _toml_str(text: str) -> str:
    out = text.replace("\\", "\\\\").replace('"', '\\"')
    out = "".join(c if c.isprintable() else f"\\u{ord(c):04x}" for c in out)
    return f'"{out}"'
