"""Exp 4's seek-any-of targets on fresh resets: DynaGuide with both directions of each part against "the change only".

The "change only" goal sets (runs.to_change_goals) were designed after Exp 4's evaluation showed plain
DynaGuide's seek-any-of failures to be mostly rollouts that did nothing; their one knob, s, was chosen on
the validation resets (exp4/validation/settings.json). This script checks both columns on reset seeds
that no choice has seen: 11000000+, disjoint from collection (0.., 1_000_003·seed..), validation (7000000+),
evaluation (9000000+) and distillation (5000000+). 100 rollouts per cell, compacted, two one-thread workers.

Run from the repo root with the trained stack in runs/playtable (`cp -r src/dynaguide/assets/playtable runs/playtable`):

    MUJOCO_GL=egl python scripts/playtable/exp4_fresh.py

Output: results/playtable/exp4_fresh/ (results.json, results.md) and results/playtable/exp4_fresh.txt.
"""

import json
from pathlib import Path

from dynaguide.eval import ResultsFile, binomial_stderr
from dynaguide.experiments.playtable.paper import DYNAGUIDE_TO_CHANGE, DYNAGUIDE_TUNED, EXPERIMENTS, success
from dynaguide.experiments.playtable.pipeline import PlayTableModels
from dynaguide.experiments.playtable.runs import evaluate
from dynaguide.threads import set_threads

FRESH_SEEDS = 11_000_000
OUT = Path("results/playtable/exp4_fresh")


def main() -> None:
    set_threads(1)
    exp = EXPERIMENTS["exp4"]
    settings = json.loads(Path("results/playtable/exp4/validation/settings.json").read_text())["settings"]
    targets = [t for t in exp.targets if t.seek]
    columns = [DYNAGUIDE_TUNED, DYNAGUIDE_TO_CHANGE]
    runs = exp.runs(columns, targets, settings)
    models = PlayTableModels.load("runs/playtable")
    command = "python scripts/playtable/exp4_fresh.py"
    evaluate(models, runs, OUT, 100, FRESH_SEEDS, 100, video_runs=set(), command=command, compact=True, workers=2)
    rows = ResultsFile(OUT / "results.json").rows
    lines = [
        f"Exp 4's seek-any-of targets on fresh resets {FRESH_SEEDS}+ (100 each; s from exp4/validation; {command})",
        "",
        "| target | " + " | ".join(f"{c.label} (s = {settings[c.key]:g})" for c in columns) + " |",
        "|---|" + "--:|" * len(columns),
    ]
    for t in targets:
        cells = []
        for c in columns:
            row = rows[exp.cell_name(c, t)]
            p, none = success(row, t), row["distribution"].get("none", 0.0)
            cells.append(f"{p:.2f} ± {binomial_stderr(p, row['n_rollouts']):.2f} (none {none:.2f})")
        lines.append(f"| {t.name} | " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    Path("results/playtable/exp4_fresh.txt").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
