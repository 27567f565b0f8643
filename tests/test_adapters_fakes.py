"""Adapters against fakes that mirror each framework's layout (no framework needed).

- Diffusion Policy (Chi et al.): ``conditional_sample(condition_data, condition_mask, local_cond,
  global_cond, generator, **kwargs)`` with inpainting, ``ConditionalUnet1D``-style ``self.model``,
  ``LinearNormalizer``-style ``self.normalizer``, ``predict_action`` -> {'action', 'action_pred'}.
- robomimic (DynaGuide authors' layout): ``nets['policy']['obs_encoder' | 'noise_pred_net']``, EMA
  shadow nets, ``algo_config.horizon``.
- LeRobot's attribute layout, for the error paths and for CI without lerobot installed.
- plain diffusers: ``sample_chunk``.
The fakes' loops are written from the frameworks' documented behaviour, step for step.
"""

from __future__ import annotations

import types

import pytest
import torch
from diffusers import DDIMScheduler, DDPMScheduler, FlowMatchEulerDiscreteScheduler
from diffusers.utils import BaseOutput
from torch import nn

from dynaguide.adapters import plain_diffusers as plain
from dynaguide.adapters import diffusion_policy as dp
from dynaguide.adapters import lerobot as lr
from dynaguide.adapters import robomimic as rm
from dynaguide.adapters.errors import (
    ActionShapeMismatchError,
    FlowMatchingPolicyError,
    NotADiffusionPolicyError,
    UnsupportedPredictionTypeError,
)
from dynaguide.guidance import ObjectiveGuide, SamplerConfig

DA, DO, T, TO, TA = 2, 3, 8, 2, 4
TARGET = torch.tensor([1.5, -0.5])  # in the units the objective sees


def ddim():
    # clip_sample off: the fakes' random nets predict x0 far outside [-1, 1], and with clipping a large
    # guided ε̂ stops being consistent with the clipped x0 (see the LeRobot test for clip_sample=True)
    return DDIMScheduler(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2", clip_sample=False)


class TinyConditionalUnet(nn.Module):
    """Per-step MLP with the ConditionalUnet1D call signature (sample, timestep, local_cond, global_cond)."""

    def __init__(self, channels, cond_dim, seed=0):
        super().__init__()
        torch.manual_seed(seed)
        self.cond_dim = cond_dim
        self.net = nn.Sequential(nn.Linear(channels + 1 + cond_dim, 32), nn.Tanh(), nn.Linear(32, channels))

    def forward(self, sample, timestep, local_cond=None, global_cond=None):
        if not torch.is_tensor(timestep):
            timestep = torch.tensor([timestep], device=sample.device)
        elif timestep.ndim == 0:
            timestep = timestep[None]
        timestep = timestep.expand(sample.shape[0]).to(sample.dtype)  # as ConditionalUnet1D broadcasts
        b, h, _ = sample.shape
        parts = [sample, (timestep / 100)[:, None, None].expand(b, h, 1)]
        if self.cond_dim:
            parts.append(global_cond[:, None, :].expand(b, h, self.cond_dim))
        return self.net(torch.cat(parts, -1))


class FieldNormalizer:
    def __init__(self, scale, offset):
        self.scale, self.offset = scale, offset

    def normalize(self, x):
        return x * self.scale + self.offset

    def unnormalize(self, x):
        return (x - self.offset) / self.scale


class FakeLinearNormalizer:
    def __init__(self):
        self.fields = {
            "action": FieldNormalizer(torch.tensor([0.5, 2.0]), torch.tensor([0.0, 1.0])),
            "obs": FieldNormalizer(torch.tensor(0.25), torch.tensor(0.0)),
        }

    def __getitem__(self, key):
        return self.fields[key]


class FakeDiffusionUnetLowdimPolicy:
    """Mirrors diffusion_policy's DiffusionUnetLowdimPolicy inference path."""

    def __init__(self, obs_as_global_cond, seed=0):
        self.obs_as_global_cond = obs_as_global_cond
        self.horizon, self.action_dim, self.obs_dim = T, DA, DO
        self.n_obs_steps, self.n_action_steps = TO, TA
        self.num_inference_steps = 6
        self.noise_scheduler = ddim()
        self.normalizer = FakeLinearNormalizer()
        channels = DA if obs_as_global_cond else DA + DO
        self.model = TinyConditionalUnet(channels, DO * TO if obs_as_global_cond else 0, seed)

    def conditional_sample(
        self, condition_data, condition_mask, local_cond=None, global_cond=None, generator=None, **kwargs
    ):
        trajectory = torch.randn(
            condition_data.shape, dtype=condition_data.dtype, device=condition_data.device, generator=generator
        )
        self.noise_scheduler.set_timesteps(self.num_inference_steps)
        for t in self.noise_scheduler.timesteps:
            trajectory[condition_mask] = condition_data[condition_mask]
            with torch.no_grad():
                out = self.model(trajectory, t, local_cond=local_cond, global_cond=global_cond)
            trajectory = self.noise_scheduler.step(out, t, trajectory, generator=generator, **kwargs).prev_sample
        trajectory[condition_mask] = condition_data[condition_mask]
        return trajectory

    def predict_action(self, obs_dict):
        nobs = self.normalizer["obs"].normalize(obs_dict["obs"])
        b = nobs.shape[0]
        if self.obs_as_global_cond:
            global_cond = nobs[:, :TO].reshape(b, -1)
            cond_data = torch.zeros(b, T, DA)
            cond_mask = torch.zeros_like(cond_data, dtype=torch.bool)
        else:
            global_cond = None
            cond_data = torch.zeros(b, T, DA + DO)
            cond_mask = torch.zeros_like(cond_data, dtype=torch.bool)
            cond_data[:, :TO, DA:] = nobs[:, :TO]
            cond_mask[:, :TO, DA:] = True
        nsample = self.conditional_sample(
            cond_data, cond_mask, global_cond=global_cond, generator=obs_dict.get("generator")
        )
        action_pred = self.normalizer["action"].unnormalize(nsample[..., :DA])
        start = TO - 1
        return {"action": action_pred[:, start : start + TA], "action_pred": action_pred, "trajectory": nsample}


def dp_obs(batch=3, seed=1, generator_seed=5):
    return {
        "obs": torch.randn(batch, TO, DO, generator=torch.Generator().manual_seed(seed)),
        "generator": torch.Generator().manual_seed(generator_seed),
    }


def closeness(actions):
    return -((actions - TARGET) ** 2).sum(dim=(1, 2))


@pytest.mark.parametrize("global_cond", [True, False], ids=["global-cond", "inpainting"])
def test_diffusion_policy_scale_zero_is_exact_and_guidance_improves(global_cond):
    policy = FakeDiffusionUnetLowdimPolicy(global_cond)
    reference = policy.predict_action(dp_obs())
    seen_obs, seen_shapes = [], []

    def objective(actions):
        seen_shapes.append(tuple(actions.shape))
        return closeness(actions)

    def factory(scale):
        def make(obs_dict):
            seen_obs.append(obs_dict)
            return ObjectiveGuide(objective, scale, action_transform=dp.make_action_transform(policy))

        return make

    with dp.steer(policy, factory(0.0)):
        same = policy.predict_action(dp_obs())
    with dp.steer(policy, factory(1.0)) as handle:
        obs = dp_obs()
        guided = policy.predict_action(obs)
    assert torch.equal(same["trajectory"], reference["trajectory"])
    normalised = policy.normalizer["action"].normalize  # the guide works in the policy's normalised units
    assert (closeness(normalised(guided["action"])) > closeness(normalised(reference["action"])) + 0.5).all()
    assert seen_obs[-1] is obs and handle.chunks_sampled == 1
    assert set(seen_shapes) == {(3, TA, DA)}  # the guide saw executed actions, never obs channels
    if not global_cond:  # the inpainted observations are exactly the condition data
        nobs = policy.normalizer["obs"].normalize(obs["obs"])
        assert torch.equal(guided["trajectory"][:, :TO, DA:], nobs)


def test_diffusion_policy_transform_is_normalised_unless_raw_units_is_asked_for():
    policy = FakeDiffusionUnetLowdimPolicy(True)
    x = torch.randn(2, T, DA)
    executed = x[:, TO - 1 : TO - 1 + TA]
    assert torch.equal(dp.make_action_transform(policy)(x), executed)
    assert torch.equal(dp.make_action_transform(policy, "full")(x), x)
    raw = dp.make_action_transform(policy, raw_units=True)(x)
    assert torch.equal(raw, policy.normalizer["action"].unnormalize(executed))
    with pytest.raises(TypeError, match="raw_units"):
        dp.make_action_transform(policy, raw_units="yes")


def test_action_dims_guide_zeroes_the_observation_channels():
    inner = ObjectiveGuide(lambda a: a.sum((1, 2)), 2.0)
    guide = dp.ActionDimsGuide(inner, DA)
    grad = guide(torch.randn(2, T, DA + DO), 50)
    assert torch.equal(grad[..., :DA], torch.ones(2, T, DA)) and not grad[..., DA:].any() and guide.scale == 2.0


def test_diffusion_policy_detach_restores_and_step_kwargs():
    policy = FakeDiffusionUnetLowdimPolicy(False)
    keys = set(policy.__dict__)
    before = policy.predict_action(dp_obs())["trajectory"]
    handle = dp.attach(policy, ObjectiveGuide(closeness, 0.0))
    cond = torch.zeros(1, T, DA + DO)
    mask = torch.zeros_like(cond, dtype=torch.bool)
    eta_out = policy.conditional_sample(cond, mask, generator=torch.Generator().manual_seed(0), eta=0.0)
    with pytest.raises(TypeError, match="use_clipped_model_output"):
        policy.conditional_sample(cond, mask, use_clipped_model_output=True)
    dp.detach(handle)
    assert set(policy.__dict__) == keys
    assert torch.equal(policy.predict_action(dp_obs())["trajectory"], before)
    original = policy.conditional_sample(cond, mask, generator=torch.Generator().manual_seed(0), eta=0.0)
    assert torch.equal(eta_out, original)


def test_diffusion_policy_errors():
    with pytest.raises(NotADiffusionPolicyError, match="conditional_sample"):
        dp.attach(types.SimpleNamespace(model=None), lambda o: None)
    policy = FakeDiffusionUnetLowdimPolicy(True)
    policy.noise_scheduler = FlowMatchEulerDiscreteScheduler()
    with pytest.raises(FlowMatchingPolicyError, match="FlowMatchEulerDiscreteScheduler"):
        dp.attach(policy, lambda o: None)


# ----------------------------------------------------------------------------- robomimic layout


class FakeObsEncoder(nn.Module):
    def __init__(self):
        super().__init__()
        self.proj = nn.Linear(DO, 4)

    def forward(self, obs, goal=None):
        return self.proj(obs["robot0_eef_pos"])


class FakeEMA:
    def __init__(self, parameters):
        self.shadow = [p.detach().clone() + 0.05 for p in parameters]

    def copy_to(self, parameters):
        for s, p in zip(self.shadow, parameters):
            p.data.copy_(s)


class NoisePredNet(TinyConditionalUnet):
    def forward(self, sample, timestep, global_cond=None):  # robomimic calls it with keywords
        return super().forward(sample, timestep, global_cond=global_cond)


def make_algo(ema=False):
    torch.manual_seed(0)
    nets = nn.ModuleDict(
        {"policy": nn.ModuleDict({"obs_encoder": FakeObsEncoder(), "noise_pred_net": NoisePredNet(DA, 4 * TO)})}
    )
    horizon = types.SimpleNamespace(observation_horizon=TO, action_horizon=TA, prediction_horizon=T)
    config = types.SimpleNamespace(
        horizon=horizon,
        ddim=types.SimpleNamespace(enabled=True, num_inference_timesteps=6),
        ddpm=types.SimpleNamespace(enabled=False),
    )
    algo = types.SimpleNamespace(nets=nets, noise_scheduler=ddim(), algo_config=config, ac_dim=DA, ema=None)
    if ema:
        import copy

        algo._shadow_nets = copy.deepcopy(nets).eval()
        algo.ema = FakeEMA(nets.parameters())
    return algo


def authors_loop(algo, nets, obs_cond, noise):
    """The authors' get_full_action denoising loop."""
    algo.noise_scheduler.set_timesteps(6)
    naction = noise
    for k in algo.noise_scheduler.timesteps:
        with torch.no_grad():
            noise_pred = nets["policy"]["noise_pred_net"](sample=naction, timestep=k, global_cond=obs_cond)
        naction = algo.noise_scheduler.step(model_output=noise_pred, timestep=k, sample=naction).prev_sample
    return naction


@pytest.mark.parametrize("ema", [False, True])
def test_robomimic_unguided_matches_the_authors_loop_and_guidance_improves(ema):
    algo = make_algo(ema)
    obs = {"robot0_eef_pos": torch.randn(3, TO, DO, generator=torch.Generator().manual_seed(1))}
    with torch.no_grad():
        cond = rm.encode_observations(algo, obs)
    assert cond.shape == (3, 4 * TO)
    noise = torch.randn(3, T, DA, generator=torch.Generator().manual_seed(2))
    nets = algo._shadow_nets if ema else algo.nets
    reference = authors_loop(algo, nets, cond, noise)
    ours = rm.sample_actions(algo, cond, noise=noise)
    assert torch.equal(ours, reference)
    window = rm.executed_window(algo)
    guide = ObjectiveGuide(
        lambda a: -((a - 0.3) ** 2).sum((1, 2)), 1.0, action_transform=rm.make_action_transform(algo)
    )
    guided = rm.sample_actions(algo, cond, guide, noise=noise)
    dist = lambda a: ((a[:, window] - 0.3) ** 2).sum((1, 2))
    assert (dist(guided) < dist(reference)).all()


def test_robomimic_errors():
    with pytest.raises(NotADiffusionPolicyError, match="noise_pred_net"):
        rm.sample_actions(types.SimpleNamespace(nets={"policy": {}}), torch.zeros(1, 8))


# ----------------------------------------------------------------------------- LeRobot layout


class FakeLeRobotDiffusionModel(nn.Module):
    """LeRobot's DiffusionModel inference path (conditional_sample / generate_actions)."""

    def __init__(self, config, scheduler):
        super().__init__()
        self.config = config
        self.unet = TinyConditionalUnet(DA, DO * TO)
        self.noise_scheduler = scheduler
        self.num_inference_steps = 5

    def conditional_sample(self, batch_size, global_cond=None, generator=None, noise=None):
        sample = noise if noise is not None else torch.randn(batch_size, T, DA, generator=generator)
        self.noise_scheduler.set_timesteps(self.num_inference_steps)
        for t in self.noise_scheduler.timesteps:
            out = self.unet(sample, torch.full(sample.shape[:1], t, dtype=torch.long), global_cond=global_cond)
            sample = self.noise_scheduler.step(out, t, sample, generator=generator).prev_sample
        return sample

    def generate_actions(self, batch, noise=None):
        global_cond = batch["observation.state"].flatten(1)
        actions = self.conditional_sample(global_cond.shape[0], global_cond=global_cond, noise=noise)
        return actions[:, TO - 1 : TO - 1 + TA]


class FakeLeRobotPolicy(nn.Module):
    name = "diffusion"

    def __init__(self, scheduler=None):
        super().__init__()
        self.config = types.SimpleNamespace(
            horizon=T,
            n_obs_steps=TO,
            n_action_steps=TA,
            action_feature=types.SimpleNamespace(shape=(DA,)),
            normalization_mapping={"ACTION": "MIN_MAX"},
        )
        torch.manual_seed(0)
        self.diffusion = FakeLeRobotDiffusionModel(
            self.config, scheduler or DDPMScheduler(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2")
        )

    @torch.no_grad()
    def predict_action_chunk(self, batch, noise=None):
        return self.diffusion.generate_actions(batch, noise=noise)


def test_lerobot_layout_ddpm_scale_zero_exact_and_guided():
    policy = FakeLeRobotPolicy()
    batch = {"observation.state": torch.randn(2, TO, DO, generator=torch.Generator().manual_seed(0))}
    torch.manual_seed(3)
    reference = policy.predict_action_chunk(batch)  # prior and DDPM step noise from the global RNG
    stats = {"min": torch.tensor([-2.0, -1.0]), "max": torch.tensor([2.0, 1.0])}
    seen = []

    def factory(scale):
        def make(raw):
            seen.append(raw)
            return ObjectiveGuide(closeness, scale, action_transform=lr.make_action_transform(policy, raw_units=stats))

        return make

    with lr.steer(policy, factory(0.0)):
        torch.manual_seed(3)
        same = policy.predict_action_chunk(batch)
    with lr.steer(policy, factory(0.5)):
        torch.manual_seed(3)
        guided = policy.predict_action_chunk(batch)
    assert torch.equal(same, reference)
    raw = lr.action_unnormalizer(stats)
    assert (closeness(raw(guided)) > closeness(raw(reference))).all()
    assert seen[0] is not batch and seen[0].keys() == batch.keys()  # a shallow copy of the caller's batch
    assert not {"predict_action_chunk"} & set(policy.__dict__)


def test_lerobot_raw_batch_from_generate_actions_and_none():
    policy = FakeLeRobotPolicy()
    seen = []
    batch = {"observation.state": torch.zeros(1, TO, DO)}
    with lr.steer(policy, lambda raw: seen.append(raw)):
        policy.diffusion.generate_actions(batch)
        policy.diffusion.conditional_sample(1, global_cond=torch.zeros(1, TO * DO))
    assert seen == [batch, None]


def test_lerobot_errors_name_what_they_found():
    pi0 = types.SimpleNamespace(name="pi0", model=types.SimpleNamespace(sample_actions=lambda *a: None))
    with pytest.raises(FlowMatchingPolicyError, match="pi0"):
        lr.attach(pi0, lambda raw: None)
    with pytest.raises(NotADiffusionPolicyError, match="ACTPolicy"):
        lr.attach(type("ACTPolicy", (), {"name": "act"})(), lambda raw: None)
    with pytest.raises(FlowMatchingPolicyError, match="FlowMatchEulerDiscreteScheduler"):
        lr.attach(FakeLeRobotPolicy(FlowMatchEulerDiscreteScheduler()), lambda raw: None)
    weird = DDIMScheduler(num_train_timesteps=100)
    weird.register_to_config(prediction_type="flow")
    with pytest.raises(UnsupportedPredictionTypeError, match="'flow'"):
        lr.attach(FakeLeRobotPolicy(weird), lambda raw: None)
    policy = FakeLeRobotPolicy()
    with lr.steer(policy, lambda raw: None):
        with pytest.raises(ActionShapeMismatchError, match="action_dim=2"):
            policy.diffusion.conditional_sample(1, noise=torch.zeros(1, T, 3))
    with pytest.raises(ValueError, match="MIN_MAX.*'max'"):
        lr.action_unnormalizer({"min": torch.zeros(2)})


# ----------------------------------------------------------------------------- plain diffusers


def test_sample_chunk_matches_a_plain_diffusers_loop_and_unwraps_outputs():
    torch.manual_seed(0)
    net = TinyConditionalUnet(DA, 0)
    scheduler = ddim()
    noise = torch.randn(2, T, DA, generator=torch.Generator().manual_seed(0))
    scheduler.set_timesteps(10)
    x = noise
    for t in scheduler.timesteps:
        with torch.no_grad():
            x = scheduler.step(net(x, t), t, x).prev_sample

    @torch.no_grad()
    def denoiser(x_t, t, cond):
        return BaseOutput(sample=net(x_t, t))

    ours = plain.sample_chunk(denoiser, scheduler, None, (2, T, DA), noise=noise)
    assert torch.equal(ours, x)
    guided = plain.sample_chunk(denoiser, scheduler, None, (2, T, DA), ObjectiveGuide(closeness, 1.0), noise=noise)
    assert (closeness(guided) > closeness(x)).all()
    with pytest.raises(ValueError, match="shape"):
        plain.sample_chunk(denoiser, scheduler, None, (2, T, 3), noise=noise)
    drawn = plain.sample_chunk(
        denoiser, scheduler, None, (4, T, DA), SamplerConfig and None, generator=torch.Generator().manual_seed(1)
    )
    assert drawn.shape == (4, T, DA)
