"""`dynaguide touchcubes-validate`: the toy's guidance settings, chosen on validation scenes only.

Every cell of ``GRIDS`` is rolled out toward blue on the validation scenes (seeds ``VALIDATION_SEEDS``
onward, disjoint from the evaluation scenes 100000+) and stored in ``<out>/<grid>.json`` (resumable: a
cell already there is kept). ``settings.json`` then holds the best scale of each method — ties go to
the gentler scale — and names any choice that sits on the edge of its grid. ``touchcubes-eval
--settings`` and ``touchcubes-export --settings`` read that file; nobody retypes the numbers.
"""

from __future__ import annotations

import json
from pathlib import Path

from ...atomic import atomic_write_json
from ...guidance import GoalSet
from .runs import ToyModels, ToyRun, make_runner

VALIDATION_SEEDS = 200_000
# grid -> cells (name, method, seek, scale, repeats, mode, goals, rollouts)
GRIDS: dict[str, list[tuple]] = {
    "classifier": [
        ("base", "base", (), 0, 1, "renoise", "heldout", 200),
        ("base-langevin-m4", "base", (), 0, 4, "langevin", "heldout", 200),
    ]
    + [
        (f"classifier-blue-s{s:g}-m{m}-{mode}", "classifier", ("blue",), s, m, mode, "heldout", 200)
        for s, m, mode in [
            (1, 4, "renoise"),
            (2, 4, "renoise"),
            (4, 4, "renoise"),
            (2, 8, "renoise"),
            (2, 4, "langevin"),
        ]
    ],
    "dynaguide": [
        (f"dynaguide-scene-blue-s{s:g}", "dynaguide", ("blue",), s, 4, "renoise", "scene", 100) for s in (2, 4, 8)
    ],
}
# which cells compete for each setting: the scale sweep at the shipped M = 4, renoise
CANDIDATES = {
    "classifier_scale": ("classifier", lambda name: name.endswith("-m4-renoise")),
    "latent_scale": ("dynaguide", lambda name: True),
}


def run_grid(models: ToyModels, grid: str, out_dir: Path) -> dict:
    """Roll out the cells of ``grid`` missing from ``<out_dir>/<grid>.json``; returns the whole grid."""
    from ...envs.touchcubes import BEHAVIOURS, TouchCubesVecEnv
    from ...eval import rollout, summarize

    path = out_dir / f"{grid}.json"
    done = json.loads(path.read_text()) if path.exists() else {}
    for name, method, seek, scale, repeats, mode, goals, n in GRIDS[grid]:
        if name in done:
            continue
        run = ToyRun(name, method, seek, scale=scale, repeats=repeats, mode=mode, sigma=GoalSet.sigma, goals=goals)
        result = rollout(
            TouchCubesVecEnv(n), make_runner(models, run), list(range(VALIDATION_SEEDS, VALIDATION_SEEDS + n))
        )
        done[name] = {"n_rollouts": n, "distribution": summarize([result.labels], BEHAVIOURS)[0]}
        atomic_write_json(path, done)  # cell by cell: an interrupted validation resumes
        print(name, done[name], flush=True)
    return done


def choose(grids: dict[str, dict]) -> dict:
    """The best scale of each method on its grid (success toward blue; ties: the smaller scale)."""
    settings: dict = {"sigma": GoalSet.sigma, "at_grid_edge": []}
    for key, (grid, competes) in CANDIDATES.items():
        cells = [
            (c[3], grids[grid][c[0]]["distribution"]["blue"]) for c in GRIDS[grid] if c[1] != "base" and competes(c[0])
        ]
        best = max(cells, key=lambda cell: (cell[1], -cell[0]))[0]
        settings[key] = float(best)
        if best in (min(s for s, _ in cells), max(s for s, _ in cells)):
            settings["at_grid_edge"].append(key)
    return settings


def cmd_validate(args) -> int:
    import sys

    import torch

    if args.threads:
        torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    models = ToyModels.load(args.root)
    grids = {grid: run_grid(models, grid, out) for grid in GRIDS}
    settings = choose(grids) | {"source": "dynaguide " + " ".join(sys.argv[1:]), "validation_seeds": VALIDATION_SEEDS}
    atomic_write_json(out / "settings.json", settings)
    print(json.dumps(settings, indent=1))
    if settings["at_grid_edge"]:
        print(f"note: {settings['at_grid_edge']} chose the edge of their grid; widen GRIDS to see past it.")
    return 0


def add_command(subparsers) -> None:
    from ...argtypes import threads

    p = subparsers.add_parser("touchcubes-validate", help="choose the toy's guidance scales on validation scenes")
    p.add_argument("--root", default="runs/touchcubes", help="the trained toy (dynaguide touchcubes-train)")
    p.add_argument("--out", default="results/touchcubes_validation", help="grids (resumed) and settings.json")
    p.add_argument("--threads", type=threads, default=0)
    p.set_defaults(func=cmd_validate)
