"""Storage tiers: an image keeps a coarser version of itself as it ages, before it is forgotten.

Between "keep the raw frame" and "forget it" a field moves down a ladder, by the age of its
snapshot (``now − t(x)``, now = the LTM's newest time unless ``sleep --now`` says otherwise)::

    raw (lossless) ──lossy_after──► lossy (WebP or JPEG at quality q)
                   ──latent_after─► latent only (recall decodes the stored encoder's latent)
                   ──(decay, latent filter, budget)──► forgotten

A field never moves up, and a step that would not save bytes is not taken (a lossy version
larger than the lossless one stays lossless). ``latent_after`` needs the rule's encoding step
(the latent is what recall decodes). Every demotion is a ledger row (mechanism ``"tier"``,
score = bytes saved, threshold = the age limit in s, detail = ``"image raw→lossy webp q80"``).

The step also sets how latents and still-raw images are stored: ``latent_dtype`` (float32,
float16, or int8 with a per-vector scale) and ``raw_codec`` (``"webp-lossless"``, smaller
than PNG, or ``"png"``: leave raw PNGs as consolidation wrote them). Why lossless WebP and
float16 in the presets: docs/decisions/011_tiers_lossless_webp_only.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from robolethe.budget import parse_duration
from robolethe.filters.base import check_names

#: Lossy image codecs a field can be demoted to.
LOSSY_CODECS = ("webp", "jpeg")
#: Lossless codecs for raw 8-bit images after a sleep.
RAW_CODECS = ("webp-lossless", "png")
#: How latent vectors are stored.
LATENT_DTYPES = ("float32", "float16", "int8")


@dataclass(frozen=True)
class TierStep:
    """Move image fields down the storage tiers by age during ``sleep``.

    Args:
        lossy_after: age from which a raw image is kept lossy (seconds, or text such as
            ``"1 h"``; from 0 to 2**63 ns, about 292 years, the span of snapshot times, as
            :func:`~robolethe.budget.parse_duration` reads it); ``None``: never.
        latent_after: age from which an image is kept only as its latent vector (as
            ``lossy_after``); ``None``: never. Not younger than ``lossy_after``.
        codec: the lossy codec, ``"webp"`` or ``"jpeg"`` (JPEG has no alpha: RGBA fields
            stay lossless).
        quality: the lossy codec's quality, 1–100.
        raw_codec: lossless codec of 8-bit images still raw after a sleep (16-bit ones
            stay PNG).
        latent_dtype: how latent vectors are stored: ``"float32"``, ``"float16"``, ``"int8"``
            (latents written from then on; those already stored keep their dtype).
        fields: the image fields to demote (``None``: every image field of the entity).

    Raises:
        ValueError: naming the parameter.
    """

    lossy_after: float | str | None = None
    latent_after: float | str | None = None
    codec: str = "webp"
    quality: int = 80
    raw_codec: str = "webp-lossless"
    latent_dtype: str = "float32"
    fields: tuple[str, ...] | None = None

    mechanism = "tier"

    def __post_init__(self) -> None:
        for name in ("lossy_after", "latent_after"):
            value = getattr(self, name)
            if value is not None:
                seconds = parse_duration(value, f"`{name}`")
                object.__setattr__(self, name, seconds)
        lossy, latent = self.lossy_after_s, self.latent_after_s
        if lossy is not None and latent is not None and latent < lossy:
            raise ValueError(f"`latent_after` ({latent:g} s) must not be younger than "
                             f"`lossy_after` ({lossy:g} s)")
        for name, allowed in (("codec", LOSSY_CODECS), ("raw_codec", RAW_CODECS),
                              ("latent_dtype", LATENT_DTYPES)):
            if getattr(self, name) not in allowed:
                raise ValueError(f"`{name}` must be one of {', '.join(allowed)}, "
                                 f"got {getattr(self, name)!r}")
        q = self.quality
        if isinstance(q, bool) or not isinstance(q, int) or not 1 <= q <= 100:
            raise ValueError(f"`quality` must be an integer in 1..100, got {q!r}")
        object.__setattr__(self, "fields", check_names(self.fields, "fields"))

    @property
    def lossy_after_s(self) -> float | None:
        return None if self.lossy_after is None else float(self.lossy_after)

    @property
    def latent_after_s(self) -> float | None:
        return None if self.latent_after is None else float(self.latent_after)

    @property
    def needs_latents(self) -> bool:
        """Whether some field can end as latent only (the rule must encode it)."""
        return self.latent_after is not None

    def target(self, age_s: float) -> str:
        """The tier a field of this age belongs to: ``"raw"``, ``"lossy"`` or ``"latent"``."""
        latent, lossy = self.latent_after_s, self.lossy_after_s
        if latent is not None and age_s >= latent:
            return "latent"
        if lossy is not None and age_s >= lossy:
            return "lossy"
        return "raw"

    def describe(self) -> str:
        parts = []
        if self.lossy_after is not None:
            parts.append(f"lossy {self.codec} q{self.quality} after {_age(self.lossy_after_s)}")
        if self.latent_after is not None:
            parts.append(f"latent only after {_age(self.latent_after_s)}")
        parts.append(f"raw images as {self.raw_codec}")
        if self.latent_dtype != "float32":
            parts.append(f"latents {self.latent_dtype}")
        return "offline tiers: " + ", ".join(parts)


def _age(seconds: Any) -> str:
    s = float(seconds)
    for unit, size in (("d", 86400.0), ("h", 3600.0), ("min", 60.0)):
        if s >= size and math.isclose(s / size, round(s / size)):
            return f"{round(s / size)} {unit}"
    return f"{s:g} s"
