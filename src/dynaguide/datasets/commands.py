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
import math
from pathlib import Path
from typing import Any

import numpy as np


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    from dynaguide.argtypes import nonneg_int, positive_float, positive_int, threads

    p = subparsers.add_parser(
        "train-dynamics",
        help="train a latent dynamics model on a dataset (LeRobot, robomimic .hdf5, Diffusion Policy .zarr), "
        "in the policy's normalised action space",
        description=(
            "Train the latent dynamics model that steers a policy (DynaGuide) from a dataset of demonstrations. "
            "--dataset is a LeRobotDataset (v3) directory or a repo id already in the local LeRobot cache "
            "(nothing is downloaded), a robomimic .hdf5 file (--filter-key selects a split), or a Diffusion "
            "Policy .zarr replay buffer. Actions are normalised with --policy's own statistics (a LeRobot "
            "policy directory), so the model and the guide work in the policy's normalised action space; "
            "without --policy, --chunk gives the chunk length and actions are min-max normalised to [-1, 1] "
            "over the training episodes (robomimic's and Diffusion Policy's convention). --out is a Hub-format "
            "model directory (EncodedDynamics.from_pretrained / push_to_hub) with a model card; its resumable "
            "training state is kept beside it."
        ),
    )
    p.add_argument(
        "--dataset",
        required=True,
        help="LeRobotDataset directory or cached repo id, robomimic .hdf5 file, or Diffusion Policy .zarr",
    )
    p.add_argument("--policy", default=None, help="LeRobot policy directory (config.json + policy_preprocessor.json)")
    p.add_argument(
        "--chunk",
        type=positive_int,
        default=None,
        help="without --policy: the executed chunk length H (the policy's n_action_steps)",
    )
    p.add_argument("--filter-key", default=None, help="robomimic: read only the demos of mask/<key> (e.g. train)")
    p.add_argument("--action-key", default="action", help="Diffusion Policy zarr: the action array (default: action)")
    p.add_argument(
        "--encoder",
        required=True,
        help="frozen encoder directory: `dynaguide train-encoder` output, encoder.save(dir), or a DINOv2 directory",
    )
    p.add_argument(
        "--out", required=True, help="output directory (refused if it holds files, unless --resume/--overwrite)"
    )
    p.add_argument(
        "--image-key",
        default=None,
        help="camera feature / obs key (default: the policy's first camera, else the dataset's only one)",
    )
    p.add_argument(
        "--state-key",
        default=None,
        help="proprio feature / obs key (default: the LeRobot policy's state feature; none otherwise); "
        "'none' for no proprio",
    )
    p.add_argument(
        "--val-episodes",
        type=nonneg_int,
        default=None,
        help="episodes held out for the diagnostics (default: 10%% of them, at least 1 when there are 2+)",
    )
    p.add_argument("--steps", type=nonneg_int, default=2000, help="optimiser steps (default: 2000)")
    p.add_argument("--batch-size", type=positive_int, default=64)
    p.add_argument("--lr", type=positive_float, default=3e-4)
    p.add_argument(
        "--warmup-steps",
        type=nonneg_int,
        default=100,
        help="linear learning-rate warm-up (default: 100; not tied to --steps, so --resume can extend a run)",
    )
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--architecture", choices=("cached", "full"), default="cached")
    p.add_argument("--d-model", type=positive_int, default=128)
    p.add_argument("--heads", type=positive_int, default=4)
    p.add_argument("--layers", type=positive_int, default=4)
    p.add_argument(
        "--decoder-d-model",
        type=positive_int,
        default=None,
        help="cached only: width of the blocks run at every guidance call (default: --d-model); a quarter of "
        "--d-model cuts a call's arithmetic ~16x and steered as well on the play table (docs/results.md)",
    )
    p.add_argument("--checkpoint-every", type=positive_int, default=500)
    p.add_argument("--encode-batch", type=positive_int, default=32, help="frames encoded at a time (default: 32)")
    p.add_argument("--resume", action="store_true", help="continue from the checkpoint in --out")
    p.add_argument(
        "--overwrite", action="store_true", help="replace the files this command writes in --out (nothing else)"
    )
    p.add_argument("--threads", type=threads, default=None, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_train_dynamics)

    from ..adapters.lerobot_eval import add_command as add_lerobot_eval

    add_lerobot_eval(subparsers)


def dataset_kind(spec: str) -> str:
    """``lerobot`` | ``robomimic`` | ``zarr`` from the --dataset value."""
    lowered = spec.lower().rstrip("/")
    if lowered.endswith((".hdf5", ".h5")):
        return "robomimic"
    if lowered.endswith((".zarr", ".zarr.zip")):
        return "zarr"
    return "lerobot"


def cmd_train_dynamics(args: argparse.Namespace) -> int:
    import torch

    from ..artifact import fingerprint_arrays
    from ..dynamics.configuration_dynamics import DynamicsConfig
    from ..dynamics.encoded import EncodedDynamics
    from ..dynamics.training import DynamicsData, train_dynamics
    from ..encoders import load_encoder
    from ..outdir import check_out_dir
    from ..training import TrainConfig
    from .lerobot_policy import read_lerobot_policy

    kind = dataset_kind(args.dataset)
    if args.policy is None and args.chunk is None:
        raise ValueError(
            "pass --policy <LeRobot policy directory> (its n_action_steps and action statistics), "
            "or --chunk <H> to train without one."
        )
    if args.policy is not None and args.chunk is not None:
        raise ValueError("--chunk comes from --policy (its n_action_steps): pass one of them.")
    if args.filter_key is not None and kind != "robomimic":
        raise ValueError(f"--filter-key is for robomimic .hdf5 datasets; '{args.dataset}' is read as {kind}.")
    out = check_out_dir(args.out, args.resume, args.overwrite)
    from ..threads import set_threads

    set_threads(args.threads)
    spec = read_lerobot_policy(args.policy) if args.policy is not None else None
    encoder = load_encoder(args.encoder)
    default_state = spec.state_key if (spec is not None and kind == "lerobot") else None
    state_key = (
        default_state if args.state_key is None else (None if args.state_key.lower() == "none" else args.state_key)
    )
    image_key = args.image_key or (
        spec.image_keys[0] if spec is not None and spec.image_keys and kind == "lerobot" else None
    )
    chunk = spec.n_action_steps if spec is not None else args.chunk
    tokens: list[torch.Tensor] = []

    def encode(frames: np.ndarray) -> None:
        with torch.no_grad():
            tokens.append(encoder(frames).float().cpu())

    windows = _read(kind, args, encode, chunk, image_key, state_key)
    if len(windows) == 0:
        raise ValueError(f"--dataset '{args.dataset}' holds no frames.")
    action_dim = int(windows.actions.shape[-1])
    if spec is not None and action_dim != spec.action_dim:
        raise ValueError(f"--dataset actions have {action_dim} dims but --policy acts in {spec.action_dim}.")
    episodes = np.unique(windows.episode)
    train_mask, split = _split(windows.episode, args.val_episodes)
    if spec is not None:
        normalizer, normalization, scheduler = (
            spec.normalizer(),
            {"mode": spec.mode, "eps": spec.eps, "stats": spec.stats, "from": "policy"},
            spec.noise_scheduler(),
        )
    else:
        normalizer, normalization, scheduler = _dataset_min_max(windows.actions[train_mask][:, 0])
    actions = normalizer(torch.from_numpy(windows.actions))  # the policy's normalised action space
    proprio = None if windows.proprio is None else torch.from_numpy(windows.proprio)
    data = DynamicsData(
        torch.cat(tokens),
        torch.from_numpy(windows.obs_frame),
        torch.from_numpy(windows.target_frame),
        actions,
        proprio,
        torch.from_numpy(windows.progress),
        torch.from_numpy(windows.episode),
    )
    mask = torch.from_numpy(train_mask)
    train_data, val_data = data.subset(mask), data.subset(~mask)
    num_tokens, token_dim = (int(n) for n in encoder.latent_shape)
    config = DynamicsConfig(
        architecture=args.architecture,
        num_tokens=num_tokens,
        token_dim=token_dim,
        proprio_dim=0 if proprio is None else int(proprio.shape[1]),
        action_dim=action_dim,
        horizon=chunk,
        d_model=args.d_model,
        num_heads=args.heads,
        num_layers=args.layers,
        decoder_d_model=args.decoder_d_model,
        target=chunk,
    )
    train_config = TrainConfig(
        steps=args.steps,
        batch_size=args.batch_size,
        lr=args.lr,
        seed=args.seed,
        checkpoint_every=args.checkpoint_every,
        warmup_steps=args.warmup_steps,
        # a loss is logged at every checkpoint (the artifact records the last one)
        log_every=math.gcd(50, args.checkpoint_every),
    )
    fingerprint = fingerprint_arrays(
        windows.frames_sha256,
        windows.actions,
        windows.obs_frame,
        windows.target_frame,
        *(() if windows.proprio is None else (windows.proprio,)),
    )
    info: dict[str, Any] = {
        "action_space": "normalized",
        "window": "executed",
        "action_normalization": normalization,
        "policy": spec.describe() if spec is not None else None,
        "dataset": windows.source,
        "encoder": {
            "path": str(args.encoder),
            "kind": getattr(encoder, "name", type(encoder).__name__),
            "latent_shape": [num_tokens, token_dim],
        },
        "training": {
            "steps": args.steps,
            "batch_size": args.batch_size,
            "lr": args.lr,
            "seed": args.seed,
            "windows": len(train_data),
            "episodes": int(len(episodes)),
            "split": split,
        },
    }
    print(
        f"train-dynamics: {windows.num_frames} frames of '{windows.source['image_key']}' "
        f"({windows.source['image_storage']}), {len(train_data)} training windows of {chunk} normalised "
        f"({normalization['mode']}, {normalization['from']} statistics) actions -> {out}"
    )
    model = train_dynamics(
        config,
        train_data,
        scheduler,
        train_config,
        out,
        extra=info,
        data_fingerprint=fingerprint,
        resume=args.resume,
        progress=not args.quiet,
    )
    from ..artifact import read_meta

    saved = read_meta(Path(out) / "model", "dynamics").get("extra", {})  # what the trainer recorded last
    info.update(step=saved.get("step"), final_loss=saved.get("final_loss"))
    info["diagnostics"] = _diagnostics(
        model, val_data if len(val_data) else train_data, "held-out" if len(val_data) else "training"
    )
    trained = EncodedDynamics(encoder, model, info, fingerprint)
    trained.save_pretrained(out)
    sens = info["diagnostics"]["action_sensitivity"]
    print(
        f"done: final loss {info['final_loss']}; action sensitivity ratio {sens['ratio']:.3f} on "
        f"{info['diagnostics']['split']} windows; model card {Path(out) / 'README.md'}"
    )
    return 0


def _read(
    kind: str, args: argparse.Namespace, encode: Any, chunk: int, image_key: str | None, state_key: str | None
) -> Any:
    if kind == "robomimic":
        from .robomimic import read_robomimic

        return read_robomimic(
            args.dataset,
            encode,
            chunk=chunk,
            target_offset=chunk,
            image_key=image_key,
            state_key=state_key,
            filter_key=args.filter_key,
            batch_size=args.encode_batch,
        )
    if kind == "zarr":
        from .replay_buffer import read_replay_buffer

        return read_replay_buffer(
            args.dataset,
            encode,
            chunk=chunk,
            target_offset=chunk,
            image_key=image_key,
            state_key=state_key,
            action_key=args.action_key,
            batch_size=args.encode_batch,
        )
    from .lerobot import read_lerobot

    return read_lerobot(
        args.dataset,
        encode,
        chunk=chunk,
        target_offset=chunk,
        image_key=image_key,
        state_key=state_key,
        batch_size=args.encode_batch,
        progress=not args.quiet,
    )


def _dataset_min_max(per_frame_actions: np.ndarray) -> tuple[Any, dict[str, Any], Any]:
    """Without a policy: MIN_MAX to [-1, 1] over the training episodes' actions, and the default DDPM schedule
    (100 steps, squaredcos_cap_v2: Diffusion Policy's and LeRobot's default)."""
    from diffusers import DDPMScheduler

    from ..adapters.lerobot import action_normalizer

    stats = {
        "min": per_frame_actions.min(0).astype(np.float64).tolist(),
        "max": per_frame_actions.max(0).astype(np.float64).tolist(),
    }
    normalizer = action_normalizer({k: np.asarray(v, dtype=np.float32) for k, v in stats.items()}, "MIN_MAX")
    schedule = {"num_train_timesteps": 100, "beta_schedule": "squaredcos_cap_v2"}
    return (
        normalizer,
        {"mode": "MIN_MAX", "eps": 1e-8, "stats": stats, "from": "dataset", "noise_schedule": schedule},
        DDPMScheduler(**schedule),
    )


def _split(episode: np.ndarray, val_episodes: int | None) -> tuple[np.ndarray, dict[str, Any]]:
    """(training-window mask, split record): the last episodes are held out for the diagnostics."""
    episodes = np.unique(episode)
    n_val = max(1, len(episodes) // 10) if val_episodes is None and len(episodes) >= 2 else (val_episodes or 0)
    if n_val >= len(episodes):
        raise ValueError(f"--val-episodes {n_val} leaves no training episode (the dataset has {len(episodes)}).")
    held_out = episodes[len(episodes) - n_val :]
    return ~np.isin(episode, held_out), {"val_episodes": [int(e) for e in held_out]}


def _diagnostics(model: Any, data: Any, split: str) -> dict[str, Any]:
    from ..dynamics.diagnostics import action_sensitivity, error_by_progress

    rows = error_by_progress(model, data, n=min(2048, len(data)))
    for row in rows:  # an empty progress bin has no error: null in JSON, not NaN
        row["error"] = None if row["error"] != row["error"] else row["error"]
    return {
        "split": split,
        "windows": len(data),
        "action_sensitivity": action_sensitivity(model, data, n=min(512, len(data))),
        "error_by_progress": rows,
    }
