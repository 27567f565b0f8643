"""Guides: the gradient ``∇_{x_t} d`` of a differentiable objective of the noisy action chunk, and its scale s.

A guide is any callable ``guide(x_t, t) -> ∇d`` with the shape of ``x_t`` and a ``scale`` attribute;
the sampler (``sampler.py``) assembles Eq. 3 from both, ε̂ = ε − s·sqrt(1 − ᾱ_t)·∇d. :class:`ObjectiveGuide` differentiates an arbitrary scalar-
per-sample objective (a classifier's weighted log-probabilities, a quadratic, a position target);
:func:`dynamics_objective` builds DynaGuide's objective, d(a) = GoalSet.score(h(context, a)), from a
dynamics model whose observation-only context was computed once for the current observation.
"""

from __future__ import annotations

import functools
import math
from typing import Any, Callable, Protocol

import torch

Objective = Callable[[torch.Tensor], torch.Tensor]  # actions (B, H, A) -> scores (B,), higher is better


class Guide(Protocol):
    scale: float  # s of Eq. 3, applied by the sampler (0: the sampler never calls the guide)

    def __call__(self, x_t: torch.Tensor, t: int) -> torch.Tensor: ...


def check_scale(scale: Any) -> float:
    """A guidance scale as a float; NaN/inf would silently drop the guidance at every step, so they are refused."""
    if (
        isinstance(scale, bool)
        or not isinstance(scale, (int, float))
        and not (isinstance(scale, torch.Tensor) and scale.numel() == 1)
    ):
        raise TypeError(f"the guidance scale must be a number, got {type(scale).__name__} {scale!r:.40}.")
    value = float(scale)
    if not math.isfinite(value):
        raise ValueError(
            f"the guidance scale must be finite, got {value}; pass a number such as 1.0 (0 turns guidance off)."
        )
    return value


class ObjectiveGuide:
    """``∇_{x_t} d(transform(x_t))`` for every sample of a batch at once, with the scale s the sampler applies.

    Samples do not interact inside ``objective`` (it must not mix the batch, e.g. no BatchNorm in
    train mode), so the gradient of ``d.sum()`` is exactly the per-sample gradient for any batch.

    Args:
        objective: maps a batch of chunks ``(B, H, A)`` to scores ``(B,)``.
        scale: guidance scale s of Eq. 3, applied by the sampler; 0 disables the guide (it is then never called).
        action_transform: optional differentiable map from the sampler's action space to the one
            the objective expects (e.g. un-normalisation, or slicing the executed window).
    """

    def __init__(
        self,
        objective: Objective,
        scale: float = 1.0,
        action_transform: Callable[[torch.Tensor], torch.Tensor] | None = None,
    ) -> None:
        if not callable(objective):
            raise TypeError(
                f"objective must be callable (actions (B, H, A) -> scores (B,)), got {type(objective).__name__}."
            )
        self.objective = objective
        self.scale = check_scale(scale)
        self.action_transform = action_transform

    def __call__(self, x_t: torch.Tensor, t: int) -> torch.Tensor:
        with torch.enable_grad():
            x = x_t.detach().requires_grad_(True)
            a = x if self.action_transform is None else self.action_transform(x)
            d = self.objective(a)
            if d.shape != (x.shape[0],):
                raise ValueError(
                    f"the guidance objective must return one score per sample, shape ({x.shape[0]},); "
                    f"got {tuple(d.shape)}."
                )
            (grad,) = torch.autograd.grad(d.sum(), x)
        return grad


def dynamics_objective(dynamics: Any, context: Any, goals: "GoalSet", compiled: bool = False) -> Objective:  # noqa: F821
    """DynaGuide's objective: Eq. 2 on the latent the dynamics model predicts for a chunk.

    ``context`` is what ``dynamics.encode_context`` returned for the current observation batch; it
    is reused unchanged by every gradient call of the chunk (K steps × M repeats). ``compiled``: run it
    through ``torch.compile`` (forward and backward fused; compiled once per model and batch layout).
    """
    score = _compiled_latent_score() if compiled else _latent_score
    return lambda actions: score(dynamics, context, goals, actions)


def _latent_score(dynamics: Any, context: Any, goals: Any, actions: torch.Tensor) -> torch.Tensor:
    return goals.score(dynamics.predict(context, actions))


@functools.cache
def _compiled_latent_score():
    # one compiled function for every chunk: the context and goals are its inputs, not constants
    # baked into a new closure each chunk (which would recompile at every chunk). torch's automatic
    # dynamic shapes: the first batch layout gets static kernels (at batch 1 far faster than dynamic
    # ones), a second layout (a compacted batch) one recompile with dynamic sizes that serves the rest.
    return torch.compile(_latent_score)


class GradientGuide:
    """A guide from a function that returns ∇d itself (``dynamics_gradient``), with the scale s the sampler applies."""

    def __init__(self, gradient: Callable[[torch.Tensor], torch.Tensor], scale: float = 1.0) -> None:
        self.gradient = gradient
        self.scale = check_scale(scale)

    def __call__(self, x_t: torch.Tensor, t: int) -> torch.Tensor:
        return self.gradient(x_t.detach())


def dynamics_gradient(
    dynamics: Any,
    context: Any,
    goals: "GoalSet",  # noqa: F821
    action_transform: Callable[[torch.Tensor], torch.Tensor] | None = None,
) -> Callable[[torch.Tensor], torch.Tensor]:
    """``actions -> ∇_actions d`` of :func:`dynamics_objective`, forward and backward compiled as one graph.

    ``torch.func.grad`` under ``torch.compile``: no autograd tape is recorded at run time, so a call has
    fewer operations than differentiating the compiled objective (``dynaguide bench``, batch 1, M = 4, the
    light decoder on quiet cores: 4.38× → 4.25× the base chunk in two runs; the gain per call is small and
    varies with the load). Its graphs have fixed shapes: every new input layout (batch size, goal-set
    size) compiles anew, so :class:`DynaGuide` uses it for one layout and the compiled objective for the rest.
    """
    gradient = _compiled_latent_score_gradient()
    return lambda actions: gradient(actions, dynamics, context, goals, action_transform)


def _summed_latent_score(actions, dynamics, context, goals, action_transform):
    # samples do not interact, so the gradient of the sum is each sample's own gradient (ObjectiveGuide)
    a = actions if action_transform is None else action_transform(actions)
    return _latent_score(dynamics, context, goals, a).sum()


@functools.cache
def _compiled_latent_score_gradient():
    return torch.compile(torch.func.grad(_summed_latent_score))


def classifier_objective(logits_fn: Callable[[torch.Tensor], torch.Tensor], weights: torch.Tensor) -> Objective:
    """The toy's objective d = Σ_c w_c log p_c(o, a) (e.g. w = (1, −⅓, −⅓, −⅓): seek one, avoid the rest)."""
    weights = torch.as_tensor(weights, dtype=torch.float32)

    def objective(actions: torch.Tensor) -> torch.Tensor:
        log_p = torch.log_softmax(logits_fn(actions), dim=-1)  # (B, C)
        if log_p.shape[-1] != weights.shape[0]:
            raise ValueError(f"{weights.shape[0]} class weights for a classifier of {log_p.shape[-1]} classes.")
        return (log_p * weights.to(log_p)).sum(-1)

    return objective
