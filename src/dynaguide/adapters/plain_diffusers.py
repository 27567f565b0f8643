"""Plain diffusers: sample one guided chunk from any denoiser and DDPM/DDIM scheduler.

A thin wrapper over :func:`dynaguide.guidance.guided_sample` that draws the prior and accepts
denoisers returning diffusers' output objects (``UNet1DModel(...)`` returns ``.sample``).
"""

from __future__ import annotations

from typing import Any, Callable

import torch

from ..guidance.guide import Guide
from ..guidance.sampler import SamplerConfig, Trace, guided_sample
from .patching import CheckedGuide, check_scheduler_prediction_type

Denoiser = Callable[[torch.Tensor, torch.Tensor, Any], Any]  # (x_t, t (B,), cond) -> output or .sample


def sample_chunk(
    denoiser: Denoiser,
    scheduler: Any,
    cond: Any,
    shape: tuple[int, ...],
    guide: Guide | None = None,
    sampler_config: SamplerConfig | None = None,
    *,
    noise: torch.Tensor | None = None,
    generator: torch.Generator | None = None,
    device: torch.device | str | None = None,
    dtype: torch.dtype = torch.float32,
    trace: Trace | None = None,
) -> torch.Tensor:
    """Sample ``shape`` = (B, horizon, action_dim) chunks, guided by ``guide`` when given.

    Args:
        denoiser: ``denoiser(x_t, t, cond)`` with ``t`` a (B,) long tensor; returns the model output
            in the scheduler's ``prediction_type`` (a tensor, or an object with ``.sample``).
        scheduler: a diffusers DDPMScheduler or DDIMScheduler (its state is reset by ``set_timesteps``).
        cond: passed to the denoiser unchanged (e.g. a global conditioning vector).
        shape: chunk shape; ignored when ``noise`` is given (its shape must then equal ``shape``).
        guide: ``guide(x_t, t) -> ∇d`` with a ``scale`` (the sampler applies it); None samples unguided.
        sampler_config: K, M and mode; defaults to ``SamplerConfig()`` (10 levels, 1 repeat).
        noise: the prior x_T; drawn from N(0, I) with ``generator`` when None.
    """
    check_scheduler_prediction_type(scheduler, type(scheduler).__name__)
    if noise is None:
        noise = torch.randn(tuple(shape), generator=generator, device=device, dtype=dtype)
    elif tuple(noise.shape) != tuple(shape):
        raise ValueError(f"noise has shape {tuple(noise.shape)} but shape={tuple(shape)} was asked for.")

    def unwrapped(x: torch.Tensor, t: torch.Tensor, c: Any) -> torch.Tensor:
        out = denoiser(x, t, c)
        return out if isinstance(out, torch.Tensor) else out.sample

    checked = None if guide is None else CheckedGuide(guide, f"chunk of shape {tuple(shape)}")
    return guided_sample(unwrapped, scheduler, noise, cond, checked, sampler_config, generator, trace)
