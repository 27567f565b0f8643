"""Where a guided Exp 2 cell's time goes, and what two cheap speed-ups of the UNet would save.

    MUJOCO_GL=egl python scripts/playtable/guided_cell_profile.py runs/playtable > results/bench/guided_cell_profile.txt

One thread. DynaGuide at the validated settings toward lift_blue on 25 evaluation resets (100000+), compacted,
under cProfile: the seconds in the UNet (denoiser), in the guide's dynamics forward and backward, and in the
envs. Then the UNet alone at batch 25: eager, under ``torch.compile``, and the cost of its FiLM and step
embedding (what caching them across the M repeats of one level could save), as medians of calls timed
round-robin (``bench.interleaved_medians``), so a passing load moves every variant alike.
"""

import cProfile
import pstats
import sys
import time

import torch

from dynaguide.bench import interleaved_medians
from dynaguide.envs.playtable.vec_env import PlayTableVecEnv
from dynaguide.eval import rollout
from dynaguide.experiments.playtable.commands import SHIPPED, read_settings
from dynaguide.experiments.playtable.pipeline import PlayTableModels
from dynaguide.experiments.playtable.runs import PlayTableRun, env_config, make_runner

RESETS, TARGET = 25, "lift_blue"


def cumulative(stats: pstats.Stats, file_part: str, function: str) -> float:
    return sum(v[3] for (f, _, name), v in stats.stats.items() if file_part in f and name == function)


@torch.no_grad()
def unet_costs(policy) -> None:
    unet = policy.unet.eval()
    c = policy.config
    cond_dim = unet.down[0][0].film[1].in_features
    x, t = torch.randn(RESETS, c.horizon, c.action_dim), torch.full((RESETS,), 50, dtype=torch.long)
    g = torch.randn(RESETS, cond_dim - unet.step_embed[1].in_features)
    films = [m.film for m in unet.modules() if hasattr(m, "film")]
    cond = torch.randn(RESETS, cond_dim)
    compiled_unet = torch.compile(unet)  # compiled in the timer's warm-up call
    ms = {
        name: 1000 * seconds
        for name, seconds in interleaved_medians(
            {
                "eager": lambda: unet(x, t, g),
                "compiled": lambda: compiled_unet(x, t, g),
                "film": lambda: ([f(cond) for f in films], unet.step_embed(t)),
            },
            repeats=60,
        ).items()
    }
    eager, compiled, film = ms["eager"], ms["compiled"], ms["film"]
    print(f"UNet at batch {RESETS}: eager {eager:.1f} ms, torch.compile {compiled:.1f} ms ({compiled / eager:.2f}x)")
    print(f"its FiLM and step embedding: {film:.1f} ms a call ({film / eager:.1%} of the eager call)")


def main(root: str) -> None:
    torch.set_num_threads(1)
    models = PlayTableModels.load(root)
    run = PlayTableRun.validated(f"dynaguide-{TARGET}", "dynaguide", TARGET, read_settings(SHIPPED / "settings.json"))
    env = PlayTableVecEnv(RESETS, env_config(models.config))
    env.set_targets(run.reset_target)
    profile = cProfile.Profile()
    t0 = time.perf_counter()
    profile.enable()
    result = rollout(env, make_runner(models, run), list(range(100000, 100000 + RESETS)), progress=False, compact=True)
    profile.disable()
    wall = time.perf_counter() - t0
    env.close()
    stats = pstats.Stats(profile)
    parts = {
        "UNet (denoiser)": cumulative(stats, "policy/modeling_policy.py", "denoiser"),
        "guide: dynamics forward": cumulative(stats, "dynamics/modeling_dynamics.py", "predict"),
        "guide: dynamics backward": cumulative(stats, "torch/autograd/__init__.py", "grad"),
        "envs": result.env_s,
    }
    timings = result.timings()
    print(f"# python scripts/playtable/guided_cell_profile.py {root}; one thread, {RESETS} resets, {TARGET}")
    print(f"cell: {wall:.1f} s under cProfile, {timings['n_chunks']} chunk calls, {timings['env_steps']} env steps")
    for name, seconds in parts.items():
        print(f"{name}: {seconds:.1f} s ({seconds / wall:.1%})")
    unet_costs(models.policy)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "runs/playtable")
