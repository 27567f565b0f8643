"""Why the authors' `repeat` loop beats `renoise` on drawer_close (Exp 1: 1.00 against 0.85): guidance strength or the chain?

`repeat` applies the guided step M times at one level without re-noising, which multiplies the effective
guidance by about M (guidance/sampler.py). If strength is what drawer_close needs, `renoise` at M·s should
close the gap and `repeat` at s/M should open it. Measured on the validation resets (never the evaluation
ones), 40 rollouts per cell, drawer_close possible, M = 4, σ = 1, compacted, two one-thread workers.

Run from the repo root with the trained stack in runs/playtable (`cp -r src/dynaguide/assets/playtable runs/playtable`):

    MUJOCO_GL=egl python scripts/playtable/drawer_close_modes.py

Output: results/playtable/analysis/drawer_close_modes/ (results.json, results.md) and
results/playtable/analysis/drawer_close_modes.txt (the table below).
"""

from pathlib import Path

from dynaguide.eval import ResultsFile, binomial_stderr
from dynaguide.experiments.playtable.pipeline import PlayTableModels
from dynaguide.experiments.playtable.runs import VALIDATION_SEEDS, PlayTableRun, evaluate
from dynaguide.threads import set_threads

TARGET = "drawer_close"
CELLS = [  # (mode, s): the validated s = 32, its M-fold, and repeat at s/M
    ("renoise", 32.0),
    ("repeat", 32.0),
    ("renoise", 128.0),
    ("repeat", 8.0),
    ("renoise", 64.0),
]
OUT = Path("results/playtable/analysis/drawer_close_modes")


def guided_runs() -> list[PlayTableRun]:
    """DynaGuide on TARGET in each (mode, s) of CELLS, M = 4, σ = 1 (drawer_close_spread.py reads the same cells)."""
    return [
        PlayTableRun(f"{mode}-s{s:g}", "dynaguide", (TARGET,), scale=s, sigma=1.0, repeats=4, mode=mode,
                     reset_target=TARGET)
        for mode, s in CELLS
    ]  # fmt: skip


def main() -> None:
    set_threads(1)
    models = PlayTableModels.load("runs/playtable")
    runs = guided_runs()
    command = "python scripts/playtable/drawer_close_modes.py"
    evaluate(models, runs, OUT, 40, VALIDATION_SEEDS, 40, video_runs=set(), command=command, compact=True, workers=2)
    rows = ResultsFile(OUT / "results.json").rows
    lines = [
        f"DynaGuide on {TARGET}, validation resets {VALIDATION_SEEDS}+, 40 rollouts per cell, M = 4, σ = 1 ({command})",
        "",
        "| mode | s | success | none | other behaviours |",
        "|---|--:|--:|--:|--:|",
    ]
    for run in runs:
        d, n = rows[run.name]["distribution"], rows[run.name]["n_rollouts"]
        p = d.get(TARGET, 0.0)
        other = max(0.0, 1.0 - p - d.get("none", 0.0))  # (no -0.00 from rounding)
        lines.append(
            f"| {run.mode} | {run.scale:g} | {p:.2f} ± {binomial_stderr(p, n):.2f} | {d.get('none', 0.0):.2f} | {other:.2f} |"
        )
    text = "\n".join(lines) + "\n"
    Path("results/playtable/analysis/drawer_close_modes.txt").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
