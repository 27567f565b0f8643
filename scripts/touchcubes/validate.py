"""Guidance settings for results/touchcubes, chosen on validation scenes (seeds 200000+), never on the test scenes.

Run from the repo root after `dynaguide touchcubes-train`:
    python scripts/touchcubes/validate.py classifier   # -> classifier.json
    python scripts/touchcubes/validate.py dynaguide    # -> dynaguide.json
"""

import json
import sys
from pathlib import Path

import torch

from dynaguide.eval import rollout, summarize
from dynaguide.experiments.touchcubes import BEHAVIOURS, ToyModels, ToyRun, TouchCubesVecEnv, make_runner

torch.set_num_threads(1)
GRIDS = {
    # (name, method, seek, scale, repeats, mode, goals, rollouts)
    "classifier": [
        ("base", "base", (), 0, 1, "renoise", "heldout", 200),
        ("base-langevin-m4", "base", (), 0, 4, "langevin", "heldout", 200),
    ]
    + [
        (f"classifier-blue-s{s}-m{m}-{mode}", "classifier", ("blue",), s, m, mode, "heldout", 200)
        for s, m, mode in [
            (1, 4, "renoise"),
            (2, 4, "renoise"),
            (4, 4, "renoise"),
            (2, 8, "renoise"),
            (2, 4, "langevin"),
        ]
    ],
    "dynaguide": [
        (f"dynaguide-scene-blue-s{s}", "dynaguide", ("blue",), s, 4, "renoise", "scene", 100) for s in (2, 4, 8)
    ],
}

which = sys.argv[1]
models = ToyModels.load("runs/touchcubes")
out = {}
for name, method, seek, scale, repeats, mode, goals, n in GRIDS[which]:
    runner = make_runner(
        models, ToyRun(name, method, seek, scale=scale, repeats=repeats, mode=mode, sigma=1.0, goals=goals)
    )
    res = rollout(TouchCubesVecEnv(n), runner, list(range(200_000, 200_000 + n)), progress=False)
    out[name] = {"n_rollouts": n, "distribution": summarize([res.labels], BEHAVIOURS)[0]}
    print(name, out[name], flush=True)
Path("results/touchcubes_validation", f"{which}.json").write_text(json.dumps(out, indent=2) + "\n")
