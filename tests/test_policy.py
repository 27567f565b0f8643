"""The reference diffusion policy: sampling is the guided sampler, checkpoints round-trip, bad input is named."""

import numpy as np
import pytest
import torch

from dynaguide.artifact import save_artifact
from dynaguide.guidance import ObjectiveGuide, SamplerConfig
from dynaguide.policy import ReferencePolicy, PolicyConfig, PolicyRunner, load_policy

TINY = dict(
    action_dim=2,
    horizon=8,
    n_obs_steps=2,
    n_action_steps=4,
    image_keys=("image",),
    image_size=16,
    lowdim_keys=("agent_pos",),
    lowdim_dims=(2,),
    image_channels=(8, 16),
    image_feature_dim=16,
    down_dims=(16, 32),
    diffusion_step_embed_dim=16,
    n_groups=4,
)


def obs(b=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {
        "image": torch.randint(0, 256, (b, 2, 16, 16, 3), dtype=torch.uint8, generator=g),
        "agent_pos": torch.rand(b, 2, 2, generator=g),
    }


def test_unguided_sampling_is_the_plain_diffusers_loop():
    policy = ReferencePolicy(PolicyConfig(**TINY)).eval()
    o, noise = obs(), torch.randn(3, 8, 2)
    got = policy.sample(o, noise=noise)
    sch = policy.make_scheduler()
    sch.set_timesteps(policy.config.num_inference_steps)
    x, cond = noise.clone(), policy.global_cond(o)
    with torch.no_grad():
        for t in sch.timesteps:
            x = sch.step(policy.unet(x, t.expand(3), cond), t, x).prev_sample
    assert torch.equal(got, x)


def test_guidance_moves_the_chunk_toward_the_objective():
    policy = ReferencePolicy(PolicyConfig(**TINY)).eval()
    o, noise = obs(16), torch.randn(16, 8, 2, generator=torch.Generator().manual_seed(1))
    objective = lambda a: -(a - 0.8).pow(2).sum((1, 2))
    base = policy.sample(o, noise=noise)
    # a random UNet's x̂₀ is mostly clipped (clip_sample=True): guidance must still pull the right way
    for m in (1, 2):
        steered = policy.sample(o, ObjectiveGuide(objective, 1.0), SamplerConfig(10, m), noise=noise)
        assert objective(steered).mean() > 0.5 * objective(base).mean()  # scores are negative: closer to 0
    with_authors_step = policy.sample(
        o, ObjectiveGuide(objective, 1.0), SamplerConfig(10, 1, clipped_model_output=False), noise=noise
    )
    assert objective(with_authors_step).mean() < objective(steered).mean()


def test_checkpoint_round_trip_and_runner(tmp_path):
    policy = ReferencePolicy(PolicyConfig(**TINY))
    policy.set_normalization(torch.tensor([[0.0, -2.0], [4.0, 2.0]]), torch.tensor([[0.0, 0.0], [1.0, 1.0]]))
    save_artifact(tmp_path / "p", "policy", policy.config, policy.state_dict())
    loaded = load_policy(tmp_path / "p")
    assert loaded.config == policy.config
    noise = torch.randn(3, 8, 2)
    assert torch.equal(loaded.sample(obs(), noise=noise), policy.eval().sample(obs(), noise=noise))
    runner = PolicyRunner(loaded, seed=3)
    runner.reset(3)
    a = runner.predict_chunk({k: v.numpy() for k, v in obs().items()})
    runner.reset(3)
    b = runner.predict_chunk({k: v.numpy() for k, v in obs().items()})
    assert a.shape == (3, 8, 2) and np.array_equal(a, b)  # seeded: reproducible
    assert a[..., 0].min() >= -1e-4 and a[..., 0].max() <= 4 + 1e-4  # un-normalised into [min, max]
    # the sampled chunk as the policy normalises it (what a dynamics model reads), before un-normalising
    assert torch.allclose(loaded.unnormalize_actions(runner.last_chunk), torch.as_tensor(b))
    assert PolicyRunner(loaded).last_chunk is None  # no chunk sampled yet


def test_bad_inputs_name_the_problem(tmp_path):
    policy = ReferencePolicy(PolicyConfig(**TINY)).eval()
    with pytest.raises(ValueError, match="uint8"):
        policy.sample({**obs(), "image": obs()["image"].permute(0, 1, 4, 2, 3).contiguous()})
    with pytest.raises(ValueError, match="n_obs_steps"):
        policy.sample({"image": obs()["image"][:, :1], "agent_pos": obs()["agent_pos"]})
    with pytest.raises(KeyError, match="agent_pos"):
        policy.sample({"image": obs()["image"]})
    with pytest.raises(ValueError, match="built for 2"):
        policy.sample({**obs(), "agent_pos": torch.zeros(3, 2, 5)})
    with pytest.raises(ValueError, match="multiple"):
        PolicyConfig(**{**TINY, "horizon": 7})
    with pytest.raises(FileNotFoundError, match="No artifact"):
        load_policy(tmp_path / "nothing")
    save_artifact(tmp_path / "d", "dynamics", PolicyConfig(**TINY), policy.state_dict())
    with pytest.raises(ValueError, match="'policy' was expected"):
        load_policy(tmp_path / "d")


def test_the_outcome_picture_is_painted_only_when_read():
    """A rollout without video never pays for the predicted-outcome picture; reading it paints it once."""
    painted = []

    def paint(obs_history, chunk):
        painted.append(chunk.shape[0])
        return np.zeros((chunk.shape[0], 4, 4, 3), np.uint8)

    runner = PolicyRunner(ReferencePolicy(PolicyConfig(**TINY)), outcome_image=paint, seed=0)
    runner.reset(3)
    assert runner.last_outcome_image is None  # no chunk yet
    for _ in range(2):
        runner.predict_chunk({k: v.numpy() for k, v in obs().items()})
    assert painted == []
    first = runner.last_outcome_image
    assert first.shape == (3, 4, 4, 3) and runner.last_outcome_image is first and painted == [3]
