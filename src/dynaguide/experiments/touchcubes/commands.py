"""`dynaguide touchcubes-train` and `dynaguide touchcubes-eval` (and `touchcubes-validate`, from ``validation.py``)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from ...artifact import WEIGHTS, read_meta
from ...baselines.gc import GOAL_MODES  # training steps "gc" / "gc_her"; method -> network
from ...envs.touchcubes import ScriptedReacherConfig, TouchCubesConfig
from ...guidance.goal_bank import FILE as GOALS_FILE, save_goal_bank
from ...policy import load_policy
from ...threads import set_threads
from ...train_state import STATE_FILE, check_no_legacy, read_train_info
from . import distill, validation
from .config import OBSERVATIONS, ToyConfig
from .pipeline import (
    DEFAULT_TRAIN_STEPS,
    TRAIN_STEPS,
    step_done,
    encoder_done,
    collect,
    goal_latents,
    load_toy_encoder,
    train_classifier,
    train_encoder,
    train_goal_policy,
    train_toy_dynamics,
    train_toy_policy,
)
from .runs import TOY_METHODS, ToyModels, baseline_runs, default_runs, evaluate


def cmd_train(args) -> int:
    """Run the whole toy training pipeline (each step skipped when its artifact exists; all resumable)."""
    unknown = [s for s in args.steps if s not in TRAIN_STEPS]
    if unknown:
        raise ValueError(f"--steps: unknown steps {unknown}; choose from {list(TRAIN_STEPS)}.")
    set_threads(args.threads)
    expert = ScriptedReacherConfig(
        max_control_points=args.expert_control_points, normal_offset=args.expert_normal_offset
    )
    cfg = ToyConfig(
        root=args.root,
        train_episodes=args.train_episodes,
        n_obs_steps=args.n_obs_steps,
        expert=expert,
        observation=args.observation,
        down_dims=tuple(args.down_dims),
        policy=dataclasses.replace(ToyConfig().policy, steps=args.policy_steps),
    )
    if Path(args.root).exists() and not Path(args.root).is_dir():
        raise FileExistsError(f"--root '{args.root}' is a file; pass a directory.")
    # every saved state is checked before any work, so a bad or legacy file fails in a second, not after collecting
    for name in ("policy", "classifier", "dynamics"):
        step_done(cfg, name)
    _check_trained_policy(cfg)
    from ...encoders.autoencoder import LEGACY_STATE_FILE as OLD, training_dir

    if (cfg.path("encoder") / OLD).exists():
        check_no_legacy(cfg.path("encoder"))
    if (training_dir(cfg.path("encoder")) / STATE_FILE).exists():
        read_train_info(training_dir(cfg.path("encoder")) / STATE_FILE)
    from accelerate import PartialState

    process = PartialState()  # under `accelerate launch`: one writer for the data, the others wait for it
    with process.main_process_first():
        collect(cfg)
    if "encoder" in args.steps and not encoder_done(cfg):
        train_encoder(cfg)  # first: a pixel-observing policy sees through it
    if "policy" in args.steps and not step_done(cfg, "policy"):
        pixels = cfg.observation == "pixels"
        if pixels and not encoder_done(cfg):
            raise ValueError(f"--observation pixels: '{args.root}' has no trained encoder; add 'encoder' to --steps.")
        train_toy_policy(cfg, load_toy_encoder(cfg) if pixels else None)
    needs_policy = "classifier" in args.steps or "dynamics" in args.steps  # both learn in the policy's action space
    policy = load_policy(cfg.path("policy") / "model") if needs_policy else None
    if "classifier" in args.steps and not step_done(cfg, "classifier"):
        train_classifier(cfg, policy)
    if "dynamics" in args.steps:
        encoder = load_toy_encoder(cfg)
        if not step_done(cfg, "dynamics"):
            train_toy_dynamics(cfg, policy, encoder)
        if process.is_main_process:
            save_goal_bank(cfg.path(GOALS_FILE), goal_latents(cfg, encoder))
    for step in GOAL_MODES:
        if step in args.steps and not step_done(cfg, step):
            train_goal_policy(cfg, load_toy_encoder(cfg), step)
    return 0


def _check_trained_policy(cfg: ToyConfig) -> None:
    """A root's trained policy must be the one asked for (history, width): resuming, or training the classifier,
    dynamics model or goal policies beside another, would mix two. Read from its header, before any work."""
    model = cfg.path("policy") / "model"
    if not (model / WEIGHTS).exists():
        return
    trained = read_meta(model, "policy")["config"]
    for flag, field in (("--n-obs-steps", "n_obs_steps"), ("--down-dims", "down_dims")):
        asked, had = _as_flag(getattr(cfg, field)), _as_flag(trained[field])
        if asked != had:
            raise ValueError(
                f"{flag} {asked}: the policy in '{cfg.root}' was trained with {had}; pass {flag} {had} or a new --root."
            )


def _as_flag(value) -> str:
    """A config value as it is typed on the command line (``[48, 96]`` -> ``"48 96"``)."""
    return " ".join(map(str, value)) if isinstance(value, (list, tuple)) else str(value)


def cmd_evaluate(args) -> int:
    set_threads(args.threads)
    models = ToyModels.load(args.root)
    from ..demo import ASSETS, horizon, read_settings

    settings = read_settings(Path(args.settings) if args.settings else ASSETS / "settings.json")
    chosen = {
        k: settings[k] if getattr(args, k) is None else getattr(args, k)
        for k in ("classifier_scale", "latent_scale", "sigma")
    }
    own = default_runs(**chosen)
    validated = baseline_settings()
    itps_scale = validated["itps"] if args.itps_scale is None else args.itps_scale
    cfg_scale = validated["cfg"] if args.cfg_scale is None else args.cfg_scale
    runs = own + baseline_runs(tuple(args.rank_samples), itps_scale, cfg_scale)
    if args.methods:
        runs = [r for r in runs if r.method in args.methods]
    elif not args.runs:
        runs = own
    if args.runs:
        unknown = [name for name in args.runs if name not in {r.name for r in runs}]
        if unknown:
            raise ValueError(f"--runs: unknown run names {unknown}; known: {[r.name for r in runs]}.")
        runs = [r for r in runs if r.name in args.runs]
    path = evaluate(
        models,
        runs,
        args.out,
        args.rollouts,
        args.seed_base,
        env_config=TouchCubesConfig(max_steps=args.max_steps or horizon(settings)),
        num_envs=args.num_envs,
        video_runs=set(args.video_runs),
        command="dynaguide " + " ".join(args.argv),
        compact=args.compact,
    )
    print((Path(args.out) / "results.md").read_text())
    print(f"wrote {path}")
    return 0


BASELINES_FILE = (
    "baselines.json"  # the baselines' validation output (scripts/touchcubes/validate_baselines.py), shipped
)


def baseline_settings(path: Path | None = None) -> dict[str, float]:
    """The baselines' knobs chosen on validation scenes: ``{"itps": λ, "cfg": w}`` from the shipped copy of
    ``results/touchcubes_validation/baselines/settings.json`` (read, never retyped)."""
    import json

    from ..demo import ASSETS

    path = path or ASSETS / BASELINES_FILE
    data = json.loads(path.read_text())
    return {method: float(data[method]["scale"]) for method in ("itps", "cfg")}


def add_commands(subparsers) -> None:
    import sys

    from ...argtypes import finite_float, nonneg_float, nonneg_int, positive_float, positive_int, threads

    p = subparsers.add_parser("touchcubes-train", help="train the toy's policy, classifier, encoder and dynamics model")
    p.add_argument(
        "--root", default="runs/touchcubes", help="directory for data and artifacts (resumed if it has them)"
    )
    p.add_argument(
        "--steps",
        nargs="+",
        default=list(DEFAULT_TRAIN_STEPS),
        help=f"which of {list(TRAIN_STEPS)} to train (default: {list(DEFAULT_TRAIN_STEPS)})",
    )
    p.add_argument(
        "--n-obs-steps",
        type=positive_int,
        default=ToyConfig.n_obs_steps,
        help="the policy's observation history in env steps (default: %(default)s, the shipped policy's)",
    )
    p.add_argument(
        "--down-dims",
        type=positive_int,
        nargs="+",
        default=list(ToyConfig.down_dims),
        help="the policy UNet's channel widths per level (default: %(default)s, the shipped policy's)",
    )
    p.add_argument(
        "--policy-steps",
        type=positive_int,
        default=ToyConfig().policy.steps,
        help="the policy's training steps (default: %(default)s, the shipped policy's budget; the learning-rate "
        "schedule spans them)",
    )
    p.add_argument(
        "--train-episodes",
        type=positive_int,
        default=ToyConfig.train_episodes,
        help="scripted demos the models train on (default: %(default)s, the shipped models')",
    )
    p.add_argument(
        "--observation",
        choices=OBSERVATIONS,
        default=ToyConfig.observation,
        help="what the base policy sees besides its position: the squares' layout (state, privileged) or "
        "the 64 px frame through the toy's frozen encoder (pixels) (default: %(default)s)",
    )
    p.add_argument(
        "--expert-control-points",
        type=int,
        choices=(0, 1, 2),
        default=ScriptedReacherConfig.max_control_points,
        help="the demos' paths: Bezier curves with up to this many random interior control points "
        "(0 = straight lines; default: %(default)s)",
    )
    p.add_argument(
        "--expert-normal-offset",
        type=nonneg_float,
        default=ScriptedReacherConfig.normal_offset,
        help="how far the control points sit off the straight line, as a fraction of its length "
        "(default: %(default)s; the expert widens it by itself when a square blocks the way)",
    )
    p.add_argument(
        "--threads", type=threads, default=0, help="torch threads (0: the cores the load average leaves free)"
    )
    p.set_defaults(func=cmd_train)
    p = subparsers.add_parser("touchcubes-eval", help="evaluate base / classifier / DynaGuide steering on the toy")
    p.add_argument("--root", default="runs/touchcubes")
    p.add_argument(
        "--out",
        default="results/touchcubes",
        help="results directory; rows whose settings or models differ from this request are recomputed",
    )
    p.add_argument("--rollouts", type=positive_int, default=200)
    p.add_argument("--num-envs", type=positive_int, default=200)
    p.add_argument(
        "--seed-base",
        type=nonneg_int,
        default=100_000,
        help="scene seeds are seed_base + i (validation: use another base)",
    )
    p.add_argument(
        "--settings",
        default=None,
        help="guidance settings JSON (latent_scale, sigma, classifier_scale); default: the shipped models' "
        "settings.json, chosen on validation scenes (dynaguide touchcubes-validate)",
    )
    p.add_argument("--classifier-scale", type=finite_float, help="overrides --settings")
    p.add_argument("--latent-scale", type=finite_float, help="DynaGuide's s; overrides --settings")
    p.add_argument(
        "--max-steps",
        type=positive_int,
        help="episode horizon; overrides --settings' max_steps (the env's default if it has none)",
    )
    p.add_argument("--sigma", type=positive_float, help="σ of Eq. 2; overrides --settings")
    p.add_argument(
        "--methods",
        nargs="*",
        choices=TOY_METHODS,
        help="only runs of these methods (default: the toy's own runs — base, classifier, dynaguide — "
        "and, with --runs, any named run)",
    )
    p.add_argument(
        "--rank-samples",
        nargs="+",
        type=positive_int,
        default=[4, 16],
        help="N of the rank baseline (one run per N; 4 = DynaGuide's M = 4 denoiser calls)",
    )
    p.add_argument(
        "--itps-scale", type=finite_float, default=None, help="λ of position guidance (default: the validated one)"
    )
    p.add_argument(
        "--cfg-scale",
        type=finite_float,
        default=None,
        help="w of classifier-free guidance (default: the validated one)",
    )
    p.add_argument("--runs", nargs="*", help="only these run names")
    p.add_argument(
        "--compact",
        action="store_true",
        help="plan only for the scenes still running (finished ones leave the policy batch; recorded in each row)",
    )
    p.add_argument(
        "--video-runs",
        nargs="*",
        default=["base", "classifier-blue", "dynaguide-blue", "dynaguide-scene-blue"],
        help="runs that get a GIF of their first rollouts",
    )
    p.add_argument("--threads", type=threads, default=0)
    p.set_defaults(func=cmd_evaluate, argv=sys.argv[1:])
    validation.add_command(subparsers)
    distill.add_command(subparsers)
