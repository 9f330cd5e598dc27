"""Sleep's tiers step: move stored image fields down the storage tiers by age.

The policy side (which ages, which codec) is :class:`robolethe.offline.tiers.TierStep`; this
module reads the stored blobs, re-encodes them (on a thread pool: OpenCV releases the GIL)
and writes each batch with :meth:`~robolethe.store.SQLiteWriter.demote`, one transaction
with its ledger rows. A field never moves up a tier, and a demotion that would not save
bytes is not made.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from functools import partial
from typing import Any

import numpy as np
from tqdm import tqdm

from robolethe.ids import MemoryID
from robolethe.machine import usable_cores
from robolethe.offline.tiers import TierStep
from robolethe.snapshot import FieldSpec
from robolethe.store import LedgerRow, SQLiteWriter
from robolethe.store import codec as C

#: Fields re-encoded and written per transaction.
BATCH = 128


def demote(store: SQLiteWriter, eid: MemoryID, step: TierStep, now_ns: int,
           progress: bool = False, keep: frozenset[int] = frozenset()
           ) -> tuple[dict[str, int], int]:
    """Apply ``step`` to one entity's stored image fields.

    Args:
        now_ns: "now" for ages (``now_ns − t``).
        keep: times whose images stay lossless whatever their age (the newest sightings a
            rule's ``[rule.sightings]`` protects; a PNG among them is still recoded to the
            lossless codec).

    Returns:
        ``({"lossy": n, "latent": n, "recoded": n}, bytes saved)``.
    """
    schema = store.schema(eid)
    names = list(step.fields) if step.fields else [n for n, s in schema.items() if s.is_image]
    counts = {"lossy": 0, "latent": 0, "recoded": 0}
    saved = 0
    with ThreadPoolExecutor(max_workers=max(1, min(4, usable_cores())),
                            thread_name_prefix="robolethe-tiers") as pool:
        for name in names:
            spec = schema.get(name)
            if spec is None or not spec.is_image:
                continue
            latent_times = set(store.latents(eid)[0].tolist()) if step.needs_latents else set()
            # Frames an earlier sleep judged for the lossy tier and kept lossless (no smaller
            # lossy version): not re-encoded at every sleep.
            stays = {r.time_ns for r in store.ledger(eid) if r.mechanism == "tier"
                     and (r.detail or "").startswith(f"{name} stays raw")}
            # Only fields with work to do are read: a due demotion, or a PNG to recode.
            todo = {t: target for t, c in store.field_codecs(eid, name)
                    if _has_work(step, spec, c, target := _plan(
                        step, spec, c, 0.0 if t in keep else (now_ns - t) / 1e9,
                        t in latent_times, t in stays))}
            times = sorted(todo)
            bar = tqdm(total=len(times), desc=f"tiers {eid.entity}.{name}", unit="img",
                       leave=False, disable=not progress)
            for start in range(0, len(times), BATCH):
                batch = store.stored_blobs(eid, name, times[start:start + BATCH])
                jobs = [(t, c, data, todo[t]) for t, c, data in batch]
                results = list(pool.map(partial(_apply, spec, step), jobs))
                writes: list[tuple[int, tuple[str, bytes] | None]] = []
                rows: list[LedgerRow] = []
                for (t, old_codec, data, _), (new, lossy_size) in zip(jobs, results, strict=True):
                    if lossy_size is not None:
                        # judged for the lossy tier, but no lossy version is smaller
                        kept_size = len(data) if new is _KEEP else len(new[1])
                        rows.append(LedgerRow(
                            eid, t, "tier", float(len(data) - kept_size), step.lossy_after_s,
                            True, f"{name} stays raw: {kept_size} B lossless <= "
                                  f"{step.codec} q{step.quality} {lossy_size} B"))
                    if new is _KEEP:
                        continue
                    blob = None if new is None else new
                    new_size = 0 if blob is None else len(blob[1])
                    gain = len(data) - new_size
                    writes.append((t, blob))
                    saved += gain
                    reached = "latent" if blob is None else C.tier_of(blob[0])
                    if reached == "raw":  # a smaller lossless codec: no fidelity lost
                        counts["recoded"] += 1
                        continue
                    counts[reached] += 1
                    limit = step.latent_after_s if reached == "latent" else step.lossy_after_s
                    to = ("latent" if blob is None
                          else f"lossy {blob[0]} q{step.quality}")
                    rows.append(LedgerRow(eid, t, "tier", float(gain), limit, True,
                                          f"{name} {C.tier_of(old_codec)}→{to}"))
                if writes or rows:
                    store.demote(eid, name, writes, rows)
                bar.update(len(times[start:start + BATCH]))
            bar.close()
    return counts, saved


#: A job's result meaning "leave this field as it is".
_KEEP: Any = object()


def _plan(step: TierStep, spec: FieldSpec, codec: str, age_s: float, has_latent: bool,
          stays_raw: bool = False) -> str:
    """The tier a stored field moves to (``"raw"``: stays raw, maybe recoded)."""
    target = step.target(age_s)
    if target == "latent" and not has_latent:
        target = "lossy"  # never encoded (no encoder ran on it): the next tier that exists
    if target == "lossy" and stays_raw:
        target = "raw"
    current = C.tier_of(codec)
    if C.TIERS.index(target) < C.TIERS.index(current):
        return current  # never up
    return target


def _has_work(step: TierStep, spec: FieldSpec, codec: str, target: str) -> bool:
    """Whether a stored field may change: it is due for a lower tier, or a PNG to recode."""
    if target != C.tier_of(codec):
        return target == "latent" or C.supports(spec, step.codec)
    return (codec == "png" and step.raw_codec != "png" and C.supports(spec, step.raw_codec))


def _apply(spec: FieldSpec, step: TierStep, job: tuple[int, str, bytes, str]
           ) -> tuple[Any, int | None]:
    """``(new, lossy size)``: ``new`` is a ``(codec, bytes)`` to store, ``None`` for latent
    only, or :data:`_KEEP`; ``lossy size`` is set when the lossy tier was due but its version
    was not smaller (the field stays raw)."""
    _, codec, data, target = job
    if target == "latent":
        return None, None
    if target == "lossy" and C.tier_of(codec) == "raw" and C.supports(spec, step.codec):
        pixels = C.decode(spec, codec, data)
        new = C.encode_image(spec, pixels, step.codec, step.quality)
        lossless = _recoded(spec, step, codec, data, pixels)
        if lossless is not None and len(lossless[1]) <= len(new):
            return lossless, len(new)  # flat frames: lossless WebP beats the lossy codec
        if len(new) < len(data):
            return (step.codec, new), None
        return _KEEP, len(new)
    return _recoded(spec, step, codec, data) or _KEEP, None


def _recoded(spec: FieldSpec, step: TierStep, codec: str, data: bytes,
             pixels: Any = None) -> tuple[str, bytes] | None:
    """The field in the step's lossless raw codec, if it is stored as PNG and that is smaller."""
    if codec != "png" or step.raw_codec == "png" or not C.supports(spec, step.raw_codec):
        return None
    if pixels is None:
        pixels = C.decode(spec, codec, data)
    new = C.encode_image(spec, pixels, step.raw_codec)
    return (step.raw_codec, new) if len(new) < len(data) else None


#: Frames of an entity encoded for real to estimate its lossy size for the budget's plan.
ESTIMATE_SAMPLE = 8


class BudgetDemotion:
    """The budget's first eviction step (an :class:`robolethe.offline.evict.Eviction`): before the
    budget forgets a snapshot, it keeps its image lossy, by its rule's tiers step (codec and
    quality; whatever the age). Snapshots without such an image pass on to deletion.

    Planning must not write, and encoding every candidate would be slow, so the saving of a
    frame is estimated from the lossy/stored ratio of a few of the entity's frames encoded
    for real; the ledger rows record what each demotion really saved.
    """

    mechanism = "tier"
    removes = False

    def __init__(self, store: SQLiteWriter, steps: dict[MemoryID, TierStep]) -> None:
        self._store = store
        self._steps = steps
        self._ratio: dict[MemoryID, float] = {}
        self._field: dict[MemoryID, tuple[str, FieldSpec] | None] = {}

    def _image(self, eid: MemoryID) -> tuple[str, FieldSpec] | None:
        if eid not in self._field:
            step = self._steps.get(eid)
            schema = self._store.schema(eid)
            names = (list(step.fields) if step is not None and step.fields
                     else [n for n, s in schema.items() if s.is_image])
            found = [(n, schema[n]) for n in names if n in schema and step is not None
                     and C.supports(schema[n], step.codec)]
            self._field[eid] = found[0] if found else None
        return self._field[eid]

    def _ratio_for(self, eid: MemoryID, step: TierStep, name: str, spec: FieldSpec) -> float:
        if eid not in self._ratio:
            times = self._store.times(eid)
            sample = times[np.linspace(0, len(times) - 1, min(ESTIMATE_SAMPLE, len(times)))
                           .astype(int)].tolist()
            old = new = 0
            for _, codec, data in self._store.stored_blobs(eid, name, sample):
                if C.tier_of(codec) == "raw":
                    old += len(data)
                    new += len(C.encode_image(spec, C.decode(spec, codec, data), step.codec,
                                              step.quality))
            self._ratio[eid] = new / old if old else 1.0
        return self._ratio[eid]

    def evict(self, candidate: Any) -> int:
        step = self._steps.get(candidate.entity)
        image = self._image(candidate.entity)
        if step is None or image is None:
            return 0
        name, spec = image
        blobs = self._store.stored_blobs(candidate.entity, name, [candidate.time_ns])
        if not blobs or C.tier_of(blobs[0][1]) != "raw":
            return 0
        ratio = self._ratio_for(candidate.entity, step, name, spec)
        return max(0, int(len(blobs[0][2]) * (1.0 - ratio)))

    def commit(self, store: SQLiteWriter, entity: MemoryID, chosen: Any,
               ledger: Any) -> int:
        step, image = self._steps[entity], self._image(entity)
        assert image is not None  # evict saved nothing otherwise
        name, spec = image
        cutoff = {r.time_ns: r.threshold for r in ledger}
        blobs = store.stored_blobs(entity, name, sorted(c.time_ns for c in chosen))
        writes: list[tuple[int, tuple[str, bytes] | None]] = []
        rows: list[LedgerRow] = []
        for t, codec, data in blobs:
            new = C.encode_image(spec, C.decode(spec, codec, data), step.codec, step.quality)
            if len(new) >= len(data):
                continue
            writes.append((t, (step.codec, new)))
            rows.append(LedgerRow(entity, t, "tier", float(len(data) - len(new)),
                                  cutoff.get(t), True,
                                  f"{name} raw→lossy {step.codec} q{step.quality} (budget)"))
        if writes:
            store.demote(entity, name, writes, rows)
        return len(writes)
