"""Do the authors' `repeat` chunks spread less than `renoise`'s on drawer_close, and land nearer the goal set?

`repeat` beats `renoise` on drawer_close (Exp 1: 1.00 against 0.85; validation 0.97 against 0.90), and
drawer_close_modes.py showed that guidance strength is not why. The remaining guess was `repeat`'s
over-denoising: it never re-noises between the M guided steps of a level, so its chunks should vary less
from draw to draw. This measures that on the first chunk of each validation reset (the chunk that picks
the part): for 40 resets, 16 independent draws of the first chunk per cell (the cells of drawer_close_modes.py,
plus the base policy), and for each

- spread: the standard deviation over the 16 draws of every (step, action dimension) of the normalised
  chunk (the whole horizon), averaged over steps and dimensions: one number per reset;
- distance: the Euclidean latent distance from the dynamics model's predicted outcome of each draw to the
  nearest of the 20 drawer_close goal frames, averaged over the draws: one number per reset (lower: nearer
  the goal set; guidance pulls toward it, so a guided cell's distance is partly its objective, not an
  independent sign of success);
- success: the cell's validation success, read from drawer_close_modes/results.json.

Spread and distance are given as the mean over the 40 resets ± its standard error.

Run from the repo root with the shipped stack in runs/playtable:

    MUJOCO_GL=egl python scripts/playtable/drawer_close_spread.py > results/playtable/analysis/drawer_close_spread.txt
"""

import json

import numpy as np
import torch
from drawer_close_modes import OUT, TARGET, guided_runs  # the sibling script: the same cells and results

from dynaguide.dynamics import EncodedDynamics
from dynaguide.envs.playtable.vec_env import PlayTableVecEnv
from dynaguide.experiments.playtable.pipeline import PlayTableModels, env_config
from dynaguide.experiments.playtable.runs import VALIDATION_SEEDS, PlayTableRun, goal_set, make_runner
from dynaguide.guidance.dynaguide import latest_context
from dynaguide.guidance.goals import pairwise_distance
from dynaguide.threads import set_threads

RESETS, DRAWS = 40, 16


@torch.no_grad()
def main() -> None:
    set_threads(2)
    models = PlayTableModels.load("runs/playtable")
    env = PlayTableVecEnv(RESETS, env_config(models.config), targets=TARGET)
    obs = env.reset(list(range(VALIDATION_SEEDS, VALIDATION_SEEDS + RESETS)))
    env.close()
    steps = models.policy.config.n_obs_steps
    history = {k: np.stack([v] * steps, axis=1) for k, v in obs.items()}  # the first frame repeated, as rollout does
    goals = goal_set(models, seek=(TARGET,)).positives.flatten(1)
    dynamics = EncodedDynamics(models.encoder, models.dynamics)
    context = latest_context(dynamics, history)

    successes = json.loads((OUT / "results.json").read_text())["runs"]
    print(f"{TARGET}: the first chunk of validation resets {VALIDATION_SEEDS}–{VALIDATION_SEEDS + RESETS - 1}, "
          f"{DRAWS} draws each, DynaGuide at M = 4, σ = 1 (python scripts/playtable/drawer_close_spread.py)\n")  # fmt: skip
    print("| cell | spread (normalised actions) | distance to the nearest goal | validation success |")
    print("|---|--:|--:|--:|")
    for run in [PlayTableRun("base", reset_target=TARGET), *guided_runs()]:
        runner = make_runner(models, run, seed=0)
        runner.reset(RESETS)
        chunks, distances = [], []
        for _ in range(DRAWS):
            runner.predict_chunk(history)
            chunk = runner.last_chunk  # normalised (B, H, A), as the dynamics model reads it
            predicted = dynamics.predict(context, chunk).flatten(1)
            distances.append(pairwise_distance(predicted, goals).min(dim=1).values)
            chunks.append(chunk)
        spread = torch.stack(chunks).std(dim=0).mean(dim=(1, 2))  # (resets,): over draws, then steps and dims
        distance = torch.stack(distances).mean(dim=0)  # (resets,)
        row = successes.get(run.name)
        success = f"{row['distribution'].get(TARGET, 0.0):.2f}" if row else "–"
        print(f"| {run.name} | {mean_se(spread, 3)} | {mean_se(distance, 2)} | {success} |")


def mean_se(per_reset: torch.Tensor, digits: int) -> str:
    """The mean over resets ± its standard error."""
    se = per_reset.std().item() / len(per_reset) ** 0.5
    return f"{per_reset.mean().item():.{digits}f} ± {se:.{digits}f}"


if __name__ == "__main__":
    main()
