"""Per-rollout cost of batched evaluation on the play table: one env at a time against 64 at once, in one process.

    python scripts/playtable/batch_cost.py runs/playtable > results/bench/batch_cost_playtable.txt
    python scripts/playtable/batch_cost.py runs/playtable --runs base --workers 1 2 > results/bench/env_workers_playtable.txt
    python scripts/playtable/batch_cost.py runs/playtable --runs base dynaguide dynaguide-narrow --workers 1 2

The trained stack at ROOT (seeded from the shipped assets); door_left's evaluation resets (100000+), the base
policy and DynaGuide at the validated settings, compacted rollouts. Batch 1 rolls out SINGLE resets one
after another, batch 64 rolls out 64 resets together — with the envs stepped in this process (workers 1)
or in worker processes (``PlayTableProcessVecEnv``). Each line is the wall time per rollout and its ratio
to batch 1 (the issue's aim: 64 envs ≤ 1/10 of batch 1). Then the figures as JSON.
"""

import argparse
import dataclasses
import json
import os
import time

import torch

from dynaguide.envs.playtable.process_vec_env import PlayTableProcessVecEnv
from dynaguide.envs.playtable.vec_env import PlayTableVecEnv
from dynaguide.eval import rollout
from dynaguide.experiments.playtable.commands import SHIPPED, read_settings
from dynaguide.experiments.playtable.pipeline import PlayTableModels
from dynaguide.experiments.playtable.runs import PlayTableRun, env_config, make_runner

SINGLE, BATCH = 4, 64


def cell(models, run, batch, workers, groups):
    scene = env_config(models.config)
    env = PlayTableVecEnv(batch, scene) if workers == 1 else PlayTableProcessVecEnv(batch, scene, workers=workers)
    env.set_targets(run.reset_target)
    t0, successes, steps, policy_s, env_s = time.perf_counter(), 0, 0, 0.0, 0.0
    for group in groups:
        r = rollout(env, make_runner(models, run), group, progress=False, compact=True)
        successes += round(r.fractions().get("door_left", 0.0) * len(group))
        steps += r.timings()["env_steps"]
        policy_s, env_s = policy_s + r.policy_s, env_s + r.env_s
    wall = time.perf_counter() - t0
    env.close()
    n = sum(len(g) for g in groups)
    # per env step too: the resets of batch 1 and batch 64 run for different lengths; stepping the envs is
    # linear in their number in one process, so its share at batch 1 bounds what batching can save there
    return {
        "rollouts": n,
        "wall_s_per_rollout": wall / n,
        "success": successes / n,
        "env_steps_per_rollout": steps / n,
        "ms_per_env_step": 1000 * wall / steps,
        "policy_ms_per_env_step": 1000 * policy_s / steps,
        "env_ms_per_env_step": 1000 * env_s / steps,
    }


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("root")
    parser.add_argument(
        "--runs", nargs="+", default=["base", "dynaguide"], choices=["base", "dynaguide", "dynaguide-narrow"]
    )
    parser.add_argument(
        "--workers", nargs="+", type=int, default=[1], help="env worker processes at batch 64 (1: in process)"
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    models = PlayTableModels.load(args.root)
    settings = read_settings(SHIPPED / "settings.json")
    runs = {
        "base": PlayTableRun("base-door_left", reset_target="door_left"),
        "dynaguide": PlayTableRun.validated("dynaguide-door_left", "dynaguide", "door_left", settings),
    }
    # the same steering through the narrow-decoder dynamics model (`playtable-train --stages dynamics_narrow`)
    runs["dynaguide-narrow"] = dataclasses.replace(
        runs["dynaguide"], name="dynaguide-narrow-door_left", dynamics="dynamics_narrow"
    )
    print(f"# load average at start (1, 5, 15 min): {os.getloadavg()}, cores: {os.cpu_count()}", flush=True)
    out = {}
    for key in args.runs:
        run = runs[key]
        single = cell(models, run, 1, 1, [[100000 + i] for i in range(SINGLE)])
        print(run.name, "batch 1", single, flush=True)
        out[run.name] = {"batch_1": single}
        for workers in args.workers:
            batched = cell(models, run, BATCH, workers, [list(range(100000, 100000 + BATCH))])
            ratio = batched["wall_s_per_rollout"] / single["wall_s_per_rollout"]
            step_ratio = batched["ms_per_env_step"] / single["ms_per_env_step"]
            out[run.name][f"batch_{BATCH}_workers_{workers}"] = {
                **batched,
                "ratio_to_batch_1": ratio,
                "step_ratio_to_batch_1": step_ratio,
            }
            print(run.name, f"batch {BATCH}, {workers} env process(es)", batched, flush=True)
            print(
                f"{run.name}: per-rollout cost at {BATCH} envs ({workers} env process(es)) / at 1 env = {ratio:.3f} "
                f"(aim ≤ 0.1); per env step {step_ratio:.3f}; the envs' share of batch 1's step "
                f"{single['env_ms_per_env_step'] / single['ms_per_env_step']:.3f}",
                flush=True,
            )
    print(f"# load average at end (1, 5, 15 min): {os.getloadavg()}")
    print(json.dumps(out, indent=1))


if __name__ == "__main__":  # the env worker processes are spawned: they import this file and must not rerun it
    main()
