"""Image encoders for offline forgetting: the Deep Episodic Memory autoencoder (a WAE-MMD)."""

from robolethe.encoders.wae import (
    ConvDecoder,
    ConvEncoder,
    EncoderError,
    TrainedEncoder,
    WAEConfig,
    psnr,
    train_wae,
)

__all__ = [
    "ConvDecoder",
    "ConvEncoder",
    "EncoderError",
    "TrainedEncoder",
    "WAEConfig",
    "psnr",
    "train_wae",
]
