"""`dynaguide playtable-distill`: DynaGuide toward one play-table behaviour, distilled into a copy of the base policy.

    record     <out>/steered.hdf5   DynaGuide-steered rollouts (Exp 1's goal set, the validated s, σ, M) from
                                    resets RECORD_SEEDS+ where the target is possible, kept where the target
                                    is the first behaviour
    fine-tune  <out>/policy/        the base policy fine-tuned on them, on the stack's frozen features
                                    (φ of the recorded frames, as the base policy was trained)
    evaluate   <out>/results.json   base, distilled and DynaGuide on Exp 1's evaluation resets of the target,
                                    with the policy time per chunk of each (the distilled one costs the base's)

The recording resets (``RECORD_SEEDS``) are disjoint from the validation (7000000+) and evaluation
(9000000+) resets. Every stage resumes; ``--reuse results/playtable/exp1/results.json`` takes the base
and DynaGuide rows from Exp 1 where their provenance matches (same models, resets, settings).
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from ...policy.distill import FINE_TUNE

RECORD_SEEDS = 5_000_000


def distill_runs(target: str, settings: dict):
    """The base run, the distilled one (the base method on the distilled policy) and the steered one."""
    from .runs import PlayTableRun

    return (
        PlayTableRun(f"base-{target}", reset_target=target),
        PlayTableRun(f"distilled-{target}", reset_target=target),
        PlayTableRun.validated(f"dynaguide-{target}", "dynaguide", target, settings),
    )


def recorded_features(models, out: Path, progress: bool = True):
    """Training windows of the recorded episodes with φ of their frames attached (the policy's view)."""
    import torch

    from ...policy.distill import RECORDED
    from .pipeline import feature_windows, windows

    cfg = dataclasses.replace(models.config, root=str(out))
    frames = windows(cfg, RECORDED).load()["image"]
    tokens = models.encoder.encode_numpy(frames, batch_size=256, progress=progress, desc="features steered")
    return feature_windows(cfg, torch.from_numpy(tokens), RECORDED)


def cmd_distill(args) -> int:
    from ...envs.playtable.config import BEHAVIOURS
    from ...envs.playtable.vec_env import PlayTableVecEnv
    from ...policy.distill import distill_policy, record_steered
    from ...threads import set_threads
    from ...training import TrainConfig
    from .commands import SHIPPED, read_settings
    from .pipeline import PlayTableModels, drop_pixels, env_config
    from .runs import EVALUATION_SEEDS, evaluate, make_runner, summarise

    if args.target not in BEHAVIOURS:
        raise ValueError(f"--target must be one of {list(BEHAVIOURS)}, got {args.target!r}.")
    set_threads(args.threads)
    settings = read_settings(Path(args.settings) if args.settings else SHIPPED / "settings.json")
    models = PlayTableModels.load(args.root)
    if models.dynamics is None or not models.goal_images:
        raise FileNotFoundError(
            f"--root {args.root} has no dynamics model or goal images: `dynaguide playtable-train --root {args.root}`."
        )
    base_run, distilled_run, steered_run = distill_runs(args.target, settings)
    out = Path(args.out)
    seeds = list(range(RECORD_SEEDS, RECORD_SEEDS + args.record_rollouts))
    scene = env_config(models.config)
    env = PlayTableVecEnv(min(args.num_envs, len(seeds)), scene)
    try:
        env.set_targets(args.target)
        summary = record_steered(
            env,
            make_runner(models, steered_run),
            seeds,
            (args.target,),
            out,
            "playtable",
            {**dataclasses.asdict(scene), "reset_target": args.target},
        )
    finally:
        env.close()
    print(f"recorded {summary['kept']} of {summary['rollouts']} steered rollouts reaching {args.target}")
    distilled = distill_policy(
        models.policy,
        lambda reader: recorded_features(models, out),
        drop_pixels,
        TrainConfig(**{**FINE_TUNE, "steps": args.steps}),
        out,
    )
    command = "dynaguide " + " ".join(sys.argv[1:])
    common = dict(
        n_rollouts=args.rollouts,
        seed_base=EVALUATION_SEEDS,
        num_envs=args.num_envs,
        command=command,
        reuse=[Path(p) for p in args.reuse],
        compact=True,
        summary=False,  # one summary of the three rows below, not one per call
    )
    evaluate(models, [base_run, steered_run], out, video_runs=set(), **common)
    evaluate(
        dataclasses.replace(models, policy=distilled), [distilled_run], out, video_runs={distilled_run.name}, **common
    )
    names = [base_run.name, distilled_run.name, steered_run.name]
    summarise(out, names, title="play table: base, distilled, DynaGuide")
    print((out / "results.md").read_text())
    return 0


def add_command(subparsers) -> None:
    from ...argtypes import positive_int, threads

    p = subparsers.add_parser(
        "playtable-distill", help="distil DynaGuide toward one behaviour into a copy of the play table's base policy"
    )
    p.add_argument("--root", default="runs/playtable", help="the trained play-table stack (`playtable-train`)")
    p.add_argument("--target", default="door_left", help="the behaviour to distil (an Exp 1 target, e.g. door_left)")
    p.add_argument(
        "--out", default="runs/playtable-distill", help="recorded rollouts, distilled policy, results (resumed)"
    )
    p.add_argument("--settings", default=None, help="DynaGuide's validated settings.json (default: the shipped one)")
    p.add_argument(
        "--record-rollouts", type=positive_int, default=200, help=f"steered rollouts recorded (resets {RECORD_SEEDS}+)"
    )
    p.add_argument("--steps", type=positive_int, default=FINE_TUNE["steps"], help="fine-tuning steps")
    p.add_argument("--rollouts", type=positive_int, default=100, help="evaluation resets (9000000+)")
    p.add_argument("--num-envs", type=positive_int, default=100)
    p.add_argument(
        "--reuse",
        nargs="*",
        default=[],
        help="results.json files whose matching base / DynaGuide rows are taken as they are",
    )
    p.add_argument("--threads", type=threads, default=0)
    p.set_defaults(func=cmd_distill)
