"""The touch-cubes pipeline steps (collect, train policy / classifier / encoder / dynamics model / GC nets), each resumable."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import torch

from ...artifact import fingerprint_state, save_artifact
from ...baselines.gc import GOAL_MODES  # training steps "gc" / "gc_her"; method -> network
from ...data.store import EpisodeReader, EpisodeWriter, dataset_fingerprint
from ...data.windows import WindowIndex
from ...dynamics.configuration_dynamics import DynamicsConfig
from ...dynamics.diagnostics import action_sensitivity, error_by_progress
from ...dynamics.modeling_dynamics import LatentDynamicsModel
from ...baselines.classifier import KIND as CLASSIFIER_KIND
from ...baselines.classifier import OutcomeClassifier, OutcomeClassifierConfig, load_classifier
from ...dynamics.training import DynamicsData, noise_augment, train_dynamics
from ...envs.touchcubes import (
    BEHAVIOURS,
    ScriptedReacherConfig,
    TouchCubesConfig,
    collect_demos,
)
from ...policy import ReferencePolicy, PolicyConfig, train_policy
from ...train_state import STATE_FILE, check_no_legacy, read_train_info
from .config import FEATURE_KEY, GOAL_DROPOUT, GOAL_KEY, ToyConfig, classifier_features, window_features


def collect(cfg: ToyConfig, progress: bool = True) -> None:
    env_config = TouchCubesConfig(image_size=cfg.image_size)
    expert = dataclasses.asdict(cfg.expert)
    for name, n, seed in (
        ("train.hdf5", cfg.train_episodes, cfg.seed),
        ("heldout.hdf5", cfg.heldout_episodes, cfg.seed + 1),
    ):
        path = cfg.path(name)
        if path.exists():
            _check_stored(path, expert, n)
            continue
        with EpisodeWriter(
            path, "touchcubes", {**env_config.to_dict(), "collection": {"seed": seed, "expert": expert}}, resume=True
        ) as w:
            from tqdm.auto import tqdm

            for demo in tqdm(
                collect_demos(n, seed, env_config, cfg.expert, start=len(w)),
                total=n,
                initial=len(w),
                desc=f"collect {name}",
                disable=not progress,
            ):
                # the privileged state is stored as an observation too, so windows can serve it as features
                w.add_episode(
                    demo.actions, {**demo.obs, "state": demo.states}, demo.states, demo.commanded, demo.detected
                )


# Data collected before the expert was recorded: the shipped models' expert (also the default today).
LEGACY_EXPERT = dataclasses.asdict(ScriptedReacherConfig(max_control_points=2, normal_offset=0.2, along_offset=0.1))


def _check_stored(path, expert: dict, n: int) -> None:
    """A root's demos are one expert's, as many as asked for: refuse to train on others silently."""
    reader = EpisodeReader(path)
    stored = reader.env_config.get("collection", {}).get("expert", LEGACY_EXPERT)
    if stored != expert:
        changed = {k: (stored.get(k), v) for k, v in expert.items() if stored.get(k) != v}
        raise ValueError(
            f"'{path}' holds demos of another expert (stored vs requested: {changed}); pass the stored "
            "--expert-control-points / --expert-normal-offset or a new --root."
        )
    if len(reader) != n:
        raise ValueError(
            f"'{path}' holds {len(reader)} demos, not the {n} asked for; pass that many (--train-episodes for "
            "train.hdf5) or a new --root."
        )


def policy_config(cfg: ToyConfig, feature_dim: int | None = None) -> PolicyConfig:
    """The base policy's network; ``feature_dim`` (the encoder's latent size) for ``observation="pixels"``."""
    if cfg.observation == "pixels":
        if feature_dim is None:
            raise ValueError("a pixel-observing policy needs feature_dim, the size of its frozen encoder's latent")
        view = dict(
            lowdim_keys=("agent_pos",), lowdim_dims=(2,), feature_keys=(FEATURE_KEY,), feature_dims=(feature_dim,)
        )
    else:
        view = dict(lowdim_keys=("agent_pos", "rel_state"), lowdim_dims=(2, 10))
    return PolicyConfig(
        action_dim=2,
        horizon=cfg.horizon,
        n_obs_steps=cfg.n_obs_steps,
        n_action_steps=cfg.n_action_steps,
        image_keys=(),
        down_dims=cfg.down_dims,
        **view,
    )


def windows(
    cfg: ToyConfig, name: str = "train.hdf5", horizon: int | None = None, history: int | None = None
) -> WindowIndex:
    """Training windows; ``history`` frames of observation (default: the policy's ``cfg.n_obs_steps``)."""
    return WindowIndex(
        EpisodeReader(cfg.path(name)),
        ["image", "agent_pos", "state"],
        n_obs_steps=history or cfg.n_obs_steps,
        horizon=horizon or cfg.horizon,
        target="segment_end",
        target_key="image",
    )


def train_toy_policy(cfg: ToyConfig, encoder=None, progress: bool = True) -> ReferencePolicy:
    """The base policy; observing pixels, it trains on φ of every stored frame, encoded once here."""
    w, transform, extra, feature_dim = windows(cfg), window_features, {}, None
    if cfg.observation == "pixels":
        if encoder is None:
            raise ValueError("observation='pixels': the policy sees φ(frame); train the toy's encoder first.")
        from ...baselines.gc import encode_frame_goals

        features = encode_frame_goals(w, encoder, key="image")
        w.attach(FEATURE_KEY, features)
        transform, feature_dim = _pixels_only, features.shape[1]
        extra = {"encoder": fingerprint_state(encoder.state_dict())}
    return train_policy(
        policy_config(cfg, feature_dim),
        w,
        cfg.policy,
        cfg.path("policy"),
        window_transform=transform,
        data_fingerprint=dataset_fingerprint(cfg.path("train.hdf5")),
        progress=progress,
        extra=extra,
    )


def _pixels_only(batch: dict[str, Any]) -> dict[str, Any]:
    """A pixel-observing policy's batch: cached features and position, never the privileged layout."""
    out = window_features(batch)
    return {k: v for k, v in out.items() if k not in ("obs/state", "obs/rel_state", "obs/image")}


def train_goal_policy(cfg: ToyConfig, encoder, step: str = "gc", progress: bool = True) -> ReferencePolicy:
    """The base policy's network and budget (``cfg.policy``) conditioned on a goal frame (GC / GC + HER / CFG)."""
    from ...baselines.gc import GoalWindows, GoalWindowsConfig, encode_frame_goals, goal_conditioned_config

    if cfg.observation != "state":
        raise ValueError(f"the goal-conditioned baselines observe the layout: train {step!r} with observation='state'.")
    w = windows(cfg)
    frame_goals = encode_frame_goals(w, encoder)
    goals = GoalWindows(
        w, frame_goals, GoalWindowsConfig(GOAL_KEY, GOAL_MODES[step], seed=cfg.seed), base_transform=window_features
    )
    config = goal_conditioned_config(policy_config(cfg), goals.goal_dim, GOAL_KEY, goal_dropout=GOAL_DROPOUT)
    return train_policy(
        config,
        w,
        cfg.policy,
        cfg.path(step),
        window_transform=goals,
        data_fingerprint=dataset_fingerprint(cfg.path("train.hdf5")),
        progress=progress,
        extra={"goal_mode": GOAL_MODES[step]},
    )


def _normalised_chunks(policy: ReferencePolicy, batch: dict[str, Any]) -> torch.Tensor:
    return policy.normalize_actions(torch.as_tensor(window_features(batch)["actions"]))


def train_classifier(cfg: ToyConfig, policy: ReferencePolicy, progress: bool = True) -> OutcomeClassifier:
    from ...training import train

    w = windows(cfg, history=1)  # the classifier reads the latest frame
    scheduler = policy.make_scheduler()
    labels = np.array([BEHAVIOURS.index(lab) for lab in w.labels])
    config = OutcomeClassifierConfig(feature_dim=12, action_dim=2, horizon=cfg.horizon, classes=BEHAVIOURS)
    torch.manual_seed(cfg.classifier.seed)
    model = OutcomeClassifier(config)

    def sample(g):
        idx = torch.randint(len(w), (cfg.classifier.batch_size,), generator=g).numpy()
        b = w.get(idx)
        a = noise_augment(_normalised_chunks(policy, b), scheduler, g)
        feats = classifier_features(b["obs/agent_pos"][:, -1], b["obs/state"][:, -1])
        return {
            "features": torch.as_tensor(feats),
            "actions": a,
            "label": torch.as_tensor(labels[w.window_episode[idx]]),
        }

    def save(m, info):
        save_artifact(
            cfg.path("classifier") / "model",
            CLASSIFIER_KIND,
            config,
            m.state_dict(),
            dataset_fingerprint(cfg.path("train.hdf5")),
            {"step": info["step"]},
        )

    train(
        model,
        lambda m, b: m.loss(b),
        sample,
        cfg.classifier,
        cfg.path("classifier"),
        save,
        progress=progress,
        desc="classifier",
    )
    return load_classifier(cfg.path("classifier") / "model")


def train_encoder(cfg: ToyConfig, progress: bool = True):
    from ...encoders.autoencoder import AUTOENCODER_TRAINING, AutoencoderConfig, train_autoencoder

    frames = windows(cfg).load()["image"]
    training = dataclasses.replace(AUTOENCODER_TRAINING, steps=cfg.encoder_steps, batch_size=32, seed=cfg.seed)
    train_autoencoder(
        AutoencoderConfig(image_size=cfg.image_size),
        frames,
        training,
        cfg.path("encoder"),
        progress=progress,
        data_fingerprint=dataset_fingerprint(cfg.path("train.hdf5")),
    )
    return load_toy_encoder(cfg)


def load_toy_encoder(cfg: ToyConfig):
    from ...encoders import load_encoder

    return load_encoder(cfg.path("encoder"))


def encode_frames(encoder, frames: np.ndarray, batch: int = 512) -> torch.Tensor:
    with torch.no_grad():
        return torch.cat([encoder(frames[i : i + batch]) for i in range(0, len(frames), batch)])


def dynamics_data(cfg: ToyConfig, policy: ReferencePolicy, encoder, name: str = "train.hdf5") -> DynamicsData:
    w = windows(cfg, name, history=1)  # the dynamics model reads the latest frame
    cache = w.load()
    tokens = encode_frames(encoder, cache["image"])
    ep, t = w.window_episode, w.window_t
    start, last = w.starts[ep], w.starts[ep] + w.lengths[ep] - 1
    b = w.get(np.arange(len(w)))
    return DynamicsData(
        frame_tokens=tokens,
        obs_frame=torch.as_tensor(start + t),
        target_frame=torch.as_tensor(last),
        actions=_normalised_chunks(policy, b),
        proprio=torch.as_tensor(cache["agent_pos"][start + t]),
        progress=torch.as_tensor(b["progress"]),
        episode=torch.as_tensor(ep),
    )


def dynamics_config(cfg: ToyConfig, encoder, architecture: str = "cached") -> DynamicsConfig:
    n, d = encoder.latent_shape
    return DynamicsConfig(
        architecture=architecture,
        num_tokens=n,
        token_dim=d,
        proprio_dim=2,
        action_dim=2,
        horizon=cfg.horizon,
        d_model=cfg.dynamics_d_model,
        num_heads=4,
        num_layers=2,
        num_decoder_layers=2,
        decoder_mlp_ratio=4,
    )


def train_toy_dynamics(cfg: ToyConfig, policy: ReferencePolicy, encoder, progress: bool = True) -> LatentDynamicsModel:
    data = dynamics_data(cfg, policy, encoder)
    model = train_dynamics(
        dynamics_config(cfg, encoder),
        data,
        policy.make_scheduler(),
        cfg.dynamics,
        cfg.path("dynamics"),
        data_fingerprint=dataset_fingerprint(cfg.path("train.hdf5")),
        progress=progress,
    )
    held = dynamics_data(cfg, policy, encoder, "heldout.hdf5")
    report = {
        "action_sensitivity": action_sensitivity(model, held),
        "error_by_progress": error_by_progress(model, held),
    }
    from accelerate import PartialState

    from ...atomic import atomic_write_json

    if PartialState().is_main_process:  # one writer under `accelerate launch`
        atomic_write_json(cfg.path("dynamics") / "diagnostics.json", report)
    return model


def goal_latents(cfg: ToyConfig, encoder) -> dict[str, torch.Tensor]:
    """Final frames of held-out demos, `goals_per_target` per colour, embedded with φ (the paper's choice)."""
    reader = EpisodeReader(cfg.path("heldout.hdf5"))
    out = {}
    for colour in BEHAVIOURS:
        eps = [i for i, lab in enumerate(reader.detected) if lab == colour][: cfg.goals_per_target]
        if not eps:
            raise ValueError(f"no held-out demo ended in {colour!r}: collect more held-out episodes.")
        frames = np.stack([reader.episode(i, ["image"]).obs["image"][-1] for i in eps])
        out[colour] = encode_frames(encoder, frames)
    return out


def step_done(cfg: ToyConfig, name: str) -> bool:
    """Whether step ``name`` finished: read from its training state's JSON header (nothing is unpickled)."""
    check_no_legacy(cfg.path(name))
    state = cfg.path(name) / STATE_FILE
    if not state.exists():
        return False
    return read_train_info(state)["step"] >= (cfg.policy if name in GOAL_MODES else getattr(cfg, name)).steps


TRAIN_STEPS = ("policy", "classifier", "encoder", "dynamics", "gc", "gc_her")
DEFAULT_TRAIN_STEPS = TRAIN_STEPS[:4]  # "gc" / "gc_her": the goal-conditioned baselines, on request


def encoder_done(cfg: ToyConfig) -> bool:
    from ...encoders.autoencoder import training_dir

    state = training_dir(cfg.path("encoder")) / STATE_FILE
    if state.exists():
        return read_train_info(state)["step"] >= cfg.encoder_steps
    return (cfg.path("encoder") / "config.json").exists()  # trained before the state moved out of the artifact
