"""`dynaguide playtable-train | -diagnose | -eval | -validate | -export | -demo | -distill`: the play-table commands."""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from pathlib import Path

from ...envs.playtable.config import BEHAVIOURS
from ...threads import set_threads
from . import distill
from .config import DEFAULT_STAGES, DYNAMICS_STAGES, ENCODER_KINDS, METHODS as RUN_METHODS, STAGES

SHIPPED = Path(__file__).resolve().parents[2] / "assets" / "playtable"
SETTINGS = ("scale", "sigma", "repeats", "demo_targets")  # what playtable-validate chooses and the rest read


def cmd_train(args) -> int:
    from .config import PlayTablePipelineConfig
    from .pipeline import run_pipeline

    set_threads(args.threads)
    root = Path(args.root)
    cfg = PlayTablePipelineConfig.tiny(str(root)) if args.tiny else PlayTablePipelineConfig(root=str(root))
    if args.encoder == "dino":
        cfg.encoder = dataclasses.replace(
            cfg.encoder,
            kind="dino",
            pretrained=args.dino_weights,
            image_size=args.dino_image_size,
            pool=args.dino_pool,
        )
    elif args.dino_weights is not None:
        raise ValueError("--dino-weights is used with --encoder dino only; add --encoder dino.")
    if cfg.differs_from_saved():
        raise ValueError(
            f"{root} was built with other pipeline settings (pipeline.json); pass another --root "
            "or the same settings (--tiny or not) to resume."
        )
    if not (root / "pipeline.json").exists() and root.exists() and any(root.iterdir()):
        raise FileExistsError(
            f"--root {root} exists and was not written by playtable-train; pass an empty or new directory."
        )
    t0 = time.time()
    seconds = run_pipeline(cfg, progress=not args.quiet, stages=tuple(args.stages))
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

    if not args.seek:
        return [PlayTableRun("base")]  # the base policy's own distribution on unconstrained resets
    runs = []
    for b in args.seek:  # each target on resets where it is possible, per method
        for m in args.methods:
            if m == "base":
                runs.append(PlayTableRun(f"base-{b}", reset_target=b))
            elif m == "dynaguide":
                runs.append(
                    PlayTableRun(
                        f"dynaguide-{b}",
                        "dynaguide",
                        (b,),
                        scale=args.scale,
                        sigma=args.sigma,
                        repeats=args.repeats,
                        mode=args.mode,
                        reset_target=b,
                    )
                )
            elif m == "rank":
                runs.append(
                    PlayTableRun(
                        f"rank{args.num_samples}-{b}",
                        "rank",
                        (b,),
                        sigma=args.sigma,
                        num_samples=args.num_samples,
                        reset_target=b,
                    )
                )
            else:
                scale = {"itps": args.itps_scale, "cfg": args.cfg_scale}.get(m, 0.0)
                runs.append(
                    PlayTableRun(
                        f"{m}-{b}", m, (b,), scale=scale, reset_target=b, repeats=args.repeats if m == "itps" else 1
                    )
                )
    return runs


def cmd_eval(args) -> int:
    from ...outdir import check_out_dir
    from .pipeline import PlayTableModels
    from .runs import evaluate

    set_threads(args.threads)
    check_out_dir(args.out, resume=args.resume, overwrite=args.overwrite)
    if args.settings:  # the validated choice, read rather than retyped
        chosen = read_settings(Path(args.settings))
        args.scale = chosen["scale"] if args.scale is None else args.scale
        args.sigma, args.repeats = chosen["sigma"], chosen["repeats"]
    if args.scale is None and "dynaguide" in args.methods and args.seek:
        raise ValueError("DynaGuide runs need a scale: pass --settings <validation settings.json> or --scale.")
    models = PlayTableModels.load(args.root)
    path = evaluate(
        models,
        _runs(args),
        args.out,
        args.rollouts,
        args.seed_base,
        args.num_envs,
        video_runs=set(args.video_runs),
        command="dynaguide " + " ".join(sys.argv[1:]),
    )
    print((Path(args.out) / "results.md").read_text())
    print(f"wrote {path}")
    return 0


def cmd_diagnose(args) -> int:
    from ...atomic import atomic_write_bytes, atomic_write_json
    from .diagnostics import dynamics_report, report_markdown
    from .pipeline import PlayTableModels

    set_threads(args.threads)
    models = PlayTableModels.load(args.root)
    if models.dynamics is None:
        raise FileNotFoundError(f"no dynamics model under {args.root}: run `dynaguide playtable-train` first.")
    grid = tuple((d, s, k) for d in ("euclidean", "squared") for s in args.grid_sigmas for k in args.grid_goals)
    report = dynamics_report(models, args.sigma, distance=args.distance, grid=grid, stage=args.dynamics)
    out = Path(args.out or Path(args.root) / args.dynamics)
    atomic_write_json(out / "diagnostics.json", report)
    atomic_write_bytes(out / "diagnostics.md", report_markdown(report).encode())
    print(report_markdown(report))
    return 0


def cmd_demo(args) -> int:
    from ...outdir import check_out_dir
    from .pipeline import PlayTableModels
    from .runs import PlayTableRun, evaluate

    set_threads(args.threads)
    out = check_out_dir(args.out, resume=args.resume, overwrite=args.overwrite)
    models_dir = Path(args.models)
    settings = read_settings(models_dir / "settings.json")
    models = PlayTableModels.load(models_dir)
    runs = []
    for b in settings["demo_targets"]:  # the same resets (the target's part where it is possible) with and without
        runs.append(PlayTableRun(f"base-{b}", reset_target=b))
        runs.append(PlayTableRun.validated(f"dynaguide-{b}", "dynaguide", b, settings))
    evaluate(
        models,
        runs,
        out,
        args.rollouts,
        num_envs=args.rollouts,
        video_runs={r.name for r in runs},
        command="dynaguide " + " ".join(sys.argv[1:]),
    )
    print((out / "results.md").read_text())
    print(f"wrote {out}/results.json, distribution.png and videos/")
    return 0


def cmd_validate(args) -> int:
    """Grid over the guidance scale on validation resets (disjoint from evaluation); writes the choice."""
    from ...atomic import atomic_write_json
    from ...outdir import check_out_dir
    from .pipeline import PlayTableModels
    from .runs import VALIDATION_SEEDS, PlayTableRun, evaluate

    set_threads(args.threads)
    out = check_out_dir(args.out, resume=args.resume, overwrite=args.overwrite)
    models = PlayTableModels.load(args.root)
    runs = [
        PlayTableRun(
            f"dynaguide-{b}-s{s:g}", "dynaguide", (b,), scale=s, sigma=args.sigma, repeats=args.repeats, reset_target=b
        )
        for b in args.targets
        for s in args.scales
    ]
    evaluate(
        models,
        runs,
        out,
        args.rollouts,
        VALIDATION_SEEDS,
        args.num_envs,
        video_runs=set(),
        command="dynaguide " + " ".join(sys.argv[1:]),
    )
    from ...eval import ResultsFile

    rows = ResultsFile(out / "results.json").rows
    mean = {
        s: sum(rows[f"dynaguide-{b}-s{s:g}"]["success"] for b in args.targets) / len(args.targets) for s in args.scales
    }
    best = max(args.scales, key=lambda s: (mean[s], -s))  # ties: the gentler scale
    settings = {
        "scale": best,
        "sigma": args.sigma,
        "repeats": args.repeats,
        "demo_targets": list(args.targets),
        "mean_success_by_scale": {f"{s:g}": m for s, m in mean.items()},
        "validation_seeds": VALIDATION_SEEDS,
        "rollouts": args.rollouts,
        "source": "dynaguide " + " ".join(sys.argv[1:]),
    }
    atomic_write_json(out / "settings.json", settings)
    print((out / "results.md").read_text())
    print(json.dumps(settings, indent=1))
    return 0


def read_settings(path: Path) -> dict:
    """Guidance settings written by playtable-validate (or shipped beside the models by playtable-export)."""
    fix = "pass the settings.json `dynaguide playtable-validate` wrote, or re-export the models"
    if not path.is_file():
        raise FileNotFoundError(f"no settings file at '{path}': {fix}.")
    try:
        settings = json.loads(path.read_text())
    except json.JSONDecodeError as error:
        raise ValueError(f"'{path}' is not valid JSON ({error}); {fix}.") from error
    missing = [k for k in SETTINGS if k not in settings] if isinstance(settings, dict) else list(SETTINGS)
    if missing:
        raise ValueError(f"'{path}' lacks {missing}; {fix}.")
    unknown = [b for b in settings["demo_targets"] if b not in BEHAVIOURS]
    if unknown:
        raise ValueError(f"'{path}': unknown demo targets {unknown}; expected behaviours from {BEHAVIOURS}.")
    return settings


def cmd_export(args) -> int:
    """Copy the trained play-table artifacts (weights + configs, no optimiser state) and settings to ``--dest``."""
    from ...artifact import read_artifact, save_artifact
    from ...atomic import atomic_write_bytes, atomic_write_json
    from ...outdir import check_out_dir
    from .pipeline import GOAL_KINDS, PlayTableModels

    src, dst = Path(args.root), Path(args.dest)
    if src.resolve() == dst.resolve():
        raise ValueError(f"--root and --dest are the same directory ({src}); pass another --dest.")
    check_out_dir(dst, overwrite=args.overwrite, option="--dest")
    models = PlayTableModels.load(src)  # every model loads and fits its config
    if models.dynamics is None or not models.goal_images:
        raise FileNotFoundError(
            f"'{src}' has no dynamics model or goals.npz yet; finish `dynaguide playtable-train` first."
        )
    settings = read_settings(Path(args.settings))
    copies = [(a, *read_artifact(src / a)) for a in ("encoder", "policy/model", "dynamics/model")]
    for a, meta, state in copies:  # all checked: now write
        save_artifact(dst / a, meta["kind"], meta["config"], state, meta.get("data_fingerprint"), meta.get("extra"))
    for name in GOAL_KINDS.values():  # the demo finals always; the underspecified renders when built
        if (src / name).exists():
            atomic_write_bytes(dst / name, (src / name).read_bytes())
    config = models.config.to_dict()
    config["root"] = "."
    atomic_write_json(dst / "pipeline.json", config)
    atomic_write_json(
        dst / "settings.json", {k: settings[k] for k in SETTINGS} | {"source": settings.get("source", "")}
    )
    print(f"exported {src} -> {dst}")
    return 0


def _output_options(p, threads) -> None:
    """--threads and the --out rule's --resume / --overwrite, shared by every command that writes results."""
    p.add_argument(
        "--threads", type=threads, default=0, help="torch threads (0: the cores the load average leaves free)"
    )
    p.add_argument("--resume", action="store_true", help="keep finished runs already in --out")
    p.add_argument("--overwrite", action="store_true", help="replace the files this command writes in --out")


def add_commands(subparsers) -> None:
    from ...argtypes import finite_float, nonneg_int, positive_float, positive_int, threads
    from ...guidance import GoalSet

    p = subparsers.add_parser(
        "playtable-train", help="collect play data; train the encoder, base policy and dynamics model"
    )
    p.add_argument("--root", default="runs/playtable", help="directory for data and artifacts (resumed if it exists)")
    p.add_argument("--tiny", action="store_true", help="test-size pipeline (seconds)")
    p.add_argument(
        "--stages",
        nargs="+",
        choices=STAGES,
        default=list(DEFAULT_STAGES),
        help="stages to run (finished ones are skipped). The dynamics stage needs only the policy's "
        "first checkpoint (its action normalisation), so it can run beside the policy in a second "
        "process: `--stages dynamics` once policy/model exists",
    )
    p.add_argument(
        "--encoder",
        choices=ENCODER_KINDS,
        default="autoencoder",
        help="φ: the autoencoder trained here (default), or the paper's DINOv2 tokens from --dino-weights",
    )
    p.add_argument("--dino-weights", default=None, help="--encoder dino: a local DINOv2 directory (HF format)")
    p.add_argument("--dino-image-size", type=positive_int, default=224, help="--encoder dino: input side (×14)")
    p.add_argument("--dino-pool", type=positive_int, default=1, help="--encoder dino: average-pool the patch grid")
    p.add_argument(
        "--threads", type=threads, default=0, help="torch threads (0: the cores the load average leaves free)"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_train)

    p = subparsers.add_parser("playtable-eval", help="base policy and DynaGuide on seeded play-table resets")
    p.add_argument("--root", default="runs/playtable")
    p.add_argument("--out", required=True, help="results directory (resumed per run)")
    p.add_argument(
        "--seek",
        nargs="*",
        default=[],
        choices=BEHAVIOURS,
        help="targets: per target, base and DynaGuide on resets where it is possible (none: the base policy alone)",
    )
    p.add_argument(
        "--methods",
        nargs="+",
        default=["base", "dynaguide"],
        choices=list(RUN_METHODS),
        help="base, dynaguide, or baselines: rank (N samples, best by Eq. 2), itps (position guidance), "
        "gc / gc-her / cfg (goal-conditioned policies: `playtable-train --stages gc gc_her`)",
    )
    p.add_argument(
        "--num-samples", type=positive_int, default=4, help="N of rank (4: DynaGuide's M = 4 denoiser calls)"
    )
    p.add_argument("--itps-scale", type=finite_float, default=0.0, help="λ of itps (choose it on validation resets)")
    p.add_argument("--cfg-scale", type=finite_float, default=1.0, help="w of cfg (choose it on validation resets)")
    p.add_argument("--scale", type=finite_float, default=None, help="guidance scale s (Eq. 3); default: --settings")
    p.add_argument("--settings", default=None, help="a playtable-validate settings.json (scale, sigma, repeats)")
    p.add_argument("--sigma", type=positive_float, default=GoalSet.sigma, help="soft-min temperature σ (Eq. 2)")
    p.add_argument("--repeats", type=positive_int, default=4, help="M of Algorithm 1")
    p.add_argument("--mode", default="renoise", choices=["renoise", "repeat", "langevin"])
    p.add_argument("--rollouts", type=positive_int, default=200)
    p.add_argument("--num-envs", type=positive_int, default=50)
    p.add_argument("--seed-base", type=nonneg_int, default=9_000_000, help="reset seeds (validation: 7000000)")
    p.add_argument("--video-runs", nargs="*", default=[], help="runs that get a GIF of their first 4 rollouts")
    _output_options(p, threads)
    p.set_defaults(func=cmd_eval)

    p = subparsers.add_parser("playtable-validate", help="choose the guidance scale on validation resets")
    p.add_argument("--root", default="runs/playtable")
    p.add_argument("--out", required=True, help="e.g. results/playtable/validation")
    p.add_argument("--targets", nargs="+", choices=BEHAVIOURS, required=True)
    p.add_argument("--scales", nargs="+", type=finite_float, required=True)
    p.add_argument("--sigma", type=positive_float, default=GoalSet.sigma)
    p.add_argument("--repeats", type=positive_int, default=4)
    p.add_argument("--rollouts", type=positive_int, default=40)
    p.add_argument("--num-envs", type=positive_int, default=40)
    _output_options(p, threads)
    p.set_defaults(func=cmd_validate)

    p = subparsers.add_parser("playtable-diagnose", help="dynamics diagnostics per behaviour and goal retrieval")
    p.add_argument("--root", default="runs/playtable")
    p.add_argument("--sigma", type=positive_float, default=GoalSet.sigma)
    p.add_argument("--distance", choices=["euclidean", "squared"], default="euclidean")
    p.add_argument("--grid-sigmas", nargs="*", type=positive_float, default=[], help="also measure these σ ...")
    p.add_argument("--grid-goals", nargs="*", type=positive_int, default=[20], help="... with these goal-set sizes")
    p.add_argument(
        "--dynamics",
        default="dynamics",
        choices=DYNAMICS_STAGES,
        help="which dynamics model (an ablation's too)",
    )
    p.add_argument("--out", default=None, help="default: <root>/<dynamics>")
    p.add_argument("--threads", type=threads, default=0)
    p.set_defaults(func=cmd_diagnose)

    p = subparsers.add_parser(
        "playtable-demo", help="steer the shipped play-table policy toward two behaviours (minutes)"
    )
    p.add_argument(
        "--out", default="runs/playtable-demo", help="output directory (runs/: what commands write by default)"
    )
    p.add_argument(
        "--models", default=str(SHIPPED), help="directory of the play-table models (default: the shipped ones)"
    )
    p.add_argument("--rollouts", type=positive_int, default=50)
    _output_options(p, threads)
    p.set_defaults(func=cmd_demo)

    p = subparsers.add_parser("playtable-export", help="copy trained play-table models and settings to a directory")
    p.add_argument("--root", default="runs/playtable")
    p.add_argument(
        "--dest", required=True, help="e.g. src/dynaguide/assets/playtable (refused if non-empty, unless --overwrite)"
    )
    p.add_argument(
        "--settings", required=True, help="JSON with scale, sigma, repeats, demo_targets (the validation output)"
    )
    p.add_argument("--overwrite", action="store_true")
    p.set_defaults(func=cmd_export)
    distill.add_command(subparsers)
