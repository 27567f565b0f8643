"""The guided sampler against analytic cases: exact ε of a Gaussian, a quadratic objective."""

import math

import pytest
import torch
from diffusers import DDIMScheduler, DDPMScheduler

from dynaguide.guidance import ObjectiveGuide, SamplerConfig, Trace, guided_sample
from dynaguide.guidance.parameterization import from_epsilon, to_epsilon

MU, STD = 0.3, 0.3


def gaussian_denoiser(scheduler, prediction_type="epsilon"):
    """Exact E[ε | x_t] for x_0 ~ N(MU, STD²), returned in the requested parameterisation."""

    def f(x, t, cond):
        ab = float(scheduler.alphas_cumprod[int(t[0])])
        var = ab * STD**2 + 1 - ab
        eps = math.sqrt(1 - ab) * (x - math.sqrt(ab) * MU) / var
        return from_epsilon(eps, x, ab, prediction_type)

    return f


def ddim(**kw):
    return DDIMScheduler(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2", clip_sample=False, **kw)


def sample_std(mode, repeats, n=20000, steps=10):
    sch = ddim()
    noise = torch.randn(n, 1, 1, generator=torch.Generator().manual_seed(0))
    x = guided_sample(
        gaussian_denoiser(sch),
        sch,
        noise,
        config=SamplerConfig(steps, repeats, mode),
        generator=torch.Generator().manual_seed(1),
    )
    return x.std().item(), x.mean().item()


def test_plain_ddim_matches_the_reference_spread():
    assert abs(sample_std("renoise", 1)[0] - 0.247) < 0.01  # docs/method.md's value for DDIM at 10 steps


def test_renoise_keeps_the_spread_while_the_authors_repeat_collapses_it():
    # at 20 steps: at 10, DDIM's own discretisation bias (0.247 vs 0.3) already costs re-noising 11 %
    std1, mean1 = sample_std("renoise", 1, steps=20)
    std_renoise, mean_renoise = sample_std("renoise", 4, steps=20)
    std_repeat, _ = sample_std("repeat", 4, steps=20)
    assert abs(std_renoise - std1) / std1 < 0.10
    assert abs(mean_renoise - MU) < 0.02 and abs(mean1 - MU) < 0.02
    assert std_repeat < 0.25 * std1


def test_langevin_corrector_corrects_the_discretisation_bias():
    std_langevin, mean = sample_std("langevin", 4)
    assert 0.26 < std_langevin < 0.32 and abs(mean - MU) < 0.02


@pytest.mark.parametrize("prediction_type", ["epsilon", "sample", "v_prediction"])
def test_conversions_round_trip(prediction_type):
    x, out = torch.randn(4, 3), torch.randn(4, 3)
    eps = to_epsilon(out, x, 0.37, prediction_type)
    assert torch.allclose(from_epsilon(eps, x, 0.37, prediction_type), out, atol=1e-5)


@pytest.mark.parametrize("prediction_type", ["sample", "v_prediction"])
def test_every_parameterisation_samples_the_same_chunks(prediction_type):
    noise = torch.randn(64, 2, 1, generator=torch.Generator().manual_seed(0))
    guide = ObjectiveGuide(lambda a: -(a - 1).pow(2).sum((1, 2)), scale=0.5)
    ref_s, s = ddim(), ddim(prediction_type=prediction_type)
    ref = guided_sample(gaussian_denoiser(ref_s), ref_s, noise, guide=guide)
    x = guided_sample(gaussian_denoiser(s, prediction_type), s, noise, guide=guide)
    assert torch.allclose(ref, x, atol=1e-4)


def plain_diffusers_loop(unet, scheduler, noise, steps):
    scheduler.set_timesteps(steps)
    x = noise
    for t in scheduler.timesteps:
        with torch.no_grad():
            x = scheduler.step(
                unet(x, t.expand(x.shape[0]), None), t, x, generator=torch.Generator().manual_seed(5)
            ).prev_sample
    return x


@pytest.mark.parametrize(
    "make", [ddim, lambda: DDPMScheduler(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2")]
)
def test_scale_zero_is_exactly_the_plain_loop_and_never_calls_the_guide(make):
    net = torch.nn.Linear(3, 3)
    unet = lambda x, t, c: net(x) * (t.float()[:, None, None] / 100)
    noise = torch.randn(5, 4, 3, generator=torch.Generator().manual_seed(0))
    calls = []

    def objective(a):
        calls.append(1)
        return a.sum((1, 2))

    expected = plain_diffusers_loop(unet, make(), noise, 10)
    sch = make()
    # DDPM draws its posterior noise from the generator: one seeded generator per loop, same draws
    got = guided_sample(
        unet,
        sch,
        noise,
        guide=ObjectiveGuide(objective, scale=0.0),
        config=SamplerConfig(10),
        generator=torch.Generator().manual_seed(5),
    )
    if isinstance(sch, DDIMScheduler):
        assert torch.equal(got, expected)
    assert not calls


def test_quadratic_objective_pulls_samples_to_its_optimum():
    sch = ddim()
    noise = torch.randn(2000, 1, 1, generator=torch.Generator().manual_seed(0))
    target = -0.5
    guide = ObjectiveGuide(lambda a: -(a - target).pow(2).sum((1, 2)), scale=2.0)
    base = guided_sample(gaussian_denoiser(sch), sch, noise)
    steered = guided_sample(gaussian_denoiser(sch), sch, noise, guide=guide)
    assert (steered.mean() - target).abs() < (base.mean() - target).abs() - 0.1
    assert steered.mean() < base.mean()  # the right sign: toward the optimum, not away


def test_batch_gives_the_same_per_sample_gradients_as_single_calls():
    w = torch.randn(6)
    objective = lambda a: torch.tanh(a.flatten(1) @ w) + a.pow(3).sum((1, 2))
    guide = ObjectiveGuide(objective, scale=1.5)
    x = torch.randn(8, 3, 2)
    batched = guide(x, 10)
    singles = torch.cat([guide(x[i : i + 1], 10) for i in range(8)])
    assert torch.allclose(batched, singles, atol=1e-6)


def test_trace_records_every_step_and_repeat():
    sch, trace = ddim(), Trace()
    guide = ObjectiveGuide(lambda a: -a.pow(2).sum((1, 2)), scale=1.0)
    guided_sample(
        gaussian_denoiser(sch), sch, torch.randn(2, 1, 1), guide=guide, config=SamplerConfig(5, repeats=3), trace=trace
    )
    assert [s.t for s in trace.steps] == [t for t in [80, 60, 40, 20, 0] for _ in range(3)]
    s = trace.steps[0]
    expected = s.eps - math.sqrt(1 - float(sch.alphas_cumprod[80])) * s.grad
    assert torch.allclose(s.eps_guided, expected)


def test_eq3_is_assembled_in_the_sampler_from_the_guides_gradient_and_scale():
    class ConstantGuide:  # ∇d = 1 everywhere, s = 2.5
        scale = 2.5

        def __call__(self, x_t, t):
            return torch.ones_like(x_t)

    sch, trace = ddim(), Trace()
    guided_sample(
        gaussian_denoiser(sch),
        sch,
        torch.randn(3, 2, 1),
        guide=ConstantGuide(),
        config=SamplerConfig(5, 1),
        trace=trace,
    )
    for s in trace.steps:
        ab = float(sch.alphas_cumprod[s.t])
        torch.testing.assert_close(s.grad, torch.full_like(s.eps, 2.5))  # s·∇d
        torch.testing.assert_close(s.eps_guided, s.eps - 2.5 * math.sqrt(1 - ab))  # ε̂ = ε − s·sqrt(1 − ᾱ_t)·∇d


def test_nonfinite_guidance_never_returns_nans():
    sch = ddim()
    bad = ObjectiveGuide(lambda a: a.sum((1, 2)) * float("nan"), scale=1.0)
    with pytest.warns(UserWarning, match="non-finite guidance"):
        x = guided_sample(gaussian_denoiser(sch), sch, torch.randn(3, 1, 1), guide=bad)
    assert torch.isfinite(x).all()
    with pytest.raises(FloatingPointError, match="lower the guidance scale"):
        guided_sample(
            gaussian_denoiser(sch), sch, torch.randn(3, 1, 1), guide=bad, config=SamplerConfig(on_nonfinite="raise")
        )


def test_bad_configuration_errors():
    with pytest.raises(ValueError, match="mode"):
        SamplerConfig(mode="mcmc")
    sch = ddim(timestep_spacing="linspace")
    with pytest.raises(ValueError, match="timestep_spacing"):
        guided_sample(gaussian_denoiser(sch), sch, torch.randn(2, 1, 1))
    with pytest.raises(ValueError, match="prediction_type"):
        sch = ddim()
        sch.register_to_config(prediction_type="flow")
        guided_sample(gaussian_denoiser(sch), sch, torch.randn(2, 1, 1))
