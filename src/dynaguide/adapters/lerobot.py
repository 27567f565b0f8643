"""Steer a LeRobot ``DiffusionPolicy`` (lerobot 0.4.x and 0.6.x) without forking or subclassing it.

``attach`` replaces one instance's ``policy.diffusion.conditional_sample`` — the denoising loop every
call path goes through (``select_action``, ``predict_action_chunk``, the async server) — with
:func:`dynaguide.guidance.guided_sample` run on the policy's own ``unet``, ``noise_scheduler``,
``num_inference_steps``, ``horizon`` and action dimension. ``detach`` removes the instance attributes
again, so the policy is bit-for-bit its old self. Nothing on the class is touched.

Once per sampled chunk the adapter calls ``guide_factory(raw_batch) -> Guide | None`` so the guide can
compute its observation context (e.g. the dynamics model's image tokens) once, not K·M times.
``raw_batch`` is, in this order of preference:

1. the observation the preprocessor pipeline saw before normalising it, when ``attach`` is given
   ``preprocessor=`` (a capture step is inserted before its normaliser,
   :mod:`dynaguide.adapters.lerobot_processor`; ``detach`` takes it out), or the batch last given to
   :meth:`LeRobotSteering.observe` by hand;
2. the batch given to the outermost ``select_action`` / ``predict_action_chunk`` call in progress
   (the current step's observation, exactly as the caller passed it: already normalised when it
   came through the preprocessor);
3. the batch given to ``policy.diffusion.generate_actions`` (``n_obs_steps``-stacked, policy space);
4. ``None`` when ``conditional_sample`` is called directly.

:func:`make_dynamics_guide` is the factory for a dynamics model from ``dynaguide train-dynamics``: it
reads the camera and state the model was trained on from the raw observation and steers in the
action space the model records.

Action space: the guide works on LeRobot's *normalised* action chunk ``(B, horizon, action_dim)``,
and so does a dynamics model trained by ``dynaguide train-dynamics`` (it normalises the dataset's
actions with the policy's own statistics, :func:`action_normalizer`, before training). So the default
:func:`make_action_transform` only takes the executed window; it does not change units. Guidance in
raw action units is opt-in and explicit (``make_action_transform(policy, raw_units=postprocessor)``,
a differentiable un-normalisation, for a model trained on raw chunks); autograd then applies the
chain rule through it. Raw units and normalised units must never be mixed: the noise augmentation a
dynamics model is trained with perturbs whatever units its data holds, and guidance queries the
model at noise levels defined in the policy's normalised space. LeRobot's ``select_action`` and
``predict_action_chunk`` run under ``@torch.no_grad``; guides re-enable gradients themselves
(:class:`~dynaguide.guidance.ObjectiveGuide` does).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping

import torch

from ..guidance.guide import Guide
from ..guidance.sampler import SamplerConfig, Trace, guided_sample
from .errors import (
    ActionShapeMismatchError,
    FlowMatchingPolicyError,
    NotADiffusionPolicyError,
)
from .patching import (
    CheckedGuide,
    SteeringHandle,
    as_guide_factory,
    attached,
    check_diffusion_scheduler,
    default_sampler_config,
    recording_method,
)

GuideFactory = Callable[[Any], "Guide | None"]  # raw observation batch (or None) -> guide for this chunk

# LeRobot policies that sample with flow matching / other non-DDPM samplers (policy.name values)
FLOW_MATCHING_POLICIES = ("pi0", "pi05", "pi0_fast", "smolvla", "groot", "xvla", "wall_x", "evo1")
ENTRY_POINTS = ("select_action", "predict_action_chunk")


@dataclass(eq=False)
class LeRobotSteering(SteeringHandle):
    """The handle :func:`attach` returns (fields: :class:`dynaguide.adapters.patching.SteeringHandle`)."""

    _observation: Any = field(default=None, repr=False)
    _observe_mode: bool = field(default=False, repr=False)
    _entry_batch: Any = field(default=None, repr=False)
    _entry_depth: int = field(default=0, repr=False)
    _model_batch: Any = field(default=None, repr=False)
    _capture: Any = field(default=None, repr=False)  # (preprocessor, capture step) while attached

    def observe(self, raw_batch: Mapping[str, Any]) -> None:
        """Give the raw (un-normalised) observation that the *next* chunk's guide factory receives.

        Once used, it must be called before every chunk (an observation is used for one chunk only),
        so a stale observation is never steered on silently.
        """
        self._observation = raw_batch
        self._observe_mode = True

    def _raw_batch_for_chunk(self) -> Any:
        if self._observe_mode:
            if self._observation is None:
                raise ValueError(
                    "LeRobotSteering.observe() was used before but not called since the last chunk: call "
                    "handle.observe(raw_observation) before every select_action/predict_action_chunk."
                )
            raw, self._observation = self._observation, None
            return raw
        if self._entry_batch is not None:
            return self._entry_batch
        return self._model_batch


def attach(
    policy: Any,
    guide_factory: GuideFactory | Guide,
    sampler_config: SamplerConfig | None = None,
    *,
    record_trace: bool = False,
    preprocessor: Any = None,
) -> LeRobotSteering:
    """Steer ``policy`` (a LeRobot ``DiffusionPolicy``) until :func:`detach`.

    Args:
        policy: the policy instance; only this instance is patched.
        guide_factory: ``guide_factory(raw_batch) -> Guide | None``, called once per chunk. A Guide
            object itself (anything with a ``scale`` attribute) is accepted and used for every chunk.
        sampler_config: defaults to a DynaGuide's own settings (M and mode of its GuidanceConfig at
            the policy's ``num_inference_steps``), or for another guide the policy's step count with
            one repeat (plain guided DDIM/DDPM). A given config is used as is.
        record_trace: keep the last chunk's per-step trace on the handle.
        preprocessor: the policy's preprocessor pipeline (``make_pre_post_processors``): a step that
            passes each raw observation to the guide factory is inserted before its normaliser until
            :func:`detach`, so ``select_action(preprocessor(raw))`` needs no ``handle.observe``.
    """
    diffusion = _diffusion_model(policy)
    LeRobotSteering.check_not_steered(policy)
    if sampler_config is None:
        sampler_config = default_sampler_config(guide_factory, int(diffusion.num_inference_steps))
    guide_factory = as_guide_factory(guide_factory)
    handle = LeRobotSteering(policy, guide_factory, sampler_config, record_trace)
    _bind_entry_points(handle, policy, diffusion)
    handle._patches.bind(diffusion, "conditional_sample", _make_guided_conditional_sample(handle, policy))
    if preprocessor is not None:
        from .lerobot_processor import add_observation_capture

        handle._capture = (preprocessor, add_observation_capture(preprocessor, handle))
    handle.register()
    return handle


def detach(handle: LeRobotSteering) -> None:
    """Undo :func:`attach`: the instance attributes it set are removed (or earlier ones put back)."""
    handle.release()
    if handle._capture is not None:
        from .lerobot_processor import remove_observation_capture

        remove_observation_capture(*handle._capture)
        handle._capture = None
    handle._observation = handle._entry_batch = handle._model_batch = None


def steer(
    policy: Any,
    guide_factory: GuideFactory | Guide,
    sampler_config: SamplerConfig | None = None,
    *,
    record_trace: bool = False,
    preprocessor: Any = None,
) -> contextlib.AbstractContextManager[LeRobotSteering]:
    """``with steer(policy, factory, preprocessor=pre) as handle: ...`` — attach, and detach on exit (also on errors)."""
    return attached(
        attach, detach, policy, guide_factory, sampler_config, record_trace=record_trace, preprocessor=preprocessor
    )


def make_dynamics_guide(
    policy: Any,
    dynamics: Any,
    goals: Any,
    config: Any,
    *,
    image_key: str | None = None,
    state_key: str | None = None,
    raw_units: Any = None,
) -> Any:
    """The :class:`~dynaguide.guidance.DynaGuide` of an ``EncodedDynamics`` (e.g. from ``dynaguide
    train-dynamics``) and a ``GoalSet`` for this policy: ``config`` is a ``GuidanceConfig`` (or a bare
    guidance scale, for the defaults of the rest).

    Per chunk it encodes the raw observation's camera (float (B, 3, H, W) in [0, 1], as LeRobot's env
    preprocessing and datasets give it) and proprio once, and returns DynaGuide's guide (Eq. 2 on the
    predicted latent). The camera and state keys default to those the model was trained on
    (``dynamics.info["dataset"]``), else the policy's first camera and ``observation.state``.

    Action space: a model that records ``action_space == "normalized"`` (train-dynamics) is steered
    on the policy's normalised executed window; a model that records raw units needs
    ``raw_units=`` (the postprocessor or action stats) and is refused without it.
    """
    from ..guidance import DynaGuide, GuidanceConfig

    info = getattr(dynamics, "info", {}) or {}
    dataset = info.get("dataset") or {}
    space = info.get("action_space")
    if space not in (None, "normalized") and raw_units is None:
        raise ValueError(
            f"the dynamics model was trained in the {space!r} action space; pass raw_units=<the postprocessor "
            "or the action stats> so the guide maps the policy's normalised chunks into it."
        )
    if space == "normalized" and raw_units is not None:
        raise ValueError("the dynamics model was trained on normalised chunks: do not pass raw_units.")
    image_key = (
        image_key or dataset.get("image_key") or next(iter(getattr(policy.config, "image_features", {}) or {}), None)
    )
    if image_key is None:
        raise ValueError("no camera to encode: pass image_key= (the observation key of the camera the model saw).")
    model_config = getattr(getattr(dynamics, "model", None), "config", None)
    proprio_dim = int(getattr(model_config, "proprio_dim", 0) or 0)
    if proprio_dim and state_key is None:
        state_key = dataset.get("state_key") or "observation.state"
    config = config if isinstance(config, GuidanceConfig) else GuidanceConfig(scale=config)
    return DynaGuide(
        dynamics,
        goals,
        config,
        image_key=image_key,
        proprio_key=state_key if proprio_dim else None,
        history=False,
        action_transform=make_action_transform(policy, raw_units=raw_units),
    )


def executed_window(policy: Any) -> slice:
    """The part of the horizon LeRobot executes: ``[n_obs_steps − 1 : n_obs_steps − 1 + n_action_steps]``.

    (LeRobot's horizon starts at the oldest observation; ``generate_actions`` returns this slice.)
    """
    start = int(policy.config.n_obs_steps) - 1
    return slice(start, start + int(policy.config.n_action_steps))


BOUNDS = {"MIN_MAX": ("min", "max"), "QUANTILES": ("q01", "q99"), "QUANTILE10": ("q10", "q90")}


def action_unnormalizer(stats: Any, mode: str = "MIN_MAX", eps: float = 1e-8) -> Callable[[torch.Tensor], torch.Tensor]:
    """The inverse of LeRobot's action normalisation, as a differentiable map normalised -> raw actions.

    Args:
        stats: the action statistics: a mapping with ``min``/``max`` (MIN_MAX), ``mean``/``std``
            (MEAN_STD), ``q01``/``q99`` (QUANTILES) or ``q10``/``q90`` (QUANTILE10) — e.g.
            ``dataset.meta.stats["action"]``; a whole stats dict with an ``"action"`` entry; or a
            LeRobot processor pipeline from ``make_pre_post_processors`` (its normaliser or
            un-normaliser step's stats and mode are used, and ``mode`` is ignored).
        mode: LeRobot's ``NormalizationMode`` for actions (name or enum).
        eps: the denominator LeRobot substitutes when max == min (its ``eps``, default 1e-8).
    """
    name, tensors = _affine_stats(stats, mode)
    if name == "IDENTITY":
        return lambda x: x
    if name == "MEAN_STD":
        mean, std = tensors
        return lambda x: x * std.to(x) + mean.to(x)  # x_raw = x·std + mean
    low, high = tensors
    span = torch.where(high - low == 0, torch.full_like(low, eps), high - low)
    return lambda x: (x + 1) / 2 * span.to(x) + low.to(x)  # x_raw = (x + 1)/2 · (high − low) + low


def action_normalizer(stats: Any, mode: str = "MIN_MAX", eps: float = 1e-8) -> Callable[[torch.Tensor], torch.Tensor]:
    """LeRobot's action normalisation (raw -> normalised), exactly as its ``NormalizerProcessorStep`` does it.

    ``train-dynamics`` maps a dataset's actions into the policy's normalised space with this, so the
    dynamics model and the guide see the same units. Arguments as for :func:`action_unnormalizer`.
    """
    name, tensors = _affine_stats(stats, mode)
    if name == "IDENTITY":
        return lambda x: x
    if name == "MEAN_STD":
        mean, std = tensors
        return lambda x: (x - mean.to(x)) / (std.to(x) + eps)
    low, high = tensors
    span = torch.where(high - low == 0, torch.full_like(low, eps), high - low)
    return lambda x: 2 * (x - low.to(x)) / span.to(x) - 1


def make_action_transform(
    policy: Any, window: str = "executed", *, raw_units: Any = None, mode: str | None = None
) -> Callable[[torch.Tensor], torch.Tensor]:
    """Map the sampler's chunk (normalised, full horizon) to what the dynamics model was trained on.

    By default that is the executed window in the policy's normalised units,
    ``x[:, executed_window]`` — what ``dynaguide train-dynamics`` trains on.

    Args:
        policy: the LeRobot policy (for the window and the default normalisation mode).
        window: ``"executed"`` (the n_action_steps LeRobot runs) or ``"full"`` (the whole horizon).
        raw_units: only for a dynamics model trained on *raw* action chunks: action statistics as for
            :func:`action_unnormalizer` (e.g. the postprocessor pipeline); the window is then mapped to
            raw units with the differentiable inverse of LeRobot's normalisation.
        mode: normalisation mode for ``raw_units`` given as plain stats; defaults to
            ``policy.config.normalization_mapping["ACTION"]``.
    """
    if window not in ("executed", "full"):
        raise ValueError(f"window must be 'executed' or 'full', got {window!r}.")
    part = executed_window(policy) if window == "executed" else slice(None)
    if raw_units is None:
        return lambda x: x[:, part]
    unnormalize = action_unnormalizer(raw_units, policy_action_mode(policy) if mode is None else mode)
    return lambda x: unnormalize(x[:, part])


def policy_action_mode(policy_or_config: Any) -> Any:
    """The policy's action ``NormalizationMode`` (``config.normalization_mapping["ACTION"]``), MIN_MAX if unset."""
    config = getattr(policy_or_config, "config", policy_or_config)
    mapping = getattr(config, "normalization_mapping", {}) or {}
    return mapping.get("ACTION", "MIN_MAX")


# ----------------------------------------------------------------------------------------------------


def _diffusion_model(policy: Any) -> Any:
    """Find ``policy.diffusion`` and check it is a DDPM/DDIM loop we can replace; errors name what was found."""
    name = getattr(policy, "name", None) or type(policy).__name__
    diffusion = getattr(policy, "diffusion", None)
    if diffusion is None:
        model = getattr(policy, "model", None)
        if name in FLOW_MATCHING_POLICIES or hasattr(model, "sample_actions"):
            raise FlowMatchingPolicyError(
                f"{type(policy).__name__} (name={name!r}) samples actions with flow matching "
                f"(policy.model.sample_actions integrates a velocity field); DynaGuide's ε-guidance needs a "
                "DDPM/DDIM diffusion policy such as LeRobot's DiffusionPolicy."
            )
        raise NotADiffusionPolicyError(
            f"{type(policy).__name__} has no `diffusion` attribute with a denoising loop; expected a LeRobot "
            "DiffusionPolicy (policy.diffusion.conditional_sample, .unet, .noise_scheduler). For Diffusion "
            "Policy (Chi et al.) use dynaguide.adapters.diffusion_policy."
        )
    missing = [a for a in ("conditional_sample", "unet") if not hasattr(diffusion, a)]
    if missing:
        raise NotADiffusionPolicyError(
            f"{type(policy).__name__}.diffusion ({type(diffusion).__name__}) lacks {missing}: not a LeRobot "
            "DiffusionModel with a denoising loop."
        )
    check_diffusion_scheduler(getattr(diffusion, "noise_scheduler", None), f"{type(policy).__name__}.diffusion")
    return diffusion


def _chunk_shape(policy: Any, diffusion: Any) -> tuple[int, int]:
    config = getattr(diffusion, "config", None) or policy.config
    return int(config.horizon), int(config.action_feature.shape[0])


def _bind_entry_points(handle: LeRobotSteering, policy: Any, diffusion: Any) -> None:
    """Record the batch of the outermost entry-point call, for the guide factory (see module docstring)."""
    for name in ENTRY_POINTS:
        if not hasattr(policy, name):
            continue
        original = getattr(policy, name)  # bound method (or an earlier instance attribute)

        def entry(self, *args, _original=original, **kwargs):
            outermost = handle._entry_depth == 0
            if outermost:
                batch = args[0] if args else kwargs.get("batch")
                # a shallow copy: select_action pops "action" from the caller's dict in place
                handle._entry_batch = dict(batch) if isinstance(batch, Mapping) else batch
            handle._entry_depth += 1
            try:
                return _original(*args, **kwargs)
            finally:
                handle._entry_depth -= 1
                if outermost:
                    handle._entry_batch = None

        handle._patches.bind(policy, name, entry)

    if hasattr(diffusion, "generate_actions"):
        handle._patches.bind(
            diffusion, "generate_actions", recording_method(diffusion.generate_actions, handle, "_model_batch")
        )


def _make_guided_conditional_sample(handle: LeRobotSteering, policy: Any) -> Callable[..., torch.Tensor]:
    def conditional_sample(
        self,
        batch_size: int,
        global_cond: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        noise: torch.Tensor | None = None,
    ) -> torch.Tensor:
        horizon, action_dim = _chunk_shape(policy, self)
        if noise is None:
            # the prior exactly as LeRobot draws it, so equal seeds give equal chunks at scale 0
            parameter = next(self.parameters())
            noise = torch.randn(
                (batch_size, horizon, action_dim), dtype=parameter.dtype, device=parameter.device, generator=generator
            )
        elif tuple(noise.shape[1:]) != (horizon, action_dim):
            raise ActionShapeMismatchError(
                f"noise has shape {tuple(noise.shape)} but this policy samples chunks of "
                f"(batch, horizon={horizon}, action_dim={action_dim})."
            )
        # lerobot-eval calls select_action under torch.inference_mode(), where no gradient can be taken
        # even with enable_grad: the loop leaves inference mode, with inference-tensor inputs cloned
        # into normal ones (same values, so scale 0 still reproduces the policy bit for bit)
        escaping = torch.is_inference_mode_enabled()
        with torch.inference_mode(False) if escaping else contextlib.nullcontext():
            if escaping:
                noise = noise.clone()
                global_cond = None if global_cond is None else global_cond.clone()
            guide = handle.guide_factory(handle._raw_batch_for_chunk())
            checked = None
            if guide is not None:
                checked = CheckedGuide(guide, f"LeRobot normalised actions, horizon {horizon}, action_dim {action_dim}")
            trace = Trace() if handle.record_trace else None

            def denoiser(x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor | None) -> torch.Tensor:
                return self.unet(x, t, global_cond=cond)

            sample = guided_sample(
                denoiser, self.noise_scheduler, noise, global_cond, checked, handle.sampler_config, generator, trace
            )
        handle.last_guide, handle.last_trace = guide, trace
        handle.chunks_sampled += 1
        return sample

    return conditional_sample


def _affine_stats(stats: Any, mode: Any) -> tuple[str, tuple[torch.Tensor, ...]]:
    """(mode name, the two float32 stat tensors the mode's affine map uses)."""
    stats, mode = _action_stats_and_mode(stats, mode)
    name = str(getattr(mode, "value", mode)).upper()

    def tensor(key: str) -> torch.Tensor:
        if key not in stats:
            raise ValueError(f"{name} action normalisation needs action stats {key!r}; got keys {sorted(stats)}.")
        return torch.as_tensor(_to_numpy_like(stats[key]), dtype=torch.float32)

    if name == "IDENTITY":
        return name, ()
    if name == "MEAN_STD":
        return name, (tensor("mean"), tensor("std"))
    if name not in BOUNDS:
        raise ValueError(
            f"unknown action normalisation mode {name!r}; LeRobot's are IDENTITY, MEAN_STD, {', '.join(BOUNDS)}."
        )
    return name, tuple(tensor(k) for k in BOUNDS[name])


def _action_stats_and_mode(stats: Any, mode: Any) -> tuple[Mapping[str, Any], Any]:
    steps = getattr(stats, "steps", None)
    if steps is not None:  # a LeRobot processor pipeline: use its un-normaliser step
        for step in steps:
            step_stats = getattr(step, "stats", None)
            if step_stats and "action" in step_stats and hasattr(step, "norm_map"):  # (un)normaliser step
                step_mode = next((m for k, m in step.norm_map.items() if str(getattr(k, "value", k)) == "ACTION"), mode)
                return step_stats["action"], step_mode
        raise ValueError("the processor pipeline has no (un)normaliser step holding 'action' stats.")
    if not isinstance(stats, Mapping):
        raise TypeError(
            f"action stats must be a mapping (e.g. dataset.meta.stats['action']); got {type(stats).__name__}."
        )
    if "action" in stats and isinstance(stats["action"], Mapping):
        stats = stats["action"]
    return stats, mode


def _to_numpy_like(value: Any) -> Any:
    if isinstance(value, torch.Tensor):
        return value.detach().cpu()
    return value
