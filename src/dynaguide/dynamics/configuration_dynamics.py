"""Configuration of the latent dynamics model h(φ(o_t), proprio_t, a_{t:t+H}) -> ẑ (Eq. 1)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass
class DynamicsConfig:
    """Shape and architecture of the latent dynamics model.

    Args:
        architecture: ``"full"`` — the paper's: observation tokens + proprio token + one action
            token through a single transformer encoder; every guidance call re-runs all of it.
            ``"cached"`` — observation tokens (+ proprio) go through an encoder once per
            observation; each guidance call only embeds the chunk and runs light decoder blocks in
            which the cached observation tokens cross-attend to per-step action tokens.
        num_tokens / token_dim: the frozen encoder's latent, (N, D) per image (the guidance space).
        proprio_dim: size of the proprioceptive vector (0: none).
        action_dim / horizon: the action chunk the model is queried with, (H, A), in the policy's
            normalised action space.
        d_model / num_heads / num_layers: transformer width, heads and depth (paper: 384 / 8 / 6;
            that size is too slow to train on a laptop CPU, keep it for GPUs).
        num_decoder_layers / decoder_mlp_ratio: ``"cached"`` only: the blocks run per guidance call,
            light by default (1 block, MLP 2× wide) since they run K·M times per chunk.
        decoder_d_model: ``"cached"`` only: the width of those blocks (None: ``d_model``). The cached
            observation tokens are projected down to it once per observation, so a narrow decoder cuts
            the arithmetic of every guidance call (≈ width² per token) and leaves the encoder as it is.
        residual: predict ẑ = z_t + Δ (most of the scene does not move in one behaviour).
        target: what the model predicts: ``"segment_end"`` (last frame of the behaviour segment,
            paper on CALVIN) or an int H (the frame H steps ahead, paper on the real robot).
    """

    architecture: Literal["full", "cached"] = "cached"
    num_tokens: int = 64
    token_dim: int = 8
    proprio_dim: int = 0
    action_dim: int = 2
    horizon: int = 16
    d_model: int = 128
    num_heads: int = 4
    num_layers: int = 4
    num_decoder_layers: int = 1
    decoder_mlp_ratio: int = 2
    decoder_d_model: int | None = None
    mlp_ratio: int = 4
    dropout: float = 0.0
    residual: bool = True
    target: str | int = "segment_end"

    def __post_init__(self) -> None:
        if self.architecture not in ("full", "cached"):
            raise ValueError(f"architecture must be 'full' or 'cached', got {self.architecture!r}.")
        if self.d_model % self.num_heads:
            raise ValueError(f"d_model={self.d_model} must be divisible by num_heads={self.num_heads}.")
        if self.decoder_d_model is not None:
            if self.architecture != "cached":
                raise ValueError("decoder_d_model applies to the 'cached' architecture only; leave it None for 'full'.")
            if self.decoder_d_model < 1 or self.decoder_d_model % self.num_heads:
                raise ValueError(
                    f"decoder_d_model={self.decoder_d_model} must be positive and divisible by "
                    f"num_heads={self.num_heads}."
                )
        if min(self.num_tokens, self.token_dim, self.action_dim, self.horizon) < 1:
            raise ValueError("num_tokens, token_dim, action_dim and horizon must be positive.")
        if not (self.target == "segment_end" or (isinstance(self.target, int) and self.target > 0)):
            raise ValueError(f"target must be 'segment_end' or a positive number of steps, got {self.target!r}.")

    @property
    def decoder_width(self) -> int:
        """The width the ``"cached"`` decoder blocks run at."""
        return self.decoder_d_model or self.d_model
