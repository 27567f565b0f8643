"""Touch-cubes geometry, agent-relative actions, the vectorised rasteriser and scene sampling."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .config import STATE_DIM, TouchCubesConfig, _PALETTE


def box_distance(points: np.ndarray, centres: np.ndarray, half_size: float) -> np.ndarray:
    """Euclidean distance from points (B, 2) to axis-aligned squares centred at (B, K, 2) -> (B, K).

    Zero inside a square. A disc of radius r touches a square iff box_distance <= r.
    """
    outside = np.maximum(np.abs(points[:, None, :] - centres) - half_size, 0.0)  # (B, K, 2)
    return np.sqrt((outside**2).sum(-1))


def _check_pos_like(rel: np.ndarray, pos: np.ndarray) -> np.ndarray:
    if rel.shape[-1:] != (2,) or pos.shape[-1:] != (2,):
        raise ValueError(f"actions and positions must end in an xy axis of size 2, got {rel.shape} and {pos.shape}")
    if pos.ndim == rel.ndim - 1:  # (B, 2) positions for (B, horizon, 2) chunks
        pos = pos[..., None, :]
    if pos.ndim != rel.ndim or not all(p in (1, r) for p, r in zip(pos.shape, rel.shape)):
        raise ValueError(f"positions {pos.shape} do not broadcast against actions {rel.shape}")
    return pos


def relative_to_absolute(rel: np.ndarray, pos: np.ndarray, scale: float = 0.85) -> np.ndarray:
    """Absolute targets from agent-relative ones: target = pos + scale * rel.

    ``pos`` is the agent position at chunk start, (..., 2) for (..., 2) actions or (B, 2) for
    (B, horizon, 2) chunks. ``scale`` maps the relative range [-1, 1] to displacements of up to
    0.85 units, enough for a 16-step chunk at the expert's 0.05 units/step with room to spare.
    """
    rel = np.asarray(rel, dtype=np.float32)
    pos = _check_pos_like(rel, np.asarray(pos, dtype=np.float32))
    return (pos + np.float32(scale) * rel).astype(np.float32)


def absolute_to_relative(target: np.ndarray, pos: np.ndarray, scale: float = 0.85) -> np.ndarray:
    """Inverse of relative_to_absolute: rel = (target - pos) / scale."""
    target = np.asarray(target, dtype=np.float32)
    pos = _check_pos_like(target, np.asarray(pos, dtype=np.float32))
    return ((target - pos) / np.float32(scale)).astype(np.float32)


def render_states(states: np.ndarray, config: TouchCubesConfig | None = None) -> np.ndarray:
    """Rasterise states (B, 12) (or one state (12,)) to uint8 images (B, S, S, 3) (or (S, S, 3)).

    Works for any state, e.g. a hand-made "agent touching red" state for a goal image. Pixel
    (row i, col j) samples the point x = -1 + (j + 0.5) 2/S, y = 1 - (i + 0.5) 2/S (row 0 on top).
    Squares and the disc are separable tests, so each object costs two (B, S) tests and one
    (B, S, S) outer AND; colours come from one palette gather.
    """
    cfg = config or TouchCubesConfig()
    states = np.asarray(states, dtype=np.float32)
    single = states.ndim == 1
    if states.shape[-1] != STATE_DIM or states.ndim not in (1, 2):
        raise ValueError(f"states must have shape (12,) or (B, 12) (see module docstring), got {states.shape}")
    states = states[None] if single else states
    S = cfg.image_size
    coords = (np.arange(S, dtype=np.float32) + 0.5) * (2.0 / S) - 1.0  # (S,) pixel-centre x of each column
    xs, ys = coords, -coords  # row i has y = -coords[i]
    pos = states[:, 0:2]
    centres = states[:, 4:12].reshape(-1, 4, 2)
    h = np.float32(cfg.square_half_size)

    index = np.zeros((states.shape[0], S, S), dtype=np.uint8)  # (B, S, S) palette index
    for k in range(4):
        in_cols = np.abs(xs[None, :] - centres[:, k, 0:1]) <= h  # (B, S)
        in_rows = np.abs(ys[None, :] - centres[:, k, 1:2]) <= h  # (B, S)
        mask = in_rows[:, :, None] & in_cols[:, None, :]  # (B, S, S)
        index[mask] = k + 1
    dx2 = (xs[None, :] - pos[:, 0:1]) ** 2  # (B, S)
    dy2 = (ys[None, :] - pos[:, 1:2]) ** 2  # (B, S)
    disc = dy2[:, :, None] + dx2[:, None, :] <= np.float32(cfg.agent_draw_radius) ** 2  # (B, S, S)
    index[disc] = 5  # agent drawn last, on top
    images = np.take(_PALETTE, index, axis=0)  # (B, S, S, 3); take is ~4x faster than _PALETTE[index]
    return images[0] if single else images


def render_state(state: np.ndarray, config: TouchCubesConfig | None = None) -> np.ndarray:
    """One state (12,) -> image (S, S, 3) uint8. See render_states."""
    state = np.asarray(state)
    if state.shape != (STATE_DIM,):
        raise ValueError(f"state must have shape (12,), got {state.shape}; use render_states for batches")
    return render_states(state, config)


def sample_scenes(seeds: Sequence[int], config: TouchCubesConfig) -> tuple[np.ndarray, np.ndarray]:
    """Agent starts (B, 2) and square centres (B, 4, 2), one seeded scene per seed.

    Rejection sampling of all 5 points jointly (uniform over valid scenes): candidate scenes are
    drawn 64 at a time from ``np.random.default_rng(seed)`` and the first valid one is kept, so a
    scene depends only on its seed and the config.
    """
    starts = np.empty((len(seeds), 2), dtype=np.float64)
    centres = np.empty((len(seeds), 4, 2), dtype=np.float64)
    iu = np.triu_indices(5, k=1)
    for b, seed in enumerate(seeds):
        rng = np.random.default_rng(int(seed))
        for _ in range(10_000):
            pts = rng.uniform(-config.spawn_extent, config.spawn_extent, size=(64, 5, 2))
            dist = np.linalg.norm(pts[:, :, None, :] - pts[:, None, :, :], axis=-1)[:, iu[0], iu[1]]  # (64, 10)
            ok = np.flatnonzero((dist >= config.min_separation).all(axis=1))
            if ok.size:
                starts[b], centres[b] = pts[ok[0], 0], pts[ok[0], 1:]
                break
        else:
            raise RuntimeError(f"no scene with min_separation {config.min_separation} found for seed {seed}")
    return starts, centres


def _clip_norm(v: np.ndarray, max_norm: float) -> np.ndarray:
    norm = np.sqrt((v**2).sum(-1, keepdims=True))
    return v * np.minimum(1.0, max_norm / np.maximum(norm, 1e-12))
