"""Baselines: ranking (GPC-style), position guidance (ITPS-style), classifier-free guidance, goal-conditioned policy."""

import numpy as np
import pytest
import torch

from dynaguide.baselines import (
    METHODS,
    CFGConfig,
    CFGDenoiser,
    CFGRunner,
    GoalWindows,
    GoalWindowsConfig,
    PositionConfig,
    RankingConfig,
    RankingRunner,
    branch_weights,
    build_method,
    compute_cost,
    dynamics_score_factory,
    end_position,
    goal_conditioned_config,
    matched_num_samples,
    position_guide_factory,
    position_objective,
    stack_branches,
)
from dynaguide.dynamics.modeling_dynamics import DynamicsContext
from dynaguide.guidance import DynaGuide, GoalSet, GuidanceConfig, SamplerConfig
from dynaguide.policy import ReferencePolicy, PolicyConfig, PolicyRunner

TINY = dict(
    action_dim=2,
    horizon=8,
    n_obs_steps=2,
    n_action_steps=4,
    image_keys=(),
    lowdim_keys=("agent_pos",),
    lowdim_dims=(2,),
    down_dims=(16, 32),
    diffusion_step_embed_dim=16,
    n_groups=4,
)


def tiny_policy(seed=0, **kw) -> ReferencePolicy:
    torch.manual_seed(seed)
    policy = ReferencePolicy(PolicyConfig(**{**TINY, **kw}))
    policy.set_normalization(torch.tensor([[-2.0, 0.0], [2.0, 1.0]]), torch.tensor([[0.0, 0.0], [1.0, 1.0]]))
    return policy.eval()


def obs_history(b=3, seed=0):
    rng = np.random.default_rng(seed)
    return {
        "agent_pos": rng.random((b, 2, 2), dtype=np.float32),
        "image": rng.integers(0, 256, (b, 2, 4, 4, 3), dtype=np.uint8),
    }


class FakeDynamics:
    """ẑ = proprio + mean_t(a_t): a known function of the chunk, latent (1, 2) per sample."""

    def __init__(self):
        self.contexts = 0

    def encode_context(self, images, proprio):
        self.contexts += 1
        p = torch.as_tensor(proprio, dtype=torch.float32)[:, None]  # (B, 1, 2)
        return DynamicsContext(tokens=p, hidden=p.clone())

    def predict(self, context, actions):
        from dynaguide.dynamics.modeling_dynamics import _expand_batch

        return _expand_batch(context.tokens, actions.shape[0]) + actions.mean(1, keepdim=True)


# ---------------------------------------------------------------- ranking
def candidates(policy, o, n, seed):
    """The N samples per env, drawn independently of the runner from the same noise."""
    b = o["agent_pos"].shape[0]
    noise = torch.randn((b * n, 8, 2), generator=torch.Generator().manual_seed(seed))
    repeated = {k: np.repeat(v, n, axis=0) for k, v in o.items()}
    chunks = policy.sample(repeated, noise=noise).view(b, n, 8, 2)
    z = torch.as_tensor(o["agent_pos"][:, -1])[:, None] + chunks.mean(2)  # FakeDynamics' latent (B, N, 2)
    return chunks, z


def test_ranking_executes_the_argmax_of_eq2():
    policy, o, n = tiny_policy(), obs_history(3), 6
    goals = GoalSet(torch.tensor([[[0.8, -0.3]]]), torch.tensor([[[-0.5, 0.5]]]), sigma=0.5)
    dynamics = FakeDynamics()
    runner = RankingRunner(policy, dynamics_score_factory(dynamics, goals), RankingConfig(n), seed=4)
    runner.reset(3)
    got = runner.predict_chunk(o)
    assert dynamics.contexts == 1  # once per chunk for all envs, not once per sample

    chunks, z = candidates(policy, o, n, seed=4)
    # Eq. 2 with one positive and one negative: −‖ẑ − z⁺‖/σ + ‖ẑ − z⁻‖/σ
    scores = -(z - torch.tensor([0.8, -0.3])).norm(dim=-1) / 0.5 + (z - torch.tensor([-0.5, 0.5])).norm(dim=-1) / 0.5
    assert torch.allclose(runner.last_scores, scores, atol=1e-5)
    assert scores.std(1).min() > 1e-3  # the samples really differ
    best = scores.argmax(1)
    assert torch.equal(runner.last_choice, best)
    np.testing.assert_allclose(got, policy.unnormalize_actions(chunks[torch.arange(3), best]).numpy(), atol=1e-5)


def test_ranking_per_scene_goals_are_repeated_per_sample():
    policy, o, n = tiny_policy(), obs_history(2), 5
    per_env = torch.tensor([[[[3.0, 3.0]]], [[[-3.0, -3.0]]]])  # (B, P=1, 1, 2): each env its own goal
    runner = RankingRunner(
        policy,
        dynamics_score_factory(FakeDynamics(), lambda h: GoalSet(per_env, per_sample=True)),
        RankingConfig(n),
        seed=1,
    )
    runner.reset(2)
    runner.predict_chunk(o)
    _, z = candidates(policy, o, n, seed=1)
    scores = -(z - per_env[:, 0, 0][:, None]).norm(dim=-1)
    assert torch.allclose(runner.last_scores, scores, atol=1e-5)
    assert torch.equal(runner.last_choice, scores.argmax(1))


@pytest.mark.parametrize("scheduler", ["ddim", "ddpm"])
def test_ranking_with_one_sample_is_the_base_policy_bit_for_bit(scheduler):
    policy = tiny_policy(scheduler=scheduler)
    base = PolicyRunner(policy, seed=7)
    ranked = RankingRunner(
        policy, dynamics_score_factory(FakeDynamics(), GoalSet(torch.zeros(1, 1, 2))), RankingConfig(1), seed=7
    )
    for runner in (base, ranked):
        runner.reset(3)
    for step in range(2):  # the generator advances identically from chunk to chunk
        o = obs_history(3, seed=step)
        assert np.array_equal(base.predict_chunk(o), ranked.predict_chunk(o))


def test_compute_matching():
    dg = SamplerConfig(10, 4)
    assert matched_num_samples(dg) == 4  # same K: N = M
    assert matched_num_samples(dg, SamplerConfig(5)) == 8
    assert matched_num_samples(SamplerConfig(10, 3), SamplerConfig(4)) == 7  # rounded down: never more than DynaGuide
    assert (
        compute_cost("rank", SamplerConfig(10), 4).denoiser_evals == compute_cost("dynaguide", dg).denoiser_evals == 40
    )
    assert compute_cost("rank", SamplerConfig(10), 4).dynamics_backwards == 0
    with pytest.raises(ValueError, match="num_samples"):
        RankingConfig(0)


# ---------------------------------------------------------------- position guidance
def _fd_grad(f, x, eps=1e-6):
    grad = torch.zeros_like(x)
    flat, g = x.view(-1), grad.view(-1)
    for i in range(flat.numel()):
        old = flat[i].item()
        flat[i] = old + eps
        up = f(x).sum().item()
        flat[i] = old - eps
        down = f(x).sum().item()
        flat[i] = old
        g[i] = (up - down) / (2 * eps)
    return grad


@pytest.mark.parametrize(
    "config", [PositionConfig.playtable(0.02), PositionConfig.playtable(0.02, steps=5), PositionConfig.touchcubes(0.85)]
)
def test_position_objective_gradient_matches_finite_differences(config):
    g = torch.Generator().manual_seed(0)
    a = torch.randn(3, 8, 4 if config.integrator == "delta" else 2, generator=g, dtype=torch.float64)
    d = len(config.dims)
    start, target = (
        torch.randn(3, d, generator=g, dtype=torch.float64),
        torch.randn(3, d, generator=g, dtype=torch.float64),
    )
    objective = position_objective(start, target, config)
    x = a.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(objective(x).sum(), x)
    assert torch.allclose(grad, _fd_grad(objective, a.clone()), atol=1e-7)
    # analytic form: ∂d/∂a_t[dims] = −s (p − p*) / ‖p − p*‖ on the integrated steps, 0 elsewhere
    p = end_position(a, start.float().double(), config)
    unit = (p - target.float().double()) / (p - target.float().double()).norm(dim=-1, keepdim=True)
    steps = config.steps or 8
    expected = torch.zeros_like(a)
    moved = list(range(steps)) if config.integrator == "delta" else [steps - 1]
    for t in moved:
        expected[:, t, list(config.dims)] = -config.scale * unit
    assert torch.allclose(grad, expected, atol=1e-9)
    # a small step up the gradient brings the end point closer to the target
    assert (objective(a + 1e-2 * grad) > objective(a)).all()


def test_position_guide_differentiates_through_unnormalize():
    policy = tiny_policy(action_dim=4, lowdim_keys=("agent_pos",), lowdim_dims=(2,))
    policy.set_normalization(torch.tensor([[-1.0, -0.5, 0.0, -1.0], [1.0, 0.5, 2.0, 1.0]]))
    policy.double()
    config = PositionConfig.playtable(0.02)
    start, target = np.array([[0.0, 0.1, 0.2], [0.05, -0.1, 0.15]]), np.array([[0.1, 0.0, 0.1], [0.0, 0.0, 0.0]])
    guide = position_guide_factory(policy, lambda o: start, lambda o: target, config, scale=2.0)({})
    x = torch.randn(2, 8, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(2))
    objective = position_objective(
        torch.as_tensor(start, dtype=torch.float32), torch.as_tensor(target, dtype=torch.float32), config
    )
    fd = _fd_grad(lambda y: objective(policy.unnormalize_actions(y)), x.clone())
    assert guide.scale == 2.0 and torch.allclose(guide(x, 0), fd, atol=1e-7)  # the sampler applies the scale
    assert torch.equal(
        guide(x, 0)[..., 3], torch.zeros(2, 8, dtype=torch.float64)
    )  # the gripper does not move the hand


def test_position_config_errors_name_the_argument():
    with pytest.raises(ValueError, match="PositionConfig.scale"):
        PositionConfig("delta", 0.0)
    with pytest.raises(ValueError, match="integrator"):
        PositionConfig("velocity", 0.02)
    with pytest.raises(ValueError, match="start positions"):
        end_position(torch.zeros(2, 8, 4), torch.zeros(2, 2), PositionConfig.playtable(0.02))


# ---------------------------------------------------------------- goal conditioning and CFG
def gc_policy(seed=0, goal_dim=3, dropout=0.2, **kw) -> ReferencePolicy:
    policy = tiny_policy(seed, goal_key="goal", goal_dim=goal_dim, goal_embed_dim=8, goal_dropout=dropout, **kw)
    with torch.no_grad():
        policy.goal_null.normal_()  # a trained-looking null embedding, unlike the zero init
    return policy


def test_goal_conditioning_is_opt_in():
    plain, goal = ReferencePolicy(PolicyConfig(**TINY)), gc_policy()
    assert not any("goal" in k for k in plain.state_dict())
    assert {k for k in goal.state_dict() if "goal" in k} == {
        "goal_null",
        "goal_mean",
        "goal_std",
        "goal_projection.0.weight",
        "goal_projection.0.bias",
        "goal_projection.1.weight",
        "goal_projection.1.bias",
    }
    assert goal.config.cond_dim == plain.config.cond_dim + 8
    with pytest.raises(ValueError, match="goal_dim=3 was given without goal_key"):
        PolicyConfig(**TINY, goal_dim=3)
    with pytest.raises(ValueError, match="goal_dropout"):
        PolicyConfig(**TINY, goal_key="goal", goal_dim=3, goal_dropout=1.0)
    with pytest.raises(KeyError, match="'goal': None for the unconditional"):
        goal.global_cond(obs_history())


def test_shipped_policy_loads_unchanged():
    from dynaguide.policy import load_policy

    policy = load_policy("src/dynaguide/assets/touchcubes/policy/model")
    assert policy.config.goal_key is None and not any("goal" in k for k in policy.state_dict())


def test_goal_dropout_uses_the_null_embedding_at_rate_p():
    policy = gc_policy(dropout=0.2).train()
    b, seen = 4000, []
    original = policy.encode_goal

    def spy(goal, batch, drop=None):
        out = original(goal, batch, drop)
        seen.append(out)
        return out

    policy.encode_goal = spy
    batch = {"obs/agent_pos": torch.rand(b, 2, 2), "obs/goal": torch.randn(b, 3), "actions": torch.rand(b, 8, 2)}
    loss = policy.loss(batch, policy.make_scheduler(), torch.Generator().manual_seed(0))
    (emb,) = seen
    is_null = (emb == policy.goal_null).all(1)
    assert abs(is_null.float().mean().item() - 0.2) < 0.03
    loss.backward()
    assert policy.goal_null.grad.abs().sum() > 0  # the null embedding is trained by the dropped rows
    seen.clear()
    policy.config.goal_dropout = 0.0
    policy.loss(batch, policy.make_scheduler(), torch.Generator().manual_seed(0))
    assert not (seen[0] == policy.goal_null).all(1).any()


def _goal_runner(policy, goal, seed):
    """PolicyRunner with the goal (or None: the null embedding) added to the features: the plain conditional model."""
    return PolicyRunner(
        policy,
        obs_transform=lambda o: {**o, "goal": None if goal is None else np.tile(goal, (o["agent_pos"].shape[0], 1))},
        seed=seed,
    )


def test_cfg_endpoints_are_the_unconditional_and_conditional_policy_bit_for_bit():
    policy, o = gc_policy(), obs_history(3)
    goal = np.array([0.5, -1.0, 2.0], dtype=np.float32)
    goals = GoalSet(torch.as_tensor(goal)[None])
    for w, reference in ((0.0, _goal_runner(policy, None, 5)), (1.0, _goal_runner(policy, goal, 5))):
        cfg = CFGRunner(policy, goals, CFGConfig(w), seed=5)
        for runner in (cfg, reference):
            runner.reset(3)
        assert np.array_equal(cfg.predict_chunk(o), reference.predict_chunk(o)), f"w={w}"
    # in between, it differs from both
    mid = CFGRunner(policy, goals, CFGConfig(0.5), seed=5)
    mid.reset(3)
    ref = _goal_runner(policy, goal, 5)
    ref.reset(3)
    assert not np.array_equal(mid.predict_chunk(o), ref.predict_chunk(o))


def test_gc_draws_one_goal_per_rollout_and_keeps_it():
    """Each env gets one of the P goals at reset; its chunks are the conditional policy's on that goal."""
    policy, o = gc_policy(), obs_history(4)
    bank = torch.tensor([[0.5, -1.0, 2.0], [-2.0, 1.0, 0.0], [1.0, 1.0, 1.0]])
    runner = build_method("gc", policy=policy, goals=GoalSet(bank), seed=5)
    runner.reset(4)
    first = runner.predict_chunk(o)
    choice = runner.choice.clone()
    runner.predict_chunk(o)
    assert torch.equal(runner.choice, choice)  # the same goal for the whole rollout
    reference = CFGRunner(policy, GoalSet(bank[choice][:, None], per_sample=True), CFGConfig(1.0), seed=5)
    reference.reset(4)
    assert np.array_equal(first, reference.predict_chunk(o))
    draws = set()
    for _ in range(10):  # a new rollout draws anew (from its own generator: the same draws for the same seed)
        runner.reset(4)
        runner.predict_chunk(o)
        draws.add(tuple(runner.choice.tolist()))
    assert len(draws) == 1
    other = build_method("gc", policy=policy, goals=GoalSet(bank), seed=6)
    other.reset(64)
    other.predict_chunk(obs_history(64))
    assert set(other.choice.tolist()) == {0, 1, 2}
    with pytest.raises(ValueError, match="can only seek"):
        build_method("gc", policy=policy, goals=GoalSet(bank, bank))


def test_cfg_combines_branches_in_one_batched_call():
    policy, o = gc_policy(), obs_history(2)
    pos = torch.randn(2, 3, generator=torch.Generator().manual_seed(0))
    neg = torch.randn(1, 3, generator=torch.Generator().manual_seed(1))
    config = CFGConfig(3.0, negative_scale=1.0)
    uncond, weights = branch_weights(2, 1, config)
    assert weights == [1.5, 1.5, -1.0] and uncond == pytest.approx(-1.0)  # ε_∅ + Σ w_g (ε_g − ε_∅)
    cond, coefficients = stack_branches(policy, o, GoalSet(pos, neg), config)
    assert coefficients == [uncond, *weights] and cond.shape[0] == 4 * 2
    calls = []
    denoiser = CFGDenoiser(lambda x, t, c: calls.append(len(x)) or policy.denoiser(x, t, c), coefficients)
    x, t = torch.randn(2, 8, 2), torch.full((2,), 50)
    with torch.no_grad():
        got = denoiser(x, t, cond)
        eps = [policy.denoiser(x, t, cond[i * 2 : (i + 1) * 2]) for i in range(4)]
    assert calls == [8]  # one UNet call for all branches
    e_u = eps[0]
    expected = e_u + sum(w * (e - e_u) for w, e in zip(weights, eps[1:]))
    assert torch.allclose(got, expected, atol=1e-5)


def test_gc_training_moves_actions_toward_the_goal():
    """1-D toy: the demonstrated action equals the goal's sign; a few hundred steps learn it."""
    torch.manual_seed(0)
    config = PolicyConfig(
        action_dim=1,
        horizon=4,
        n_obs_steps=1,
        n_action_steps=4,
        image_keys=(),
        lowdim_keys=("x",),
        lowdim_dims=(1,),
        down_dims=(16,),
        diffusion_step_embed_dim=16,
        n_groups=4,
        goal_key="goal",
        goal_dim=1,
        goal_embed_dim=8,
        goal_dropout=0.2,
    )
    policy = ReferencePolicy(config)
    policy.set_normalization(
        torch.tensor([[-1.0], [1.0]]), torch.tensor([[0.0], [1.0]]), goals=torch.tensor([[-1.0], [1.0]])
    )
    scheduler, g = policy.make_scheduler(), torch.Generator().manual_seed(0)
    optimizer = torch.optim.AdamW(policy.parameters(), lr=3e-3)
    for _ in range(300):
        goal = torch.randint(0, 2, (64, 1), generator=g).float() * 2 - 1
        batch = {"obs/x": torch.zeros(64, 1, 1), "obs/goal": goal, "actions": goal[:, None].expand(64, 4, 1)}
        loss = policy.loss(batch, scheduler, g)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    policy.eval()
    o = {"x": np.zeros((32, 1, 1), dtype=np.float32)}
    means = {}
    for sign in (1.0, -1.0):
        runner = build_method("gc", policy=policy, goals=GoalSet(torch.tensor([[sign]])), seed=0)
        runner.reset(32)
        means[sign] = runner.predict_chunk(o).mean()
    assert means[1.0] > 0.5 and means[-1.0] < -0.5, means


def _store(tmp_path, lengths=(5, 7, 1, 4)):
    from dynaguide.data.store import EpisodeReader, EpisodeWriter
    from dynaguide.data.windows import WindowIndex

    with EpisodeWriter(tmp_path / "d.hdf5", "toy", {}) as w:
        for T in lengths:
            w.add_episode(
                np.zeros((T, 2), np.float32),
                {"image": np.zeros((T, 4, 4, 3), np.uint8), "agent_pos": np.zeros((T, 2), np.float32)},
                None,
                "x",
                "x",
            )
    return WindowIndex(EpisodeReader(tmp_path / "d.hdf5"), ["agent_pos"], n_obs_steps=2, horizon=8, target_key="image")


def test_goal_windows_attach_final_and_hindsight_frames(tmp_path):
    windows = _store(tmp_path)
    frame_ids = np.arange(len(windows), dtype=np.float32)[:, None]  # goal feature = the frame's flat index
    idx = np.arange(len(windows))
    ep, t = windows.window_episode, windows.window_t
    start, last = windows.starts[ep], windows.starts[ep] + windows.lengths[ep] - 1
    final = GoalWindows(windows, frame_ids)(windows.get(idx))["obs/goal"][:, 0]
    assert np.array_equal(final, last)
    her = GoalWindows(windows, frame_ids, GoalWindowsConfig(mode="hindsight", seed=1))
    draws = np.stack([her(windows.get(idx))["obs/goal"][:, 0] for _ in range(200)])  # (200, N)
    later = start + t < last
    assert (draws[:, later] > (start + t)[later]).all() and (draws <= last).all()
    assert np.array_equal(draws[:, ~later], np.broadcast_to(last[~later], draws[:, ~later].shape))
    # uniform over the later frames: window (episode 1, t=0) has 6 of them
    w = int(np.flatnonzero((ep == 1) & (t == 0))[0])
    counts = np.bincount(draws[:, w].astype(int) - start[w], minlength=7)[1:]
    assert (counts > 15).all()
    with pytest.raises(ValueError, match="one row per stored frame"):
        GoalWindows(windows, frame_ids[:-1])
    config = goal_conditioned_config(PolicyConfig(**TINY), goal_dim=1)
    assert config.goal_key == "goal" and config.goal_dim == 1


# ---------------------------------------------------------------- registry
def test_every_method_builds_a_chunk_policy():
    from dynaguide.eval.rollout import ChunkPolicy

    policy, gc, o = tiny_policy(), gc_policy(), obs_history(2)
    goals = GoalSet(torch.tensor([[[0.5, 0.5]]]))
    kwargs = {
        "base": dict(policy=policy),
        "rank": dict(policy=policy, dynamics=FakeDynamics(), goals=goals, num_samples=3),
        "itps": dict(
            policy=policy,
            start_fn=lambda h: h["agent_pos"][:, -1],
            target_fn=lambda h: np.zeros((2, 2)),
            position=PositionConfig.touchcubes(0.85),
            scale=1.0,
        ),
        "cfg": dict(policy=gc, goals=GoalSet(torch.zeros(1, 3)), scale=2.0),
        "gc": dict(policy=gc, goals=GoalSet(torch.zeros(1, 3))),
        "gc-her": dict(policy=gc, goals=GoalSet(torch.zeros(1, 3))),
        "dynaguide": dict(policy=policy, dynaguide=DynaGuide(FakeDynamics(), goals, GuidanceConfig(scale=1.0))),
    }
    assert set(kwargs) == set(METHODS)
    for name, kw in kwargs.items():
        runner = build_method(name, **kw, sampler_config=SamplerConfig(3))
        assert isinstance(runner, ChunkPolicy)
        runner.reset(2)
        chunk = runner.predict_chunk(o)
        assert chunk.shape == (2, 8, 2) and np.isfinite(chunk).all(), name
    with pytest.raises(ValueError, match="needs \\['dynamics', 'goals'\\]"):
        build_method("rank", policy=policy)
    with pytest.raises(ValueError, match="unknown method 'gpc'"):
        build_method("gpc", policy=policy)
    with pytest.raises(TypeError, match="does not take \\['num_samples'\\]"):
        build_method("base", policy=policy, num_samples=3)
    with pytest.raises(ValueError, match="goal-conditioned policy"):
        build_method("cfg", policy=policy, goals=goals)


def test_train_policy_on_goal_windows(tmp_path):
    """The training entry point takes a goal-conditioned config: goal statistics set, artifact round-trips."""
    from dynaguide.policy import train_policy
    from dynaguide.training import TrainConfig

    windows = _store(tmp_path)
    frame_goals = np.arange(len(windows), dtype=np.float32)[:, None]
    transform = GoalWindows(windows, frame_goals, GoalWindowsConfig(mode="hindsight"))
    config = goal_conditioned_config(PolicyConfig(**TINY), goal_dim=transform.goal_dim, goal_embed_dim=8)
    policy = train_policy(
        config,
        windows,
        TrainConfig(steps=2, batch_size=4, warmup_steps=1, checkpoint_every=2),
        tmp_path / "gc",
        window_transform=transform,
        progress=False,
    )
    assert policy.config.goal_key == "goal" and policy.goal_mean.item() > 0
    with pytest.raises(ValueError, match=r"needs observation keys \['obs/goal'\]"):
        train_policy(config, windows, TrainConfig(steps=1, batch_size=4), tmp_path / "gc2", progress=False)


def test_cfg_per_scene_goals_match_shared_goals():
    policy, o = gc_policy(), obs_history(2)
    shared = torch.randn(2, 3, generator=torch.Generator().manual_seed(0))
    a, ca = stack_branches(policy, o, GoalSet(shared), CFGConfig(2.0))
    b, cb = stack_branches(policy, o, GoalSet(shared[None].expand(2, 2, 3), per_sample=True), CFGConfig(2.0))
    assert ca == cb and torch.equal(a, b)


def test_registry_dynaguide_is_the_toy_pipelines_runner():
    """build_method('dynaguide') on the shipped toy models gives the toy pipeline's chunks bit for bit."""
    from dynaguide.dynamics.encoded import EncodedDynamics
    from dynaguide.envs.touchcubes import TouchCubesVecEnv
    from dynaguide.experiments import touchcubes as tc

    models = tc.ToyModels.load("src/dynaguide/assets/touchcubes")
    run = tc.ToyRun("dynaguide-blue", "dynaguide", ("blue",), scale=2.0, repeats=2)
    dynaguide = DynaGuide(
        EncodedDynamics(models.encoder, models.dynamics),
        tc.latent_goal_set(models.goals, ("blue",)),
        GuidanceConfig(scale=2.0, repeats=2),
    )
    ours = build_method(
        "dynaguide",
        policy=models.policy,
        dynaguide=dynaguide,
        obs_transform=tc.obs_features,
        to_env_actions=tc.to_env_actions,
    )
    theirs = tc.make_runner(models, run)
    obs = TouchCubesVecEnv(3).reset([100_000, 100_001, 100_002])
    history = {k: np.repeat(v[:, None], 2, axis=1) for k, v in obs.items()}
    for runner in (ours, theirs):
        runner.reset(3)
    assert np.array_equal(ours.predict_chunk(history), theirs.predict_chunk(history))
