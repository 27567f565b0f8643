"""`dynaguide bench`: the cost of steering, as ratios to the base policy's chunk, measured in one run.

Builds the reference networks at their default sizes (random weights: cost does not depend on them):
the reference policy (64 px image + proprio, UNet 64/128/256), the default frozen encoder (the
convolutional autoencoder, 8×8×8 latent) and a dynamics model of each architecture. For every batch
size it times, per 16-action chunk with K = 10 DDIM steps:

    base          the policy's own sampling (no guide)
    floor M=1/4   the guided sampler with a guide that costs nothing (returns ∇d = 0): the M·K denoiser
                  calls Algorithm 1 cannot avoid, so "guided / floor" is what the dynamics model adds
    guided M=1/4  DynaGuide with the observation context computed once per chunk (our design)
    uncached M=4  the same, re-encoding the image and the context at every guidance call (the authors')

Beside the times it counts arithmetic (``torch.utils.flop_counter``): the base chunk's FLOPs and one
gradient call's (the dynamics model forward and backward to the actions). ``arithmetic M=m`` =
m·(1 + K·FLOPs(gradient call) / FLOPs(base chunk)) is the ratio the guided chunk would have if both
networks ran at the same FLOP rate — a target below it needs a cheaper dynamics model, not a faster loop.

Timings are medians over repeats, taken round-robin (one call of every variant per round), so a
load that comes and goes moves all of them alike; only ratios measured in the same run are comparable.
"""

from __future__ import annotations

import os
import statistics
import time

import torch

from .dynamics.configuration_dynamics import DynamicsConfig
from .dynamics.encoded import EncodedDynamics
from .dynamics.modeling_dynamics import LatentDynamicsModel
from .guidance import DynaGuide, GoalSet, GuidanceConfig, ObjectiveGuide, SamplerConfig
from .policy import ReferencePolicy, PolicyConfig


def interleaved_medians(fns: dict, repeats: int, device: torch.device = torch.device("cpu")) -> dict:
    """Median seconds of each function, timed round-robin (one call of each per round): a load that
    comes and goes during the run then moves every variant alike, and the ratios stay comparable.
    On a GPU each call is timed to its last kernel (synchronised)."""
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    for fn in fns.values():
        fn()  # warm-up
    sync()
    times: dict = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            sync()
            times[name].append(time.perf_counter() - t0)
    return {name: statistics.median(ts) for name, ts in times.items()}


def check_device(device: str) -> torch.device:
    """``device`` as a torch device, refused with the fix when this machine has no such accelerator."""
    try:
        d = torch.device(device)
    except RuntimeError as error:
        raise ValueError(
            f"--device {device!r} is not a torch device ({error}); use cpu, cuda, cuda:1 or mps."
        ) from None
    if d.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device {device}: this torch build sees no CUDA GPU; use --device cpu.")
    if d.type == "mps" and not torch.backends.mps.is_available():
        raise ValueError(f"--device {device}: MPS is not available here; use --device cpu.")
    return d


def device_name(device: torch.device) -> str:
    """The device in words, for the results: the GPU's name, or the CPU's core count."""
    if device.type == "cuda":
        return f"{torch.cuda.get_device_name(device)} ({device})"
    return f"{device.type}, {os.cpu_count()} cores"


def _flops(fn) -> int:
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        fn()
    return counter.get_total_flops()


def _gradient_call_flops(dynaguide: DynaGuide, obs: dict, noise: torch.Tensor) -> int:
    """FLOPs of one guidance call: h(context, a) and Eq. 2 forward, and the backward to the actions."""
    context, goals = dynaguide.context(obs), dynaguide.goal_set(obs)
    actions = noise.detach().clone().requires_grad_(True)

    def call():  # .backward(), not autograd.grad: the FLOP counter cannot follow the latter
        with torch.enable_grad():
            goals.score(dynaguide.dynamics.predict(context, actions)).sum().backward()

    return _flops(call)


class FreeGuide:
    """A guide that costs nothing: ∇d = 0 at scale 1 (the sampler still runs every guided step)."""

    scale = 1.0

    def __call__(self, x_t: torch.Tensor, t: int) -> torch.Tensor:
        return torch.zeros_like(x_t)


# the cost targets of the cached design (ratios to the base chunk; see the module docstring)
TARGETS = {"guided_m1_cached_b1": 1.2, "guided_m4_cached_b1": 4.3, "guided_m4_cached_b32": 4.15}  # key -> at most
# The dynamics models timed: the default cached design (1 decoder block, MLP 2×), the paper's full one, the
# decoder the toy's and the play table's models are trained with (2 blocks, MLP 4×), that decoder 32 wide
# instead of 128 (the play table's ``dynamics_narrow``, trained and validated too), and the default decoder
# 32 wide (``dynamics_light``: fewer operations per call, which is what batch 1 pays for).
ARCHS = {
    "cached": {},
    "full": {"architecture": "full"},
    "trained": {"num_decoder_layers": 2, "decoder_mlp_ratio": 4},
    "narrow": {"decoder_d_model": 32, "num_decoder_layers": 2, "decoder_mlp_ratio": 4},
    "light": {"decoder_d_model": 32},  # the default decoder (1 block, MLP 2x) 32 wide: the play table's dynamics_light
}
ARCH_LABELS = {
    "cached": "cached",
    "full": "full",
    "trained": "cached, as trained (2 blocks)",
    "narrow": "cached, decoder 32 wide",
    "light": "cached, 1 block 32 wide",
}
COMPILED = {"cached": "compiled", "light": "light_compiled"}  # design -> its key when compiled
# a result's variant key -> (its label in the target lines, the design whose arithmetic it does)
VARIANTS = {
    "cached": ("cached", "cached"),
    "compiled": ("compiled", "cached"),
    **{arch: (f"{ARCH_LABELS[arch]},", arch) for arch in ("narrow", "light")},
    "light_compiled": (f"{ARCH_LABELS['light']}, compiled,", "light"),
}


def run_bench(
    batch_sizes=(1, 32),
    repeats: int = 5,
    encoder_name: str = "autoencoder",
    seed: int = 0,
    device: str = "cpu",
    compiled: bool = False,
) -> dict:
    """Observations start on the host (uint8 frames, as an env gives them); models and noise live on
    ``device``. ``compiled``: also the default and light designs with ``GuidanceConfig(compile=True)``."""
    from .encoders import build_encoder

    device = check_device(device)
    torch.manual_seed(seed)
    policy = ReferencePolicy(PolicyConfig(lowdim_keys=("agent_pos",), lowdim_dims=(2,))).eval().to(device)
    if encoder_name == "dino":  # ViT-S/14 shape (random weights; cost does not depend on them), 8×8 pooled grid
        vit_s = dict(
            hidden_size=384, num_hidden_layers=12, num_attention_heads=6, intermediate_size=1536, patch_size=14
        )
        encoder = build_encoder("dino", config=vit_s, pool=2)
    else:
        encoder = build_encoder(encoder_name)
    encoder = encoder.to(device)
    n, d = encoder.latent_shape
    c = policy.config
    results: dict = {
        "device": device_name(device),
        "encoder": encoder_name,
        "latent_shape": [n, d],
        "threads": torch.get_num_threads(),
        "num_inference_steps": c.num_inference_steps,
        "policy_params_M": sum(p.numel() for p in policy.parameters()) / 1e6,
    }
    shape = dict(num_tokens=n, token_dim=d, proprio_dim=2, action_dim=c.action_dim, horizon=c.horizon)
    dynamics = {
        arch: LatentDynamicsModel(DynamicsConfig(**shape, **knobs)).eval().requires_grad_(False).to(device)
        for arch, knobs in ARCHS.items()
    }
    for arch, dyn in dynamics.items():
        results[f"dynamics_{arch}_params_M"] = sum(p.numel() for p in dyn.parameters()) / 1e6
    for b in batch_sizes:
        g = torch.Generator().manual_seed(seed)
        image = torch.randint(0, 256, (b, c.n_obs_steps, c.image_size, c.image_size, 3), dtype=torch.uint8, generator=g)
        obs = {"image": image, "agent_pos": torch.zeros(b, c.n_obs_steps, 2)}
        goals = GoalSet(torch.randn(20, n, d, generator=g), sigma=float((n * d) ** 0.5)).to(device)
        noise = torch.randn(b, c.horizon, c.action_dim, generator=g).to(device)

        def floor(m):
            sampler = SamplerConfig(c.num_inference_steps, m)
            return lambda: policy.sample(obs, FreeGuide(), sampler, noise=noise)

        def guided(dyn, m, cached=True, compiled=False):
            config = GuidanceConfig(scale=1.0, repeats=m, compile=compiled)
            dynaguide = DynaGuide(EncodedDynamics(encoder, dyn), goals, config)
            sampler = dynaguide.sampler_config(c.num_inference_steps)

            def run():
                if cached:  # ours: φ(o_t) and h's context once per chunk
                    guide = dynaguide(obs)
                else:  # the authors': encoder + context inside every gradient call
                    last, proprio = obs["image"][:, -1], obs["agent_pos"][:, -1].to(device)

                    def objective(a):
                        return goals.score(dyn.predict(dyn.encode_context(encoder(last), proprio), a))

                    guide = ObjectiveGuide(objective, 1.0)
                policy.sample(obs, guide, sampler, noise=noise)

            return run

        fns = {"base": lambda: policy.sample(obs, noise=noise), "floor_m1": floor(1), "floor_m4": floor(4)}
        for arch, dyn in dynamics.items():
            fns[f"guided_m1_{arch}"] = guided(dyn, 1)
            fns[f"guided_m4_{arch}"] = guided(dyn, 4)
            fns[f"uncached_m4_{arch}"] = guided(dyn, 4, cached=False)
        if compiled:  # GuidanceConfig(compile=True), compiled in the warm-up: the default and light designs
            for arch, key in COMPILED.items():
                fns[f"guided_m1_{key}"] = guided(dynamics[arch], 1, compiled=True)
                fns[f"guided_m4_{key}"] = guided(dynamics[arch], 4, compiled=True)
        base_flops = results[f"flops_base_b{b}"] = _flops(lambda: policy.sample(obs, noise=noise))
        for arch, dyn in dynamics.items():
            dynaguide = DynaGuide(EncodedDynamics(encoder, dyn), goals)
            grad_flops = results[f"flops_gradient_call_{arch}_b{b}"] = _gradient_call_flops(dynaguide, obs, noise)
            for m in (1, 4):
                arithmetic = m * (1 + c.num_inference_steps * grad_flops / base_flops)
                results[f"arithmetic_m{m}_{arch}_b{b}_ratio"] = arithmetic
        medians = interleaved_medians(fns, repeats, device)
        base_s = results[f"base_b{b}"] = medians.pop("base")
        for name, seconds in medians.items():
            results[f"{name}_b{b}"] = seconds
            results[f"{name}_b{b}_ratio"] = seconds / base_s
    b = batch_sizes[0]
    results["caching_speedup_m4"] = results[f"uncached_m4_cached_b{b}"] / results[f"guided_m4_cached_b{b}"]
    return results


BENCH_METHODS = ("base", "dynaguide", "rank", "rank16", "itps", "gc", "cfg")


def bench_methods(
    methods=BENCH_METHODS, batch_sizes=(1, 32), repeats: int = 5, seed: int = 0, device: str = "cpu"
) -> dict:
    """Every method's chunk through its ChunkPolicy (``dynaguide.baselines``), as a ratio to the base chunk.

    The same reference networks as ``run_bench`` (random weights); the goal-conditioned policy is the
    reference policy with a goal appended (goal = the flattened encoder latent). DynaGuide and itps
    at M = 4; rank N = 4 (DynaGuide's denoiser budget) and N = 16; cfg with two positive goals
    (three branches: ∅ and both goals); gc one goal per rollout.
    """
    import numpy as np

    from .baselines import PositionConfig, build_method, goal_conditioned_config
    from .encoders import build_encoder

    unknown = sorted(set(methods) - set(BENCH_METHODS))
    if unknown:
        raise ValueError(f"unknown bench methods {unknown}; choose from {list(BENCH_METHODS)}.")
    device = check_device(device)
    torch.manual_seed(seed)
    base_config = PolicyConfig(lowdim_keys=("agent_pos",), lowdim_dims=(2,))
    policy = ReferencePolicy(base_config).eval().to(device)
    encoder = build_encoder("autoencoder").to(device)
    n, d = encoder.latent_shape
    gc_policy = ReferencePolicy(goal_conditioned_config(base_config, n * d)).eval().to(device)
    c = policy.config
    dyn = (
        LatentDynamicsModel(
            DynamicsConfig(
                architecture="cached",
                num_tokens=n,
                token_dim=d,
                proprio_dim=2,
                action_dim=c.action_dim,
                horizon=c.horizon,
            )
        )
        .eval()
        .requires_grad_(False)
        .to(device)
    )
    model = EncodedDynamics(encoder, dyn)
    g = torch.Generator().manual_seed(seed)
    goals = GoalSet(torch.randn(20, n, d, generator=g), sigma=float((n * d) ** 0.5)).to(device)
    goal_features = GoalSet(torch.randn(2, n * d, generator=g))
    sampler4 = SamplerConfig(c.num_inference_steps, 4)
    builders = {
        "base": lambda: build_method("base", policy=policy),
        "dynaguide": lambda: build_method(
            "dynaguide", policy=policy, dynaguide=DynaGuide(model, goals, GuidanceConfig(scale=1.0, repeats=4))
        ),
        "rank": lambda: build_method("rank", policy=policy, dynamics=model, goals=goals, num_samples=4),
        "rank16": lambda: build_method("rank", policy=policy, dynamics=model, goals=goals, num_samples=16),
        "itps": lambda: build_method(
            "itps",
            policy=policy,
            start_fn=lambda o: o["agent_pos"][:, -1],
            target_fn=lambda o: np.zeros_like(o["agent_pos"][:, -1]),
            position=PositionConfig.touchcubes(0.85),
            scale=1.0,
            sampler_config=sampler4,
        ),
        "gc": lambda: build_method("gc", policy=gc_policy, goals=GoalSet(goal_features.positives[:1])),
        "cfg": lambda: build_method("cfg", policy=gc_policy, goals=goal_features, scale=2.0),
    }
    results: dict = {"device": device_name(device), "threads": torch.get_num_threads(), "methods": list(methods)}
    rng = np.random.default_rng(seed)
    for b in batch_sizes:
        obs = {
            "image": rng.integers(0, 256, (b, c.n_obs_steps, c.image_size, c.image_size, 3), dtype=np.uint8),
            "agent_pos": rng.random((b, c.n_obs_steps, 2), dtype=np.float32),
        }
        fns = {}
        for name in ("base", *[m for m in methods if m != "base"]):
            runner = builders[name]()
            runner.reset(b)
            fns[name] = lambda runner=runner: runner.predict_chunk(obs)
        for name, seconds in interleaved_medians(fns, repeats, device).items():
            results[f"{name}_b{b}"] = seconds
        for name in fns:
            results[f"{name}_b{b}_ratio"] = results[f"{name}_b{b}"] / results[f"base_b{b}"]
    return results


def format_methods(r: dict, batch_sizes) -> str:
    lines = [
        f"{r['device']}; torch threads {r['threads']}; chunk time per method, ratio to the base chunk in the same run",
        "",
        "| method | " + " | ".join(f"batch {b}" for b in batch_sizes) + " |",
        "|---|" + "---|" * len(batch_sizes),
    ]
    for m in ("base", *[m for m in r["methods"] if m != "base"]):
        lines.append(
            f"| {m} | "
            + " | ".join(f"{r[f'{m}_b{b}'] * 1e3:.0f} ms ({r[f'{m}_b{b}_ratio']:.2f}×)" for b in batch_sizes)
            + " |"
        )
    return "\n".join(lines)


def format_table(r: dict, batch_sizes) -> str:
    lines = [
        f"{r['device']}; encoder {r['encoder']} latent {tuple(r['latent_shape'])}, torch threads {r['threads']}, "
        f"policy {r['policy_params_M']:.2f} M params",
        "",
        "| batch | base chunk | dynamics arch | floor M=1 | guided M=1 | floor M=4 | guided M=4 | uncached M=4 (authors') |",
        "|---|---|---|---|---|---|---|---|",
    ]
    cell = lambda key: f"{r[key] * 1e3:.0f} ms ({r[f'{key}_ratio']:.2f}×)"
    for b in batch_sizes:
        for arch, label in ARCH_LABELS.items():
            k = f"{arch}_b{b}"
            if f"guided_m1_{k}" not in r:  # a result written before that design was timed
                continue
            cells = [cell(f"floor_m1_b{b}"), cell(f"guided_m1_{k}"), cell(f"floor_m4_b{b}")]
            cells += [cell(f"guided_m4_{k}"), cell(f"uncached_m4_{k}")]
            lines.append(f"| {b} | {r[f'base_b{b}'] * 1e3:.0f} ms | {label} | " + " | ".join(cells) + " |")
    for b in batch_sizes:
        for arch, key in COMPILED.items():
            if f"guided_m4_{key}_b{b}" in r:
                lines.append(
                    f"| {b} | {r[f'base_b{b}'] * 1e3:.0f} ms | {ARCH_LABELS[arch]}, torch.compile | | "
                    f"{cell(f'guided_m1_{key}_b{b}')} | | {cell(f'guided_m4_{key}_b{b}')} | |"
                )
    lines.append("")
    for key, target in TARGETS.items():
        for variant, (label, design) in VARIANTS.items():
            name = key.replace("cached", variant)
            if f"{name}_ratio" not in r:
                continue
            b, m = name.rsplit("_b", 1)[1], name.split("_")[1]
            ratio, floor = r[f"{name}_ratio"], r[f"floor_{m}_b{b}_ratio"]
            arithmetic = r[f"arithmetic_{m}_{design}_b{b}_ratio"]
            lines.append(
                f"guided {m.upper().replace('M', 'M=')} {label} batch {b}: {ratio:.2f}× the base chunk "
                f"(target ≤ {target}×; floor {floor:.2f}×; arithmetic {arithmetic:.2f}×) "
                f"{'met' if ratio <= target else 'MISSED'}"
            )
    for b in batch_sizes:
        denoiser_call = r[f"flops_base_b{b}"] / r["num_inference_steps"]
        for arch in ARCHS:
            if arch == "full" or f"flops_gradient_call_{arch}_b{b}" not in r:  # full: no per-call decoder
                continue
            flops = r[f"flops_gradient_call_{arch}_b{b}"]
            lines.append(
                f"batch {b}: one gradient call of the {ARCH_LABELS[arch]} dynamics model does "
                f"{flops / denoiser_call:.3f}× a denoiser call's arithmetic ({flops / 1e6:.1f} MFLOP against "
                f"{denoiser_call / 1e6:.1f})"
            )
    return "\n".join(lines)


def cmd_bench(args) -> int:
    from .threads import set_threads

    set_threads(args.threads)
    if args.methods:
        r = bench_methods(tuple(args.methods), tuple(args.batch_sizes), args.repeats, device=args.device)
        print(format_methods(r, args.batch_sizes))
    else:
        r = run_bench(tuple(args.batch_sizes), args.repeats, args.encoder, device=args.device, compiled=args.compile)
        print(format_table(r, args.batch_sizes))
        print(f"caching speed-up at M=4 (batch {args.batch_sizes[0]}): {r['caching_speedup_m4']:.2f}× (target ≥ 2×)")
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
    p.add_argument("--device", default="cpu", help="where the models run: cpu, cuda, cuda:1 or mps")
    p.add_argument(
        "--compile",
        action="store_true",
        help="also time the default and light designs with GuidanceConfig(compile=True)",
    )
    p.add_argument("--json", help="also write the figures to this JSON file")
    p.add_argument(
        "--methods",
        nargs="+",
        choices=BENCH_METHODS,
        default=None,
        help="time these methods' chunks (baselines included) as ratios to the base chunk, instead",
    )
    p.set_defaults(func=cmd_bench)
