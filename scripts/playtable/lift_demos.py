"""How the lift demonstrations of a root's training data approach their block: how early the sideways travel
is done, and how much sideways correction any demo shows once the hand is low.

    python scripts/playtable/lift_demos.py --root runs/playtable/exp5/policy3000-32-64-128/switch_on-100
"""

from __future__ import annotations

import argparse

import numpy as np


def main() -> None:
    from dynaguide.data.store import EpisodeReader
    from dynaguide.envs.playtable.behaviours import STATE_SLICES
    from dynaguide.experiments.playtable.config import PlayTablePipelineConfig

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", required=True)
    parser.add_argument("--early", type=int, default=6, help="the first actions of a demo")
    parser.add_argument("--low", type=float, default=0.06, help="a hand below this height (m) is low")
    args = parser.parse_args()

    reader = EpisodeReader(PlayTablePipelineConfig.load(args.root).path("train.hdf5"))
    early_share, low_correction = [], []
    for i in range(len(reader)):
        if not reader.commanded[i].startswith("lift_"):
            continue
        episode = reader.episode(i)
        actions = np.asarray(episode.actions)
        tcp = np.asarray(episode.obs["state"])[:, STATE_SLICES["tcp"]]
        approach = slice(0, int(np.argmax(actions[:, 3] > 0.5)))  # until the first closing command
        sideways = np.abs(actions[approach, :2])
        early_share.append(sideways[: args.early].sum() / max(sideways.sum(), 1e-9))
        low = tcp[approach, 2] < args.low
        low_correction.append(sideways[low].max() if low.any() else 0.0)
    early_share, low_correction = np.array(early_share), np.array(low_correction)
    print(f"lift demonstrations of {args.root}: {len(early_share)}; one action unit moves the hand 2 cm")
    print(
        f"share of the approach's sideways action (|x| + |y|, up to the first closing command) in the first "
        f"{args.early} actions: median {np.median(early_share):.2f}, 10th percentile {np.percentile(early_share, 10):.2f}"
    )
    print(
        f"largest sideways action while the hand is below {args.low * 100:.0f} cm, before closing: median "
        f"{np.median(low_correction):.2f}, 90th percentile {np.percentile(low_correction, 90):.2f}, "
        f"max {low_correction.max():.2f}"
    )


if __name__ == "__main__":
    main()
