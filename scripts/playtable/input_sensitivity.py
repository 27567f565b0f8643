"""What a root's base policy steers by: how far its first chunk's sideways travel moves when one input is
swapped for another reset's, with the same sampling noise.

On the first evaluation resets, the policy samples its first chunk; then each observation key in turn (and
all of them together) is replaced by the next reset's, and the chunk is sampled again from the same noise.
The mean change of the first executed actions' summed x / y says how much the policy reads that input
(the same input and noise give exactly the same chunk, printed as a check).

    python scripts/playtable/input_sensitivity.py --root runs/lift_perception/lifts_only_privileged
"""

from __future__ import annotations

import argparse

import numpy as np


def main() -> None:
    import torch

    from dynaguide.envs.playtable.vec_env import PlayTableVecEnv
    from dynaguide.experiments.playtable.pipeline import PlayTableModels, env_config
    from dynaguide.experiments.playtable.runs import EVALUATION_SEEDS, obs_transform
    from dynaguide.threads import set_threads

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", required=True)
    parser.add_argument("--resets", type=int, default=60)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    set_threads(args.threads)

    models = PlayTableModels.load(args.root)
    policy, n = models.policy, args.resets
    env = PlayTableVecEnv(n, env_config(models.config))
    obs = env.reset([EVALUATION_SEEDS + i for i in range(n)])
    env.close()
    inputs = obs_transform(models)({k: np.stack([obs[k], obs[k]], 1) for k in obs})  # a fresh reset's history
    noise = torch.randn(
        (n, policy.config.horizon, policy.config.action_dim), generator=torch.Generator().manual_seed(0)
    )
    ta = policy.config.n_action_steps

    def sideways(x: dict) -> np.ndarray:  # (n, 2): summed x / y of the executed actions, in action units
        chunk = policy.sample({k: torch.as_tensor(v) for k, v in x.items()}, noise=noise.clone())
        return policy.unnormalize_actions(chunk)[:, :ta, :2].sum(1).numpy()

    reference = sideways(inputs)
    shifted = np.roll(np.arange(n), 1)
    print(f"policy of {args.root}; first chunk on evaluation resets {EVALUATION_SEEDS}..{EVALUATION_SEEDS + n - 1}")
    print(f"mean |summed x / y| of the {ta} executed actions: {np.abs(reference).mean(0).round(2)} (action units)")
    print(f"the same inputs and noise again: change {np.abs(sideways(inputs) - reference).mean(0).round(3)}")
    print("| swapped for the next reset's | mean change of summed x | of summed y |")
    print("|---|--:|--:|")
    for keys in [*([k] for k in inputs), list(inputs)]:
        swapped = {k: (v[shifted] if k in keys else v) for k, v in inputs.items()}
        change = np.abs(sideways(swapped) - reference).mean(0)
        print(f"| {' + '.join(keys)} | {change[0]:.2f} | {change[1]:.2f} |")


if __name__ == "__main__":
    main()
