"""The guided sampler: Eq. 3 and Algorithm 1 of DynaGuide on any diffusers DDIM/DDPM scheduler.

At every denoising level t (read from ``scheduler.timesteps``, never computed as t − T/N):

    ε      = f(x_t, t, cond)                               (denoiser, no autograd)
    ε̂      = ε − s · sqrt(1 − ᾱ_t) · ∇_{x_t} d(x_t)        (Eq. 3; the guide returns ∇d, s is guide.scale)
    x_{t'} = scheduler.step(ε̂, t, x_t)                      (unchanged scheduler update)

Algorithm 1 repeats the guided step M times per level ("stochastic sampling"). Modes:

- ``"renoise"`` (default): a Markov chain at the fixed level t. After a step to t', re-noise back:
  x_t = sqrt(ᾱ_t/ᾱ_{t'}) x_{t'} + sqrt(1 − ᾱ_t/ᾱ_{t'}) ξ, ξ ~ N(0, I); only the last repeat advances.
  Without guidance it preserves the sample distribution.
- ``"repeat"``: the DynaGuide authors' loop, for reproduction only: the step is applied M times at
  the same t with no re-noising. It over-denoises (a Gaussian's std shrinks towards 0) and
  multiplies the effective guidance by about M.
- ``"langevin"``: M − 1 Langevin corrector steps at level t before the step (predictor–corrector,
  Song et al. 2021): x ← x + η·score + sqrt(2η)·ξ with score = −ε̂ / sqrt(1 − ᾱ_t) and
  η = 2 (r ‖ξ‖ / ‖score‖)² for a target signal-to-noise ratio r (norms averaged over the batch).

Model outputs of type sample or v are converted to ε and back (``parameterization.py``).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable, Literal

import torch

from .guide import Guide, check_scale
from .parameterization import check_prediction_type, from_epsilon, to_epsilon

Denoiser = Callable[[torch.Tensor, torch.Tensor, Any], torch.Tensor]  # (x_t, t (B,), cond) -> output
Mode = Literal["renoise", "repeat", "langevin"]
MODES = ("renoise", "repeat", "langevin")


@dataclass
class SamplerConfig:
    """How to sample one chunk.

    Args:
        num_inference_steps: K denoising levels (paper: 10 over a 100-step schedule).
        repeats: M guided steps per level (paper: 4). 1 = plain guided DDIM.
        mode: what happens between repeats, see the module docstring.
        langevin_snr: target signal-to-noise ratio r of the ``"langevin"`` corrector.
        eta: DDIM's η (0 = deterministic DDIM); ignored by DDPM.
        clipped_model_output: DDIM's ``use_clipped_model_output``. ``"auto"`` (default) turns it on
            while guidance is active: with ``clip_sample=True`` a clipped x̂₀ cancels the guidance's
            move of x̂₀ but DDIM's "direction to x_t" term still carries −sqrt(1−ᾱ_t')·sqrt(1−ᾱ_t)·∇d,
            which points *away* from the goal; re-deriving ε from the clipped x̂₀ removes it. Unguided
            sampling keeps the plain loop (so scale 0 reproduces it exactly).
        on_nonfinite: ``"zero"`` drops the guidance of samples whose gradient is NaN/inf at that
            step (with a warning); ``"raise"`` stops with an error.
    """

    num_inference_steps: int = 10
    repeats: int = 1
    mode: Mode = "renoise"
    langevin_snr: float = 0.16
    eta: float = 0.0
    clipped_model_output: Literal["auto", True, False] = "auto"
    on_nonfinite: Literal["zero", "raise"] = "zero"

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"unknown stochastic-sampling mode {self.mode!r}; choose one of {MODES}.")
        for name in ("num_inference_steps", "repeats"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int):
                raise TypeError(f"SamplerConfig.{name} must be an integer, got {value!r}.")
        if self.repeats < 1 or self.num_inference_steps < 1:
            raise ValueError(
                f"num_inference_steps ({self.num_inference_steps}) and repeats ({self.repeats}) must be at least 1."
            )
        for name in ("langevin_snr", "eta"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ValueError(f"SamplerConfig.{name} must be a finite number >= 0, got {value!r}.")
        if self.clipped_model_output not in ("auto", True, False):
            raise ValueError(f"clipped_model_output must be 'auto', True or False, got {self.clipped_model_output!r}.")
        if self.on_nonfinite not in ("zero", "raise"):
            raise ValueError("on_nonfinite must be 'zero' or 'raise'.")


@dataclass
class TraceStep:
    """One guided step: the level, the noisy chunk, ε, guided ε̂ and the guide's s·∇d (or None)."""

    t: int
    x_t: torch.Tensor
    eps: torch.Tensor
    eps_guided: torch.Tensor
    grad: torch.Tensor | None
    repeat: int


@dataclass
class Trace:
    steps: list[TraceStep] = field(default_factory=list)


def guided_sample(
    denoiser: Denoiser,
    scheduler: Any,
    noise: torch.Tensor,
    cond: Any = None,
    guide: Guide | None = None,
    config: SamplerConfig | None = None,
    generator: torch.Generator | None = None,
    trace: Trace | None = None,
) -> torch.Tensor:
    """Sample a batch of chunks from ``noise`` (B, H, A), optionally guided. Returns x_0 (B, H, A).

    ``denoiser`` runs under ``torch.no_grad``; the chunk is detached at every step, so no graph
    grows across steps. With ``guide=None`` or ``guide.scale == 0`` and ``repeats == 1`` this is
    exactly the plain diffusers sampling loop.
    """
    config = config or SamplerConfig()
    if not isinstance(config, SamplerConfig):
        raise TypeError(f"config must be a SamplerConfig, got {type(config).__name__}.")
    if guide is not None:
        check_scale(getattr(guide, "scale", None))  # a NaN scale would drop the guidance at every step
    if not isinstance(noise, torch.Tensor) or noise.ndim != 3:
        raise ValueError(
            f"noise must be a tensor (B, horizon, action_dim), got {getattr(noise, 'shape', type(noise).__name__)}."
        )
    if not bool(torch.isfinite(noise).all()):
        raise ValueError("noise contains NaN or inf; draw it with torch.randn.")
    prediction_type = scheduler.config.prediction_type
    check_prediction_type(prediction_type)
    scheduler.set_timesteps(config.num_inference_steps, device=noise.device)
    timesteps = [int(t) for t in scheduler.timesteps]
    _check_scheduler_steps_match_list(scheduler, timesteps)
    alphas_cumprod = scheduler.alphas_cumprod.to(torch.float64)
    final_alpha = float(getattr(scheduler, "final_alpha_cumprod", torch.tensor(1.0)))
    active = guide is not None and guide.scale != 0.0
    params = _step_params(scheduler)
    step_kwargs = {"eta": config.eta} if "eta" in params else {}
    if "use_clipped_model_output" in params:
        clipped = active if config.clipped_model_output == "auto" else bool(config.clipped_model_output)
        step_kwargs["use_clipped_model_output"] = clipped

    x = noise * getattr(scheduler, "init_noise_sigma", 1.0)
    batch = x.shape[0]
    for i, t in enumerate(timesteps):
        alpha_t = float(alphas_cumprod[t])
        alpha_prev = float(alphas_cumprod[timesteps[i + 1]]) if i + 1 < len(timesteps) else final_alpha
        t_batch = torch.full((batch,), t, dtype=torch.long, device=x.device)
        for m in range(config.repeats):
            model_output, eps, eps_hat, grad = _guided_output(
                denoiser, x, t, t_batch, cond, guide if active else None, alpha_t, prediction_type, config
            )
            if trace is not None:
                trace.steps.append(TraceStep(t, x.clone(), eps, eps_hat, grad, m))
            last = m == config.repeats - 1
            if config.mode == "langevin" and not last:
                x = _langevin_correct(x, eps_hat, alpha_t, config.langevin_snr, generator)
                continue
            x_next = scheduler.step(model_output, t, x, generator=generator, **step_kwargs).prev_sample
            if last:
                x = x_next
            elif config.mode == "renoise":
                # forward process t' -> t: x_t = sqrt(ᾱ_t/ᾱ_t') x_t' + sqrt(1 − ᾱ_t/ᾱ_t') ξ
                ratio = alpha_t / alpha_prev
                x = math.sqrt(ratio) * x_next + math.sqrt(1 - ratio) * _randn_like(x_next, generator)
            else:  # "repeat": the authors' loop — step again from x_t' as if it were still at level t
                x = x_next
            x = x.detach()
        x = x.detach()
    if not torch.isfinite(x).all():
        raise FloatingPointError(
            "the sampled chunk contains NaN/inf: the denoiser or the scheduler produced non-finite values."
        )
    return x


def _guided_output(denoiser, x, t, t_batch, cond, guide, alpha_t, prediction_type, config):
    """(model output for the scheduler, ε, ε̂, s·∇d); unguided, the raw output passes through untouched."""
    with torch.no_grad():
        output = denoiser(x, t_batch, cond)
    eps = to_epsilon(output, x, alpha_t, prediction_type)
    if guide is None:
        return output, eps, eps, None
    grad = guide.scale * guide(x, t).detach()  # s·∇d: the guide returns ∇d
    if grad.shape != x.shape:
        raise ValueError(f"the guide returned shape {tuple(grad.shape)} for a chunk of shape {tuple(x.shape)}.")
    bad = ~torch.isfinite(grad.flatten(1)).all(1)
    if bad.any():
        if config.on_nonfinite == "raise":
            raise FloatingPointError(
                f"non-finite guidance gradient at t={t} for samples {bad.nonzero().flatten().tolist()}: "
                "lower the guidance scale or check the dynamics model and goal embeddings."
            )
        warnings.warn(
            f"non-finite guidance at t={t} for {int(bad.sum())} sample(s); guidance dropped for them.", stacklevel=2
        )
        grad = torch.where(bad.view(-1, *[1] * (grad.ndim - 1)), torch.zeros_like(grad), grad)
    eps_hat = eps - math.sqrt(1 - alpha_t) * grad  # Eq. 3: ε̂ = ε − s·sqrt(1 − ᾱ_t)·∇d
    return from_epsilon(eps_hat, x, alpha_t, prediction_type), eps, eps_hat, grad


def _langevin_correct(x, eps_hat, alpha_t, snr, generator):
    score = -eps_hat / math.sqrt(1 - alpha_t)  # ∇ log p_t(x) = −ε / sqrt(1 − ᾱ_t)
    noise = _randn_like(x, generator)
    # η from norms averaged over the batch (as in Song et al.'s code): per-sample norms of a
    # low-dimensional chunk are too noisy and give exploding steps where the score is near 0
    dims = tuple(range(1, x.ndim))
    step = 2 * (snr * noise.norm(dim=dims).mean() / score.norm(dim=dims).mean().clamp_min(1e-12)) ** 2
    return (x + step * score + (2 * step).sqrt() * noise).detach()


def _randn_like(x: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    # drawn where the generator lives (a CPU generator seeds a GPU run the same way), then moved to x
    device = x.device if generator is None else generator.device
    return torch.randn(x.shape, generator=generator, device=device, dtype=x.dtype).to(x.device)


def _step_params(scheduler: Any) -> set[str]:
    import inspect

    return set(inspect.signature(scheduler.step).parameters)


def _check_scheduler_steps_match_list(scheduler: Any, timesteps: list[int]) -> None:
    """DDIM's step computes its previous level as t − T/N; make sure that is the list's next entry.

    It is not for ``timestep_spacing="linspace"`` (diffusers issues #11347, #12633): the scheduler
    would then step to a level other than the one our re-noising assumes.
    """
    if hasattr(scheduler, "previous_timestep"):  # DDPM reads its own list: always consistent
        return
    if not hasattr(scheduler, "num_inference_steps") or len(timesteps) < 2:
        return
    jump = scheduler.config.num_train_timesteps // scheduler.num_inference_steps
    for a, b in zip(timesteps, timesteps[1:]):
        if a - jump != b:
            raise ValueError(
                f"this scheduler steps from t={a} to t={a - jump} but its timestep list goes to {b} "
                f"(timestep_spacing={scheduler.config.get('timestep_spacing')!r}); use "
                "timestep_spacing='leading' or 'trailing'."
            )
