"""Sampling and ranking ("DynaGuide-Sampling", GPC-style): draw N unguided chunks, keep the best by Eq. 2.

    a⁽¹⁾ … a⁽ᴺ⁾ ~ π(· | o_t)                 N unguided chunks per env, one batched sampler call (batch B·N)
    ẑ⁽ⁿ⁾ = h(context(o_t), a⁽ⁿ⁾)             context encoded once per env, expanded to its N chunks
    a*  = argmax_n d(ẑ⁽ⁿ⁾)                   d = Eq. 2, the same GoalSet and dynamics model DynaGuide uses

    d(ẑ) = log Σ_i w⁺_i exp(−‖z⁺_i − ẑ‖/σ) − log Σ_j w⁻_j exp(−‖z⁻_j − ẑ‖/σ)

The dynamics model only *scores* finished chunks (no gradients); the policy's samples are never
changed, so the result is always a chunk the base policy could have produced.

Compute per chunk and env (K denoising levels, M repeats per level of Algorithm 1):

    DynaGuide: K·M denoiser evaluations,   K·M dynamics forward + backward passes
    ranking:   K·N denoiser evaluations,   N dynamics forward passes (no backward)

so the same denoiser budget at the same K is N = M (the paper's K = 10, M = 4 gives N = 4);
:func:`matched_num_samples` works it out for any pair of sampler settings, and
:func:`compute_cost` counts both sides.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import torch

from ..guidance import GoalSet, SamplerConfig, guided_sample, keep_envs, latest_context, start_episodes
from ..policy import ReferencePolicy, PolicyRunner
from ..policy.runner import ObsTransform, ToEnvActions

Scorer = Callable[[torch.Tensor], torch.Tensor]  # normalised chunks (B·N, H, A) -> scores (B·N,)
ScoreFactory = Callable[[dict[str, np.ndarray], int], Scorer]  # (raw obs history, N) -> scorer for this chunk
GoalSource = GoalSet | Callable[[dict[str, np.ndarray]], GoalSet]  # fixed goals, or goals per observation batch


@dataclass
class RankingConfig:
    """Args:
    num_samples: N, unguided chunks drawn per env; the best by Eq. 2 is executed. N = 1 is the
        base policy (bit for bit, for the same seed).
    """

    num_samples: int = 4

    def __post_init__(self) -> None:
        n = self.num_samples
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"RankingConfig.num_samples must be an integer >= 1 (chunks drawn per env), got {n!r}.")


class RankingRunner(PolicyRunner):
    """A ChunkPolicy that samples N unguided chunks per env and returns the best-scoring one.

    Same arguments as :class:`~dynaguide.policy.PolicyRunner` (without a guide), plus
    ``score_factory(obs_history, N) -> scorer``, called once per chunk, e.g.
    :func:`dynamics_score_factory`. After every call ``last_scores`` (B, N) holds the scores and
    ``last_choice`` (B,) the index of the executed sample.
    """

    def __init__(
        self,
        policy: ReferencePolicy,
        score_factory: ScoreFactory,
        config: RankingConfig | None = None,
        sampler_config: SamplerConfig | None = None,
        obs_transform: ObsTransform | None = None,
        to_env_actions: ToEnvActions | None = None,
        n_action_steps: int | None = None,
        seed: int = 0,
    ) -> None:
        if not callable(score_factory):
            raise TypeError(
                "score_factory must be callable (obs_history, num_samples) -> scorer; "
                "build one with dynamics_score_factory(dynamics, goals)."
            )
        config = config or RankingConfig()
        if not isinstance(config, RankingConfig):
            raise TypeError(f"config must be a RankingConfig, got {type(config).__name__}.")
        super().__init__(policy, None, sampler_config, obs_transform, to_env_actions, None, n_action_steps, seed)
        self.score_factory = score_factory
        self.config = config
        self.last_scores: torch.Tensor | None = None
        self.last_choice: torch.Tensor | None = None

    def episode_listeners(self) -> list[Any]:
        return [self.score_factory]

    def predict_chunk(self, obs_history: dict[str, np.ndarray]) -> np.ndarray:
        n, c = self.config.num_samples, self.policy.config
        scorer = self.score_factory(obs_history, n)
        features = self.obs_transform(obs_history) if self.obs_transform else obs_history
        with torch.no_grad():
            # the observation is encoded once per env; its conditioning serves all N samples
            cond = self.policy.global_cond(features)
            b = cond.shape[0]
            cond = cond.repeat_interleave(n, dim=0)  # rows b·N … b·N + N − 1 belong to env b
            # drawn exactly as ReferencePolicy.sample draws it, so N = 1 reproduces the base runner
            noise = torch.randn((b * n, c.horizon, c.action_dim), generator=self.generator).to(cond)
            chunks = guided_sample(
                self.policy.denoiser, self.scheduler, noise, cond, None, self.sampler_config, self.generator
            )
            scores = scorer(chunks)
        if tuple(scores.shape) != (b * n,):
            raise ValueError(
                f"the scorer must return one score per chunk, shape ({b * n},); got {tuple(scores.shape)}."
            )
        scores = scores.detach().float().view(b, n)
        chosen = _best(scores)
        chunk = chunks.view(b, n, c.horizon, c.action_dim)[torch.arange(b), chosen]
        self.last_scores, self.last_choice = scores, chosen
        actions = self.policy.unnormalize_actions(chunk).cpu().numpy()
        return self.to_env_actions(actions, obs_history) if self.to_env_actions else actions


def _best(scores: torch.Tensor) -> torch.Tensor:
    """argmax over samples; a NaN score never wins (all-NaN rows fall back to sample 0, with a warning)."""
    finite = torch.nan_to_num(scores, nan=-torch.inf)
    if (~torch.isfinite(scores).any(1) & torch.isnan(scores).any(1)).any():
        warnings.warn("every sample of some env scored NaN; executing its first sample.", stacklevel=2)
    return finite.argmax(dim=1)


def dynamics_score_factory(
    dynamics: Any, goals: GoalSource, image_key: str = "image", proprio_key: str | None = "agent_pos"
) -> ScoreFactory:
    """Eq. 2 through the dynamics model, as DynaGuide computes it, for ranking.

    ``dynamics`` is an :class:`~dynaguide.dynamics.EncodedDynamics` (``encode_context(images, proprio)``,
    ``predict(context, actions)``). The context comes from the latest frame ``obs_history[image_key][:, -1]``
    and ``obs_history[proprio_key][:, -1]`` (``None``: no proprio), once per env. ``goals`` is a
    :class:`GoalSet` or ``goals(obs_history) -> GoalSet`` (e.g. per-scene goal renders, ``per_sample``).
    """

    def factory(obs_history: dict[str, np.ndarray], n: int) -> Scorer:
        context = latest_context(dynamics, obs_history, image_key, proprio_key)
        context = repeat_batch(context, n)
        chunk_goals = goals(obs_history) if callable(goals) else goals
        if not isinstance(chunk_goals, GoalSet):
            raise TypeError(f"goals must be a GoalSet or return one, got {type(chunk_goals).__name__}.")
        chunk_goals = repeat_goals(chunk_goals, n)

        def score(chunks: torch.Tensor) -> torch.Tensor:
            with torch.no_grad():
                return chunk_goals.score(dynamics.predict(context, chunks))

        return score

    factory.start_episodes = lambda episodes: start_episodes(goals, episodes)  # per-episode goals (EpisodeGoals)
    factory.keep_envs = lambda rows: keep_envs(goals, rows)  # ... narrowed when the harness compacts its batch
    return factory


def repeat_batch(value: Any, n: int) -> Any:
    """Repeat every tensor of ``value`` (a tensor, or a dataclass such as DynamicsContext) n times per row."""
    if n == 1:
        return value
    if isinstance(value, torch.Tensor):
        return value.repeat_interleave(n, dim=0)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        changes = {
            f.name: repeat_batch(getattr(value, f.name), n)
            for f in dataclasses.fields(value)
            if isinstance(getattr(value, f.name), torch.Tensor)
        }
        return dataclasses.replace(value, **changes)
    raise TypeError(
        f"cannot repeat a dynamics context of type {type(value).__name__} per sample; "
        "return a tensor or a dataclass of tensors from encode_context."
    )


def repeat_goals(goals: GoalSet, n: int) -> GoalSet:
    """A GoalSet for B·N chunks: shared banks serve any batch; per-sample banks are repeated per env."""
    if n == 1 or not goals.per_sample:
        return goals
    rep = lambda t: None if t is None else t.repeat_interleave(n, dim=0)
    return GoalSet(
        rep(goals.positives),
        rep(goals.negatives),
        goals.sigma,
        goals.distance,
        goals.positive_weights,
        goals.negative_weights,
        per_sample=True,
    )


# ---------------------------------------------------------------- compute matching
@dataclass
class ComputeCost:
    """Work per chunk and env: denoiser evaluations, dynamics forward and backward passes."""

    denoiser_evals: int
    dynamics_forwards: int
    dynamics_backwards: int


def compute_cost(method: str, sampler_config: SamplerConfig, num_samples: int = 1) -> ComputeCost:
    """``"dynaguide"``: K·M denoiser calls and K·M dynamics forward+backward; ``"rank"``: K·M·N denoiser
    calls (M is 1 for plain unguided sampling) and N dynamics forwards."""
    k, m = sampler_config.num_inference_steps, sampler_config.repeats
    if method == "dynaguide":
        return ComputeCost(k * m, k * m, k * m)
    if method == "rank":
        return ComputeCost(k * m * num_samples, num_samples, 0)
    raise ValueError(f"compute_cost: method must be 'dynaguide' or 'rank', got {method!r}.")


def matched_num_samples(dynaguide: SamplerConfig, ranking: SamplerConfig | None = None) -> int:
    """N giving ranking the same denoiser budget as DynaGuide: N = (K_dg·M_dg) / (K_rank·M_rank), rounded down.

    With the ranking sampler at DynaGuide's K and M = 1 (the default: ``SamplerConfig(K_dg)``) this is
    N = M_dg. Rounding down means ranking never gets more denoiser evaluations than DynaGuide; its
    dynamics cost is lower still (N forwards instead of K·M forwards and backwards).
    """
    ranking = ranking or SamplerConfig(dynaguide.num_inference_steps)
    budget = dynaguide.num_inference_steps * dynaguide.repeats
    per_sample = ranking.num_inference_steps * ranking.repeats
    if per_sample > budget:
        raise ValueError(
            f"one ranking sample costs {per_sample} denoiser calls, more than DynaGuide's whole budget "
            f"({budget}); use fewer num_inference_steps for ranking."
        )
    return budget // per_sample
