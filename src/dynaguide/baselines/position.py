"""Position guidance (ITPS-style): steer the chunk's end-effector end point towards a target position.

    a      = unnormalize(x)                                  the policy's own map, differentiable
    p(a)   = p_0 + s · Σ_{t<T} a_t[dims]                     "delta" actions (play table)
    p(a)   = p_0 + s · a_{T−1}[dims]                         "target" actions (touch-cubes)
    d(a)   = −‖p(a) − p*‖                                    objective for ObjectiveGuide (higher is better)

and the sampler applies it as every guide: ε̂ = ε − λ·sqrt(1 − ᾱ_t)·∇_x d (Eq. 3), with no learned
model at all — the objective is a known function of the actions, so this baseline needs the target
position, not a picture of the outcome.

The integrators follow the environments' action maps:

- play table (``envs/playtable/env.py``): each step moves the gripper's position-actuator target by
  ``clip(a[:3], −1, 1) · action_scale`` metres, so after T steps it has moved by
  ``action_scale · Σ_t a_t[:3]``. p_0 is the observed tool-centre point ``agent_pos[:3]``; the
  actuator target leads it by a few millimetres while the hand moves, which this ignores.
- touch-cubes (``experiments/touchcubes/config.py`` ``to_env_actions`` → ``envs/touchcubes/geometry.py``
  ``relative_to_absolute``): an action is an agent-relative *target*, absolute target =
  p_0 + ``RELATIVE_SCALE`` · a, with p_0 the agent position at the chunk start; a PD controller
  tracks it, so the end point of T steps is the last target.

``steps`` chooses T (the whole chunk, or ``n_action_steps``: the part that is executed). The scale
is always a parameter: read it from the env (``PlayTableConfig.action_scale``,
``experiments.touchcubes.RELATIVE_SCALE``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Literal

import numpy as np
import torch

from ..guidance import ObjectiveGuide
from ..guidance.guide import Objective

Integrator = Literal["delta", "target"]
PositionFn = Callable[[dict[str, np.ndarray]], np.ndarray | torch.Tensor]  # raw obs history -> (B, D)


@dataclass
class PositionConfig:
    """How actions move the end effector.

    Args:
        integrator: ``"delta"`` (each action moves the position by ``scale · a[dims]``) or
            ``"target"`` (each action *is* a target ``p_0 + scale · a[dims]``).
        scale: position units per action unit (play table: ``action_scale`` m; touch-cubes: 0.85).
        dims: the action components that move the position (xyz of the play table, xy of touch-cubes).
        steps: integrate the first ``steps`` actions of the chunk (None: all of it).
        clip: the env's per-component action clip (play table: 1.0), or None. Clipped components
            have zero gradient, as in the env; leave it None to keep guiding saturated actions.
    """

    integrator: Integrator = "delta"
    scale: float = 0.02
    dims: tuple[int, ...] = (0, 1, 2)
    steps: int | None = None
    clip: float | None = None

    def __post_init__(self) -> None:
        if self.integrator not in ("delta", "target"):
            raise ValueError(f"PositionConfig.integrator must be 'delta' or 'target', got {self.integrator!r}.")
        if (
            isinstance(self.scale, bool)
            or not isinstance(self.scale, (int, float))
            or not math.isfinite(self.scale)
            or self.scale <= 0
        ):
            raise ValueError(
                f"PositionConfig.scale must be a positive finite number (position units per action "
                f"unit, e.g. PlayTableConfig.action_scale), got {self.scale!r}."
            )
        self.dims = tuple(self.dims)
        if (
            not self.dims
            or not all(isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in self.dims)
            or len(set(self.dims)) != len(self.dims)
        ):
            raise ValueError(
                f"PositionConfig.dims must be distinct action indices >= 0, e.g. (0, 1, 2); got {self.dims!r}."
            )
        if self.steps is not None and (
            isinstance(self.steps, bool) or not isinstance(self.steps, int) or self.steps < 1
        ):
            raise ValueError(f"PositionConfig.steps must be None (whole chunk) or an integer >= 1, got {self.steps!r}.")
        if self.clip is not None and not (isinstance(self.clip, (int, float)) and self.clip > 0):
            raise ValueError(f"PositionConfig.clip must be None or a positive number, got {self.clip!r}.")

    @classmethod
    def playtable(cls, action_scale: float, steps: int | None = None) -> "PositionConfig":
        """Delta actions on xyz; pass ``PlayTableConfig.action_scale``."""
        return cls("delta", action_scale, (0, 1, 2), steps)

    @classmethod
    def touchcubes(cls, relative_scale: float, steps: int | None = None) -> "PositionConfig":
        """Agent-relative targets on xy; pass ``experiments.touchcubes.RELATIVE_SCALE``."""
        return cls("target", relative_scale, (0, 1), steps)


def end_position(actions: torch.Tensor, start: torch.Tensor, config: PositionConfig) -> torch.Tensor:
    """Un-normalised chunks (B, H, A) and start positions (B, D) -> end positions (B, D), differentiable."""
    if actions.ndim != 3:
        raise ValueError(f"actions must be chunks (B, horizon, action_dim), got shape {tuple(actions.shape)}.")
    if max(config.dims) >= actions.shape[-1]:
        raise ValueError(
            f"PositionConfig.dims {config.dims} index actions of dimension {actions.shape[-1]}; "
            "pick the components that move the end effector."
        )
    if tuple(start.shape) != (actions.shape[0], len(config.dims)):
        raise ValueError(
            f"start positions must be (B={actions.shape[0]}, {len(config.dims)}) — one per chunk, one value "
            f"per moved dimension {config.dims}; got {tuple(start.shape)}."
        )
    steps = actions.shape[1] if config.steps is None else config.steps
    if steps > actions.shape[1]:
        raise ValueError(f"PositionConfig.steps={steps} is longer than the chunk ({actions.shape[1]} actions).")
    moved = actions[:, :steps, list(config.dims)]  # (B, T, D)
    if config.clip is not None:
        moved = moved.clamp(-config.clip, config.clip)
    if config.integrator == "delta":
        return start + config.scale * moved.sum(dim=1)
    return start + config.scale * moved[:, -1]  # the PD controller ends at the last target


def position_objective(start: torch.Tensor, target: torch.Tensor, config: PositionConfig) -> Objective:
    """d(a) = −‖p(a) − p*‖ per chunk; ``start`` and ``target`` are (B, D)."""
    start = torch.as_tensor(start, dtype=torch.float32)
    target = torch.as_tensor(target, dtype=torch.float32)
    if target.shape != start.shape:
        raise ValueError(
            f"target positions {tuple(target.shape)} and start positions {tuple(start.shape)} must "
            "have the same shape (B, D)."
        )
    if not (torch.isfinite(start).all() and torch.isfinite(target).all()):
        raise ValueError("start or target positions contain NaN or inf; check the observation and the target source.")

    def objective(actions: torch.Tensor) -> torch.Tensor:
        p = end_position(actions, start.to(actions), config)
        # the norm's derivative is undefined at 0: clamp so a chunk already on target gets gradient 0
        return -(p - target.to(actions)).pow(2).sum(-1).clamp_min(1e-12).sqrt()

    return objective


def position_guide_factory(
    policy, start_fn: PositionFn, target_fn: PositionFn, config: PositionConfig, scale: float
) -> Callable:
    """Per chunk: ``ObjectiveGuide(−‖p(unnormalize(x)) − p*‖, scale)`` for the PolicyRunner's ``guide_factory``.

    ``start_fn(obs_history)`` gives p_0 (B, D) — e.g. ``lambda o: o["agent_pos"][:, -1, :3]`` — and
    ``target_fn(obs_history)`` the target p* (B, D), e.g. a block's position from the privileged state.
    The guide differentiates through ``policy.unnormalize_actions``, so the objective sees env units.
    """
    if not callable(start_fn) or not callable(target_fn):
        raise TypeError("start_fn and target_fn must be callables obs_history -> (B, D) positions.")

    def factory(obs_history: dict[str, np.ndarray]) -> ObjectiveGuide:
        start = torch.as_tensor(np.asarray(start_fn(obs_history)), dtype=torch.float32)
        target = torch.as_tensor(np.asarray(target_fn(obs_history)), dtype=torch.float32)
        return ObjectiveGuide(
            position_objective(start, target, config), scale, action_transform=policy.unnormalize_actions
        )

    return factory
