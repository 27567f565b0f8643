"""DINOv2 patch tokens as the frozen encoder φ (docs/method.md), through transformers, never torch.hub.

The paper uses DINOv2 ViT-S/14 at 224 px: 16×16 = 256 patch tokens × 384, the *layer-normed* patch
tokens (hub ``x_norm_patchtokens``), not CLS. transformers' ``Dinov2Model`` applies the final
layernorm before returning ``last_hidden_state`` (B, 1 + registers + 256, 384), so the patch tokens
are ``last_hidden_state[:, 1 + num_register_tokens:]``. Position embeddings are interpolated to the
input grid, so any input side that is a multiple of the patch size works.

Nothing is downloaded: :meth:`DinoEncoder.from_pretrained` reads a local directory (or a hub id
already in the user's HF cache, with ``local_files_only=True``); :meth:`DinoEncoder.from_config`
builds random weights (tests, CI). Get real weights once on a machine with internet, e.g.
``huggingface-cli download facebook/dinov2-small --local-dir checkpoints/dinov2-small``.

transformers is an optional dependency (``pip install dynaguide[dino]``); it is imported lazily.
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F

from dynaguide.artifact import atomic_write_json, load_artifact, load_weights, save_artifact
from dynaguide.encoders.base import FrozenEncoder, artifact_kind
from dynaguide.encoders.images import resize_images

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
# Written next to HF files by save_pretrained so a reload keeps our input size / pooling.
SIDECAR = "dynaguide_encoder.json"


def _transformers():
    # transformers imports torchvision whenever it is installed; a wheel whose compiled ops do not load
    # beside this torch would fail that import (see dynaguide.torchvision_compat)
    from dynaguide.torchvision_compat import ensure_torchvision_importable

    ensure_torchvision_importable()
    try:
        import transformers
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError(
            "The DINOv2 encoder needs transformers: `pip install 'dynaguide[dino]'` (transformers>=4.40)."
        ) from e
    return transformers


@dataclass
class DinoEncoderConfig:
    image_size: int = 224  # input side after the bilinear resize; multiple of the patch size (14)
    pool: int = 1  # average-pool the patch grid by this factor (2: 16×16 -> 8×8 tokens, for CPU runs)
    mean: tuple[float, float, float] = IMAGENET_MEAN  # input normalisation DINOv2 was trained with
    std: tuple[float, float, float] = IMAGENET_STD
    backbone: dict[str, Any] = field(default_factory=dict)  # backbone config.to_dict(): rebuilds offline

    def validate(self, patch_size: int) -> None:
        if not isinstance(self.image_size, int) or self.image_size <= 0 or self.image_size % patch_size:
            raise ValueError(
                f"DINOv2 image_size must be a positive multiple of the patch size {patch_size}, got "
                f"{self.image_size!r}; e.g. 224 (16×16 patches) or 112 (8×8)."
            )
        grid = self.image_size // patch_size
        if not isinstance(self.pool, int) or self.pool <= 0 or grid % self.pool:
            raise ValueError(
                f"pool must be a positive int dividing the {grid}×{grid} patch grid (image_size "
                f"{self.image_size} / patch {patch_size}), got {self.pool!r}."
            )
        if len(self.mean) != 3 or len(self.std) != 3 or min(self.std) <= 0:
            raise ValueError(f"mean/std must be 3 values with std > 0, got mean={self.mean}, std={self.std}.")


def _backbone_classes(model_type: str):
    tf = _transformers()
    if model_type == "dinov2":
        return tf.Dinov2Config, tf.Dinov2Model
    if model_type == "dinov2_with_registers":
        return tf.Dinov2WithRegistersConfig, tf.Dinov2WithRegistersModel
    raise ValueError(f"Unsupported backbone model_type '{model_type}': expected 'dinov2' or 'dinov2_with_registers'.")


class DinoEncoder(FrozenEncoder):
    """Frozen DINOv2: images -> layer-normed patch tokens ``(B, (S/p/pool)², hidden)``."""

    name = "dino"

    def __init__(self, backbone: torch.nn.Module, config: DinoEncoderConfig):
        super().__init__()
        bcfg = backbone.config
        config = dataclasses.replace(config, backbone=bcfg.to_dict())
        config.validate(bcfg.patch_size)
        self.config = config
        self.backbone = backbone
        # Prefix tokens before the patches: CLS (+ registers for the *_with_registers variant).
        self.num_prefix_tokens = 1 + int(getattr(bcfg, "num_register_tokens", 0) or 0)
        self.grid = config.image_size // bcfg.patch_size
        # Non-persistent: the artifact's weights are exactly the backbone's.
        self.register_buffer("mean", torch.tensor(config.mean, dtype=torch.float32).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(config.std, dtype=torch.float32).view(1, 3, 1, 1), persistent=False)
        self.freeze()

    # ----------------------------------------------------------------------------------- builders
    @classmethod
    def from_config(
        cls,
        backbone_config: Any,
        image_size: int = 224,
        pool: int = 1,
        seed: int | None = 0,
        mean: tuple[float, float, float] = IMAGENET_MEAN,
        std: tuple[float, float, float] = IMAGENET_STD,
    ) -> "DinoEncoder":
        """Random-weight encoder from a ``Dinov2Config`` (or its dict); ``seed`` makes it reproducible."""
        if isinstance(backbone_config, dict):
            config_cls, _ = _backbone_classes(backbone_config.get("model_type", "dinov2"))
            backbone_config = config_cls.from_dict(backbone_config)
        _, model_cls = _backbone_classes(getattr(backbone_config, "model_type", ""))
        with torch.random.fork_rng(devices=[]):
            if seed is not None:
                torch.manual_seed(seed)
            backbone = model_cls(backbone_config)
        return cls(backbone, DinoEncoderConfig(image_size=image_size, pool=pool, mean=tuple(mean), std=tuple(std)))

    @classmethod
    def from_pretrained(
        cls,
        name_or_path: str | os.PathLike,
        image_size: int | None = None,
        pool: int | None = None,
        local_files_only: bool = True,
    ) -> "DinoEncoder":
        """Load weights from a local HF directory (or a hub id already cached). Never downloads by default.

        ``image_size`` / ``pool`` default to the values saved by :meth:`save_pretrained` if present,
        else 224 / 1.
        """
        tf = _transformers()
        try:
            hf_config = tf.AutoConfig.from_pretrained(str(name_or_path), local_files_only=local_files_only)
            _, model_cls = _backbone_classes(hf_config.model_type)
            backbone = model_cls.from_pretrained(str(name_or_path), local_files_only=local_files_only)
        except OSError as e:
            raise FileNotFoundError(
                f"Could not load DINOv2 weights from '{name_or_path}' without downloading ({e}). "
                "Download once where internet is available, e.g. `huggingface-cli download "
                "facebook/dinov2-small --local-dir DIR`, copy DIR here and pass its path."
            ) from e
        saved: dict[str, Any] = {}
        sidecar = Path(name_or_path) / SIDECAR
        if sidecar.is_file():
            saved = json.loads(sidecar.read_text())
        config = DinoEncoderConfig(
            image_size=image_size if image_size is not None else saved.get("image_size", 224),
            pool=pool if pool is not None else saved.get("pool", 1),
            mean=tuple(saved.get("mean", IMAGENET_MEAN)),
            std=tuple(saved.get("std", IMAGENET_STD)),
        )
        return cls(backbone, config)

    def save_pretrained(self, directory: str | os.PathLike) -> Path:
        """HF-format directory (config.json + safetensors) plus our input settings in a sidecar JSON."""
        directory = Path(directory)
        self.backbone.save_pretrained(str(directory))
        settings = {k: v for k, v in dataclasses.asdict(self.config).items() if k != "backbone"}
        atomic_write_json(directory / SIDECAR, settings)
        return directory

    def save(self, directory: str | os.PathLike, data_fingerprint: str | None = None) -> Path:
        """dynaguide artifact (typed config incl. the backbone config + weights); see :func:`load_encoder`."""
        return save_artifact(
            directory, artifact_kind(self.name), self.config, self.backbone.state_dict(), data_fingerprint
        )

    @classmethod
    def load(cls, directory: str | os.PathLike) -> "DinoEncoder":
        config, state, _ = load_artifact(directory, artifact_kind(cls.name), DinoEncoderConfig)
        encoder = cls.from_config(
            config.backbone, image_size=config.image_size, pool=config.pool, seed=None, mean=config.mean, std=config.std
        )
        load_weights(encoder.backbone, state, directory)
        return encoder

    # ------------------------------------------------------------------------------------ forward
    @property
    def latent_shape(self) -> tuple[int, int]:
        side = self.grid // self.config.pool
        return (side * side, int(self.backbone.config.hidden_size))

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        x = resize_images(images, self.config.image_size)  # (B, 3, S, S)
        x = (x - self.mean) / self.std  # ImageNet normalisation, as in DINOv2 training
        # last_hidden_state = layernorm(encoder(x)): the hub's x_norm_* tokens.
        hidden = self.backbone(pixel_values=x).last_hidden_state  # (B, prefix + g*g, D)
        patches = hidden[:, self.num_prefix_tokens :]  # (B, g*g, D), row-major over the patch grid
        if self.config.pool > 1:
            b, _, d = patches.shape
            grid = patches.transpose(1, 2).reshape(b, d, self.grid, self.grid)  # (B, D, g, g)
            grid = F.avg_pool2d(grid, self.config.pool)  # (B, D, g/pool, g/pool)
            patches = grid.flatten(2).transpose(1, 2)  # (B, (g/pool)², D)
        return patches
