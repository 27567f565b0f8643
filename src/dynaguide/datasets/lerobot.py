"""Read a LeRobotDataset (v3) into dynamics training windows, with LeRobot's own machinery.

Frames are decoded by LeRobot (image features from the parquet files, video features with its
video decoder) and windows come from its ``delta_timestamps``: one pass over the dataset with

    delta_timestamps = {"action": [k / fps for k in range(H)], "index": [0, target_offset / fps]}

gives, for every frame t, the chunk ``a_{t..t+H-1}`` and the global indices of frame t and of its
target frame, both clamped into the episode exactly as LeRobot does for policy training (its
``*_is_pad`` flags mark the repeated entries). The frame of every item is streamed to the sink once,
so the token bank holds each frame once.

Video: LeRobot 0.4 decodes with torchcodec, or else with ``torchvision.io.VideoReader`` (the "pyav"
backend). When neither is usable (torchvision ≥ 0.25 removed ``VideoReader``; torchcodec wheels
need a matching torch), :func:`decode_video_frames_pyav` stands in: the same algorithm as
LeRobot's pyav backend (seek to the keyframe before the first timestamp, decode to the last, take
the nearest frame within ``tolerance_s``) on PyAV directly, which is the library that backend wraps.
"""

from __future__ import annotations

import importlib.util
import os
import re
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .windows import FrameSink, HashingSink, Windows, to_uint8_hwc

REPO_ID = re.compile(r"^[A-Za-z0-9][\w.-]*/[\w.-]+$")


def resolve_dataset(spec: str) -> tuple[str, Path]:
    """``--dataset`` -> (repo_id, root): a LeRobotDataset directory, or a repo id in the local cache.

    Never downloads: a repo id must already be under ``$HF_LEROBOT_HOME`` (LeRobot's cache).
    """
    from ..adapters.lerobot_compat import lerobot_importing

    path = Path(spec).expanduser()
    if (path / "meta" / "info.json").is_file():
        return f"local/{path.name}", path
    if path.exists():
        raise ValueError(f"--dataset '{spec}' is not a LeRobotDataset directory (no meta/info.json in it).")
    if REPO_ID.match(spec):
        with lerobot_importing():
            from lerobot.utils.constants import HF_LEROBOT_HOME
        root = Path(HF_LEROBOT_HOME) / spec
        if (root / "meta" / "info.json").is_file():
            return spec, root
        raise FileNotFoundError(
            f"--dataset '{spec}' is not in the local LeRobot cache ({root} has no meta/info.json); this command "
            "never downloads: fetch it first (e.g. `LeRobotDataset('{spec}')` while online) or pass its directory."
        )
    raise FileNotFoundError(f"--dataset '{spec}' does not exist: pass a LeRobotDataset directory or a cached repo id.")


def lerobot_backend_decodes_video() -> bool:
    """Whether LeRobot's own video decoding works here (torchcodec, or torchvision's VideoReader)."""
    if importlib.util.find_spec("torchcodec") is not None:
        return True
    import torchvision.io

    return hasattr(torchvision.io, "VideoReader")


def read_lerobot(
    spec: str,
    sink: FrameSink,
    *,
    chunk: int,
    target_offset: int,
    image_key: str | None = None,
    state_key: str | None = "observation.state",
    episodes: list[int] | None = None,
    batch_size: int = 32,
    progress: bool = True,
) -> Windows:
    """Stream the frames of ``image_key`` to ``sink`` and return one window per frame.

    Args:
        spec: a LeRobotDataset directory or a repo id in the local cache (see :func:`resolve_dataset`).
        sink: receives uint8 ``(B, H, W, 3)`` frames in dataset order.
        chunk: H, the executed chunk length (the policy's ``n_action_steps``).
        target_offset: frames between the observation and the target (H for "the frame after the chunk").
        image_key: the camera feature; default: the dataset's only (or first) camera.
        state_key: the proprio feature, or None for none; a key the dataset lacks is an error.
        episodes: a subset of episode indices (LeRobot's ``episodes=``).
    """
    from tqdm.auto import tqdm

    from ..adapters.lerobot_compat import lerobot_importing

    repo_id, root = resolve_dataset(spec)
    with lerobot_importing():
        from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

        meta = LeRobotDatasetMetadata(repo_id, root=root)
    cameras = list(meta.camera_keys)
    if image_key is None:
        if not cameras:
            raise ValueError(f"--dataset '{spec}' has no image or video feature; the dynamics model needs a camera.")
        image_key = cameras[0]
    if image_key not in cameras:
        raise ValueError(f"--image-key '{image_key}' is not a camera of '{spec}'; its cameras are {cameras}.")
    if state_key is not None and state_key not in meta.features:
        raise ValueError(
            f"--state-key '{state_key}' is not a feature of '{spec}'; features: {sorted(meta.features)} "
            "(pass --state-key none for a model without proprio)."
        )
    if "action" not in meta.features:
        raise ValueError(f"--dataset '{spec}' has no 'action' feature.")
    fps = int(meta.fps)
    delta_timestamps = {"action": [k / fps for k in range(chunk)], "index": [0.0, target_offset / fps]}
    video = image_key in meta.video_keys
    dataset_cls = LeRobotDataset if not video or lerobot_backend_decodes_video() else _PyAVLeRobotDataset
    with lerobot_importing():
        dataset = dataset_cls(
            repo_id, root=root, episodes=episodes, delta_timestamps=delta_timestamps, download_videos=False
        )
    positions: dict[int, int] = {}
    rows: dict[str, list[Any]] = {k: [] for k in ("action", "index", "frame_index", "episode_index", "state")}
    hashing = HashingSink(sink)
    buffer: list[torch.Tensor] = []
    with tqdm(total=len(dataset), disable=not progress, desc=f"read {image_key}", unit="frame") as bar:
        for i in range(len(dataset)):
            item = dataset[i]
            positions[int(item["index"][0])] = i
            rows["action"].append(item["action"])
            rows["index"].append(item["index"])
            rows["frame_index"].append(int(item["frame_index"]))
            rows["episode_index"].append(int(item["episode_index"]))
            if state_key:
                rows["state"].append(item[state_key])
            buffer.append(item[image_key])
            if len(buffer) == batch_size:
                hashing(to_uint8_hwc(torch.stack(buffer)))
                buffer = []
            bar.update(1)
    if buffer:
        hashing(to_uint8_hwc(torch.stack(buffer)))
    index = torch.stack(rows["index"]).numpy()
    episode = np.asarray(rows["episode_index"], dtype=np.int64)
    lengths = {int(e["episode_index"]): int(e["length"]) for e in meta.episodes} if meta.episodes is not None else {}
    frame_index = np.asarray(rows["frame_index"], dtype=np.int64)
    length = np.asarray([lengths.get(int(e), 0) for e in episode])
    if (length == 0).any():  # metadata without lengths: count the frames read
        counts = {int(e): int((episode == e).sum()) for e in np.unique(episode)}
        length = np.asarray([counts[int(e)] for e in episode])
    return Windows(
        obs_frame=np.asarray([positions[int(j)] for j in index[:, 0]], dtype=np.int64),
        target_frame=np.asarray([positions[int(j)] for j in index[:, 1]], dtype=np.int64),
        actions=torch.stack(rows["action"]).to(torch.float32).numpy(),
        proprio=torch.stack(rows["state"]).to(torch.float32).numpy() if state_key else None,
        progress=(frame_index / np.maximum(length - 1, 1)).astype(np.float32),
        episode=episode,
        num_frames=hashing.count,
        source={
            "format": "lerobot",
            "repo_id": repo_id,
            "root": root.name if repo_id.startswith("local/") else None,
            "fps": fps,
            "episodes": int(len(np.unique(episode))),
            "frames": hashing.count,
            "image_key": image_key,
            "image_storage": "video" if video else "image",
            "state_key": state_key,
            "video_decoder": None if not video else ("lerobot" if dataset_cls is LeRobotDataset else "pyav (fallback)"),
            "codebase_version": str(meta.info.get("codebase_version", "")),
        },
        frames_sha256=hashing.hexdigest,
    )


def decode_video_frames_pyav(
    video_path: str | os.PathLike, timestamps: list[float], tolerance_s: float
) -> torch.Tensor:
    """LeRobot's pyav decoding algorithm on PyAV directly: float32 ``(N, 3, H, W)`` in [0, 1]."""
    import av

    first, last = min(timestamps), max(timestamps)
    loaded, loaded_ts = [], []
    with av.open(str(video_path)) as container:
        stream = container.streams.video[0]
        # seek to the keyframe at or before `first` (PyAV seeks in stream time-base units)
        container.seek(int(first / stream.time_base), stream=stream, backward=True, any_frame=False)
        for frame in container.decode(stream):
            ts = float(frame.pts * stream.time_base)
            loaded.append(torch.from_numpy(frame.to_ndarray(format="rgb24")).permute(2, 0, 1))
            loaded_ts.append(ts)
            if ts >= last:
                break
    if not loaded:
        raise ValueError(f"no frame could be decoded from {video_path} at {timestamps}.")
    query, have = torch.tensor(timestamps), torch.tensor(loaded_ts)
    distance, nearest = torch.cdist(query[:, None], have[:, None], p=1).min(1)
    if not bool((distance < tolerance_s).all()):
        raise ValueError(
            f"video {video_path}: the frames nearest to timestamps {timestamps} are {distance.tolist()} s away "
            f"(tolerance {tolerance_s} s); the video and the dataset's timestamps disagree."
        )
    return torch.stack([loaded[i] for i in nearest]).to(torch.float32) / 255


def _pyav_dataset_class() -> type:
    with _importing():
        from lerobot.datasets.lerobot_dataset import LeRobotDataset

    class PyAVLeRobotDataset(LeRobotDataset):
        """LeRobotDataset whose video frames come from :func:`decode_video_frames_pyav` (nothing else differs)."""

        def _query_videos(self, query_timestamps: dict[str, list[float]], ep_idx: int) -> dict[str, torch.Tensor]:
            ep = self.meta.episodes[ep_idx]
            item = {}
            for key, query_ts in query_timestamps.items():
                shifted = [ep[f"videos/{key}/from_timestamp"] + ts for ts in query_ts]
                path = self.root / self.meta.get_video_file_path(ep_idx, key)
                item[key] = decode_video_frames_pyav(path, shifted, self.tolerance_s).squeeze(0)
            return item

    return PyAVLeRobotDataset


def _importing():
    from ..adapters.lerobot_compat import lerobot_importing

    return lerobot_importing()


class _LazyPyAVDataset:
    """Builds the LeRobotDataset subclass on first use, so importing this module needs no LeRobot."""

    _cls: type | None = None

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        if _LazyPyAVDataset._cls is None:
            _LazyPyAVDataset._cls = _pyav_dataset_class()
        return _LazyPyAVDataset._cls(*args, **kwargs)


_PyAVLeRobotDataset = _LazyPyAVDataset()
