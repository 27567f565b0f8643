"""The frozen-encoder interface φ (docs/method.md); the encoders by name are in ``registry.py``.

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
back with ``registry.load_encoder``, which also accepts a HuggingFace DINOv2 directory.
"""

from __future__ import annotations

import abc
import os
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch
from torch import nn
from tqdm.auto import tqdm

from dynaguide.encoders.images import to_accelerator, to_model_images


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
        device = self.device
        x = self.prepare(to_accelerator(x, device))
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
    def history_features(self, images: np.ndarray | torch.Tensor) -> np.ndarray:
        """An observation history of frames ``(B, T, H, W, 3)`` -> float32 ``(B, T, num_tokens·dim)``.

        What a policy trained on cached features sees per frame: φ of each frame, flattened, under no_grad.
        """
        tokens = self(images.reshape(-1, *images.shape[2:]))
        return tokens.reshape(images.shape[0], images.shape[1], -1).float().cpu().numpy()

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
