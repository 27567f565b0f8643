"""The play-table training pipeline: data -> frozen encoder -> cached features -> base policy -> dynamics.

Every stage writes under ``PlayTablePipelineConfig.root`` and is skipped when its output is complete,
so an interrupted ``dynaguide playtable-train`` resumes where it stopped::

    train.hdf5 / heldout.hdf5     scripted play episodes (balanced behaviours, CALVIN-like resets)
    encoder/                      convolutional autoencoder φ on the training frames (96 px camera -> 64 px -> 64×8)
    features/<name>.safetensors   φ of every frame, computed once (the policy and dynamics train on it)
    policy/                       reference diffusion policy on [φ(image) ⊕ agent_pos] -> action chunks
    gc/, gc_her/                  the same policy conditioned on a goal frame φ(o_goal) (baselines; not by default)
    dynamics/                     latent dynamics model h(φ(o_t), agent_pos, a) -> φ(o_final)
    goals.npz                     goal images per behaviour (held-out demo finals) + their episode ids
    underspecified.npz            goal renders per behaviour: the outcome, everything else random (Exp 3)

Why cached features: end-to-end pixel training of the policy costs ~1.25 s per batch-64 step on this
CPU (11-17 h per policy). A frozen encoder trained once on play frames turns every later step into a
low-dimensional problem (minutes), and the same frozen latents are DynaGuide's guidance space.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ...artifact import fingerprint_file, read_meta
from ...data.store import EpisodeReader, dataset_fingerprint
from ...data.windows import WindowIndex
from ...dynamics.configuration_dynamics import DynamicsConfig
from ...dynamics.encoded import load_dynamics_model
from ...dynamics.modeling_dynamics import LatentDynamicsModel
from ...dynamics.training import DynamicsData, train_dynamics
from ...envs.playtable.config import BEHAVIOURS, PlayTableConfig
from ...policy import ReferencePolicy, PolicyConfig, load_policy, train_policy
from ...baselines.gc import GOAL_MODES, GOAL_POLICIES  # stages "gc" / "gc_her"; method -> network
from .config import DEFAULT_STAGES, DYNAMICS_STAGES, STAGES, PlayTablePipelineConfig

FEATURE_KEY = "image_features"  # the policy's view of the static camera: φ(image) flattened
HELDOUT_SEED_OFFSET = 1001  # held-out episodes are collected with cfg.seed + this (disjoint from training seeds)


# ---------------------------------------------------------------- data
def env_config(cfg: PlayTablePipelineConfig, **overrides: Any) -> PlayTableConfig:
    return PlayTableConfig(image_size=cfg.image_size, **{"max_steps": cfg.max_steps, **overrides})


def collect(cfg: PlayTablePipelineConfig, progress: bool = True, heldout: bool = True) -> bool:
    """Scripted episodes for training (``cfg.seed``) and, unless ``heldout=False``, held out (goal sets,
    diagnostics; a root that only trains a policy, like Exp 5's levels, needs none). Returns whether
    any episode was collected now (False: everything was there)."""
    from ...envs.playtable.collect import collect_episodes

    splits = [("train.hdf5", cfg.train_episodes, cfg.seed, cfg.behaviour_share)]
    if heldout:
        splits.append(("heldout.hdf5", cfg.heldout_episodes, cfg.seed + HELDOUT_SEED_OFFSET, {}))
    collected = False
    for name, n, seed, share in splits:
        path = cfg.path(name)
        if path.exists() and len(EpisodeReader(path)) >= n:
            continue
        path.parent.mkdir(parents=True, exist_ok=True)
        collect_episodes(
            path, n, seed=seed, config=env_config(cfg), behaviour_share=share, resume=path.exists(), progress=progress
        )
        collected = True
    return collected


def windows(
    cfg: PlayTablePipelineConfig, name: str = "train.hdf5", keys: tuple[str, ...] = ("image", "agent_pos")
) -> WindowIndex:
    """Training windows of ``name``; pass ``keys=("agent_pos",)`` where no frame is needed (nothing else is loaded)."""
    return WindowIndex(
        EpisodeReader(cfg.path(name)),
        list(keys),
        n_obs_steps=cfg.n_obs_steps,
        horizon=cfg.horizon,
        target="segment_end",
        target_key=keys[0],
    )


# ---------------------------------------------------------------- encoder and feature cache
def train_encoder(cfg: PlayTablePipelineConfig, progress: bool = True):
    """The encoder stage: train the autoencoder on the training frames, or (kind "dino") save the
    local DINOv2 weights as the root's encoder artifact (frozen: nothing to train)."""
    from ...encoders.autoencoder import AUTOENCODER_TRAINING, AutoencoderConfig, train_autoencoder

    e = cfg.encoder
    if e.kind == "dino":
        from ...encoders import build_encoder

        encoder = build_encoder("dino", pretrained=e.pretrained, image_size=e.image_size, pool=e.pool)
        encoder.save(cfg.path("encoder"))
        return load_encoder(cfg)
    config = AutoencoderConfig(
        image_size=e.image_size,
        downsample=e.downsample,
        base_channels=e.base_channels,
        latent_channels=e.latent_channels,
    )
    frames = windows(cfg).load()["image"]
    training = dataclasses.replace(
        AUTOENCODER_TRAINING,
        steps=e.steps,
        batch_size=e.batch_size,
        lr=e.lr,
        checkpoint_every=max(1, min(500, e.steps)),
        seed=cfg.seed,
    )
    train_autoencoder(
        config,
        frames,
        training,
        cfg.path("encoder"),
        progress=progress,
        data_fingerprint=dataset_fingerprint(cfg.path("train.hdf5")),
    )
    return load_encoder(cfg)


def load_encoder(cfg: PlayTablePipelineConfig):
    from ...encoders import load_encoder as load

    return load(cfg.path("encoder"))


def frame_tokens(
    cfg: PlayTablePipelineConfig, encoder, name: str = "train.hdf5", progress: bool = True
) -> torch.Tensor:
    """φ of every frame of ``name`` in WindowIndex order, (F, N, D); cached on disk per encoder + data."""
    from safetensors.torch import save

    from ...atomic import atomic_write_bytes

    cached = cached_tokens(cfg, name)
    if cached is not None:
        return cached
    key = _feature_key(cfg, name)
    path = feature_path(cfg, name)
    frames = windows(cfg, name).load()["image"]
    tokens = torch.from_numpy(encoder.encode_numpy(frames, batch_size=256, progress=progress, desc=f"features {name}"))
    atomic_write_bytes(path, save({"tokens": tokens.contiguous()}, metadata={"key": key}))
    return tokens


def cached_tokens(cfg: PlayTablePipelineConfig, name: str = "train.hdf5") -> torch.Tensor | None:
    """The features :func:`frame_tokens` cached for ``name`` with the current encoder and data, else None."""
    from safetensors import safe_open
    from safetensors.torch import load_file

    path = feature_path(cfg, name)
    if not path.exists():
        return None
    with safe_open(str(path), "pt") as f:
        fresh = (f.metadata() or {}).get("key") == _feature_key(cfg, name)
    return load_file(str(path))["tokens"] if fresh else None


def feature_path(cfg: PlayTablePipelineConfig, name: str) -> Path:
    """Where :func:`frame_tokens` caches the features of ``name`` (keyed inside by data and encoder)."""
    return cfg.path("features") / f"{Path(name).stem}.safetensors"


def _feature_key(cfg: PlayTablePipelineConfig, name: str) -> str:
    return f"{dataset_fingerprint(cfg.path(name))}-{encoder_fingerprint(cfg)}"


def encoder_fingerprint(cfg: PlayTablePipelineConfig) -> str:
    """Hash of the encoder's weights: keys the feature cache and is recorded with the models trained on it."""
    return fingerprint_file(cfg.path("encoder") / "model.safetensors")


def image_features(tokens: torch.Tensor | np.ndarray) -> np.ndarray:
    """(…, N, D) encoder tokens -> (…, N·D) float32: the policy's image feature vector."""
    t = np.asarray(tokens, dtype=np.float32)
    return t.reshape(*t.shape[:-2], -1)


# ---------------------------------------------------------------- base policy
def policy_config(cfg: PlayTablePipelineConfig, feature_dim: int, token_channels: int = 0) -> PolicyConfig:
    """The base policy on ``feature_dim`` cached values per frame (``token_channels`` per token, for
    the keypoint head of ``cfg.policy_keypoints``)."""
    return PolicyConfig(
        action_dim=4,
        horizon=cfg.horizon,
        n_obs_steps=cfg.n_obs_steps,
        n_action_steps=cfg.n_action_steps,
        image_keys=(),
        lowdim_keys=("agent_pos",),
        lowdim_dims=(4,),
        feature_keys=(FEATURE_KEY,),
        feature_dims=(feature_dim,),
        feature_channels=token_channels if cfg.policy_keypoints else 0,
        feature_keypoints=cfg.policy_keypoints,
        image_feature_dim=cfg.policy_feature_dim,
        down_dims=cfg.policy_down_dims,
    )


def feature_windows(cfg: PlayTablePipelineConfig, tokens: torch.Tensor, name: str = "train.hdf5") -> WindowIndex:
    w = windows(cfg, name)
    w.attach(FEATURE_KEY, image_features(tokens))
    return w


def train_base_policy(cfg: PlayTablePipelineConfig, tokens: torch.Tensor, progress: bool = True) -> ReferencePolicy:
    w = feature_windows(cfg, tokens)
    config = policy_config(cfg, tokens.shape[1] * tokens.shape[2], token_channels=tokens.shape[2])
    return train_policy(
        config,
        w,
        cfg.policy,
        cfg.path("policy"),
        window_transform=drop_pixels,
        data_fingerprint=dataset_fingerprint(cfg.path("train.hdf5")),
        progress=progress,
        extra={"encoder": encoder_fingerprint(cfg)},
    )


def drop_pixels(batch: dict) -> dict:
    """Policies train on the cached features, never on the raw frames."""
    return {k: v for k, v in batch.items() if k != "obs/image"}


# ---------------------------------------------------------------- goal-conditioned baselines (GC, GC + HER, CFG)
GOAL_KEY = "goal"  # the goal-conditioned policies' goal: image_features(φ(goal frame)), as for the base policy's view


def train_goal_policy(
    cfg: PlayTablePipelineConfig, tokens: torch.Tensor, stage: str = "gc", progress: bool = True
) -> ReferencePolicy:
    """The base policy's network and budget (``cfg.policy``) with a goal appended to its conditioning.

    ``gc``: goal = the episode's final frame (the outcome-frame convention the goal sets use);
    ``gc_her``: goal = a uniformly drawn later frame of the same episode (hindsight relabelling).
    Both train with goal dropout ``cfg.gc_goal_dropout``, so the same network is also the CFG baseline.
    """
    from ...baselines.gc import GoalWindows, GoalWindowsConfig, goal_conditioned_config

    w = feature_windows(cfg, tokens)
    frame_goals = image_features(tokens)
    goals = GoalWindows(
        w, frame_goals, GoalWindowsConfig(GOAL_KEY, GOAL_MODES[stage], seed=cfg.seed), base_transform=drop_pixels
    )
    config = goal_conditioned_config(
        policy_config(cfg, frame_goals.shape[1], token_channels=tokens.shape[2]),
        goals.goal_dim,
        GOAL_KEY,
        goal_dropout=cfg.gc_goal_dropout,
    )
    return train_policy(
        config,
        w,
        cfg.policy,
        cfg.path(stage),
        window_transform=goals,
        data_fingerprint=dataset_fingerprint(cfg.path("train.hdf5")),
        progress=progress,
        extra={"encoder": encoder_fingerprint(cfg), "goal_mode": GOAL_MODES[stage]},
    )


def stage_done(cfg: PlayTablePipelineConfig, name: str) -> bool:
    """The artifact of a trained stage ("encoder", "policy", a dynamics stage, "gc", "gc_her") exists and reached its steps."""
    path = cfg.path("encoder") if name == "encoder" else cfg.path(name) / "model"
    if not (path / "config.json").exists():
        return False
    if name == "encoder" and cfg.encoder.kind == "dino":
        return True  # pretrained weights, saved whole: no steps to reach
    budget = cfg.policy if name in GOAL_MODES else cfg.dynamics if name in DYNAMICS_VARIANTS else getattr(cfg, name)
    return read_meta(path).get("extra", {}).get("step", 0) >= budget.steps


# ---------------------------------------------------------------- dynamics model
def dynamics_config(cfg: PlayTablePipelineConfig, encoder, stage: str = "dynamics") -> DynamicsConfig:
    """The dynamics model of ``stage``: the main one's shape with the variant's changes (``DYNAMICS_VARIANTS``)."""
    n, d = encoder.latent_shape
    variant = DYNAMICS_VARIANTS[stage]
    narrowing = variant.get("decoder_narrowing")
    return DynamicsConfig(
        num_tokens=n,
        token_dim=d,
        proprio_dim=4,
        action_dim=4,
        horizon=cfg.horizon,
        d_model=cfg.dynamics_d_model,
        num_heads=4,
        num_layers=cfg.dynamics_layers,
        **{
            "num_decoder_layers": 2,
            "decoder_mlp_ratio": 4,
            "decoder_d_model": None if narrowing is None else cfg.dynamics_d_model // narrowing,
            **variant.get("model", {}),
        },
    )


def dynamics_data(
    cfg: PlayTablePipelineConfig, policy: ReferencePolicy, tokens: torch.Tensor, name: str = "train.hdf5"
) -> DynamicsData:
    """Every window of ``name``: (φ(o_t), agent_pos_t, normalised chunk) -> φ(final frame of its episode)."""
    w = windows(cfg, name, keys=("agent_pos",))  # the frames are already ``tokens``: load no image
    cache = w.load()
    ep, t = w.window_episode, w.window_t
    start, last = w.starts[ep], w.starts[ep] + w.lengths[ep] - 1
    b = w.get(np.arange(len(w)))
    return DynamicsData(
        frame_tokens=tokens,
        obs_frame=torch.as_tensor(start + t),
        target_frame=torch.as_tensor(last),
        actions=policy.normalize_actions(torch.as_tensor(b["actions"])),
        proprio=torch.as_tensor(cache["agent_pos"][start + t]),
        progress=torch.as_tensor(b["progress"]),
        episode=torch.as_tensor(ep),
    )


# The ablations' dynamics models (stage -> what differs from the main "dynamics" stage): trained on the
# same data with the same settings but without noise augmentation ("noise_fraction"), with other model
# knobs ("model": DynamicsConfig fields; the paper's full architecture), or with the per-call decoder a
# quarter as wide ("decoder_narrowing": decoder_d_model = dynamics_d_model / 4; 1/16 of the arithmetic per
# guidance call), also with one block and a 2x MLP instead of two and 4x ("light": fewer operations per call).
DYNAMICS_VARIANTS: dict[str, dict] = {
    "dynamics": {},
    "dynamics_no_noise": {"noise_fraction": 0.0},
    "dynamics_full": {"model": {"architecture": "full"}},
    "dynamics_narrow": {"decoder_narrowing": 4},
    "dynamics_light": {"decoder_narrowing": 4, "model": {"num_decoder_layers": 1, "decoder_mlp_ratio": 2}},
}
assert set(DYNAMICS_VARIANTS) == set(DYNAMICS_STAGES)


def train_dynamics_model(
    cfg: PlayTablePipelineConfig,
    policy: ReferencePolicy,
    encoder,
    tokens: torch.Tensor,
    progress: bool = True,
    stage: str = "dynamics",
) -> LatentDynamicsModel:
    """The dynamics model of ``stage`` (a key of ``DYNAMICS_VARIANTS``) into ``<root>/<stage>``."""
    variant = DYNAMICS_VARIANTS[stage]
    data = dynamics_data(cfg, policy, tokens)
    return train_dynamics(
        dynamics_config(cfg, encoder, stage),
        data,
        policy.make_scheduler(),
        cfg.dynamics,
        cfg.path(stage),
        extra={"encoder": encoder_fingerprint(cfg)},
        data_fingerprint=dataset_fingerprint(cfg.path("train.hdf5")),
        progress=progress,
        **({"noise_fraction": variant["noise_fraction"]} if "noise_fraction" in variant else {}),
    )


# ---------------------------------------------------------------- goal sets
def split_heldout(cfg: PlayTablePipelineConfig) -> dict[str, dict[str, list[int]]]:
    """Per behaviour: held-out episodes whose detected behaviour is the commanded one, split into the
    goal set (first ``goals_per_behaviour``) and disjoint diagnostic demos (the rest)."""
    reader = EpisodeReader(cfg.path("heldout.hdf5"))
    out = {}
    for b in BEHAVIOURS:
        eps = [i for i in range(len(reader)) if reader.commanded[i] == b and reader.detected[i] == b]
        if len(eps) < cfg.goals_per_behaviour + 1:
            raise ValueError(
                f"only {len(eps)} successful held-out demos of {b!r}; need goals_per_behaviour + 1 = "
                f"{cfg.goals_per_behaviour + 1}: raise heldout_episodes."
            )
        out[b] = {"goals": eps[: cfg.goals_per_behaviour], "diagnostic": eps[cfg.goals_per_behaviour :]}
    return out


def build_goal_images(cfg: PlayTablePipelineConfig) -> None:
    """``goals.npz``: ``demo_final/<behaviour>`` (K, H, W, 3) uint8 — the outcome frames (episode finals)
    of held-out demos; loaded with ``allow_pickle=False``."""
    reader = EpisodeReader(cfg.path("heldout.hdf5"))
    arrays = {}
    for b, split in split_heldout(cfg).items():
        arrays[f"demo_final/{b}"] = np.stack([reader.episode(i, ["image"]).obs["image"][-1] for i in split["goals"]])
        arrays[f"episodes/{b}"] = np.asarray(split["goals"], np.int64)
    write_npz(cfg.path("goals.npz"), arrays)


def build_underspecified_images(cfg: PlayTablePipelineConfig) -> None:
    """``underspecified.npz``: ``underspecified/<behaviour>`` (K, H, W, 3) uint8 — the behaviour's outcome
    with every other part, the blocks and the gripper at random (``envs.playtable.goals``), K =
    ``goals_per_behaviour``; the goal images of Exp 3."""
    from ...envs.playtable.goals import build_goal_sets

    arrays = build_goal_sets(cfg.goals_per_behaviour, cfg.seed, env_config(cfg), kinds=("underspecified",))
    write_npz(cfg.path("underspecified.npz"), arrays)


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Compressed arrays (no pickles), written atomically."""
    import io

    from ...atomic import atomic_write_bytes

    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


GOAL_KINDS = {"demo_final": "goals.npz", "underspecified": "underspecified.npz"}  # goal-image kind -> its file
SCENE_GOALS = "scene"  # the goal kind rendered per reset instead of stored (runs.scene_goals)


def load_goal_images(path: str | Path, kind: str = "demo_final") -> dict[str, np.ndarray]:
    """``<kind>/<behaviour>`` -> (K, H, W, 3) uint8 from a goals.npz / underspecified.npz (never unpickles)."""
    with np.load(path, allow_pickle=False) as z:
        return {k.split("/", 1)[1]: z[k] for k in z.files if k.startswith(kind + "/")}


# ---------------------------------------------------------------- loading
@dataclasses.dataclass
class PlayTableModels:
    config: PlayTablePipelineConfig
    encoder: Any
    policy: ReferencePolicy
    dynamics: LatentDynamicsModel | None
    goal_images: dict[str, np.ndarray]

    gc: ReferencePolicy | None = None  # goal-conditioned baselines (stages "gc", "gc_her"), when trained
    gc_her: ReferencePolicy | None = None
    underspecified_images: dict[str, np.ndarray] = dataclasses.field(default_factory=dict)
    dynamics_variants: dict[str, LatentDynamicsModel] = dataclasses.field(default_factory=dict)  # the ablations'

    def dynamics_of(self, stage: str = "dynamics") -> LatentDynamicsModel | None:
        """The dynamics model of ``stage`` (``DYNAMICS_VARIANTS``): the main one, or an ablation's when trained."""
        if stage not in DYNAMICS_VARIANTS:
            raise ValueError(f"unknown dynamics model {stage!r}; choose one of {list(DYNAMICS_VARIANTS)}.")
        if stage == "dynamics":
            return self.dynamics
        if stage not in self.dynamics_variants:
            raise FileNotFoundError(f"no trained {stage!r} model: `dynaguide playtable-train --stages {stage}`.")
        return self.dynamics_variants[stage]

    def goal_images_of(self, kind: str = "demo_final") -> dict[str, np.ndarray]:
        """Goal images per behaviour of ``kind`` (a key of ``GOAL_KINDS``)."""
        if kind not in GOAL_KINDS:
            raise ValueError(f"unknown goal kind {kind!r}; choose one of {list(GOAL_KINDS)}.")
        return self.goal_images if kind == "demo_final" else self.underspecified_images

    def fingerprints(
        self, method: str = "base", goal_kind: str = "demo_final", dynamics: str = "dynamics"
    ) -> dict[str, str]:
        """Hashes of the weights (and goal images of ``goal_kind``) a run of ``method`` uses: the results
        row's provenance."""
        from ...artifact import fingerprint_arrays, fingerprint_state

        goal_policy = GOAL_POLICIES.get(method)
        policy = self.policy if goal_policy is None else getattr(self, goal_policy)
        if policy is None:
            raise FileNotFoundError(
                f"method {method!r} needs the {goal_policy!r} policy: `dynaguide playtable-train "
                f"--stages {goal_policy}`."
            )
        out = {
            "policy": fingerprint_state(policy.state_dict()),
            "encoder": fingerprint_state(self.encoder.state_dict()),
        }
        if method in ("dynaguide", "rank"):
            out["dynamics"] = fingerprint_state(self.dynamics_of(dynamics).state_dict())
        if method not in ("base", "itps") and goal_kind == SCENE_GOALS:
            out["goals"] = "scene: rendered from each reset"  # no stored images; the rendering code decides
        elif method not in ("base", "itps"):
            images = self.goal_images_of(goal_kind)
            out["goals"] = fingerprint_arrays(*[x for k, v in sorted(images.items()) for x in (k, v)])
        return out

    @classmethod
    def load(cls, root: str | Path) -> "PlayTableModels":
        cfg = PlayTablePipelineConfig.load(root)
        cfg.root = str(root)
        dyn = cfg.path("dynamics") / "model"
        goal_policies = {
            name: load_policy(cfg.path(name) / "model") for name in GOAL_MODES if stage_done(cfg, name)
        }  # only finished ones: a half-trained baseline is never evaluated
        return cls(
            cfg,
            load_encoder(cfg),
            load_policy(cfg.path("policy") / "model"),
            load_dynamics_model(dyn) if (dyn / "config.json").exists() else None,
            load_goal_images(cfg.path("goals.npz")) if cfg.path("goals.npz").exists() else {},
            **goal_policies,
            underspecified_images=(
                load_goal_images(cfg.path("underspecified.npz"), "underspecified")
                if cfg.path("underspecified.npz").exists()
                else {}
            ),
            dynamics_variants={
                stage: load_dynamics_model(cfg.path(stage) / "model")
                for stage in DYNAMICS_VARIANTS
                if stage != "dynamics" and stage_done(cfg, stage)
            },
        )


def run_pipeline(cfg: PlayTablePipelineConfig, progress: bool = True, stages: tuple[str, ...] = DEFAULT_STAGES) -> dict:
    """Run ``stages`` in order, skipping finished ones; returns the seconds of each stage that had work
    to do now (a complete collection, cached features or a finished model is not timed).

    The encoder and features are built whenever a later stage needs them. The dynamics stage needs
    only the policy's action normalisation (fixed from the data before its first step), so it can run
    in a second process beside the policy stage once the policy's first checkpoint exists.
    """
    import time

    unknown = set(stages) - set(STAGES)
    if unknown:
        raise ValueError(f"unknown stages {sorted(unknown)}; expected some of {STAGES}.")
    cfg.path("").mkdir(parents=True, exist_ok=True)
    cfg.save()
    seconds: dict[str, float] = {}

    def timed(name, fn, *args):
        t0 = time.time()
        out = fn(*args)
        seconds[name] = time.time() - t0
        return out

    if "collect" in stages:
        t0 = time.time()
        if collect(cfg, progress):
            seconds["collect"] = time.time() - t0
    if "goals" in stages and not cfg.path("goals.npz").exists():
        timed("goals", build_goal_images, cfg)
    if "goals" in stages and not cfg.path("underspecified.npz").exists():
        timed("underspecified", build_underspecified_images, cfg)
    if not ({"encoder", "features", "policy", *DYNAMICS_VARIANTS, *GOAL_MODES} & set(stages)):
        return seconds
    if not stage_done(cfg, "encoder"):
        timed("encoder", train_encoder, cfg, progress)
    encoder = load_encoder(cfg)
    tokens = cached_tokens(cfg, "train.hdf5")
    if tokens is None:
        tokens = timed("features", frame_tokens, cfg, encoder, "train.hdf5", progress)
    if "policy" in stages and not stage_done(cfg, "policy"):
        timed("policy", train_base_policy, cfg, tokens, progress)
    for stage in DYNAMICS_VARIANTS:
        if stage not in stages or stage_done(cfg, stage):
            continue
        if not (cfg.path("policy") / "model" / "config.json").exists():
            raise FileNotFoundError(
                f"no policy checkpoint under {cfg.path('policy')}: the dynamics model is trained "
                "on chunks normalised with the policy's statistics; run the policy stage first "
                "(its first checkpoint suffices)."
            )
        policy = load_policy(cfg.path("policy") / "model")
        timed(stage, train_dynamics_model, cfg, policy, encoder, tokens, progress, stage)
    for stage in GOAL_MODES:
        if stage in stages and not stage_done(cfg, stage):
            timed(stage, train_goal_policy, cfg, tokens, stage, progress)
    return seconds
