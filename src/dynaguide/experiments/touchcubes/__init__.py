"""The touch-cubes experiment (paper App. A.1): a base policy that goes to any of four coloured
squares, steered to the one we ask for — by the paper's toy method (an outcome classifier) and by
the general latent dynamics model with goal images.

Pipeline, each step resumable and written under ``ToyConfig.root``::

    collect        train.hdf5 (scripted demos, balanced colours), heldout.hdf5 (goal images)
    policy/        reference diffusion policy on the demos (agent-relative targets, state features)
    classifier/    outcome classifier p(colour | o, a^k), noise-augmented
    encoder/       convolutional autoencoder on the demo frames (the latent guidance space)
    dynamics/      latent dynamics model: autoencoder tokens of o_t + agent position + chunk -> final frame
    evaluate       results.json, plot, GIF for every run of `toy_runs`

Observation features: the policy sees the square layout relative to the agent (privileged state,
`rel_state`) and the agent position; the dynamics model and goal images work on pixels.
"""

from ...baselines.classifier import load_classifier
from ...baselines.gc import GOAL_MODES
from ...envs.touchcubes import BEHAVIOURS, TouchCubesConfig, TouchCubesVecEnv
from .config import (
    FEATURE_KEY,
    OBSERVATIONS,
    RELATIVE_SCALE,
    GUIDED_REPEATS,
    ToyConfig,
    rel_state,
    obs_features,
    window_features,
    to_env_actions,
    classifier_features,
    GOAL_KEY,
    GOAL_DROPOUT,
)
from .pipeline import (
    collect,
    policy_config,
    windows,
    train_toy_policy,
    train_goal_policy,
    train_classifier,
    train_encoder,
    load_toy_encoder,
    encode_frames,
    dynamics_data,
    dynamics_config,
    train_toy_dynamics,
    goal_latents,
    TRAIN_STEPS,
    DEFAULT_TRAIN_STEPS,
)
from .goals import (
    SIDES,
    SCENE_TARGETS,
    latent_goal_set,
    observed_goal_images,
    observed_goal_source,
    scene_goal_images,
    scene_goal_source,
    scene_target_colours,
    scene_target_goals,
)
from .runs import (
    classifier_guide_factory,
    scene_target_success,
    square_centre,
    class_weights,
    GOAL_KINDS,
    TOY_METHODS,
    ToyRun,
    default_runs,
    baseline_runs,
    ToyModels,
    make_runner,
    evaluate,
    method_column,
    comparison,
)
from .commands import cmd_train, cmd_evaluate, add_commands

__all__ = [
    "load_classifier",
    "GOAL_MODES",
    "RELATIVE_SCALE",
    "GUIDED_REPEATS",
    "ToyConfig",
    "rel_state",
    "obs_features",
    "FEATURE_KEY",
    "OBSERVATIONS",
    "window_features",
    "to_env_actions",
    "classifier_features",
    "GOAL_KEY",
    "GOAL_DROPOUT",
    "collect",
    "policy_config",
    "windows",
    "train_toy_policy",
    "train_goal_policy",
    "train_classifier",
    "train_encoder",
    "load_toy_encoder",
    "encode_frames",
    "dynamics_data",
    "dynamics_config",
    "train_toy_dynamics",
    "goal_latents",
    "TRAIN_STEPS",
    "DEFAULT_TRAIN_STEPS",
    "classifier_guide_factory",
    "scene_goal_source",
    "observed_goal_images",
    "observed_goal_source",
    "SCENE_TARGETS",
    "scene_target_colours",
    "scene_target_goals",
    "scene_target_success",
    "square_centre",
    "class_weights",
    "SIDES",
    "scene_goal_images",
    "latent_goal_set",
    "TOY_METHODS",
    "GOAL_KINDS",
    "ToyRun",
    "default_runs",
    "baseline_runs",
    "ToyModels",
    "make_runner",
    "evaluate",
    "method_column",
    "comparison",
    "cmd_train",
    "cmd_evaluate",
    "add_commands",
    "BEHAVIOURS",
    "TouchCubesConfig",
    "TouchCubesVecEnv",
]
