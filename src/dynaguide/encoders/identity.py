"""Identity encoder for low-dimensional state: ``(B, D)`` -> one token ``(B, 1, D)``.

Lets the dynamics model and guidance run on privileged state (e.g. object positions of the 2-D toy
environment) with exactly the same code path as image latents; useful to separate "does steering
work" from "is the visual latent good enough".
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dynaguide.artifact import load_artifact, save_artifact
from dynaguide.encoders.base import FrozenEncoder, artifact_kind


@dataclass
class IdentityConfig:
    dim: int  # state dimension D; every input must be (B, D)


class IdentityEncoder(FrozenEncoder):
    name = "identity"

    def __init__(self, dim: int):
        super().__init__()
        if not isinstance(dim, int) or isinstance(dim, bool) or dim <= 0:
            raise ValueError(f"IdentityEncoder dim must be a positive int (the state size), got {dim!r}.")
        self.config = IdentityConfig(dim=dim)
        self.freeze()

    @property
    def latent_shape(self) -> tuple[int, int]:
        return (1, self.config.dim)

    def prepare(self, x: Any) -> torch.Tensor:
        if isinstance(x, np.ndarray):
            if not np.issubdtype(x.dtype, np.number):
                raise ValueError(f"state must be numeric, got a numpy array of dtype {x.dtype}.")
            x = torch.from_numpy(np.ascontiguousarray(x))
        elif not isinstance(x, torch.Tensor):
            raise TypeError(f"state must be a numpy array or torch tensor (B, D), got {type(x).__name__}.")
        if x.ndim != 2 or x.shape[1] != self.config.dim:
            hint = " A single state needs a batch axis: pass x[None]." if x.ndim == 1 else ""
            raise ValueError(
                f"IdentityEncoder expects state of shape (B, {self.config.dim}), got {tuple(x.shape)}.{hint}"
            )
        x = x.to(torch.float32)
        with torch.no_grad():
            if not bool(torch.isfinite(x).all()):
                raise ValueError("state contains NaN or inf; fix the producer of these states.")
        return x

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        return x[:, None, :]  # (B, D) -> (B, 1, D)

    def save(self, directory: str | os.PathLike, data_fingerprint: str | None = None) -> Path:
        return save_artifact(directory, artifact_kind(self.name), self.config, {}, data_fingerprint)

    @classmethod
    def load(cls, directory: str | os.PathLike) -> "IdentityEncoder":
        config, _, _ = load_artifact(directory, artifact_kind(cls.name), IdentityConfig)
        return cls(dim=int(config.dim))
