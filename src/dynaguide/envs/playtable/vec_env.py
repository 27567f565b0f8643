"""``PlayTableVecEnv``: a batch of play-table envs behind the VecEnv protocol (docs/interfaces.md).

All envs share one ``MjModel`` and one offscreen renderer (one GL context); each has its own
``MjData``. Stepping is a plain loop: the per-env cost is a few milliseconds of MuJoCo and
rendering, so vectorising the Python around it would buy nothing.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .config import BEHAVIOURS, PlayTableConfig
from .env import ACTION_DIM, PlayTableEnv, SceneRenderer, build_model, check_action


class PlayTableVecEnv:
    """``num_envs`` play-table envs stepped in lockstep.

    Args:
        num_envs: batch size.
        config: shared configuration (``max_steps`` is the rollout horizon; rollouts stop at the
            first behaviour when ``stop_at_first_behaviour``).
        targets: optional target behaviour per env (or one for all): the targeted part is reset
            where its behaviour is possible (CALVIN evaluation protocol). Can be changed per reset.
    """

    behaviours: tuple[str, ...] = BEHAVIOURS
    action_dim: int = ACTION_DIM
    reports_invalid: bool = True  # step may report "invalid" (see PlayTableEnv.valid); the harness counts it

    def __init__(
        self,
        num_envs: int,
        config: PlayTableConfig | None = None,
        targets: str | Sequence[str | None] | None = None,
    ):
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        self.num_envs = int(num_envs)
        self.config = config or PlayTableConfig()
        self.max_steps = self.config.max_steps
        self.model = build_model(self.config)
        self._renderer = SceneRenderer(self.model, self.config.image_size)
        self.envs = [PlayTableEnv(self.config, model=self.model, renderer=self._renderer) for _ in range(self.num_envs)]
        self.targets = check_targets(targets, self.num_envs)
        self._last_obs: list[dict[str, np.ndarray]] | None = None

    def set_targets(self, targets: str | Sequence[str | None] | None) -> None:
        """The target behaviour per env (or one for all; None: unconstrained) used by every later ``reset``.

        For harnesses that reset through the plain ``reset(seeds)`` of the VecEnv protocol.
        """
        self.targets = check_targets(targets, self.num_envs)

    def reset(self, seeds: Sequence[int], targets: str | Sequence[str | None] | None = None) -> dict[str, np.ndarray]:
        """Reset every env with its own seed; returns the stacked observation batch."""
        seeds = check_seeds(seeds, self.num_envs)
        if targets is not None:
            self.set_targets(targets)
        self._last_obs = [
            env.reset(seed=int(s), options={"target": t})[0] for env, s, t in zip(self.envs, seeds, self.targets)
        ]
        return _stack(self._last_obs)

    def step(
        self, actions: np.ndarray, observe: bool = True
    ) -> tuple[dict[str, np.ndarray], np.ndarray, list[str | None]]:
        """``observe=False``: the caller will not look at this step's images (the rollout harness knows
        which frames a policy sees), so they are not rendered; the returned ones are stale."""
        if self._last_obs is None:
            raise RuntimeError("call reset(seeds) before step(actions)")
        actions = check_action(actions, batch=self.num_envs)
        done = np.zeros(self.num_envs, dtype=bool)
        behaviours: list[str | None] = [None] * self.num_envs
        for i, env in enumerate(self.envs):
            if env.done:  # finished envs ignore their actions
                done[i] = True
                continue
            self._last_obs[i], _, terminated, truncated, info = env.step(actions[i], render=observe)
            done[i] = terminated or truncated
            behaviours[i] = info["behaviour"]
        return _stack(self._last_obs), done, behaviours

    def render(self) -> np.ndarray:
        return np.stack([env.render() for env in self.envs])

    @property
    def valid(self) -> np.ndarray:
        """(num_envs,) bool: whether each env's current state is intact (``PlayTableEnv.valid``).
        An env whose state became invalid is done and reported the behaviour "invalid"."""
        return np.array([env.valid for env in self.envs], dtype=bool)

    @property
    def first_behaviours(self) -> list[str]:
        """Label of each env's rollout so far: its first behaviour, "invalid" if its state became
        invalid (whatever it did before), or "none"."""
        return [env.first_behaviour or "none" for env in self.envs]

    def close(self) -> None:
        self._renderer.close()


def check_targets(targets: str | Sequence[str | None] | None, num_envs: int) -> list[str | None]:
    """One target behaviour (or None) per env, from one for all or a list; unknown behaviours refused."""
    if targets is None or isinstance(targets, str):
        targets = [targets] * num_envs
    targets = list(targets)
    if len(targets) != num_envs:
        raise ValueError(f"targets must have one entry per env ({num_envs}), got {len(targets)}")
    for t in targets:
        if t is not None and t not in BEHAVIOURS:
            raise ValueError(f"unknown target behaviour {t!r}; expected one of {BEHAVIOURS} or None")
    return targets


def check_seeds(seeds: Sequence[int], num_envs: int) -> list[int]:
    seeds = list(seeds)
    if len(seeds) != num_envs:
        raise ValueError(f"reset needs one seed per env ({num_envs}), got {len(seeds)}")
    return seeds


def _stack(obs_list: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {k: np.stack([o[k] for o in obs_list]) for k in obs_list[0]}
