"""What a root's base policy does chunk by chunk on the first evaluation resets: the mean z action and
grip command of each executed window, the gripper's height after it, and whether a finger touches a block.

    python scripts/playtable/grasp_trace.py --root runs/lift_perception/lifts_only > results/playtable/analysis/grasp_trace.txt
"""

from __future__ import annotations

import argparse

import numpy as np


def main() -> None:
    from dynaguide.envs.playtable.behaviours import STATE_SLICES
    from dynaguide.envs.playtable.vec_env import PlayTableVecEnv
    from dynaguide.experiments.playtable.pipeline import PlayTableModels, env_config
    from dynaguide.experiments.playtable.runs import EVALUATION_SEEDS, PlayTableRun, make_runner
    from dynaguide.threads import set_threads

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", required=True)
    parser.add_argument("--resets", type=int, default=6)
    parser.add_argument("--chunks", type=int, default=5)
    args = parser.parse_args()
    set_threads(1)

    models = PlayTableModels.load(args.root)
    runner = make_runner(models, PlayTableRun("base"))
    seeds = [EVALUATION_SEEDS + i for i in range(args.resets)]
    env = PlayTableVecEnv(len(seeds), env_config(models.config))
    obs = env.reset(seeds)
    runner.reset(len(seeds))
    history = [obs, obs]
    ta = models.policy.config.n_action_steps
    print(f"policy of {args.root}, unguided, resets {seeds[0]}..{seeds[-1]} (one column each)")
    print("grip: -0.8 open, +1 closed; touch: a finger touches a block at the window's end")
    for c in range(args.chunks):
        chunk = runner.predict_chunk({k: np.stack([history[-2][k], history[-1][k]], 1) for k in obs})
        for t in range(ta):
            obs, _, _ = env.step(np.clip(chunk[:, t], -1, 1))
            history.append(obs)
        touched = obs["state"][:, STATE_SLICES["touch"]].max(1) > 0.5
        print(f"window {c}: mean z action {chunk[:, :ta, 2].mean(1).round(2)} grip {chunk[:, :ta, 3].mean(1).round(2)}")
        print(
            f"          gripper z after {obs['state'][:, STATE_SLICES['tcp']][:, 2].round(3)} touch {touched.astype(int)}"
        )
    print("first behaviours:", env.first_behaviours)
    env.close()


if __name__ == "__main__":
    main()
