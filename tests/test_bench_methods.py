"""`dynaguide bench --methods`: every method's chunk through its ChunkPolicy, timed beside the base chunk."""

from dynaguide.bench import BENCH_METHODS, bench_methods, format_methods
from dynaguide.cli import main


def test_every_method_is_timed_as_a_ratio_to_the_base_chunk(capsys):
    r = bench_methods(BENCH_METHODS, batch_sizes=(2,), repeats=1)
    assert r["base_b2_ratio"] == 1.0
    for m in BENCH_METHODS:
        assert r[f"{m}_b2"] > 0 and r[f"{m}_b2_ratio"] > 0
    table = format_methods(r, (2,))
    assert all(f"| {m} |" in table for m in BENCH_METHODS)
    assert main(["bench", "--methods", "nope"]) == 2


def test_the_guided_table_sets_each_ratio_beside_its_floor_and_target():
    from dynaguide.bench import TARGETS, format_table

    r = {"device": "cpu, 2 cores", "encoder": "autoencoder", "latent_shape": [64, 8], "threads": 1}
    r.update(policy_params_M=6.6, base_b1=0.1, num_inference_steps=10)
    r.update(flops_base_b1=600e6, flops_gradient_call_cached_b1=24e6)
    r.update(arithmetic_m1_cached_b1_ratio=1.4, arithmetic_m4_cached_b1_ratio=5.6)
    variants = ("guided_m1_cached", "guided_m4_cached", "uncached_m4_cached", "guided_m1_full", "guided_m4_full")
    for name, ratio in {
        **dict.fromkeys(variants, 5.0),
        "uncached_m4_full": 9.0,
        "floor_m1": 1.01,
        "floor_m4": 3.6,
    }.items():
        r[f"{name}_b1"], r[f"{name}_b1_ratio"] = 0.1 * ratio, ratio
    r["guided_m1_cached_b1_ratio"], r["guided_m4_cached_b1_ratio"] = 1.1, 4.4
    lines = format_table(r, (1,)).splitlines()
    assert "guided M=1 cached batch 1: 1.10× the base chunk (target ≤ 1.2×; floor 1.01×; arithmetic 1.40×) met" in lines
    assert (
        "guided M=4 cached batch 1: 4.40× the base chunk (target ≤ 4.3×; floor 3.60×; arithmetic 5.60×) MISSED" in lines
    )
    assert (
        "batch 1: one gradient call of the cached dynamics model does 0.400× a denoiser call's arithmetic"
        in (lines[-1])
    )
    assert not any("32 wide" in line for line in lines)  # a result without the narrow design prints no row for it
    r.update(flops_gradient_call_narrow_b1=1.5e6, arithmetic_m1_narrow_b1_ratio=1.03, arithmetic_m4_narrow_b1_ratio=4.1)
    for name, ratio in {"guided_m1_narrow": 1.08, "guided_m4_narrow": 4.2, "uncached_m4_narrow": 6.0}.items():
        r[f"{name}_b1"], r[f"{name}_b1_ratio"] = 0.1 * ratio, ratio
    lines = format_table(r, (1,)).splitlines()
    assert any(line.startswith("| 1 | 100 ms | cached, decoder 32 wide | ") for line in lines)
    assert (
        "guided M=4 cached, decoder 32 wide, batch 1: 4.20× the base chunk (target ≤ 4.3×; floor 3.60×; "
        "arithmetic 4.10×) met" in lines
    )
    assert "dynamics model does 0.025× a denoiser call's arithmetic" in lines[-1]
    assert not any("batch 32" in line for line in lines)  # only the batch sizes that ran
    assert set(TARGETS) == {"guided_m1_cached_b1", "guided_m4_cached_b1", "guided_m4_cached_b32"}


def test_a_gradient_call_is_counted_as_the_dynamics_forward_and_its_backward():
    import torch

    from dynaguide.bench import _flops, _gradient_call_flops
    from dynaguide.dynamics import DynamicsConfig, EncodedDynamics, LatentDynamicsModel
    from dynaguide.guidance import DynaGuide, GoalSet

    class Tokens(torch.nn.Module):  # frames -> (B, 4, 8) tokens, no arithmetic
        latent_shape = (4, 8)

        def forward(self, frames):
            return torch.zeros(len(frames), 4, 8)

    dyn = LatentDynamicsModel(
        DynamicsConfig(num_tokens=4, token_dim=8, proprio_dim=2, action_dim=2, horizon=4, d_model=16)
    )
    dynaguide = DynaGuide(EncodedDynamics(Tokens(), dyn.eval().requires_grad_(False)), GoalSet(torch.randn(3, 4, 8)))
    obs = {"image": torch.zeros(2, 1, 8, 8, 3, dtype=torch.uint8), "agent_pos": torch.zeros(2, 1, 2)}
    actions = torch.randn(2, 4, 2)
    context = dynaguide.context(obs)
    forward = _flops(lambda: dynaguide.goal_set(obs).score(dyn.predict(context, actions)))
    assert forward > 0
    # the backward to the actions (no weight gradients) costs about as much again as the forward
    assert 1.5 * forward <= _gradient_call_flops(dynaguide, obs, actions) <= 3 * forward
