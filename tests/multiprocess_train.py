"""Run by ``accelerate launch`` from tests/test_multiprocess.py (not a test module itself).

    accelerate launch --multi_gpu --num_processes 2 tests/multiprocess_train.py OUT STEPS

Trains the tiny policy, dynamics model and outcome classifier under ``OUT/<trainer>`` for STEPS
steps in total (a constant learning rate, so a run extended from fewer steps is step for step the
longer run). Every process draws its own batches; on a machine without GPUs Accelerate uses gloo.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

from dynaguide.training import TrainConfig


def config(steps: int, ema: bool = True) -> TrainConfig:
    return TrainConfig(
        steps=steps,
        batch_size=4,
        lr=1e-3,
        schedule="constant",
        warmup_steps=0,
        checkpoint_every=2,
        log_every=1,
        ema_decay=0.9 if ema else None,
    )


class Windows:
    """The part of ``dynaguide.data.WindowIndex`` that ``train_policy`` uses, on synthetic windows."""

    horizon, n_obs_steps = 8, 2

    def __init__(self, n: int = 32):
        rng = np.random.default_rng(0)
        self.pos = rng.uniform(-1, 1, (n, 2, 2)).astype(np.float32)
        self.actions = (self.pos[:, -1:, :] + np.linspace(0, 1, 8)[None, :, None]).astype(np.float32)

    def __len__(self) -> int:
        return len(self.pos)

    def get(self, idx):
        return {"obs/p": self.pos[idx], "actions": self.actions[idx]}


def train_all(out: Path, steps: int) -> None:
    from diffusers import DDIMScheduler

    from dynaguide.dynamics.configuration_dynamics import DynamicsConfig
    from dynaguide.baselines.classifier import OutcomeClassifier, OutcomeClassifierConfig
    from dynaguide.dynamics.training import DynamicsData, noise_augment, train_dynamics
    from dynaguide.policy import PolicyConfig, train_policy
    from dynaguide.training import train

    torch.set_num_threads(1)
    policy = PolicyConfig(
        action_dim=2,
        horizon=8,
        n_obs_steps=2,
        n_action_steps=4,
        image_keys=(),
        lowdim_keys=("p",),
        lowdim_dims=(2,),
        down_dims=(8, 16),
        diffusion_step_embed_dim=8,
        n_groups=4,
    )
    train_policy(policy, Windows(), config(steps), out / "policy", progress=False)

    g = torch.Generator().manual_seed(0)
    n = 32
    tokens, actions = torch.randn(n, 4, 3, generator=g), torch.randn(n, 4, 2, generator=g)
    data = DynamicsData(
        torch.cat([tokens, tokens + 1]),
        torch.arange(n),
        torch.arange(n) + n,
        actions,
        torch.randn(n, 2, generator=g),
        torch.zeros(n),
        torch.arange(n),
    )
    dynamics = DynamicsConfig(
        num_tokens=4,
        token_dim=3,
        proprio_dim=2,
        action_dim=2,
        horizon=4,
        d_model=16,
        num_heads=2,
        num_layers=1,
        num_decoder_layers=1,
    )
    scheduler = DDIMScheduler(num_train_timesteps=100)
    train_dynamics(dynamics, data, scheduler, config(steps), out / "dynamics", progress=False)

    # the toy's classifier trainer: OutcomeClassifier.loss through the shared loop
    from dynaguide.artifact import save_artifact

    cls_config = OutcomeClassifierConfig(feature_dim=3, action_dim=2, horizon=4, classes=("a", "b"), hidden=16, depth=1)
    torch.manual_seed(0)
    classifier = OutcomeClassifier(cls_config)
    feats, labels = torch.randn(n, 3, generator=g), torch.randint(0, 2, (n,), generator=g)

    def sample(gen):
        idx = torch.randint(n, (4,), generator=gen)
        return {"features": feats[idx], "actions": noise_augment(actions[idx], scheduler, gen), "label": labels[idx]}

    def save(m, info):
        save_artifact(
            out / "classifier" / "model", "outcome_classifier", cls_config, m.state_dict(), None, {"step": info["step"]}
        )

    train(
        classifier, lambda m, b: m.loss(b), sample, config(steps, ema=False), out / "classifier", save, progress=False
    )


if __name__ == "__main__":
    train_all(Path(sys.argv[1]), int(sys.argv[2]))
