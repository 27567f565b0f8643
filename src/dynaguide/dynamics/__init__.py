"""The latent dynamics model (Eq. 1): configuration, model, noise-augmented training, diagnostics."""

from .configuration_dynamics import DynamicsConfig
from .diagnostics import action_sensitivity, error_by_progress
from .encoded import EncodedDynamics, load_dynamics, load_dynamics_model
from .modeling_dynamics import DynamicsContext, LatentDynamicsModel
from .training import DynamicsData, noise_augment, train_dynamics

__all__ = [
    "DynamicsConfig",
    "DynamicsContext",
    "LatentDynamicsModel",
    "EncodedDynamics",
    "load_dynamics",
    "load_dynamics_model",
    "DynamicsData",
    "noise_augment",
    "train_dynamics",
    "action_sensitivity",
    "error_by_progress",
]
