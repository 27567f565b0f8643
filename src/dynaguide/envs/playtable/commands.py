"""CLI commands of the play table: ``playtable-collect``, ``playtable-bench``,
``playtable-pictures``, ``playtable-goals``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ...argtypes import nonneg_int, positive_int


def _add_env_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--image-size", type=positive_int, default=96, help="static camera size in px (64-128)")
    p.add_argument("--wrist", action="store_true", help="also record the wrist camera (obs['wrist_image'])")


def _config(args):
    from .config import PlayTableConfig

    return PlayTableConfig(image_size=args.image_size, wrist_camera=getattr(args, "wrist", False))


def cmd_collect(args: argparse.Namespace) -> int:
    from .collect import collect_episodes, collect_streams, parse_behaviour_share

    config = _config(args)
    share = parse_behaviour_share(args.behaviour_share)
    summary = {}
    if args.episodes > 0:
        summary["episodes"] = collect_episodes(
            args.out, args.episodes, args.seed, config, share, resume=args.resume, progress=not args.no_progress
        )
    if args.streams > 0:
        out = Path(args.out)
        summary["streams"] = collect_streams(
            out.with_name(f"{out.stem}_streams{out.suffix}"),
            args.streams,
            args.stream_behaviours,
            args.seed,
            config,
            resume=args.resume,
            progress=not args.no_progress,
        )
    print(json.dumps(summary, indent=2))
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from .bench import run_bench

    results = run_bench(args.image_size, args.steps, args.demos, args.num_envs, one_core=not args.all_cores)
    for k, v in results.items():
        print(f"{k:45s} {v:.3f}" if isinstance(v, float) else f"{k:45s} {v}")
    if args.json:
        from dynaguide.atomic import atomic_write_json

        atomic_write_json(args.json, results)
    return 0


def cmd_pictures(args: argparse.Namespace) -> int:
    from .pictures import write_pictures

    for path in write_pictures(args.out_dir, args.image_size, args.seed):
        print(path)
    return 0


def cmd_goals(args: argparse.Namespace) -> int:
    import numpy as np

    from .config import BEHAVIOURS
    from .goals import build_goal_sets

    behaviours = tuple(args.behaviours.split(",")) if args.behaviours else BEHAVIOURS
    bad = [b for b in behaviours if b not in BEHAVIOURS]
    if bad:
        raise ValueError(f"unknown behaviours {bad}; expected names from {BEHAVIOURS}")
    sets = build_goal_sets(args.per_behaviour, args.seed, _config(args), tuple(args.kinds.split(",")), behaviours)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp.npz")
    np.savez_compressed(tmp, **sets)
    tmp.replace(out)
    for k, v in sets.items():
        print(f"{k:32s} {v.shape}")
    print(f"wrote {out}")
    return 0


def add_commands(subparsers) -> None:
    p = subparsers.add_parser(
        "playtable-collect", help="scripted play data (episodes and/or streams) into an episode store"
    )
    p.add_argument("--out", required=True, help="episode store path (.hdf5); streams go to <stem>_streams.hdf5")
    p.add_argument("--episodes", type=nonneg_int, default=1000, help="single-behaviour episodes (balanced)")
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument(
        "--behaviour-share",
        default=None,
        help="BEHAVIOUR=PCT[,...]: that behaviour gets PCT%% of the common share (10: under-represented, 300: three times)",
    )
    p.add_argument(
        "--streams", type=nonneg_int, default=0, help="continuous multi-behaviour streams (segmented automatically)"
    )
    p.add_argument("--stream-behaviours", type=positive_int, default=6, help="behaviours per stream")
    p.add_argument("--resume", action="store_true", help="continue an interrupted or shorter collection")
    p.add_argument("--no-progress", action="store_true", help="no tqdm bar")
    _add_env_args(p)
    p.set_defaults(func=cmd_collect)

    p = subparsers.add_parser("playtable-bench", help="measure env steps/s and demo generation speed")
    p.add_argument("--image-size", type=positive_int, default=96)
    p.add_argument("--steps", type=positive_int, default=500)
    p.add_argument("--demos", type=positive_int, default=40)
    p.add_argument("--num-envs", type=positive_int, default=8)
    p.add_argument("--all-cores", action="store_true", help="do not pin the process to one core")
    p.add_argument("--json", default=None, help="also write the figures to this JSON file")
    p.set_defaults(func=cmd_bench)

    p = subparsers.add_parser("playtable-pictures", help="write the scene and per-behaviour start/final PNGs")
    p.add_argument("--out-dir", default="docs/images/playtable")
    p.add_argument("--image-size", type=positive_int, default=128)
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.set_defaults(func=cmd_pictures)

    p = subparsers.add_parser(
        "playtable-goals", help="guidance-condition image sets (demo finals, underspecified) to .npz"
    )
    p.add_argument("--out", required=True, help=".npz with keys <kind>/<behaviour> -> (K, H, W, 3) uint8")
    p.add_argument("--per-behaviour", type=positive_int, default=20)
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--kinds", default="demo_final,underspecified")
    p.add_argument("--behaviours", default=None, help="comma-separated subset (default: all eleven)")
    _add_env_args(p)
    p.set_defaults(func=cmd_goals)


def main(argv=None) -> int:
    """Standalone entry (``python -m dynaguide.envs.playtable.commands ...``) until cli.py wires these in."""
    parser = argparse.ArgumentParser(prog="playtable")
    add_commands(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
