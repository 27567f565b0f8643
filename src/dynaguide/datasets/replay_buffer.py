"""Read a Diffusion Policy replay buffer (zarr) into dynamics training windows.

Diffusion Policy's ``ReplayBuffer`` layout (e.g. ``pusht_cchi_v7_replay.zarr``): ``data/<key>``
arrays with one row per step of every episode back to back (``img (N, H, W, 3) uint8``,
``state``, ``action (N, A)``, ...) and ``meta/episode_ends (E,)``, the cumulative end index of each
episode. Needs ``zarr`` (``pip install 'dynaguide[zarr]'``). Windows follow LeRobot's clamping rule.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .windows import FrameSink, HashingSink, Windows, clamped_windows


def open_replay_buffer(path: str | os.PathLike):
    try:
        import zarr
    except ImportError as error:
        raise ImportError(
            "reading a Diffusion Policy .zarr replay buffer needs zarr: pip install 'dynaguide[zarr]'."
        ) from error
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"--dataset '{path}' does not exist.")
    try:
        root = zarr.open_group(str(path), mode="r")
    except Exception as error:  # zarr raises several types for a store that is not a group
        raise ValueError(f"--dataset '{path}' cannot be opened as a zarr group ({error}).") from error
    if "data" not in root or "meta" not in root or "episode_ends" not in root["meta"]:
        raise ValueError(
            f"--dataset '{path}' is not a Diffusion Policy replay buffer (expected data/ and meta/episode_ends)."
        )
    return root


def read_replay_buffer(
    path: str | os.PathLike,
    sink: FrameSink,
    *,
    chunk: int,
    target_offset: int,
    image_key: str | None = None,
    state_key: str | None = None,
    action_key: str = "action",
    batch_size: int = 64,
) -> Windows:
    """Stream ``data/<image_key>`` to ``sink`` and return one window per step."""
    root = open_replay_buffer(path)
    data = root["data"]
    keys = sorted(data.keys())
    if image_key is None:
        cameras = [k for k in keys if data[k].ndim == 4 and data[k].shape[-1] == 3]
        if len(cameras) != 1:
            raise ValueError(f"pass --image-key: {path} has the image arrays {cameras} (data keys {keys}).")
        image_key = cameras[0]
    for key, option in ((image_key, "--image-key"), (state_key, "--state-key"), (action_key, "action")):
        if key is not None and key not in data:
            raise ValueError(f"{option} '{key}' is not an array of {path}/data; its arrays are {keys}.")
    ends = np.asarray(root["meta"]["episode_ends"][:], dtype=np.int64)
    if len(ends) == 0 or (np.diff(np.concatenate([[0], ends])) < 1).any() or ends[-1] > data[action_key].shape[0]:
        raise ValueError(f"{path}: meta/episode_ends {ends[:5]}... is not increasing or exceeds the data.")
    frames = data[image_key]
    if frames.dtype != np.uint8:
        raise ValueError(f"data/{image_key} of {path} is {frames.dtype}; expected uint8 (N, H, W, 3) images.")
    hashing = HashingSink(sink)
    for start in range(0, int(ends[-1]), batch_size):
        hashing(np.asarray(frames[start : min(start + batch_size, int(ends[-1]))]))
    per_frame = np.asarray(data[action_key][: ends[-1]], dtype=np.float32)
    w = clamped_windows(np.diff(np.concatenate([[0], ends])), chunk, target_offset)
    proprio = None
    if state_key is not None:
        proprio = np.asarray(data[state_key][: ends[-1]], dtype=np.float32).reshape(int(ends[-1]), -1)[w["obs_frame"]]
    return Windows(
        obs_frame=w["obs_frame"],
        target_frame=w["target_frame"],
        actions=per_frame[w["action_index"]],
        proprio=proprio,
        progress=w["progress"],
        episode=w["episode"],
        num_frames=hashing.count,
        source={
            "format": "diffusion_policy_zarr",
            "path": Path(path).name,
            "episodes": int(len(ends)),
            "frames": hashing.count,
            "image_key": image_key,
            "image_storage": "zarr",
            "state_key": state_key,
        },
        frames_sha256=hashing.hexdigest,
    )
