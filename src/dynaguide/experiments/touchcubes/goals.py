"""The toy's goal images and goal sources: demo-final banks, per-scene renders, per-scene targets, and
goals read off the observed frame.

- ``latent_goal_set``: the held-out demo finals' latents per colour (the CALVIN protocol's goals).
- ``scene_goal_images`` / ``scene_goal_source``: renders of the *current* layout with the agent touching
  the square from each side (privileged: they are rendered from the scene state).
- ``scene_target_goals``: the same renders of a square each scene picks for itself (``SCENE_TARGETS``).
- ``observed_goal_images`` / ``observed_goal_source``: no privileged state — the square is found by its
  colour in the first observed frame and the agent disc is pasted beside it.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
import torch

from ...envs.touchcubes import BEHAVIOURS, TouchCubesConfig
from ...guidance import EpisodeGoals, GoalSet


SIDES = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]], dtype=np.float32)


def scene_goal_images(states: np.ndarray, colour: str, config: TouchCubesConfig | None = None) -> np.ndarray:
    """(B, 12) states -> (B, 4, H, W, 3): each scene with the agent touching ``colour``'s square from each side.

    The CALVIN-like case of fixed objects: goal images that show the *current* layout (privileged
    scene state), unlike held-out demo finals whose squares sit elsewhere.
    """
    from ...envs.touchcubes import render_states

    config = config or TouchCubesConfig()
    c = BEHAVIOURS.index(colour)
    centres = states[:, 4 + 2 * c : 6 + 2 * c]  # (B, 2)
    reach = config.square_half_size + 0.9 * config.agent_radius
    goal = np.repeat(states[:, None], len(SIDES), axis=1).copy()  # (B, 4, 12)
    goal[..., 0:2] = centres[:, None] + reach * SIDES[None]
    goal[..., 2:4] = 0.0
    images = render_states(goal.reshape(-1, states.shape[1]), config)
    return images.reshape(states.shape[0], len(SIDES), *images.shape[1:])


def latent_goal_set(latents: dict[str, torch.Tensor], seek=(), avoid=(), sigma: float = GoalSet.sigma) -> GoalSet:
    pos = torch.cat([latents[c] for c in seek]) if seek else None
    neg = torch.cat([latents[c] for c in avoid]) if avoid else None
    return GoalSet(pos, neg, sigma=sigma)


def scene_goal_source(embed_goals: Callable, seek=(), avoid=(), sigma: float = GoalSet.sigma) -> Callable:
    """``obs_history -> GoalSet``: per-scene goal renders of the sought / avoided colours (see
    :func:`scene_goal_images`), embedded with ``embed_goals`` (frames -> latents), ``(B, 4·colours, …)`` per sample."""

    def embed(state: np.ndarray, colours) -> torch.Tensor | None:
        if not colours:
            return None
        banks = []
        for c in colours:
            images = scene_goal_images(state, c)  # (B, 4, H, W, 3)
            with torch.no_grad():
                latents = embed_goals(images.reshape(-1, *images.shape[2:]))  # (B·4, N, D)
            banks.append(latents.view(state.shape[0], len(SIDES), *latents.shape[1:]))
        return torch.cat(banks, dim=1)

    cache: dict[bytes, GoalSet] = {}

    def goals(obs_history: dict[str, np.ndarray]) -> GoalSet:
        state = obs_history["state"][:, -1]
        # the renders depend only on the square centres, which never move within an episode: a batch's
        # goals are computed at its first chunk and reused (bit for bit the same) until the scenes change
        key = np.ascontiguousarray(state[:, 4:12]).tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = GoalSet(embed(state, seek), embed(state, avoid), sigma=sigma, per_sample=True)
        return cache[key]

    return goals


# Per-scene targets: states (B, 12) -> the colour index each scene seeks, from where the agent starts.
def _start_distances(states: np.ndarray) -> np.ndarray:
    centres = states[:, 4:12].reshape(-1, len(BEHAVIOURS), 2)
    return np.linalg.norm(centres - states[:, None, 0:2], axis=-1)  # (B, 4)


SCENE_TARGETS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "furthest": lambda states: _start_distances(states).argmax(axis=1),  # the square furthest from the start
    "nearest": lambda states: _start_distances(states).argmin(axis=1),
}


def check_scene_target(target: str) -> None:
    if target not in SCENE_TARGETS:
        raise ValueError(f"unknown scene target {target!r}; choose one of {list(SCENE_TARGETS)}.")


def scene_target_colours(states: np.ndarray, target: str) -> list[str]:
    """The colour each scene's ``target`` (a key of ``SCENE_TARGETS``) names, from its (B, 12) states."""
    check_scene_target(target)
    return [BEHAVIOURS[i] for i in SCENE_TARGETS[target](np.asarray(states))]


def scene_target_goals(embed_goals: Callable, target: str, sigma: float = GoalSet.sigma) -> EpisodeGoals:
    """Goals chosen per scene when its episode starts: env b seeks ``target``'s colour of its own scene
    (e.g. "furthest"), shown by the renders of :func:`scene_goal_images`; built once per episode
    from the first observation's ``state`` and reused at every chunk. ``chosen``: the colours."""
    check_scene_target(target)  # an unknown target fails here, not mid-rollout

    def build(episodes) -> tuple[GoalSet, list[str]]:
        states = np.asarray(episodes.obs["state"])
        colours = scene_target_colours(states, target)
        images: list = [None] * len(states)
        for c in sorted(set(colours)):  # one render call per colour
            rows = [b for b, chosen in enumerate(colours) if chosen == c]
            for b, frames in zip(rows, scene_goal_images(states[rows], c)):
                images[b] = frames  # (4, H, W, 3): env b touching its square from each side
        images = np.stack(images)
        with torch.no_grad():
            latents = embed_goals(images.reshape(-1, *images.shape[2:]))
        bank = latents.view(len(states), len(SIDES), *latents.shape[1:])
        return GoalSet(bank, None, sigma=sigma, per_sample=True), colours

    return EpisodeGoals(build)


def observed_goal_images(images: np.ndarray, colour: str, config: TouchCubesConfig | None = None) -> np.ndarray:
    """(B, S, S, 3) observed frames -> (B, 4, S, S, 3): each frame with the agent pasted beside ``colour``'s
    square on each side, found from the pixels alone (no scene state).

    The square is the bounding box of the pixels of its colour (its centre to within half a pixel);
    the agent disc is painted over with the background and drawn again, in the renderer's colour and
    size, where :func:`scene_goal_images` would place it. An agent that covers a square's edge at the
    first frame shifts that square's centre by the covered part (rare at a reset; the renders of the
    true layout, ``scene_goal_images``, are the privileged reference).
    """
    from ...envs.touchcubes import AGENT_COLOUR, BACKGROUND_COLOUR, SQUARE_COLOURS

    config = config or TouchCubesConfig()
    images = np.asarray(images)
    if images.ndim != 4 or images.shape[-1] != 3 or images.dtype != np.uint8:
        raise ValueError(f"images must be (B, S, S, 3) uint8 observed frames, got {images.shape} {images.dtype}.")
    size = images.shape[1]
    coords = (np.arange(size, dtype=np.float32) + 0.5) * (2.0 / size) - 1.0  # pixel centres, as render_states
    reach = config.square_half_size + 0.9 * config.agent_radius
    square = np.all(images == SQUARE_COLOURS[BEHAVIOURS.index(colour)], axis=-1)  # (B, S, S)
    cleared = images.copy()
    cleared[np.all(images == AGENT_COLOUR, axis=-1)] = BACKGROUND_COLOUR
    out = np.repeat(cleared[:, None], len(SIDES), axis=1)  # (B, 4, S, S, 3)
    for b in range(len(images)):
        rows, cols = np.nonzero(square[b])
        if rows.size == 0:
            raise ValueError(f"observed frame {b} shows no {colour} square: it cannot be the goal of this scene.")
        centre = np.array(
            [(coords[cols.min()] + coords[cols.max()]) / 2, -(coords[rows.min()] + coords[rows.max()]) / 2]
        )
        for k, side in enumerate(SIDES):
            x, y = centre + reach * side
            disc = (coords[None, :] - x) ** 2 + (-coords[:, None] - y) ** 2 <= np.float32(config.agent_draw_radius) ** 2
            out[b, k][disc] = AGENT_COLOUR
    return out


def observed_goal_source(embed_goals: Callable, seek=(), avoid=(), sigma: float = GoalSet.sigma) -> EpisodeGoals:
    """Goals read off each env's first observed frame (:func:`observed_goal_images`) of the sought /
    avoided colours, embedded once per episode with ``embed_goals``: ``(B, 4·colours, …)`` per sample."""

    def build(episodes) -> GoalSet:
        frames = np.asarray(episodes.obs["image"])

        def bank(colours):
            if not colours:
                return None
            images = np.concatenate([observed_goal_images(frames, c) for c in colours], axis=1)  # (B, 4·n, …)
            with torch.no_grad():
                latents = embed_goals(images.reshape(-1, *images.shape[2:]))
            return latents.view(len(frames), images.shape[1], *latents.shape[1:])

        return GoalSet(bank(seek), bank(avoid), sigma=sigma, per_sample=True)

    return EpisodeGoals(build)
