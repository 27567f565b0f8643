"""robomimic-style diffusion policies (the layout DynaGuide's authors vendor).

The algorithm object holds ``nets['policy']['obs_encoder']`` (robomimic ``ObservationGroupEncoder``),
``nets['policy']['noise_pred_net']`` (a ``ConditionalUnet1D`` called as
``noise_pred_net(sample=, timestep=, global_cond=)``), ``noise_scheduler``, optionally an EMA with
``_shadow_nets``, and ``algo_config.horizon.{observation_horizon, action_horizon,
prediction_horizon}``. Actions live in the dataset's [-1, 1] normalisation.

These are thin functions over :func:`dynaguide.guidance.guided_sample` (no patching: robomimic's
``get_action`` has no single loop entry point to swap, so callers sample chunks themselves and feed
their action queue, as the authors' sampling baseline does).
"""

from __future__ import annotations

from typing import Any, Callable, Mapping

import torch

from ..guidance.guide import Guide
from ..guidance.sampler import SamplerConfig, Trace, guided_sample
from .errors import NotADiffusionPolicyError
from .patching import CheckedGuide, check_scheduler_prediction_type


def policy_nets(algo: Any, use_ema: bool = True) -> Any:
    """The nets inference should use: the EMA shadow copy when the algo has an EMA (copied in first)."""
    nets = getattr(algo, "nets", None)
    try:
        nets["policy"]["noise_pred_net"]
    except (TypeError, KeyError) as err:
        raise NotADiffusionPolicyError(
            f"{type(algo).__name__} has no nets['policy']['noise_pred_net']: not a robomimic-style diffusion policy."
        ) from err
    ema = getattr(algo, "ema", None)
    if use_ema and ema is not None and hasattr(algo, "_shadow_nets"):
        ema.copy_to(algo._shadow_nets.parameters())  # what the algo's own get_action does
        return algo._shadow_nets
    return nets


def encode_observations(
    algo: Any,
    obs_dict: Mapping[str, torch.Tensor],
    goal_dict: Mapping[str, torch.Tensor] | None = None,
    use_ema: bool = True,
) -> torch.Tensor:
    """``obs_dict[k]``: (B, To, ...) -> global conditioning (B, To·D), as robomimic's time_distributed does."""
    encoder = policy_nets(algo, use_ema)["policy"]["obs_encoder"]
    batch, steps = next(iter(obs_dict.values())).shape[:2]
    flat = lambda d: {k: v.reshape(batch * steps, *v.shape[2:]) for k, v in d.items()}
    inputs = {"obs": flat(obs_dict)}
    if goal_dict is not None:
        inputs["goal"] = flat(goal_dict)
    features = encoder(**inputs)  # (B·To, D)
    return features.reshape(batch, steps * features.shape[-1])


def sample_actions(
    algo: Any,
    global_cond: torch.Tensor,
    guide: Guide | None = None,
    sampler_config: SamplerConfig | None = None,
    *,
    noise: torch.Tensor | None = None,
    generator: torch.Generator | None = None,
    use_ema: bool = True,
    trace: Trace | None = None,
) -> torch.Tensor:
    """Sample (B, prediction_horizon, ac_dim) normalised action chunks, guided when ``guide`` is given.

    ``sampler_config`` defaults to the algo's configured inference steps (``ddim``/``ddpm``
    ``num_inference_timesteps``) and one repeat.
    """
    nets = policy_nets(algo, use_ema)
    noise_pred_net = nets["policy"]["noise_pred_net"]
    scheduler = algo.noise_scheduler
    check_scheduler_prediction_type(scheduler, f"{type(algo).__name__}'s {type(scheduler).__name__}")
    horizon, action_dim = int(algo.algo_config.horizon.prediction_horizon), int(algo.ac_dim)
    if sampler_config is None:
        sampler_config = SamplerConfig(num_inference_steps=inference_steps(algo))
    if noise is None:
        noise = torch.randn(
            (global_cond.shape[0], horizon, action_dim),
            generator=generator,
            device=global_cond.device,
            dtype=global_cond.dtype,
        )

    def denoiser(x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        return noise_pred_net(sample=x, timestep=t, global_cond=cond)

    checked = None if guide is None else CheckedGuide(guide, f"robomimic normalised actions, ({horizon}, {action_dim})")
    return guided_sample(denoiser, scheduler, noise, global_cond, checked, sampler_config, generator, trace)


def executed_window(algo: Any) -> slice:
    """``[To − 1 : To − 1 + Ta]``, what robomimic's ``get_action`` queues."""
    horizon = algo.algo_config.horizon
    start = int(horizon.observation_horizon) - 1
    return slice(start, start + int(horizon.action_horizon))


def make_action_transform(algo: Any, window: str = "executed") -> Callable[[torch.Tensor], torch.Tensor]:
    """The chunk the dynamics model sees: the executed window, in the algo's normalised units (as sampled)."""
    if window not in ("executed", "full"):
        raise ValueError(f"window must be 'executed' or 'full', got {window!r}.")
    part = executed_window(algo) if window == "executed" else slice(None)
    return lambda x: x[:, part]


def inference_steps(algo: Any) -> int:
    config = algo.algo_config
    for name in ("ddim", "ddpm"):
        sub = getattr(config, name, None)
        if sub is not None and getattr(sub, "enabled", False):
            return int(sub.num_inference_timesteps)
    raise ValueError(f"{type(algo).__name__}.algo_config enables neither ddim nor ddpm: cannot tell the step count.")
