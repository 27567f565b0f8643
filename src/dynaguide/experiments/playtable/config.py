"""Sizes of the play-table pipeline: data, encoder, base policy, dynamics model and goal sets.

One dataclass, saved as ``pipeline.json`` beside the artifacts it produced. The defaults are the
committed models (each stage fits this 2-core CPU); ``tiny()`` is the same pipeline at test size.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path

from ...training import TrainConfig

STAGES = (
    "collect",
    "goals",
    "encoder",
    "features",
    "policy",
    "dynamics",
    "gc",
    "gc_her",
    "dynamics_no_noise",
    "dynamics_full",
    "dynamics_narrow",
    "dynamics_light",
)  # the order playtable-train runs them; the last four: the ablations' dynamics models
DYNAMICS_STAGES = tuple(s for s in STAGES if s.startswith("dynamics"))  # the main dynamics model and the ablations'
METHODS = ("base", "dynaguide", "rank", "itps", "gc", "gc-her", "cfg")  # what a play-table run can evaluate
DEFAULT_STAGES = STAGES[:6]  # the DynaGuide stack; "gc" / "gc_her": the goal-conditioned baselines


@dataclass
class EncoderSettings:
    """The frozen encoder φ: by default a convolutional autoencoder (``dynaguide.encoders.autoencoder``)
    trained here on play frames; ``kind="dino"``: the paper's DINOv2 patch tokens from local weights
    (``pretrained``: a DINOv2 directory; nothing is trained or downloaded; ``image_size`` a multiple of 14,
    ``pool`` averages the patch grid — 224 px, pool 1 is the paper's 256 × 384 tokens, sized for a GPU)."""

    kind: str = "autoencoder"  # or "dino"
    pretrained: str | None = None  # kind "dino": a local DINOv2 directory (HF format)
    pool: int = 1  # kind "dino": average-pool the patch grid by this factor
    image_size: int = 64  # the encoder resizes the 96 px camera to this (4-5× cheaper to train than 96 px here)
    downsample: int = 8  # 64 px -> an 8×8 latent grid: 64 tokens
    latent_channels: int = 8  # token dimension
    base_channels: int = 16
    steps: int = 2000
    batch_size: int = 32
    lr: float = 2e-3

    def __post_init__(self) -> None:
        if self.kind not in ENCODER_KINDS:
            raise ValueError(f"encoder kind must be one of {ENCODER_KINDS}, got {self.kind!r}.")
        if self.kind == "dino" and not self.pretrained:
            raise ValueError(
                "the DINOv2 encoder needs its weights: pass pretrained=<a local DINOv2 directory> "
                "(`playtable-train --encoder dino --dino-weights DIR`; download once elsewhere with "
                "`huggingface-cli download facebook/dinov2-small --local-dir DIR`)."
            )
        if self.kind == "dino" and self.image_size % 14:
            raise ValueError(
                f"the DINOv2 encoder needs image_size a multiple of 14 (e.g. 112, 224), got {self.image_size}."
            )


ENCODER_KINDS = ("autoencoder", "dino")


@dataclass
class PlayTablePipelineConfig:
    """Everything ``dynaguide playtable-train`` builds, under ``root``.

    The base policy never sees privileged state: it observes the static camera through the frozen
    encoder (features computed once per frame and cached) plus the gripper's proprioception.
    """

    root: str = "runs/playtable"
    train_episodes: int = 1100  # 100 per behaviour (balanced rounds)
    heldout_episodes: int = 440  # 40 per behaviour: goal sets (20) and retrieval diagnostics (20), disjoint
    seed: int = 0
    image_size: int = 96
    horizon: int = 16
    n_obs_steps: int = 2
    n_action_steps: int = 8
    # percent of the common share per behaviour (collect.behaviour_schedule): {"switch_on": 10} is Exp 5's
    # under-represented behaviour, {"lift_red": 300} three lift_red episodes per round
    behaviour_share: dict[str, float] = field(default_factory=dict)
    encoder: EncoderSettings = field(default_factory=EncoderSettings)
    policy_down_dims: tuple[int, ...] = (64, 128, 256)
    policy_feature_dim: int = 128  # the learned per-frame projection of the cached image features
    policy_keypoints: int = 0  # > 0: a spatial-softmax head of this many channels on the token grid (PolicyConfig)
    policy: TrainConfig = field(
        default_factory=lambda: TrainConfig(
            steps=8000, batch_size=128, lr=1e-3, warmup_steps=300, checkpoint_every=500, log_every=100
        )
    )
    dynamics_d_model: int = 128
    dynamics_layers: int = 2
    dynamics: TrainConfig = field(
        default_factory=lambda: TrainConfig(
            steps=4000, batch_size=64, lr=1e-3, warmup_steps=200, checkpoint_every=500, log_every=100
        )
    )
    goals_per_behaviour: int = 20
    gc_goal_dropout: float = 0.1  # the goal-conditioned baselines: p of the null goal (so "gc" also serves CFG)
    max_steps: int = 300  # evaluation horizon in env steps

    @classmethod
    def tiny(cls, root: str) -> "PlayTablePipelineConfig":
        """The whole pipeline at test size (seconds): two rounds of demos, a few optimiser steps."""
        small = lambda steps, bs: TrainConfig(
            steps=steps,
            batch_size=bs,
            lr=2e-3,
            warmup_steps=2,
            checkpoint_every=steps,
            log_every=5,
        )
        return cls(
            root=root,
            train_episodes=22,
            heldout_episodes=22,
            image_size=64,
            encoder=EncoderSettings(steps=10, batch_size=8, base_channels=8, image_size=64),
            policy_down_dims=(16, 32),
            policy=small(12, 16),
            dynamics_d_model=32,
            dynamics_layers=1,
            dynamics=small(12, 16),
            goals_per_behaviour=1,
            max_steps=24,
        )

    def path(self, name: str) -> Path:
        return Path(self.root) / name

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "PlayTablePipelineConfig":
        """From ``to_dict`` output (pipeline.json): nested configs rebuilt, field names and types checked."""
        from ...artifact import config_from_dict

        from ...envs.playtable.config import BEHAVIOUR_SHARE_KEY as KEY
        from ...envs.playtable.config import BEHAVIOUR_SHARE_OLD_KEY as OLD_KEY

        if OLD_KEY in d:  # a pipeline.json written under the old name
            d = {k: v for k, v in d.items() if k != OLD_KEY} | {KEY: d[OLD_KEY]}
        return config_from_dict(cls, d)

    def save(self) -> None:
        from ...atomic import atomic_write_json

        atomic_write_json(self.path("pipeline.json"), self.to_dict())

    def differs_from_saved(self) -> bool:
        """Whether ``root`` already holds a pipeline.json with other settings than these (root aside)."""
        if not self.path("pipeline.json").exists():
            return False
        saved = PlayTablePipelineConfig.load(self.root)
        saved.root = self.root
        return saved.to_dict() != self.to_dict()

    @classmethod
    def load(cls, root: str | Path) -> "PlayTablePipelineConfig":
        path = Path(root) / "pipeline.json"
        if not path.is_file():
            raise FileNotFoundError(f"{path} not found: run `dynaguide playtable-train --root {root}` first.")
        return cls.from_dict(json.loads(path.read_text()))
