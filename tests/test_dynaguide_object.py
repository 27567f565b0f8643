"""DynaGuide, the method's object: context once per chunk, Eq. 2 through h, the config's knobs in one place."""

import numpy as np
import pytest
import torch

from dynaguide.guidance import DynaGuide, GoalSet, GradientGuide, GuidanceConfig, ObjectiveGuide, dynamics_objective


class LinearDynamics:
    """ẑ = proprio + Σ_t a_t (latent (1, 2)); counts encode_context calls; embed_goals = identity."""

    def __init__(self):
        self.contexts = 0

    def encode_context(self, images, proprio):
        self.contexts += 1
        return torch.as_tensor(proprio, dtype=torch.float32)[:, None]

    def predict(self, context, actions):
        return context + actions.sum(1, keepdim=True)

    def embed_goals(self, images):
        return torch.as_tensor(images, dtype=torch.float32)


def history(proprio):
    """A harness-style observation: (B, T=2, ...) arrays, the latest step last."""
    p = np.asarray(proprio, dtype=np.float32)
    return {"image": np.zeros((len(p), 2, 4, 4, 3), np.uint8), "agent_pos": np.stack([p * 0 - 9, p], axis=1)}


def test_the_guide_is_the_gradient_of_eq2_at_the_latest_observation_with_the_configs_scale():
    dyn = LinearDynamics()
    goals = GoalSet(torch.tensor([[[1.0, 0.0]]]), sigma=0.5)
    dynaguide = DynaGuide(dyn, goals, GuidanceConfig(scale=3.0))
    obs = history([[0.0, 0.0], [2.0, 2.0]])
    x = torch.randn(2, 4, 2)
    grad = dynaguide(obs)(x, t=10)
    # the same objective written by hand, on the latest step (not the older -9 one)
    reference = ObjectiveGuide(dynamics_objective(dyn, torch.tensor([[[0.0, 0.0]], [[2.0, 2.0]]]), goals), 3.0)(x, 10)
    assert torch.allclose(grad, reference) and dynaguide(obs).scale == 3.0
    assert not torch.allclose(grad, torch.zeros_like(grad))


def test_the_context_is_encoded_once_per_chunk_not_per_gradient_call():
    dyn = LinearDynamics()
    guide = DynaGuide(dyn, GoalSet(torch.zeros(1, 1, 2)))(history([[0.0, 0.0]]))
    for t in range(8):
        guide(torch.randn(1, 4, 2), t)
    assert dyn.contexts == 1


def test_config_sigma_and_distance_replace_the_goal_sets_and_none_keeps_them():
    goals = GoalSet(torch.zeros(1, 1, 2), sigma=7.0)
    assert DynaGuide(LinearDynamics(), goals).goal_set({}).sigma == 7.0
    steered = DynaGuide(LinearDynamics(), goals, GuidanceConfig(sigma=2.0, distance="squared"))
    assert (steered.goal_set({}).sigma, steered.goal_set({}).distance) == (2.0, "squared")
    per_obs = DynaGuide(LinearDynamics(), lambda obs: goals, GuidanceConfig(sigma=2.0))
    assert per_obs.goal_set({}).sigma == 2.0  # a goal source's sets get the config's σ too


def test_sampler_settings_come_from_the_config():
    config = GuidanceConfig(repeats=2, mode="langevin")
    sampler = DynaGuide(LinearDynamics(), GoalSet(torch.zeros(1, 1, 2)), config).sampler_config(10)
    assert (sampler.num_inference_steps, sampler.repeats, sampler.mode) == (10, 2, "langevin")
    assert GuidanceConfig(num_inference_steps=5).sampler_config(10).num_inference_steps == 5
    assert GuidanceConfig().repeats == 2  # chosen from the cost-quality frontier (the paper's: 4)
    assert GuidanceConfig(scale=0.0).sampler_config(10).repeats == 1  # guidance off: the plain sampler


def test_from_images_embeds_seek_and_avoid_with_the_dynamics_encoder():
    dyn = LinearDynamics()
    dynaguide = DynaGuide.from_images(dyn, [[[1.0, 1.0]]], [[[-1.0, -1.0]]], GuidanceConfig(sigma=0.3))
    goals = dynaguide.goal_set({})
    assert torch.equal(goals.positives, torch.tensor([[[1.0, 1.0]]])) and goals.sigma == 0.3
    assert torch.equal(goals.negatives, torch.tensor([[[-1.0, -1.0]]]))


def test_one_step_observations_and_action_transforms():
    dyn = LinearDynamics()
    window = lambda a: a[:, 1:3]
    dynaguide = DynaGuide(
        dyn, GoalSet(torch.ones(1, 1, 2)), image_key="cam", proprio_key="state", history=False, action_transform=window
    )
    obs = {"cam": torch.zeros(1, 3, 4, 4), "state": torch.zeros(1, 2)}
    grad = dynaguide(obs)(torch.zeros(1, 4, 2), 0)
    assert torch.equal(grad[:, [0, 3]], torch.zeros(1, 2, 2)) and (grad[:, 1:3] > 0).all()  # only the window moves
    assert torch.allclose(dynaguide.predict_outcome(obs, torch.ones(1, 4, 2)), torch.full((1, 1, 2), 2.0))


def test_the_fused_gradient_is_the_objective_guides_gradient_through_the_action_transform():
    # dynamics_gradient's function, before torch.compile (the compiled one: the slow test below)
    from dynaguide.guidance.guide import _summed_latent_score

    dyn, goals, window = LinearDynamics(), GoalSet(torch.randn(3, 1, 2), sigma=0.7), lambda a: 2 * a[:, 1:3]
    context, x = torch.randn(2, 1, 2), torch.randn(2, 4, 2)
    fused = GradientGuide(lambda a: torch.func.grad(_summed_latent_score)(a, dyn, context, goals, window), 5.0)
    reference = ObjectiveGuide(dynamics_objective(dyn, context, goals), 5.0, action_transform=window)
    assert torch.allclose(fused(x, 0), reference(x, 0)) and fused.scale == 5.0
    assert torch.equal(fused(x, 0)[:, [0, 3]], torch.zeros(2, 2, 2)) and fused(x, 0).abs().sum() > 0


def test_bad_inputs_name_the_fix():
    goals = GoalSet(torch.zeros(1, 1, 2))
    with pytest.raises(TypeError, match="encode_context"):
        DynaGuide(object(), goals)
    with pytest.raises(TypeError, match="GoalSet or a callable"):
        DynaGuide(LinearDynamics(), torch.zeros(1, 2))
    with pytest.raises(ValueError, match="'image'.*image_key="):
        DynaGuide(LinearDynamics(), goals)({"rgb": np.zeros(1)})
    with pytest.raises(ValueError, match="finite"):
        GuidanceConfig(scale=float("nan"))
    with pytest.raises(ValueError, match="mode"):
        GuidanceConfig(mode="twice")
    with pytest.raises(ValueError, match="sigma"):
        GuidanceConfig(sigma=-1.0)
    assert GuidanceConfig.from_options(scale=2.0, sigma=None) == GuidanceConfig(scale=2.0)


def test_episode_goals_are_built_once_per_batch_of_episodes_and_steer_each_env_to_its_own():
    from dynaguide.eval import EpisodeStart
    from dynaguide.guidance import EpisodeGoals

    builds = []

    def build(episodes):  # env b seeks the point its first observation names
        builds.append(episodes.seeds)
        bank = torch.as_tensor(episodes.obs["goal"], dtype=torch.float32).view(len(episodes.seeds), 1, 1, 2)
        return GoalSet(bank, None, per_sample=True), list(episodes.seeds)

    goals = EpisodeGoals(build)
    with pytest.raises(RuntimeError, match="built when episodes start"):
        goals(history([[0.0, 0.0]]))
    dg = DynaGuide(LinearDynamics(), goals, GuidanceConfig(scale=1.0))
    dg.start_episodes(EpisodeStart((5, 6), {"goal": np.array([[3.0, 0.0], [0.0, -3.0]])}))
    obs = history([[0.0, 0.0], [0.0, 0.0]])
    first = dg.goal_set(obs)
    assert dg.goal_set(obs) is first and builds == [(5, 6)] and goals.chosen == [5, 6]
    grad = dg(obs)(torch.zeros(2, 3, 2), 0)  # ascent on Eq. 2 moves each env's ẑ towards its own goal
    torch.testing.assert_close(grad[0, 0], torch.tensor([1.0, 0.0]))
    torch.testing.assert_close(grad[1, 0], torch.tensor([0.0, -1.0]))
    with pytest.raises(ValueError, match="built for 2 episodes"):
        dg.goal_set(history([[0.0, 0.0]] * 3))
    dg.start_episodes(EpisodeStart((7, 8), {"goal": np.array([[2.0, 0.0], [0.0, 2.0]])}))
    assert builds == [(5, 6), (7, 8)] and dg.goal_set(obs) is not first
    with pytest.raises(ValueError, match="banks for 1 envs"):
        EpisodeGoals(lambda e: GoalSet(torch.zeros(1, 1, 2), per_sample=True)).start_episodes(EpisodeStart((1, 2), {}))


@pytest.mark.slow
def test_a_compiled_objective_gives_the_eager_gradients():
    from dynaguide.dynamics.configuration_dynamics import DynamicsConfig
    from dynaguide.dynamics.modeling_dynamics import LatentDynamicsModel

    torch.manual_seed(0)
    config = DynamicsConfig(num_tokens=4, token_dim=3, proprio_dim=2, action_dim=2, horizon=4, d_model=32, num_heads=2)
    model = LatentDynamicsModel(config).eval().requires_grad_(False)
    for p in model.parameters():
        p.data.normal_(0, 0.2)
    goals = GoalSet(torch.randn(5, 4, 3), sigma=2.0)
    dynaguide = DynaGuide(model, goals, GuidanceConfig(compile=True), history=False)  # obs = (tokens, proprio)
    for batch in (3, 2, 3):  # a second batch layout reuses the compiled function (dynamic shapes)
        obs = {"image": torch.randn(batch, 4, 3), "agent_pos": torch.randn(batch, 2)}
        context = model.encode_context(obs["image"], obs["agent_pos"])
        x = torch.randn(batch, 4, 2)
        eager = ObjectiveGuide(dynamics_objective(model, context, goals))(x, 0)
        compiled = ObjectiveGuide(dynamics_objective(model, context, goals, compiled=True))(x, 0)
        assert eager.abs().max() > 1e-4 and torch.allclose(compiled, eager, rtol=1e-4, atol=1e-7)
        # DynaGuide: the first layout (batch 3) fused forward + backward, batch 2 the dynamic objective
        guide = dynaguide(obs)
        assert isinstance(guide, GradientGuide) == (batch == 3)
        assert torch.allclose(guide(x, 0), eager, rtol=1e-4, atol=1e-7)
    with pytest.raises(TypeError, match="compile must be True or False"):
        GuidanceConfig(compile="yes")
