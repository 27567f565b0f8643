"""Has the base policy learnt to lift at all, or only not to generalise it?

Rolls out a root's base policy (unguided) from the exact first states of its own training episodes
- the scenes it was fitted on, where the demonstrator did the behaviour - and reports how often each
commanded behaviour comes first. If lifts fail even there, the policy did not fit the lift
demonstrations; if they succeed there but not on fresh resets (base 0.00-0.02 in Exp 2), it fit them
without generalising to new block layouts.

    python scripts/playtable/train_starts.py --root runs/playtable/exp5/policy3000-32-64-128/switch_on-100 \
        > results/playtable/analysis/train_starts.txt

(Exp 5's 100 % level: a 3000-step 32-64-128 policy whose training collection is in its root, with the
main stack's distribution on fresh resets: lifts 0.01 / 0.01 / 0.00, none 0.36.)
"""

from __future__ import annotations

import argparse
import collections

import numpy as np


def main() -> None:
    from dynaguide.baselines import build_method, run_sampler
    from dynaguide.data.store import EpisodeReader
    from dynaguide.envs.playtable.vec_env import PlayTableVecEnv, _stack
    from dynaguide.eval import rollout
    from dynaguide.experiments.playtable.pipeline import PlayTableModels, env_config
    from dynaguide.experiments.playtable.runs import PlayTableRun, obs_transform
    from dynaguide.threads import set_threads

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", default="runs/playtable")
    parser.add_argument("--behaviours", nargs="+", default=["lift_red", "lift_blue", "lift_pink", "drawer_open"])
    parser.add_argument("--per-behaviour", type=int, default=50)
    args = parser.parse_args()
    set_threads(1)

    models = PlayTableModels.load(args.root)
    data = models.config.path("train.hdf5")  # the collection the root's policy was trained on
    reader = EpisodeReader(data)
    starts = collections.defaultdict(list)  # behaviour -> first sim states of its training episodes
    first_images = collections.defaultdict(list)
    for i in range(len(reader)):
        b = reader.commanded[i]
        if b in args.behaviours and reader.detected[i] == b and len(starts[b]) < args.per_behaviour:
            episode = reader.episode(i, obs_keys=["image"])
            starts[b].append(episode.states[0])
            first_images[b].append(episode.obs["image"][0])

    class FromTrainingStarts(PlayTableVecEnv):
        """Reset i puts env i into the first state of training episode ``seeds[i]`` of ``states``."""

        states: list[np.ndarray] = []

        def reset(self, seeds, targets=None):
            super().reset(seeds, targets)
            for i, (env, s) in enumerate(zip(self.envs, seeds)):
                env.set_sim_state(self.states[s])
                env.steps, env.done, env.first_behaviour = 0, False, None
                self._last_obs[i] = env._observation()
            return _stack(self._last_obs)

    runner = build_method(
        "base",
        policy=models.policy,
        sampler_config=run_sampler(PlayTableRun("base"), models.policy),
        obs_transform=obs_transform(models),
    )
    print(f"base policy of {args.root}, unguided, from the first states of its training episodes ({data})")
    print("| commanded in the training episode | episodes | same behaviour first | any lift first | none |")
    print("|---|--:|--:|--:|--:|")
    for b in args.behaviours:
        env = FromTrainingStarts(len(starts[b]), env_config(models.config))
        env.states = starts[b]
        try:
            seeds = list(range(len(starts[b])))
            # the restored state looks like the recorded first frame (the policy sees what it trained on)
            gap = np.abs(env.reset(seeds)["image"].astype(int) - np.stack(first_images[b]).astype(int)).mean()
            found = list(rollout(env, runner, seeds, progress=False, compact=True).labels)
        finally:
            env.close()
        same = np.mean([f == b for f in found])
        lift = np.mean([f.startswith("lift_") for f in found])
        none = np.mean([f == "none" for f in found])
        print(
            f"| {b} | {len(found)} | {same:.2f} | {lift:.2f} | {none:.2f} |  (first frame vs recorded: {gap:.2f} / 255)",
            flush=True,
        )


if __name__ == "__main__":
    main()
