"""The latent dynamics model: shapes, caching equivalence, learning an action-dependent target, diagnostics."""

import pytest
import torch
from diffusers import DDIMScheduler

from dynaguide.artifact import load_artifact
from dynaguide.dynamics.configuration_dynamics import DynamicsConfig
from dynaguide.dynamics.diagnostics import action_sensitivity, error_by_progress
from dynaguide.dynamics.modeling_dynamics import LatentDynamicsModel
from dynaguide.dynamics.training import DynamicsData, noise_augment, sample_noise_levels, train_dynamics
from dynaguide.training import TrainConfig

SMALL = dict(
    num_tokens=4,
    token_dim=3,
    proprio_dim=2,
    action_dim=2,
    horizon=4,
    d_model=32,
    num_heads=2,
    num_layers=1,
    num_decoder_layers=1,
)


def scheduler():
    return DDIMScheduler(num_train_timesteps=100, beta_schedule="squaredcos_cap_v2")


def synthetic_data(n=512, seed=0):
    """target = tokens + (sum of the chunk's actions) broadcast: the outcome depends on the action."""
    g = torch.Generator().manual_seed(seed)
    tokens = torch.randn(n, 4, 3, generator=g)
    actions = torch.rand(n, 4, 2, generator=g) * 2 - 1
    shift = actions.sum(1)  # (n, 2)
    target = tokens.clone()
    target[..., :2] += shift[:, None, :] * 0.5
    frames = torch.cat([tokens, target])
    return DynamicsData(
        frames,
        torch.arange(n),
        torch.arange(n) + n,
        actions,
        torch.randn(n, 2, generator=g),
        torch.rand(n, generator=g),
        torch.arange(n),
    )


ARCHITECTURES = [("full", None), ("cached", None), ("cached", 8)]  # (architecture, decoder_d_model): 8 = narrow


@pytest.mark.parametrize("architecture, decoder_d_model", ARCHITECTURES)
def test_predict_from_cached_context_equals_forward(architecture, decoder_d_model):
    config = DynamicsConfig(architecture=architecture, residual=False, decoder_d_model=decoder_d_model, **SMALL)
    model = LatentDynamicsModel(config).eval()
    tokens, proprio, actions = torch.randn(3, 4, 3), torch.randn(3, 2), torch.randn(3, 4, 2)
    ctx = model.encode_context(tokens, proprio)
    assert model.predict(ctx, actions).shape == (3, 4, 3)
    assert torch.allclose(model.predict(ctx, actions), model(tokens, proprio, actions), atol=1e-6)
    # one observation's context serves a batch of candidate chunks (used by ranking baselines)
    one = model.encode_context(tokens[:1], proprio[:1])
    assert torch.allclose(model.predict(one, actions)[1], model(tokens[:1], proprio[:1], actions[1:2])[0], atol=1e-5)


@pytest.mark.parametrize("architecture, decoder_d_model", ARCHITECTURES)
def test_learns_an_action_dependent_target_and_the_diagnostic_sees_it(architecture, decoder_d_model, tmp_path):
    data = synthetic_data()
    cfg = DynamicsConfig(architecture=architecture, decoder_d_model=decoder_d_model, **SMALL)
    model = train_dynamics(
        cfg,
        data,
        scheduler(),
        TrainConfig(steps=300, batch_size=64, lr=2e-3, warmup_steps=20, checkpoint_every=300, ema_decay=None),
        tmp_path,
        progress=False,
        noise_fraction=0.0,
    )
    h = model.history["loss"]
    assert h[-1] < 0.3 * h[0]
    sens = action_sensitivity(model, data)
    assert sens["ratio"] > 2.0
    rows = error_by_progress(model, data, bins=2)
    assert len(rows) == 2 and sum(r["n"] for r in rows) == len(data)
    # checkpoint round trip
    cfg2, state, meta = load_artifact(tmp_path / "model", "dynamics", DynamicsConfig)
    assert cfg2 == cfg and meta["extra"]["step"] == 300
    clone = LatentDynamicsModel(cfg2)
    clone.load_state_dict(state)
    b = data.batch(torch.arange(5))
    assert torch.equal(clone(b["tokens"], b["proprio"], b["actions"]), model(b["tokens"], b["proprio"], b["actions"]))


def test_a_narrow_decoder_runs_the_guidance_call_at_its_width_and_leaves_the_encoder_alone():
    wide = LatentDynamicsModel(DynamicsConfig(**SMALL))
    narrow = LatentDynamicsModel(DynamicsConfig(decoder_d_model=8, **SMALL))
    assert wide.config.decoder_width == 32 and narrow.config.decoder_width == 8
    assert [p.shape for p in narrow.blocks.parameters()] == [p.shape for p in wide.blocks.parameters()]
    ctx = narrow.encode_context(torch.randn(2, 4, 3), torch.randn(2, 2))
    assert ctx.hidden.shape == (2, 4, 8)  # projected once per observation, not per call
    assert sum(p.numel() for p in narrow.decoder.parameters()) < sum(p.numel() for p in wide.decoder.parameters()) / 8
    # the full width adds no projection: models saved before the knob existed load unchanged
    same = LatentDynamicsModel(DynamicsConfig(decoder_d_model=32, **SMALL))
    assert set(same.state_dict()) == set(wide.state_dict()) and "decoder_in.weight" in narrow.state_dict()
    with pytest.raises(ValueError, match="'cached' architecture only"):
        DynamicsConfig(architecture="full", decoder_d_model=8, **SMALL)
    with pytest.raises(ValueError, match="divisible by num_heads"):
        DynamicsConfig(decoder_d_model=7, **SMALL)


def test_sensitivity_flags_a_model_that_ignores_actions():
    data = synthetic_data()
    model = LatentDynamicsModel(DynamicsConfig(architecture="full", **SMALL)).eval()
    with torch.no_grad():
        for p in model.action_in.parameters():
            p.zero_()
        model.token_out.weight.normal_()
    assert action_sensitivity(model, data)["ratio"] == pytest.approx(1.0, abs=1e-4)


def test_resume_continues_to_the_same_total(tmp_path):
    data = synthetic_data(64)
    cfg = DynamicsConfig(**SMALL)
    tc = TrainConfig(steps=20, batch_size=8, checkpoint_every=10, log_every=5)
    train_dynamics(cfg, data, scheduler(), tc, tmp_path / "a", progress=False)
    full = load_artifact(tmp_path / "a" / "model", "dynamics", DynamicsConfig)[1]
    # an interrupted run: train 10 steps, then a new call resumes to 20 with identical result
    import dataclasses

    train_dynamics(cfg, data, scheduler(), dataclasses.replace(tc, steps=10), tmp_path / "b", progress=False)
    from dynaguide.train_state import STATE_FILE, load_train_state, save_train_state

    state = load_train_state(tmp_path / "b" / STATE_FILE)
    state.config["steps"] = 20  # as if a 20-step run had been killed after its step-10 checkpoint
    save_train_state(tmp_path / "b" / STATE_FILE, state)
    train_dynamics(cfg, data, scheduler(), tc, tmp_path / "b", progress=False)
    resumed = load_artifact(tmp_path / "b" / "model", "dynamics", DynamicsConfig)[1]
    for k in full:
        assert torch.allclose(full[k], resumed[k], atol=1e-6), k


def test_noise_levels_follow_a_clipped_geometric():
    k = sample_noise_levels(100000, torch.Generator().manual_seed(0))
    assert k.min() >= 0 and k.max() <= 99
    assert abs(k.float().mean().item() - 19.0) < 1.0  # mean (1−p)/p minus the small clip at 99
    a = torch.zeros(1000, 4, 2)
    noisy = noise_augment(a, scheduler(), torch.Generator().manual_seed(0), fraction=0.5)
    changed = (noisy.flatten(1).abs().sum(1) > 0).float().mean().item()
    assert 0.4 < changed < 0.6


def test_bad_inputs_name_the_problem(tmp_path):
    model = LatentDynamicsModel(DynamicsConfig(**SMALL))
    with pytest.raises(ValueError, match="observation tokens"):
        model.encode_context(torch.randn(2, 5, 3), torch.randn(2, 2))
    ctx = model.encode_context(torch.randn(2, 4, 3), torch.randn(2, 2))
    with pytest.raises(ValueError, match="action dimension"):
        model.predict(ctx, torch.randn(2, 4, 7))
    with pytest.raises(ValueError, match="proprio"):
        model.encode_context(torch.randn(2, 4, 3), None)
    data = synthetic_data(16)
    with pytest.raises(ValueError, match="do not match"):
        train_dynamics(DynamicsConfig(**{**SMALL, "action_dim": 3}), data, scheduler(), TrainConfig(steps=1), tmp_path)
    with pytest.raises(FileNotFoundError, match="No artifact"):
        load_artifact(tmp_path / "missing", "dynamics", DynamicsConfig)


def test_encoded_dynamics_saves_loads_and_checks_the_encoder(tmp_path):
    from dynaguide.dynamics import EncodedDynamics, load_dynamics
    from dynaguide.encoders.identity import IdentityEncoder

    cfg = DynamicsConfig(
        num_tokens=1,
        token_dim=5,
        proprio_dim=0,
        action_dim=2,
        horizon=4,
        d_model=16,
        num_heads=2,
        num_layers=1,
        num_decoder_layers=1,
        residual=False,
    )
    model = EncodedDynamics(IdentityEncoder(5), LatentDynamicsModel(cfg))
    model.save(tmp_path / "dyn")
    loaded = load_dynamics(tmp_path / "dyn")
    state, actions = torch.randn(3, 5), torch.randn(3, 4, 2)
    assert torch.equal(
        loaded.predict(loaded.encode_context(state), actions), model.predict(model.encode_context(state), actions)
    )
    assert loaded.embed_goals(state).shape == (3, 1, 5)
    with pytest.raises(ValueError, match="trained with"):
        EncodedDynamics(IdentityEncoder(4), LatentDynamicsModel(cfg))


def test_cross_attention_equals_torch_multihead_attention_with_the_same_weights():
    from dynaguide.dynamics.modeling_dynamics import CrossAttention

    torch.manual_seed(0)
    ours = CrossAttention(16, 4).eval()
    ref = torch.nn.MultiheadAttention(16, 4, batch_first=True).eval()
    ref.load_state_dict(ours.state_dict())  # same parameter names and shapes
    q, kv = torch.randn(3, 7, 16), torch.randn(3, 5, 16)
    assert torch.allclose(ours(ours.project_queries(q), kv), ref(q, kv, kv, need_weights=False)[0], atol=1e-5)


def test_the_cached_context_projects_the_first_queries_once_and_drops_the_proprio_row_exactly():
    import dataclasses

    torch.manual_seed(0)
    model = LatentDynamicsModel(DynamicsConfig(residual=False, **{**SMALL, "num_decoder_layers": 2})).eval()
    tokens, proprio, actions = torch.randn(3, 4, 3), torch.randn(3, 2), torch.randn(3, 4, 2)
    ctx = model.encode_context(tokens, proprio)
    assert ctx.hidden.shape == (3, 4, 32) and ctx.queries.shape == (3, 2, 4, 16)
    # the same prediction when every block projects its own queries
    per_call = model.predict(dataclasses.replace(ctx, queries=None), actions)
    assert torch.allclose(model.predict(ctx, actions), per_call, atol=1e-6)
    # and when the proprio token stays a query row to the end (it never reaches the image tokens' output)
    h = model.blocks(torch.cat([model.token_in(tokens), model.proprio_in(proprio)[:, None]], 1) + model.obs_pos)
    a = model.action_in(actions) + model.action_pos
    for block in model.decoder:
        h = block(h, a)
    reference = model.token_out(model.norm_out(h[:, :4]))
    assert torch.allclose(model.predict(ctx, actions), reference, atol=1e-6)
