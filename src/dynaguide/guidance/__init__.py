"""The method: goal sets and the Eq. 2 metric, guides (∇d and its scale), the guided sampler (Eq. 3, Alg. 1), and
``DynaGuide``, the object that puts them together for a dynamics model and a goal set.

Depends on torch and diffusers schedulers only.
"""

from .goals import GoalSet, pairwise_distance
from .episode_goals import EpisodeGoals, keep_envs, start_episodes
from .guide import GradientGuide, Guide, ObjectiveGuide, classifier_objective, dynamics_gradient, dynamics_objective
from .parameterization import from_epsilon, to_epsilon
from .sampler import SamplerConfig, Trace, TraceStep, guided_sample
from .dynaguide import DynaGuide, GuidanceConfig, latest_context

__all__ = [
    "DynaGuide",
    "GuidanceConfig",
    "latest_context",
    "GoalSet",
    "EpisodeGoals",
    "start_episodes",
    "keep_envs",
    "pairwise_distance",
    "Guide",
    "ObjectiveGuide",
    "GradientGuide",
    "classifier_objective",
    "dynamics_objective",
    "dynamics_gradient",
    "from_epsilon",
    "to_epsilon",
    "SamplerConfig",
    "Trace",
    "TraceStep",
    "guided_sample",
]
