"""The reference diffusion policy: observation encoder + conditional 1-D UNet + DDIM, with min-max
normalisation stored inside the artifact. Sampling is the guided sampler with no guide.

    cond  = [CNN(image_k) for frames, keys] ⊕ [normalised low-dim obs]     (B, cond_dim)
            ⊕ [goal embedding, or the learned null embedding]             (only with config.goal_key)
    chunk = guided_sample(unet(·, t, cond), DDIM, noise, guide)            (B, H, A) in [−1, 1]
"""

from __future__ import annotations

from typing import Any

import torch
import torch.nn as nn
import torch.nn.functional as F
from diffusers import DDIMScheduler, DDPMScheduler

from ..encoders.images import to_accelerator, to_model_images
from ..guidance import SamplerConfig, guided_sample
from .configuration_policy import PolicyConfig
from .unet import ConditionalUnet1D


class SpatialSoftmax(nn.Module):
    """Feature map (B, C, H, W) -> expected (x, y) of each channel's softmax, (B, 2C) (Levine et al.)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        p = F.softmax(x.flatten(2), dim=-1).view(b, c, h, w)
        ys, xs = torch.linspace(-1, 1, h, device=x.device), torch.linspace(-1, 1, w, device=x.device)
        return torch.cat([(p.sum(2) * xs).sum(-1), (p.sum(3) * ys).sum(-1)], dim=1)


class ImageEncoder(nn.Module):
    """Small GroupNorm CNN (no BatchNorm: EMA and tiny batches) + spatial softmax + linear."""

    def __init__(self, channels: tuple[int, ...], out_dim: int, groups: int = 8) -> None:
        super().__init__()
        layers, cin = [], 3
        for cout in channels:
            layers += [
                nn.Conv2d(cin, cout, 3, 2, 1),
                nn.GroupNorm(min(groups, cout), cout),
                nn.Mish(),
                nn.Conv2d(cout, cout, 3, 1, 1),
                nn.GroupNorm(min(groups, cout), cout),
                nn.Mish(),
            ]
            cin = cout
        self.conv = nn.Sequential(*layers)
        self.pool = SpatialSoftmax()
        self.out = nn.Sequential(nn.Linear(2 * cin, out_dim), nn.LayerNorm(out_dim))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(self.pool(self.conv(x)))


class FeatureKeypoints(nn.Module):
    """Cached features (…, g·g·C) read as a g×g grid of C-channel tokens -> (…, out_dim): two 3×3
    convolutions, a spatial softmax (the expected x, y of each of K channels) and a linear map."""

    def __init__(self, channels: int, keypoints: int, out_dim: int, groups: int = 8) -> None:
        super().__init__()
        self.channels = channels
        self.conv = nn.Sequential(
            nn.Conv2d(channels, keypoints, 3, 1, 1),
            nn.GroupNorm(min(groups, keypoints), keypoints),
            nn.Mish(),
            nn.Conv2d(keypoints, keypoints, 3, 1, 1),
        )
        self.pool = SpatialSoftmax()
        self.out = nn.Linear(2 * keypoints, out_dim)

    def forward(self, v: torch.Tensor) -> torch.Tensor:
        lead, c = v.shape[:-1], self.channels
        side = round((v.shape[-1] // c) ** 0.5)
        # token-major (g·g, C) -> (C, g, g), the layout the autoencoder's latent had before flattening
        grid = v.reshape(-1, side * side, c).transpose(1, 2).reshape(-1, c, side, side)
        return self.out(self.pool(self.conv(grid))).reshape(*lead, -1)


class ReferencePolicy(nn.Module):
    def __init__(self, config: PolicyConfig) -> None:
        super().__init__()
        self.config = c = config
        self.image_encoders = nn.ModuleDict(
            {k.replace(".", "_"): ImageEncoder(c.image_channels, c.image_feature_dim, c.n_groups) for k in c.image_keys}
        )
        # cached frozen-encoder features: standardise, then a learned per-frame projection
        self.feature_projections = nn.ModuleDict(
            {
                k.replace(".", "_"): nn.Sequential(nn.Linear(d, c.image_feature_dim), nn.LayerNorm(c.image_feature_dim))
                for k, d in zip(c.feature_keys, c.feature_dims)
            }
        )
        if c.feature_keypoints:
            # opt-in: created only here, so a policy without it keeps its exact state-dict keys
            self.feature_keypoints = nn.ModuleDict(
                {
                    k.replace(".", "_"): FeatureKeypoints(
                        c.feature_channels, c.feature_keypoints, c.image_feature_dim, c.n_groups
                    )
                    for k in c.feature_keys
                }
            )
        self.unet = ConditionalUnet1D(
            c.action_dim, c.cond_dim, c.down_dims, c.kernel_size, c.n_groups, c.diffusion_step_embed_dim
        )
        # min-max statistics; set from the training data by `set_normalization`
        self.register_buffer("action_min", -torch.ones(c.action_dim))
        self.register_buffer("action_max", torch.ones(c.action_dim))
        lowdim = sum(c.lowdim_dims)
        self.register_buffer("lowdim_min", -torch.ones(lowdim))
        self.register_buffer("lowdim_max", torch.ones(lowdim))
        if c.feature_keys:
            # created only here (like the goal statistics), so a feature-free config keeps its exact state-dict keys
            self.register_buffer("feature_mean", torch.zeros(sum(c.feature_dims)))
            self.register_buffer("feature_std", torch.ones(sum(c.feature_dims)))
        if c.goal_key is not None:
            # opt-in (GC / CFG baselines): created only here, so a goal-free config keeps its exact state-dict keys
            self.goal_projection = nn.Sequential(
                nn.Linear(c.goal_dim, c.goal_embed_dim), nn.LayerNorm(c.goal_embed_dim)
            )
            # the "no goal" token of classifier-free guidance; learned from the dropped-goal samples
            self.goal_null = nn.Parameter(torch.zeros(c.goal_embed_dim))
            self.register_buffer("goal_mean", torch.zeros(c.goal_dim))
            self.register_buffer("goal_std", torch.ones(c.goal_dim))

    # ---- normalisation: [min, max] <-> [−1, 1] (differentiable, so guides can map through it)
    def set_normalization(
        self,
        actions: torch.Tensor,
        lowdim: torch.Tensor | None = None,
        features: torch.Tensor | None = None,
        goals: torch.Tensor | None = None,
    ) -> None:
        self.action_min.copy_(actions.reshape(-1, self.config.action_dim).amin(0))
        self.action_max.copy_(actions.reshape(-1, self.config.action_dim).amax(0))
        if lowdim is not None and lowdim.numel():
            self.lowdim_min.copy_(lowdim.reshape(-1, lowdim.shape[-1]).amin(0))
            self.lowdim_max.copy_(lowdim.reshape(-1, lowdim.shape[-1]).amax(0))
        if features is not None and features.numel():
            if not self.config.feature_keys:
                raise ValueError(
                    "feature statistics were given to a policy without feature_keys; set PolicyConfig.feature_keys."
                )
            _set_standardization(self.feature_mean, self.feature_std, features)
        if goals is not None and goals.numel():
            if self.config.goal_key is None:
                raise ValueError(
                    "goal statistics were given to a policy without goal conditioning; set PolicyConfig.goal_key."
                )
            _set_standardization(self.goal_mean, self.goal_std, goals)

    def normalize_actions(self, a: torch.Tensor) -> torch.Tensor:
        return 2 * (a - self.action_min) / (self.action_max - self.action_min).clamp_min(1e-6) - 1

    def unnormalize_actions(self, a: torch.Tensor) -> torch.Tensor:
        return (a + 1) / 2 * (self.action_max - self.action_min).clamp_min(1e-6) + self.action_min

    def make_scheduler(self) -> DDIMScheduler | DDPMScheduler:
        c = self.config
        cls = DDIMScheduler if c.scheduler == "ddim" else DDPMScheduler
        return cls(
            num_train_timesteps=c.num_train_timesteps,
            beta_schedule=c.beta_schedule,
            clip_sample=c.clip_sample,
            prediction_type=c.prediction_type,
        )

    # ---- conditioning
    def global_cond(self, obs: dict[str, Any], drop_goal: torch.Tensor | None = None) -> torch.Tensor:
        """obs[key]: (B, n_obs, H, W, 3) uint8 images or (B, n_obs, D) vectors -> (B, cond_dim).

        With goal conditioning, ``obs[config.goal_key]`` is the goal feature (B, goal_dim), or ``None``
        for the unconditional model (the null embedding); ``drop_goal`` (B,) bool drops it per sample.
        """
        cond = self.observation_cond(obs)
        key = self.config.goal_key
        if key is None:
            return cond
        if key not in obs:
            raise KeyError(
                f"this policy is goal-conditioned: the observation needs {key!r} (goal features "
                f"(B, {self.config.goal_dim})), or {key!r}: None for the unconditional policy; got {sorted(obs)}."
            )
        return torch.cat([cond, self.encode_goal(obs[key], cond.shape[0], drop_goal)], dim=-1)

    def encode_goal(self, goal: Any, batch: int, drop: torch.Tensor | None = None) -> torch.Tensor:
        """Goal features (B, goal_dim) -> embeddings (B, goal_embed_dim); ``None`` or dropped rows get the null embedding."""
        c = self.config
        if c.goal_key is None:
            raise ValueError(
                "this policy has no goal conditioning (PolicyConfig.goal_key is None); train one with goal_key set."
            )
        null = self.goal_null.expand(batch, -1)
        if goal is None:
            return null
        g = torch.as_tensor(goal, dtype=torch.float32, device=self.action_min.device)
        if g.shape != (batch, c.goal_dim):
            raise ValueError(
                f"goal features must be (B={batch}, goal_dim={c.goal_dim}) (one vector per sample, no "
                f"history axis); got {tuple(g.shape)}."
            )
        if not bool(torch.isfinite(g).all()):
            raise ValueError("goal features contain NaN or inf: re-encode the goal frames.")
        embedded = self.goal_projection((g - self.goal_mean) / self.goal_std)
        if drop is None:
            return embedded
        return torch.where(drop.to(embedded.device)[:, None], null, embedded)

    def observation_cond(self, obs: dict[str, Any]) -> torch.Tensor:
        """The observation part of the conditioning (everything but the goal), (B, cond_dim − goal_embed_dim)."""
        c = self.config
        device = self.action_min.device
        feats = []
        for key in c.image_keys:
            x = _require(obs, key, c.n_obs_steps)
            b = x.shape[0]
            frames = to_accelerator(x.reshape(-1, *x.shape[2:]), device)  # raw frames cross first
            frames = to_model_images(frames).to(device)  # (B·n_obs, 3, H, W)
            if frames.shape[-1] != c.image_size or frames.shape[-2] != c.image_size:
                frames = F.interpolate(frames, size=(c.image_size, c.image_size), mode="bilinear", align_corners=False)
            feats.append(self.image_encoders[key.replace(".", "_")](frames).view(b, -1))
        if c.lowdim_keys:
            parts = []
            for key, dim in zip(c.lowdim_keys, c.lowdim_dims):
                v = torch.as_tensor(_require(obs, key, c.n_obs_steps), dtype=torch.float32, device=device)
                if v.shape[-1] != dim:
                    raise ValueError(
                        f"observation {key!r} has {v.shape[-1]} values per step; the policy was built for {dim}."
                    )
                parts.append(v)
            v = torch.cat(parts, dim=-1)  # (B, n_obs, D)
            v = 2 * (v - self.lowdim_min) / (self.lowdim_max - self.lowdim_min).clamp_min(1e-6) - 1
            feats.append(v.flatten(1))
        offset = 0
        for key, dim in zip(c.feature_keys, c.feature_dims):
            v = torch.as_tensor(_require(obs, key, c.n_obs_steps), dtype=torch.float32, device=device)
            if v.shape[-1] != dim:
                raise ValueError(f"feature {key!r} has {v.shape[-1]} values per step; the policy was built for {dim}.")
            v = (v - self.feature_mean[offset : offset + dim]) / self.feature_std[offset : offset + dim]
            name = key.replace(".", "_")
            linear, norm = self.feature_projections[name]
            h = linear(v)
            if c.feature_keypoints:
                h = h + self.feature_keypoints[name](v)
            feats.append(norm(h).flatten(1))  # (B, n_obs · image_feature_dim)
            offset += dim
        return torch.cat(feats, dim=-1)

    def denoiser(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        return self.unet(x, t, cond)

    # ---- sampling and training
    @torch.no_grad()
    def sample(
        self,
        obs: dict[str, Any],
        guide=None,
        sampler_config: SamplerConfig | None = None,
        generator: torch.Generator | None = None,
        noise: torch.Tensor | None = None,
        trace=None,
        scheduler=None,
    ) -> torch.Tensor:
        """A batch of normalised chunks (B, H, A); un-normalise with :meth:`unnormalize_actions`."""
        c = self.config
        cond = self.global_cond(obs)
        if noise is None:
            noise = torch.randn((cond.shape[0], c.horizon, c.action_dim), generator=generator).to(cond)
        sampler_config = sampler_config or SamplerConfig(num_inference_steps=c.num_inference_steps)
        return guided_sample(
            self.denoiser, scheduler or self.make_scheduler(), noise, cond, guide, sampler_config, generator, trace
        )

    def loss(self, batch: dict[str, Any], scheduler, generator: torch.Generator | None = None) -> torch.Tensor:
        """ε-prediction (or x₀ / v) MSE on normalised action chunks."""
        a0 = self.normalize_actions(batch["actions"])
        obs = {k[4:]: v for k, v in batch.items() if k.startswith("obs/")}
        cond = self.observation_cond(obs)
        b = a0.shape[0]
        noise = torch.randn(a0.shape, generator=generator).to(a0)
        t = torch.randint(0, self.config.num_train_timesteps, (b,), generator=generator).to(a0.device)
        if self.config.goal_key is not None:
            # goal dropout: the same network learns p(a | o) on the dropped rows, which CFG needs
            key = self.config.goal_key
            if obs.get(key) is None:
                raise KeyError(
                    f"goal-conditioned training needs batch['obs/{key}'] (B, {self.config.goal_dim}); "
                    "attach goals with dynaguide.baselines.gc.GoalWindows."
                )
            drop = torch.rand(b, generator=generator).to(a0.device) < self.config.goal_dropout
            cond = torch.cat([cond, self.encode_goal(obs[key], b, drop)], dim=-1)
        x_t = scheduler.add_noise(a0, noise, t)
        pred = self.unet(x_t, t, cond)
        if self.config.prediction_type == "epsilon":
            target = noise
        elif self.config.prediction_type == "sample":
            target = a0
        else:
            target = scheduler.get_velocity(a0, noise, t)
        return F.mse_loss(pred, target)


def _set_standardization(mean: torch.Tensor, std: torch.Tensor, x: torch.Tensor) -> None:
    """Per-dimension mean and std of ``x`` (…, D) into the buffers; constant dimensions keep a finite std."""
    flat = x.reshape(-1, x.shape[-1]).float()
    mean.copy_(flat.mean(0))
    std.copy_(flat.std(0).clamp_min(1e-3))


def _require(obs: dict[str, Any], key: str, n_obs: int):
    if key not in obs:
        raise KeyError(f"observation key {key!r} is missing; the batch has {sorted(obs)}.")
    x = obs[key]
    if x.shape[1] != n_obs:
        raise ValueError(
            f"observation {key!r} has a history of {x.shape[1]} frames; the policy needs n_obs_steps={n_obs} "
            "(shape (B, n_obs_steps, ...))."
        )
    return x
