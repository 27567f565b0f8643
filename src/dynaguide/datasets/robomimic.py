"""Read a robomimic HDF5 dataset into dynamics training windows, honouring its filter keys.

robomimic layout: ``data/demo_<i>/actions (T, A)``, ``data/demo_<i>/obs/<key> (T, ...)``, and
``mask/<filter_key>``: the names of the demos in a split (``train``, ``valid``, ``20_percent``, ...).
A ``--filter-key`` reads only those demos, in the order the mask lists them; without one, every demo,
in numeric order. Windows follow LeRobot's clamping rule (:func:`~dynaguide.datasets.windows.clamped_windows`).
"""

from __future__ import annotations

import json
import os
import re
from pathlib import Path
from typing import Any

import numpy as np

from .windows import FrameSink, HashingSink, Windows, clamped_windows


def demo_names(data: Any, mask: Any, filter_key: str | None, path: Path) -> list[str]:
    """The demos to read: ``mask/<filter_key>`` if given, else all ``demo_<i>`` in numeric order."""
    if filter_key is None:
        return sorted(data.keys(), key=lambda n: int(re.sub(r"\D", "", n) or 0))
    if mask is None or filter_key not in mask:
        available = [] if mask is None else sorted(mask.keys())
        raise ValueError(
            f"--filter-key '{filter_key}' is not a filter key of {path} (mask/ holds {available}); "
            "robomimic writes them with its split_train_val script."
        )
    names = [n.decode() if isinstance(n, bytes) else str(n) for n in mask[filter_key][()]]
    missing = [n for n in names if n not in data]
    if missing:
        raise ValueError(f"{path}: mask/{filter_key} lists demos that do not exist: {missing[:5]}.")
    return names


def read_robomimic(
    path: str | os.PathLike,
    sink: FrameSink,
    *,
    chunk: int,
    target_offset: int,
    image_key: str | None = None,
    state_key: str | None = None,
    filter_key: str | None = None,
    batch_size: int = 32,
) -> Windows:
    """Stream ``obs/<image_key>`` frames to ``sink`` and return one window per frame of the selected demos."""
    import h5py

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"--dataset '{path}' does not exist.")
    try:
        f = h5py.File(path, "r")
    except OSError as error:
        raise ValueError(f"--dataset '{path}' cannot be read as HDF5 ({error}).") from error
    with f:
        if "data" not in f:
            raise ValueError(f"--dataset '{path}' has no data/ group: not a robomimic dataset.")
        data = f["data"]
        names = demo_names(data, f.get("mask"), filter_key, path)
        if not names:
            raise ValueError(f"--dataset '{path}' selects no demo (filter key {filter_key!r}).")
        obs_keys = sorted(data[names[0]]["obs"].keys())
        cameras = [
            k for k in obs_keys if data[names[0]]["obs"][k].ndim == 4 and data[names[0]]["obs"][k].shape[-1] == 3
        ]
        if image_key is None:
            if len(cameras) != 1:
                raise ValueError(f"pass --image-key: {path} has the cameras {cameras} (obs keys {obs_keys}).")
            image_key = cameras[0]
        for key, option in ((image_key, "--image-key"), (state_key, "--state-key")):
            if key is not None and key not in obs_keys:
                raise ValueError(f"{option} '{key}' is not an obs key of {path}; its obs keys are {obs_keys}.")
        hashing = HashingSink(sink)
        actions, states, lengths = [], [], []
        for name in names:
            demo = data[name]
            frames = demo["obs"][image_key]
            if frames.dtype != np.uint8:
                raise ValueError(f"obs '{image_key}' of {path} is {frames.dtype}; expected uint8 (T, H, W, 3) images.")
            for start in range(0, len(frames), batch_size):
                hashing(np.asarray(frames[start : start + batch_size]))
            actions.append(np.asarray(demo["actions"][()], dtype=np.float32))
            if state_key is not None:
                states.append(np.asarray(demo["obs"][state_key][()], dtype=np.float32).reshape(len(frames), -1))
            lengths.append(len(frames))
        env_args = _env_args(data)
    per_frame = np.concatenate(actions)
    w = clamped_windows(np.asarray(lengths), chunk, target_offset)
    return Windows(
        obs_frame=w["obs_frame"],
        target_frame=w["target_frame"],
        actions=per_frame[w["action_index"]],
        proprio=np.concatenate(states)[w["obs_frame"]] if state_key is not None else None,
        progress=w["progress"],
        episode=w["episode"],
        num_frames=hashing.count,
        source={
            "format": "robomimic",
            "path": path.name,
            "filter_key": filter_key,
            "episodes": len(names),
            "frames": hashing.count,
            "image_key": image_key,
            "image_storage": "hdf5",
            "state_key": state_key,
            "env_name": env_args.get("env_name"),
        },
        frames_sha256=hashing.hexdigest,
    )


def _env_args(data: Any) -> dict[str, Any]:
    raw = data.attrs.get("env_args")
    if raw is None:
        return {}
    try:
        value = json.loads(raw.decode() if isinstance(raw, bytes) else raw)
    except (json.JSONDecodeError, UnicodeDecodeError):
        return {}
    return value if isinstance(value, dict) else {}
