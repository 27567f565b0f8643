"""Rollout videos: tile recorded rollouts side by side with a caption strip, write a small GIF.

One tile per rollout::

    +---------+-----------+
    |  frame  | predicted |     env.render() at step t | policy.last_outcome_image (when present)
    +---------+-----------+
    | seed 7   t 12       |     caption strip; the label appears once the rollout has ended
    | -> switch_on        |     (green when it is the target, red otherwise)
    +---------------------+

Shorter rollouts hold their last frame until the longest one ends. GIFs use one global palette
(median cut over a sample of frames, no dithering), so static backgrounds compress well: 4
rollouts x 80 steps at 64 px are a few hundred kB.
"""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from dynaguide.atomic import atomic_write_bytes

from .rollout import RolloutResult, RolloutVideo

CAPTION_FONT_PX = 9
_LINE_PX = CAPTION_FONT_PX + 3
_GAP_PX = 2  # black gutter between tiles


def _font(size: int = CAPTION_FONT_PX) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # Pillow < 10.1 has only the fixed bitmap font
        return ImageFont.load_default()


def _check_frames(frames: np.ndarray, what: str) -> np.ndarray:
    if not isinstance(frames, np.ndarray) or frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[-1] != 3:
        raise ValueError(
            f"{what} must be a uint8 array (T, H, W, 3), got {type(frames).__name__} "
            f"{getattr(frames, 'dtype', '')} {getattr(frames, 'shape', '')}."
        )
    if len(frames) == 0:
        raise ValueError(f"{what} has no frames.")
    return frames


def _resize_height(frames: np.ndarray, height: int) -> np.ndarray:
    """Nearest-neighbour resize of (T, h, w, 3) to height ``height``, keeping the aspect ratio."""
    t, h, w, _ = frames.shape
    if h == height:
        return frames
    width = max(1, round(w * height / h))
    return np.stack([np.asarray(Image.fromarray(f).resize((width, height), Image.Resampling.NEAREST)) for f in frames])


def tile_rollouts(
    videos: Sequence[RolloutVideo], target: str | None = None, scale: int = 1, caption: bool = True
) -> np.ndarray:
    """Tile recorded rollouts side by side, one caption strip under each.

    Args:
        videos: recorded rollouts (``RolloutResult.videos``); frames may differ in length.
        target: the target label; the caption draws it green when a rollout reached it, red otherwise.
        scale: integer nearest-neighbour upscaling of the frames (captions stay the same size).
        caption: draw the caption strip (seed, step, and the label once the rollout ended).

    Returns:
        ``(T, H, W, 3)`` uint8 frames, ``T`` the longest rollout's length.
    """
    if not videos:
        raise ValueError("tile_rollouts() got no videos: record some with rollout(..., record_video=4).")
    if not isinstance(scale, int) or scale < 1:
        raise ValueError(f"scale must be an int >= 1, got {scale!r}.")
    tiles = []
    for v in videos:
        frames = _check_frames(v.frames, f"frames of seed {v.seed}")
        if scale > 1:
            frames = frames.repeat(scale, axis=1).repeat(scale, axis=2)
        if v.outcome_frames is not None:
            outcome = _check_frames(v.outcome_frames, f"outcome_frames of seed {v.seed}")
            if len(outcome) != len(frames):
                raise ValueError(f"seed {v.seed}: {len(outcome)} outcome frames for {len(frames)} frames.")
            outcome = _resize_height(outcome, frames.shape[1])
            gutter = np.zeros((*frames.shape[:2], 1, 3), np.uint8)
            frames = np.concatenate([frames, gutter, outcome], axis=2)
        tiles.append(frames)

    n_frames = max(len(t) for t in tiles)
    height = max(t.shape[1] for t in tiles)
    strip = 2 * _LINE_PX + 2 if caption else 0
    width = sum(t.shape[2] for t in tiles) + _GAP_PX * (len(tiles) - 1)
    out = np.zeros((n_frames, height + strip, width, 3), np.uint8)
    font = _font()
    x = 0
    for v, tile in zip(videos, tiles):
        h, w = tile.shape[1:3]
        # Hold the last frame once a rollout has ended: (T_i, ...) -> (n_frames, ...).
        held = np.concatenate([tile, np.repeat(tile[-1:], n_frames - len(tile), axis=0)])
        out[:, :h, x : x + w] = held
        if caption:
            for t in range(n_frames):
                out[t, height:, x : x + w] = _caption(v, t, len(tile), w, strip, target, font)
        x += w + _GAP_PX
    return out


def _caption(v: RolloutVideo, t: int, length: int, width: int, height: int, target: str | None, font) -> np.ndarray:
    """One caption strip (height, width, 3): seed and step; the label once the rollout ended."""
    image = Image.new("RGB", (width, height), (24, 24, 24))
    draw = ImageDraw.Draw(image)
    step = min(t, length - 1)
    draw.text((2, 1), f"seed {v.seed}  t {step}", fill=(220, 220, 220), font=font)
    if t >= length - 1:
        colour = (235, 235, 235) if target is None else (90, 220, 90) if v.label == target else (240, 90, 90)
        draw.text((2, 1 + _LINE_PX), f"-> {v.label}", fill=colour, font=font)
    return np.asarray(image)


def write_gif(frames: np.ndarray, path: str | os.PathLike, fps: float = 10.0, hold_last_s: float = 1.0) -> Path:
    """Write (T, H, W, 3) uint8 frames as a looping GIF, atomically.

    Args:
        frames: the frames, e.g. from :func:`tile_rollouts`.
        path: output ``.gif`` (parent directories are created).
        fps: frames per second (GIF timing has 10 ms resolution).
        hold_last_s: extra seconds the last frame stays on screen before the loop restarts.
    """
    frames = _check_frames(frames, "frames")
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps!r}.")
    # One global palette from a sample of frames: colours stay stable and static pixels compress.
    sample = frames[np.linspace(0, len(frames) - 1, min(len(frames), 16)).round().astype(int)]
    palette = Image.fromarray(sample.reshape(-1, *frames.shape[2:])).quantize(
        colors=256, method=Image.Quantize.MEDIANCUT
    )
    images = [Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]
    frame_ms = max(10, round(1000.0 / fps / 10) * 10)
    durations = [frame_ms] * len(images)
    durations[-1] += int(round(hold_last_s * 1000))
    buffer = io.BytesIO()
    images[0].save(
        buffer, format="GIF", save_all=True, append_images=images[1:], duration=durations, loop=0, optimize=False
    )
    path = Path(path)
    atomic_write_bytes(path, buffer.getvalue())
    return path


def save_rollout_gif(
    result: RolloutResult,
    path: str | os.PathLike,
    fps: float = 10.0,
    target: str | None = None,
    max_rollouts: int = 4,
    scale: int = 1,
) -> Path:
    """Tile the first ``max_rollouts`` recorded rollouts of ``result`` and write them as a GIF."""
    if not result.videos:
        raise ValueError("this RolloutResult has no recorded rollouts: call rollout(..., record_video=4).")
    return write_gif(tile_rollouts(result.videos[:max_rollouts], target=target, scale=scale), path, fps=fps)
