"""CLI commands of the touch-cubes env: collect scripted demos into an episode store.

    dynaguide touchcubes-collect --out data/touchcubes.hdf5 --episodes 3000 --seed 0
    dynaguide touchcubes-collect --out data/tc_lowblue.hdf5 --episodes 3000 --seed 1 \
        --proportions blue=0.1,red=0.3,green=0.3,yellow=0.3
    dynaguide touchcubes-collect --out data/touchcubes.hdf5 --episodes 3000 --seed 0 --resume

This module is the one place that joins the env layer (demos) and the data layer (store).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

from tqdm import tqdm

from dynaguide.data.store import EpisodeWriter
from dynaguide.envs.touchcubes import (
    BEHAVIOURS,
    ScriptedReacherConfig,
    TouchCubesConfig,
    collect_demos,
    parse_proportions,
)

ENV_NAME = "touchcubes"


def collection_config(args: argparse.Namespace) -> dict:
    """What is stored as the file's env_config: the env config plus how demos were generated.

    Resume refuses to append to a file whose stored config differs, so a resumed file is never a
    mix of two settings.
    """
    env_config = TouchCubesConfig(image_size=args.image_size, max_steps=args.max_steps)
    return {
        **env_config.to_dict(),
        "collection": {
            "seed": args.seed,
            "targets": args.targets,
            "proportions": dict(zip(BEHAVIOURS, parse_proportions(args.proportions).round(6).tolist())),
            "expert": dataclasses.asdict(ScriptedReacherConfig()),
            "terminal_frame": True,
        },
    }


def cmd_touchcubes_collect(args: argparse.Namespace) -> int:
    if args.episodes < 1:
        raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
    config = collection_config(args)
    env_config = TouchCubesConfig.from_dict(config)
    with EpisodeWriter(args.out, ENV_NAME, config, resume=args.resume) as writer:
        already = len(writer)
        if already >= args.episodes:
            print(f"{args.out}: already holds {already} episodes (>= {args.episodes}); nothing to do")
            return 0
        if already:
            print(f"resuming {args.out}: {already} episodes present, collecting {args.episodes - already} more")
        demos = collect_demos(
            args.episodes,
            args.seed,
            env_config=env_config,
            proportions=args.proportions,
            targets=args.targets,
            start=already,
            batch_size=args.batch_size,
        )
        attempts = frames = 0
        counts = dict.fromkeys(BEHAVIOURS, 0)
        t0 = time.perf_counter()
        for demo in tqdm(demos, total=args.episodes, initial=already, desc="touchcubes demos", unit="demo"):
            writer.add_episode(demo.actions, demo.obs, demo.states, demo.commanded, demo.detected)
            attempts += demo.attempts
            frames += len(demo.actions)
            counts[demo.commanded] += 1
        elapsed = time.perf_counter() - t0
    n = args.episodes - already
    summary = {
        "out": str(args.out),
        "episodes_written": n,
        "episodes_total": args.episodes,
        "frames_written": frames,
        "mean_length": frames / n,
        "expert_success_rate": n / attempts,  # first touch == commanded square, over all scenes tried
        "demos_per_second": n / elapsed,  # simulation + rendering + compressed HDF5 writing
        "commanded_counts": counts,
    }
    print(json.dumps(summary, indent=2))
    return 0


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "touchcubes-collect",
        help="collect scripted touch-cubes demos into a robomimic-layout HDF5 file",
        description="Scripted expert demos (constant-speed Bezier paths to a commanded square). "
        "Writes <out>.partial and renames it to <out> when done; --resume continues an interrupted run.",
    )
    p.add_argument("--out", required=True, help="output .hdf5 path")
    p.add_argument("--episodes", type=int, required=True, help="total number of demos in the file")
    p.add_argument("--seed", type=int, default=0, help="collection seed; demo i depends only on (seed, i)")
    p.add_argument("--image-size", type=int, default=64, help="image side in pixels (64-96)")
    p.add_argument("--max-steps", type=int, default=80, help="episode horizon in control steps")
    p.add_argument(
        "--proportions",
        default=None,
        help="commanded-colour proportions, e.g. blue=0.1,red=0.3,green=0.3,yellow=0.3 (missing = 0; default uniform)",
    )
    p.add_argument(
        "--targets",
        choices=("balanced", "uniform"),
        default="balanced",
        help="balanced: every prefix matches the proportions; uniform: i.i.d. draws",
    )
    p.add_argument("--batch-size", type=int, default=64, help="demos simulated together (does not change the data)")
    p.add_argument("--resume", action="store_true", help="append to <out>.partial (or <out>) instead of failing")
    p.set_defaults(func=cmd_touchcubes_collect)
