"""The reference diffusion policy: config, model, training, and the runner the evaluation harness calls."""

from .configuration_policy import PolicyConfig
from .modeling_policy import DiffusionPolicy
from .runner import PolicyRunner
from .training import load_policy, train_policy

__all__ = ["PolicyConfig", "DiffusionPolicy", "PolicyRunner", "load_policy", "train_policy"]
