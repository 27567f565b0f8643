"""Encoders by name: ``build_encoder(name, ...)`` makes one, ``load_encoder(dir)`` reads a saved one back.

``ENCODERS`` maps each name to its class; a class's artifact kind is ``encoder/<name>`` and its
``load(dir)`` reads the artifact. A HuggingFace DINOv2 checkpoint directory loads too.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from dynaguide.artifact import WEIGHTS, read_meta
from dynaguide.encoders.autoencoder import AutoencoderConfig, AutoencoderEncoder
from dynaguide.encoders.base import FrozenEncoder, artifact_kind
from dynaguide.encoders.dino import DinoEncoder
from dynaguide.encoders.identity import IdentityEncoder

ENCODERS: dict[str, type[FrozenEncoder]] = {
    "dino": DinoEncoder,
    "autoencoder": AutoencoderEncoder,
    "identity": IdentityEncoder,
}
ENCODER_NAMES = tuple(ENCODERS)


def _dino(pretrained: Any = None, config: Any = None, **kwargs: Any) -> DinoEncoder:
    if pretrained is not None:
        return DinoEncoder.from_pretrained(pretrained, **kwargs)
    if config is None:
        raise ValueError(
            "build_encoder('dino') needs pretrained=<local DINOv2 directory> for real weights, "
            "or config=<Dinov2Config/dict> for random weights (tests)."
        )
    return DinoEncoder.from_config(config, **kwargs)


def _autoencoder(config: AutoencoderConfig | None = None, seed: int = 0, **fields: Any) -> AutoencoderEncoder:
    if config is not None and fields:
        raise ValueError(f"pass either config= or AutoencoderConfig fields, not both (got {sorted(fields)}).")
    return AutoencoderEncoder.from_config(config if config is not None else AutoencoderConfig(**fields), seed=seed)


BUILDERS = {"dino": _dino, "autoencoder": _autoencoder, "identity": IdentityEncoder}


def build_encoder(name: str, **kwargs: Any) -> FrozenEncoder:
    """Build an encoder by name.

    * ``"dino"``: ``pretrained=<local dir or cached hub id>`` loads weights (offline); otherwise
      ``config=<Dinov2Config or dict>`` builds random weights. Other kwargs: ``image_size``, ``pool``.
    * ``"autoencoder"``: an untrained autoencoder from ``AutoencoderConfig`` fields (or ``config=``);
      train one with ``train_autoencoder`` / ``dynaguide train-encoder``.
    * ``"identity"``: ``dim=<state dimension>``.
    """
    if name not in BUILDERS:
        raise ValueError(f"Unknown encoder '{name}'; choose one of {list(ENCODER_NAMES)}.")
    return BUILDERS[name](**kwargs)


def load_encoder(path: str | os.PathLike) -> FrozenEncoder:
    """Load an encoder saved with ``encoder.save(path)`` (any kind), or a HuggingFace DINOv2 directory."""
    path = Path(path)
    cfg_path = path / "config.json"
    has_weights = (path / WEIGHTS).is_file()
    if not cfg_path.is_file() and not has_weights:
        raise FileNotFoundError(
            f"No encoder at '{path}': expected a 'config.json' there. Pass a directory written by "
            "`dynaguide train-encoder`, `encoder.save(dir)`, or a local DINOv2 checkpoint directory."
        )
    hf = None
    if cfg_path.is_file():
        try:
            hf = json.loads(cfg_path.read_bytes())
        except (json.JSONDecodeError, UnicodeDecodeError) as error:
            if not has_weights:
                raise ValueError(f"'{cfg_path}' is not valid JSON ({error}); pass an encoder directory.") from error
    if isinstance(hf, dict) and hf.get("kind") is None and str(hf.get("model_type", "")).startswith("dinov2"):
        return DinoEncoder.from_pretrained(path)
    by_kind = {artifact_kind(name): cls for name, cls in ENCODERS.items()}
    kind = hf.get("kind") if isinstance(hf, dict) else None
    if kind is None or kind in by_kind:  # otherwise say "not an encoder" even if the weights are missing
        kind = read_meta(path).get("kind")  # a dynaguide artifact (the weights' header is authoritative)
    if kind not in by_kind:
        raise ValueError(
            f"'{path}' holds a '{kind}' artifact, not an encoder (expected one of {list(by_kind)}): "
            "pass an encoder directory."
        )
    return by_kind[kind].load(path)
