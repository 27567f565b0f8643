"""The touch-cubes baselines' knobs, chosen on validation scenes (seeds 200000+), never on the evaluation scenes.

The same protocol DynaGuide's scale went through (results/touchcubes_validation/dynaguide.json): seek blue,
100 validation scenes, scene goal renders; the best mean success wins, ties to the gentler setting.

    python scripts/touchcubes/validate_baselines.py itps     # λ of position guidance (no training needed)
    python scripts/touchcubes/validate_baselines.py cfg      # w of CFG (needs `touchcubes-train --steps gc`)

Writes results/touchcubes_validation/baselines/{results.json, results.md, settings.json} (resumable per run);
copy settings.json to src/dynaguide/assets/touchcubes/baselines.json, which touchcubes-eval reads its defaults from.
"""

import json
import sys
from pathlib import Path

import torch

from dynaguide.atomic import atomic_write_json
from dynaguide.eval import ResultsFile
from dynaguide.experiments import touchcubes as tc

torch.set_num_threads(1)
GRIDS = {"itps": (1.0, 4.0, 16.0, 64.0, 256.0, 1024.0), "cfg": (1.0, 2.0, 4.0, 8.0, 16.0, 32.0)}
SEEDS, N = 200_000, 100
OUT = Path("results/touchcubes_validation/baselines")

which = sys.argv[1]
if which not in GRIDS:
    sys.exit(f"usage: validate_baselines.py {{{'|'.join(GRIDS)}}}")
models = tc.ToyModels.load("runs/touchcubes")
repeats = tc.GUIDED_REPEATS if which == "itps" else 1  # M = 4 for gradient guidance; CFG needs no repeats
runs = [
    tc.ToyRun(f"{which}-blue-s{s:g}", which, ("blue",), scale=s, repeats=repeats, goals="scene") for s in GRIDS[which]
]
tc.evaluate(
    models,
    runs,
    OUT,
    n_rollouts=N,
    seed_base=SEEDS,
    num_envs=N,
    video_rollouts=0,
    command="python " + " ".join(sys.argv),
)
rows = ResultsFile(OUT / "results.json").rows
success = {s: rows[f"{which}-blue-s{s:g}"]["success"] for s in GRIDS[which]}
best = max(GRIDS[which], key=lambda s: (success[s], -s))
path = OUT / "settings.json"
settings = json.loads(path.read_text()) if path.exists() else {}
settings[which] = {
    "scale": best,
    "success_by_scale": {f"{s:g}": v for s, v in success.items()},
    "validation_seeds": [SEEDS, SEEDS + N - 1],
    "target": "blue",
    "goals": "scene",
}
atomic_write_json(path, settings)
print(json.dumps(settings[which], indent=1))
