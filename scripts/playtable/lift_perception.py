"""Why the base policy rarely lifts a block: perception, or the policy itself?

Trains base policies that differ only in what they see, on one root's play data (the balanced
collection), with that root's encoder, features, budget and seed:

    keypoints   the shipped view (cached φ of the camera + agent_pos) with a spatial-softmax head on
                φ's 8×8 token grid (``policy_keypoints``): the blocks' positions as coordinates
    privileged  a diagnostic only, never a base policy of an experiment: the same view plus the
                privileged scene state (every part and block position), i.e. perfect perception
    lifts_only  a diagnostic only: the shipped view, trained on the lift episodes alone (the same
                steps, so about 4× the passes over each lift demonstration): can this policy class
                learn a lift at all?
    lifts_only_privileged
                both diagnostics at once: the lift episodes alone, with the privileged scene state.
                If this grasps where lifts_only does not, reading the block's position is the limit.
    lifts_only_state
                the lift episodes alone, seen through agent_pos and the privileged scene state only (no
                camera): a policy that cannot fall back on φ, so the test of perfect perception.
    lifts_recovery
                a diagnostic only: like lifts_only, but on ``--episodes`` lift demonstrations collected
                anew, a ``--decoy`` fraction of which first line up over a wrong spot beside the block and
                then correct (``ExpertConfig.lift_decoy_probability``): does the policy miss because the
                demos never show a recovery from a misaligned approach?

``--steps`` overrides the source's policy steps (does the training budget explain it?); ``--colours`` keeps
the lifts of those blocks only in the ``lifts_…`` variants (with one colour, the demonstrations no longer
choose between blocks: does the policy blend the three choices?).

Each lands in ``<out>/<variant>/`` as a pipeline root (data and features hard-linked from
``--source``); measure each with the same command as the shipped policy:

    python scripts/playtable/lift_perception.py --source runs/playtable/exp5/policy3000-32-64-128/switch_on-100 \\
        --out runs/lift_perception --variant keypoints
    dynaguide playtable-eval --root runs/lift_perception/keypoints --out results/playtable/analysis/lift_perception/keypoints \\
        --rollouts 200 --num-envs 100 --threads 1
"""

from __future__ import annotations

import argparse
import dataclasses
import os
from pathlib import Path

from dynaguide.envs.playtable.config import BEHAVIOURS

LIFTS_ONLY = {b: 0.0 for b in BEHAVIOURS if not b.startswith("lift_")}  # collect_episodes' schedule
# each diagnostic: what the policy sees ("camera": cached φ + agent_pos; "+ state": the privileged scene state
# too; "state": agent_pos + the scene state, no camera) and whether it trains on the lift episodes alone
DIAGNOSTICS = {
    "privileged": ("camera + state", False),
    "lifts_only": ("camera", True),
    "lifts_only_privileged": ("camera + state", True),
    "lifts_only_state": ("state", True),
    "lifts_recovery": ("camera", True),
}
VARIANTS = ("keypoints", *DIAGNOSTICS)


def link_tree(src: Path, dst: Path) -> None:
    """Hard-link ``src``'s files into ``dst`` (the copies are never written: the pipeline replaces files atomically)."""
    for path in src.rglob("*"):
        if path.is_file():
            target = dst / path.relative_to(src)
            target.parent.mkdir(parents=True, exist_ok=True)
            if not target.exists():
                os.link(path, target)


def main() -> None:
    from dynaguide.experiments.playtable import pipeline as P
    from dynaguide.experiments.playtable.config import PlayTablePipelineConfig
    from dynaguide.threads import set_threads

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--source", required=True, help="a pipeline root with train.hdf5, encoder/ and features/")
    parser.add_argument("--out", required=True)
    parser.add_argument("--variant", choices=VARIANTS, required=True)
    parser.add_argument("--keypoints", type=int, default=32)
    parser.add_argument("--steps", type=int, default=None, help="policy training steps (default: the source's)")
    parser.add_argument("--episodes", type=int, default=300, help="lifts_recovery: lift demonstrations to collect")
    parser.add_argument("--decoy", type=float, default=0.5, help="lifts_recovery: the fraction that first misaligns")
    parser.add_argument("--colours", nargs="+", default=["red", "blue", "pink"], help="lifts_…: these blocks' lifts")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    set_threads(args.threads)

    source = PlayTablePipelineConfig.load(args.source)
    root = Path(args.out) / args.variant
    if root.exists() and not (root / "pipeline.json").exists():
        raise SystemExit(f"{root} exists and is not a pipeline root; pass another --out.")
    shared = ("encoder",) if args.variant == "lifts_recovery" else ("train.hdf5", "encoder", "features")
    for name in shared:
        src = Path(args.source) / name
        if src.is_dir():
            link_tree(src, root / name)
        elif not (root / name).exists():
            root.mkdir(parents=True, exist_ok=True)
            os.link(src, root / name)
    cfg = dataclasses.replace(source, root=str(root))
    if args.steps is not None:
        cfg = dataclasses.replace(cfg, policy=dataclasses.replace(cfg.policy, steps=args.steps))
    if args.variant == "keypoints":
        cfg = dataclasses.replace(cfg, policy_keypoints=args.keypoints)
        if cfg.differs_from_saved():
            raise SystemExit(f"{root} was built with other settings; pass another --out.")
        print(P.run_pipeline(cfg, stages=("policy",)))
        return
    if args.variant == "lifts_recovery":
        collect_lifts(cfg, args.episodes, args.decoy)
        cfg = dataclasses.replace(cfg, train_episodes=args.episodes, behaviour_share=LIFTS_ONLY)
    sees, lifts_only = DIAGNOSTICS[args.variant]
    train_diagnostic(cfg, sees, tuple(f"lift_{c}" for c in args.colours) if lifts_only else None)


def collect_lifts(cfg, episodes: int, decoy: float) -> None:
    """``episodes`` lift demonstrations (the three colours in turn) into ``cfg.root``'s train.hdf5, a
    ``decoy`` fraction recovering from a misaligned approach; then their features with the root's encoder."""
    from dynaguide.envs.playtable.collect import collect_episodes
    from dynaguide.envs.playtable.experts import ExpertConfig
    from dynaguide.experiments.playtable import pipeline as P

    path = cfg.path("train.hdf5")
    collect_episodes(
        path,
        episodes,
        seed=cfg.seed,
        config=P.env_config(cfg),
        behaviour_share=LIFTS_ONLY,
        resume=path.exists(),
        expert=ExpertConfig(lift_decoy_probability=decoy),
    )
    P.frame_tokens(cfg, P.load_encoder(cfg))


def train_diagnostic(cfg, sees: str, lifts: tuple[str, ...] | None) -> None:
    """The shipped view and budget with up to two changes: ``sees`` (``DIAGNOSTICS``) adds obs["state"] as a
    low-dimensional input, or replaces the camera by it; ``lifts`` trains on those lift episodes alone."""
    import numpy as np

    from dynaguide.data.store import EpisodeReader
    from dynaguide.envs.playtable.behaviours import STATE_DIM
    from dynaguide.experiments.playtable import pipeline as P
    from dynaguide.policy.training import train_policy

    cfg.save()
    tokens = P.cached_tokens(cfg, "train.hdf5")
    if tokens is None:
        raise SystemExit(f"no feature cache under {cfg.root} for its encoder; run the features stage on --source.")
    config = P.policy_config(cfg, tokens.shape[1] * tokens.shape[2])
    episodes, diagnostic = None, []
    if sees == "camera":
        windows = P.feature_windows(cfg, tokens)
    else:
        windows = P.windows(cfg, keys=("image", "agent_pos", "state"))
        config = dataclasses.replace(config, lowdim_keys=("agent_pos", "state"), lowdim_dims=(4, STATE_DIM))
        if sees == "state":
            config = dataclasses.replace(config, feature_keys=(), feature_dims=())
            diagnostic.append("privileged state, no camera")
        else:
            windows.attach(P.FEATURE_KEY, P.image_features(tokens))
            diagnostic.append("privileged state")
    if lifts is not None:
        reader = EpisodeReader(cfg.path("train.hdf5"))
        episodes = np.array([i for i in range(len(reader)) if reader.commanded[i] in lifts])
        diagnostic.append(f"lift episodes only ({len(episodes)})")
    train_policy(
        config,
        windows,
        cfg.policy,
        cfg.path("policy"),
        episodes=episodes,
        window_transform=P.drop_pixels,
        data_fingerprint=P.dataset_fingerprint(cfg.path("train.hdf5")),
        extra={"encoder": P.encoder_fingerprint(cfg), "diagnostic": ", ".join(diagnostic)},
    )


if __name__ == "__main__":
    main()
