"""What every LTM backend speaks: its records and the decoder it is given.

Dependency-free on purpose (NumPy and the data model only): the reader, the writer, the
check and every caller share these types, and none of them reaches into another layer.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

import numpy as np

from robolethe.ids import MemoryID
from robolethe.snapshot import FieldSpec


class LedgerRow(NamedTuple):
    """One forgetting decision: which mechanism judged which snapshot, and how.

    A demotion down the storage tiers (mechanism ``"tier"``) keeps the snapshot: its score is
    the bytes saved, its threshold the age (s) that triggered it, and ``detail`` says what it
    did (``"image raw→lossy webp q80"``).

    A NamedTuple (immutable): the consolidation thread builds one per decision, and a frozen
    dataclass costs several times as much to build (docs/decisions/007).
    """

    entity: MemoryID
    time_ns: int
    mechanism: str
    score: float | None
    threshold: float | None
    kept: bool
    detail: str | None = None


@dataclass(frozen=True)
class EntityInfo:
    """What the LTM holds of one entity.

    Attributes:
        offered: snapshots that left working memory for the LTM (kept or not).
        kept_online: of those, the ones the online filters kept.
        forgotten_offline: stored snapshots later deleted by the offline pass.
        stored: snapshots in the LTM now.
        stored_nbytes: bytes of their stored (compressed) data.
        offered_nbytes: uncompressed bytes of everything offered.
        first_ns, last_ns: the oldest and newest stored time (ns), ``None`` if none.
        bytes_per_tier: stored bytes by fidelity tier (``raw``, ``lossy``; ``latent``: every
            latent vector, also those stored beside an image).
        field_tiers: per field, how many stored snapshots hold it at each tier.
        codecs: per field, how many stored snapshots hold it in each codec.
        recorded_nbytes: what the stored snapshots took as consolidation stored them, before
            the offline pass re-encoded them (storage tiers) or added latents: the base of a
            share of "the raw data" (``stored_nbytes`` shrinks with every demotion).
        sampled, sampled_nbytes: every 16th snapshot offered (kept or not) and the bytes it
            takes as consolidation encodes it: ``offered × sampled_nbytes / sampled``
            (:attr:`raw_nbytes_sampled`) estimates what the raw recording takes stored without
            the bias of the kept ones (novel frames compress worse than those filters drop).
    """

    id: MemoryID
    schema: dict[str, FieldSpec]
    offered: int
    kept_online: int
    forgotten_offline: int
    stored: int
    stored_nbytes: int
    offered_nbytes: int
    first_ns: int | None
    last_ns: int | None
    bytes_per_tier: dict[str, int] = field(default_factory=dict)
    field_tiers: dict[str, dict[str, int]] = field(default_factory=dict)
    codecs: dict[str, dict[str, int]] = field(default_factory=dict)
    recorded_nbytes: int = 0
    sampled: int = 0
    sampled_nbytes: int = 0

    @property
    def raw_nbytes_sampled(self) -> int | None:
        """The raw recording's stored bytes estimated from the size sample (``None``: no
        sample, a file older than format 4)."""
        if not self.sampled:
            return None
        return int(round(self.offered * self.sampled_nbytes / self.sampled))

    @property
    def lossy_fields(self) -> list[str]:
        """Fields that some stored snapshot holds below raw (lossy or latent only)."""
        return sorted(f for f, tiers in self.field_tiers.items()
                      if any(t != "raw" and n for t, n in tiers.items()))

    @property
    def kept_fraction(self) -> float | None:
        """Stored snapshots over offered ones (``None`` if nothing was offered)."""
        return self.stored / self.offered if self.offered else None

    def to_json(self) -> dict[str, Any]:
        return {
            "id": str(self.id),
            "fields": {k: v.describe() for k, v in self.schema.items()},
            "offered": self.offered, "kept_online": self.kept_online,
            "forgotten_offline": self.forgotten_offline, "stored": self.stored,
            "kept_fraction": self.kept_fraction, "stored_bytes": self.stored_nbytes,
            "offered_bytes_uncompressed": self.offered_nbytes,
            "first_ns": self.first_ns, "last_ns": self.last_ns,
            "bytes_per_tier": self.bytes_per_tier, "field_tiers": self.field_tiers,
            "codecs": self.codecs, "lossy_fields": self.lossy_fields,
            "recorded_bytes": self.recorded_nbytes,
            "sampled": self.sampled, "sampled_bytes": self.sampled_nbytes,
            "raw_bytes_sampled": self.raw_nbytes_sampled,
        }


@dataclass(frozen=True)
class EncoderRecord:
    """A trained encoder stored in the LTM (its weights are read separately).

    ``source``: the shared model file the weights are kept in, for an encoder referenced by
    hash rather than stored (``None``: the weights are in the LTM).
    """

    id: int
    hash: str
    kind: str
    config: dict[str, Any]
    source: str | None = None


@dataclass
class PendingWrite:
    """A snapshot the online filters kept, on its way to disk.

    Attributes:
        sampled: it is in the entity's size sample too
            (:data:`~robolethe.store.schema.SAMPLE_EVERY`): its stored bytes are added to the
            sample's in the same transaction.
    """

    entity: MemoryID
    time_ns: int
    fields: dict[str, Any]
    sampled: bool = False


class Decoder(Protocol):
    """Turns latent vectors back into images (the Deep Episodic Memory's decoder half)."""

    def decode(self, latents: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        """``(N, d)`` float32 latents → ``(N, H, W, 3)`` uint8 RGB images of ``size`` (H, W)."""
        ...


#: Builds a decoder from a stored encoder's kind and weights. The store is given one (it never
#: imports the encoders itself); :func:`robolethe.open_ltm` and :class:`robolethe.Memory` pass
#: :func:`robolethe.encoders.load_decoder`.
DecoderFactory = Callable[[str, bytes], Decoder]
