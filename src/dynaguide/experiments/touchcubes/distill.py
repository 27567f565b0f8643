"""`dynaguide distill`: DynaGuide toward one colour, distilled into a copy of the toy's base policy.

    record     <out>/steered.hdf5   DynaGuide-steered rollouts (scene goals) from seeds 600000+, kept
                                    where the first touch is the target colour
    fine-tune  <out>/policy/        the base policy fine-tuned on them (its loss, its normalisation)
    evaluate   <out>/results.json   base, distilled and DynaGuide on the evaluation scenes, with the
                                    policy time per chunk of each (the distilled one costs the base's)

The recorded scenes (``RECORD_SEEDS``) are disjoint from the evaluation (100000+), validation
(200000+), fresh (400000+) and demo (500000+) scenes. Every stage resumes.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from ...policy.distill import FINE_TUNE

RECORD_SEEDS = 600_000


def distill_runs(target: str, settings: dict):
    """The base run, the distilled one (the base method on the distilled policy) and the steered one."""
    from .runs import ToyRun, scene_dynaguide_run

    return ToyRun("base", "base"), ToyRun(f"distilled-{target}", "base"), scene_dynaguide_run(target, settings)


def cmd_distill(args) -> int:
    from ...envs.touchcubes import BEHAVIOURS, TouchCubesConfig, TouchCubesVecEnv
    from ...policy.distill import distill_policy, record_steered
    from ...threads import set_threads
    from ...training import TrainConfig
    from ..demo import ASSETS, horizon, read_settings
    from .config import FEATURE_KEY, ToyConfig, window_features
    from .pipeline import windows
    from .runs import ToyModels, evaluate, make_runner

    if args.target not in BEHAVIOURS:
        raise ValueError(f"--target must be one of {list(BEHAVIOURS)}, got {args.target!r}.")
    set_threads(args.threads)
    settings = read_settings(Path(args.settings) if args.settings else ASSETS / "settings.json")
    env_config = TouchCubesConfig(max_steps=horizon(settings))
    models = ToyModels.load(args.root)
    if FEATURE_KEY in models.policy.config.feature_keys:
        raise ValueError(
            f"--root '{args.root}': its policy observes pixels; distillation fine-tunes a state-observing toy policy "
            "(train one with touchcubes-train --observation state)."
        )
    base_run, distilled_run, steered_run = distill_runs(args.target, settings)
    out = Path(args.out)
    seeds = list(range(RECORD_SEEDS, RECORD_SEEDS + args.record_rollouts))
    summary = record_steered(
        TouchCubesVecEnv(min(args.num_envs, len(seeds)), env_config),
        make_runner(models, steered_run),
        seeds,
        (args.target,),
        out,
        "touchcubes",
        env_config.to_dict(),
    )
    print(f"recorded {summary['kept']} of {summary['rollouts']} steered rollouts reaching {args.target}")
    distilled = distill_policy(
        models.policy,
        lambda reader: windows(ToyConfig(root=str(out)), reader.path.name, history=models.policy.config.n_obs_steps),
        window_features,
        TrainConfig(**{**FINE_TUNE, "steps": args.steps}),
        out,
    )
    command = "dynaguide " + " ".join(sys.argv[1:])
    evaluate(
        models,
        [base_run] if args.no_steered_eval else [base_run, steered_run],
        out,
        args.rollouts,
        env_config=env_config,
        command=command,
        video_runs=set(),
        compact=True,
    )
    evaluate(
        dataclasses.replace(models, policy=distilled),
        [distilled_run],
        out,
        args.rollouts,
        env_config=env_config,
        command=command,
        video_runs={distilled_run.name},
        compact=True,
    )
    print((out / "results.md").read_text())
    return 0


def add_command(subparsers) -> None:
    from ...argtypes import positive_int, threads
    from ..demo import ASSETS

    p = subparsers.add_parser("distill", help="distil DynaGuide toward one colour into a copy of the toy's policy")
    p.add_argument("--root", default=str(ASSETS), help="the toy's models (default: the shipped ones)")
    p.add_argument("--target", default="blue", help="the colour to distil: blue, red, green or yellow")
    p.add_argument(
        "--out", default="runs/distill", help="recorded rollouts, the distilled policy and results (resumed)"
    )
    p.add_argument(
        "--settings", default=None, help="DynaGuide's settings and horizon (default: the shipped settings.json)"
    )
    p.add_argument(
        "--record-rollouts", type=positive_int, default=400, help=f"steered rollouts recorded (seeds {RECORD_SEEDS}+)"
    )
    p.add_argument("--steps", type=positive_int, default=FINE_TUNE["steps"], help="fine-tuning steps")
    p.add_argument("--rollouts", type=positive_int, default=200, help="evaluation scenes (seeds 100000+)")
    p.add_argument("--num-envs", type=positive_int, default=200)
    p.add_argument(
        "--no-steered-eval",
        action="store_true",
        help="evaluate only base and distilled (DynaGuide's row on the same scenes and settings is "
        "touchcubes-eval's dynaguide-scene-<target>)",
    )
    p.add_argument("--threads", type=threads, default=0)
    p.set_defaults(func=cmd_distill)
