"""`dynaguide touchcubes-validate`: the toy's guidance settings, chosen on validation scenes only.

First the episode horizon: the base policy is rolled out at each of ``HORIZONS`` and the shortest one
at which it stalls ("none") in at most ``MAX_NONE`` of the validation scenes — beyond the estimate's own
sampling noise: its one-sided 95 % upper bound — becomes ``max_steps``; a rollout that runs out of time
is a failure of the protocol, not of the steering. Then every cell of
``GRIDS`` is rolled out toward blue at that horizon on the validation scenes (seeds ``VALIDATION_SEEDS``
onward, disjoint from the evaluation scenes 100000+) and stored in ``<out>/<grid>.json`` (resumable: a
cell already there at the same horizon is kept). ``settings.json`` then holds the horizon and the best
scale of each method — ties go to the gentler scale — and names any choice that sits on the edge of its
grid. ``touchcubes-eval --settings``, ``touchcubes-export --settings`` and the demo read that file;
nobody retypes the numbers.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from ...atomic import atomic_write_json
from ...guidance import GoalSet
from .config import GUIDED_REPEATS
from .runs import ToyModels, ToyRun, make_runner

VALIDATION_SEEDS = 200_000
HORIZONS = (80, 120, 160, 240)  # candidate max_steps; the expert needs at most ~45 steps for any square
MAX_NONE = 0.05  # the share of stalled base rollouts a horizon may leave
# z of the one-sided 95 % bound the stall share is held to: a share just under MAX_NONE on 200 validation scenes
# (0.035 at 160 steps) came out at 0.08 on the evaluation scenes — the bar needs a margin for sampling noise
STALL_BOUND_Z = 1.645
HORIZON_ROLLOUTS = 200
# grid -> cells (name, method, seek, scale, repeats, mode, goals, rollouts)
GRIDS: dict[str, list[tuple]] = {  # in the order they run: DynaGuide's first
    "dynaguide": [
        (f"dynaguide-scene-blue-s{s:g}", "dynaguide", ("blue",), s, GUIDED_REPEATS, "renoise", "scene", 100)
        for s in (4, 8, 16)
    ],
    "classifier": [("base", "base", (), 0, 1, "renoise", "heldout", 200)]
    + [
        (f"classifier-blue-s{s:g}-m4-renoise", "classifier", ("blue",), s, GUIDED_REPEATS, "renoise", "heldout", 200)
        for s in (2, 4, 8)
    ],
}
# which cells compete for each setting: the scale sweep at the shipped M = 4, renoise
CANDIDATES = {
    "classifier_scale": ("classifier", lambda name: name.endswith("-m4-renoise")),
    "latent_scale": ("dynaguide", lambda name: True),
}


def _validation_cell(models: ToyModels, run: ToyRun, n: int, max_steps: int) -> dict:
    from ...envs.touchcubes import BEHAVIOURS, TouchCubesConfig, TouchCubesVecEnv
    from ...eval import rollout, summarize

    env = TouchCubesVecEnv(n, TouchCubesConfig(max_steps=max_steps))
    result = rollout(env, make_runner(models, run), list(range(VALIDATION_SEEDS, VALIDATION_SEEDS + n)))
    return {"n_rollouts": n, "max_steps": max_steps, "distribution": summarize([result.labels], BEHAVIOURS)[0]}


def _cells_at(path: Path, max_steps: int | None = None) -> dict:
    """The finished cells of one grid file; with ``max_steps``, only those rolled out at that horizon
    (cells written before the horizon was recorded ran at the env's default)."""
    from ...envs.touchcubes import TouchCubesConfig

    done = json.loads(path.read_text()) if path.exists() else {}
    default = TouchCubesConfig().max_steps
    return {k: v for k, v in done.items() if max_steps is None or v.get("max_steps", default) == max_steps}


def run_horizons(models: ToyModels, out_dir: Path) -> dict:
    """The base policy at every horizon of ``HORIZONS`` missing from ``<out_dir>/horizon.json``."""
    path = out_dir / "horizon.json"
    done = _cells_at(path)
    for max_steps in HORIZONS:
        name = f"base-T{max_steps}"
        if name not in done:
            done[name] = _validation_cell(models, ToyRun(name, "base"), HORIZON_ROLLOUTS, max_steps)
            atomic_write_json(path, done)
            print(name, done[name], flush=True)
    return done


def stall_bound(none: float, n: int) -> float:
    """One-sided 95 % upper bound on the stall share ``none`` measured over ``n`` scenes (normal approximation)."""
    return none + STALL_BOUND_Z * math.sqrt(none * (1 - none) / n)


def choose_horizon(cells: dict) -> int:
    """The shortest horizon at which the base policy stalls in at most ``MAX_NONE`` of the scenes, bound included."""
    ok = [c["max_steps"] for c in cells.values() if stall_bound(c["distribution"]["none"], c["n_rollouts"]) <= MAX_NONE]
    if not ok:
        raise ValueError(
            f"the base policy stalls in more than {MAX_NONE:.0%} of the validation scenes (95 % upper bound) at "
            f"every horizon {list(HORIZONS)}; add a longer one to HORIZONS or retrain the policy."
        )
    return min(ok)


def run_grid(models: ToyModels, grid: str, out_dir: Path, max_steps: int) -> dict:
    """Roll out the cells of ``grid`` missing from ``<out_dir>/<grid>.json`` at ``max_steps``; returns the
    grid's cells at that horizon (a cell of another horizon is rolled out again and replaced)."""
    path = out_dir / f"{grid}.json"
    done, finished = _cells_at(path), _cells_at(path, max_steps)
    for name, method, seek, scale, repeats, mode, goals, n in GRIDS[grid]:
        if name in finished:
            continue
        run = ToyRun(name, method, seek, scale=scale, repeats=repeats, mode=mode, sigma=GoalSet.sigma, goals=goals)
        done[name] = _validation_cell(models, run, n, max_steps)
        atomic_write_json(path, done)  # cell by cell: an interrupted validation resumes
        print(name, done[name], flush=True)
    return _cells_at(path, max_steps)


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

    from ...threads import set_threads

    set_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    models = ToyModels.load(args.root)
    max_steps = args.max_steps or choose_horizon(run_horizons(models, out))
    grids = {grid: run_grid(models, grid, out, max_steps) for grid in GRIDS}
    settings = choose(grids) | {
        "max_steps": max_steps,
        "source": "dynaguide " + " ".join(sys.argv[1:]),
        "validation_seeds": VALIDATION_SEEDS,
    }
    atomic_write_json(out / "settings.json", settings)
    print(json.dumps(settings, indent=1))
    if settings["at_grid_edge"]:
        print(f"note: {settings['at_grid_edge']} chose the edge of their grid; widen GRIDS to see past it.")
    return 0


def add_command(subparsers) -> None:
    from ...argtypes import positive_int, threads

    p = subparsers.add_parser("touchcubes-validate", help="choose the toy's guidance scales on validation scenes")
    p.add_argument("--root", default="runs/touchcubes", help="the trained toy (dynaguide touchcubes-train)")
    p.add_argument("--out", default="results/touchcubes_validation", help="grids (resumed) and settings.json")
    p.add_argument(
        "--max-steps",
        type=positive_int,
        default=None,
        help=f"validate at this episode horizon (default: the shortest of {list(HORIZONS)} at which the base "
        f"policy stalls in at most {MAX_NONE * 100:g} %% of the validation scenes)",
    )
    p.add_argument("--threads", type=threads, default=0)
    p.set_defaults(func=cmd_validate)
