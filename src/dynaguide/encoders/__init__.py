"""Frozen observation encoders φ behind one interface: images (or state) -> latent tokens (B, N, D).

* :class:`DinoEncoder`: DINOv2 patch tokens through transformers (optional dependency, offline).
* :class:`AutoencoderEncoder`: a small convolutional autoencoder, trainable on CPU, with a decoder.
* :class:`IdentityEncoder`: low-dimensional state as a single token.

Build by name with :func:`build_encoder`, reload any saved encoder with :func:`load_encoder`.
"""

from dynaguide.encoders.autoencoder import (
    AutoencoderConfig,
    AutoencoderEncoder,
    AutoencoderTrainResult,
    ConvAutoencoder,
    train_autoencoder,
)
from dynaguide.encoders.base import FrozenEncoder
from dynaguide.encoders.registry import ENCODER_NAMES, ENCODERS, build_encoder, load_encoder
from dynaguide.encoders.dino import DinoEncoder, DinoEncoderConfig
from dynaguide.encoders.identity import IdentityEncoder
from dynaguide.encoders.images import resize_images, to_model_images, to_uint8_images

__all__ = [
    "ENCODER_NAMES",
    "ENCODERS",
    "AutoencoderConfig",
    "AutoencoderEncoder",
    "AutoencoderTrainResult",
    "ConvAutoencoder",
    "DinoEncoder",
    "DinoEncoderConfig",
    "FrozenEncoder",
    "IdentityEncoder",
    "build_encoder",
    "load_encoder",
    "resize_images",
    "to_model_images",
    "to_uint8_images",
    "train_autoencoder",
]
