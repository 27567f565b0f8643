"""The reference diffusion policy: config, model, training, and the runner the evaluation harness calls."""

from .configuration_policy import PolicyConfig
from .modeling_policy import ReferencePolicy
from .runner import PolicyRunner
from .training import load_policy, train_policy

__all__ = ["PolicyConfig", "ReferencePolicy", "PolicyRunner", "load_policy", "train_policy"]
