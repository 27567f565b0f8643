"""A frozen encoder φ and a latent dynamics model h, packaged as the guide uses them.

    context = model.encode_context(images, proprio)   # φ(o_t) and the action-free part of h, once per chunk
    latent  = model.predict(context, actions)         # h(·, a^k), differentiable in a^k
    goals   = model.embed_goals(goal_images)          # φ(g): the paper embeds conditions with the encoder

Saved as a directory holding ``model/`` (the dynamics artifact) and ``encoder/`` (the encoder artifact).
It is also a Hugging Face Hub model (``huggingface_hub.ModelHubMixin``): ``save_pretrained`` adds the
root ``config.json`` and a model card, ``from_pretrained`` takes a directory or a Hub repo id (the
local cache first), ``push_to_hub`` uploads what ``save_pretrained`` writes; see :mod:`.hub`.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch
import torch.nn as nn
from huggingface_hub import ModelHubMixin

from ..artifact import load_module, save_artifact
from . import hub
from .configuration_dynamics import DynamicsConfig
from .modeling_dynamics import DynamicsContext, LatentDynamicsModel


class EncodedDynamics(nn.Module, ModelHubMixin, library_name="dynaguide", tags=list(hub.CARD_TAGS)):
    """Args:
    encoder: the frozen encoder the model was trained on (its latent shape must match).
    model: the latent dynamics model.
    info: what training recorded (the artifact's ``extra``: dataset, action space, diagnostics).
    data_fingerprint: the training data's fingerprint, kept when the model is saved again.
    """

    def __init__(
        self,
        encoder: nn.Module,
        model: LatentDynamicsModel,
        info: dict[str, Any] | None = None,
        data_fingerprint: str | None = None,
    ) -> None:
        super().__init__()
        if tuple(encoder.latent_shape) != (model.config.num_tokens, model.config.token_dim):
            raise ValueError(
                f"encoder latents are {tuple(encoder.latent_shape)} but the dynamics model was trained on "
                f"({model.config.num_tokens}, {model.config.token_dim}): load the encoder it was trained with."
            )
        self.encoder, self.model = encoder, model.eval().requires_grad_(False)
        self.info = dict(info or {})
        self.data_fingerprint = data_fingerprint

    @property
    def action_space(self) -> str | None:
        """``"normalized"`` (the policy's normalised actions) for models from train-dynamics; None if not recorded."""
        return self.info.get("action_space")

    @torch.no_grad()
    def encode_context(self, images: Any, proprio: Any = None) -> DynamicsContext:
        tokens = self.encoder(images)
        proprio = None if proprio is None else torch.as_tensor(proprio, dtype=torch.float32, device=tokens.device)
        return self.model.encode_context(tokens, proprio)

    def predict(self, context: DynamicsContext, actions: torch.Tensor) -> torch.Tensor:
        return self.model.predict(context, actions)

    @torch.no_grad()
    def embed_goals(self, images: Any) -> torch.Tensor:
        return self.encoder(images)

    def save(self, directory: str | os.PathLike, data_fingerprint: str | None = None) -> Path:
        directory = Path(directory)
        fingerprint = data_fingerprint if data_fingerprint is not None else self.data_fingerprint
        save_artifact(
            directory / "model", "dynamics", self.model.config, self.model.state_dict(), fingerprint, self.info or None
        )
        self.encoder.save(directory / "encoder")
        return directory

    # ---- huggingface_hub.ModelHubMixin ------------------------------------------------------------

    def _save_pretrained(self, save_directory: Path) -> None:
        """model/ + encoder/ + the root config.json + README.md (unless someone else's README is there)."""
        save_directory = Path(save_directory)
        self.save(save_directory)
        hub.write_descriptor(save_directory)
        hub.write_card(
            save_directory,
            {**self.info, "data_fingerprint": self.data_fingerprint},
            _config_dict(self.model.config),
            _encoder_summary(self.encoder),
        )

    @classmethod
    def _from_pretrained(
        cls,
        *,
        model_id: str,
        revision: str | None,
        cache_dir: str | Path | None,
        force_download: bool,
        local_files_only: bool,
        token: str | bool | None,
        **model_kwargs: Any,
    ) -> "EncodedDynamics":
        directory = hub.resolve_pretrained(
            model_id,
            revision=revision,
            cache_dir=cache_dir,
            local_files_only=local_files_only or None,
            token=token,
            force_download=force_download,
        )
        return load_dynamics(directory, encoder=model_kwargs.get("encoder"))

    @classmethod
    def from_pretrained(
        cls,
        pretrained_model_name_or_path: str | Path,
        *,
        force_download: bool = False,
        token: str | bool | None = None,
        cache_dir: str | Path | None = None,
        local_files_only: bool = False,
        revision: str | None = None,
        **model_kwargs: Any,
    ) -> "EncodedDynamics":
        """A directory (save_pretrained / train-dynamics output) or a Hub repo id, the local cache first.

        Unlike the mixin's default, the root config.json is not fetched separately (it holds no
        constructor arguments): the whole snapshot is resolved once, then loaded.
        """
        return cls._from_pretrained(
            model_id=str(pretrained_model_name_or_path),
            revision=revision,
            cache_dir=cache_dir,
            force_download=force_download,
            local_files_only=local_files_only,
            token=token,
            **model_kwargs,
        )


def load_dynamics_model(directory: str | os.PathLike) -> LatentDynamicsModel:
    return _load_model(directory)[0]


def _load_model(directory: str | os.PathLike) -> tuple[LatentDynamicsModel, dict[str, Any]]:
    return load_module(directory, "dynamics", LatentDynamicsModel, DynamicsConfig)


def load_dynamics(directory: str | os.PathLike, encoder: nn.Module | None = None) -> EncodedDynamics:
    """Load ``<directory>/model`` and ``<directory>/encoder`` (or pass the ``encoder`` explicitly).

    ``directory`` may also be a Hub repo id (``"user/repo"``): a repo in the local Hugging Face cache is
    used as is, otherwise it is downloaded (see :func:`dynaguide.dynamics.hub.resolve_pretrained`).
    """
    from ..encoders import load_encoder

    directory = hub.resolve_pretrained(directory)
    descriptor = hub.read_descriptor(directory)
    model, meta = _load_model(directory / descriptor.get("model", "model"))
    return EncodedDynamics(
        encoder if encoder is not None else load_encoder(directory / descriptor.get("encoder", "encoder")),
        model,
        meta.get("extra") or {},
        meta.get("data_fingerprint"),
    )


def _config_dict(config: DynamicsConfig) -> dict[str, Any]:
    import dataclasses

    return dataclasses.asdict(config)


def _encoder_summary(encoder: nn.Module) -> dict[str, Any]:
    return {
        "kind": getattr(encoder, "name", None) or type(encoder).__name__,
        "latent_shape": list(getattr(encoder, "latent_shape", ())),
    }
