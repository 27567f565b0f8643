"""Does the base policy do nothing because it changes its mind between chunks?

Every replanning samples a fresh chunk from the multimodal policy: nothing ties it to the target the
previous chunk was heading for, so a policy that replans often can hop between targets and finish
none. Executing more of each 16-action chunk replans less often. This rolls out the shipped base
policy (unguided) on 200 unconstrained **validation** resets (7000000+; no evaluation reset) with
8 (the stack's setting), 14 (the paper's) and 16 executed actions per chunk, and prints each
first-behaviour distribution.

    python scripts/playtable/commitment.py [--root runs/playtable] [--rollouts 200] \\
        > results/playtable/analysis/commitment.txt
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    from dynaguide.baselines import build_method, run_sampler
    from dynaguide.envs.playtable.config import BEHAVIOURS
    from dynaguide.envs.playtable.vec_env import PlayTableVecEnv
    from dynaguide.eval import rollout
    from dynaguide.experiments.playtable.pipeline import PlayTableModels, env_config
    from dynaguide.experiments.playtable.runs import VALIDATION_SEEDS, PlayTableRun, obs_transform
    from dynaguide.threads import set_threads

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", default="runs/playtable")
    parser.add_argument("--rollouts", type=int, default=200)
    parser.add_argument("--num-envs", type=int, default=100)
    parser.add_argument("--executed", type=int, nargs="+", default=[8, 14, 16])
    args = parser.parse_args()
    set_threads(1)

    models = PlayTableModels.load(args.root)
    seeds = [VALIDATION_SEEDS + i for i in range(args.rollouts)]
    labels = [*BEHAVIOURS, "none", "invalid"]
    print(f"base policy of {args.root}, unguided; {args.rollouts} unconstrained validation resets {seeds[0]}+")
    print("| executed actions per chunk | " + " | ".join(labels) + " | wall s |")
    print("|--:|" + "--:|" * (len(labels) + 1))
    for executed in args.executed:
        runner = build_method(
            "base",
            policy=models.policy,
            sampler_config=run_sampler(PlayTableRun("base"), models.policy),
            obs_transform=obs_transform(models),
            n_action_steps=executed,
        )
        t0 = time.time()
        env = PlayTableVecEnv(min(args.num_envs, len(seeds)), env_config(models.config))
        try:  # rollout runs the seeds num_envs at a time
            found = list(rollout(env, runner, seeds, progress=False, compact=True).labels)
        finally:
            env.close()
        share = {b: np.mean([f == b for f in found]) for b in labels}
        cells = " | ".join(f"{share[b]:.2f}" for b in labels)
        print(f"| {executed} | {cells} | {time.time() - t0:.0f} |", flush=True)


if __name__ == "__main__":
    main()
