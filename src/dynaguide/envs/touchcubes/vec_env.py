"""TouchCubesVecEnv: many touch-cubes envs stepped together with numpy (the VecEnv protocol)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .config import ACTION_DIM, NONE, STATE_DIM, TouchCubesConfig
from .geometry import _clip_norm, box_distance, render_states, sample_scenes

from .config import BEHAVIOURS


class TouchCubesVecEnv:
    """``num_envs`` touch-cubes envs stepped together (the VecEnv protocol of docs/interfaces.md).

    Physics, detection and rendering are numpy over the env axis; the only python loop is over the
    ``substeps`` of one control step.

    Attributes:
        num_envs, max_steps, behaviours: as the protocol says.
        done: (num_envs,) bool, episode finished.
        left_arena: (num_envs,) bool, finished by leaving the arena.
        labels: per env the episode's label once done ("none" for timeout / leaving), None while running.
        elapsed_steps: (num_envs,) int, control steps taken.
    """

    def __init__(self, num_envs: int, config: TouchCubesConfig | None = None):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        self.config = config or TouchCubesConfig()
        self.num_envs = int(num_envs)
        self.max_steps = self.config.max_steps
        self.behaviours = BEHAVIOURS
        self._pos: np.ndarray | None = None

    # -- state ----------------------------------------------------------------------------------

    @property
    def states(self) -> np.ndarray:
        """(num_envs, 12) float32 privileged state (layout in the module docstring)."""
        self._require_reset()
        return np.concatenate([self._pos, self._vel, self._centres.reshape(self.num_envs, 8)], axis=1).astype(
            np.float32
        )

    def _require_reset(self) -> None:
        if self._pos is None:
            raise RuntimeError("call reset(seeds) or reset_to_states(states) before stepping or observing")

    def reset(self, seeds: Sequence[int]) -> dict[str, np.ndarray]:
        """New scenes, one per seed (deterministic in the seed). Returns the first observations."""
        seeds = list(seeds)
        if len(seeds) != self.num_envs:
            raise ValueError(f"reset needs one seed per env: got {len(seeds)} seeds for {self.num_envs} envs")
        starts, centres = sample_scenes(seeds, self.config)
        states = np.concatenate([starts, np.zeros_like(starts), centres.reshape(-1, 8)], axis=1)
        return self.reset_to_states(states)

    def reset_to_states(self, states: np.ndarray) -> dict[str, np.ndarray]:
        """Start episodes from given states (num_envs, 12), e.g. an agent placed next to a square."""
        states = np.asarray(states, dtype=np.float64)
        if states.shape != (self.num_envs, STATE_DIM) or not np.all(np.isfinite(states)):
            raise ValueError(f"states must be finite with shape ({self.num_envs}, {STATE_DIM}), got {states.shape}")
        self._pos = states[:, 0:2].copy()
        self._vel = states[:, 2:4].copy()
        self._centres = states[:, 4:12].reshape(self.num_envs, 4, 2).copy()
        self.done = np.zeros(self.num_envs, dtype=bool)
        self.left_arena = np.zeros(self.num_envs, dtype=bool)
        self.elapsed_steps = np.zeros(self.num_envs, dtype=np.int64)
        self.labels: list[str | None] = [None] * self.num_envs
        return self.observe()

    def observe(self) -> dict[str, np.ndarray]:
        """Observation batch of the current states."""
        states = self.states
        return {"image": render_states(states, self.config), "agent_pos": states[:, 0:2].copy(), "state": states}

    def render(self) -> np.ndarray:
        """(num_envs, S, S, 3) uint8 images of the current states."""
        return render_states(self.states, self.config)

    # -- dynamics -------------------------------------------------------------------------------

    def _check_actions(self, actions: Any) -> np.ndarray:
        actions = np.asarray(actions)
        expected = (self.num_envs, ACTION_DIM)
        if actions.shape != expected:
            raise ValueError(
                f"actions must have shape {expected} (num_envs, xy target in [-1, 1]), got {actions.shape}"
            )
        if not np.issubdtype(actions.dtype, np.number):
            raise ValueError(f"actions must be numeric with shape {expected}, got dtype {actions.dtype}")
        actions = actions.astype(np.float64)
        bad = ~np.isfinite(actions).all(axis=1) & ~self.done  # finished envs may send anything
        if bad.any():
            raise ValueError(
                f"actions for envs {np.flatnonzero(bad).tolist()} contain NaN/inf; expected finite {expected}"
            )
        return actions

    def step(self, actions: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray, list[str | None]]:
        """Apply one target per env for one control step.

        Returns obs batch, done (num_envs,) bool, and the behaviour first detected at this step per
        env (None if none). Finished envs ignore their actions and return done=True, None.
        """
        self._require_reset()
        targets = self._check_actions(actions)
        # Targets outside the arena are clipped to its edge (the action space is [-1, 1]^2).
        targets = np.clip(np.nan_to_num(targets), -1.0, 1.0)
        cfg = self.config
        dt = cfg.control_dt / cfg.substeps
        active = ~self.done
        touched = np.full(self.num_envs, -1, dtype=np.int64)
        left_arena = np.zeros(self.num_envs, dtype=bool)
        for _ in range(cfg.substeps):
            live = active & (touched < 0) & ~left_arena  # (B,)
            if not live.any():
                break
            # PD law (Push-T): acc = kp (target - pos) - kd vel, norm-clipped; semi-implicit Euler.
            acc = _clip_norm(cfg.kp * (targets - self._pos) - cfg.kd * self._vel, cfg.max_accel)
            vel = _clip_norm(self._vel + acc * dt, cfg.max_speed)
            pos = self._pos + vel * dt
            self._vel = np.where(live[:, None], vel, self._vel)
            self._pos = np.where(live[:, None], pos, self._pos)
            # First touch: disc overlaps a square (box distance <= radius); nearest square wins a tie.
            dist = box_distance(self._pos, self._centres, cfg.square_half_size)  # (B, 4)
            hit = live[:, None] & (dist <= cfg.agent_radius)
            any_hit = hit.any(axis=1)
            touched = np.where(any_hit, np.argmin(np.where(hit, dist, np.inf), axis=1), touched)
            left_arena |= live & ~any_hit & (np.abs(self._pos) > 1.0).any(axis=1)

        self.elapsed_steps[active] += 1
        timeout = active & (self.elapsed_steps >= self.max_steps)
        finished = active & ((touched >= 0) | left_arena | timeout)
        behaviour: list[str | None] = [None] * self.num_envs
        for b in np.flatnonzero(finished):
            if touched[b] >= 0:
                behaviour[b] = BEHAVIOURS[touched[b]]
            self.labels[b] = behaviour[b] or NONE
        self.done = self.done | finished
        self.left_arena = self.left_arena | left_arena
        return self.observe(), self.done.copy(), behaviour
