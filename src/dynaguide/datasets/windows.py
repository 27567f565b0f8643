"""Training windows over a stream of frames, before encoding: what every dataset reader returns.

Readers stream frames (uint8 ``(B, H, W, 3)``) to a :data:`FrameSink` in dataset order, so frame
``i`` of the stream is row ``i`` of the token bank the sink builds; windows point into it.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

FrameSink = Callable[[np.ndarray], None]  # uint8 (B, H, W, 3) frames, in stream order


@dataclass
class Windows:
    """One window per observation frame.

    obs_frame / target_frame (W,) positions in the frame stream; actions (W, H, A) float32 in the
    dataset's units (the trainer normalises them with the policy's statistics); proprio (W, P) or
    None; progress (W,) = t / (T − 1) within the episode; episode (W,) the episode's index;
    num_frames the length of the stream; source a JSON-ready description of what was read (for the
    model card and the artifact's provenance); frames_sha256 the hash of every streamed frame's bytes.
    """

    obs_frame: np.ndarray
    target_frame: np.ndarray
    actions: np.ndarray
    proprio: np.ndarray | None
    progress: np.ndarray
    episode: np.ndarray
    num_frames: int
    source: dict[str, Any] = field(default_factory=dict)
    frames_sha256: str = ""

    def __len__(self) -> int:
        return int(self.actions.shape[0])


class HashingSink:
    """Wraps a sink: counts the frames and hashes their bytes (the data fingerprint covers the pixels)."""

    def __init__(self, sink: FrameSink) -> None:
        self.sink, self.count, self._hash = sink, 0, hashlib.sha256()

    def __call__(self, frames: np.ndarray) -> None:
        if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[-1] != 3:
            raise ValueError(f"frames must be uint8 (B, H, W, 3); got {frames.dtype} {tuple(frames.shape)}.")
        self._hash.update(np.ascontiguousarray(frames).tobytes())
        self.count += len(frames)
        self.sink(frames)

    @property
    def hexdigest(self) -> str:
        return self._hash.hexdigest()[:16]


def to_uint8_hwc(images: Any) -> np.ndarray:
    """float (B, 3, H, W) in [0, 1] (LeRobot's decoded frames: uint8 / 255) -> uint8 (B, H, W, 3), exactly."""
    import torch

    x = torch.as_tensor(images)
    if x.dtype == torch.uint8:
        return x.numpy() if x.shape[-1] == 3 else x.permute(0, 2, 3, 1).contiguous().numpy()
    if x.ndim != 4 or x.shape[1] != 3:
        raise ValueError(f"expected float images (B, 3, H, W), got {tuple(x.shape)}.")
    return (x.clamp(0, 1) * 255).round().to(torch.uint8).permute(0, 2, 3, 1).contiguous().numpy()


def clamped_windows(lengths: np.ndarray, chunk: int, target_offset: int) -> dict[str, np.ndarray]:
    """Windows of episodes stored back to back (lengths (E,)): for every frame t, the frames of
    ``a_{t..t+chunk-1}`` and the target ``t+target_offset``, clamped into the episode (LeRobot's rule
    for ``delta_timestamps``)."""
    lengths = np.asarray(lengths, dtype=np.int64)
    if (lengths < 1).any():
        raise ValueError("every episode must hold at least one frame.")
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    episode = np.repeat(np.arange(len(lengths)), lengths)
    t = np.arange(int(lengths.sum())) - starts[episode]  # frame index within the episode
    last = starts[episode] + lengths[episode] - 1
    obs = starts[episode] + t
    action_idx = np.minimum(obs[:, None] + np.arange(chunk)[None], last[:, None])
    target = np.minimum(obs + target_offset, last)
    progress = t / np.maximum(lengths[episode] - 1, 1)
    return {
        "obs_frame": obs,
        "action_index": action_idx,
        "target_frame": target,
        "progress": progress.astype(np.float32),
        "episode": episode,
    }
