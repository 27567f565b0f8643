"""Compaction on the play table: the same cells rolled out on full batches and compacted, in one process.

    python scripts/playtable/compaction_bench.py runs/playtable 50 > results/bench/compaction_playtable.txt

The trained stack (seeded from the shipped assets) at ROOT; N evaluation resets (100000+) of door_left, the
base policy and DynaGuide at the validated settings; prints each cell's success and timings, then JSON.
"""

import json
import sys

import torch

from dynaguide.envs.playtable.vec_env import PlayTableVecEnv
from dynaguide.eval import rollout
from dynaguide.experiments.playtable.commands import SHIPPED, read_settings
from dynaguide.experiments.playtable.pipeline import PlayTableModels
from dynaguide.experiments.playtable.runs import PlayTableRun, env_config, make_runner

torch.set_num_threads(1)
models = PlayTableModels.load(sys.argv[1])
settings = read_settings(SHIPPED / "settings.json")
n = int(sys.argv[2])
seeds = list(range(100000, 100000 + n))
runs = [
    PlayTableRun("base-door_left", reset_target="door_left"),
    PlayTableRun.validated("dynaguide-door_left", "dynaguide", "door_left", settings),
]
out = {}
for run in runs:
    env = PlayTableVecEnv(n, env_config(models.config))
    env.set_targets(run.reset_target)
    for compact in (False, True):
        r = rollout(env, make_runner(models, run), seeds, progress=False, compact=compact)
        out[f"{run.name} compact={compact}"] = {"success": r.fractions().get("door_left"), **r.timings()}
        print(run.name, compact, out[f"{run.name} compact={compact}"], flush=True)
    env.close()
print(json.dumps(out, indent=1))
