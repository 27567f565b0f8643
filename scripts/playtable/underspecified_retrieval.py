"""Does the dynamics model's predicted outcome find its own behaviour among Exp 3's underspecified goal renders?

Exp 3 steers toward 20 renders per behaviour that show the target part in its goal state and every other part,
block and the gripper at random. DynaGuide loses the switch there (switch_on 0.07, switch_off 0.00) while it
keeps the drawer and doors. The guess was that in such renders the latent distance is dominated by everything
random, so the small parts give no direction. This measures it the way `playtable-diagnose` measures goal
retrieval: for each held-out diagnostic demo of the eight articulated behaviours (disjoint from the goal sets),
predict the outcome from its first frame and from half-way with the demo's own chunk, and ask which behaviour's
goal set gains most (Eq. 2 soft-min, σ = 1, the gain d_b(ẑ) − d_b(z_t) that guidance follows). It does that
once with the demo-final goal sets and once with the underspecified renders, over the same eight behaviours.

    MUJOCO_GL=egl python scripts/playtable/underspecified_retrieval.py runs/playtable \
        > results/playtable/analysis/underspecified_retrieval.txt
"""

import sys

import torch

from dynaguide.dynamics.diagnostics import goal_retrieval
from dynaguide.envs.playtable.config import ARTICULATED_BEHAVIOURS
from dynaguide.experiments.playtable.diagnostics import confusion_markdown, heldout_demos
from dynaguide.experiments.playtable.pipeline import PlayTableModels
from dynaguide.threads import set_threads

SIGMA = 1.0  # the validated σ of every play-table experiment


@torch.no_grad()
def main(root: str) -> None:
    set_threads(1)
    models = PlayTableModels.load(root)
    heldout = heldout_demos(models)
    renders = models.goal_images_of("underspecified")
    goal_sets = {
        "demo finals": {b: heldout.goal_sets[b] for b in ARTICULATED_BEHAVIOURS},
        "underspecified renders": {b: models.encoder(renders[b]) for b in ARTICULATED_BEHAVIOURS},
    }
    demos = {b: heldout.diagnostic[b] for b in ARTICULATED_BEHAVIOURS}
    print(f"Gain retrieval over the eight articulated behaviours, σ = {SIGMA:g}, held-out diagnostic demos")
    print(
        f"({', '.join(f'{b} {len(e)}' for b, e in demos.items())}); python scripts/playtable/underspecified_retrieval.py\n"
    )
    results = {}
    for progress in (0.0, 0.5):
        idx, labels = heldout.points(progress, ARTICULATED_BEHAVIOURS)
        batch = heldout.data.batch(idx)
        predicted = models.dynamics(batch["tokens"], batch["proprio"], batch["actions"])
        for kind, sets in goal_sets.items():
            results[kind, progress] = goal_retrieval(predicted, labels, sets, SIGMA, current=batch["tokens"])
    print("| behaviour | " + " | ".join(f"{k}, progress {p:g}" for k, p in results) + " |")
    print("|---|" + "--:|" * len(results))
    for b in ARTICULATED_BEHAVIOURS:
        print(f"| {b} | " + " | ".join(f"{r['accuracy'][b]:.2f}" for r in results.values()) + " |")
    print("| **mean** | " + " | ".join(f"{r['mean_accuracy']:.2f}" for r in results.values()) + " |")
    for (kind, progress), r in results.items():
        print(f"\n## {kind}, progress {progress:g} (rows: the demo's behaviour; columns: the one retrieved)\n")
        print(confusion_markdown(r), end="")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "runs/playtable")
