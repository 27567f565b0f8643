"""CLI of the LeRobot user's journey: ``dynaguide train-dynamics`` (here) and ``dynaguide lerobot-eval``
(:mod:`dynaguide.adapters.lerobot_eval`).

``train-dynamics`` — a dynamics model from someone's dataset, in their policy's action space:

    dynaguide train-dynamics --dataset <LeRobotDataset dir | cached repo id> --policy <LeRobot policy dir> \
        --encoder <encoder dir> --out <dir>

1. reads the policy: its executed window (H = ``n_action_steps``), its action normalisation and
   statistics, its noise schedule (:mod:`.lerobot_policy`);
2. reads the dataset once with LeRobot (:mod:`.lerobot`): every frame of the camera, encoded by
   the frozen encoder as it arrives; for every frame t the chunk ``a_{t..t+H-1}`` and target frame
   ``t+H`` from the dataset's ``delta_timestamps`` windowing;
3. normalises the chunks with the policy's own statistics (the guide steers in that space) and
   trains the dynamics model (Eq. 1, noise augmentation with the policy's forward process);
4. writes ``--out`` in the Hub format (:mod:`dynaguide.dynamics.hub`): ``model/``, ``encoder/``,
   ``config.json``, ``README.md`` with the diagnostics measured on held-out episodes.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    from dynaguide.argtypes import nonneg_int, positive_float, positive_int, threads

    p = subparsers.add_parser(
        "train-dynamics",
        help="train a latent dynamics model on a LeRobotDataset, in a LeRobot policy's normalised action space",
        description=(
            "Train the latent dynamics model that steers a policy (DynaGuide) from a dataset of demonstrations. "
            "--dataset is a LeRobotDataset (v3) directory or a repo id already in the local LeRobot cache "
            "(nothing is downloaded). Actions are normalised with --policy's own statistics, so the model "
            "and the guide work in the policy's normalised action space. --out is a Hub-format model "
            "directory (EncodedDynamics.from_pretrained / push_to_hub) with a model card; its resumable "
            "training state is kept beside it."
        ),
    )
    p.add_argument("--dataset", required=True, help="LeRobotDataset directory, or a repo id in the local LeRobot cache")
    p.add_argument("--policy", required=True, help="LeRobot policy directory (config.json + policy_preprocessor.json)")
    p.add_argument("--encoder", required=True,
                   help="frozen encoder directory: `dynaguide train-encoder` output, encoder.save(dir), or a DINOv2 directory")
    p.add_argument("--out", required=True, help="output directory (refused if it holds files, unless --resume/--overwrite)")
    p.add_argument("--image-key", default=None, help="camera feature (default: the policy's first camera in the dataset)")
    p.add_argument("--state-key", default=None,
                   help="proprio feature (default: the policy's state feature, if any); 'none' for no proprio")
    p.add_argument("--val-episodes", type=nonneg_int, default=None,
                   help="episodes held out for the diagnostics (default: 10%% of them, at least 1 when there are 2+)")
    p.add_argument("--steps", type=nonneg_int, default=2000, help="optimiser steps (default: 2000)")
    p.add_argument("--batch-size", type=positive_int, default=64)
    p.add_argument("--lr", type=positive_float, default=3e-4)
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--architecture", choices=("cached", "full"), default="cached")
    p.add_argument("--d-model", type=positive_int, default=128)
    p.add_argument("--heads", type=positive_int, default=4)
    p.add_argument("--layers", type=positive_int, default=4)
    p.add_argument("--checkpoint-every", type=positive_int, default=500)
    p.add_argument("--encode-batch", type=positive_int, default=32, help="frames encoded at a time (default: 32)")
    p.add_argument("--resume", action="store_true", help="continue from the checkpoint in --out")
    p.add_argument("--overwrite", action="store_true", help="replace the files this command writes in --out (nothing else)")
    p.add_argument("--threads", type=threads, default=None, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_train_dynamics)

    from ..adapters.lerobot_eval import add_command as add_lerobot_eval

    add_lerobot_eval(subparsers)


def cmd_train_dynamics(args: argparse.Namespace) -> int:
    import torch

    from ..artifact import fingerprint_arrays
    from ..dynamics.configuration_dynamics import DynamicsConfig
    from ..dynamics.encoded import EncodedDynamics
    from ..dynamics.training import DynamicsData, train_dynamics
    from ..encoders.base import load_encoder
    from ..outdir import check_out_dir
    from ..training import TrainConfig
    from .lerobot import read_lerobot
    from .lerobot_policy import read_lerobot_policy

    out = check_out_dir(args.out, args.resume, args.overwrite)
    if args.threads:
        torch.set_num_threads(args.threads)
    spec = read_lerobot_policy(args.policy)
    encoder = load_encoder(args.encoder)
    state_key = spec.state_key if args.state_key is None else (None if args.state_key.lower() == "none" else args.state_key)
    image_key = args.image_key or (spec.image_keys[0] if spec.image_keys else None)
    chunk = spec.n_action_steps
    tokens: list[torch.Tensor] = []

    def encode(frames: np.ndarray) -> None:
        with torch.no_grad():
            tokens.append(encoder(frames).float().cpu())

    windows = read_lerobot(args.dataset, encode, chunk=chunk, target_offset=chunk, image_key=image_key,
                           state_key=state_key, batch_size=args.encode_batch, progress=not args.quiet)
    if windows.actions.shape[-1] != spec.action_dim:
        raise ValueError(f"--dataset actions have {windows.actions.shape[-1]} dims but --policy acts in {spec.action_dim}.")
    if len(windows) == 0:
        raise ValueError(f"--dataset '{args.dataset}' holds no frames.")
    actions = spec.normalizer()(torch.from_numpy(windows.actions))  # the policy's normalised action space
    proprio = None if windows.proprio is None else torch.from_numpy(windows.proprio)
    data = DynamicsData(torch.cat(tokens), torch.from_numpy(windows.obs_frame), torch.from_numpy(windows.target_frame),
                        actions, proprio, torch.from_numpy(windows.progress), torch.from_numpy(windows.episode))
    train_data, val_data, split = _split(data, windows.episode, args.val_episodes)
    num_tokens, token_dim = (int(n) for n in encoder.latent_shape)
    config = DynamicsConfig(architecture=args.architecture, num_tokens=num_tokens, token_dim=token_dim,
                            proprio_dim=0 if proprio is None else int(proprio.shape[1]), action_dim=spec.action_dim,
                            horizon=chunk, d_model=args.d_model, num_heads=args.heads, num_layers=args.layers,
                            target=chunk)
    train_config = TrainConfig(steps=args.steps, batch_size=args.batch_size, lr=args.lr, seed=args.seed,
                               checkpoint_every=args.checkpoint_every, warmup_steps=min(100, args.steps // 10))
    fingerprint = fingerprint_arrays(windows.frames_sha256, windows.actions, windows.obs_frame, windows.target_frame,
                                     *(() if windows.proprio is None else (windows.proprio,)))
    info: dict[str, Any] = {
        "action_space": "normalized", "window": "executed",
        "action_normalization": {"mode": spec.mode, "eps": spec.eps, "stats": spec.stats},
        "policy": spec.describe(), "dataset": windows.source,
        "encoder": {"path": str(args.encoder), "kind": getattr(encoder, "name", type(encoder).__name__),
                    "latent_shape": [num_tokens, token_dim]},
        "training": {"steps": args.steps, "batch_size": args.batch_size, "lr": args.lr, "seed": args.seed,
                     "windows": len(train_data), "split": split},
    }
    print(f"train-dynamics: {windows.num_frames} frames of '{windows.source['image_key']}' "
          f"({windows.source['image_storage']}), {len(train_data)} training windows of {chunk} normalised "
          f"({spec.mode}) actions -> {out}")
    model = train_dynamics(config, train_data, spec.noise_scheduler(), train_config, out, extra=info,
                           data_fingerprint=fingerprint, resume=args.resume, progress=not args.quiet)
    info["final_loss"] = float(model.history["loss"][-1]) if model.history.get("loss") else None
    info["diagnostics"] = _diagnostics(model, val_data if len(val_data) else train_data,
                                       "held-out" if len(val_data) else "training")
    trained = EncodedDynamics(encoder, model, info, fingerprint)
    trained.save_pretrained(out)
    sens = info["diagnostics"]["action_sensitivity"]
    print(f"done: final loss {info['final_loss']}; action sensitivity ratio {sens['ratio']:.3f} on "
          f"{info['diagnostics']['split']} windows; model card {Path(out) / 'README.md'}")
    return 0


def _split(data: Any, episode: np.ndarray, val_episodes: int | None) -> tuple[Any, Any, dict[str, Any]]:
    import torch

    episodes = np.unique(episode)
    n_val = max(1, len(episodes) // 10) if val_episodes is None and len(episodes) >= 2 else (val_episodes or 0)
    if n_val >= len(episodes):
        raise ValueError(f"--val-episodes {n_val} leaves no training episode (the dataset has {len(episodes)}).")
    held_out = episodes[len(episodes) - n_val:]
    mask = torch.from_numpy(np.isin(episode, held_out))
    return data.subset(~mask), data.subset(mask), {"val_episodes": [int(e) for e in held_out]}


def _diagnostics(model: Any, data: Any, split: str) -> dict[str, Any]:
    from ..dynamics.diagnostics import action_sensitivity, error_by_progress

    rows = error_by_progress(model, data, n=min(2048, len(data)))
    for row in rows:  # an empty progress bin has no error: null in JSON, not NaN
        row["error"] = None if row["error"] != row["error"] else row["error"]
    return {"split": split, "windows": len(data), "action_sensitivity": action_sensitivity(model, data, n=min(512, len(data))),
            "error_by_progress": rows}
