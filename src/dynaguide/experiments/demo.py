"""`dynaguide demo`: the touch-cubes toy end to end on the models the project ships.

Loads the artifacts under ``dynaguide/assets/touchcubes`` (produced by ``dynaguide touchcubes-train``
and copied there by ``dynaguide touchcubes-export``), rolls out the base policy and the policy steered
toward one colour — by DynaGuide with goal images and by the paper's toy classifier — on the same
scenes, prints the table, and writes results.json, a bar plot and GIFs to ``--out``. DynaGuide's goal
images here are renders of the current layout with the agent at the target square (the squares move
between resets, so demo finals from other scenes do not say which colour to reach; see the README).
"""

from __future__ import annotations

import sys
import time
from importlib import resources
from pathlib import Path

ASSETS = Path(str(resources.files("dynaguide"))) / "assets" / "touchcubes"
ARTIFACTS = ("policy/model", "classifier/model", "encoder", "dynamics/model")


def demo_runs(target: str, settings: dict):
    from .touchcubes import GUIDED_REPEATS, ToyRun
    from .touchcubes.runs import scene_dynaguide_run

    return [
        ToyRun("base", "base"),
        scene_dynaguide_run(target, settings),
        ToyRun(
            f"classifier-{target}", "classifier", (target,), scale=settings["classifier_scale"], repeats=GUIDED_REPEATS
        ),
    ]


def cmd_demo(args) -> int:
    from ..envs.touchcubes import BEHAVIOURS, TouchCubesConfig
    from ..guidance.goal_bank import FILE as GOALS
    from ..outdir import check_out_dir
    from ..threads import set_threads
    from .touchcubes import ToyModels, evaluate

    if args.target not in BEHAVIOURS:
        raise ValueError(f"--target must be one of {list(BEHAVIOURS)}, got {args.target!r}.")
    out = check_out_dir(args.out, args.resume, args.overwrite)
    root = Path(args.models)
    missing = [a for a in ARTIFACTS if not (root / a / "config.json").exists()] + [
        f for f in (GOALS, "settings.json") if not (root / f).exists()
    ]
    if missing:
        raise FileNotFoundError(
            f"demo models missing under {root}: {missing}. Regenerate them with "
            "`dynaguide touchcubes-train` then `dynaguide touchcubes-export --dest DIR`."
        )
    settings = read_settings(root / "settings.json")
    set_threads(args.threads)
    t0 = time.time()
    models = ToyModels.load(root)
    evaluate(
        models,
        demo_runs(args.target, settings),
        out,
        n_rollouts=args.rollouts,
        seed_base=args.seed_base,
        env_config=TouchCubesConfig(max_steps=horizon(settings)),
        num_envs=args.rollouts,
        command="dynaguide " + " ".join(sys.argv[1:]),
        recompute=args.overwrite,
        compact=True,  # scenes that are done leave the policy batch
    )
    print((out / "results.md").read_text())
    print(f"demo finished in {time.time() - t0:.0f} s: {out}/results.json, {out}/distribution.png, {out}/videos/*.gif")
    return 0


SETTINGS = ("latent_scale", "sigma", "classifier_scale")
HORIZON = "max_steps"  # the episode horizon validated with the settings; absent in older files (the env's default)


def horizon(settings: dict) -> int:
    """The episode horizon of a settings file: its ``max_steps``, or the env's default where it has none."""
    from ..envs.touchcubes import TouchCubesConfig

    return settings.get(HORIZON, TouchCubesConfig().max_steps)


def read_settings(path: Path) -> dict:
    """The guidance settings shipped with the models, checked (finite numbers; sigma > 0; a horizon, if
    there is one, an int >= 1)."""
    import json
    import math

    try:
        settings = json.loads(path.read_bytes())
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ValueError(f"'{path}' is not valid JSON ({error}); re-export the models.") from error
    if not isinstance(settings, dict):
        raise ValueError(f"'{path}' must be a JSON object with {list(SETTINGS)}; re-export the models.")
    for key in SETTINGS:
        value = settings.get(key)
        if (
            isinstance(value, bool)
            or not isinstance(value, (int, float))
            or not math.isfinite(value)
            or (key == "sigma" and value <= 0)
        ):
            raise ValueError(
                f"'{path}': {key!r} must be a finite number{' > 0' if key == 'sigma' else ''}, "
                f"got {value!r}; re-export the models."
            )
    value = settings.get(HORIZON, 1)
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"'{path}': {HORIZON!r} must be an int >= 1 (the episode horizon), got {value!r}.")
    return settings


def cmd_export(args) -> int:
    """Copy the trained toy artifacts (weights + configs, no optimiser state) to ``--dest``.

    Everything is loaded and checked first; only then is anything written, and then only the
    artifact files, the goal bank and settings.json (other files in ``--dest`` are kept).
    """
    from ..artifact import read_artifact, save_artifact
    from ..atomic import atomic_write_json
    from ..guidance.goal_bank import FILE as GOALS, load_goal_bank, save_goal_bank
    from ..outdir import check_out_dir
    from .touchcubes import ToyModels

    src, dst = Path(args.root), Path(args.dest)
    if src.resolve() == dst.resolve():
        raise ValueError(f"--root and --dest are the same directory ({src}); pass another --dest.")
    check_out_dir(dst, overwrite=args.overwrite, option="--dest")
    settings = read_settings(Path(args.settings))  # checked before anything is written
    ToyModels.load(src)  # every model loads and fits its config (raises naming what is wrong)
    if not (src / GOALS).is_file():
        raise FileNotFoundError(
            f"no goal bank at '{src / GOALS}'; run `dynaguide touchcubes-train --root {src}` first."
        )
    goals = load_goal_bank(src / GOALS)
    copies = []
    for a in ARTIFACTS:
        if not (src / a / "config.json").is_file():
            raise FileNotFoundError(
                f"no trained model at '{src / a}'; run `dynaguide touchcubes-train --root {src}` first."
            )
        copies.append((a, *read_artifact(src / a)))
    for a, meta, state in copies:  # all checked: now write
        save_artifact(dst / a, meta["kind"], meta["config"], state, meta.get("data_fingerprint"), meta.get("extra"))
    save_goal_bank(dst / GOALS, goals)
    chosen = {k: settings[k] for k in (*SETTINGS, HORIZON) if k in settings}
    chosen["source"] = settings.get("source", args.settings)
    atomic_write_json(dst / "settings.json", chosen)
    print(f"exported {src} -> {dst}")
    return 0


def add_commands(subparsers) -> None:
    from ..argtypes import nonneg_int, positive_int, threads

    p = subparsers.add_parser("demo", help="run the touch-cubes toy end to end on the shipped models")
    p.add_argument(
        "--out", default="runs/demo", help="output directory (refused if it holds files, unless --resume/--overwrite)"
    )
    p.add_argument("--target", default="blue", help="colour to steer toward: blue, red, green or yellow")
    p.add_argument("--rollouts", type=positive_int, default=100, help="rollouts per method (same scenes for each)")
    p.add_argument("--seed-base", type=nonneg_int, default=500_000)
    p.add_argument("--models", default=str(ASSETS), help="directory of the toy artifacts")
    p.add_argument("--threads", type=threads, default=0)
    p.add_argument("--resume", action="store_true", help="keep finished runs already in --out")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="recompute every run and replace the demo's own files in --out (other files are kept)",
    )
    p.set_defaults(func=cmd_demo)
    p = subparsers.add_parser(
        "touchcubes-export", help="copy trained toy models to a directory (e.g. the package assets)"
    )
    p.add_argument("--root", default="runs/touchcubes", help="the toy's training directory")
    p.add_argument("--dest", required=True, help=f"destination directory (the demo's shipped models are {ASSETS})")
    p.add_argument("--overwrite", action="store_true", help="replace the exported files in a non-empty --dest")
    p.add_argument(
        "--settings",
        required=True,
        help="the validated guidance settings (results/touchcubes_validation/settings.json, dynaguide touchcubes-validate)",
    )
    p.set_defaults(func=cmd_export)
