"""A frozen encoder φ and a latent dynamics model h, packaged as the guide uses them.

    context = model.encode_context(images, proprio)   # φ(o_t) and the action-free part of h, once per chunk
    latent  = model.predict(context, actions)         # h(·, a^k), differentiable in a^k
    goals   = model.embed_goals(goal_images)          # φ(g): the paper embeds conditions with the encoder

Saved as a directory holding ``model/`` (the dynamics artifact) and ``encoder/`` (the encoder artifact).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch
import torch.nn as nn

from ..artifact import load_artifact, load_weights, save_artifact
from .configuration_dynamics import DynamicsConfig
from .modeling_dynamics import DynamicsContext, LatentDynamicsModel


class EncodedDynamics(nn.Module):
    def __init__(self, encoder: nn.Module, model: LatentDynamicsModel) -> None:
        super().__init__()
        if tuple(encoder.latent_shape) != (model.config.num_tokens, model.config.token_dim):
            raise ValueError(
                f"encoder latents are {tuple(encoder.latent_shape)} but the dynamics model was trained on "
                f"({model.config.num_tokens}, {model.config.token_dim}): load the encoder it was trained with."
            )
        self.encoder, self.model = encoder, model.eval().requires_grad_(False)

    @torch.no_grad()
    def encode_context(self, images: Any, proprio: Any = None) -> DynamicsContext:
        proprio = None if proprio is None else torch.as_tensor(proprio, dtype=torch.float32)
        return self.model.encode_context(self.encoder(images), proprio)

    def predict(self, context: DynamicsContext, actions: torch.Tensor) -> torch.Tensor:
        return self.model.predict(context, actions)

    @torch.no_grad()
    def embed_goals(self, images: Any) -> torch.Tensor:
        return self.encoder(images)

    def save(self, directory: str | os.PathLike, data_fingerprint: str | None = None) -> Path:
        directory = Path(directory)
        save_artifact(directory / "model", "dynamics", self.model.config, self.model.state_dict(), data_fingerprint)
        self.encoder.save(directory / "encoder")
        return directory


def load_dynamics_model(directory: str | os.PathLike) -> LatentDynamicsModel:
    config, state, _ = load_artifact(directory, "dynamics", DynamicsConfig)
    model = LatentDynamicsModel(config)
    load_weights(model, state, directory)
    return model.eval()


def load_dynamics(directory: str | os.PathLike, encoder: nn.Module | None = None) -> EncodedDynamics:
    """Load ``<directory>/model`` and ``<directory>/encoder`` (or pass the ``encoder`` explicitly)."""
    from ..encoders.base import load_encoder

    directory = Path(directory)
    return EncodedDynamics(encoder if encoder is not None else load_encoder(directory / "encoder"),
                           load_dynamics_model(directory / "model"))
