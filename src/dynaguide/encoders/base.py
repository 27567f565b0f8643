"""The frozen-encoder interface φ (docs/method.md) and the factory that builds encoders by name.

A frozen encoder maps an observation to a grid of latent tokens ``(B, N, D)``. The dynamics model
predicts such a grid and the guidance metric (Eq. 2) compares grids, so every encoder, whether
DINOv2 patch tokens, a small convolutional autoencoder or plain low-dimensional state, exposes the
same four things:

* ``latent_shape`` -> ``(num_tokens, dim)``;
* ``forward(x)`` -> tokens ``(B, N, D)``; images go through :func:`to_model_images`, so uint8 HWC
  store frames and float CHW model images are both accepted;
* it is always in eval mode and its weights never require grad (gradients still flow to the
  *input*, which is what guidance through a decoder or a pixel objective would need);
* ``encode_numpy(batch, batch_size)`` to precompute features of a whole dataset with a progress bar.

Encoders are saved as artifacts (``dynaguide.artifact``) of kind ``"encoder/<name>"`` and loaded
back with :func:`load_encoder`, which also accepts a HuggingFace DINOv2 directory.
"""

from __future__ import annotations

import abc
import json
import os
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from dynaguide.encoders.images import to_model_images

ENCODER_NAMES = ("dino", "autoencoder", "identity")


def artifact_kind(name: str) -> str:
    """Artifact ``kind`` string under which encoder ``name`` is saved."""
    return f"encoder/{name}"


class FrozenEncoder(nn.Module, abc.ABC):
    """Base class: a frozen map from observations to latent tokens ``(B, N, D)``.

    Subclasses implement :meth:`encode` (on already validated model-layout input), ``latent_shape``
    and :meth:`save`, and call :meth:`freeze` at the end of ``__init__``. Override :meth:`prepare`
    when the input is not an image (see ``IdentityEncoder``).
    """

    name: ClassVar[str] = ""

    @property
    @abc.abstractmethod
    def latent_shape(self) -> tuple[int, int]:
        """``(num_tokens, dim)`` of one encoded observation."""

    @abc.abstractmethod
    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """Tokens ``(B, N, D)`` of validated input ``x`` (for images: float32 (B, 3, H, W) in [0, 1])."""

    @abc.abstractmethod
    def save(self, directory: str | os.PathLike, data_fingerprint: str | None = None) -> Path:
        """Write this encoder as an artifact directory readable by :func:`load_encoder`."""

    def prepare(self, x: Any) -> torch.Tensor:
        """Validate and convert raw input to the layout :meth:`encode` expects."""
        return to_model_images(x)

    def forward(self, x: Any) -> torch.Tensor:
        x = self.prepare(x)
        device = self.device
        if device is not None:
            x = x.to(device)
        return self.encode(x)

    @property
    def device(self) -> torch.device | None:
        """Device of the weights (None for weight-free encoders: they follow their input)."""
        for t in self.parameters():
            return t.device
        for t in self.buffers():
            return t.device
        return None

    @property
    def num_tokens(self) -> int:
        return self.latent_shape[0]

    @property
    def dim(self) -> int:
        return self.latent_shape[1]

    def freeze(self) -> "FrozenEncoder":
        """Eval mode and ``requires_grad=False`` on every weight."""
        for p in self.parameters():
            p.requires_grad_(False)
        return super().train(False)

    def train(self, mode: bool = True) -> "FrozenEncoder":
        # A frozen encoder has no training mode: dropout / drop-path must never switch on because an
        # outer model called .train() on its children.
        return super().train(False)

    @torch.no_grad()
    def encode_numpy(
        self,
        batch: np.ndarray | torch.Tensor,
        batch_size: int = 64,
        progress: bool = True,
        desc: str | None = None,
    ) -> np.ndarray:
        """Encode a whole array (e.g. uint8 ``(N, H, W, 3)`` frames) -> float32 ``(N, num_tokens, dim)``.

        Works in chunks of ``batch_size`` under ``no_grad`` with a tqdm bar; slices of an h5py dataset
        work too (anything sliceable with ``len``).
        """
        if not isinstance(batch_size, int) or batch_size <= 0:
            raise ValueError(f"batch_size must be a positive int, got {batch_size!r}.")
        n = len(batch)
        out = np.empty((n, *self.latent_shape), dtype=np.float32)
        with tqdm(total=n, disable=not progress, desc=desc or f"encode ({self.name})", unit="obs") as bar:
            for start in range(0, n, batch_size):
                chunk = batch[start : start + batch_size]
                out[start : start + len(chunk)] = self(chunk).float().cpu().numpy()
                bar.update(len(chunk))
        return out


def build_encoder(name: str, **kwargs: Any) -> FrozenEncoder:
    """Build an encoder by name.

    * ``"dino"``: ``pretrained=<local dir or cached hub id>`` loads weights (offline); otherwise
      ``config=<Dinov2Config or dict>`` builds random weights. Other kwargs: ``image_size``, ``pool``.
    * ``"autoencoder"``: an untrained autoencoder from ``AutoencoderConfig`` fields (or ``config=``);
      train one with ``train_autoencoder`` / ``dynaguide train-encoder``.
    * ``"identity"``: ``dim=<state dimension>``.
    """
    if name == "dino":
        from dynaguide.encoders.dino import DinoEncoder

        pretrained = kwargs.pop("pretrained", None)
        if pretrained is not None:
            return DinoEncoder.from_pretrained(pretrained, **kwargs)
        config = kwargs.pop("config", None)
        if config is None:
            raise ValueError(
                "build_encoder('dino') needs pretrained=<local DINOv2 directory> for real weights, "
                "or config=<Dinov2Config/dict> for random weights (tests)."
            )
        return DinoEncoder.from_config(config, **kwargs)
    if name == "autoencoder":
        from dynaguide.encoders.autoencoder import AutoencoderConfig, AutoencoderEncoder

        config = kwargs.pop("config", None)
        seed = kwargs.pop("seed", 0)
        if config is None:
            config = AutoencoderConfig(**kwargs)
        elif kwargs:
            raise ValueError(f"pass either config= or AutoencoderConfig fields, not both (got {sorted(kwargs)}).")
        return AutoencoderEncoder.from_config(config, seed=seed)
    if name == "identity":
        from dynaguide.encoders.identity import IdentityEncoder

        return IdentityEncoder(**kwargs)
    raise ValueError(f"Unknown encoder '{name}'; choose one of {list(ENCODER_NAMES)}.")


def load_encoder(path: str | os.PathLike) -> FrozenEncoder:
    """Load an encoder saved with ``encoder.save(path)`` (any kind), or a HuggingFace DINOv2 directory."""
    from dynaguide.artifact import WEIGHTS, read_meta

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
        from dynaguide.encoders.dino import DinoEncoder

        return DinoEncoder.from_pretrained(path)
    encoder_kinds = [artifact_kind(n) for n in ENCODER_NAMES]
    kind = hf.get("kind") if isinstance(hf, dict) else None
    if kind is None or kind in encoder_kinds:  # otherwise say "not an encoder" even if the weights are missing
        kind = read_meta(path).get("kind")  # a dynaguide artifact (the weights' header is authoritative)
    if kind == artifact_kind("dino"):
        from dynaguide.encoders.dino import DinoEncoder

        return DinoEncoder.load(path)
    if kind == artifact_kind("autoencoder"):
        from dynaguide.encoders.autoencoder import AutoencoderEncoder

        return AutoencoderEncoder.load(path)
    if kind == artifact_kind("identity"):
        from dynaguide.encoders.identity import IdentityEncoder

        return IdentityEncoder.load(path)
    raise ValueError(
        f"'{path}' holds a '{kind}' artifact, not an encoder (expected one of {encoder_kinds}): "
        "pass an encoder directory."
    )
