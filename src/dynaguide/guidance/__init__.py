"""The method: goal sets and the Eq. 2 metric, guides (scale·∇d), and the guided sampler (Eq. 3, Alg. 1).

Depends on torch and diffusers schedulers only.
"""

from .goals import GoalSet, pairwise_distance
from .guide import Guide, ObjectiveGuide, classifier_objective, dynamics_objective
from .parameterization import from_epsilon, to_epsilon
from .sampler import SamplerConfig, Trace, TraceStep, guided_sample

__all__ = [
    "GoalSet", "pairwise_distance", "Guide", "ObjectiveGuide", "classifier_objective", "dynamics_objective",
    "from_epsilon", "to_epsilon", "SamplerConfig", "Trace", "TraceStep", "guided_sample",
]
