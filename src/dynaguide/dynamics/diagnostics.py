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


def error_by_progress(
    model: LatentDynamicsModel, data: DynamicsData, bins: int = 5, n: int = 2048, seed: int = 0
) -> list[dict[str, float]]:
    g = torch.Generator().manual_seed(seed)
    idx = torch.randint(len(data), (min(n, len(data)),), generator=g)
    err = _errors(model, data, idx, data.actions[idx])
    prog = data.progress[idx]
    rows = []
    for i in range(bins):
        lo, hi = i / bins, (i + 1) / bins
        m = (prog >= lo) & ((prog < hi) if i < bins - 1 else (prog <= hi))
        rows.append(
            {
                "progress_from": lo,
                "progress_to": hi,
                "n": int(m.sum()),
                "error": err[m].mean().item() if m.any() else float("nan"),
            }
        )
    return rows


@torch.no_grad()
def goal_retrieval(
    predicted: torch.Tensor,
    labels: list[str],
    goal_sets: dict[str, torch.Tensor],
    sigma: float,
    current: torch.Tensor | None = None,
    distance: str = "euclidean",
) -> dict:
    """Does each predicted outcome lie nearest (Eq. 2 soft-min) to its own behaviour's goal set?

    Args:
        predicted: ``(n, *latent)`` predicted outcome latents ẑ of held-out demos.
        labels: the behaviour each demo really did (a key of ``goal_sets``).
        goal_sets: behaviour -> ``(K, *latent)`` goal latents.
        sigma: the soft-min temperature of Eq. 2.
        distance: Eq. 2's distance, ``"euclidean"`` or ``"squared"``.
        current: ``(n, *latent)`` latents of the observations the predictions start from. With it the
            score is the *gain* d_b(ẑ) − d_b(z_t): how much the chunk moves the outcome toward each set.
            That is what guidance acts on (∇d), and it removes what the scene already shares with every
            set (parts that were already in some other behaviour's goal state).

    Returns ``{"behaviours", "confusion" (rows: true, columns: retrieved, counts), "accuracy" per true
    behaviour, "mean_accuracy"}``.
    """
    from ..guidance.goals import GoalSet

    names = list(goal_sets)
    unknown = set(labels) - set(names)
    if unknown:
        raise ValueError(f"labels {sorted(unknown)} have no goal set; goal sets exist for {names}.")
    if len(labels) != predicted.shape[0] or (current is not None and current.shape != predicted.shape):
        raise ValueError("predicted, labels and current must describe the same demos (one row each).")
    sets = [GoalSet(goal_sets[b], sigma=sigma, distance=distance) for b in names]
    scores = torch.stack([g.score(predicted) for g in sets], dim=1)  # (n, B)
    if current is not None:
        scores = scores - torch.stack([g.score(current) for g in sets], dim=1)
    retrieved = scores.argmax(dim=1).tolist()
    confusion = [[0] * len(names) for _ in names]
    for true, got in zip(labels, retrieved):
        confusion[names.index(true)][got] += 1
    accuracy = {b: (confusion[i][i] / max(sum(confusion[i]), 1)) for i, b in enumerate(names)}
    return {
        "behaviours": names,
        "confusion": confusion,
        "accuracy": accuracy,
        "mean_accuracy": sum(accuracy.values()) / len(accuracy),
    }
