"""A VecEnv wrapper that records every episode it runs: observations, executed actions, first behaviour.

For data collected *by a policy* rather than by an expert (e.g. steered rollouts to distil, see
``dynaguide.policy.distill``). Episodes follow the episode store's convention (docs/interfaces.md):
frame t is observed before action t, and the frame after the last action ends the episode with that
action repeated, so ``T`` frames and ``T`` actions. A filler env of a partial last batch repeats a
real env's seed; its episode is recorded like any other (drop repeated seeds where that matters).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .stats import INVALID, NO_BEHAVIOUR


@dataclass
class RecordedEpisode:
    """One recorded episode.

    Attributes:
        seed: the env's reset seed.
        label: its first behaviour (``"invalid"`` if its state broke), or ``"none"``.
        obs: key -> ``(T, ...)`` arrays.
        actions: ``(T, action_dim)`` float32, the last one repeated for the final frame.
    """

    seed: int
    label: str
    obs: dict[str, np.ndarray]
    actions: np.ndarray


class RecordingVecEnv:
    """Wraps a VecEnv (``num_envs``, ``max_steps``, ``behaviours``, ``reset``, ``step``, ``render``) and
    appends each finished episode to ``episodes``; an episode still running when the next ``reset``
    comes (it ran to the harness's horizon) is closed then, or by :meth:`flush`."""

    def __init__(self, env) -> None:
        self.env = env
        self.num_envs, self.max_steps, self.behaviours = env.num_envs, env.max_steps, tuple(env.behaviours)
        self.reports_invalid = bool(getattr(env, "reports_invalid", False))
        self.episodes: list[RecordedEpisode] = []
        self._open: list[dict | None] = []

    def reset(self, seeds):
        self.flush()
        obs = self.env.reset(seeds)
        self._open = [
            {"seed": int(s), "label": None, "frames": [{k: v[i].copy() for k, v in obs.items()}], "actions": []}
            for i, s in enumerate(seeds)
        ]
        return obs

    def step(self, actions: np.ndarray):
        obs, done, found = self.env.step(actions)
        for i, episode in enumerate(self._open):
            if episode is None:
                continue
            episode["actions"].append(np.asarray(actions[i], np.float32).copy())
            episode["frames"].append({k: v[i].copy() for k, v in obs.items()})
            if found[i] is not None and (episode["label"] is None or found[i] == INVALID):
                episode["label"] = found[i]
            if done[i]:
                self._close(i)
        return obs, done, found

    def render(self) -> np.ndarray:
        return self.env.render()

    def flush(self) -> None:
        """Close every episode still running (e.g. at the end of an evaluation)."""
        for i in range(len(self._open)):
            self._close(i)

    def _close(self, i: int) -> None:
        episode = self._open[i]
        if episode is None:
            return
        self._open[i] = None
        if not episode["actions"]:
            return  # reset but never stepped: no transition to learn from
        actions = np.stack(episode["actions"] + episode["actions"][-1:])  # the final frame repeats the last action
        obs = {k: np.stack([f[k] for f in episode["frames"]]) for k in episode["frames"][0]}
        self.episodes.append(RecordedEpisode(episode["seed"], episode["label"] or NO_BEHAVIOUR, obs, actions))

    def __getattr__(self, name: str):  # anything else (set_targets, close, states, …) is the wrapped env's
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)
