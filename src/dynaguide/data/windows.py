"""Training windows over an episode file: every (episode, t) as a window, fetched in vectorised batches.

``WindowIndex`` yields, for every frame t of every episode, an observation history ending at t (first
frame repeated before the start), the action chunk a_{t:t+horizon} (last action repeated past the
end) and a target frame (the episode's last frame, or frame min(t+H, T-1)). ``get`` is vectorised
fancy indexing into arrays loaded once.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from .store import EpisodeReader


class WindowIndex:
    """Every (episode, t) of a file as a training window, fetched in vectorised batches.

    For window (e, t) of an episode of length T:
        obs/<key>:     frames t-n_obs_steps+1 .. t   (indices below 0 repeat frame 0)
        actions:       a_t .. a_{t+horizon-1}        (indices past T-1 repeat a_{T-1})
        target/<key>:  frame T-1 if target == "segment_end", else frame min(t + target, T-1)
        progress:      t / (T-1)  (0 for a one-frame episode)

    All episodes are loaded on the first ``get`` into one flat array per key (~1 GB for the
    3000-episode 64x64 toy set), then every batch is a single fancy-indexing gather.

    Args:
        reader: an EpisodeReader.
        obs_keys: obs keys to return as histories.
        n_obs_steps: history length (>= 1).
        horizon: action chunk length (>= 1).
        target: "segment_end" or an int offset H >= 0.
        target_key: obs key of the target frame; defaults to ``obs_keys[0]``.
    """

    def __init__(
        self,
        reader: EpisodeReader,
        obs_keys: Sequence[str],
        n_obs_steps: int = 2,
        horizon: int = 16,
        target: str | int = "segment_end",
        target_key: str | None = None,
    ):
        if isinstance(obs_keys, str) or not all(isinstance(k, str) for k in obs_keys) or not obs_keys:
            raise TypeError(f"obs_keys must be a non-empty list of str (e.g. ['image']), got {obs_keys!r}")
        if isinstance(n_obs_steps, bool) or not isinstance(n_obs_steps, (int, np.integer)) or n_obs_steps < 1:
            raise ValueError(f"n_obs_steps must be an int >= 1, got {n_obs_steps!r}")
        if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
            raise ValueError(f"horizon must be an int >= 1, got {horizon!r}")
        if isinstance(target, str):
            if target != "segment_end":
                raise ValueError(f"target must be 'segment_end' or an int offset >= 0, got {target!r}")
        elif isinstance(target, bool) or not isinstance(target, (int, np.integer)) or target < 0:
            raise ValueError(f"target must be 'segment_end' or an int offset >= 0, got {target!r}")
        if len(reader) == 0:
            raise ValueError(f"{reader.path} holds no episodes")
        self.reader = reader
        self.obs_keys = tuple(obs_keys)
        self.target_key = self.obs_keys[0] if target_key is None else target_key
        reader.check_obs_keys(list(dict.fromkeys(self.obs_keys + (self.target_key,))))
        self.n_obs_steps = int(n_obs_steps)
        self.horizon = int(horizon)
        self.target = target if isinstance(target, str) else int(target)

        self.lengths = reader.lengths.copy()
        self.starts = np.concatenate([[0], np.cumsum(self.lengths)[:-1]]).astype(np.int64)
        # Window n -> (episode, t): episode ids repeated T times, t = 0..T-1 within each.
        self.window_episode = np.repeat(np.arange(len(self.lengths)), self.lengths)
        self.window_t = np.arange(int(self.lengths.sum())) - np.repeat(self.starts, self.lengths)
        self.labels = np.asarray(reader.detected, dtype=object)
        self._cache: dict[str, np.ndarray] | None = None

    def __len__(self) -> int:
        return int(self.window_episode.shape[0])

    def indices_of_episodes(self, episodes: Sequence[int] | np.ndarray) -> np.ndarray:
        """Window indices belonging to the given episodes (for splitting train/val by episode)."""
        return np.flatnonzero(np.isin(self.window_episode, np.asarray(episodes)))

    def load(self) -> dict[str, np.ndarray]:
        """Load every episode into flat per-key arrays (once); returns the cache."""
        if self._cache is not None:
            return self._cache
        total = len(self)
        keys = list(dict.fromkeys(self.obs_keys + (self.target_key,)))
        first = self.reader.episode(0, keys)
        cache = {"actions": np.empty((total, self.reader.action_dim), dtype=np.float32)}
        for key in keys:
            cache[key] = np.empty((total,) + first.obs[key].shape[1:], dtype=first.obs[key].dtype)
        for e, (start, T) in enumerate(zip(self.starts, self.lengths)):
            for key, flat in cache.items():
                piece = flat[start : start + T]
                if key != "actions" and self.reader._obs_shapes[e][key][1:] != piece.shape[1:]:
                    raise ValueError(
                        f"{self.reader.path}: obs {key!r} of {self.reader.names[e]} has frame shape "
                        f"{self.reader._obs_shapes[e][key][1:]}, episode 0 has {piece.shape[1:]}"
                    )
                self.reader.read_into(e, key, piece)
        self._cache = cache
        return cache

    def attach(self, key: str, per_frame: np.ndarray) -> None:
        """Serve ``per_frame`` (one row per frame, in this index's flat frame order) as obs ``key``.

        For values computed once from the stored frames, e.g. frozen-encoder features: batches then
        carry ``obs/<key>`` histories exactly like a stored observation.
        """
        per_frame = np.asarray(per_frame)
        if per_frame.shape[0] != len(self):
            raise ValueError(f"attach({key!r}): expected one row per frame ({len(self)}), got {per_frame.shape[0]}.")
        cache = self.load()
        if key in cache:
            raise ValueError(f"attach({key!r}): the windows already serve {key!r}; pick another key.")
        cache[key] = per_frame
        self.obs_keys = self.obs_keys + (key,)

    def get(self, indices: np.ndarray | Sequence[int]) -> dict[str, Any]:
        """Batch of windows; see the class docstring for each key's meaning and shape."""
        idx = np.asarray(indices)
        if idx.ndim != 1 or not np.issubdtype(idx.dtype, np.integer):
            raise TypeError(f"indices must be a 1-D integer array, got shape {idx.shape} dtype {idx.dtype}")
        if idx.size and (idx.min() < 0 or idx.max() >= len(self)):
            raise IndexError(f"window indices must be in [0, {len(self)}), got min {idx.min()} max {idx.max()}")
        cache = self.load()
        ep = self.window_episode[idx]  # (N,)
        t = self.window_t[idx]  # (N,)
        start = self.starts[ep][:, None]  # (N, 1)
        last = self.lengths[ep][:, None] - 1  # (N, 1)

        # History frames t-n_obs+1..t, clipped at 0 (repeat first frame).  (N, n_obs)
        hist = start + np.maximum(t[:, None] + np.arange(-self.n_obs_steps + 1, 1), 0)
        # Action chunk a_t..a_{t+horizon-1}, clipped at T-1 (repeat last action).  (N, horizon)
        chunk = start + np.minimum(t[:, None] + np.arange(self.horizon), last)
        if self.target == "segment_end":
            target = start[:, 0] + last[:, 0]
        else:
            target = start[:, 0] + np.minimum(t + self.target, last[:, 0])

        batch: dict[str, Any] = {f"obs/{k}": cache[k][hist] for k in self.obs_keys}
        batch["actions"] = cache["actions"][chunk]  # (N, horizon, A)
        batch[f"target/{self.target_key}"] = cache[self.target_key][target]
        batch["progress"] = (t / np.maximum(last[:, 0], 1)).astype(np.float32)
        batch["episode"] = ep.astype(np.int64)
        batch["t"] = t.astype(np.int64)
        batch["label"] = list(self.labels[ep])
        return batch
