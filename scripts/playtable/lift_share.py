"""Does the base policy lift once lifts have a larger share of the play data?

The shipped base policy lifts red 0.02, blue and pink 0.00 of the time (results/playtable/base), and
the lift diagnostics (lift_perception.py) point at generalisation across block layouts from 100
demonstrations per colour. This trains a base policy on play data of all eleven behaviours in which
each lift has ``--lift-share`` percent of every articulated behaviour's share (500: five lift episodes
of each colour per round of eight articulated ones), with the main root's encoder and settings except
the policy's size and steps (Exp 5's affordable network by default), as a pipeline root:

    python scripts/playtable/lift_share.py --main src/dynaguide/assets/playtable --out runs/lift_share \\
        --lift-share 500 --steps 12000
    dynaguide playtable-eval --root runs/lift_share/share500-12000-32-64-128 \\
        --out results/playtable/analysis/lift_share/share500-12000-32-64-128 --rollouts 200 --num-envs 100 --threads 1

Its control is the same network and steps at ``--lift-share 100`` (the balanced collection).
"""

from __future__ import annotations

import argparse
import dataclasses
import shutil
from pathlib import Path

from dynaguide.envs.playtable.config import BEHAVIOURS

LIFTS = tuple(b for b in BEHAVIOURS if b.startswith("lift_"))


def main() -> None:
    from dynaguide.experiments.playtable.config import PlayTablePipelineConfig
    from dynaguide.experiments.playtable.pipeline import collect, run_pipeline
    from dynaguide.threads import set_threads

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--main", required=True, help="a pipeline root with pipeline.json and encoder/")
    parser.add_argument("--out", required=True, help="the variant's root lands in <out>/share<P>-<steps>-<dims>")
    parser.add_argument("--lift-share", type=float, default=500.0, help="each lift's percent of the common share")
    parser.add_argument("--rounds", type=int, default=100, help="collection rounds (100: the main root's size)")
    parser.add_argument("--steps", type=int, default=12000, help="policy training steps")
    parser.add_argument("--down-dims", type=int, nargs="+", default=[32, 64, 128], help="the policy UNet's widths")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    if args.lift_share <= 0 or args.rounds <= 0 or args.steps <= 0:
        raise SystemExit("--lift-share, --rounds and --steps must be positive.")
    set_threads(args.threads)

    main_cfg = PlayTablePipelineConfig.load(args.main)
    name = f"share{args.lift_share:g}-{args.steps}-" + "-".join(str(d) for d in args.down_dims)
    root = Path(args.out) / name
    per_round = sum(args.lift_share / 100.0 if b in LIFTS else 1.0 for b in BEHAVIOURS)
    cfg = dataclasses.replace(
        main_cfg,
        root=str(root),
        train_episodes=int(round(args.rounds * per_round)),
        behaviour_share={b: float(args.lift_share) for b in LIFTS},
        policy_down_dims=tuple(args.down_dims),
        policy=dataclasses.replace(main_cfg.policy, steps=args.steps),
    )
    if cfg.differs_from_saved():
        raise SystemExit(f"{root} was built with other settings (pipeline.json); pass another --out.")
    if root.exists() and not (root / "pipeline.json").exists():
        raise SystemExit(f"{root} exists and is not a pipeline root; pass another --out.")
    if not (root / "encoder" / "config.json").exists():
        shutil.copytree(Path(args.main) / "encoder", root / "encoder", ignore=shutil.ignore_patterns("*.train"))
    cfg.save()
    collect(cfg, heldout=False)
    print(run_pipeline(cfg, stages=("features", "policy")))


if __name__ == "__main__":
    main()
