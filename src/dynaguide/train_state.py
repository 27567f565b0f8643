"""A resumable training state as one safetensors file: tensors in the body, everything else as JSON in its header.

    model.<name>          weights being trained
    ema.<name>            the EMA copy (if any)
    optimizer.<i>.<key>   optimiser tensors per parameter index (AdamW: step, exp_avg, exp_avg_sq)
    rng.<rank>            each process's batch-sampling generator state (uint8)

The header's ``dynaguide`` entry is JSON: format, step, history, the training config, the number
of processes, the optimiser's param groups and its non-tensor per-parameter values. One file is
replaced with one ``os.replace``, so a state on disk is always whole. Nothing is unpickled: a file
from someone else can at worst fail to load, never run code.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch

from .atomic import atomic_write_bytes, remove_stale_temps

FORMAT = "dynaguide-train-state/1"
STATE_FILE = "train_state.safetensors"
LEGACY_STATE_FILE = "train_state.pt"  # pickled torch.save of dynaguide 0.1: refused, never loaded
META_KEY = "dynaguide"


class TrainState:
    """What :func:`dynaguide.training.train` needs to continue a run exactly."""

    def __init__(
        self,
        model: dict[str, torch.Tensor],
        optimizer: dict[str, Any],
        ema: dict[str, torch.Tensor] | None,
        generators: list[torch.Tensor],
        step: int,
        history: dict,
        config: dict,
    ) -> None:
        self.model, self.optimizer, self.ema = model, optimizer, ema
        self.generators, self.step, self.history, self.config = generators, step, history, config


def legacy_error(path: Path) -> ValueError:
    return ValueError(
        f"'{path}' is a training state in the old pickle format, which dynaguide no longer loads (unpickling a "
        f"file can run arbitrary code). Move it away to start this run over, or pass another output directory."
    )


def check_no_legacy(directory: str | os.PathLike) -> None:
    """Refuse to resume over an old pickled state (it is never read)."""
    legacy = Path(directory) / LEGACY_STATE_FILE
    if legacy.exists() and not (Path(directory) / STATE_FILE).exists():
        raise legacy_error(legacy)


def save_train_state(path: str | os.PathLike, state: TrainState) -> None:
    from safetensors.torch import save

    path = Path(path)
    tensors: dict[str, torch.Tensor] = {}
    tensors.update({f"model.{k}": v for k, v in state.model.items()})
    if state.ema is not None:
        tensors.update({f"ema.{k}": v for k, v in state.ema.items()})
    scalars = {}
    for index, values in state.optimizer["state"].items():
        for key, value in values.items():
            if isinstance(value, torch.Tensor):
                tensors[f"optimizer.{index}.{key}"] = value
            else:
                scalars[f"{index}.{key}"] = value
    for rank, g in enumerate(state.generators):
        tensors[f"rng.{rank}"] = g
    info = {
        "format": FORMAT,
        "step": state.step,
        "history": state.history,
        "config": state.config,
        "processes": len(state.generators),
        "has_ema": state.ema is not None,
        "optimizer": {"param_groups": state.optimizer["param_groups"], "scalars": scalars},
    }
    tensors = {k: v.detach().cpu().contiguous().clone() for k, v in tensors.items()}  # no shared storage
    blob = save(tensors, metadata={"format": "pt", META_KEY: json.dumps(info)})
    remove_stale_temps(path.parent, (path.name,))
    atomic_write_bytes(path, blob)


def read_train_info(path: str | os.PathLike) -> dict[str, Any]:
    """The JSON part of a state (step, history, config) without reading its tensors."""
    from safetensors import safe_open

    path = Path(path)
    try:
        with safe_open(str(path), "pt") as f:
            header = f.metadata() or {}
    except Exception as error:  # SafetensorError or OSError
        raise _corrupt(path, error) from error
    return _parse_info(header, path)


def load_train_state(path: str | os.PathLike) -> TrainState:
    from safetensors import safe_open

    path = Path(path)
    try:
        with safe_open(str(path), "pt") as f:
            header = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as error:
        raise _corrupt(path, error) from error
    info = _parse_info(header, path)
    try:
        model = _prefixed(tensors, "model.")
        ema = _prefixed(tensors, "ema.") if info["has_ema"] else None
        generators = [tensors[f"rng.{r}"] for r in range(int(info["processes"]))]
        opt_state: dict[int, dict[str, Any]] = {}
        for key, value in _prefixed(tensors, "optimizer.").items():
            index, name = key.split(".", 1)
            opt_state.setdefault(int(index), {})[name] = value
        for key, value in info["optimizer"]["scalars"].items():
            index, name = key.split(".", 1)
            opt_state.setdefault(int(index), {})[name] = value
        groups = [{**g, "betas": tuple(g["betas"])} if "betas" in g else g for g in info["optimizer"]["param_groups"]]
    except (KeyError, ValueError, TypeError) as error:
        raise ValueError(
            f"'{path}' is not a complete training state ({error!r}); move it away to start over."
        ) from error
    return TrainState(
        model,
        {"state": opt_state, "param_groups": groups},
        ema,
        generators,
        info["step"],
        info["history"],
        info["config"],
    )


def _prefixed(tensors: dict[str, torch.Tensor], prefix: str) -> dict[str, torch.Tensor]:
    return {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}


def _corrupt(path: Path, error: Exception) -> ValueError:
    return ValueError(
        f"'{path}' is not a readable training state ({error}); it is truncated or not a dynaguide state: "
        "move it away to start the run over."
    )


def _parse_info(header: dict[str, str], path: Path) -> dict[str, Any]:
    try:
        info = json.loads(header[META_KEY])
    except (KeyError, json.JSONDecodeError) as error:
        raise ValueError(f"'{path}' is a safetensors file but not a dynaguide training state; move it away.") from error
    if not isinstance(info, dict) or info.get("format") != FORMAT:
        raise ValueError(
            f"'{path}' has format {info.get('format') if isinstance(info, dict) else info!r}, "
            f"expected {FORMAT!r}; move it away to start over."
        )
    step = info.get("step")
    if isinstance(step, bool) or not isinstance(step, int) or step < 0:
        raise ValueError(f"'{path}': step must be a non-negative integer, got {step!r}; move the file away.")
    for key, kind in (("history", dict), ("config", dict), ("optimizer", dict), ("processes", int)):
        if not isinstance(info.get(key), kind):
            raise ValueError(f"'{path}': {key!r} is missing or not a {kind.__name__}; move the file away.")
    return info
