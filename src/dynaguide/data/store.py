"""Episode store: robomimic-layout HDF5 files of demonstrations (training windows: ``windows.py``).

File layout (the robomimic convention, so files written by robomimic tools read here and ours
read there)::

    data/                         attrs: env (str), env_config (JSON str), total (int),
                                         env_args (JSON str, robomimic's {"env_name", "type", "env_kwargs"})
    data/demo_<i>/                attrs: num_samples (int), commanded (str), detected (str)
    data/demo_<i>/actions         (T, A) float32
    data/demo_<i>/obs/<key>       (T, ...)        e.g. image (T, H, W, 3) uint8, agent_pos (T, 2)
    data/demo_<i>/states          (T, S) float32  privileged simulator state (optional when reading)
    data/demo_<i>/rewards, dones  (T,)            written for robomimic compatibility

Every dataset is gzip-compressed (level 4) and chunked per episode: an episode is read whole,
so one chunk per dataset is the cheapest layout for that access pattern.

``EpisodeWriter`` writes to ``<path>.partial`` and renames to ``path`` on a clean close, so a
collection that crashes never leaves a truncated file where a reader would look for a finished
one. ``resume=True`` reopens the ``.partial`` (or a finished file) and continues numbering.

"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import h5py
import numpy as np

UNKNOWN = "unknown"
ROBOMIMIC_GYM_TYPE = 2  # robomimic.envs.env_base.EnvType.GYM_TYPE
COMPRESSION = "gzip"
COMPRESSION_LEVEL = 4


# --------------------------------------------------------------------------------------------
# Episode
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass
class Episode:
    """One demonstration, fully in memory.

    Args:
        actions: (T, A) float32 env actions; ``actions[t]`` is taken at observation ``t``.
        obs: key -> (T, ...) array, e.g. ``image`` (T, H, W, 3) uint8.
        states: (T, S) float32 privileged state, or None when the file has none.
        commanded: behaviour the demonstrator was asked for ("unknown" if the file does not say).
        detected: first behaviour that actually happened ("none" if nothing, "unknown" if not recorded).
        index: position of the episode in the file (0-based, in demo-number order).
        name: HDF5 group name, e.g. ``demo_7``.
    """

    actions: np.ndarray
    obs: dict[str, np.ndarray]
    states: np.ndarray | None
    commanded: str = UNKNOWN
    detected: str = UNKNOWN
    index: int = -1
    name: str = ""

    def __len__(self) -> int:
        return int(self.actions.shape[0])


# --------------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------------


def _partial_path(path: Path) -> Path:
    return path.with_name(path.name + ".partial")


def _demo_number(name: str) -> int | None:
    match = re.fullmatch(r"demo_(\d+)", name)
    return int(match.group(1)) if match else None


def _sorted_demo_names(data: h5py.Group) -> list[str]:
    """Demo groups in numeric order (demo_2 before demo_10), as robomimic sorts them."""
    names = [k for k in data.keys() if isinstance(data[k], h5py.Group)]
    return sorted(names, key=lambda n: (_demo_number(n) is None, _demo_number(n) or 0, n))


class EpisodeWriter:
    """Append episodes to a robomimic-layout HDF5 file, atomically published on close.

    Use as a context manager::

        with EpisodeWriter("demos.hdf5", "touchcubes", cfg.to_dict()) as w:
            w.add_episode(actions, {"image": images, "agent_pos": pos}, states, "red", "red")

    Args:
        path: final file path. While writing, the data lives in ``<path>.partial``.
        env_name: name of the environment that produced the episodes (``data.attrs["env"]``).
        env_config: JSON-serialisable dict of the env configuration (``data.attrs["env_config"]``).
        resume: reopen an existing ``<path>.partial`` (or an already finished ``path``) and append
            after its last complete episode. Without it, an existing ``path`` or ``.partial`` is an
            error, so a collection is never silently overwritten.
        compression_level: gzip level (0-9).
    """

    def __init__(
        self,
        path: str | os.PathLike,
        env_name: str,
        env_config: Mapping[str, Any],
        resume: bool = False,
        compression_level: int = COMPRESSION_LEVEL,
    ):
        if not isinstance(env_name, str) or not env_name:
            raise TypeError(f"env_name must be a non-empty str, got {env_name!r}")
        if not isinstance(env_config, Mapping):
            raise TypeError(f"env_config must be a dict, got {type(env_config).__name__}")
        if not 0 <= int(compression_level) <= 9:
            raise ValueError(f"compression_level must be in 0..9, got {compression_level}")
        self.path = Path(path)
        self.partial_path = _partial_path(self.path)
        self.env_name = env_name
        self.env_config = dict(env_config)
        self.compression_level = int(compression_level)
        self._config_json = json.dumps(self.env_config, sort_keys=True)
        self.path.parent.mkdir(parents=True, exist_ok=True)

        existing = self.partial_path if self.partial_path.exists() else self.path if self.path.exists() else None
        if existing is not None and not resume:
            raise FileExistsError(f"{existing} already exists; pass resume=True to append to it or delete it first")
        if existing is not None:
            self._check_resume_matches(existing)
            if existing == self.path:
                # Extending a finished file: move it back to .partial so it is unpublished while we write.
                os.replace(self.path, self.partial_path)
        try:
            self._file = h5py.File(self.partial_path, "a" if existing is not None else "w")
        except OSError as exc:
            if existing == self.path:
                os.replace(self.partial_path, self.path)  # put the finished file back where it was
            raise ValueError(
                f"cannot open {self.partial_path} for writing ({exc}); close any EpisodeReader of this file first"
            ) from exc
        self._data = self._file.require_group("data")
        if existing is not None:
            self._drop_incomplete_episodes()
        self._num_episodes = len(_sorted_demo_names(self._data))
        self._action_dim: int | None = None
        if self._num_episodes:
            first = self._data[_sorted_demo_names(self._data)[0]]
            self._action_dim = int(first["actions"].shape[1])
        self._write_file_attrs()
        self._closed = False

    # -- resume helpers ---------------------------------------------------------------------

    def _check_resume_matches(self, existing: Path) -> None:
        """Refuse to append to a file of another env or config (it would mix two datasets)."""
        try:
            f = h5py.File(existing, "r")
        except OSError as exc:
            raise ValueError(
                f"cannot reopen {existing} to resume ({exc}); if an interrupted write corrupted it, delete it"
            ) from exc
        with f:
            attrs = f["data"].attrs if "data" in f else {}
            old_env, old_cfg = attrs.get("env"), attrs.get("env_config")
            if old_env is not None and str(old_env) != self.env_name:
                raise ValueError(f"cannot resume {existing}: it holds env {old_env!r}, not {self.env_name!r}")
            if old_cfg is not None and json.loads(str(old_cfg)) != json.loads(self._config_json):
                raise ValueError(
                    f"cannot resume {existing}: its env_config {old_cfg} differs from {self._config_json}; "
                    "resume with the same settings or write a new file"
                )

    def _drop_incomplete_episodes(self) -> None:
        # num_samples is written last in add_episode, so a group without it was cut off mid-write.
        names = _sorted_demo_names(self._data)
        for name in names:
            if "num_samples" not in self._data[name].attrs:
                del self._data[name]
        # Renumber so demo numbers stay contiguous 0..n-1 (resume appends at n).
        for new_i, name in enumerate(_sorted_demo_names(self._data)):
            if name != f"demo_{new_i}":
                self._data.move(name, f"demo_{new_i}")

    def _write_file_attrs(self) -> None:
        self._data.attrs["env"] = self.env_name
        self._data.attrs["env_config"] = self._config_json
        # robomimic reads env metadata from this JSON attribute; "type" is its EnvType: 1 robosuite,
        # 2 gym (ours are gymnasium envs), 3 iGibson MOMART (0 is not a type robomimic knows)
        self._data.attrs["env_args"] = json.dumps(
            {"env_name": self.env_name, "type": ROBOMIMIC_GYM_TYPE, "env_kwargs": self.env_config}, sort_keys=True
        )
        self._data.attrs["total"] = int(
            sum(int(self._data[n].attrs.get("num_samples", 0)) for n in _sorted_demo_names(self._data))
        )

    # -- writing ------------------------------------------------------------------------------

    def __len__(self) -> int:
        return self._num_episodes

    def _dataset(self, group: h5py.Group, name: str, array: np.ndarray) -> None:
        # One chunk per episode (whole-episode reads); scalars per step can't be compressed usefully
        # below a few bytes but gzip on them is harmless.
        group.create_dataset(
            name,
            data=array,
            chunks=array.shape if array.size else None,
            compression=COMPRESSION if array.size else None,
            compression_opts=self.compression_level if array.size else None,
        )

    def add_episode(
        self,
        actions: np.ndarray,
        obs: Mapping[str, np.ndarray],
        states: np.ndarray | None,
        commanded: str,
        detected: str,
    ) -> int:
        """Write one episode; returns its index. All arrays share the leading length T >= 1."""
        if self._closed:
            raise ValueError(f"EpisodeWriter for {self.path} is closed")
        actions = np.asarray(actions)
        if actions.ndim != 2 or actions.shape[0] < 1:
            raise ValueError(f"actions must have shape (T, action_dim) with T >= 1, got {actions.shape}")
        if not np.issubdtype(actions.dtype, np.number) or not np.all(np.isfinite(actions)):
            raise ValueError("actions must be finite numbers (found NaN/inf or a non-numeric dtype)")
        T, action_dim = actions.shape
        if self._action_dim is not None and action_dim != self._action_dim:
            raise ValueError(f"action dim {action_dim} differs from the file's earlier episodes ({self._action_dim})")
        if not isinstance(obs, Mapping) or not obs:
            raise ValueError("obs must be a non-empty dict of key -> (T, ...) arrays")
        obs_arrays = {}
        for key, value in obs.items():
            if not isinstance(key, str) or "/" in key:
                raise ValueError(f"obs keys must be str without '/', got {key!r}")
            value = np.asarray(value)
            if value.ndim < 1 or value.shape[0] != T:
                raise ValueError(f"obs[{key!r}] has shape {value.shape}; its first axis must be T={T} like actions")
            obs_arrays[key] = value
        if states is not None:
            states = np.asarray(states, dtype=np.float32)
            if states.ndim != 2 or states.shape[0] != T:
                raise ValueError(f"states must have shape (T={T}, state_dim), got {states.shape}")
        for label_name, label in (("commanded", commanded), ("detected", detected)):
            if not isinstance(label, str):
                raise TypeError(f"{label_name} must be a str behaviour label, got {label!r}")

        index = self._num_episodes
        group = self._data.create_group(f"demo_{index}")
        self._dataset(group, "actions", actions.astype(np.float32))
        obs_group = group.create_group("obs")
        for key, value in obs_arrays.items():
            self._dataset(obs_group, key, value)
        if states is not None:
            self._dataset(group, "states", states)
        dones = np.zeros(T, dtype=np.int64)
        dones[-1] = 1
        rewards = np.zeros(T, dtype=np.float32)
        rewards[-1] = float(commanded == detected and detected not in ("none", UNKNOWN))
        self._dataset(group, "dones", dones)
        self._dataset(group, "rewards", rewards)
        group.attrs["commanded"] = commanded
        group.attrs["detected"] = detected
        group.attrs["num_samples"] = int(T)  # written last: marks the episode complete (see resume)
        self._data.attrs["total"] = int(self._data.attrs.get("total", 0)) + int(T)
        self._file.flush()
        self._num_episodes += 1
        self._action_dim = int(action_dim)
        return index

    def close(self, publish: bool = True) -> None:
        """Flush and close; with ``publish`` rename ``.partial`` to the final path."""
        if self._closed:
            return
        self._write_file_attrs()
        self._file.close()
        self._closed = True
        if publish:
            os.replace(self.partial_path, self.path)

    def __enter__(self) -> "EpisodeWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        # On an exception (Ctrl-C included) keep the .partial for resume=True; never publish it.
        self.close(publish=exc_type is None)


# --------------------------------------------------------------------------------------------
# Reader
# --------------------------------------------------------------------------------------------


def _attr_str(attrs: h5py.AttributeManager, key: str, default: str) -> str:
    value = attrs.get(key, default)
    if isinstance(value, bytes):
        value = value.decode()
    return str(value)


def _scan_episode(data: h5py.Group, name: str) -> dict[str, Any]:
    """Shapes and labels of one demo group, via h5py's low-level API.

    The high-level API costs ~0.1-0.3 ms per object; opening a 3000-episode file touches ~15k
    objects, so the low-level calls make opening (and fingerprinting) a few times faster.
    """
    gid = h5py.h5g.open(data.id, name.encode())
    keys = [k.decode() for k in gid]
    out: dict[str, Any] = {"keys": keys, "actions": None, "states": None, "obs": {}, "obs_dtypes": {}}
    if "actions" in keys:
        out["actions"] = h5py.h5d.open(gid, b"actions").shape
    if "states" in keys:
        out["states"] = h5py.h5d.open(gid, b"states").shape
    if "obs" in keys:
        obs_id = h5py.h5g.open(gid, b"obs")
        for key in obs_id:
            ds = h5py.h5d.open(obs_id, key)
            out["obs"][key.decode()] = ds.shape
            out["obs_dtypes"][key.decode()] = ds.dtype
    attrs = h5py.Group(gid).attrs
    out["commanded"] = _attr_str(attrs, "commanded", UNKNOWN)
    out["detected"] = _attr_str(attrs, "detected", UNKNOWN)
    return out


class EpisodeReader:
    """Read a robomimic-layout HDF5 file (ours, or one written by robomimic tools).

    The file's structure is checked when it is opened (metadata only, no data is read), so a bad
    file fails here with a message naming the episode and the problem, not deep inside training.

    Attributes:
        env_name: ``data.attrs["env"]``, else ``env_args["env_name"]``, else "unknown".
        env_config: ``data.attrs["env_config"]`` (JSON), else ``env_args["env_kwargs"]``, else {}.
        env_args: robomimic's ``data.attrs["env_args"]`` JSON parsed, or {}.
        obs_keys: obs keys of the first episode.
        action_dim: A, the same for every episode.
        lengths: (E,) int64 number of steps of each episode.
        commanded, detected: per-episode labels ("unknown" where the file has none).
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        if not self.path.exists():
            hint = ""
            if _partial_path(self.path).exists():
                hint = f" (an interrupted collection left {_partial_path(self.path).name}; resume it to finish)"
            raise FileNotFoundError(f"episode file {self.path} does not exist{hint}")
        if not h5py.is_hdf5(self.path):
            raise ValueError(f"{self.path} is not an HDF5 file; expected a robomimic-layout .hdf5 episode file")
        self._handle: h5py.File | None = None
        self._pid = os.getpid()
        f = self._file()
        if "data" not in f or not isinstance(f["data"], h5py.Group):
            raise ValueError(
                f"{self.path} has no 'data' group (top-level keys: {sorted(f.keys())}); "
                "expected the robomimic layout data/demo_<i>/{actions, obs/<key>}"
            )
        data = f["data"]
        self.env_args: dict[str, Any] = {}
        if "env_args" in data.attrs:
            try:
                self.env_args = json.loads(_attr_str(data.attrs, "env_args", "{}"))
            except json.JSONDecodeError as exc:
                raise ValueError(f"{self.path}: data.attrs['env_args'] is not valid JSON ({exc})") from exc
        self.env_name = _attr_str(data.attrs, "env", str(self.env_args.get("env_name", UNKNOWN)))
        if "env_config" in data.attrs:
            self.env_config = json.loads(_attr_str(data.attrs, "env_config", "{}"))
        else:
            self.env_config = dict(self.env_args.get("env_kwargs", {}))

        self.names = _sorted_demo_names(data)
        lengths, commanded, detected = [], [], []
        self._obs_shapes: list[dict[str, tuple[int, ...]]] = []
        self._obs_dtypes: list[dict[str, np.dtype]] = []
        action_dim = None
        for name in self.names:
            scan = _scan_episode(data, name)
            if scan["actions"] is None:
                raise ValueError(f"{self.path}: episode {name} has no 'actions' dataset (keys: {scan['keys']})")
            a_shape = scan["actions"]
            if len(a_shape) != 2:
                raise ValueError(f"{self.path}: {name}/actions has shape {a_shape}; expected (T, action_dim)")
            if action_dim is None:
                action_dim, first_name = a_shape[1], name
            elif a_shape[1] != action_dim:
                raise ValueError(
                    f"{self.path}: action dim mismatch: {name} has {a_shape[1]}, {first_name} has {action_dim}"
                )
            T = a_shape[0]
            for key, shape in scan["obs"].items():
                if shape[0] != T:
                    raise ValueError(
                        f"{self.path}: {name}/obs/{key} has {shape[0]} frames but {name}/actions has {T}; "
                        "obs and actions must have the same length"
                    )
            if scan["states"] is not None and scan["states"][0] != T:
                raise ValueError(f"{self.path}: {name}/states has {scan['states'][0]} rows, actions {T}")
            self._obs_shapes.append(scan["obs"])
            self._obs_dtypes.append(scan["obs_dtypes"])
            lengths.append(T)
            commanded.append(scan["commanded"])
            detected.append(scan["detected"])
        self.lengths = np.asarray(lengths, dtype=np.int64)
        self.commanded = commanded
        self.detected = detected
        self.action_dim = int(action_dim) if action_dim is not None else 0
        self.obs_keys: tuple[str, ...] = tuple(self._obs_shapes[0]) if self._obs_shapes else ()

    # h5py handles do not survive fork/pickle: reopen lazily in each process.
    def _file(self) -> h5py.File:
        if self._handle is None or self._pid != os.getpid():
            self._handle = h5py.File(self.path, "r")
            self._pid = os.getpid()
        return self._handle

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_handle"] = None
        return state

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None

    def __enter__(self) -> "EpisodeReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __len__(self) -> int:
        return len(self.names)

    def obs_shape(self, key: str) -> tuple[int, ...]:
        """Per-frame shape of obs ``key`` (without T), from the first episode."""
        self.check_obs_keys([key])
        return tuple(self._obs_shapes[0][key][1:])

    def check_obs_keys(self, obs_keys: Sequence[str], episodes: Sequence[int] | None = None) -> None:
        """Raise ValueError naming the available keys if any episode lacks one of ``obs_keys``."""
        for i in range(len(self)) if episodes is None else episodes:
            missing = [k for k in obs_keys if k not in self._obs_shapes[i]]
            if missing:
                raise ValueError(
                    f"{self.path}: episode {self.names[i]} has no obs {missing}; "
                    f"available obs keys: {sorted(self._obs_shapes[i])}"
                )

    def _index(self, i: int) -> int:
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"episode index {i} out of range for {n} episodes")
        return i % n

    def episode(self, i: int, obs_keys: Sequence[str] | None = None) -> Episode:
        """Load episode ``i`` (all obs keys, or only ``obs_keys``)."""
        i = self._index(int(i))
        keys = list(self._obs_shapes[i]) if obs_keys is None else list(obs_keys)
        self.check_obs_keys(keys, [i])
        group = self._file()["data"][self.names[i]]
        return Episode(
            actions=group["actions"][()].astype(np.float32, copy=False),
            obs={k: group["obs"][k][()] for k in keys},
            states=group["states"][()] if "states" in group else None,
            commanded=self.commanded[i],
            detected=self.detected[i],
            index=i,
            name=self.names[i],
        )

    def read_into(self, i: int, key: str, out: np.ndarray) -> None:
        """Read obs ``key`` (or "actions") of episode ``i`` straight into ``out`` (no temporary copy)."""
        group = self._file()["data"][self.names[self._index(i)]]
        ds = group["actions"] if key == "actions" else group["obs"][key]
        if ds.dtype == out.dtype:
            ds.read_direct(out)
        else:
            out[...] = ds[()]


# --------------------------------------------------------------------------------------------
# Fingerprint
# --------------------------------------------------------------------------------------------


def dataset_fingerprint(
    path: str | os.PathLike, renamed_keys: Mapping[str, str] | None = None, num_sampled_episodes: int = 8
) -> str:
    """Short hash identifying a dataset without reading its images.

    Hashes the env attrs, every episode's name, labels and dataset shapes/dtypes, and the actions
    of ``num_sampled_episodes`` evenly spaced episodes. Cheap (metadata + a few KB of actions) yet it
    changes when episodes are added, removed, relabelled or regenerated with another seed.
    ``renamed_keys`` (new -> old) hashes those env-config keys under their old names, to tell whether a
    collection matches one recorded before a key was renamed.
    """
    reader = EpisodeReader(path)
    try:
        h = hashlib.sha256()
        env_config = {(renamed_keys or {}).get(k, k): v for k, v in reader.env_config.items()}
        h.update(json.dumps([reader.env_name, env_config], sort_keys=True).encode())
        data = reader._file()["data"]
        for i, name in enumerate(reader.names):
            parts = [name, reader.commanded[i], reader.detected[i], str(int(reader.lengths[i]))]
            parts += [f"{k}:{shape}:{reader._obs_dtypes[i][k]}" for k, shape in sorted(reader._obs_shapes[i].items())]
            h.update("|".join(parts).encode())
        if len(reader):
            picks = np.unique(np.linspace(0, len(reader) - 1, num=min(num_sampled_episodes, len(reader))).astype(int))
            for i in picks:
                h.update(np.ascontiguousarray(data[reader.names[i]]["actions"][()], dtype=np.float32).tobytes())
        return h.hexdigest()[:16]
    finally:
        reader.close()
