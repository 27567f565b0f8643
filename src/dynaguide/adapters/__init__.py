"""Adapters: steer other people's diffusion policies with the guided sampler, without forking them.

- :mod:`.lerobot` — LeRobot ``DiffusionPolicy``: ``attach`` / ``detach`` / ``steer`` swap one
  instance's ``policy.diffusion.conditional_sample``.
- :mod:`.diffusion_policy` — Diffusion Policy (Chi et al.): same API, swaps ``conditional_sample``
  (with inpainting masks) on the instance.
- :mod:`.robomimic` — robomimic-style algos (DynaGuide authors' layout): ``sample_actions``.
- :mod:`.plain_diffusers` — any denoiser + diffusers scheduler: ``sample_chunk``.

None of them imports the framework it adapts (duck typing), so they are importable without it.
"""

from . import diffusion_policy, lerobot, plain_diffusers, robomimic
from .errors import (
    ActionShapeMismatchError,
    AlreadySteeredError,
    FlowMatchingPolicyError,
    NotADiffusionPolicyError,
    UnsupportedPredictionTypeError,
)

__all__ = [
    "plain_diffusers",
    "diffusion_policy",
    "lerobot",
    "robomimic",
    "ActionShapeMismatchError",
    "AlreadySteeredError",
    "FlowMatchingPolicyError",
    "NotADiffusionPolicyError",
    "UnsupportedPredictionTypeError",
]
