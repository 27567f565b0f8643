"""Training the reference policy on episode-store windows, and loading it back."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from ..artifact import load_module, save_artifact
from ..training import TrainConfig, train
from .configuration_policy import PolicyConfig
from .modeling_policy import ReferencePolicy

KIND = "policy"
WindowTransform = Callable[[dict[str, Any]], dict[str, Any]]


def train_policy(
    config: PolicyConfig,
    windows,
    train_config: TrainConfig,
    out_dir,
    episodes: np.ndarray | None = None,
    window_transform: WindowTransform | None = None,
    data_fingerprint: str | None = None,
    resume: bool = True,
    progress: bool = True,
    extra: dict | None = None,
    init: ReferencePolicy | None = None,
) -> ReferencePolicy:
    """Train on a ``dynaguide.data.WindowIndex`` (optionally only the windows of ``episodes``).

    ``init``: fine-tune a copy of this policy instead of training a new one (its config must be
    ``config``; it keeps its normalisation, so the fine-tuned policy reads observations and writes
    actions exactly as it did — e.g. guidance distillation, ``dynaguide.policy.distill``).

    ``window_transform`` maps a numpy window batch to the policy's observation features and action
    space (e.g. agent-relative targets); the runner must apply the same map at inference. A
    goal-conditioned config (``goal_key``) needs ``obs/<goal_key>`` (B, goal_dim) in the transformed
    batch, e.g. from ``dynaguide.baselines.gc.GoalWindows``.
    """
    if windows.horizon != config.horizon or windows.n_obs_steps != config.n_obs_steps:
        raise ValueError(
            f"windows have horizon {windows.horizon} and history {windows.n_obs_steps} but the policy "
            f"config has {config.horizon} and {config.n_obs_steps}: build the WindowIndex with the same."
        )
    pool = np.arange(len(windows)) if episodes is None else windows.indices_of_episodes(episodes)
    transform = window_transform or (lambda b: b)
    probe = transform(windows.get(pool[np.linspace(0, len(pool) - 1, min(len(pool), 20000)).astype(int)]))
    goal_keys = (config.goal_key,) if config.goal_key is not None else ()
    missing = {f"obs/{k}" for k in config.image_keys + config.lowdim_keys + config.feature_keys + goal_keys} - set(
        probe
    )
    if missing:
        raise ValueError(f"the policy needs observation keys {sorted(missing)} the windows do not provide.")
    if probe["actions"].shape[-1] != config.action_dim:
        raise ValueError(
            f"the dataset's actions have {probe['actions'].shape[-1]} dims; the config says {config.action_dim}."
        )
    torch.manual_seed(train_config.seed)
    if init is not None:
        if init.config != config:
            raise ValueError("train_policy(init=...) fine-tunes a policy of the same config; pass init.config.")
        policy = copy.deepcopy(init).train().requires_grad_(True)
    else:
        policy = ReferencePolicy(config)
        lowdim = [torch.as_tensor(probe[f"obs/{k}"]) for k in config.lowdim_keys]
        features = [torch.as_tensor(probe[f"obs/{k}"]) for k in config.feature_keys]
        goals = torch.as_tensor(probe[f"obs/{config.goal_key}"]) if goal_keys else None
        policy.set_normalization(
            torch.as_tensor(probe["actions"]),
            torch.cat(lowdim, -1) if lowdim else None,
            torch.cat(features, -1) if features else None,
            goals,
        )
    scheduler = policy.make_scheduler()

    def sample(generator: torch.Generator):
        idx = pool[torch.randint(len(pool), (train_config.batch_size,), generator=generator).numpy()]
        b = transform(windows.get(idx))
        out = {k: torch.as_tensor(v) for k, v in b.items() if k.startswith("obs/")}
        out["actions"] = torch.as_tensor(b["actions"])
        out["generator"] = generator
        return out

    def loss_fn(model, batch):
        return model.loss(batch, scheduler, batch["generator"])

    def save(m, info):
        save_artifact(
            Path(out_dir) / "model",
            KIND,
            config,
            m.state_dict(),
            data_fingerprint,
            {**(extra or {}), "step": info["step"], "final_loss": info["history"]["loss"][-1]},
        )

    history = train(policy, loss_fn, sample, train_config, out_dir, save, resume, progress, desc="policy")
    policy = load_policy(Path(out_dir) / "model")
    policy.history = history
    return policy


def load_policy(directory) -> ReferencePolicy:
    return load_module(directory, KIND, ReferencePolicy, PolicyConfig)[0]
