"""Why the base policy leaves rollouts with no behaviour: re-run the first 30 "none" resets of results/playtable/base with other sampling noise and track the hand.

Run from the repo root after `dynaguide playtable-train --root runs/playtable`; output: results/playtable/analysis/none_study.txt."""

import json
import numpy as np
from dynaguide.experiments.playtable.pipeline import PlayTableModels, env_config
from dynaguide.experiments.playtable.runs import PlayTableRun, make_runner
from dynaguide.envs.playtable.vec_env import PlayTableVecEnv
from dynaguide.envs.playtable.behaviours import STATE_SLICES
from dynaguide.envs.playtable.config import BLOCK_COLOURS

r = json.load(open("results/playtable/base/results.json"))["runs"]["base"]
labels = r["labels_per_seed"][0]
seeds = [9_000_000 + i for i, l in enumerate(labels) if l == "none"][:30]
m = PlayTableModels.load("runs/playtable")
runner = make_runner(m, PlayTableRun("base"))
env = PlayTableVecEnv(len(seeds), env_config(m.config))
obs = env.reset(seeds)
runner.reset(len(seeds))
hist = [obs] * 2
near_block = np.full(len(seeds), 9.0)
closed_low = np.zeros(len(seeds), bool)
near_handle = np.full(len(seeds), 9.0)
for _chunk in range(38):
    h = {k: np.stack([hist[-2][k], hist[-1][k]], 1) for k in obs}
    acts = runner.predict_chunk(h)
    for t in range(8):
        obs, done, _ = env.step(np.clip(acts[:, t], -1, 1))
        hist.append(obs)
        s = obs["state"]
        tcp = s[:, STATE_SLICES["tcp"]]
        d = np.min(
            [np.linalg.norm(tcp[:, :2] - s[:, STATE_SLICES[f"block_{c}"]][:, :2], axis=1) for c in BLOCK_COLOURS], 0
        )
        near_block = np.minimum(near_block, np.where(tcp[:, 2] < 0.06, d, 9))
        closed_low |= (s[:, STATE_SLICES["opening"]][:, 0] < 0.06) & (tcp[:, 2] < 0.05) & (d < 0.06)
        hs = np.array(
            [
                [np.linalg.norm(tcp[i] - e.handle_position(p)) for p in ("drawer", "door", "switch", "button")]
                for i, e in enumerate(env.envs)
            ]
        ).min(1)
        near_handle = np.minimum(near_handle, hs)
print("none rollouts:", len(seeds))
print("descended to within 6 cm of a block (xy, tcp below 6 cm):", int((near_block < 0.06).sum()))
print("closed fingers low beside a block:", int(closed_low.sum()))
print("came within 3 cm of a handle/button:", int((near_handle < 0.03).sum()))
print("final labels:", env.first_behaviours)
