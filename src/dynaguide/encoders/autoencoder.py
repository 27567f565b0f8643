"""A small convolutional autoencoder: a cheap, CPU-trainable frozen encoder with a decoder for videos.

DINOv2 at 224 px costs ~1 s per frame on these CPUs; for the toy environments a 64 px
autoencoder gives a spatial latent that is fast to compute and, unlike DINOv2, can be decoded
back to a picture (``ChunkPolicy.last_outcome_image``: the predicted outcome drawn beside a
rollout). Tokens are the spatial positions of the latent grid and their dimension is the latent
channel count: 64 px, downsample 8, 8 latent channels -> 8×8 = 64 tokens × 8.

Architecture (per stage, DCGAN/VQGAN-like, no attention)::

    encoder: conv3×3(3->c0) SiLU | [conv4×4 stride 2 -> GroupNorm -> SiLU] × log2(downsample) | conv1×1 -> latent
    decoder: conv3×3(latent->c_last) SiLU | [nearest ×2 -> conv3×3 -> GroupNorm -> SiLU] × log2(downsample)
             | conv3×3 -> 3, sigmoid

Training (:func:`train_autoencoder`): loss = MSE(x̂, x) + latent_l2 · mean(z²), Adam at a constant
rate, on the project's one training loop (``dynaguide.training``): seeded, checkpointed, resumable.
"""

from __future__ import annotations

import logging
import shutil
import tempfile
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from dynaguide.artifact import config_from_dict, load_module, read_meta, save_artifact
from dynaguide.encoders.base import FrozenEncoder, artifact_kind
from dynaguide.encoders.images import resize_images, to_model_images, to_uint8_images
from dynaguide.train_state import LEGACY_STATE_FILE, STATE_FILE
from dynaguide.training import TrainConfig, train

logger = logging.getLogger(__name__)

TRAINING_STATE = STATE_FILE  # written by the shared training loop, in :func:`training_dir`, not in the artifact


def training_dir(out_dir: str | os.PathLike) -> Path:
    """Where the resumable training state of the encoder artifact ``out_dir`` lives: ``<out_dir>.train/``.

    Outside the artifact, so that copying or exporting the artifact never carries optimiser state,
    and so that rewriting the artifact can never touch the state a resume needs.
    """
    out_dir = Path(out_dir)
    return out_dir.with_name(out_dir.name + ".train")


@dataclass
class AutoencoderConfig:
    image_size: int = 64  # input side (images are resized to it); multiple of downsample (64 or 96 typical)
    downsample: int = 8  # power of 2: latent grid side = image_size / downsample (64 px -> 8×8)
    base_channels: int = 16  # channels after the stem, doubled per stride-2 stage (16: ~2 min on 2 CPU cores)...
    max_channels: int = 128  # ... up to this cap
    latent_channels: int = 8  # token dimension D (8×8×8 = 512 numbers for a 64 px frame)

    def __post_init__(self) -> None:
        for name in ("image_size", "downsample", "base_channels", "max_channels", "latent_channels"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value <= 0:
                raise ValueError(f"AutoencoderConfig.{name} must be a positive int, got {value!r}.")
        if self.downsample < 2 or self.downsample & (self.downsample - 1):
            raise ValueError(f"AutoencoderConfig.downsample must be a power of 2 >= 2, got {self.downsample}.")
        if self.image_size % self.downsample:
            raise ValueError(
                f"AutoencoderConfig.image_size ({self.image_size}) must be a multiple of downsample "
                f"({self.downsample}); e.g. 64 or 96 with downsample 8."
            )

    @property
    def num_stages(self) -> int:
        return int(math.log2(self.downsample))

    @property
    def grid(self) -> int:
        return self.image_size // self.downsample

    @property
    def stage_channels(self) -> list[int]:
        """Channels after the stem and after each stride-2 stage: [c0, c1, ..., c_last]."""
        return [min(self.base_channels * 2**i, self.max_channels) for i in range(self.num_stages + 1)]


def _norm(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(math.gcd(8, channels), channels)


class ConvAutoencoder(nn.Module):
    """Encoder images (B,3,S,S) in [0,1] -> latent (B,C,g,g); decoder latent -> images in [0,1]."""

    def __init__(self, config: AutoencoderConfig):
        super().__init__()
        self.config = config
        ch = config.stage_channels
        enc: list[nn.Module] = [nn.Conv2d(3, ch[0], 3, padding=1), nn.SiLU()]
        for c_in, c_out in zip(ch[:-1], ch[1:]):
            enc += [nn.Conv2d(c_in, c_out, 4, stride=2, padding=1), _norm(c_out), nn.SiLU()]
        enc.append(nn.Conv2d(ch[-1], config.latent_channels, 1))
        self.encoder = nn.Sequential(*enc)

        dec: list[nn.Module] = [nn.Conv2d(config.latent_channels, ch[-1], 3, padding=1), nn.SiLU()]
        for c_in, c_out in zip(ch[:0:-1], ch[-2::-1]):
            dec += [nn.Upsample(scale_factor=2, mode="nearest"), nn.Conv2d(c_in, c_out, 3, padding=1)]
            dec += [_norm(c_out), nn.SiLU()]
        dec.append(nn.Conv2d(ch[0], 3, 3, padding=1))
        self.decoder = nn.Sequential(*dec)

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        return self.encoder(images)  # (B, C, g, g)

    def decode(self, latent: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.decoder(latent))  # (B, 3, S, S) in (0, 1)

    def forward(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        latent = self.encode(images)
        return self.decode(latent), latent


class AutoencoderEncoder(FrozenEncoder):
    """Frozen wrapper: tokens = latent grid positions ``(B, g*g, latent_channels)``; can decode back."""

    name = "autoencoder"

    def __init__(self, autoencoder: ConvAutoencoder):
        super().__init__()
        self.autoencoder = autoencoder
        self.config = autoencoder.config
        self.freeze()

    @classmethod
    def from_config(cls, config: AutoencoderConfig, seed: int | None = 0) -> "AutoencoderEncoder":
        with torch.random.fork_rng(devices=[]):
            if seed is not None:
                torch.manual_seed(seed)
            return cls(ConvAutoencoder(config))

    @property
    def latent_shape(self) -> tuple[int, int]:
        return (self.config.grid**2, self.config.latent_channels)

    def encode(self, images: torch.Tensor) -> torch.Tensor:
        x = resize_images(images, self.config.image_size)
        latent = self.autoencoder.encode(x)  # (B, C, g, g)
        return latent.flatten(2).transpose(1, 2)  # (B, g*g, C): one token per grid position

    def decode(self, tokens: torch.Tensor) -> torch.Tensor:
        """Tokens ``(B, N, D)`` (or flattened ``(B, N*D)``) -> images float ``(B, 3, S, S)`` in [0, 1]."""
        n, d = self.latent_shape
        if not isinstance(tokens, torch.Tensor):
            tokens = torch.as_tensor(np.asarray(tokens, dtype=np.float32))
        if tokens.ndim == 2 and tokens.shape[1] == n * d:
            tokens = tokens.reshape(-1, n, d)
        if tokens.ndim != 3 or tuple(tokens.shape[1:]) != (n, d):
            raise ValueError(
                f"decode expects tokens of shape (B, {n}, {d}) or (B, {n * d}), got {tuple(tokens.shape)}."
            )
        g = self.config.grid
        latent = tokens.to(self.device, torch.float32).transpose(1, 2).reshape(-1, d, g, g)  # (B, C, g, g)
        return self.autoencoder.decode(latent)

    @torch.no_grad()
    def decode_uint8(self, tokens: torch.Tensor) -> np.ndarray:
        """Tokens -> uint8 ``(B, S, S, 3)`` pictures (for ``last_outcome_image`` and videos)."""
        return to_uint8_images(self.decode(tokens))

    @torch.no_grad()
    def reconstruct(self, images: np.ndarray | torch.Tensor) -> torch.Tensor:
        """Encode and decode: float ``(B, 3, S, S)``."""
        return self.decode(self(images))

    def save(
        self, directory: str | os.PathLike, data_fingerprint: str | None = None, extra: dict | None = None
    ) -> Path:
        return save_artifact(
            directory, artifact_kind(self.name), self.config, self.autoencoder.state_dict(), data_fingerprint, extra
        )

    @classmethod
    def load(cls, directory: str | os.PathLike) -> "AutoencoderEncoder":
        return cls(load_module(directory, artifact_kind(cls.name), ConvAutoencoder, AutoencoderConfig)[0])


def check_resumable(out_dir: str | os.PathLike) -> bool:
    """Whether the encoder at ``out_dir`` has a training state to resume; raises if that state is unusable.

    Cheap (headers only), so commands call it before loading any data.
    """
    from dynaguide.train_state import read_train_info

    out_dir = Path(out_dir)
    if (out_dir / LEGACY_STATE_FILE).exists():
        raise ValueError(
            f"'{out_dir / LEGACY_STATE_FILE}' is a training state in the old pickle format, which dynaguide no longer "
            "loads (unpickling can run code); move it away to start over, or pass another --out."
        )
    state = training_dir(out_dir) / TRAINING_STATE
    if not state.is_file():
        return False
    read_train_info(state)  # a damaged or foreign file fails here, naming itself
    read_meta(out_dir, artifact_kind("autoencoder"))  # the artifact the state belongs to
    return True


@dataclass
class AutoencoderTrainResult:
    encoder: AutoencoderEncoder  # the trained, frozen encoder (decoder included)
    start_step: int  # step the run started from (> 0 when resumed)
    step: int  # final step
    losses: list[float] = field(default_factory=list)  # per-step training loss of the whole run (incl. resumed part)
    path: Path | None = None  # artifact directory, if out_dir was given


def _prepare_images(images_uint8: np.ndarray, size: int, chunk: int = 512) -> torch.Tensor:
    """Validate once and resize to the training size, kept as uint8 (B, H, W, 3) to save memory."""
    if not isinstance(images_uint8, np.ndarray) or images_uint8.dtype != np.uint8:
        raise ValueError(
            "train_autoencoder expects a uint8 numpy array (N, H, W, 3) of frames, got "
            f"{type(images_uint8).__name__} {getattr(images_uint8, 'dtype', '')} {getattr(images_uint8, 'shape', '')}; "
            "load the frames into memory with np.asarray(...)."
        )
    if len(images_uint8) == 0:
        raise ValueError("train_autoencoder got zero images; check the dataset and the observation key.")
    to_model_images(images_uint8[:1])  # raises a layout error naming the problem
    if images_uint8.shape[1:3] == (size, size):
        return torch.from_numpy(np.ascontiguousarray(images_uint8))
    out = []
    for start in range(0, len(images_uint8), chunk):
        x = resize_images(to_model_images(images_uint8[start : start + chunk]), size)
        out.append(torch.from_numpy(to_uint8_images(x)))
    return torch.cat(out)


# Adam at a constant rate (no weight decay, EMA or clipping): a resumed or extended run is step-for-step
# the run it continues. Callers replace steps / batch_size / lr / seed (``dataclasses.replace``).
AUTOENCODER_TRAINING = TrainConfig(
    steps=2000,
    batch_size=16,
    lr=2e-3,
    schedule="constant",
    weight_decay=0.0,
    warmup_steps=0,
    grad_clip=0.0,
    ema_decay=None,
    checkpoint_every=100,
    log_every=1,
)


def train_autoencoder(
    config: AutoencoderConfig,
    images_uint8: np.ndarray,
    train_config: TrainConfig = AUTOENCODER_TRAINING,
    out_dir: str | os.PathLike | None = None,
    resume: bool = True,
    progress: bool = True,
    *,
    latent_l2: float = 0.0,
    data_fingerprint: str | None = None,
    device: str | torch.device = "cpu",
) -> AutoencoderTrainResult:
    """Train the autoencoder on uint8 frames ``(N, H, W, 3)`` for ``train_config.steps`` optimiser steps in total.

    The trainers' shape (``train_policy``, ``train_dynamics``): config, data, :class:`TrainConfig`, out_dir.
    Loss per batch: ``MSE(decode(encode(x)), x) + latent_l2 * mean(z²)``; the optional latent L2 keeps
    the latent scale bounded (distances in Eq. 2 are measured in it). Batches are drawn uniformly with
    a generator seeded by ``train_config.seed``. With ``out_dir``, an artifact (loadable by ``load_encoder``)
    and, in :func:`training_dir`, a resumable state are written every ``checkpoint_every`` steps and at the
    end; with ``resume`` a run continues from the saved step (``steps`` is the total, so re-running a
    finished command is a no-op). ``resume=False`` starts over and overwrites.
    """
    if not isinstance(config, AutoencoderConfig):
        raise TypeError(f"config must be an AutoencoderConfig, got {type(config).__name__}.")
    if not isinstance(train_config, TrainConfig):
        raise TypeError(
            f"train_config must be a TrainConfig (e.g. dataclasses.replace(AUTOENCODER_TRAINING, steps=...)), "
            f"got {type(train_config).__name__}."
        )
    if (
        isinstance(latent_l2, bool)
        or not isinstance(latent_l2, (int, float))
        or not math.isfinite(latent_l2)
        or latent_l2 < 0
    ):
        raise ValueError(f"latent_l2 must be a finite number >= 0, got {latent_l2!r}.")
    steps, batch_size, seed = train_config.steps, train_config.batch_size, train_config.seed
    data = _prepare_images(images_uint8, config.image_size)  # uint8 (N, S, S, 3)

    with torch.random.fork_rng(devices=[]), torch.no_grad():  # seeded init, caller's RNG untouched
        torch.manual_seed(seed)
        model = ConvAutoencoder(config).to(device)
        # Start the output at the data's mean colour: the first steps then learn structure instead of
        # the background (toy frames are mostly background; ~25% lower loss after 200 steps here).
        mean_rgb = data[: min(len(data), 4096)].float().mean(dim=(0, 1, 2)) / 255.0
        model.decoder[-1].bias.copy_(torch.logit(mean_rgb.clamp(0.02, 0.98)))  # sigmoid(bias) = mean
    # channels_last lets oneDNN pick its fast conv kernels on CPU (~2x per step here).
    model = model.to(memory_format=torch.channels_last)

    out_path = Path(out_dir) if out_dir is not None else Path(tempfile.mkdtemp(prefix="autoencoder-"))
    state_dir = training_dir(out_path)
    if resume and check_resumable(out_path):
        if config_from_dict(AutoencoderConfig, read_meta(out_path, artifact_kind("autoencoder"))["config"]) != config:
            raise ValueError(
                f"Cannot resume in '{out_path}': it was trained with a different AutoencoderConfig. "
                "Use the same settings, another --out directory, or resume=False to start over."
            )

    def sample(generator: torch.Generator) -> torch.Tensor:
        idx = torch.randint(0, len(data), (batch_size,), generator=generator)
        return to_model_images(data[idx]).contiguous(memory_format=torch.channels_last)  # (B, 3, S, S) in [0, 1]

    def loss_fn(m: ConvAutoencoder, x: torch.Tensor) -> torch.Tensor:
        recon, latent = m(x)
        loss = F.mse_loss(recon, x)  # reconstruction term
        return loss + latent_l2 * latent.pow(2).mean() if latent_l2 > 0 else loss  # + latent_l2 * mean(z²)

    def save(m: ConvAutoencoder, info: dict) -> None:
        extra = {"step": info["step"], "seed": seed, "final_loss": info["history"]["loss"][-1]}
        save_artifact(out_path, artifact_kind("autoencoder"), m.config, m.state_dict(), data_fingerprint, extra)

    try:
        history = train(
            model, loss_fn, sample, train_config, state_dir, save, resume, progress, desc="train autoencoder"
        )
    finally:
        if out_dir is None:  # our own temporary directory: nothing of the caller's is in it
            shutil.rmtree(out_path, ignore_errors=True)
            shutil.rmtree(state_dir, ignore_errors=True)
    # Back to the default layout: a reloaded artifact then computes bit-identical tokens.
    model = model.to(memory_format=torch.contiguous_format).eval()
    return AutoencoderTrainResult(
        encoder=AutoencoderEncoder(model),
        start_step=history["start_step"],
        step=max(history["start_step"], steps),
        losses=list(history["loss"]),
        path=Path(out_dir) if out_dir is not None else None,
    )
