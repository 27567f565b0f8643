"""`dynaguide playtable-train | playtable-eval | playtable-diagnose | playtable-demo`."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from ...envs.playtable.config import BEHAVIOURS

SHIPPED = Path(__file__).resolve().parents[2] / "assets" / "playtable"


def _threads(n: int) -> None:
    if n < 0:
        raise ValueError(f"--threads must be >= 0 (0: torch's default), got {n}.")
    if n:
        import torch

        torch.set_num_threads(n)


def cmd_train(args) -> int:
    from .config import PlayTablePipelineConfig
    from .pipeline import run_pipeline

    _threads(args.threads)
    root = Path(args.root)
    cfg = PlayTablePipelineConfig.tiny(str(root)) if args.tiny else PlayTablePipelineConfig(root=str(root))
    if (root / "pipeline.json").exists():
        saved = PlayTablePipelineConfig.load(root)
        saved.root = str(root)
        if saved.to_dict() != cfg.to_dict():
            raise ValueError(f"{root} was built with other pipeline settings (pipeline.json); pass another --root "
                             "or the same settings (--tiny or not) to resume.")
    elif root.exists() and any(root.iterdir()):
        raise FileExistsError(f"--root {root} exists and was not written by playtable-train; pass an empty or new directory.")
    t0 = time.time()
    seconds = run_pipeline(cfg, progress=not args.quiet)
    seconds["total"] = time.time() - t0
    log = root / "train_times.json"
    history = json.loads(log.read_text()) if log.exists() else []
    history.append(seconds)
    from ...atomic import atomic_write_json

    atomic_write_json(log, history)
    print(json.dumps(seconds, indent=1))
    return 0


def _runs(args):
    from .runs import PlayTableRun

    runs = [PlayTableRun("base")]
    for b in args.seek:
        runs.append(PlayTableRun(f"dynaguide-{b}", "dynaguide", (b,), scale=args.scale, sigma=args.sigma,
                                 repeats=args.repeats, mode=args.mode))
    return runs


def cmd_eval(args) -> int:
    from .pipeline import PlayTableModels
    from .runs import evaluate

    _threads(args.threads)
    if args.rollouts < 1 or args.num_envs < 1:
        raise ValueError("--rollouts and --num-envs must be >= 1.")
    models = PlayTableModels.load(args.root)
    path = evaluate(models, _runs(args), args.out, args.rollouts, args.seed_base, args.num_envs,
                    video_runs=set(args.video_runs), command="dynaguide " + " ".join(sys.argv[1:]))
    print((Path(args.out) / "results.md").read_text())
    print(f"wrote {path}")
    return 0


def cmd_diagnose(args) -> int:
    from ...atomic import atomic_write_bytes, atomic_write_json
    from .diagnostics import dynamics_report, report_markdown
    from .pipeline import PlayTableModels

    _threads(args.threads)
    models = PlayTableModels.load(args.root)
    if models.dynamics is None:
        raise FileNotFoundError(f"no dynamics model under {args.root}: run `dynaguide playtable-train` first.")
    report = dynamics_report(models, args.sigma)
    out = Path(args.out or Path(args.root) / "dynamics")
    atomic_write_json(out / "diagnostics.json", report)
    atomic_write_bytes(out / "diagnostics.md", report_markdown(report).encode())
    print(report_markdown(report))
    return 0


def cmd_demo(args) -> int:
    from .pipeline import PlayTableModels
    from .runs import PlayTableRun, evaluate

    _threads(args.threads)
    out = Path(args.out)
    if out.exists() and any(out.iterdir()) and not (out / "results.json").exists():
        raise FileExistsError(f"--out {out} is a non-empty directory this demo did not write; pass a new one.")
    settings = json.loads((SHIPPED / "settings.json").read_text())
    models = PlayTableModels.load(args.root or SHIPPED)
    runs = [PlayTableRun("base")] + [
        PlayTableRun(f"dynaguide-{b}", "dynaguide", (b,), scale=settings["scale"], sigma=settings["sigma"],
                     repeats=settings["repeats"]) for b in settings["demo_targets"]]
    evaluate(models, runs, out, args.rollouts, num_envs=args.rollouts, video_runs={r.name for r in runs},
             command="dynaguide " + " ".join(sys.argv[1:]))
    print((out / "results.md").read_text())
    print(f"wrote {out}/results.json, distribution.png and videos/")
    return 0


def add_commands(subparsers) -> None:
    p = subparsers.add_parser("playtable-train", help="collect play data; train the encoder, base policy and dynamics model")
    p.add_argument("--root", default="runs/playtable", help="directory for data and artifacts (resumed if it exists)")
    p.add_argument("--tiny", action="store_true", help="test-size pipeline (seconds)")
    p.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_train)

    p = subparsers.add_parser("playtable-eval", help="base policy and DynaGuide on seeded play-table resets")
    p.add_argument("--root", default="runs/playtable")
    p.add_argument("--out", required=True, help="results directory (resumed per run)")
    p.add_argument("--seek", nargs="*", default=[], choices=BEHAVIOURS, help="one DynaGuide run per behaviour")
    p.add_argument("--scale", type=float, default=1.0)
    p.add_argument("--sigma", type=float, default=1.0)
    p.add_argument("--repeats", type=int, default=4)
    p.add_argument("--mode", default="renoise", choices=["renoise", "repeat", "langevin"])
    p.add_argument("--rollouts", type=int, default=200)
    p.add_argument("--num-envs", type=int, default=50)
    p.add_argument("--seed-base", type=int, default=9_000_000, help="reset seeds (validation: 7000000)")
    p.add_argument("--video-runs", nargs="*", default=["base"])
    p.add_argument("--threads", type=int, default=0)
    p.set_defaults(func=cmd_eval)

    p = subparsers.add_parser("playtable-diagnose", help="dynamics diagnostics per behaviour and goal retrieval")
    p.add_argument("--root", default="runs/playtable")
    p.add_argument("--sigma", type=float, default=1.0)
    p.add_argument("--out", default=None, help="default: <root>/dynamics")
    p.add_argument("--threads", type=int, default=0)
    p.set_defaults(func=cmd_diagnose)

    p = subparsers.add_parser("playtable-demo", help="steer the shipped play-table policy toward two behaviours (minutes)")
    p.add_argument("--out", default="out/playtable-demo")
    p.add_argument("--root", default=None, help="models to use (default: the shipped ones)")
    p.add_argument("--rollouts", type=int, default=50)
    p.add_argument("--threads", type=int, default=0)
    p.set_defaults(func=cmd_demo)
