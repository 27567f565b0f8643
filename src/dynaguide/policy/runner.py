"""A diffusion policy as the evaluation harness sees it (the ChunkPolicy protocol of docs/interfaces.md)."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
import torch

from ..guidance import SamplerConfig, keep_envs, start_episodes
from .modeling_policy import ReferencePolicy

ObsTransform = Callable[[dict[str, np.ndarray]], dict[str, np.ndarray]]
GuideFactory = Callable[[dict[str, np.ndarray]], Any]  # raw obs history -> Guide (context computed once)
ToEnvActions = Callable[[np.ndarray, dict[str, np.ndarray]], np.ndarray]


class PolicyRunner:
    """Samples chunks for a batch of environments, optionally guided.

    Args:
        policy: the (frozen) diffusion policy.
        guide_factory: called once per chunk with the raw observation history; returns the guide
            for that chunk (e.g. a DynaGuide objective over the cached observation context), or None.
        sampler_config: K, M and the stochastic-sampling mode.
        obs_transform: maps raw observation histories to the policy's features (the same map the
            policy was trained with); the guide factory sees the raw history.
        to_env_actions: maps un-normalised policy actions (B, H, A) to env actions (e.g. agent-relative
            targets to absolute ones), given the observation history.
        outcome_image: optional ``(obs_history, normalised chunk) -> (B, H, W, 3) uint8`` picture of the
            predicted outcome (e.g. the dynamics model's latent decoded), read as ``last_outcome_image``
            for videos — computed only when read (a rollout without video never pays for it).
        n_action_steps: overrides the policy config's executed actions per chunk.
        seed: seeds the sampling noise (reset by ``reset``), so runs are reproducible.
    """

    def __init__(
        self,
        policy: ReferencePolicy,
        guide_factory: GuideFactory | None = None,
        sampler_config: SamplerConfig | None = None,
        obs_transform: ObsTransform | None = None,
        to_env_actions: ToEnvActions | None = None,
        outcome_image: Callable | None = None,
        n_action_steps: int | None = None,
        seed: int = 0,
    ) -> None:
        self.policy = policy.eval()
        self.guide_factory = guide_factory
        self.sampler_config = sampler_config or SamplerConfig(policy.config.num_inference_steps)
        self.to_env_actions = to_env_actions
        self.obs_transform = obs_transform
        self.outcome_image = outcome_image
        self._outcome_of: tuple | None = None  # (obs_history, chunk) of the last chunk, painted on demand
        self._outcome_image: np.ndarray | None = None
        self.n_obs_steps = policy.config.n_obs_steps
        self.n_action_steps = n_action_steps or policy.config.n_action_steps
        self.seed = seed
        self.generator = torch.Generator().manual_seed(seed)
        self.scheduler = policy.make_scheduler()

    @property
    def last_outcome_image(self) -> np.ndarray | None:
        """The picture of the last chunk's predicted outcome (``outcome_image``), or None without one."""
        if self.outcome_image is None or self._outcome_of is None:
            return None
        if self._outcome_image is None:
            self._outcome_image = self.outcome_image(*self._outcome_of)
        return self._outcome_image

    @property
    def last_chunk(self) -> torch.Tensor | None:
        """The last ``predict_chunk``'s sampled chunk, normalised as the policy samples it ``(B, H, A)``
        (what a dynamics model reads), or None before the first."""
        return None if self._outcome_of is None else self._outcome_of[1]

    def reset(self, num_envs: int, episodes: Any = None) -> None:
        """A new batch of ``num_envs`` rollouts: the sampling noise starts again from ``seed``; ``episodes``
        (the harness's ``EpisodeStart``: seeds and first observations) goes to the guide factory and
        whatever else keeps per-episode state (:meth:`episode_listeners`)."""
        self.generator = torch.Generator().manual_seed(self.seed)
        if episodes is not None:
            for listener in self.episode_listeners():
                start_episodes(listener, episodes)

    def keep_envs(self, rows: np.ndarray) -> None:
        """The batch now holds only the envs ``rows`` of the current one (the harness compacted it): the
        next ``predict_chunk`` gets their histories only, and per-env state narrows to them."""
        for listener in self.episode_listeners():
            keep_envs(listener, rows)

    def episode_listeners(self) -> list[Any]:
        """The parts told when episodes start (subclasses add their goal or score sources)."""
        return [self.guide_factory]

    def predict_chunk(self, obs_history: dict[str, np.ndarray]) -> np.ndarray:
        guide = self.guide_factory(obs_history) if self.guide_factory is not None else None
        features = self.obs_transform(obs_history) if self.obs_transform else obs_history
        chunk = self.policy.sample(features, guide, self.sampler_config, self.generator, scheduler=self.scheduler)
        self._outcome_of, self._outcome_image = (obs_history, chunk), None
        actions = self.policy.unnormalize_actions(chunk).cpu().numpy()
        return self.to_env_actions(actions, obs_history) if self.to_env_actions else actions
