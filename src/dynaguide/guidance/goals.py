"""Guidance conditions and the DynaGuide metric (Eq. 2 of Du & Song, 2025).

    d(ẑ) = log Σ_i w⁺_i exp(−dist(z⁺_i, ẑ) / σ)  −  log Σ_j w⁻_j exp(−dist(z⁻_j, ẑ) / σ)

Higher is better. The log-sum-exp is a soft minimum over conditions, so goals that the current
observation cannot reach are down-weighted automatically. Either set may be empty (seek-only or
avoid-only), but not both. ``dist`` is the Euclidean norm of the difference of the flattened
latents (the paper reports the plain norm steers better than the squared one it derives).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch

Distance = Literal["euclidean", "squared"]


@dataclass
class GoalSet:
    """Embeddings of desired (``positives``) and undesired (``negatives``) outcomes.

    Args:
        positives: ``(P, *latent_shape)`` latents of outcomes to seek, or ``None``.
        negatives: ``(Q, *latent_shape)`` latents of outcomes to avoid, or ``None``.
        sigma: temperature σ of the soft-min. Scale it with the latent size: distances grow with
            sqrt(latent dimension) (the paper's 15–40 is for 98,304-dim DINOv2 grids).
        distance: ``"euclidean"`` (paper default) or ``"squared"``.
        positive_weights / negative_weights: optional ``(P,)`` / ``(Q,)`` positive weights per
            condition; they enter as ``log w`` inside the log-sum-exp.
    """

    positives: torch.Tensor | None = None
    negatives: torch.Tensor | None = None
    sigma: float = 1.0
    distance: Distance = "euclidean"
    positive_weights: torch.Tensor | None = None
    negative_weights: torch.Tensor | None = None

    def __post_init__(self) -> None:
        self.positives = _as_bank(self.positives, "positives")
        self.negatives = _as_bank(self.negatives, "negatives")
        if self.positives is None and self.negatives is None:
            raise ValueError(
                "GoalSet needs at least one desired or undesired outcome: pass `positives` "
                "(outcomes to seek) and/or `negatives` (outcomes to avoid); both were empty."
            )
        if self.positives is not None and self.negatives is not None:
            if self.positives.shape[1:] != self.negatives.shape[1:]:
                raise ValueError(
                    f"positives have latent shape {tuple(self.positives.shape[1:])} but negatives "
                    f"{tuple(self.negatives.shape[1:])}: embed both with the same encoder."
                )
        if not (self.sigma > 0 and torch.isfinite(torch.tensor(float(self.sigma)))):
            raise ValueError(f"sigma must be a positive finite temperature, got {self.sigma}.")
        if self.distance not in ("euclidean", "squared"):
            raise ValueError(f"distance must be 'euclidean' or 'squared', got {self.distance!r}.")
        self.positive_weights = _as_weights(self.positive_weights, self.positives, "positive")
        self.negative_weights = _as_weights(self.negative_weights, self.negatives, "negative")

    @property
    def latent_shape(self) -> tuple[int, ...]:
        bank = self.positives if self.positives is not None else self.negatives
        return tuple(bank.shape[1:])

    def to(self, device: torch.device | str) -> "GoalSet":
        move = lambda t: None if t is None else t.to(device)  # noqa: E731
        return GoalSet(move(self.positives), move(self.negatives), self.sigma, self.distance,
                       move(self.positive_weights), move(self.negative_weights))

    def score(self, predicted: torch.Tensor) -> torch.Tensor:
        """Eq. 2 for a batch of predicted latents ``(B, *latent_shape)`` -> ``(B,)``."""
        if tuple(predicted.shape[1:]) != self.latent_shape:
            raise ValueError(
                f"predicted latents have shape {tuple(predicted.shape[1:])} per sample but the goal "
                f"set holds {self.latent_shape}: the dynamics model and the goal embeddings must "
                "share one latent space."
            )
        z = predicted.flatten(1)  # (B, D)
        d = torch.zeros(z.shape[0], dtype=z.dtype, device=z.device)
        if self.positives is not None:
            d = d + self._soft_min_term(z, self.positives, self.positive_weights)
        if self.negatives is not None:
            d = d - self._soft_min_term(z, self.negatives, self.negative_weights)
        return d

    def _soft_min_term(self, z: torch.Tensor, bank: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
        # log Σ_i w_i exp(−dist(z_i, ẑ)/σ) for every sample: (B, K) distances -> (B,)
        dist = pairwise_distance(z, bank.flatten(1).to(z), self.distance)
        return torch.logsumexp(-dist / self.sigma + weights.to(z).log(), dim=1)


def pairwise_distance(z: torch.Tensor, bank: torch.Tensor, kind: Distance = "euclidean") -> torch.Tensor:
    """(B, D) × (K, D) -> (B, K) Euclidean or squared distances, differentiable at zero distance."""
    sq = (z[:, None, :] - bank[None, :, :]).pow(2).sum(-1)  # (B, K); exact, no cancellation
    if kind == "squared":
        return sq
    # sqrt has an infinite derivative at 0: a prediction exactly on a goal gets gradient 0 instead
    return torch.sqrt(sq.clamp_min(1e-12))


def _as_bank(x: torch.Tensor | None, name: str) -> torch.Tensor | None:
    if x is None:
        return None
    x = torch.as_tensor(x, dtype=torch.float32)
    if x.ndim < 2:
        raise ValueError(f"{name} must be a batch of latents (K, *latent_shape); got shape {tuple(x.shape)}.")
    if x.shape[0] == 0:
        return None
    if not torch.isfinite(x).all():
        bad = (~torch.isfinite(x.flatten(1))).any(1).nonzero().flatten().tolist()
        raise ValueError(f"{name} embeddings {bad} contain NaN or inf: re-embed those goal images.")
    return x


def _as_weights(w: torch.Tensor | None, bank: torch.Tensor | None, name: str) -> torch.Tensor | None:
    if bank is None:
        if w is not None and len(w):
            raise ValueError(f"{name}_weights were given but there are no {name} conditions.")
        return None
    if w is None:
        return torch.ones(bank.shape[0])
    w = torch.as_tensor(w, dtype=torch.float32).flatten()
    if w.shape[0] != bank.shape[0] or not (w > 0).all() or not torch.isfinite(w).all():
        raise ValueError(
            f"{name}_weights must be {bank.shape[0]} positive finite numbers (one per condition); "
            f"got {w.tolist()}."
        )
    return w
