"""Per-rollout cost of batched evaluation on the play table: one env at a time against 64 at once, in one process.

    python scripts/playtable/batch_cost.py runs/playtable > results/bench/batch_cost_playtable.txt

The trained stack at ROOT (seeded from the shipped assets); door_left's evaluation resets (100000+), the base
policy and DynaGuide at the validated settings, compacted rollouts. Batch 1 rolls out SINGLE resets one
after another, batch 64 rolls out 64 resets together; each line is the wall time per rollout and the
ratio of the two (the issue's aim: 64 envs ≤ 1/10 of batch 1). Then the figures as JSON.
"""

import json
import os
import sys
import time

import torch

from dynaguide.envs.playtable.vec_env import PlayTableVecEnv
from dynaguide.eval import rollout
from dynaguide.experiments.playtable.commands import SHIPPED, read_settings
from dynaguide.experiments.playtable.pipeline import PlayTableModels
from dynaguide.experiments.playtable.runs import PlayTableRun, env_config, make_runner

SINGLE, BATCH = 4, 64

torch.set_num_threads(1)
models = PlayTableModels.load(sys.argv[1])
settings = read_settings(SHIPPED / "settings.json")
runs = [
    PlayTableRun("base-door_left", reset_target="door_left"),
    PlayTableRun.validated("dynaguide-door_left", "dynaguide", "door_left", settings),
]
print(f"# load average at start (1, 5, 15 min): {os.getloadavg()}, cores: {os.cpu_count()}", flush=True)
out = {}
for run in runs:
    cells = {}
    for batch, seeds in ((1, [[100000 + i] for i in range(SINGLE)]), (BATCH, [list(range(100000, 100000 + BATCH))])):
        env = PlayTableVecEnv(batch, env_config(models.config))
        env.set_targets(run.reset_target)
        t0, successes, steps = time.perf_counter(), 0, 0
        for group in seeds:
            r = rollout(env, make_runner(models, run), group, progress=False, compact=True)
            successes += round(r.fractions().get("door_left", 0.0) * len(group))
            steps += r.timings()["env_steps"]
        wall = time.perf_counter() - t0
        rollouts = sum(len(g) for g in seeds)
        cells[batch] = {
            "rollouts": rollouts,
            "wall_s_per_rollout": wall / rollouts,
            "success": successes / rollouts,
            "env_steps_per_rollout": steps / rollouts,
        }
        env.close()
        print(run.name, f"batch {batch}", cells[batch], flush=True)
    ratio = cells[BATCH]["wall_s_per_rollout"] / cells[1]["wall_s_per_rollout"]
    out[run.name] = {**{f"batch_{b}": c for b, c in cells.items()}, "ratio_64_to_1": ratio}
    print(f"{run.name}: per-rollout cost at {BATCH} envs / at 1 env = {ratio:.3f} (aim ≤ 0.1)", flush=True)
print(f"# load average at end (1, 5, 15 min): {os.getloadavg()}")
print(json.dumps(out, indent=1))
