"""Where a root's base policy closes its gripper, relative to the blocks: does it aim at one?

Rolls the unguided policy out on the first evaluation resets and records the hand's position the first time
it commands the gripper closed. Prints the horizontal distance from there to the nearest block, and how well
the closing point follows the blocks across resets (per-axis correlation with the nearest block's position).
A policy that reads where the blocks are closes within the fingers' reach (≈ 1.3 cm) and follows them
(correlation near 1); one that does not closes where blocks usually are. Two references: the hand's distance
at the reset, and chance (each reset's closing point measured against the next reset's blocks).
``--colour``: measure against that block instead of the nearest (a policy trained on one colour's lifts).

    python scripts/playtable/grasp_aim.py --root runs/lift_perception/lifts_only
"""

from __future__ import annotations

import argparse

import numpy as np


def main() -> None:
    from dynaguide.envs.playtable.behaviours import BLOCK_COLOURS, STATE_SLICES
    from dynaguide.envs.playtable.vec_env import PlayTableVecEnv
    from dynaguide.experiments.playtable.pipeline import PlayTableModels, env_config
    from dynaguide.experiments.playtable.runs import EVALUATION_SEEDS, PlayTableRun, make_runner
    from dynaguide.threads import set_threads

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", required=True)
    parser.add_argument("--resets", type=int, default=60)
    parser.add_argument("--chunks", type=int, default=6, help="windows to wait for the gripper to close")
    parser.add_argument("--colour", choices=["red", "blue", "pink"], default=None, help="this block, not the nearest")
    parser.add_argument("--num-inference-steps", type=int, default=None, help="DDIM steps K (default: the policy's)")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    set_threads(args.threads)

    models = PlayTableModels.load(args.root)
    runner = make_runner(models, PlayTableRun("base", num_inference_steps=args.num_inference_steps))
    n = args.resets
    env = PlayTableVecEnv(n, env_config(models.config))
    obs = env.reset([EVALUATION_SEEDS + i for i in range(n)])
    start = obs["state"][:, STATE_SLICES["tcp"]].copy()
    runner.reset(n)
    history = [obs, obs]
    closed_at = np.full((n, 3), np.nan)  # the hand's position at the first closing command
    blocks = np.full((n, len(BLOCK_COLOURS), 3), np.nan)  # the blocks' positions at that moment
    ta = models.policy.config.n_action_steps
    for _ in range(args.chunks):
        chunk = runner.predict_chunk({k: np.stack([history[-2][k], history[-1][k]], 1) for k in obs})
        for t in range(ta):
            action = np.clip(chunk[:, t], -1, 1)
            obs, _, _ = env.step(action)
            history.append(obs)
            now = np.isnan(closed_at[:, 0]) & (action[:, 3] > 0.5)
            closed_at[now] = obs["state"][now, STATE_SLICES["tcp"]]
            for j, colour in enumerate(BLOCK_COLOURS):
                blocks[now, j] = obs["state"][now, STATE_SLICES[f"block_{colour}"]]
    first = dict(zip(*np.unique(env.first_behaviours, return_counts=True)))
    env.close()

    closed = ~np.isnan(closed_at[:, 0])
    hand, blocks, start = closed_at[closed], blocks[closed], start[closed]
    if args.colour is not None:
        blocks = blocks[:, [BLOCK_COLOURS.index(args.colour)]]

    def to_blocks(points: np.ndarray) -> np.ndarray:  # (closed, blocks): horizontal distance to each block, m
        return np.linalg.norm(points[:, None, :2] - blocks[:, :, :2], axis=-1)

    def miss(points: np.ndarray) -> np.ndarray:  # xy distance to the nearest (or the chosen) block, cm
        return to_blocks(points).min(1) * 100

    nearest = blocks[np.arange(len(hand)), to_blocks(hand).argmin(1)]
    distance = miss(hand)
    which = f"the {args.colour} block" if args.colour else "the nearest block"
    ddim_steps = args.num_inference_steps or models.policy.config.num_inference_steps
    print(
        f"policy of {args.root}, unguided, K = {ddim_steps}, evaluation resets {EVALUATION_SEEDS}..{EVALUATION_SEEDS + n - 1}"
    )
    print(f"closed the gripper within {args.chunks} windows: {closed.sum()} of {n}")
    print(
        f"xy distance from the closing point to {which} (cm): "
        f"median {np.median(distance):.1f}, quartiles {np.percentile(distance, 25):.1f} / {np.percentile(distance, 75):.1f}, "
        f"within 1.3 cm: {(distance < 1.3).mean():.2f}"
    )
    print(
        f"references (median cm): the hand at the reset {np.median(miss(start)):.1f}, "
        f"chance (the next reset's closing point) {np.median(miss(np.roll(hand, 1, axis=0))):.1f}"
    )
    print(f"hand z − that block's z at closing (cm): median {np.median((hand[:, 2] - nearest[:, 2]) * 100):.1f}")
    corr = [np.corrcoef(nearest[:, axis], hand[:, axis])[0, 1] for axis in range(2)]
    print(f"correlation of the closing point with {which}, x / y: {corr[0]:.2f} / {corr[1]:.2f}")
    print(
        "spread across resets (cm, std x / y): closing point "
        f"{hand[:, 0].std() * 100:.1f} / {hand[:, 1].std() * 100:.1f}, blocks "
        f"{blocks[..., 0].std() * 100:.1f} / {blocks[..., 1].std() * 100:.1f}"
    )
    print(f"first behaviours within those {args.chunks * ta} steps:", {str(b): int(c) for b, c in first.items()})


if __name__ == "__main__":
    main()
