"""Trained artifacts on disk: one directory = weights + the typed config that built them + a data fingerprint.

Layout of an artifact directory::

    model.safetensors   the weights; its header also carries the metadata below (authoritative)
    config.json         {"kind": ..., "config": dataclasses.asdict(cfg), "data_fingerprint": ..., "extra": {...}}

Replacing an artifact never leaves a moment with no readable artifact: each file is written to a
temporary sibling and moved into place with ``os.replace``, weights first. Because the weights
file carries the metadata in its own header, it is a complete artifact by itself; ``config.json``
is a human-readable copy written last. A reader opens ``model.safetensors`` once and takes the
config and the tensors from that one file, so it sees either the old artifact or the new one.
Artifacts written before the header carried metadata are read through ``config.json``.

Nothing here unpickles: safetensors and JSON only.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

import torch

from .atomic import atomic_write_bytes, atomic_write_json, remove_stale_temps  # noqa: F401  (re-exported)

C = TypeVar("C")

WEIGHTS = "model.safetensors"
CONFIG = "config.json"
META_KEY = "dynaguide"  # key of the JSON metadata in the safetensors header


def fingerprint_arrays(*arrays: Any) -> str:
    """A short, order-sensitive hash of the given numpy arrays / tensors / strings."""
    h = hashlib.sha256()
    for a in arrays:
        if isinstance(a, torch.Tensor):
            a = a.detach().cpu()
            a = (a.view(torch.int16) if a.dtype == torch.bfloat16 else a).numpy()
        if hasattr(a, "tobytes"):
            h.update(str(getattr(a, "shape", "")).encode())
            h.update(a.tobytes())
        else:
            h.update(str(a).encode())
    return h.hexdigest()[:16]


def fingerprint_state(state_dict: dict[str, torch.Tensor]) -> str:
    """Hash of a model's weights (names and values): ties a result to the exact model that made it."""
    return fingerprint_arrays(*[x for k in sorted(state_dict) for x in (k, state_dict[k])])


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
    """Save weights + config; the previous artifact at ``directory`` stays readable until the new one is in place.

    Only ``model.safetensors`` and ``config.json`` are written: other files in ``directory`` are left alone.
    """
    from safetensors.torch import save

    directory = Path(directory)
    if directory.exists() and not directory.is_dir():
        raise FileExistsError(
            f"cannot save an artifact to '{directory}': it is a file, not a directory; pass another path."
        )
    meta = {
        "kind": kind,
        "config": dataclasses.asdict(config) if dataclasses.is_dataclass(config) else dict(config),
        "data_fingerprint": data_fingerprint,
        "extra": extra or {},
    }
    text = json.dumps(meta, indent=2) + "\n"  # fails here, before anything is written, if not JSON-ready
    tensors = {k: v.detach().cpu().contiguous() for k, v in state_dict.items()}
    blob = save(tensors, metadata={"format": "pt", META_KEY: text})
    directory.mkdir(parents=True, exist_ok=True)
    remove_stale_temps(directory, (WEIGHTS, CONFIG))  # left by a writer that was killed
    atomic_write_bytes(directory / WEIGHTS, blob)  # a complete artifact on its own (header has the config)
    atomic_write_bytes(directory / CONFIG, text.encode())  # the readable copy, last
    return directory


def _corrupt(path: Path, error: Exception) -> ValueError:
    return ValueError(
        f"'{path}' is not a readable safetensors file ({error}); it is truncated or corrupt: "
        "retrain or re-export the model."
    )


def _header_meta(weights: Path) -> dict[str, Any] | None:
    """The metadata stored in the weights' header, or None for artifacts written before it was stored."""
    from safetensors import safe_open

    try:
        with safe_open(str(weights), "pt") as f:
            header = f.metadata() or {}
    except Exception as error:  # SafetensorError, or an OSError for an unreadable file
        raise _corrupt(weights, error) from error
    return _parse_meta(header[META_KEY], weights) if META_KEY in header else None


def _parse_meta(text: str | bytes, where: Path) -> dict[str, Any]:
    try:
        meta = json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ValueError(
            f"'{where}' does not hold valid artifact JSON ({error}); retrain or re-export the model."
        ) from error
    if not isinstance(meta, dict) or not isinstance(meta.get("kind"), str) or not isinstance(meta.get("config"), dict):
        raise ValueError(
            f"'{where}' is not artifact metadata (expected a JSON object with a string 'kind' and a 'config' "
            "object); pass a directory written by save_artifact."
        )
    if not isinstance(meta.get("extra", {}), dict):
        raise ValueError(f"'{where}': 'extra' must be a JSON object, got {type(meta['extra']).__name__}.")
    return meta


def read_meta(directory: str | os.PathLike, kind: str | None = None) -> dict[str, Any]:
    """Read an artifact's metadata, with errors that say what is wrong and how to fix it."""
    directory = Path(directory)
    weights, cfg_path = directory / WEIGHTS, directory / CONFIG
    missing = FileNotFoundError(
        f"No artifact at '{directory}': expected '{CONFIG}' and '{WEIGHTS}' there. "
        "Train one first (see `dynaguide --help`) or pass the directory a training command wrote."
    )
    if not weights.is_file():
        raise missing
    meta = _header_meta(weights)
    if meta is None:  # written before the header carried the metadata: config.json is the only copy
        if not cfg_path.is_file():
            raise missing
        meta = _parse_meta(cfg_path.read_bytes(), cfg_path)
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
    meta, state = read_artifact(directory, kind)
    try:
        config = config_from_dict(config_cls, meta["config"])
    except (ValueError, TypeError) as error:
        raise ValueError(f"the config of the artifact at '{directory}' is invalid: {error}") from error
    return config, state, meta


def load_module(directory: str | os.PathLike, kind: str, module_cls: type, config_cls: type) -> tuple[Any, dict]:
    """``module_cls(config)`` with the artifact's weights, in eval mode, and the artifact's meta.

    The one way every model of the project is read back (config checked, weights checked, no pickle)."""
    config, state, meta = load_artifact(directory, kind, config_cls)
    module = module_cls(config)
    load_weights(module, state, directory)
    return module.eval(), meta


def read_artifact(
    directory: str | os.PathLike, kind: str | None = None
) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """(meta, state_dict) of an artifact, the config left as a plain dict (e.g. to copy an artifact)."""
    from safetensors import safe_open

    directory = Path(directory)
    meta = read_meta(directory, kind)
    weights = directory / WEIGHTS
    try:
        # one open: header metadata and tensors come from the same file, never from two versions
        with safe_open(str(weights), "pt") as f:
            header = f.metadata() or {}
            state = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as error:
        raise _corrupt(weights, error) from error
    if META_KEY in header:
        meta = _parse_meta(header[META_KEY], weights)
        if kind is not None and meta["kind"] != kind:  # replaced by another kind between the two reads
            raise ValueError(f"'{directory}' holds a '{meta['kind']}' artifact, but a '{kind}' was expected.")
    return meta, state


def load_weights(model: torch.nn.Module, state: dict[str, torch.Tensor], directory: str | os.PathLike) -> None:
    """``model.load_state_dict(state)`` with an error that names the artifact instead of torch's traceback."""
    try:
        model.load_state_dict(state)
    except RuntimeError as error:
        first = str(error).strip().splitlines()
        raise ValueError(
            f"the weights in '{directory}' do not fit the model its config describes ({' '.join(first)[:300]}); "
            "the artifact is damaged or was edited: retrain or re-export it."
        ) from error


def config_from_dict(config_cls: type[C], data: dict[str, Any]) -> C:
    """Build a (possibly nested) dataclass config from a dict, checking field names and value types.

    Unknown keys, missing required fields and values of the wrong type are errors that name the field.
    """
    if not isinstance(data, dict):
        raise TypeError(f"{config_cls.__name__} must be built from a dict, got {type(data).__name__}.")
    fields = {f.name: f for f in dataclasses.fields(config_cls)}
    unknown = set(data) - set(fields)
    if unknown:
        raise ValueError(f"Unknown fields {sorted(unknown)} for {config_cls.__name__}; known: {sorted(fields)}")
    missing = [
        n
        for n, f in fields.items()
        if n not in data and f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
    ]
    if missing:
        raise ValueError(f"{config_cls.__name__} is missing the required fields {missing}.")
    hints = typing.get_type_hints(config_cls)
    kwargs = {}
    for name, value in data.items():
        kwargs[name] = _convert(value, hints.get(name, Any), f"{config_cls.__name__}.{name}")
    return config_cls(**kwargs)


def _convert(value: Any, hint: Any, where: str) -> Any:
    """``value`` (from JSON) as the annotated type ``hint``: lists become tuples, dicts dataclasses."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any or hint is object:
        return value
    if origin in (typing.Union, types.UnionType):
        for option in args:
            try:
                return _convert(value, option, where)
            except (TypeError, ValueError):
                continue
        raise TypeError(f"{where} must be {_name(hint)}, got {value!r:.80}.")
    if hint is type(None):
        if value is not None:
            raise TypeError(f"{where} must be null, got {value!r:.80}.")
        return None
    if origin is typing.Literal:
        if value not in args:
            raise ValueError(f"{where} must be one of {list(args)}, got {value!r:.80}.")
        return value
    if dataclasses.is_dataclass(hint):
        if not isinstance(value, dict):
            raise TypeError(f"{where} must be an object of {hint.__name__} fields, got {value!r:.80}.")
        return config_from_dict(hint, value)
    if hint is bool:
        if not isinstance(value, bool):
            raise TypeError(f"{where} must be true or false, got {value!r:.80}.")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise TypeError(f"{where} must be an integer, got {value!r:.80}.")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise TypeError(f"{where} must be a finite number, got {value!r:.80}.")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise TypeError(f"{where} must be a string, got {value!r:.80}.")
        return value
    if origin in (tuple, list) or hint in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise TypeError(f"{where} must be a list, got {value!r:.80}.")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise TypeError(f"{where} must have {len(args)} entries, got {len(value)}.")
            items = [_convert(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args))]
        else:
            item = args[0] if args else Any
            items = [_convert(v, item, f"{where}[{i}]") for i, v in enumerate(value)]
        return tuple(items) if (origin is tuple or hint is tuple) else items
    if origin is dict or hint is dict:
        if not isinstance(value, dict):
            raise TypeError(f"{where} must be an object, got {value!r:.80}.")
        return value
    return value  # an annotation this checker does not know: the config's own checks apply


def _name(hint: Any) -> str:
    return getattr(hint, "__name__", None) or str(hint).replace("typing.", "")
