"""The LeRobot adapter against a REAL (random-weight) lerobot DiffusionPolicy with the real torchvision ResNet.

Skipped only when lerobot is not installed (see requirements-lerobot.txt for the lean recipe).
LeRobot is imported through :func:`dynaguide.adapters.lerobot_compat.lerobot_importing`: it makes
a torchvision wheel whose compiled ops do not load beside this torch importable (the nms/qnms
schemas, :mod:`dynaguide.torchvision_compat`) and hides transformers >= 5 from lerobot 0.4's
groot config during the import. Nothing is faked: ``torchvision.models.resnet18`` is the real one.

Most tests use a small UNet so they run in seconds; ``test_default_size_policy_*`` use LeRobot's
default ``DiffusionConfig`` sizes (ResNet18, 96 px images with an 84 px crop, 262.7 M parameters).
"""

from __future__ import annotations

import types

import pytest
import torch

pytest.importorskip("lerobot")
from dynaguide.torchvision_compat import ensure_torchvision_importable

if not ensure_torchvision_importable():
    pytest.skip(
        "lerobot's DiffusionPolicy needs torchvision: pip install --no-deps torchvision", allow_module_level=True
    )

from dynaguide.adapters import lerobot as adapter
from dynaguide.adapters.errors import (
    ActionShapeMismatchError,
    AlreadySteeredError,
    UnsupportedPredictionTypeError,
)
from dynaguide.adapters.lerobot_compat import lerobot_importing
from dynaguide.guidance import ObjectiveGuide, SamplerConfig


def import_lerobot_diffusion():
    with lerobot_importing():
        import torchvision
        from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature
        from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
        from lerobot.policies.diffusion.modeling_diffusion import DiffusionModel, DiffusionPolicy
        from lerobot.processor.normalize_processor import UnnormalizerProcessorStep
    return types.SimpleNamespace(  # explicit: a linter must not see these imports as unused
        FeatureType=FeatureType,
        NormalizationMode=NormalizationMode,
        PolicyFeature=PolicyFeature,
        DiffusionConfig=DiffusionConfig,
        DiffusionModel=DiffusionModel,
        DiffusionPolicy=DiffusionPolicy,
        UnnormalizerProcessorStep=UnnormalizerProcessorStep,
        torchvision=torchvision,
    )


LR = import_lerobot_diffusion()
STATE, ACTION, HORIZON, N_OBS, N_ACT = 3, 2, 8, 2, 4
TARGET = torch.tensor([0.4, -0.3])  # inside LeRobot's clip range [-1, 1]


def make_policy(scheduler="DDIM", images=True, seed=0, **overrides):
    torch.manual_seed(seed)
    inputs = {"observation.state": LR.PolicyFeature(LR.FeatureType.STATE, (STATE,))}
    if images:
        inputs["observation.image"] = LR.PolicyFeature(LR.FeatureType.VISUAL, (3, 32, 32))
    else:
        inputs["observation.environment_state"] = LR.PolicyFeature(LR.FeatureType.ENV, (4,))
    config = LR.DiffusionConfig(
        input_features=inputs,
        output_features={"action": LR.PolicyFeature(LR.FeatureType.ACTION, (ACTION,))},
        n_obs_steps=N_OBS,
        horizon=HORIZON,
        n_action_steps=N_ACT,
        down_dims=(16, 32),
        kernel_size=3,
        n_groups=4,
        diffusion_step_embed_dim=16,
        spatial_softmax_num_keypoints=4,
        noise_scheduler_type=scheduler,
        num_inference_steps=5,
        device="cpu",
        **overrides,
    )
    return LR.DiffusionPolicy(config).eval()


@pytest.fixture(scope="module")
def policy():
    return make_policy()


def observation(batch=3, seed=1):
    g = torch.Generator().manual_seed(seed)
    return {
        "observation.state": torch.randn(batch, STATE, generator=g),
        "observation.image": torch.rand(batch, 3, 32, 32, generator=g),
    }


def prior(batch=3, seed=2):
    return torch.randn(batch, HORIZON, ACTION, generator=torch.Generator().manual_seed(seed))


def chunk_via_select_action(policy, obs, noise, seed=0):
    """The executed chunk LeRobot queues on a fresh episode (first action popped + the rest)."""
    policy.reset()
    torch.manual_seed(seed)  # DDPM's step noise comes from the global RNG
    first = policy.select_action(dict(obs), noise=noise)
    return torch.cat([first[:, None], torch.stack(list(policy._queues["action"]), dim=1)], dim=1)


def closeness(actions):  # higher is better: −‖a − target‖² over the executed chunk
    return -((actions - TARGET) ** 2).sum(dim=(1, 2))


def guide_factory(policy, scale, seen=None):
    def factory(raw_batch):
        if seen is not None:
            seen.append(raw_batch)
        return ObjectiveGuide(closeness, scale, action_transform=adapter.make_action_transform(policy))

    return factory


@pytest.mark.parametrize("scheduler", ["DDIM", "DDPM"])
def test_scale_zero_reproduces_the_unpatched_policy(scheduler):
    policy = make_policy(scheduler)
    obs, noise = observation(), prior()
    reference = chunk_via_select_action(policy, obs, noise)
    with adapter.steer(policy, guide_factory(policy, 0.0)) as handle:
        steered = chunk_via_select_action(policy, obs, noise)
    assert handle.chunks_sampled == 1
    assert torch.equal(steered, reference)


def test_guidance_improves_the_objective_for_every_sample(policy):
    obs, noise = observation(batch=4), prior(batch=4)
    unguided = chunk_via_select_action(policy, obs, noise)
    seen = []
    with adapter.steer(policy, guide_factory(policy, 1.0, seen)):
        guided = chunk_via_select_action(policy, obs, noise)
    # LeRobot's default clip_sample=True caps how far x0 can move; 1.0 still improves every sample clearly
    assert (closeness(guided) > closeness(unguided) + 0.5).all(), (closeness(unguided), closeness(guided))
    # the factory ran once for the chunk, on the observation exactly as it was passed in
    assert len(seen) == 1 and set(seen[0]) == set(obs)
    assert seen[0]["observation.image"] is obs["observation.image"]


def test_batched_guidance_equals_per_sample_guidance(policy):
    obs, noise = observation(batch=3), prior(batch=3)
    config = SamplerConfig(num_inference_steps=5, repeats=2, mode="repeat")  # deterministic
    with adapter.steer(policy, guide_factory(policy, 0.5), config):
        batched = chunk_via_select_action(policy, obs, noise)
        singles = [
            chunk_via_select_action(policy, {k: v[i : i + 1] for k, v in obs.items()}, noise[i : i + 1])
            for i in range(3)
        ]
    torch.testing.assert_close(batched, torch.cat(singles), atol=1e-5, rtol=1e-5)


def test_detach_leaves_the_policy_bit_for_bit_as_it_was(policy):
    obs, noise = observation(), prior()
    before_out = chunk_via_select_action(policy, obs, noise)
    before_state = {k: v.clone() for k, v in policy.state_dict().items()}
    policy_keys, model_keys = set(policy.__dict__), set(policy.diffusion.__dict__)
    class_loop = LR.DiffusionModel.conditional_sample

    handle = adapter.attach(policy, guide_factory(policy, 0.5))
    assert "conditional_sample" in policy.diffusion.__dict__  # instance-level swap only
    assert LR.DiffusionModel.conditional_sample is class_loop
    chunk_via_select_action(policy, obs, noise)
    adapter.detach(handle)

    assert not handle.attached
    assert set(policy.__dict__) == policy_keys and set(policy.diffusion.__dict__) == model_keys
    assert policy.state_dict().keys() == before_state.keys()
    assert all(torch.equal(v, before_state[k]) for k, v in policy.state_dict().items())
    assert torch.equal(chunk_via_select_action(policy, obs, noise), before_out)


def test_steer_detaches_on_error_and_refuses_double_attach(policy):
    keys = set(policy.diffusion.__dict__)
    with pytest.raises(AlreadySteeredError, match="already steered"):
        with adapter.steer(policy, guide_factory(policy, 0.5)):
            adapter.attach(policy, guide_factory(policy, 0.5))
    assert set(policy.diffusion.__dict__) == keys


def test_observe_supplies_the_raw_observation_and_must_be_repeated(policy):
    obs, raw = observation(batch=2), {"raw": "unnormalised camera frame"}
    seen = []
    with adapter.steer(policy, guide_factory(policy, 0.5, seen)) as handle:
        handle.observe(raw)
        chunk_via_select_action(policy, obs, prior(batch=2))
        assert seen == [raw]
        with pytest.raises(ValueError, match="observe"):
            chunk_via_select_action(policy, obs, prior(batch=2))


def test_state_only_policy_and_predict_action_chunk_path():
    policy = make_policy(images=False)
    obs = {"observation.state": torch.randn(2, STATE), "observation.environment_state": torch.randn(2, 4)}
    noise = prior(batch=2)
    policy.reset()
    policy.select_action(dict(obs), noise=noise)  # fills the observation queues
    reference = policy.predict_action_chunk(dict(obs), noise=noise)
    with adapter.steer(policy, guide_factory(policy, 0.0)):
        same = policy.predict_action_chunk(dict(obs), noise=noise)
    with adapter.steer(policy, guide_factory(policy, 1.0)):
        guided = policy.predict_action_chunk(dict(obs), noise=noise)
    assert torch.equal(same, reference) and reference.shape == (2, N_ACT, ACTION)
    assert (closeness(guided) > closeness(reference)).all()


def test_default_action_transform_is_the_executed_window_in_normalised_units(policy):
    x = torch.rand(3, HORIZON, ACTION) * 2 - 1
    assert torch.equal(adapter.make_action_transform(policy)(x), x[:, N_OBS - 1 : N_OBS - 1 + N_ACT])
    assert torch.equal(adapter.make_action_transform(policy, "full")(x), x)


STATS = {
    "action": {
        "min": torch.tensor([-2.0, 0.0]),
        "max": torch.tensor([2.0, 10.0]),
        "mean": torch.tensor([0.5, 3.0]),
        "std": torch.tensor([1.5, 2.0]),
        "q01": torch.tensor([-1.9, 0.5]),
        "q99": torch.tensor([1.9, 9.5]),
        "q10": torch.tensor([-1.0, 2.0]),
        "q90": torch.tensor([1.0, 8.0]),
    }
}


@pytest.mark.parametrize("mode", ["MIN_MAX", "MEAN_STD", "QUANTILES", "QUANTILE10"])
def test_raw_unit_transform_and_normaliser_match_lerobots_own_steps(policy, mode):
    from lerobot.processor.normalize_processor import NormalizerProcessorStep

    mode = LR.NormalizationMode[mode]
    features = {"action": LR.PolicyFeature(LR.FeatureType.ACTION, (ACTION,))}
    unnormalizer = LR.UnnormalizerProcessorStep(features=features, norm_map={LR.FeatureType.ACTION: mode}, stats=STATS)
    normalizer = NormalizerProcessorStep(features=features, norm_map={LR.FeatureType.ACTION: mode}, stats=STATS)
    x = torch.rand(3, HORIZON, ACTION) * 2 - 1
    expected = unnormalizer._normalize_action(x[:, adapter.executed_window(policy)], inverse=True)
    ours = adapter.make_action_transform(policy, raw_units=STATS, mode=mode)(x)
    from_pipeline = adapter.make_action_transform(policy, raw_units=types.SimpleNamespace(steps=[unnormalizer]))(x)
    torch.testing.assert_close(ours, expected)
    torch.testing.assert_close(from_pipeline, expected)
    raw = torch.randn(5, 4, ACTION) * 3
    torch.testing.assert_close(
        adapter.action_normalizer(STATS, mode)(raw), normalizer._normalize_action(raw, inverse=False)
    )
    torch.testing.assert_close(
        adapter.action_unnormalizer(STATS, mode)(adapter.action_normalizer(STATS, mode)(raw)), raw, atol=1e-5, rtol=1e-5
    )
    assert adapter.executed_window(policy) == slice(N_OBS - 1, N_OBS - 1 + N_ACT)


def test_errors_name_what_they_found(policy):
    obs, noise = observation(), prior()

    class WrongDimGuide(ObjectiveGuide):
        action_dim = 7

    with adapter.steer(policy, lambda raw: WrongDimGuide(closeness, 0.5)):
        with pytest.raises(ActionShapeMismatchError, match="action_dim=7"):
            chunk_via_select_action(policy, obs, noise)

    weight = torch.randn(5, 1)  # a "dynamics model" built for 5-dim actions
    with adapter.steer(policy, lambda raw: ObjectiveGuide(lambda a: (a @ weight).sum((1, 2)), 0.5)):
        with pytest.raises(ActionShapeMismatchError, match=r"\(3, 8, 2\)"):
            chunk_via_select_action(policy, obs, noise)

    other = make_policy(images=False)
    other.diffusion.noise_scheduler.register_to_config(prediction_type="flow")
    with pytest.raises(UnsupportedPredictionTypeError, match="'flow'"):
        adapter.attach(other, guide_factory(other, 0.5))


def test_action_transform_from_a_real_postprocessor_pipeline(policy):
    from lerobot.policies.factory import make_pre_post_processors

    stats = {"action": {"min": torch.tensor([-2.0, 0.0]), "max": torch.tensor([2.0, 10.0])}}
    _, postprocessor = make_pre_post_processors(policy.config, dataset_stats=stats)
    x = torch.rand(3, HORIZON, ACTION) * 2 - 1
    expected = postprocessor(x[:, adapter.executed_window(policy)])  # what LeRobot sends to the robot
    torch.testing.assert_close(adapter.make_action_transform(policy, raw_units=postprocessor)(x), expected)


def test_the_backbone_is_torchvisions_real_resnet18(policy):
    backbone = policy.diffusion.rgb_encoder.backbone
    blocks = [m for m in backbone.modules() if isinstance(m, LR.torchvision.models.resnet.BasicBlock)]
    assert len(blocks) == 8  # resnet18: 4 stages x 2 basic blocks, the last two children dropped by lerobot
    assert LR.torchvision.__version__.split("+")[0] and not hasattr(backbone, "_fake")


# ---- LeRobot's default DiffusionConfig sizes ---------------------------------------------------------

DEFAULT_IMAGE = (3, 96, 96)


def make_default_policy(scheduler, num_inference_steps):
    """DiffusionConfig() defaults (ResNet18, UNet down_dims (512, 1024, 2048), horizon 16, 100 train
    steps), as for pusht: a 96 px camera with LeRobot's 84 px crop."""
    torch.manual_seed(0)
    config = LR.DiffusionConfig(
        input_features={
            "observation.state": LR.PolicyFeature(LR.FeatureType.STATE, (ACTION,)),
            "observation.image": LR.PolicyFeature(LR.FeatureType.VISUAL, DEFAULT_IMAGE),
        },
        output_features={"action": LR.PolicyFeature(LR.FeatureType.ACTION, (ACTION,))},
        crop_shape=(84, 84),
        noise_scheduler_type=scheduler,
        num_inference_steps=num_inference_steps,
        device="cpu",
    )
    return LR.DiffusionPolicy(config).eval()


def check_default_size_policy(scheduler, num_inference_steps, expected_steps, scale, batch):
    policy = make_default_policy(scheduler, num_inference_steps)
    assert policy.config.vision_backbone == "resnet18" and policy.config.down_dims == (512, 1024, 2048)
    assert policy.config.num_train_timesteps == 100 and policy.diffusion.num_inference_steps == expected_steps
    assert abs(sum(p.numel() for p in policy.parameters()) / 1e6 - 262.7) < 0.1
    g = torch.Generator().manual_seed(3)
    obs = {
        "observation.state": torch.randn(batch, ACTION, generator=g),
        "observation.image": torch.rand(batch, *DEFAULT_IMAGE, generator=g),
    }
    noise = torch.randn(batch, policy.config.horizon, ACTION, generator=g)

    def chunk(seed=0):
        policy.reset()
        torch.manual_seed(seed)
        first = policy.select_action(dict(obs), noise=noise)
        return torch.cat([first[:, None], torch.stack(list(policy._queues["action"]), dim=1)], dim=1)

    reference = chunk()
    with adapter.steer(policy, guide_factory(policy, 0.0)):
        same = chunk()
    with adapter.steer(policy, guide_factory(policy, scale)) as handle:
        steered = chunk()
    assert torch.equal(same, reference)  # scale 0 is the unpatched policy, bit for bit
    assert handle.chunks_sampled == 1 and steered.shape == (batch, policy.config.n_action_steps, ACTION)
    assert (closeness(steered) > closeness(reference) + 0.5).all(), (closeness(reference), closeness(steered))


def test_default_size_policy_ddim10_scale_zero_identity_and_steering():
    # 10 steps give guidance fewer chances than 100: scale 2 (1.0 improved one of the two samples by only 0.13)
    check_default_size_policy("DDIM", 10, 10, scale=2.0, batch=1)  # batch 1: ~10 s on 2 CPU cores


@pytest.mark.slow
def test_default_size_policy_ddpm100_scale_zero_identity_and_steering():
    check_default_size_policy("DDPM", None, 100, scale=1.0, batch=2)  # DDPM runs all 100 training steps at inference


def test_steering_works_under_inference_mode_as_lerobot_eval_calls_it(policy):
    obs, noise = observation(batch=2), prior(batch=2)
    with torch.inference_mode():
        reference = chunk_via_select_action(policy, obs, noise)
        with adapter.steer(policy, guide_factory(policy, 0.0)):
            same = chunk_via_select_action(policy, obs, noise)
        with adapter.steer(policy, guide_factory(policy, 1.0)):
            guided = chunk_via_select_action(policy, obs, noise)
    assert torch.equal(same, reference)
    assert (closeness(guided) > closeness(reference) + 0.5).all()
