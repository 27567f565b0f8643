"""Errors the adapters raise when a policy cannot be steered as it is.

Each names what was found and what to do instead. They subclass the built-in ValueError/TypeError, so
callers that catch those keep working.
"""

from __future__ import annotations


class NotADiffusionPolicyError(TypeError):
    """The object has no denoising loop the adapter knows how to replace."""


class FlowMatchingPolicyError(ValueError):
    """The policy samples with flow matching (a velocity field + Euler steps), not a DDPM/DDIM scheduler.

    DynaGuide's guidance (Eq. 3) shifts the predicted noise ε by sqrt(1 − ᾱ_t)·∇d; a flow-matching
    policy has no ε and no ᾱ_t, so it needs a different guidance rule (e.g. LeRobot's RTC wrapper).
    """


class UnsupportedPredictionTypeError(ValueError):
    """The noise scheduler's prediction type cannot be converted to ε for guidance."""


class ActionShapeMismatchError(ValueError):
    """The action chunk the policy samples does not have the shape the guide's model expects."""


class AlreadySteeredError(RuntimeError):
    """attach() was called on a policy that is already steered; detach() the first handle first."""
