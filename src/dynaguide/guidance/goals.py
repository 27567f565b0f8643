"""Guidance conditions and the DynaGuide metric (Eq. 2 of Du & Song, 2025).

    d(ẑ) = log Σ_i w⁺_i exp(−dist(z⁺_i, ẑ) / σ)  −  log Σ_j w⁻_j exp(−dist(z⁻_j, ẑ) / σ)

Higher is better. The log-sum-exp is a soft minimum over conditions, so goals that the current
observation cannot reach are down-weighted automatically. Either set may be empty (seek-only or
avoid-only), but not both. ``dist`` is the Euclidean norm of the difference of the flattened
latents (the paper reports the plain norm steers better than the squared one it derives).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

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
        per_sample: the banks are ``(B, P, *latent_shape)``: sample b of a batch is scored against
            its own conditions (e.g. batched rollouts in different scenes, each with its own goals).
    """

    positives: torch.Tensor | None = None
    negatives: torch.Tensor | None = None
    sigma: float = 1.0
    distance: Distance = "euclidean"
    positive_weights: torch.Tensor | None = None
    negative_weights: torch.Tensor | None = None
    per_sample: bool = False

    def __post_init__(self) -> None:
        self.positives = _as_bank(self.positives, "positives", self.per_sample)
        self.negatives = _as_bank(self.negatives, "negatives", self.per_sample)
        if self.positives is None and self.negatives is None:
            raise ValueError(
                "GoalSet needs at least one desired or undesired outcome: pass `positives` "
                "(outcomes to seek) and/or `negatives` (outcomes to avoid); both were empty."
            )
        skip = 2 if self.per_sample else 1
        if self.positives is not None and self.negatives is not None:
            if self.positives.shape[skip:] != self.negatives.shape[skip:]:
                raise ValueError(
                    f"positives have latent shape {tuple(self.positives.shape[skip:])} but negatives "
                    f"{tuple(self.negatives.shape[skip:])}: embed both with the same encoder."
                )
            if self.per_sample and self.positives.shape[0] != self.negatives.shape[0]:
                raise ValueError("per-sample positives and negatives must cover the same batch.")
        if not (self.sigma > 0 and torch.isfinite(torch.tensor(float(self.sigma)))):
            raise ValueError(f"sigma must be a positive finite temperature, got {self.sigma}.")
        if self.distance not in ("euclidean", "squared"):
            raise ValueError(f"distance must be 'euclidean' or 'squared', got {self.distance!r}.")
        self.positive_weights = _as_weights(self.positive_weights, self.positives, "positive", skip)
        self.negative_weights = _as_weights(self.negative_weights, self.negatives, "negative", skip)

    @property
    def latent_shape(self) -> tuple[int, ...]:
        bank = self.positives if self.positives is not None else self.negatives
        return tuple(bank.shape[2 if self.per_sample else 1 :])

    def to(self, device: torch.device | str) -> "GoalSet":
        move = lambda t: None if t is None else t.to(device)
        return GoalSet(
            move(self.positives),
            move(self.negatives),
            self.sigma,
            self.distance,
            move(self.positive_weights),
            move(self.negative_weights),
            self.per_sample,
        )

    def select(self, rows: Any) -> "GoalSet":
        """The goal set of the envs ``rows`` of a batch: per-sample banks indexed (the weights are per
        condition, shared by every sample); a shared goal set serves any batch as it is."""
        if not self.per_sample:
            return self
        index = torch.as_tensor(rows, dtype=torch.long)
        pick = lambda t: None if t is None else t[index]
        return dataclasses.replace(self, positives=pick(self.positives), negatives=pick(self.negatives))

    def score(self, predicted: torch.Tensor) -> torch.Tensor:
        """Eq. 2 for a batch of predicted latents ``(B, *latent_shape)`` -> ``(B,)``."""
        if tuple(predicted.shape[1:]) != self.latent_shape:
            raise ValueError(
                f"predicted latents have shape {tuple(predicted.shape[1:])} per sample but the goal "
                f"set holds {self.latent_shape}: the dynamics model and the goal embeddings must "
                "share one latent space."
            )
        z = predicted.flatten(1)  # (B, D)
        bank = self.positives if self.positives is not None else self.negatives
        if self.per_sample and bank.shape[0] != z.shape[0]:
            raise ValueError(f"per-sample goal banks cover {bank.shape[0]} samples but {z.shape[0]} were predicted.")
        d = torch.zeros(z.shape[0], dtype=z.dtype, device=z.device)
        if self.positives is not None:
            d = d + self._soft_min_term(z, self.positives, self.positive_weights)
        if self.negatives is not None:
            d = d - self._soft_min_term(z, self.negatives, self.negative_weights)
        return d

    def _soft_min_term(self, z: torch.Tensor, bank: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
        # log Σ_i w_i exp(−dist(z_i, ẑ)/σ) for every sample: (B, K) distances -> (B,)
        if self.per_sample:  # bank (B, K, ...): each sample against its own conditions
            sq = (z[:, None, :] - bank.flatten(2).to(z)).pow(2).sum(-1)  # (B, K)
            dist = sq if self.distance == "squared" else torch.sqrt(sq.clamp_min(1e-12))
        else:
            dist = pairwise_distance(z, bank.flatten(1).to(z), self.distance)
        return torch.logsumexp(-dist / self.sigma + weights.to(z).log(), dim=1)


def pairwise_distance(z: torch.Tensor, bank: torch.Tensor, kind: Distance = "euclidean") -> torch.Tensor:
    """(B, D) × (K, D) -> (B, K) Euclidean or squared distances, differentiable at zero distance."""
    sq = (z[:, None, :] - bank[None, :, :]).pow(2).sum(-1)  # (B, K); exact, no cancellation
    if kind == "squared":
        return sq
    # sqrt has an infinite derivative at 0: a prediction exactly on a goal gets gradient 0 instead
    return torch.sqrt(sq.clamp_min(1e-12))


def _as_bank(x: torch.Tensor | None, name: str, per_sample: bool = False) -> torch.Tensor | None:
    if x is None:
        return None
    x = torch.as_tensor(x, dtype=torch.float32)
    lead = 2 if per_sample else 1
    if x.ndim < lead + 1:
        layout = "(B, K, *latent_shape)" if per_sample else "(K, *latent_shape)"
        raise ValueError(f"{name} must be a batch of latents {layout}; got shape {tuple(x.shape)}.")
    if x.shape[lead - 1] == 0:
        return None
    if not torch.isfinite(x).all():
        bad = (~torch.isfinite(x.flatten(lead))).any(-1).nonzero().tolist()
        raise ValueError(f"{name} embeddings {bad} contain NaN or inf: re-embed those goal images.")
    return x


def _as_weights(w: torch.Tensor | None, bank: torch.Tensor | None, name: str, skip: int = 1) -> torch.Tensor | None:
    if bank is None:
        if w is not None and len(w):
            raise ValueError(f"{name}_weights were given but there are no {name} conditions.")
        return None
    k = bank.shape[skip - 1]  # conditions per sample
    if w is None:
        return torch.ones(k)
    w = torch.as_tensor(w, dtype=torch.float32).flatten()
    if w.shape[0] != k or not (w > 0).all() or not torch.isfinite(w).all():
        raise ValueError(f"{name}_weights must be {k} positive finite numbers (one per condition); got {w.tolist()}.")
    return w
