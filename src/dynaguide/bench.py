"""`dynaguide bench`: the cost of steering, as ratios to the base policy's chunk, measured in one run.

Builds the reference networks at their default sizes (random weights: cost does not depend on them):
the reference policy (64 px image + proprio, UNet 64/128/256), the default frozen encoder (the
convolutional autoencoder, 8×8×8 latent) and a dynamics model of each architecture. For every batch
size it times, per 16-action chunk with K = 10 DDIM steps:

    base          the policy's own sampling (no guide)
    guided M=1/4  DynaGuide with the observation context computed once per chunk (our design)
    uncached M=4  the same, re-encoding the image and the context at every guidance call (the authors')

Timings are medians over repeats, so a noisy machine moves them less; only ratios measured in the
same run are comparable.
"""

from __future__ import annotations

import statistics
import time

import torch

from .dynamics.configuration_dynamics import DynamicsConfig
from .dynamics.modeling_dynamics import LatentDynamicsModel
from .guidance import GoalSet, ObjectiveGuide, SamplerConfig, dynamics_objective
from .policy import DiffusionPolicy, PolicyConfig


def _median_time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def run_bench(batch_sizes=(1, 32), repeats: int = 5, encoder_name: str = "autoencoder", seed: int = 0) -> dict:
    from .encoders.base import build_encoder

    torch.manual_seed(seed)
    policy = DiffusionPolicy(PolicyConfig(lowdim_keys=("agent_pos",), lowdim_dims=(2,))).eval()
    if encoder_name == "dino":  # ViT-S/14 shape (random weights; cost does not depend on them), 8×8 pooled grid
        vit_s = dict(hidden_size=384, num_hidden_layers=12, num_attention_heads=6, intermediate_size=1536, patch_size=14)
        encoder = build_encoder("dino", config=vit_s, pool=2)
    else:
        encoder = build_encoder(encoder_name)
    n, d = encoder.latent_shape
    c = policy.config
    results: dict = {"encoder": encoder_name, "latent_shape": [n, d], "threads": torch.get_num_threads(),
                     "policy_params_M": sum(p.numel() for p in policy.parameters()) / 1e6}
    for arch in ("cached", "full"):
        dyn = LatentDynamicsModel(DynamicsConfig(architecture=arch, num_tokens=n, token_dim=d, proprio_dim=2,
                                                 action_dim=c.action_dim, horizon=c.horizon)).eval().requires_grad_(False)
        results[f"dynamics_{arch}_params_M"] = sum(p.numel() for p in dyn.parameters()) / 1e6
        for b in batch_sizes:
            g = torch.Generator().manual_seed(seed)
            image = torch.randint(0, 256, (b, c.n_obs_steps, c.image_size, c.image_size, 3), dtype=torch.uint8, generator=g)
            obs = {"image": image, "agent_pos": torch.zeros(b, c.n_obs_steps, 2)}
            goals = GoalSet(torch.randn(20, n, d, generator=g), sigma=float((n * d) ** 0.5))
            noise = torch.randn(b, c.horizon, c.action_dim, generator=g)

            def base():
                policy.sample(obs, noise=noise)

            def guided(m, cached=True):
                def run():
                    last = obs["image"][:, -1]
                    proprio = obs["agent_pos"][:, -1]
                    if cached:
                        with torch.no_grad():
                            ctx = dyn.encode_context(encoder(last), proprio)
                        objective = dynamics_objective(dyn, ctx, goals)
                    else:  # the authors': encoder + context inside every gradient call
                        def objective(a):
                            return goals.score(dyn.predict(dyn.encode_context(encoder(last), proprio), a))
                    policy.sample(obs, ObjectiveGuide(objective, 1.0), SamplerConfig(c.num_inference_steps, m), noise=noise)
                return run

            key = f"{arch}_b{b}"
            if f"base_b{b}" not in results:
                results[f"base_b{b}"] = _median_time(base, repeats)
            base_s = results[f"base_b{b}"]
            for name, fn in (("guided_m1", guided(1)), ("guided_m4", guided(4)), ("uncached_m4", guided(4, False))):
                s = _median_time(fn, repeats)
                results[f"{name}_{key}"] = s
                results[f"{name}_{key}_ratio"] = s / base_s
    results["base_chunk_s"] = results["base_b1"]
    for name in ("guided_m1", "guided_m4", "uncached_m4"):
        results[f"{name}_chunk_s"] = results[f"{name}_cached_b1"]
    results["caching_speedup_m4"] = results["uncached_m4_cached_b1"] / results["guided_m4_cached_b1"]
    return results


def format_table(r: dict, batch_sizes) -> str:
    lines = [f"encoder {r['encoder']} latent {tuple(r['latent_shape'])}, torch threads {r['threads']}, "
             f"policy {r['policy_params_M']:.2f} M params", "",
             "| batch | base chunk | dynamics arch | guided M=1 | guided M=4 | uncached M=4 (authors') |",
             "|---|---|---|---|---|---|"]
    for b in batch_sizes:
        for arch in ("cached", "full"):
            k = f"{arch}_b{b}"
            cells = [f"{r[f'{n}_{k}'] * 1e3:.0f} ms ({r[f'{n}_{k}_ratio']:.1f}×)" for n in ("guided_m1", "guided_m4", "uncached_m4")]
            lines.append(f"| {b} | {r[f'base_b{b}'] * 1e3:.0f} ms | {arch} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def cmd_bench(args) -> int:
    if args.threads:
        torch.set_num_threads(args.threads)
    r = run_bench(tuple(args.batch_sizes), args.repeats, args.encoder)
    print(format_table(r, args.batch_sizes))
    print(f"\nguided M=4 / base (cached, batch 1): {r['guided_m4_cached_b1_ratio']:.2f}× (target ≤ 5×); "
          f"caching speed-up at M=4: {r['caching_speedup_m4']:.2f}× (target ≥ 2×)")
    if args.json:
        from .atomic import atomic_write_json

        atomic_write_json(args.json, r)
    return 0


def add_commands(subparsers) -> None:
    from .argtypes import positive_int, threads

    p = subparsers.add_parser("bench", help="time DynaGuide chunks vs the base policy (ratios, one run)")
    p.add_argument("--batch-sizes", type=positive_int, nargs="+", default=[1, 32])
    p.add_argument("--repeats", type=positive_int, default=5)
    p.add_argument("--encoder", default="autoencoder", choices=["autoencoder", "dino"])
    p.add_argument("--threads", type=threads, default=0)
    p.add_argument("--json", help="also write the figures to this JSON file")
    p.set_defaults(func=cmd_bench)
