"""Does executing more of each chunk stop the toy's base policy from stalling? One process, validation scenes.

    python scripts/touchcubes/execution_length.py > results/touchcubes_ceiling/execution_length.txt

The shipped base policy (horizon 16; it executes 8 actions per chunk) on the 200 validation scenes
(200000+) at the validated 160-step horizon, executing 8, 12 or 15 actions per chunk (15: the whole
window after the observation step), compacted rollouts. Prints the first-touch distribution of each.
"""

import torch

from dynaguide.envs.touchcubes import BEHAVIOURS, TouchCubesConfig, TouchCubesVecEnv
from dynaguide.eval import rollout, summarize
from dynaguide.experiments.touchcubes.runs import ToyModels, ToyRun, make_runner
from dynaguide.experiments.touchcubes.validation import VALIDATION_SEEDS

torch.set_num_threads(1)
models = ToyModels.load("src/dynaguide/assets/touchcubes")
n, max_steps = 200, 160
seeds = list(range(VALIDATION_SEEDS, VALIDATION_SEEDS + n))
print(f"# base policy, {n} validation scenes, {max_steps} steps; first touches per executed-actions setting")
for executed in (8, 12, 15):
    runner = make_runner(models, ToyRun("base", "base"))
    runner.n_action_steps = executed
    result = rollout(
        TouchCubesVecEnv(100, TouchCubesConfig(max_steps=max_steps)), runner, seeds, progress=False, compact=True
    )
    shares = summarize([result.labels], BEHAVIOURS)[0]
    print(f"executed {executed:2d}: " + ", ".join(f"{k} {v:.3f}" for k, v in shares.items()), flush=True)
