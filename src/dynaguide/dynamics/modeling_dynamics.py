"""The latent dynamics model of DynaGuide (Eq. 1): observation tokens + action chunk -> future latent.

Two architectures (see ``DynamicsConfig.architecture``) behind one interface used by the guide:

    context = model.encode_context(tokens, proprio)   # once per observation, no action involved
    latent  = model.predict(context, actions)         # per guidance call, differentiable in actions

``model(tokens, proprio, actions)`` is the two in a row (training).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from .configuration_dynamics import DynamicsConfig


@dataclass
class DynamicsContext:
    """The observation-only part of the computation, reused by every gradient call of a chunk."""

    tokens: torch.Tensor  # (B, N, D_enc) encoder tokens of o_t (for the residual prediction)
    hidden: torch.Tensor  # "full": (B, N + P, d) embedded tokens; "cached": (B, N, d) encoded image tokens
    queries: torch.Tensor | None = None  # "cached": the first decoder block's projected queries (B, heads, N, d/heads)


class LatentDynamicsModel(nn.Module):
    def __init__(self, config: DynamicsConfig) -> None:
        super().__init__()
        self.config = c = config
        self.token_in = nn.Linear(c.token_dim, c.d_model)
        n_obs = c.num_tokens + (1 if c.proprio_dim else 0)
        self.obs_pos = nn.Parameter(torch.zeros(1, n_obs, c.d_model))
        self.proprio_in = nn.Linear(c.proprio_dim, c.d_model) if c.proprio_dim else None
        layer = lambda: nn.TransformerEncoderLayer(
            c.d_model,
            c.num_heads,
            c.mlp_ratio * c.d_model,
            c.dropout,
            activation="gelu",
            batch_first=True,
            norm_first=True,
        )
        self.blocks = nn.TransformerEncoder(layer(), c.num_layers, enable_nested_tensor=False)
        if c.architecture == "full":
            # paper: each action step embedded, concatenated into ONE action token
            self.action_in = nn.Sequential(
                nn.Linear(c.horizon * c.action_dim, c.d_model), nn.GELU(), nn.Linear(c.d_model, c.d_model)
            )
            self.action_pos = nn.Parameter(torch.zeros(1, 1, c.d_model))
            width = c.d_model
        else:
            width = c.decoder_width
            # a narrow decoder: the cached tokens are projected to its width once per observation
            self.decoder_in = nn.Linear(c.d_model, width) if width != c.d_model else None
            self.action_in = nn.Sequential(nn.Linear(c.action_dim, width), nn.GELU(), nn.Linear(width, width))
            self.action_pos = nn.Parameter(torch.zeros(1, c.horizon, width))
            self.decoder = nn.ModuleList(CrossBlock(c) for _ in range(c.num_decoder_layers))
        self.norm_out = nn.LayerNorm(width)
        self.token_out = nn.Linear(width, c.token_dim)
        nn.init.normal_(self.obs_pos, std=0.02)
        nn.init.normal_(self.action_pos, std=0.02)
        if c.residual:  # start as the identity map ẑ = z_t
            nn.init.zeros_(self.token_out.weight)
            nn.init.zeros_(self.token_out.bias)

    def encode_context(self, tokens: torch.Tensor, proprio: torch.Tensor | None = None) -> DynamicsContext:
        c = self.config
        if tokens.ndim != 3 or tuple(tokens.shape[1:]) != (c.num_tokens, c.token_dim):
            raise ValueError(
                f"observation tokens must be (B, {c.num_tokens}, {c.token_dim}) from the encoder the model "
                f"was trained with; got {tuple(tokens.shape)}."
            )
        if not bool(torch.isfinite(tokens).all()):
            raise ValueError("observation tokens contain NaN or inf: check the images and the encoder.")
        h = self.token_in(tokens)  # (B, N, d)
        if self.proprio_in is not None:
            if proprio is None or proprio.shape[-1] != c.proprio_dim:
                raise ValueError(
                    f"this dynamics model needs a proprio vector of size {c.proprio_dim}; got "
                    f"{None if proprio is None else tuple(proprio.shape)}."
                )
            if proprio.ndim != 2 or proprio.shape[0] != tokens.shape[0]:
                raise ValueError(
                    f"proprio must be (B, {c.proprio_dim}) for {tokens.shape[0]} observations; "
                    f"got {tuple(proprio.shape)}."
                )
            if not bool(torch.isfinite(proprio).all()):
                raise ValueError("proprio contains NaN or inf; the context would be NaN: fix the state producer.")
            h = torch.cat([h, self.proprio_in(proprio)[:, None]], dim=1)  # (B, N+1, d)
        h = h + self.obs_pos
        if c.architecture == "full":
            return DynamicsContext(tokens=tokens, hidden=h)
        # the expensive, action-free part, once per observation. The decoder's queries never attend to
        # each other, so the proprio row (which the output drops) leaves here, and the first block's
        # query projection (no action in it) is computed once instead of at every guidance call.
        h = self.blocks(h)[:, : c.num_tokens]
        if self.decoder_in is not None:
            h = self.decoder_in(h)
        return DynamicsContext(tokens=tokens, hidden=h, queries=self.decoder[0].project_queries(h))

    def predict(self, context: DynamicsContext, actions: torch.Tensor) -> torch.Tensor:
        """Predicted latent of the target frame, (B, N, D_enc), for chunks ``actions`` (B, H, A)."""
        c = self.config
        if actions.ndim != 3 or tuple(actions.shape[1:]) != (c.horizon, c.action_dim):
            raise ValueError(
                f"action chunks must be (B, {c.horizon}, {c.action_dim}) — the horizon and action dimension "
                f"the dynamics model was trained on; got {tuple(actions.shape)}."
            )
        hidden = _expand_batch(context.hidden, actions.shape[0])
        if c.architecture == "full":
            a = self.action_in(actions.flatten(1))[:, None] + self.action_pos  # (B, 1, d)
            h = self.blocks(torch.cat([hidden, a], dim=1))[:, : c.num_tokens]
        else:
            a = self.action_in(actions) + self.action_pos  # (B, H, d)
            h, queries = hidden, context.queries
            queries = None if queries is None else _expand_batch(queries, actions.shape[0])
            for i, block in enumerate(self.decoder):
                h = block(h, a, queries if i == 0 else None)
            h = h[:, : c.num_tokens]
        delta = self.token_out(self.norm_out(h))  # (B, N, D_enc)
        return _expand_batch(context.tokens, actions.shape[0]) + delta if c.residual else delta

    def forward(self, tokens: torch.Tensor, proprio: torch.Tensor | None, actions: torch.Tensor) -> torch.Tensor:
        return self.predict(self.encode_context(tokens, proprio), actions)


class CrossAttention(nn.Module):
    """Multi-head attention of queries over keys/values, with ``nn.MultiheadAttention``'s parameter layout.

    It runs K·M times per chunk at small sizes, where ``nn.MultiheadAttention``'s per-call checks cost
    as much as the arithmetic; this is the same computation in four kernels, split so that queries
    without an action in them are projected once per observation (:meth:`project_queries`).
    """

    def __init__(self, d_model: int, num_heads: int, dropout: float = 0.0) -> None:
        super().__init__()
        self.num_heads, self.dropout = num_heads, dropout
        self.in_proj_weight = nn.Parameter(torch.empty(3 * d_model, d_model))
        self.in_proj_bias = nn.Parameter(torch.zeros(3 * d_model))
        self.out_proj = nn.Linear(d_model, d_model)
        nn.init.xavier_uniform_(self.in_proj_weight)
        nn.init.zeros_(self.out_proj.bias)

    def project_queries(self, q: torch.Tensor) -> torch.Tensor:
        """(B, Nq, d) -> per-head queries (B, h, Nq, d/h)."""
        b, nq, d = q.shape
        q = F.linear(q, self.in_proj_weight[:d], self.in_proj_bias[:d])
        return q.view(b, nq, self.num_heads, d // self.num_heads).transpose(1, 2)

    def forward(self, queries: torch.Tensor, kv: torch.Tensor) -> torch.Tensor:
        """Projected ``queries`` (B, h, Nq, d/h) over ``kv`` (B, Nk, d) -> (B, Nq, d)."""
        b, h, nq, dh = queries.shape
        d = h * dh
        kv = F.linear(kv, self.in_proj_weight[d:], self.in_proj_bias[d:])
        k, v = kv.view(b, -1, 2, h, dh).permute(2, 0, 3, 1, 4)  # (B, h, Nk, d/h) each
        o = F.scaled_dot_product_attention(queries, k, v, dropout_p=self.dropout if self.training else 0.0)
        return self.out_proj(o.transpose(1, 2).reshape(b, nq, d))


class CrossBlock(nn.Module):
    """Observation tokens attend to the action tokens, then an MLP (pre-norm residual block)."""

    def __init__(self, c: DynamicsConfig) -> None:
        super().__init__()
        d = c.decoder_width
        self.norm_q, self.norm_kv, self.norm_mlp = nn.LayerNorm(d), nn.LayerNorm(d), nn.LayerNorm(d)
        self.attn = CrossAttention(d, c.num_heads, c.dropout)
        self.mlp = nn.Sequential(
            nn.Linear(d, c.decoder_mlp_ratio * d), nn.GELU(), nn.Linear(c.decoder_mlp_ratio * d, d)
        )

    def project_queries(self, q: torch.Tensor) -> torch.Tensor:
        """The part of :meth:`forward` with no action in it: the normalised, projected queries."""
        return self.attn.project_queries(self.norm_q(q))

    def forward(self, q: torch.Tensor, kv: torch.Tensor, queries: torch.Tensor | None = None) -> torch.Tensor:
        """``queries``: ``project_queries(q)``, when the caller computed it once already."""
        queries = self.project_queries(q) if queries is None else queries
        q = q + self.attn(queries, self.norm_kv(kv))
        return q + self.mlp(self.norm_mlp(q))


def _expand_batch(x: torch.Tensor, batch: int) -> torch.Tensor:
    """Context computed for one observation may serve a batch of chunks (e.g. ranking N samples)."""
    if x.shape[0] == batch:
        return x
    if x.shape[0] == 1:
        return x.expand(batch, *x.shape[1:])
    raise ValueError(f"context for {x.shape[0]} observations cannot serve {batch} action chunks.")
