"""Training the latent dynamics model: Eq. 1 with noise augmentation from the policy's scheduler.

    L = ‖φ(o_target) − h(φ(o_t), proprio_t, ã)‖²,   ã = a for half the batch, and for the other half
    ã = sqrt(ᾱ_k) a + sqrt(1 − ᾱ_k) ε with k ~ Geometric(0.05) clipped to [0, 99]

Guidance queries the model with *noisy* chunks, so it must have seen them (without this, steering
collapses: paper Fig. 9). Encoder tokens of every frame are precomputed once (the encoder is frozen).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from ..artifact import save_artifact
from ..training import TrainConfig, train
from .configuration_dynamics import DynamicsConfig
from .modeling_dynamics import LatentDynamicsModel


@dataclass
class DynamicsData:
    """Training windows that point into a bank of precomputed frame tokens.

    frame_tokens (F, N, D); obs_frame / target_frame (W,) indices into it; actions (W, H, A) in the
    policy's normalised space, padded past a segment's end by repeating the last action (the same rule
    the policy's chunks follow at inference); proprio (W, P) or None; progress (W,) = t / (T − 1);
    episode (W,) the segment each window belongs to.
    """

    frame_tokens: torch.Tensor
    obs_frame: torch.Tensor
    target_frame: torch.Tensor
    actions: torch.Tensor
    proprio: torch.Tensor | None
    progress: torch.Tensor
    episode: torch.Tensor

    def __len__(self) -> int:
        return self.actions.shape[0]

    def batch(self, idx: torch.Tensor) -> dict[str, torch.Tensor]:
        out = {
            "tokens": self.frame_tokens[self.obs_frame[idx]],
            "target": self.frame_tokens[self.target_frame[idx]],
            "actions": self.actions[idx],
        }
        if self.proprio is not None:
            out["proprio"] = self.proprio[idx]
        return out

    def subset(self, mask: torch.Tensor) -> "DynamicsData":
        return DynamicsData(
            self.frame_tokens,
            self.obs_frame[mask],
            self.target_frame[mask],
            self.actions[mask],
            None if self.proprio is None else self.proprio[mask],
            self.progress[mask],
            self.episode[mask],
        )


def sample_noise_levels(n: int, generator: torch.Generator, p: float = 0.05, max_k: int = 99) -> torch.Tensor:
    """k ~ Geometric(p) on {0, 1, …} (mean (1−p)/p ≈ 19 for p = 0.05), clipped to [0, max_k]."""
    u = torch.rand(n, generator=generator, dtype=torch.float64).clamp_min(1e-12)
    k = torch.floor(torch.log(u) / torch.log1p(torch.tensor(-p, dtype=torch.float64)))  # inverse CDF
    return k.clamp(0, max_k).long()


def noise_augment(
    actions: torch.Tensor, noise_scheduler, generator: torch.Generator, fraction: float = 0.5, p: float = 0.05
) -> torch.Tensor:
    """Noise a random ``fraction`` of the chunks with the policy's own forward process at k ~ Geom(p)."""
    b = actions.shape[0]
    max_k = noise_scheduler.config.num_train_timesteps - 1
    k = sample_noise_levels(b, generator, p, max_k)
    eps = torch.randn(actions.shape, generator=generator)
    noisy = noise_scheduler.add_noise(actions, eps.to(actions), k.to(actions.device))
    chosen = (torch.rand(b, generator=generator) < fraction).to(actions.device)
    return torch.where(chosen.view(-1, 1, 1), noisy, actions)


def dynamics_loss(model: LatentDynamicsModel, batch: dict[str, torch.Tensor]) -> torch.Tensor:
    pred = model(batch["tokens"], batch.get("proprio"), batch["actions"])
    return (pred - batch["target"]).pow(2).sum((1, 2)).mean() / batch["target"][0].numel()  # Eq. 1, per-dim mean


def train_dynamics(
    config: DynamicsConfig,
    data: DynamicsData,
    noise_scheduler,
    train_config: TrainConfig,
    out_dir,
    extra: dict | None = None,
    data_fingerprint: str | None = None,
    resume: bool = True,
    progress: bool = True,
    noise_fraction: float = 0.5,
) -> LatentDynamicsModel:
    """Train a dynamics model on ``data``; writes the artifact ``<out_dir>/model`` and returns the EMA model."""
    _check_data_matches(config, data)
    torch.manual_seed(train_config.seed)
    model = LatentDynamicsModel(config)
    from pathlib import Path

    def sample(generator: torch.Generator) -> dict[str, torch.Tensor]:
        idx = torch.randint(len(data), (train_config.batch_size,), generator=generator)
        batch = data.batch(idx)
        batch["actions"] = noise_augment(batch["actions"], noise_scheduler, generator, noise_fraction)
        return batch

    def save(m, info):
        save_artifact(
            Path(out_dir) / "model",
            "dynamics",
            config,
            m.state_dict(),
            data_fingerprint,
            {**(extra or {}), "step": info["step"], "final_loss": info["history"]["loss"][-1]},
        )

    history = train(model, dynamics_loss, sample, train_config, out_dir, save, resume, progress, desc="dynamics")
    from ..artifact import load_artifact

    _, state, _ = load_artifact(Path(out_dir) / "model", "dynamics", DynamicsConfig)
    model.load_state_dict(state)
    model.history = history
    return model.eval()


def _check_data_matches(config: DynamicsConfig, data: DynamicsData) -> None:
    n, d = data.frame_tokens.shape[1:]
    h, a = data.actions.shape[1:]
    problems = []
    if (n, d) != (config.num_tokens, config.token_dim):
        problems.append(f"frame tokens are ({n}, {d}) but the config expects ({config.num_tokens}, {config.token_dim})")
    if (h, a) != (config.horizon, config.action_dim):
        problems.append(f"action chunks are ({h}, {a}) but the config expects ({config.horizon}, {config.action_dim})")
    p = 0 if data.proprio is None else data.proprio.shape[1]
    if p != config.proprio_dim:
        problems.append(f"proprio has {p} dims but the config expects {config.proprio_dim}")
    if problems:
        raise ValueError("dataset and dynamics config do not match: " + "; ".join(problems) + ".")
