"""A steered LeRobot policy in LeRobot's own eval loop on a gymnasium env by name, and the processor hook.

The policy and the dynamics model have random weights: these tests check the plumbing (raw
observations reach the guide without ``handle.observe``, the eval runs LeRobot's ``eval_policy``
on ``dynaguide/TouchCubes-v0``, scale 0 reproduces the unsteered evaluation action for action),
not how well anything steers.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

pytest.importorskip("lerobot")
from dynaguide.torchvision_compat import ensure_torchvision_importable

if not ensure_torchvision_importable():
    pytest.skip("LeRobot needs torchvision", allow_module_level=True)

from dynaguide.adapters import lerobot as steering
from dynaguide.adapters.lerobot_compat import lerobot_importing
from dynaguide.adapters.lerobot_eval import evaluate
from dynaguide.cli import main
from dynaguide.dynamics import DynamicsConfig, EncodedDynamics, LatentDynamicsModel
from dynaguide.encoders import build_encoder
from dynaguide.guidance import GoalSet, ObjectiveGuide

SIZE, ENV = 32, "dynaguide/TouchCubes-v0"
ENV_CONFIG = {"image_size": SIZE, "max_steps": 10}


def make_policy(out=None):
    with lerobot_importing():
        from lerobot.configs.types import FeatureType, PolicyFeature
        from lerobot.policies.diffusion.configuration_diffusion import DiffusionConfig
        from lerobot.policies.diffusion.modeling_diffusion import DiffusionPolicy
        from lerobot.policies.factory import make_pre_post_processors

    torch.manual_seed(0)
    config = DiffusionConfig(
        input_features={
            "observation.image": PolicyFeature(FeatureType.VISUAL, (3, SIZE, SIZE)),
            "observation.state": PolicyFeature(FeatureType.STATE, (2,)),
        },
        output_features={"action": PolicyFeature(FeatureType.ACTION, (2,))},
        n_obs_steps=2,
        horizon=8,
        n_action_steps=4,
        down_dims=(16, 32),
        kernel_size=3,
        n_groups=4,
        diffusion_step_embed_dim=16,
        spatial_softmax_num_keypoints=4,
        noise_scheduler_type="DDIM",
        num_inference_steps=4,
        device="cpu",
    )
    stats = {
        "observation.image": {"mean": torch.full((3, 1, 1), 0.4), "std": torch.full((3, 1, 1), 0.2)},
        "observation.state": {"min": torch.full((2,), -1.0), "max": torch.full((2,), 1.0)},
        "action": {"min": torch.full((2,), -1.0), "max": torch.full((2,), 1.0)},
    }
    policy = DiffusionPolicy(config).eval()
    pre, post = make_pre_post_processors(config, dataset_stats=stats)
    if out is not None:
        for thing in (policy, pre, post):
            thing.save_pretrained(out)
    return policy, pre, post


def make_dynamics(out):
    torch.manual_seed(1)
    encoder = build_encoder("autoencoder", image_size=SIZE, downsample=8)
    config = DynamicsConfig(
        num_tokens=16,
        token_dim=8,
        proprio_dim=2,
        action_dim=2,
        horizon=4,
        d_model=32,
        num_heads=2,
        num_layers=1,
        target=4,
    )
    info = {
        "action_space": "normalized",
        "window": "executed",
        "dataset": {"image_key": "observation.image", "state_key": "observation.state"},
    }
    model = EncodedDynamics(encoder, LatentDynamicsModel(config), info)
    torch.nn.init.normal_(model.model.token_out.weight, std=0.5)  # not the identity map: actions matter
    model.save_pretrained(out)
    return out


def make_goals(out):
    from PIL import Image

    import dynaguide  # noqa: F401
    import gymnasium as gym
    from dynaguide.envs.touchcubes import TouchCubesConfig

    env = gym.make(ENV, config=TouchCubesConfig(image_size=SIZE))
    out.mkdir()
    for seed in (5, 6):
        Image.fromarray(env.reset(seed=seed)[0]["image"]).save(out / f"goal_{seed}.png")
    return out


@pytest.fixture(scope="module")
def stack(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval")
    make_policy(root / "policy")
    return {
        "policy": root / "policy",
        "dynamics": make_dynamics(root / "dynamics"),
        "goals": make_goals(root / "goals"),
    }


def test_the_preprocessor_hook_hands_raw_observations_to_the_guide_without_observe(stack):
    policy, pre, _ = make_policy()
    steps_before = list(pre.steps)
    g = torch.Generator().manual_seed(0)
    seen = []

    def factory(raw):
        seen.append(raw)
        return ObjectiveGuide(
            lambda a: -(a**2).sum((1, 2)), 1.0, action_transform=steering.make_action_transform(policy)
        )

    with steering.steer(policy, factory, preprocessor=pre) as handle:
        assert len(pre.steps) == len(steps_before) + 1
        assert type(pre.steps[len(steps_before) - 1]).__name__ == "CaptureRawObservationStep"  # before the normaliser
        policy.reset()
        raws = []
        for _ in range(8):  # 8 steps, n_action_steps 4: two chunks, never a handle.observe call
            raw = {
                "observation.image": torch.rand(1, 3, SIZE, SIZE, generator=g),
                "observation.state": torch.rand(1, 2, generator=g) * 2 - 1,
            }
            raws.append(raw)
            policy.select_action(pre(raw))
    assert handle.chunks_sampled == 2 and len(seen) == 2
    for got, step in zip(seen, (0, 4)):  # the observation of the step that sampled each chunk, un-normalised
        assert torch.equal(got["observation.image"], raws[step]["observation.image"])
        assert torch.equal(got["observation.state"], raws[step]["observation.state"])
    assert pre.steps == steps_before  # detach took the step out


def test_make_dynamics_guide_steers_in_the_action_space_the_model_records(stack):
    policy, _, _ = make_policy()
    model = EncodedDynamics.from_pretrained(stack["dynamics"])
    goals = GoalSet(positives=torch.randn(2, 16, 8), sigma=5.0)
    factory = steering.make_dynamics_guide(policy, model, goals, 1.0)
    guide = factory({"observation.image": torch.rand(2, 3, SIZE, SIZE), "observation.state": torch.zeros(2, 2)})
    x = torch.randn(2, 8, 2)
    assert guide.action_transform(x).shape == (2, 4, 2) and guide(x, 3).shape == x.shape
    with pytest.raises(ValueError, match="do not pass raw_units"):
        steering.make_dynamics_guide(policy, model, goals, 1.0, raw_units={"min": torch.zeros(2), "max": torch.ones(2)})
    model.info["action_space"] = "raw"
    with pytest.raises(ValueError, match="pass raw_units"):
        steering.make_dynamics_guide(policy, model, goals, 1.0)
    with pytest.raises(ValueError, match="preprocessor="):
        factory({"observation.state": torch.zeros(1, 2)})


def test_lerobot_eval_at_scale_zero_repeats_the_unsteered_evaluation(stack):
    common = dict(batch_size=2, seed=3, env_config=ENV_CONFIG, return_actions=True)
    plain = evaluate(stack["policy"], ENV, 2, **common)
    zero = evaluate(
        stack["policy"], ENV, 2, dynamics=str(stack["dynamics"]), goals=str(stack["goals"]), scale=0.0, **common
    )
    steered = evaluate(
        stack["policy"], ENV, 2, dynamics=str(stack["dynamics"]), goals=str(stack["goals"]), scale=4.0, **common
    )
    assert np.array_equal(zero["actions"], plain["actions"])
    assert zero["outcomes"] == plain["outcomes"] and len(plain["outcomes"]["per_episode"]) == 2
    assert steered["steering"]["chunks_steered"] > 0 and not np.array_equal(steered["actions"], plain["actions"])
    assert [e["seed"] for e in plain["per_episode"]] == [3, 4]


def test_lerobot_eval_command_by_env_name(stack, tmp_path, capsys):
    out = tmp_path / "eval"
    code = main(
        [
            "lerobot-eval",
            "--policy",
            str(stack["policy"]),
            "--env",
            ENV,
            "--episodes",
            "2",
            "--batch-size",
            "2",
            "--env-config",
            json.dumps(ENV_CONFIG),
            "--dynamics",
            str(stack["dynamics"]),
            "--goals",
            str(stack["goals"]),
            "--scale",
            "1.0",
            "--success",
            "red",
            "--out",
            str(out),
        ]
    )
    assert code == 0, capsys.readouterr().err
    info = json.loads((out / "eval_info.json").read_text())
    assert set(info) >= {"per_episode", "aggregated", "outcomes", "steering"}
    assert sum(info["outcomes"]["counts"].values()) == 2
    assert "success" in capsys.readouterr().out
    assert (
        main(
            [
                "lerobot-eval",
                "--policy",
                str(stack["policy"]),
                "--env",
                "nobody/Nothing-v0",
                "--out",
                str(tmp_path / "e2"),
            ]
        )
        == 2
    )
    assert "--env 'nobody/Nothing-v0'" in capsys.readouterr().err
