"""The paper's toy guidance model: a classifier of which outcome a (observation, noisy chunk) leads to.

    p(c | o, a^k) = softmax(MLP([features(o), flatten(a^k)]))_c,     d = Σ_c w_c log p_c

Trained with cross-entropy on the behaviour each demonstration ended in, with the same noise
augmentation as the latent dynamics model (half of each batch noised at k ~ Geometric(0.05));
without it, the classifier steers against its target (measured on the toy: its gradient at the noisy
chunks guidance queries points away from the sought colour).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from ..artifact import load_module

KIND = "outcome_classifier"


@dataclass
class OutcomeClassifierConfig:
    """Args:
    feature_dim: size of the observation feature vector.
    action_dim / horizon: the chunk (policy's normalised action space).
    classes: outcome labels, in logit order.
    hidden / depth: MLP width and number of hidden layers.
    """

    feature_dim: int = 12
    action_dim: int = 2
    horizon: int = 16
    classes: tuple[str, ...] = ("blue", "red", "green", "yellow")
    hidden: int = 256
    depth: int = 3


class OutcomeClassifier(nn.Module):
    def __init__(self, config: OutcomeClassifierConfig) -> None:
        super().__init__()
        self.config = c = config
        layers, width = [], c.feature_dim + c.horizon * c.action_dim
        for _ in range(c.depth):
            layers += [nn.Linear(width, c.hidden), nn.LayerNorm(c.hidden), nn.GELU()]
            width = c.hidden
        self.net = nn.Sequential(*layers, nn.Linear(width, len(c.classes)))

    def forward(self, features: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """features (B, F), actions (B, H, A) -> logits (B, C)."""
        c = self.config
        if actions.shape[1:] != (c.horizon, c.action_dim):
            raise ValueError(f"action chunks must be (B, {c.horizon}, {c.action_dim}); got {tuple(actions.shape)}.")
        if features.shape[-1] != c.feature_dim:
            raise ValueError(f"observation features must have {c.feature_dim} values; got {features.shape[-1]}.")
        if features.shape[0] == 1 and actions.shape[0] > 1:
            features = features.expand(actions.shape[0], -1)
        return self.net(torch.cat([features, actions.flatten(1)], dim=-1))

    def loss(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        return F.cross_entropy(self(batch["features"], batch["actions"]), batch["label"])


def load_classifier(directory) -> OutcomeClassifier:
    return load_module(directory, KIND, OutcomeClassifier, OutcomeClassifierConfig)[0]
