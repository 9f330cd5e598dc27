"""The offline pass ("sleep", Fig. 3): decay, encoding, the latent filter, then the budget.

Run on an LTM while the robot is idle::

    report = sleep("robot.ltm", policy="table1-16", encoder="wae.model")

Per entity, in the policy's order:

1. Time-based decay (:mod:`robolethe.offline.decay`) forgets old snapshots.
2. Encoding: the remaining images are encoded by the Deep Episodic Memory autoencoder and the
   latent vectors stored beside them (the encoder's weights are stored in the LTM once, by
   content hash).
3. The latent filter (Eq. 3) forgets snapshots whose latent is too close to the last kept.
   Entities without an image encoder use their standardised raw vectors as latents.
4. ``keep_raw = false`` drops the raw images of kept snapshots; recall decodes the latent.
5. Storage tiers (:mod:`robolethe.offline.tiers`): images older than ``lossy_after`` are
   re-encoded lossy (WebP or JPEG), older than ``latent_after`` kept as latents only, raw
   PNGs rewritten as lossless WebP; each demotion a ledger row (mechanism ``"tier"``). Under
   a budget, a rule with tiers demotes before it deletes: the budget's first step keeps the
   least valuable images lossy (:class:`robolethe.offline.demote.BudgetDemotion`), then forgets.

Then, across entities, if the policy has budgets (:mod:`robolethe.budget`):

6. Budgeted eviction (:mod:`robolethe.offline.evict`): the least valuable snapshots per byte
   (:mod:`robolethe.offline.value`) are forgotten until the whole memory and every rule's
   entities fit their budgets, never the newest ``protect_recent`` nor below a floor. It
   comes after ``keep_raw`` so that it counts the bytes that really stay, and it re-judges
   every stored snapshot each sleep (budgets bind the whole memory, not a new stretch).
   An absolute budget smaller than one snapshot is refused before any step runs.

Forgotten snapshots are deleted for good, one transaction per entity and step, each with its
ledger rows and a note of how far the step has judged. A second sleep therefore judges only
what arrived since the first: normalised decay applies once to each sleep's new stretch of
timeline (as the paper applies it once per episode), the latent filter continues from the
last kept latent, and nothing already encoded is encoded again. Age-mode decay re-judges
everything, since ages grow. Then the ledger's rows are packed into compressed chunks
(:meth:`SQLiteWriter.pack_ledger`; every reader still sees every row), and finally the file is
vacuumed, so its size really shrinks.
"""

from __future__ import annotations

import functools
import math
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, Protocol, TypeAlias, get_args

import numpy as np
from tqdm import tqdm

from robolethe import extras
from robolethe.errors import PolicyError, RoboletheError, StoreError
from robolethe.ids import MemoryID
from robolethe.machine import usable_cores
from robolethe.offline import demote, evict
from robolethe.offline.decay import DecayFilter
from robolethe.offline.encoding import EncodingStep
from robolethe.offline.latent import LatentFilter, standardise
from robolethe.policy import OfflineSteps, Policy
from robolethe.store import LedgerRow, SQLiteWriter, bulk

if TYPE_CHECKING:
    from robolethe.encoders.wae import TrainedEncoder

__all__ = ["EncoderLike", "EncoderStorage", "Encoders", "EntitySleep", "SleepError", "SleepReport",
           "Step", "sleep"]

#: Frames read, decoded and resized together (one task for the decoding threads).
ENCODE_BATCH = 256
#: Frames the network encodes at once: its activations stay in cache (32 frames need a third
#: less CPU per frame than 256 here, and give the same latents bit for bit).
NETWORK_BATCH = 32
#: Latents are written every this many encoded frames, one transaction each: a killed sleep
#: keeps what it encoded, and the writer's per-write bookkeeping stays rare.
LATENT_WRITE_EVERY = 4096
#: How ``sleep`` stores a given encoder in the LTM (see :func:`sleep`).
EncoderStorage = Literal["embed", "float16", "reference"]
#: An encoder as ``sleep`` takes it: the model, or the path of its file.
EncoderLike: TypeAlias = "TrainedEncoder | str | Path"
#: What an ``encoder=`` argument takes: one encoder, one per image kind, or none.
Encoders: TypeAlias = "EncoderLike | Sequence[EncoderLike] | None"
ENCODER_STORAGE = get_args(EncoderStorage)


class SleepError(RoboletheError):
    """The offline pass cannot run (e.g. it needs an encoder and has none)."""


@dataclass
class EntitySleep:
    """What the offline pass did to one entity."""

    id: MemoryID
    before: int
    after: int = 0
    forgotten: dict[str, int] = field(default_factory=dict)
    encoded: int = 0
    raw_dropped: int = 0
    #: Fields moved by the tiers step: ``"lossy"``, ``"latent"`` (demotions) and
    #: ``"recoded"`` (raw PNG rewritten as a smaller lossless codec).
    tiers: dict[str, int] = field(default_factory=dict)
    #: Bytes the tiers step saved.
    tier_bytes_saved: int = 0


@dataclass
class SleepReport:
    """What the offline pass did, and how long each step took (wall seconds)."""

    path: Path
    policy: str
    entities: list[EntitySleep] = field(default_factory=list)
    seconds: dict[str, float] = field(default_factory=dict)
    bytes_before: int = 0
    bytes_after: int = 0
    encoder_hash: str | None = None
    #: The budget step's outcome per budget (empty without budgets).
    budget: list[evict.BudgetOutcome] = field(default_factory=list)
    #: The largest value the budget step evicted (its ledger rows' threshold).
    budget_cutoff: float | None = None
    #: The budget step's seconds: loading values, planning, writing.
    budget_seconds: dict[str, float] = field(default_factory=dict)
    #: Per entity, snapshots the budget's coverage trace kept that the value alone would
    #: have evicted (ledger mechanism ``coverage``).
    covered: dict[str, int] = field(default_factory=dict)

    @property
    def total_seconds(self) -> float:
        return sum(self.seconds.values())

    def to_json(self) -> dict[str, Any]:
        return {
            "path": str(self.path), "policy": self.policy, "encoder": self.encoder_hash,
            "seconds": self.seconds, "total_seconds": self.total_seconds,
            "bytes_before": self.bytes_before, "bytes_after": self.bytes_after,
            "entities": [{"id": str(e.id), "before": e.before, "after": e.after,
                          "forgotten": e.forgotten, "encoded": e.encoded,
                          "raw_dropped": e.raw_dropped, "tiers": e.tiers,
                          "tier_bytes_saved": e.tier_bytes_saved} for e in self.entities],
            "budget": {"cutoff_value": self.budget_cutoff, "seconds": self.budget_seconds,
                       "covered": self.covered,
                       "budgets": [b.to_json() for b in self.budget]},
        }


def sleep(ltm: str | Path | SQLiteWriter, policy: str | Path | Policy, *,
          encoder: Encoders = None,
          now_ns: int | None = None,
          reclaim: bool = True, progress: bool = True,
          encoder_storage: EncoderStorage = "embed") -> SleepReport:
    """Run the offline pass of ``policy`` over an LTM.

    Args:
        ltm: the LTM file (or an open writable store).
        policy: preset name, TOML path or :class:`Policy`.
        encoder: a trained encoder (object or model file) for policies with an encoding step,
            or a list of them, one per image kind (a colour and a depth camera); stored in the
            LTM. Each entity is encoded by the first one trained on its image kind. Without
            one, the newest stored encoder of the entity's kind is used.
        now_ns: "now" for age-mode decay (default: the newest snapshot time in the LTM).
        reclaim: vacuum the file afterwards so that it shrinks.
        progress: show progress bars.
        encoder_storage: how a given encoder goes into the LTM: ``"embed"`` (its weights, as
            trained), ``"float16"`` (weights rounded to float16: half the bytes, a new
            content hash) or ``"reference"`` (only its hash and the path of its model file,
            shared by many LTMs; verified when recall loads it, a clear error if missing).

    Raises:
        SleepError: the policy needs an encoder and none is given or stored, or
            ``encoder_storage`` is unknown.
        robolethe.offline.evict.BudgetError: an absolute budget is smaller than the smallest
            snapshot it covers (nothing is forgotten).
        robolethe.extras.MissingExtraError: the policy encodes images of an entity the LTM
            holds and the ``encoder`` extra (PyTorch) is not installed (nothing is forgotten).

    Warns:
        robolethe.offline.evict.BudgetWarning: a budget is not met (what is left is protected or
            at a floor), covers no entity, or is a share too small for one snapshot yet.
    """
    pol = Policy.load(policy)
    if encoder_storage not in ENCODER_STORAGE:
        raise SleepError(f"encoder_storage must be one of {', '.join(ENCODER_STORAGE)}, "
                         f"got {encoder_storage!r}")
    if isinstance(ltm, SQLiteWriter):
        return _sleep(ltm, pol, encoder, now_ns, reclaim, progress, encoder_storage)
    store = SQLiteWriter(ltm, create=False)
    try:
        return _sleep(store, pol, encoder, now_ns, reclaim, progress, encoder_storage)
    finally:
        store.close()


def _sleep(store: SQLiteWriter, policy: Policy, encoder: Any, now_ns: int | None,
           reclaim: bool, progress: bool, encoder_storage: str = "embed") -> SleepReport:
    report = SleepReport(store.path, policy.name, bytes_before=store.file_size())
    seconds = dict.fromkeys(("decay", "encoding", "latent", "keep_raw", "tiers", "budget",
                             "ledger", "reclaim"), 0.0)
    entities = store.entities()
    policy.warn_unmatched(entities, store.path)  # a misspelt match would do nothing silently
    needs_encoder = any(policy.rule_for(e).offline.encoding is not None for e in entities
                        if store.count(e))
    if needs_encoder:  # PyTorch: before any step, so that the file stays as it was
        extras.require("encoder", f"the encoding step of policy {policy.name!r}")
    if policy.has_budget:
        with warnings.catch_warnings():  # only the refusal matters here; the step warns
            warnings.simplefilter("ignore", evict.BudgetWarning)
            evict.budgets(store, policy)  # an impossible budget fails before any step
    if now_ns is None:
        newest = store.newest_times()
        now_ns = max(newest.values()) if newest else 0
    choose = None
    if needs_encoder:
        choose = _Encoders(store, encoder, encoder_storage)
        report.encoder_hash = choose.models[0][0].content_hash

    guards = _SightingGuards(store, policy)
    for eid in tqdm(entities, desc="sleep", unit="entity", disable=not progress):
        info = EntitySleep(eid, store.count(eid))
        report.entities.append(info)
        offline = policy.rule_for(eid).offline
        if not info.before or not offline.has_steps:
            info.after = info.before
            continue
        p = EntityPass(store, eid, offline, store.sleep_marks(eid), now_ns, progress, info,
                       choose, guards)
        for step in ENTITY_STEPS:
            if step.applies(p):
                start = time.perf_counter()
                step.run(p)
                seconds[step.name] += time.perf_counter() - start
        info.after = store.count(eid)

    if policy.has_budget:
        start = time.perf_counter()
        # Checked before the first step; what decay or the latent filter left cannot make
        # a budget smaller than one snapshot worth failing a half-done sleep for (it warns).
        # With storage tiers, the budget keeps an image lossy before it forgets it.
        tier_steps = {e: t for e in store.entities()
                      if (t := policy.rule_for(e).offline.tiers) is not None}
        steps: tuple[Any, ...] = ((demote.BudgetDemotion(store, tier_steps), evict.Delete())
                                  if tier_steps else (evict.Delete(),))
        done = evict.evict_to_budget(store, policy, steps=steps, progress=progress,
                                     strict=False)
        report.budget, report.budget_cutoff = done.budgets, done.cutoff_value
        report.budget_seconds = done.seconds
        report.covered = {str(e): n for e, n in done.covered.items()}
        for info in report.entities:
            n = done.evicted.get(info.id, 0)
            if n:
                info.forgotten["budget"] = n
                info.after -= n
        seconds["budget"] = time.perf_counter() - start

    # Old decisions at a few bytes each (store/ledger_pack.py); readers see the same rows.
    start = time.perf_counter()
    try:
        store.pack_ledger()
    except StoreError as err:  # e.g. a full disk: the ledger stays as it was, all of it
        warnings.warn(f"{store.path}: the ledger was not packed ({err}); every decision is "
                      "kept unpacked", stacklevel=2)
    seconds["ledger"] = time.perf_counter() - start

    if reclaim:
        start = time.perf_counter()
        store.reclaim()
        seconds["reclaim"] = time.perf_counter() - start
    report.seconds = seconds
    report.bytes_after = store.file_size()
    return report


# --- the per-entity steps ---------------------------------------------------------------------


@dataclass
class EntityPass:
    """What the per-entity steps of one sleep share about the entity being judged.

    Attributes:
        encoded_field: the image field the encoding step encoded in this sleep (``None``:
            none); the latent filter and ``keep_raw`` read it.
    """

    store: SQLiteWriter
    eid: MemoryID
    offline: OfflineSteps
    marks: dict[str, int]
    now_ns: int
    progress: bool
    info: EntitySleep
    encoders: _Encoders | None
    guards: _SightingGuards
    encoded_field: str | None = None


class Step(Protocol):
    """One per-entity step of the offline pass.

    ``name`` is its key in :attr:`SleepReport.seconds` and, for the steps that forget, the
    ledger mechanism of its verdicts; :meth:`applies` says whether the entity's rule has it.
    """

    name: str

    def applies(self, p: EntityPass) -> bool: ...

    def run(self, p: EntityPass) -> None: ...


class DecayStep:
    """Eq. 2: forget snapshots whose activation fell below ``a_min`` (:mod:`.decay`)."""

    name = "decay"

    def applies(self, p: EntityPass) -> bool:
        return p.offline.decay is not None

    def run(self, p: EntityPass) -> None:
        assert p.offline.decay is not None
        p.info.forgotten["decay"] = _decay(p.store, p.eid, p.offline.decay, p.marks, p.now_ns)


class EncodeStep:
    """Encode the remaining images with the Deep Episodic Memory autoencoder (:mod:`.encoding`);
    latents in the tiers' dtype where the rule has tiers."""

    name = "encoding"

    def applies(self, p: EntityPass) -> bool:
        return p.offline.encoding is not None and p.encoders is not None

    def run(self, p: EntityPass) -> None:
        assert p.offline.encoding is not None and p.encoders is not None
        dtype = p.offline.tiers.latent_dtype if p.offline.tiers is not None else "float32"
        p.encoded_field, p.info.encoded = _encode(p.store, p.eid, p.offline.encoding,
                                                  p.encoders, p.progress, dtype)


class LatentStep:
    """Eq. 3: forget snapshots whose latent is too close to the last kept (:mod:`.latent`);
    latents stored by an earlier sleep count too: the step continues from them."""

    name = "latent"

    def applies(self, p: EntityPass) -> bool:
        return p.offline.latent is not None

    def run(self, p: EntityPass) -> None:
        assert p.offline.latent is not None
        encoded = p.encoded_field is not None or p.store.latents(p.eid)[2] is not None
        p.info.forgotten["latent"] = _latent(p.store, p.eid, p.offline.latent, p.marks,
                                             encoded)


class DropRawStep:
    """``keep_raw = false``: drop the raw images this sleep encoded (recall decodes them)."""

    name = "keep_raw"

    def applies(self, p: EntityPass) -> bool:
        return not p.offline.keep_raw and p.encoded_field is not None

    def run(self, p: EntityPass) -> None:
        assert p.encoded_field is not None
        p.info.raw_dropped = p.store.drop_raw(p.eid, p.encoded_field)


class DemoteStep:
    """Storage tiers (:mod:`.tiers`, :mod:`.demote`): older images lossy or latent only; the
    newest sightings stay lossless (:mod:`robolethe.filters.sightings`)."""

    name = "tiers"

    def applies(self, p: EntityPass) -> bool:
        return p.offline.tiers is not None

    def run(self, p: EntityPass) -> None:
        assert p.offline.tiers is not None
        guarded = p.guards()
        keep = frozenset(guarded[p.eid].tolist()) if p.eid in guarded else frozenset()
        p.info.tiers, p.info.tier_bytes_saved = demote.demote(
            p.store, p.eid, p.offline.tiers, p.now_ns, p.progress, keep)


#: The per-entity steps, in the order they run.
ENTITY_STEPS: tuple[Step, ...] = (DecayStep(), EncodeStep(), LatentStep(), DropRawStep(),
                                  DemoteStep())


class _SightingGuards:
    """The newest sightings' times per entity (what the tiers step keeps lossless),
    computed once per sleep when a step first asks."""

    def __init__(self, store: SQLiteWriter, policy: Policy) -> None:
        self.store, self.policy = store, policy
        self._guards: dict[MemoryID, np.ndarray] | None = None

    def __call__(self) -> dict[MemoryID, np.ndarray]:
        if self._guards is None:
            self._guards = evict.sighting_guards(self.store, self.policy)
        return self._guards


def _encoder(store: SQLiteWriter, encoder: Any, storage: str = "embed") -> tuple[Any, int]:
    from robolethe.encoders.wae import TrainedEncoder

    if encoder is None:
        stored = store.encoders()
        if not stored:
            raise SleepError(f"{store.path}: the policy encodes images but no encoder is given "
                             "and none is stored in the LTM; train one with "
                             "`robolethe train-encoder EPISODE -o MODEL` and pass --encoder MODEL")
        encoder_id = stored[-1].id
        return TrainedEncoder.from_bytes(store.encoder_weights(encoder_id)), encoder_id
    model = encoder if isinstance(encoder, TrainedEncoder) else TrainedEncoder.load(encoder)
    if storage == "float16":
        model = model.rounded_to_float16()
        weights = model.to_bytes(float16=True)
    else:
        weights = model.to_bytes()
    source = None
    if storage == "reference":
        if isinstance(encoder, TrainedEncoder):
            raise SleepError("encoder_storage='reference' needs the encoder's model file, "
                             "not a model object")
        source = Path(encoder)
        weights = source.read_bytes()
    try:
        encoder_id = store.add_encoder("wae", model.content_hash, model.config.to_json(),
                                       weights, source=source)
    except StoreError as err:
        raise SleepError(str(err)) from err
    return model, encoder_id


def _decay(store: SQLiteWriter, eid: MemoryID, f: DecayFilter, marks: dict[str, int],
           now_ns: int) -> int:
    times = store.times(eid)
    if f.mode == "normalized":
        # Judge each stretch of timeline once: only what arrived since the last sleep.
        times = times[times > marks.get("decay", -1)]
    if times.size == 0:
        return 0
    uses = store.uses(eid) if f.function == "actr" else None
    kept, activation = f.judge(times, now_ns, uses)
    # Python ints, floats and bools in one pass each (not a NumPy scalar per row).
    ledger = [LedgerRow(eid, t, "decay", a, f.a_min, k) for t, a, k in
              zip(times.tolist(), activation.astype(np.float64).tolist(), kept.tolist(),
                  strict=True)]
    return store.delete(eid, times[~kept].tolist(), ledger,
                        sleep_mark=("decay", int(times[-1])))


class _Encoders:
    """The encoders of one sleep: the given ones (stored in the LTM), else the stored ones;
    :meth:`for_field` picks the one trained on an image field's kind."""

    def __init__(self, store: SQLiteWriter, encoder: Any, storage: str) -> None:
        given = list(encoder) if isinstance(encoder, (list, tuple)) else [encoder]
        self.store, self.given = store, encoder is not None
        self.models = [_encoder(store, e, storage) for e in given]
        self._stored: list[tuple[Any, int]] | None = None

    def for_field(self, eid: MemoryID, name: str, spec: Any) -> tuple[Any, int]:
        """``(model, encoder id)`` for an image field.

        Raises:
            EncoderError: no encoder of the field's kind (the message names the kinds).
        """
        from robolethe.encoders.wae import TrainedEncoder, frame_kind

        channels = spec.shape[2:] if len(spec.shape) == 3 else ()
        sample = np.zeros((1, 1, *channels), np.dtype(spec.dtype))
        kind = frame_kind(sample)
        for model, encoder_id in self.models:
            if model.pixel_kind == kind:
                return model, encoder_id
        if not self.given:  # an older stored encoder may be of this kind
            if self._stored is None:
                self._stored = [(TrainedEncoder.from_bytes(self.store.encoder_weights(r.id)),
                                 r.id) for r in reversed(self.store.encoders())]
            for model, encoder_id in self._stored:
                if model.pixel_kind == kind:
                    return model, encoder_id
        if len(self.models) == 1:
            return self.models[0]  # its check_kind names both kinds
        from robolethe.encoders.wae import EncoderError

        kinds = ", ".join(m.pixel_kind for m, _ in self.models)
        raise EncoderError(f"{eid} field {name!r} holds {kind} images, but the encoders take "
                           f"{kinds}; train one on this entity (robolethe train-encoder LTM "
                           "--entity ENTITY -o MODEL)")


def _encode(store: SQLiteWriter, eid: MemoryID, step: EncodingStep, choose: _Encoders,
            progress: bool, dtype: str = "float32") -> tuple[str | None, int]:
    schema = store.schema(eid)
    fields = list(step.fields) if step.fields else [n for n, s in schema.items() if s.is_image]
    if not fields:
        return None, 0
    if len(fields) != 1 or fields[0] not in schema or not schema[fields[0]].is_image:
        raise PolicyError(f"{eid}: offline.encoding.fields must name one image field of "
                          f"{sorted(schema)}, got {fields}")
    name = fields[0]
    done, _, _ = store.latents(eid)
    todo = np.setdiff1d(store.times(eid), done)
    if todo.size == 0:
        return name, 0
    model, encoder_id = choose.for_field(eid, name, schema[name])
    what = f"{eid} field {name!r}"
    # A model takes one image kind (colour, grey, depth): a grey camera is not encoded by a
    # colour model (EncoderError naming both, before any latent is written). Every stored
    # frame decodes to the field's dtype and shape, so the schema tells the kind.
    spec = schema[name]
    model.check_kind(np.zeros(spec.shape, np.dtype(spec.dtype)), what)
    bar = tqdm(total=int(todo.size), desc=f"encode {eid.entity}", unit="img", leave=False,
               disable=not progress)
    # Decoding threads read, decode and resize the next batch while the network encodes
    # this one (store/bulk.py). The network gets half the cores: decoding costs about as
    # much per frame, and torch's threads wait for each other when one is not scheduled.
    workers = bulk.decode_workers()
    threads = max(1, usable_cores() // 2)
    batch_t: list[np.ndarray] = []
    batch_z: list[np.ndarray] = []

    def write() -> None:
        if batch_t:
            store.write_latents(eid, name, encoder_id, np.concatenate(batch_t).tolist(),
                                np.concatenate(batch_z), dtype=dtype)
            batch_t.clear()
            batch_z.clear()

    pending = 0
    # The model's own setting is restored afterwards (the caller may go on using it). The
    # last bits of a latent may differ between thread counts (oneDNN's blocking).
    threads_before, model.num_threads = model.num_threads, threads
    try:
        for times, frames in bulk.decoded_batches(
                store, eid, name, todo.tolist(), ENCODE_BATCH, workers=workers,
                prepare=functools.partial(model.prepare, what=what)):
            batch_t.append(times)
            batch_z.append(model.encode(frames, batch_size=NETWORK_BATCH))
            pending += len(times)
            bar.update(len(times))
            if pending >= LATENT_WRITE_EVERY:
                write()
                pending = 0
        write()
    finally:
        model.num_threads = threads_before
        bar.close()
    return name, int(todo.size)


def _latent(store: SQLiteWriter, eid: MemoryID, f: LatentFilter, marks: dict[str, int],
            encoded: bool) -> int:
    if encoded:
        times, vectors, _ = store.latents(eid)
    else:
        if any(spec.is_image for spec in store.schema(eid).values()):
            raise SleepError(f"{eid}: the latent filter on an image entity needs an encoding "
                             "step ([rule.offline.encoding]) and an encoder")
        times, raw = bulk.raw_vectors(store, eid)
        vectors = standardise(raw) if raw.size else raw
    if times.size == 0:
        return 0
    since = marks.get("latent", -1)
    new = times > since
    if not new.any():
        return 0
    # Everything judged before and still stored was kept: the filter continues from it.
    history = vectors[~new][-f.n:] if (~new).any() else None
    kept, scores = f.judge(vectors[new], history)
    window = times[new]
    ledger = [LedgerRow(eid, t, "latent", None if math.isnan(s) else s, f.a_min_latent, k)
              for t, s, k in zip(window.tolist(), scores.tolist(), kept.tolist(), strict=True)]
    return store.delete(eid, window[~kept].tolist(), ledger,
                        sleep_mark=("latent", int(window[-1])))
