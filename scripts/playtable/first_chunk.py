"""Is the descent in the policy's first chunk? Open loop, on the training episodes' own first frames.

For the first window of each training episode of the given behaviours, the root's policy samples a
chunk from exactly what it saw in training (the cached features and agent_pos of frames 0, 0), and
this compares the executed part (the first ``n_action_steps`` actions) with the demonstrator's: the
mean z action (negative: down), how far the summed xy actions travel, and how far the policy's summed xy
lands from the demo's (in action units; a policy heading elsewhere misses by about the travel or more).

    python scripts/playtable/first_chunk.py --root runs/lift_perception/lifts_only \\
        > results/playtable/analysis/first_chunk.txt
"""

from __future__ import annotations

import argparse

import numpy as np
import torch


def main() -> None:
    from dynaguide.data.store import EpisodeReader
    from dynaguide.experiments.playtable import pipeline as P
    from dynaguide.experiments.playtable.config import PlayTablePipelineConfig
    from dynaguide.policy import load_policy
    from dynaguide.threads import set_threads

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", required=True)
    parser.add_argument("--behaviours", nargs="+", default=["lift_red", "lift_blue", "lift_pink", "drawer_open"])
    parser.add_argument("--per-behaviour", type=int, default=50)
    args = parser.parse_args()
    set_threads(1)

    cfg = PlayTablePipelineConfig.load(args.root)
    cfg.root = args.root
    policy = load_policy(cfg.path("policy") / "model").eval()
    tokens = P.cached_tokens(cfg, "train.hdf5")
    features = P.image_features(tokens)
    reader = EpisodeReader(cfg.path("train.hdf5"))
    first_frame = np.concatenate([[0], np.cumsum(reader.lengths)[:-1]])  # each episode's row in the cache
    ta = policy.config.n_action_steps
    print(f"policy of {args.root}; first chunk at each training episode's first frame, {ta} executed actions")
    print(
        "| behaviour | episodes | demo: mean z action | policy: mean z action | demo: xy travel | policy: xy travel "
        "| policy xy − demo xy |"
    )
    print("|---|--:|--:|--:|--:|--:|--:|")
    generator = torch.Generator().manual_seed(0)
    for b in args.behaviours:
        picks = [i for i in range(len(reader)) if reader.commanded[i] == b][: args.per_behaviour]
        episodes = [reader.episode(i, obs_keys=["agent_pos"]) for i in picks]
        demo = np.stack([e.actions[:ta] for e in episodes])
        pos = np.stack([e.obs["agent_pos"][0] for e in episodes])
        obs = {
            "agent_pos": torch.as_tensor(np.repeat(pos[:, None], 2, 1)),
            P.FEATURE_KEY: torch.as_tensor(np.repeat(features[first_frame[picks]][:, None], 2, 1)),
        }
        with torch.no_grad():
            chunk = policy.unnormalize_actions(policy.sample(obs, generator=generator)).numpy()[:, :ta]
        travel = lambda a: np.linalg.norm(a[:, :, :2].sum(1), axis=1).mean()
        miss = np.linalg.norm(chunk[:, :, :2].sum(1) - demo[:, :, :2].sum(1), axis=1).mean()
        print(
            f"| {b} | {len(picks)} | {demo[:, :, 2].mean():.2f} | {chunk[:, :, 2].mean():.2f} "
            f"| {travel(demo):.2f} | {travel(chunk):.2f} | {miss:.2f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
