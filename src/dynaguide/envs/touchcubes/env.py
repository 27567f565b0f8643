"""TouchCubesEnv: the gymnasium.Env view of a one-env batch."""

from __future__ import annotations


import gymnasium as gym
import numpy as np

from .config import ACTION_DIM, NONE, STATE_DIM, TouchCubesConfig
from .vec_env import TouchCubesVecEnv


class TouchCubesEnv(gym.Env):
    """Single touch-cubes env with the gymnasium API (a one-env TouchCubesVecEnv underneath).

    ``step`` returns reward 0 (the env is a behaviour generator, not a task), ``terminated`` on a
    touch or on leaving the arena, ``truncated`` at max_steps, and ``info`` with
    ``behaviour`` (colour touched at this step or None) and ``label`` (episode label so far:
    "none" until a touch). ``reset(options={"state": (12,) array})`` starts from a given state.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, config: TouchCubesConfig | None = None, render_mode: str | None = None):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.config = config or TouchCubesConfig()
        self.render_mode = render_mode
        self._vec = TouchCubesVecEnv(1, self.config)
        S = self.config.image_size
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(ACTION_DIM,), dtype=np.float32)
        self.observation_space = gym.spaces.Dict(
            {
                "image": gym.spaces.Box(0, 255, shape=(S, S, 3), dtype=np.uint8),
                "agent_pos": gym.spaces.Box(-2.0, 2.0, shape=(2,), dtype=np.float32),
                "state": gym.spaces.Box(-np.inf, np.inf, shape=(STATE_DIM,), dtype=np.float32),
            }
        )

    @staticmethod
    def _unbatch(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {k: v[0] for k, v in obs.items()}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options and "state" in options:
            obs = self._vec.reset_to_states(np.asarray(options["state"])[None])
        else:
            # Same seed -> same scene as TouchCubesVecEnv.reset([seed]).
            scene_seed = seed if seed is not None else int(self.np_random.integers(2**63 - 1))
            obs = self._vec.reset([scene_seed])
        return self._unbatch(obs), {"label": NONE}

    def step(self, action):
        action = np.asarray(action)
        if action.shape != (ACTION_DIM,):
            raise ValueError(f"action must have shape ({ACTION_DIM},) (xy target in [-1, 1]), got {action.shape}")
        was_done = bool(self._vec.done[0])
        obs, _, behaviour = self._vec.step(action[None])
        # terminated: the episode reached an end state (touch, left the arena); truncated: time limit.
        terminated = bool(self._vec.done[0]) and (self._vec.labels[0] != NONE or bool(self._vec.left_arena[0]))
        truncated = bool(self._vec.done[0]) and not terminated
        if was_done:
            terminated, truncated = True, False
        info = {"behaviour": behaviour[0], "label": self._vec.labels[0] or NONE}
        return self._unbatch(obs), 0.0, terminated, truncated, info

    def render(self):
        if self.render_mode == "rgb_array":
            return self._vec.render()[0]
        return None
