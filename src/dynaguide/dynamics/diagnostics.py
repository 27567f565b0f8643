"""Checks to run on a dynamics model before steering with it.

1. ``action_sensitivity``: does the prediction depend on the action chunk? Prediction error with the
   real chunk vs with a chunk taken from another window. A model that ignores actions has ratio ≈ 1
   and cannot steer anything.
2. ``error_by_progress``: does the error fall as the segment progresses? Near the end of a
   behaviour the outcome is nearly determined, so a healthy model's error drops.
"""

from __future__ import annotations

import torch

from .modeling_dynamics import LatentDynamicsModel
from .training import DynamicsData


@torch.no_grad()
def _errors(model: LatentDynamicsModel, data: DynamicsData, idx: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    b = data.batch(idx)
    pred = model(b["tokens"], b.get("proprio"), actions)
    return (pred - b["target"]).flatten(1).norm(dim=1)  # (n,) Euclidean error, the metric's distance


def action_sensitivity(model: LatentDynamicsModel, data: DynamicsData, n: int = 512, seed: int = 0) -> dict[str, float]:
    g = torch.Generator().manual_seed(seed)
    idx = torch.randint(len(data), (n,), generator=g)
    other = torch.randint(len(data), (n,), generator=g)
    real = _errors(model, data, idx, data.actions[idx]).mean().item()
    shuffled = _errors(model, data, idx, data.actions[other]).mean().item()
    return {"real_error": real, "shuffled_error": shuffled, "ratio": shuffled / max(real, 1e-12)}


def error_by_progress(model: LatentDynamicsModel, data: DynamicsData, bins: int = 5, n: int = 2048,
                      seed: int = 0) -> list[dict[str, float]]:
    g = torch.Generator().manual_seed(seed)
    idx = torch.randint(len(data), (min(n, len(data)),), generator=g)
    err = _errors(model, data, idx, data.actions[idx])
    prog = data.progress[idx]
    rows = []
    for i in range(bins):
        lo, hi = i / bins, (i + 1) / bins
        m = (prog >= lo) & ((prog < hi) if i < bins - 1 else (prog <= hi))
        rows.append({"progress_from": lo, "progress_to": hi, "n": int(m.sum()),
                     "error": err[m].mean().item() if m.any() else float("nan")})
    return rows
