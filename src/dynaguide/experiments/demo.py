"""`dynaguide demo`: the touch-cubes toy end to end on the models the project ships.

Loads the artifacts under ``dynaguide/assets/touchcubes`` (produced by ``dynaguide touchcubes-train``
and copied there by ``dynaguide touchcubes-export``), rolls out the base policy and the policy steered
toward one colour — by DynaGuide with goal images and by the paper's toy classifier — on the same
scenes, prints the table, and writes results.json, a bar plot and GIFs to ``--out``. DynaGuide's goal
images here are renders of the current layout with the agent at the target square (the squares move
between resets, so demo finals from other scenes do not say which colour to reach; see the README).
"""

from __future__ import annotations

import shutil
import sys
import time
from importlib import resources
from pathlib import Path

ASSETS = Path(str(resources.files("dynaguide"))) / "assets" / "touchcubes"
ARTIFACTS = ("policy/model", "classifier/model", "encoder", "dynamics/model")


def demo_runs(target: str, settings: dict):
    from .touchcubes import ToyRun

    return [
        ToyRun("base", "base"),
        ToyRun(f"dynaguide-scene-{target}", "dynaguide", (target,), scale=settings["latent_scale"], repeats=4,
               sigma=settings["sigma"], goals="scene"),
        ToyRun(f"classifier-{target}", "classifier", (target,), scale=settings["classifier_scale"], repeats=4),
    ]


def cmd_demo(args) -> int:
    import json

    import torch

    from ..envs.touchcubes import BEHAVIOURS
    from .touchcubes import ToyModels, evaluate

    if args.target not in BEHAVIOURS:
        raise SystemExit(f"--target must be one of {BEHAVIOURS}, got {args.target!r}")
    root = Path(args.models)
    missing = [a for a in ARTIFACTS if not (root / a / "config.json").exists()] + \
        [f for f in ("goals.pt", "settings.json") if not (root / f).exists()]
    if missing:
        raise SystemExit(f"demo models missing under {root}: {missing}. Regenerate them with "
                         "`dynaguide touchcubes-train` then `dynaguide touchcubes-export`.")
    if args.threads:
        torch.set_num_threads(args.threads)
    settings = json.loads((root / "settings.json").read_text())
    out = Path(args.out)
    if out.exists() and not args.resume:
        shutil.rmtree(out)
    t0 = time.time()
    models = ToyModels.load(root)
    evaluate(models, demo_runs(args.target, settings), out, n_rollouts=args.rollouts, seed_base=args.seed_base,
             num_envs=args.rollouts, command="dynaguide " + " ".join(sys.argv[1:]))
    print((out / "results.md").read_text())
    print(f"demo finished in {time.time() - t0:.0f} s: {out}/results.json, {out}/distribution.png, {out}/videos/*.gif")
    return 0


def cmd_export(args) -> int:
    """Copy the trained toy artifacts (weights + configs, no optimiser state) into the package assets."""
    import json

    src, dst = Path(args.root), Path(args.dest)
    for a in ARTIFACTS:
        if dst.joinpath(a).exists():
            shutil.rmtree(dst / a)
        shutil.copytree(src / a, dst / a, ignore=shutil.ignore_patterns("*.pt"))
    shutil.copy(src / "goals.pt", dst / "goals.pt")
    settings = {"latent_scale": args.latent_scale, "sigma": args.sigma, "classifier_scale": args.classifier_scale,
                "source": str(src)}
    (dst / "settings.json").write_text(json.dumps(settings, indent=2) + "\n")
    print(f"exported {src} -> {dst}")
    return 0


def add_commands(subparsers) -> None:
    p = subparsers.add_parser("demo", help="run the touch-cubes toy end to end on the shipped models")
    p.add_argument("--out", default="out/demo")
    p.add_argument("--target", default="blue", help="colour to steer toward: blue, red, green or yellow")
    p.add_argument("--rollouts", type=int, default=100, help="rollouts per method (same scenes for each)")
    p.add_argument("--seed-base", type=int, default=500_000)
    p.add_argument("--models", default=str(ASSETS), help="directory of the toy artifacts")
    p.add_argument("--threads", type=int, default=0)
    p.add_argument("--resume", action="store_true", help="keep finished runs already in --out")
    p.set_defaults(func=cmd_demo)
    p = subparsers.add_parser("touchcubes-export", help="copy trained toy models into the package assets (for the demo)")
    p.add_argument("--root", default="runs/touchcubes")
    p.add_argument("--dest", default=str(ASSETS))
    p.add_argument("--latent-scale", type=float, required=True)
    p.add_argument("--sigma", type=float, required=True)
    p.add_argument("--classifier-scale", type=float, required=True)
    p.set_defaults(func=cmd_export)
