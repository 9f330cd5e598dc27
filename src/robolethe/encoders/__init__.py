"""Image encoders for offline forgetting: the Deep Episodic Memory autoencoder (a WAE-MMD).

PyTorch is imported only when an encoder is used (``robolethe.encoders.wae``): importing this
package, or opening an LTM with :func:`load_decoder` as its decoder, stays instant.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from robolethe.errors import StoreError
from robolethe.extras import import_extra

if TYPE_CHECKING:
    from robolethe.encoders.wae import (
        ConvDecoder,
        ConvEncoder,
        EncoderError,
        TrainedEncoder,
        WAEConfig,
        psnr,
        train_wae,
    )
    from robolethe.store.base import Decoder

__all__ = [
    "ConvDecoder",
    "ConvEncoder",
    "EncoderError",
    "TrainedEncoder",
    "WAEConfig",
    "load_decoder",
    "psnr",
    "train_wae",
]

#: Encoder kinds the LTM may name, and the class that loads their weights.
KINDS = {"wae": "robolethe.encoders.wae"}


def load_decoder(kind: str, weights: bytes) -> Decoder:
    """The decoder of a stored encoder (the store's :data:`~robolethe.store.base.DecoderFactory`).

    Raises:
        StoreError: the LTM names an encoder kind this robolethe does not know.
        robolethe.extras.MissingExtraError: the ``encoder`` extra (PyTorch) is not installed.
    """
    if kind not in KINDS:
        raise StoreError(f"the LTM stores an encoder of kind {kind!r}; this robolethe knows "
                         f"{', '.join(sorted(KINDS))}")
    wae = import_extra(KINDS[kind], "encoder", "recalling images kept only as latents")
    return _StoreDecoder(wae.TrainedEncoder.from_bytes(weights))


class _StoreDecoder:
    """A trained model as the store's :class:`~robolethe.store.base.Decoder`.

    The store expects 0-255 pixels (it scales a uint16 field by 257), so 16-bit depth comes
    back in its top byte there; colour and grey come back as the model decodes them.
    """

    def __init__(self, model: Any) -> None:
        self.model = model

    def decode(self, latents: Any, size: tuple[int, int]) -> Any:
        import numpy as np

        images = self.model.decode(latents, size=size)
        if images.dtype == np.uint16:
            return np.rint(images / 257.0).astype(np.uint8)
        return images


def __getattr__(name: str) -> Any:
    if name in __all__:
        wae = import_extra("robolethe.encoders.wae", "encoder", f"robolethe.encoders.{name}")
        return getattr(wae, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
