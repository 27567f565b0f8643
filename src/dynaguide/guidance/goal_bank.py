"""Goal banks on disk: named sets of goal latents (e.g. one per colour) as one safetensors file.

    goals.safetensors   tensor "<name>" (K, *latent) per goal name; header: {"format": ..., "names": [...]}

Safetensors and JSON only, so a goal bank someone hands you can be loaded without running code
(the pickled ``goals.pt`` of dynaguide 0.1 is refused, never loaded).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch

FORMAT = "dynaguide-goal-bank/1"
FILE = "goals.safetensors"
LEGACY_FILE = "goals.pt"
META_KEY = "dynaguide"


def save_goal_bank(path: str | os.PathLike, latents: dict[str, torch.Tensor]) -> Path:
    from safetensors.torch import save

    from ..atomic import atomic_write_bytes

    path = Path(path)
    _check(latents, path)
    tensors = {name: t.detach().cpu().to(torch.float32).contiguous() for name, t in latents.items()}
    blob = save(tensors, metadata={"format": "pt", META_KEY: json.dumps({"format": FORMAT, "names": list(latents)})})
    atomic_write_bytes(path, blob)
    return path


def load_goal_bank(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """Read a bank written by :func:`save_goal_bank`; the names keep their saved order."""
    from safetensors import safe_open

    path = Path(path)
    if path.suffix == ".pt" or (not path.exists() and path.with_name(LEGACY_FILE).exists() and path.name == FILE):
        legacy = path if path.suffix == ".pt" else path.with_name(LEGACY_FILE)
        raise ValueError(
            f"'{legacy}' is a goal bank in the old pickle format, which dynaguide no longer loads (unpickling can run "
            f"code); rebuild it as {FILE} with `dynaguide touchcubes-train` (it re-embeds the goals in seconds)."
        )
    if not path.is_file():
        raise FileNotFoundError(f"no goal bank at '{path}'; build one with `dynaguide touchcubes-train`.")
    try:
        with safe_open(str(path), "pt") as f:
            header = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as error:  # SafetensorError or OSError
        raise ValueError(
            f"'{path}' is not a readable goal bank ({error}); it is truncated or corrupt: rebuild it."
        ) from error
    try:
        info = json.loads(header[META_KEY])
        names = info["names"]
        ok = info.get("format") == FORMAT and isinstance(names, list) and sorted(names) == sorted(tensors)
    except (KeyError, TypeError, json.JSONDecodeError):
        ok = False
    if not ok:
        raise ValueError(f"'{path}' is a safetensors file but not a dynaguide goal bank ({FORMAT}); pass a goal bank.")
    bank = {name: tensors[name] for name in names}
    _check(bank, path)
    return bank


def _check(latents: dict[str, torch.Tensor], path: Path) -> None:
    if not isinstance(latents, dict) or not latents:
        raise ValueError(f"goal bank '{path}': expected a non-empty dict of name -> (K, *latent) tensors.")
    shapes = set()
    for name, t in latents.items():
        if not isinstance(name, str) or not isinstance(t, torch.Tensor) or t.ndim < 2 or len(t) == 0:
            raise ValueError(f"goal bank '{path}': entry {name!r} must be a non-empty (K, *latent) tensor.")
        if not t.is_floating_point() or not bool(torch.isfinite(t).all()):
            raise ValueError(f"goal bank '{path}': entry {name!r} must hold finite floats (found NaN/inf or integers).")
        shapes.add(tuple(t.shape[1:]))
    if len(shapes) > 1:
        raise ValueError(
            f"goal bank '{path}': entries have different latent shapes {sorted(shapes)}; embed them with one encoder."
        )
