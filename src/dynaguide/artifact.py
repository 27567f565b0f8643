"""Trained artifacts on disk: one directory = weights + the typed config that built them + a data fingerprint.

Layout of an artifact directory::

    model.safetensors   the weights (safetensors, tensors only)
    config.json         {"kind": ..., "config": dataclasses.asdict(cfg), "data_fingerprint": ..., "extra": {...}}

Everything is written to a temporary sibling and moved into place with ``os.replace``, so an
interrupted save never leaves a half-written artifact behind.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, TypeVar

import torch
from safetensors.torch import load_file, save_file

from .atomic import atomic_write_bytes, atomic_write_json  # noqa: F401  (re-exported)

C = TypeVar("C")

WEIGHTS = "model.safetensors"
CONFIG = "config.json"


def fingerprint_arrays(*arrays: Any) -> str:
    """A short, order-sensitive hash of the given numpy arrays / tensors / strings."""
    h = hashlib.sha256()
    for a in arrays:
        if isinstance(a, torch.Tensor):
            a = a.detach().cpu().numpy()
        if hasattr(a, "tobytes"):
            h.update(str(getattr(a, "shape", "")).encode())
            h.update(a.tobytes())
        else:
            h.update(str(a).encode())
    return h.hexdigest()[:16]


def fingerprint_file(path: str | os.PathLike) -> str:
    """Hash of a data file's bytes (streamed), used to tie an artifact to the dataset it saw."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


def save_artifact(
    directory: str | os.PathLike,
    kind: str,
    config: Any,
    state_dict: dict[str, torch.Tensor],
    data_fingerprint: str | None = None,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Save weights + config atomically: the directory is built aside and swapped in whole."""
    directory = Path(directory)
    directory.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=directory.parent, prefix=f".{directory.name}."))
    try:
        tensors = {k: v.detach().cpu().contiguous() for k, v in state_dict.items()}
        save_file(tensors, str(tmp / WEIGHTS))
        meta = {
            "kind": kind,
            "config": dataclasses.asdict(config) if dataclasses.is_dataclass(config) else dict(config),
            "data_fingerprint": data_fingerprint,
            "extra": extra or {},
        }
        (tmp / CONFIG).write_text(json.dumps(meta, indent=2) + "\n")
        old = directory.with_name(f".{directory.name}.old")
        if directory.exists():
            if old.exists():
                shutil.rmtree(old)
            os.replace(directory, old)
        os.replace(tmp, directory)
        if old.exists():
            shutil.rmtree(old)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return directory


def read_meta(directory: str | os.PathLike, kind: str | None = None) -> dict[str, Any]:
    """Read an artifact's config.json, with errors that say what is wrong and how to fix it."""
    directory = Path(directory)
    cfg_path = directory / CONFIG
    if not cfg_path.is_file() or not (directory / WEIGHTS).is_file():
        raise FileNotFoundError(
            f"No artifact at '{directory}': expected '{CONFIG}' and '{WEIGHTS}' there. "
            "Train one first (see `dynaguide --help`) or pass the directory a training command wrote."
        )
    meta = json.loads(cfg_path.read_text())
    if kind is not None and meta.get("kind") != kind:
        raise ValueError(
            f"'{directory}' holds a '{meta.get('kind')}' artifact, but a '{kind}' was expected: "
            "pass the directory of the right model."
        )
    return meta


def load_artifact(
    directory: str | os.PathLike, kind: str, config_cls: type[C]
) -> tuple[C, dict[str, torch.Tensor], dict[str, Any]]:
    """Return (typed config, state_dict, meta) of an artifact saved by :func:`save_artifact`."""
    meta = read_meta(directory, kind)
    config = config_from_dict(config_cls, meta["config"])
    state = load_file(str(Path(directory) / WEIGHTS))
    return config, state, meta


def config_from_dict(config_cls: type[C], data: dict[str, Any]) -> C:
    """Build a (possibly nested) dataclass config from a dict; unknown keys are an error."""
    fields = {f.name: f for f in dataclasses.fields(config_cls)}
    unknown = set(data) - set(fields)
    if unknown:
        raise ValueError(f"Unknown fields {sorted(unknown)} for {config_cls.__name__}; known: {sorted(fields)}")
    kwargs = {}
    for name, value in data.items():
        ftype = fields[name].type
        sub = _dataclass_type(ftype)
        if sub is not None and isinstance(value, dict):
            value = config_from_dict(sub, value)
        elif isinstance(value, list):
            value = tuple(value)
        kwargs[name] = value
    return config_cls(**kwargs)


def _dataclass_type(ftype: Any) -> type | None:
    import typing

    if isinstance(ftype, str):
        return None
    if dataclasses.is_dataclass(ftype):
        return ftype
    for arg in typing.get_args(ftype):
        if dataclasses.is_dataclass(arg):
            return arg
    return None
