"""The toy's cost–quality frontier of DynaGuide's sampler: M, K and the sampling mode, on validation scenes.

    python scripts/touchcubes/frontier.py            # ≈ 15 min on one idle core

Seek blue with the scene goal renders (the setting the baselines were validated on), the shipped models
and DynaGuide's validated s and σ; validation scenes 200000–200099 only (never the evaluation scenes).
Per variant: success and denoiser calls per chunk (K·M), the cost axis; what a call costs in time is
``dynaguide bench``'s to measure (clean ratios to the base chunk in one run), not these evaluations'
wall times on a shared machine.

Writes results/touchcubes_frontier/{results.json, results.md, frontier.png} (resumable per run).
"""

import sys
from pathlib import Path

import torch

from dynaguide.atomic import atomic_write_bytes
from dynaguide.eval import ResultsFile
from dynaguide.experiments import touchcubes as tc
from dynaguide.experiments.demo import ASSETS, read_settings

torch.set_num_threads(1)
SEEDS, N = 200_000, 100
OUT = Path("results/touchcubes_frontier")
K = 10  # the policy's own number of denoising levels

settings = read_settings(ASSETS / "settings.json")
guided = dict(scale=settings["latent_scale"], sigma=settings["sigma"], goals="scene")
VARIANTS = {  # name -> (run, K, M)
    "base": (tc.ToyRun("base", "base"), K, 1),
    **{
        f"M{m}": (tc.ToyRun(f"dynaguide-M{m}", "dynaguide", ("blue",), repeats=m, **guided), K, m) for m in (1, 2, 4, 8)
    },
    "K5": (tc.ToyRun("dynaguide-K5", "dynaguide", ("blue",), repeats=4, num_inference_steps=5, **guided), 5, 4),
    "repeat": (tc.ToyRun("dynaguide-repeat", "dynaguide", ("blue",), repeats=4, mode="repeat", **guided), K, 4),
    "langevin": (tc.ToyRun("dynaguide-langevin", "dynaguide", ("blue",), repeats=4, mode="langevin", **guided), K, 4),
}
models = tc.ToyModels.load(ASSETS)
tc.evaluate(
    models,
    [run for run, _, _ in VARIANTS.values()],
    OUT,
    n_rollouts=N,
    seed_base=SEEDS,
    num_envs=N,
    video_rollouts=0,
    command="python " + " ".join(sys.argv),
)
rows = ResultsFile(OUT / "results.json").rows
lines = [
    "# DynaGuide's sampler on the toy: success against cost (validation scenes 200000–200099, seek blue)",
    "",
    "| variant | K | M | mode | denoiser calls / chunk | success |",
    "|---|--:|--:|---|--:|--:|",
]
points = []
for name, (run, k, m) in VARIANTS.items():
    row = rows[run.name]
    p, n = row["distribution"]["blue"], row["n_rollouts"]
    se = (p * (1 - p) / n) ** 0.5
    points.append((name, k * m, p, se))
    lines.append(f"| {name} | {k} | {m} | {run.mode} | {k * m} | {p:.2f} ± {se:.2f} |")
lines += [
    "",
    f"s = {settings['latent_scale']:g}, σ = {settings['sigma']:g} (the shipped, validated settings); {N} scenes per "
    "row; success = blue touched first (the base row: its share of blue). Chunk cost in time: `dynaguide bench` "
    "(guided M = 1 ≈ 1.5×, M = 4 ≈ 5–6× the base chunk on this CPU).",
]
atomic_write_bytes(OUT / "results.md", ("\n".join(lines) + "\n").encode())

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

fig, ax = plt.subplots(figsize=(5.5, 3.8))
for name, calls, p, se in points:
    ax.errorbar(calls, p, yerr=se, marker="o", capsize=3, color="tab:gray" if name == "base" else "tab:blue")
    ax.annotate(name, (calls, p), textcoords="offset points", xytext=(5, 4), fontsize=8)
ax.set_xscale("log", base=2)
ax.set_xlabel("denoiser calls per chunk (K·M)")
ax.set_ylabel("success (seek blue)")
ax.set_ylim(0, 1)
ax.set_title("toy: DynaGuide success vs sampler cost (validation scenes)")
fig.tight_layout()
fig.savefig(OUT / "frontier.png", dpi=120)
print("\n".join(lines))
