"""Steer a Diffusion Policy of Chi et al. (real-stanford/diffusion_policy layout) in place.

Those policies (``DiffusionUnetLowdimPolicy``, ``DiffusionUnetImagePolicy``,
``DiffusionUnetHybridImagePolicy``) share one loop::

    conditional_sample(condition_data, condition_mask, local_cond=None, global_cond=None,
                       generator=None, **scheduler_step_kwargs) -> trajectory (B, T, D)

with ``self.model`` a ``ConditionalUnet1D(sample, timestep, local_cond, global_cond)``,
``self.noise_scheduler``, ``self.num_inference_steps``, ``self.action_dim`` and a
``LinearNormalizer`` in ``self.normalizer``. When observations are inpainted into the trajectory
(``obs_as_global_cond=False``) it is ``(B, T, action_dim + obs_dim)``; the known entries
(``condition_mask``) are written back before every model call and once at the end. The adapter keeps
exactly that, and guides only the action dimensions ``[..., :action_dim]``: the guide sees an action
chunk ``(B, T, action_dim)`` in the policy's normalised action space, and :func:`make_action_transform`
keeps it there by default (raw units only with ``raw_units=True``).

``attach`` swaps the instance's ``conditional_sample`` and wraps ``predict_action(obs_dict)`` to
capture the raw (un-normalised: the normaliser runs inside ``predict_action``) observation dict for
``guide_factory(obs_dict) -> Guide | None``, called once per chunk.
"""

from __future__ import annotations

import contextlib
import dataclasses
from dataclasses import dataclass, field
from typing import Any, Callable

import torch

from ..guidance.guide import Guide
from ..guidance.sampler import SamplerConfig, Trace, guided_sample
from .errors import NotADiffusionPolicyError
from .patching import (
    CheckedGuide,
    SteeringHandle,
    as_guide_factory,
    attached,
    check_diffusion_scheduler,
    default_sampler_config,
    recording_method,
)

GuideFactory = Callable[[Any], "Guide | None"]


@dataclass(eq=False)
class DiffusionPolicySteering(SteeringHandle):
    """The handle :func:`attach` returns (fields: :class:`dynaguide.adapters.patching.SteeringHandle`)."""

    _obs_dict: Any = field(default=None, repr=False)


class ActionDimsGuide:
    """Apply a guide to the first ``action_dim`` channels of an inpainted trajectory; zero elsewhere."""

    def __init__(self, guide: Guide, num_action_channels: int) -> None:
        self.guide = guide
        self.num_action_channels = int(num_action_channels)

    @property
    def scale(self) -> float:
        return self.guide.scale

    def __call__(self, x_t: torch.Tensor, t: int) -> torch.Tensor:
        grad = torch.zeros_like(x_t)
        grad[..., : self.num_action_channels] = self.guide(x_t[..., : self.num_action_channels], t)
        return grad


def attach(
    policy: Any,
    guide_factory: GuideFactory | Guide,
    sampler_config: SamplerConfig | None = None,
    *,
    record_trace: bool = False,
) -> DiffusionPolicySteering:
    """Steer ``policy`` until :func:`detach`. Same contract as :func:`dynaguide.adapters.lerobot.attach`;
    the factory receives the ``obs_dict`` of the ``predict_action`` call in progress (or None)."""
    _check_policy(policy)
    DiffusionPolicySteering.check_not_steered(policy)
    if sampler_config is None:
        sampler_config = default_sampler_config(guide_factory, int(policy.num_inference_steps))
    guide_factory = as_guide_factory(guide_factory)
    handle = DiffusionPolicySteering(policy, guide_factory, sampler_config, record_trace)
    if hasattr(policy, "predict_action"):
        handle._patches.bind(policy, "predict_action", recording_method(policy.predict_action, handle, "_obs_dict"))
    handle._patches.bind(policy, "conditional_sample", _make_guided_conditional_sample(handle))
    handle.register()
    return handle


def detach(handle: DiffusionPolicySteering) -> None:
    """Undo :func:`attach`; the policy is bit-for-bit what it was."""
    handle.release()
    handle._obs_dict = None


def steer(
    policy: Any,
    guide_factory: GuideFactory | Guide,
    sampler_config: SamplerConfig | None = None,
    *,
    record_trace: bool = False,
) -> contextlib.AbstractContextManager[DiffusionPolicySteering]:
    """``with steer(policy, factory) as handle: ...`` — attach, and detach on exit (also on errors)."""
    return attached(attach, detach, policy, guide_factory, sampler_config, record_trace=record_trace)


def executed_window(policy: Any) -> slice:
    """``[n_obs_steps − 1 : n_obs_steps − 1 + n_action_steps]``: the part ``predict_action`` returns as 'action'."""
    start = int(policy.n_obs_steps) - 1
    return slice(start, start + int(policy.n_action_steps))


def make_action_transform(
    policy: Any, window: str = "executed", *, raw_units: bool = False
) -> Callable[[torch.Tensor], torch.Tensor]:
    """Map the guided (normalised, full-horizon) action chunk to what the dynamics model was trained on.

    Default: the executed window in the policy's normalised units, ``x[:, executed_window]`` (what
    ``dynaguide train-dynamics`` trains on). ``raw_units=True`` is only for a model trained on raw
    chunks: it adds the policy's own differentiable un-normalisation,
    ``policy.normalizer['action'].unnormalize(x[:, executed_window])``.
    """
    if window not in ("executed", "full"):
        raise ValueError(f"window must be 'executed' or 'full', got {window!r}.")
    if not isinstance(raw_units, bool):
        raise TypeError(f"raw_units must be True or False, got {raw_units!r} (the window is the first argument).")
    part = executed_window(policy) if window == "executed" else slice(None)

    def transform(x: torch.Tensor) -> torch.Tensor:
        x = x[:, part]
        return policy.normalizer["action"].unnormalize(x) if raw_units else x

    return transform


def _check_policy(policy: Any) -> None:
    missing = [
        a for a in ("conditional_sample", "model", "num_inference_steps", "action_dim") if not hasattr(policy, a)
    ]
    if missing:
        raise NotADiffusionPolicyError(
            f"{type(policy).__name__} lacks {missing}: expected a Diffusion Policy (Chi et al.) with "
            "conditional_sample(condition_data, condition_mask, ...), .model, .noise_scheduler, "
            ".num_inference_steps and .action_dim. For LeRobot policies use dynaguide.adapters.lerobot."
        )
    check_diffusion_scheduler(getattr(policy, "noise_scheduler", None), type(policy).__name__)


def _make_guided_conditional_sample(handle: DiffusionPolicySteering) -> Callable[..., torch.Tensor]:
    def conditional_sample(
        self,
        condition_data: torch.Tensor,
        condition_mask: torch.Tensor,
        local_cond: torch.Tensor | None = None,
        global_cond: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        **scheduler_kwargs: Any,
    ) -> torch.Tensor:
        config = handle.sampler_config
        if "eta" in scheduler_kwargs:
            config = dataclasses.replace(config, eta=float(scheduler_kwargs.pop("eta")))
        if scheduler_kwargs:
            raise TypeError(
                f"scheduler.step keyword arguments {sorted(scheduler_kwargs)} are not supported while steered "
                "(only eta, through SamplerConfig.eta)."
            )
        # the prior exactly as the original loop draws it
        noise = torch.randn(
            condition_data.shape, dtype=condition_data.dtype, device=condition_data.device, generator=generator
        )
        action_dim = int(self.action_dim)
        guide = handle.guide_factory(handle._obs_dict)
        checked = None
        if guide is not None:
            actions_shape = (*condition_data.shape[:-1], action_dim)
            checked = CheckedGuide(guide, f"Diffusion Policy normalised actions {actions_shape}")
            if condition_data.shape[-1] != action_dim:  # observations inpainted after the action channels
                checked = ActionDimsGuide(checked, action_dim)
        trace = Trace() if handle.record_trace else None

        def denoiser(x: torch.Tensor, t: torch.Tensor, cond: Any) -> torch.Tensor:
            # inpainting, as the original loop does it: the known entries are written into the sampler's
            # own x_t (in place) before the model, the guide and the scheduler step see it
            x[condition_mask] = condition_data[condition_mask]
            return self.model(x, t, local_cond=local_cond, global_cond=global_cond)

        trajectory = guided_sample(denoiser, self.noise_scheduler, noise, None, checked, config, generator, trace)
        trajectory[condition_mask] = condition_data[condition_mask]
        handle.last_guide, handle.last_trace = guide, trace
        handle.chunks_sampled += 1
        return trajectory

    return conditional_sample
