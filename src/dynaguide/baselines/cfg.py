"""Classifier-free guidance (Ho & Salimans, 2022) on the goal-conditioned reference policy.

One network, trained with goal dropout p (``PolicyConfig.goal_dropout``, 0.1–0.2: a dropped goal is
the learned null embedding ∅), gives both ε(x_t, o, g) and ε(x_t, o, ∅). At every denoising step

    ε̂ = ε_∅ + Σ_g w_g (ε_g − ε_∅)  =  (1 − Σ_g w_g) ε_∅ + Σ_g w_g ε_g

    positives g⁺_1..P:  w_g = +w  / P     (the average of the conditional terms over the goals)
    negatives g⁻_1..Q:  w_g = −w⁻ / Q     (terms with w < 0 push away, as the paper's Exp 4 CFG baseline)

The coefficients sum to 1, so the combination is affine and holds for ε, x₀ and v outputs alike.
It is evaluated in the second form: every branch in one batched UNet call, branches whose
coefficient is exactly 0 skipped (w = 0 is then exactly the unconditional policy and w = 1 with
one goal exactly the conditional one — the GC baseline). :class:`CFGDenoiser` is an ordinary
``denoiser(x_t, t, cond)``, so ``guided_sample`` runs it unchanged (and a DynaGuide guide could be
added on top).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import torch

from ..guidance import GoalSet, SamplerConfig, guided_sample
from ..guidance.sampler import Denoiser
from ..policy import ReferencePolicy, PolicyRunner
from ..policy.runner import ObsTransform, ToEnvActions

GoalSource = GoalSet | Callable[[dict[str, np.ndarray]], GoalSet]


@dataclass
class CFGConfig:
    """Args:
    scale: w for the positive goals (0: unconditional, 1: conditional, > 1: extrapolated).
    negative_scale: w⁻ for the negative goals (None: the same as ``scale``).
    """

    scale: float = 1.0
    negative_scale: float | None = None

    def __post_init__(self) -> None:
        for name in ("scale", "negative_scale"):
            value = getattr(self, name)
            if value is None and name == "negative_scale":
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(
                    f"CFGConfig.{name} must be a finite number (w of classifier-free guidance), got {value!r}."
                )


def branch_weights(num_positives: int, num_negatives: int, config: CFGConfig) -> tuple[float, list[float]]:
    """(coefficient of ε_∅, coefficient of each goal's ε_g: positives first, then negatives)."""
    if num_positives + num_negatives == 0:
        raise ValueError("CFG needs at least one positive or negative goal.")
    w_neg = config.scale if config.negative_scale is None else config.negative_scale
    weights = [config.scale / num_positives] * num_positives if num_positives else []
    weights += [-w_neg / num_negatives] * num_negatives if num_negatives else []
    uncond = 1.0 - sum(weights)
    # w = 1 over P goals should skip ε_∅ even when the float sum of w/P is a rounding error off 1
    return (0.0 if abs(uncond) < 1e-9 else uncond), weights


class CFGDenoiser:
    """``denoiser(x_t, t, cond)`` -> Σ_i c_i · f(x_t, t, cond_i), all branches in one batched call.

    ``cond`` is the branches' conditionings stacked branch-major, ``(len(coefficients) · B, cond_dim)``
    (rows i·B … i·B + B − 1 are branch i), as :func:`stack_branches` builds it.
    """

    def __init__(self, denoiser: Denoiser, coefficients: list[float]) -> None:
        if not coefficients:
            raise ValueError("CFGDenoiser needs at least one branch.")
        self.denoiser = denoiser
        self.coefficients = [float(c) for c in coefficients]

    def __call__(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        n, b = len(self.coefficients), x.shape[0]
        if cond.shape[0] != n * b:
            raise ValueError(
                f"CFG conditioning has {cond.shape[0]} rows for {n} branches of {b} chunks; "
                "stack it with stack_branches."
            )
        if n == 1 and self.coefficients[0] == 1.0:
            return self.denoiser(x, t, cond)  # a single branch: exactly the plain model
        out = self.denoiser(x.repeat(n, 1, 1), t.repeat(n), cond).view(n, b, *x.shape[1:])
        c = torch.tensor(self.coefficients, dtype=out.dtype, device=out.device).view(n, *[1] * x.ndim)
        return (c * out).sum(0)


def stack_branches(
    policy: ReferencePolicy, features: dict, goals: GoalSet, config: CFGConfig
) -> tuple[torch.Tensor, list[float]]:
    """The conditioning of every non-zero branch, ``(n · B, cond_dim)``, and its coefficients.

    The observation part is computed once; each branch appends the null embedding or a goal's.
    """
    if policy.config.goal_key is None:
        raise ValueError(
            "CFG needs a goal-conditioned policy (PolicyConfig.goal_key set, trained with goal_dropout > 0)."
        )
    obs_cond = policy.observation_cond(features)
    b = obs_cond.shape[0]
    goal_rows = _goal_rows(goals, b, policy.config.goal_dim)
    skip = 1 if goals.per_sample else 0
    n_pos = 0 if goals.positives is None else goals.positives.shape[skip]
    n_neg = 0 if goals.negatives is None else goals.negatives.shape[skip]
    uncond, weights = branch_weights(n_pos, n_neg, config)
    branches, coefficients = [], []
    if uncond != 0.0:
        branches.append(policy.encode_goal(None, b))
        coefficients.append(uncond)
    for rows, w in zip(goal_rows, weights):
        if w != 0.0:
            branches.append(policy.encode_goal(rows, b))
            coefficients.append(w)
    cond = torch.cat([torch.cat([obs_cond, e], dim=-1) for e in branches], dim=0)
    return cond, coefficients


def _goal_rows(goals: GoalSet, batch: int, goal_dim: int) -> list[torch.Tensor]:
    """Each condition as (B, goal_dim) goal features: positives first, then negatives."""
    rows = []
    for bank in (goals.positives, goals.negatives):
        if bank is None:
            continue
        flat = bank.flatten(2) if goals.per_sample else bank.flatten(1)  # (B, K, D) or (K, D)
        if flat.shape[-1] != goal_dim:
            raise ValueError(
                f"goal features have {flat.shape[-1]} values but the policy was trained on goal_dim="
                f"{goal_dim}: embed the goals as its training goals were (GoalWindows' frame features)."
            )
        if goals.per_sample:
            if flat.shape[0] != batch:
                raise ValueError(f"per-sample goals cover {flat.shape[0]} envs, the observation batch {batch}.")
            rows += [flat[:, k] for k in range(flat.shape[1])]
        else:
            rows += [flat[k].expand(batch, -1) for k in range(flat.shape[0])]
    return rows


class CFGRunner(PolicyRunner):
    """A ChunkPolicy sampling the CFG combination of a goal-conditioned policy.

    ``goals`` holds the goal *features* the policy was trained on (e.g. flattened encoder latents of
    outcome frames) as a :class:`GoalSet` — the same banks DynaGuide uses, σ ignored — or a callable
    ``goals(obs_history) -> GoalSet`` evaluated once per chunk. Other arguments as PolicyRunner's.
    """

    def __init__(
        self,
        policy: ReferencePolicy,
        goals: GoalSource,
        config: CFGConfig | None = None,
        sampler_config: SamplerConfig | None = None,
        obs_transform: ObsTransform | None = None,
        to_env_actions: ToEnvActions | None = None,
        n_action_steps: int | None = None,
        seed: int = 0,
    ) -> None:
        if policy.config.goal_key is None:
            raise ValueError(
                "CFGRunner needs a goal-conditioned policy: train one with PolicyConfig.goal_key set "
                "(dynaguide.baselines.gc.goal_conditioned_config)."
            )
        if not (isinstance(goals, GoalSet) or callable(goals)):
            raise TypeError(
                f"goals must be a GoalSet or a callable obs_history -> GoalSet, got {type(goals).__name__}."
            )
        config = config or CFGConfig()
        if not isinstance(config, CFGConfig):
            raise TypeError(f"config must be a CFGConfig, got {type(config).__name__}.")
        super().__init__(policy, None, sampler_config, obs_transform, to_env_actions, None, n_action_steps, seed)
        self.goals, self.config = goals, config

    def episode_listeners(self) -> list:
        return [self.goals]

    def predict_chunk(self, obs_history: dict[str, np.ndarray]) -> np.ndarray:
        c = self.policy.config
        goals = self.goals if isinstance(self.goals, GoalSet) else self.goals(obs_history)
        if not isinstance(goals, GoalSet):
            raise TypeError(f"the goal source must return a GoalSet, got {type(goals).__name__}.")
        features = self.obs_transform(obs_history) if self.obs_transform else obs_history
        with torch.no_grad():
            cond, coefficients = stack_branches(self.policy, features, goals, self.config)
            b = cond.shape[0] // len(coefficients)
            # drawn exactly as ReferencePolicy.sample draws it: same seed, same noise as the base runner
            noise = torch.randn((b, c.horizon, c.action_dim), generator=self.generator).to(cond)
            chunk = guided_sample(
                CFGDenoiser(self.policy.denoiser, coefficients),
                self.scheduler,
                noise,
                cond,
                None,
                self.sampler_config,
                self.generator,
            )
        actions = self.policy.unnormalize_actions(chunk).cpu().numpy()
        return self.to_env_actions(actions, obs_history) if self.to_env_actions else actions
