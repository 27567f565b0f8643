"""CLI: ``dynaguide train-encoder`` trains the convolutional autoencoder on frames of an episode file."""

from __future__ import annotations

import argparse
import dataclasses
import logging

import numpy as np

logger = logging.getLogger(__name__)


def add_commands(subparsers: argparse._SubParsersAction) -> None:
    from dynaguide.argtypes import nonneg_float, nonneg_int, positive_float, positive_int, threads

    p = subparsers.add_parser(
        "train-encoder",
        help="train the small convolutional autoencoder (a frozen encoder with a decoder) on episode frames",
        description=(
            "Train the convolutional autoencoder on the frames of one image observation key of an "
            "episode file. The output directory is an encoder artifact (load with "
            "dynaguide.encoders.load_encoder); its resumable training state is kept beside it in "
            "<out>.train/, and --resume continues a killed run from its last checkpoint."
        ),
    )
    p.add_argument("--data", required=True, help="episode file (.hdf5, robomimic layout)")
    p.add_argument("--obs-key", default="image", help="image observation key, uint8 (T, H, W, 3) (default: image)")
    p.add_argument(
        "--out",
        required=True,
        help="output artifact directory (refused if it holds files, unless --resume/--overwrite)",
    )
    p.add_argument(
        "--steps", type=nonneg_int, default=800, help="total optimiser steps (default: 800, ~2-3 min on 2 cores)"
    )
    p.add_argument("--resume", action="store_true", help="continue from the checkpoint of --out if there is one")
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="start over, replacing the encoder files in --out (other files there are kept)",
    )
    p.add_argument("--batch-size", type=positive_int, default=16)
    p.add_argument("--lr", type=positive_float, default=2e-3)
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument(
        "--image-size", type=positive_int, default=None, help="training side in px (default: the frames' height)"
    )
    p.add_argument(
        "--downsample", type=positive_int, default=8, help="latent grid = image size / downsample (default: 8)"
    )
    p.add_argument("--base-channels", type=positive_int, default=16)
    p.add_argument("--latent-channels", type=positive_int, default=8, help="token dimension (default: 8)")
    p.add_argument("--latent-l2", type=nonneg_float, default=0.0, help="weight of the mean(z^2) penalty (default: 0)")
    p.add_argument("--every", type=positive_int, default=1, help="use every k-th frame of each episode (default: 1)")
    p.add_argument("--max-images", type=positive_int, default=None, help="cap on the number of training frames")
    p.add_argument("--checkpoint-every", type=positive_int, default=100)
    p.add_argument(
        "--threads",
        type=threads,
        default=None,
        help="torch CPU threads (default: torch's choice; 1 is often faster on a busy shared machine)",
    )
    p.set_defaults(func=cmd_train_encoder)


def load_frames(path: str, obs_key: str, every: int = 1, max_images: int | None = None) -> np.ndarray:
    """All frames of ``obs_key`` (every ``every``-th, at most ``max_images``) as uint8 (N, H, W, 3)."""
    from dynaguide.data.store import EpisodeReader  # lazy: the data layer is only needed here

    if isinstance(every, bool) or not isinstance(every, int) or every <= 0:
        raise ValueError(f"--every must be a positive integer, got {every!r}.")
    if max_images is not None and (isinstance(max_images, bool) or not isinstance(max_images, int) or max_images <= 0):
        raise ValueError(f"--max-images must be a positive integer, got {max_images!r}.")
    try:
        reader = EpisodeReader(path)
    except OSError as error:
        if isinstance(error, FileNotFoundError):
            raise
        # h5py's message for a truncated or damaged file is an OSError with its C-library text
        raise ValueError(
            f"--data {path} cannot be read as an HDF5 episode file ({error}); it is truncated or damaged."
        ) from error
    with reader:
        if len(reader) == 0:
            raise ValueError(f"{path} holds no episodes.")
        shape = reader.obs_shape(obs_key)
        if len(shape) != 3 or shape[-1] != 3:
            raise ValueError(
                f"obs '{obs_key}' in {path} has per-frame shape {shape}; train-encoder needs RGB images "
                f"(H, W, 3). Available obs keys: {list(reader.obs_keys)}."
            )
        frames = []
        for i in range(len(reader)):
            x = reader.episode(i, obs_keys=[obs_key]).obs[obs_key][::every]
            if x.dtype != np.uint8:
                raise ValueError(f"obs '{obs_key}' has dtype {x.dtype}; expected uint8 images (0..255).")
            frames.append(x)
            if max_images is not None and sum(len(f) for f in frames) >= max_images:
                break
    images = np.concatenate(frames)
    return images[:max_images] if max_images is not None else images


def cmd_train_encoder(args: argparse.Namespace) -> int:
    from dynaguide.data.store import dataset_fingerprint
    from dynaguide.encoders.autoencoder import AUTOENCODER_TRAINING, AutoencoderConfig, train_autoencoder

    from dynaguide.outdir import check_out_dir

    check_out_dir(args.out, args.resume, args.overwrite)
    if args.resume:
        from dynaguide.encoders.autoencoder import check_resumable

        check_resumable(args.out)  # before reading any data
    from ..threads import set_threads

    set_threads(args.threads)
    images = load_frames(args.data, args.obs_key, args.every, args.max_images)
    if images.shape[1] != images.shape[2] and args.image_size is None:
        raise ValueError(
            f"frames are {images.shape[1]}x{images.shape[2]} (not square); pass --image-size to resize them."
        )
    config = AutoencoderConfig(
        image_size=args.image_size or int(images.shape[1]),
        downsample=args.downsample,
        base_channels=args.base_channels,
        latent_channels=args.latent_channels,
    )
    print(f"training autoencoder on {len(images)} frames of '{args.obs_key}' from {args.data} -> {args.out}")
    training = dataclasses.replace(
        AUTOENCODER_TRAINING,
        steps=args.steps,
        batch_size=args.batch_size,
        lr=args.lr,
        checkpoint_every=args.checkpoint_every,
        seed=args.seed,
    )
    result = train_autoencoder(
        config,
        images,
        training,
        args.out,
        resume=not args.overwrite,
        latent_l2=args.latent_l2,
        data_fingerprint=dataset_fingerprint(args.data),
    )
    tail = result.losses[-20:]
    final = f"{np.mean(tail):.5f}" if tail else "n/a"
    print(
        f"done: step {result.step} (started at {result.start_step}); mean loss of the last {len(tail)} steps "
        f"{final}; latent {result.encoder.latent_shape[0]} tokens x {result.encoder.latent_shape[1]}; "
        f"artifact {result.path}"
    )
    return 0
