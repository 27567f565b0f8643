"""Why DynaGuide's seek-any-of cells in Exp 4 end with nothing done (none 0.13-0.29 against 0.02-0.05 in Exp 1).

A seek-any-of target puts the goal frames of *both* directions of each named part in the positive set,
because the unconstrained resets leave either direction possible. But one direction of every part is
already true at the reset: the button's light is already off, say, so the button_off goal frames show
the current scene. Then "do nothing" is already near a positive goal, and Eq. 2's soft-min pulls toward
staying put. This script measures, at Exp 4's evaluation resets, how often the positive goal nearest to
the reset frame (in the encoder's latent, as Eq. 2 measures it) is such an already-true direction, and
whether those resets are the ones DynaGuide's committed rollouts left with no behaviour.

Run from the repo root with the trained stack in runs/playtable (`cp -r src/dynaguide/assets/playtable runs/playtable`):

    MUJOCO_GL=egl python scripts/playtable/seek_any_trap.py

Output: results/playtable/analysis/seek_any_trap.txt. It reads results/playtable/exp4/results.json
(the rollouts' first behaviours) and rolls nothing out: one reset and one encoding per evaluation reset.
"""

import json
from pathlib import Path

import numpy as np
import torch

from dynaguide.envs.playtable.behaviours import PART_OF_BEHAVIOUR, field
from dynaguide.envs.playtable.vec_env import PlayTableVecEnv
from dynaguide.experiments.playtable.paper import EXPERIMENTS
from dynaguide.experiments.playtable.pipeline import PlayTableModels, env_config
from dynaguide.eval.rollout import EpisodeStart
from dynaguide.experiments.playtable.runs import EVALUATION_SEEDS, opposite, to_change_goals
from dynaguide.guidance.goals import pairwise_distance

OUT = Path("results/playtable/analysis/seek_any_trap.txt")
RESULTS = Path("results/playtable/exp4/results.json")


def already_true(behaviour: str, state: np.ndarray) -> np.ndarray:
    """(N,) bool: the reset state is already on the outcome side of the behaviour's midpoint."""
    part, midpoint, direction = PART_OF_BEHAVIOUR[behaviour]
    value = field(state, part)[:, 0]
    return value >= midpoint if direction > 0 else value <= midpoint


def main() -> None:
    torch.set_num_threads(1)
    models = PlayTableModels.load("runs/playtable")
    rows = json.loads(RESULTS.read_text())["runs"]
    exp = EXPERIMENTS["exp4"]
    n = rows["base"]["n_rollouts"]
    seeds = list(range(EVALUATION_SEEDS, EVALUATION_SEEDS + n))
    env = PlayTableVecEnv(n, env_config(models.config))
    obs = env.reset(seeds)  # unconstrained, as Exp 4's rollouts
    with torch.no_grad():
        z = models.encoder(obs["image"]).flatten(1)
        goals = {b: models.encoder(imgs).flatten(1) for b, imgs in models.goal_images.items() if b in PART_OF_BEHAVIOUR}
    nearest = {b: pairwise_distance(z, g).min(1).values.numpy() for b, g in goals.items()}  # (N,) per behaviour
    lines = [
        f"Exp 4's evaluation resets {EVALUATION_SEEDS}..{EVALUATION_SEEDS + n - 1} (python scripts/playtable/seek_any_trap.py).",
        "trapped: the positive goal nearest to the reset frame's latent is of a direction already true at the reset.",
        "none | trapped / not: the share of DynaGuide's committed rollouts with no behaviour in 300 steps, on those resets.",
        "",
        "| target | trapped resets | DynaGuide none (all) | none, trapped | none, not trapped |",
        "|---|--:|--:|--:|--:|",
    ]
    for target in exp.targets:
        if not target.seek:
            continue
        sought = list(target.seek)
        dist = np.stack([nearest[b] for b in sought], 1)  # (N, behaviours)
        closest = dist.argmin(1)
        trapped = np.array([already_true(sought[j], obs["state"][i : i + 1])[0] for i, j in enumerate(closest)])
        labels = np.array(rows[f"dynaguide-{target.name}"]["labels_per_seed"][0])
        none = labels == "none"
        share = lambda mask, none=none: (
            f"{none[mask].mean():.2f} ({none[mask].sum()}/{mask.sum()})" if mask.any() else "–"
        )
        lines.append(
            f"| {target.name} | {trapped.mean():.2f} | {none.mean():.2f} | {share(trapped)} | {share(~trapped)} |"
        )
    # the "change only" goal sets read the state off the same frame: how often do they keep the direction
    # that is still to do (drop the one already true)? Measured by calling runs.to_change_goals itself.
    lines += [
        "",
        "to_change_goals' reading of the reset frame: the direction it drops (the one whose goal set scores",
        "nearer by Eq. 2's soft-min, sigma 1) is the one already true at the reset, per part:",
        "",
        "| part | dropped = already true |",
        "|---|--:|",
    ]
    for a in ("button_on", "switch_on", "door_left", "drawer_open"):
        source = to_change_goals(models, (a, opposite(a)), sigma=1.0)
        source.start_episodes(EpisodeStart(tuple(seeds), obs))
        (kept,) = zip(*source.chosen)  # one direction kept per reset
        right = np.array([not already_true(b, obs["state"][i : i + 1])[0] for i, b in enumerate(kept)])
        lines.append(f"| {PART_OF_BEHAVIOUR[a][0]} | {right.mean():.2f} ({right.sum()}/{len(right)}) |")
    text = "\n".join(lines) + "\n"
    OUT.write_text(text)
    print(text)


if __name__ == "__main__":
    main()
