"""The touch-cubes experiment's settings and the map between env observations / actions and the policy's."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ...envs.touchcubes import (
    ScriptedReacherConfig,
    absolute_to_relative,
    relative_to_absolute,
)
from ...training import TrainConfig


OBSERVATIONS = ("state", "pixels")  # ToyConfig.observation
FEATURE_KEY = "image_features"  # a pixel-observing policy's view: φ(frame) flattened
RELATIVE_SCALE = 0.85  # agent-relative action range: targets up to 0.85 units from the agent
GUIDED_REPEATS = 4  # M of every gradient-guided run (DynaGuide, classifier, itps), as in the paper


@dataclass
class ToyConfig:
    """Sizes of the toy pipeline (defaults: the committed results; `tiny()` for tests)."""

    root: str = "runs/touchcubes"
    train_episodes: int = 3000
    heldout_episodes: int = 400
    image_size: int = 64
    seed: int = 0
    expert: ScriptedReacherConfig = dataclasses.field(default_factory=ScriptedReacherConfig)  # the demos' paths
    # what the base policy observes besides its position: "state" = the squares' layout relative to the agent
    # (privileged); "pixels" = φ(64 px frame) through the frozen autoencoder, computed once for the dataset
    observation: str = "state"
    horizon: int = 16
    n_obs_steps: int = 2  # the policy's observation history (steps); the guides and the dynamics model see the latest
    n_action_steps: int = 8
    down_dims: tuple[int, ...] = (32, 64, 128)
    policy: TrainConfig = dataclasses.field(
        default_factory=lambda: TrainConfig(steps=32000, batch_size=64, lr=1e-3, warmup_steps=200, checkpoint_every=500)
    )
    classifier: TrainConfig = dataclasses.field(
        default_factory=lambda: TrainConfig(steps=6000, batch_size=256, lr=1e-3, ema_decay=None, checkpoint_every=2000)
    )
    encoder_steps: int = 1500
    dynamics: TrainConfig = dataclasses.field(
        default_factory=lambda: TrainConfig(steps=3000, batch_size=64, lr=1e-3, checkpoint_every=500)
    )
    dynamics_d_model: int = 128
    goals_per_target: int = 20

    def __post_init__(self):
        if self.observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {OBSERVATIONS}, got {self.observation!r}")

    @classmethod
    def tiny(cls, root: str) -> "ToyConfig":
        small = lambda steps, bs: TrainConfig(
            steps=steps, batch_size=bs, lr=2e-3, warmup_steps=5, checkpoint_every=steps, log_every=5
        )
        return cls(
            root=root,
            train_episodes=48,
            heldout_episodes=24,
            down_dims=(16, 32),
            policy=small(30, 16),
            classifier=small(30, 32),
            encoder_steps=20,
            dynamics=small(20, 16),
            dynamics_d_model=32,
            goals_per_target=4,
        )

    def path(self, name: str) -> Path:
        return Path(self.root) / name


# ---------------------------------------------------------------- features and action space
def rel_state(state: np.ndarray) -> np.ndarray:
    """(…, 12) privileged state -> (…, 10): the four square centres relative to the agent, and its velocity."""
    pos, vel, centres = state[..., 0:2], state[..., 2:4], state[..., 4:12]
    rel = centres - np.tile(pos, 4)
    return np.concatenate([rel, vel], axis=-1).astype(np.float32)


def obs_features(obs_history: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The policy's observation features from a raw observation history (B, n_obs, …)."""
    return {"agent_pos": obs_history["agent_pos"], "rel_state": rel_state(obs_history["state"])}


def window_features(batch: dict[str, Any]) -> dict[str, Any]:
    """A store window batch in the policy's terms: features + agent-relative action chunks."""
    pos_t = batch["obs/agent_pos"][:, -1]  # agent position when the chunk starts (B, 2)
    out = dict(batch)
    out["obs/rel_state"] = rel_state(batch["obs/state"])
    out["actions"] = absolute_to_relative(batch["actions"], pos_t, RELATIVE_SCALE)
    return out


def to_env_actions(actions: np.ndarray, obs_history: dict[str, np.ndarray]) -> np.ndarray:
    return np.clip(relative_to_absolute(actions, obs_history["agent_pos"][:, -1], RELATIVE_SCALE), -1, 1)


def classifier_features(agent_pos: np.ndarray, state: np.ndarray) -> np.ndarray:
    """(B, 12): agent position + relative layout of the latest frame."""
    return np.concatenate([agent_pos, rel_state(state)], axis=-1).astype(np.float32)


GOAL_KEY = "goal"  # the goal-conditioned baselines' goal: φ(goal frame) flattened, the same φ as the goal banks
GOAL_DROPOUT = 0.1  # both train with goal dropout, so "gc" is also the CFG baseline's network
