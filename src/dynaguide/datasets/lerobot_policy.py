"""What ``train-dynamics`` needs from a LeRobot policy directory, read with LeRobot's own loaders.

A policy directory as ``lerobot-train`` writes it (``.../checkpoints/last/pretrained_model``):
``config.json`` (the policy config, read with ``PreTrainedConfig.from_pretrained``),
``model.safetensors`` (not read here) and ``policy_preprocessor.json`` + its normaliser state
(``*_normalizer_processor.safetensors``, read with ``PolicyProcessorPipeline.from_pretrained``).
No pickles are involved.

From it come: the executed window (``n_obs_steps``, ``n_action_steps``, ``horizon``), the action
normalisation (mode, statistics, eps) that the policy's chunks live in — the dynamics model is
trained on chunks normalised with exactly these — the noise schedule (noise augmentation uses the
policy's own forward process), and the camera / state keys the policy reads.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

PREPROCESSOR = "policy_preprocessor.json"


@dataclass
class LeRobotPolicySpec:
    """The parts of a LeRobot policy that decide the dynamics model's action space.

    Args:
        path: the policy directory.
        policy_type: ``config.type`` (e.g. ``"diffusion"``).
        n_obs_steps / horizon / n_action_steps: LeRobot's chunk layout; the executed window is
            ``[n_obs_steps − 1, n_obs_steps − 1 + n_action_steps)`` of the horizon.
        action_dim: size of the action vector.
        mode: the action ``NormalizationMode`` name (MIN_MAX, MEAN_STD, QUANTILES, QUANTILE10, IDENTITY).
        stats: the action statistics the normaliser holds, as float lists.
        eps: the normaliser's eps.
        image_keys / state_key: the policy's camera features and its state feature (or None).
        scheduler: the diffusers noise-schedule arguments of the policy (``num_train_timesteps``,
            ``beta_schedule``, ``beta_start``, ``beta_end``).
    """

    path: str
    policy_type: str
    n_obs_steps: int
    horizon: int
    n_action_steps: int
    action_dim: int
    mode: str
    stats: dict[str, list[float]]
    eps: float
    image_keys: tuple[str, ...]
    state_key: str | None
    scheduler: dict[str, Any]

    def normalizer(self) -> Callable[[torch.Tensor], torch.Tensor]:
        """raw actions -> the policy's normalised actions (LeRobot's ``NormalizerProcessorStep``)."""
        from ..adapters.lerobot import action_normalizer

        return action_normalizer(
            {k: np.asarray(v, dtype=np.float32) for k, v in self.stats.items()}, self.mode, self.eps
        )

    def noise_scheduler(self) -> Any:
        """A diffusers DDPM scheduler with the policy's βs (noise augmentation needs only ᾱ_t)."""
        from diffusers import DDPMScheduler

        return DDPMScheduler(**self.scheduler)

    def describe(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "type": self.policy_type,
            "n_obs_steps": self.n_obs_steps,
            "horizon": self.horizon,
            "n_action_steps": self.n_action_steps,
            "action_normalization": self.mode,
        }


def read_lerobot_policy(directory: str | os.PathLike) -> LeRobotPolicySpec:
    """Read a LeRobot policy directory; errors name ``--policy`` and what is missing."""
    from ..adapters.lerobot_compat import lerobot_importing

    path = Path(directory)
    if not (path / "config.json").is_file():
        raise FileNotFoundError(
            f"--policy '{path}' holds no LeRobot policy (no config.json): pass the directory lerobot-train "
            "wrote, e.g. outputs/train/<run>/checkpoints/last/pretrained_model."
        )
    if not (path / PREPROCESSOR).is_file():
        raise FileNotFoundError(
            f"--policy '{path}' has no {PREPROCESSOR}, so its action statistics are unknown: pass a policy saved by "
            "lerobot >= 0.4 (lerobot-train saves the pre/post-processors beside the weights)."
        )
    with lerobot_importing():
        import lerobot.policies  # noqa: F401  (registers every policy config type with draccus)
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.processor import PolicyProcessorPipeline

        config = PreTrainedConfig.from_pretrained(str(path))
        pipeline = PolicyProcessorPipeline.from_pretrained(str(path), config_filename=PREPROCESSOR)
    action_feature = getattr(config, "action_feature", None)
    if action_feature is None:
        raise ValueError(f"--policy '{path}': its config has no action feature ({type(config).__name__}).")
    step = next(
        (s for s in pipeline.steps if getattr(s, "stats", None) and "action" in s.stats and hasattr(s, "norm_map")),
        None,
    )
    mode = str(getattr(config, "normalization_mapping", {}).get("ACTION", "IDENTITY"))
    mode = mode.split(".")[-1].upper()
    stats: dict[str, list[float]] = {}
    eps = 1e-8
    if step is not None:
        step_mode = next((m for k, m in step.norm_map.items() if str(getattr(k, "value", k)) == "ACTION"), None)
        if step_mode is not None:
            mode = str(getattr(step_mode, "value", step_mode)).upper()
        stats = {
            k: np.asarray(v, dtype=np.float64).reshape(-1).tolist()
            for k, v in step.stats["action"].items()
            if np.asarray(v).size == action_feature.shape[0]
        }
        eps = float(getattr(step, "eps", eps))
    elif mode != "IDENTITY":
        raise ValueError(
            f"--policy '{path}': its preprocessor has no normaliser holding action statistics, "
            f"but the config normalises actions with {mode}."
        )
    scheduler = {
        "num_train_timesteps": int(getattr(config, "num_train_timesteps", 100)),
        "beta_schedule": str(getattr(config, "beta_schedule", "squaredcos_cap_v2")),
        "beta_start": float(getattr(config, "beta_start", 1e-4)),
        "beta_end": float(getattr(config, "beta_end", 0.02)),
    }
    image_keys = tuple(getattr(config, "image_features", {}) or {})
    state = getattr(config, "robot_state_feature", None)
    return LeRobotPolicySpec(
        path=str(path),
        policy_type=str(getattr(config, "type", type(config).__name__)),
        n_obs_steps=int(config.n_obs_steps),
        horizon=int(getattr(config, "horizon", config.n_action_steps)),
        n_action_steps=int(config.n_action_steps),
        action_dim=int(action_feature.shape[0]),
        mode=mode,
        stats=stats,
        eps=eps,
        image_keys=image_keys,
        state_key="observation.state" if state is not None else None,
        scheduler=scheduler,
    )
