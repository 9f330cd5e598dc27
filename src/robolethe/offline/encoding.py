"""The offline encoding step: which encoder turns which image field into latents.

Encoding forgets nothing by itself; it gives the latent filter (Eq. 3) its vectors and lets
``keep_raw = false`` drop raw images that recall can decode again. The encoder's weights are
not a policy parameter: ``robolethe sleep --encoder`` supplies them, or the LTM stores them.
"""

from __future__ import annotations

from dataclasses import dataclass

from robolethe.filters.base import check_names

#: Encoder kinds: ``"wae"``, the Deep Episodic Memory autoencoder (a WAE-MMD).
ENCODERS = ("wae",)


@dataclass(frozen=True)
class EncodingStep:
    """Encode an entity's image field into latent vectors during ``sleep``.

    Args:
        encoder: the encoder kind, one of :data:`ENCODERS`.
        fields: the image field to encode, as a one-name tuple; ``None`` encodes the entity's
            image field (sleep refuses entities with several image fields then).

    Raises:
        ValueError: naming the parameter, for an unknown encoder or a bad ``fields``.
    """

    encoder: str = "wae"
    fields: tuple[str, ...] | None = None

    mechanism = "encoding"

    def __post_init__(self) -> None:
        if not isinstance(self.encoder, str) or self.encoder not in ENCODERS:
            raise ValueError(f"`encoder` must be one of {', '.join(ENCODERS)}, "
                             f"got {self.encoder!r}")
        fields = check_names(self.fields, "fields")
        if fields is not None and len(fields) != 1:
            raise ValueError(f"`fields` must name exactly one image field, got {list(fields)}")
        object.__setattr__(self, "fields", fields)
