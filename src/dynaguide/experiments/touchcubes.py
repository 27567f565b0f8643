"""The touch-cubes experiment (paper App. A.1): a base policy that goes to any of four coloured
squares, steered to the one we ask for — by the paper's toy method (an outcome classifier) and by
the general latent dynamics model with goal images.

Pipeline, each step resumable and written under ``ToyConfig.root``::

    collect        train.hdf5 (scripted demos, balanced colours), heldout.hdf5 (goal images)
    policy/        reference diffusion policy on the demos (agent-relative targets, state features)
    classifier/    outcome classifier p(colour | o, a^k), noise-augmented
    encoder/       convolutional autoencoder on the demo frames (the latent guidance space)
    dynamics/      latent dynamics model: autoencoder tokens of o_t + agent position + chunk -> final frame
    evaluate       results.json, plot, GIF for every run of `toy_runs`

Observation features: the policy sees the square layout relative to the agent (privileged state,
`rel_state`) and the agent position; the dynamics model and goal images work on pixels.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from ..artifact import save_artifact
from ..baselines.gc import GOAL_MODES, GOAL_POLICIES  # training steps "gc" / "gc_her"; method -> network
from ..data.store import EpisodeReader, EpisodeWriter, WindowIndex, dataset_fingerprint
from ..dynamics.configuration_dynamics import DynamicsConfig
from ..dynamics.diagnostics import action_sensitivity, error_by_progress
from ..dynamics.encoded import EncodedDynamics, load_dynamics_model
from ..dynamics.modeling_dynamics import LatentDynamicsModel
from ..baselines.classifier import KIND as CLASSIFIER_KIND
from ..baselines.classifier import OutcomeClassifier, OutcomeClassifierConfig, load_classifier
from ..dynamics.training import DynamicsData, noise_augment, train_dynamics
from ..envs.touchcubes import (
    BEHAVIOURS,
    TouchCubesConfig,
    TouchCubesVecEnv,
    absolute_to_relative,
    collect_demos,
    relative_to_absolute,
)
from ..guidance import DynaGuide, GoalSet, GuidanceConfig, ObjectiveGuide, SamplerConfig, classifier_objective
from ..guidance.goal_bank import FILE as GOALS_FILE, LEGACY_FILE as LEGACY_GOALS_FILE, load_goal_bank, save_goal_bank
from ..policy import ReferencePolicy, PolicyConfig, PolicyRunner, load_policy, train_policy
from ..train_state import STATE_FILE, check_no_legacy, read_train_info
from ..training import TrainConfig

RELATIVE_SCALE = 0.85  # agent-relative action range: targets up to 0.85 units from the agent
# the baselines' knobs, chosen on validation scenes (seeds 200000+; results/touchcubes_validation/baselines)
ITPS_SCALE = 256.0
CFG_SCALE = 8.0
GUIDED_REPEATS = 4  # M of every gradient-guided run (DynaGuide, classifier, itps), as in the paper


@dataclass
class ToyConfig:
    """Sizes of the toy pipeline (defaults: the committed results; `tiny()` for tests)."""

    root: str = "runs/touchcubes"
    train_episodes: int = 3000
    heldout_episodes: int = 400
    image_size: int = 64
    seed: int = 0
    horizon: int = 16
    n_action_steps: int = 8
    down_dims: tuple[int, ...] = (32, 64, 128)
    policy: TrainConfig = dataclasses.field(
        default_factory=lambda: TrainConfig(steps=32000, batch_size=64, lr=1e-3, warmup_steps=200, checkpoint_every=500)
    )
    classifier: TrainConfig = dataclasses.field(
        default_factory=lambda: TrainConfig(steps=6000, batch_size=256, lr=1e-3, ema_decay=None, checkpoint_every=2000)
    )
    encoder_steps: int = 1500
    dynamics: TrainConfig = dataclasses.field(
        default_factory=lambda: TrainConfig(steps=3000, batch_size=64, lr=1e-3, checkpoint_every=500)
    )
    dynamics_d_model: int = 128
    goals_per_target: int = 20

    @classmethod
    def tiny(cls, root: str) -> "ToyConfig":
        small = lambda steps, bs: TrainConfig(
            steps=steps, batch_size=bs, lr=2e-3, warmup_steps=5, checkpoint_every=steps, log_every=5
        )
        return cls(
            root=root,
            train_episodes=48,
            heldout_episodes=24,
            down_dims=(16, 32),
            policy=small(30, 16),
            classifier=small(30, 32),
            encoder_steps=20,
            dynamics=small(20, 16),
            dynamics_d_model=32,
            goals_per_target=4,
        )

    def path(self, name: str) -> Path:
        return Path(self.root) / name


# ---------------------------------------------------------------- features and action space
def rel_state(state: np.ndarray) -> np.ndarray:
    """(…, 12) privileged state -> (…, 10): the four square centres relative to the agent, and its velocity."""
    pos, vel, centres = state[..., 0:2], state[..., 2:4], state[..., 4:12]
    rel = centres - np.tile(pos, 4)
    return np.concatenate([rel, vel], axis=-1).astype(np.float32)


def obs_features(obs_history: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The policy's observation features from a raw observation history (B, n_obs, …)."""
    return {"agent_pos": obs_history["agent_pos"], "rel_state": rel_state(obs_history["state"])}


def window_features(batch: dict[str, Any]) -> dict[str, Any]:
    """A store window batch in the policy's terms: features + agent-relative action chunks."""
    pos_t = batch["obs/agent_pos"][:, -1]  # agent position when the chunk starts (B, 2)
    out = dict(batch)
    out["obs/rel_state"] = rel_state(batch["obs/state"])
    out["actions"] = absolute_to_relative(batch["actions"], pos_t, RELATIVE_SCALE)
    return out


def to_env_actions(actions: np.ndarray, obs_history: dict[str, np.ndarray]) -> np.ndarray:
    return np.clip(relative_to_absolute(actions, obs_history["agent_pos"][:, -1], RELATIVE_SCALE), -1, 1)


def classifier_features(agent_pos: np.ndarray, state: np.ndarray) -> np.ndarray:
    """(B, 12): agent position + relative layout of the latest frame."""
    return np.concatenate([agent_pos, rel_state(state)], axis=-1).astype(np.float32)


# ---------------------------------------------------------------- pipeline steps
def collect(cfg: ToyConfig, progress: bool = True) -> None:
    env_config = TouchCubesConfig(image_size=cfg.image_size)
    for name, n, seed in (
        ("train.hdf5", cfg.train_episodes, cfg.seed),
        ("heldout.hdf5", cfg.heldout_episodes, cfg.seed + 1),
    ):
        path = cfg.path(name)
        if path.exists():
            continue
        with EpisodeWriter(
            path, "touchcubes", {**env_config.to_dict(), "collection": {"seed": seed}}, resume=True
        ) as w:
            from tqdm.auto import tqdm

            for demo in tqdm(
                collect_demos(n, seed, env_config, start=len(w)),
                total=n,
                initial=len(w),
                desc=f"collect {name}",
                disable=not progress,
            ):
                # the privileged state is stored as an observation too, so windows can serve it as features
                w.add_episode(
                    demo.actions, {**demo.obs, "state": demo.states}, demo.states, demo.commanded, demo.detected
                )


def policy_config(cfg: ToyConfig) -> PolicyConfig:
    return PolicyConfig(
        action_dim=2,
        horizon=cfg.horizon,
        n_obs_steps=2,
        n_action_steps=cfg.n_action_steps,
        image_keys=(),
        lowdim_keys=("agent_pos", "rel_state"),
        lowdim_dims=(2, 10),
        down_dims=cfg.down_dims,
    )


def windows(cfg: ToyConfig, name: str = "train.hdf5", horizon: int | None = None) -> WindowIndex:
    return WindowIndex(
        EpisodeReader(cfg.path(name)),
        ["image", "agent_pos", "state"],
        n_obs_steps=2,
        horizon=horizon or cfg.horizon,
        target="segment_end",
        target_key="image",
    )


def train_toy_policy(cfg: ToyConfig, progress: bool = True) -> ReferencePolicy:
    return train_policy(
        policy_config(cfg),
        windows(cfg),
        cfg.policy,
        cfg.path("policy"),
        window_transform=window_features,
        data_fingerprint=dataset_fingerprint(cfg.path("train.hdf5")),
        progress=progress,
    )


GOAL_KEY = "goal"  # the goal-conditioned baselines' goal: φ(goal frame) flattened, the same φ as the goal banks
GOAL_DROPOUT = 0.1  # both train with goal dropout, so "gc" is also the CFG baseline's network


def train_goal_policy(cfg: ToyConfig, encoder, step: str = "gc", progress: bool = True) -> ReferencePolicy:
    """The base policy's network and budget (``cfg.policy``) conditioned on a goal frame (GC / GC + HER / CFG)."""
    from ..baselines.gc import GoalWindows, GoalWindowsConfig, encode_frame_goals, goal_conditioned_config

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
    from ..training import train

    w = windows(cfg)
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
    from ..encoders.autoencoder import AutoencoderConfig, train_autoencoder

    frames = windows(cfg).load()["image"]
    train_autoencoder(
        frames,
        AutoencoderConfig(image_size=cfg.image_size),
        cfg.encoder_steps,
        batch_size=32,
        out_dir=cfg.path("encoder"),
        seed=cfg.seed,
        data_fingerprint=dataset_fingerprint(cfg.path("train.hdf5")),
        progress=progress,
    )
    return load_toy_encoder(cfg)


def load_toy_encoder(cfg: ToyConfig):
    from ..encoders import load_encoder

    return load_encoder(cfg.path("encoder"))


def encode_frames(encoder, frames: np.ndarray, batch: int = 512) -> torch.Tensor:
    with torch.no_grad():
        return torch.cat([encoder(frames[i : i + batch]) for i in range(0, len(frames), batch)])


def dynamics_data(cfg: ToyConfig, policy: ReferencePolicy, encoder, name: str = "train.hdf5") -> DynamicsData:
    w = windows(cfg, name)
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

    from ..atomic import atomic_write_json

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


# ---------------------------------------------------------------- guides
def classifier_guide_factory(classifier: OutcomeClassifier, weights, scale: float) -> Callable:
    weights = torch.as_tensor(weights, dtype=torch.float32)

    def factory(obs_history):
        feats = torch.as_tensor(classifier_features(obs_history["agent_pos"][:, -1], obs_history["state"][:, -1]))
        return ObjectiveGuide(classifier_objective(lambda a: classifier(feats, a), weights), scale)

    return factory


def scene_goal_source(embed_goals: Callable, seek=(), avoid=(), sigma: float = GoalSet.sigma) -> Callable:
    """``obs_history -> GoalSet``: per-scene goal renders of the sought / avoided colours (see
    :func:`scene_goal_images`), embedded with ``embed_goals`` (frames -> latents), ``(B, 4·colours, …)`` per sample."""

    def embed(state: np.ndarray, colours) -> torch.Tensor | None:
        if not colours:
            return None
        banks = []
        for c in colours:
            images = scene_goal_images(state, c)  # (B, 4, H, W, 3)
            with torch.no_grad():
                latents = embed_goals(images.reshape(-1, *images.shape[2:]))  # (B·4, N, D)
            banks.append(latents.view(state.shape[0], len(SIDES), *latents.shape[1:]))
        return torch.cat(banks, dim=1)

    cache: dict[bytes, GoalSet] = {}

    def goals(obs_history: dict[str, np.ndarray]) -> GoalSet:
        state = obs_history["state"][:, -1]
        # the renders depend only on the square centres, which never move within an episode: a batch's
        # goals are computed at its first chunk and reused (bit for bit the same) until the scenes change
        key = np.ascontiguousarray(state[:, 4:12]).tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = GoalSet(embed(state, seek), embed(state, avoid), sigma=sigma, per_sample=True)
        return cache[key]

    return goals


def square_centre(colour: str) -> Callable:
    """``obs_history -> (B, 2)``: the centre of ``colour``'s square in the latest frame (ITPS's target point)."""
    c = BEHAVIOURS.index(colour)
    return lambda obs_history: obs_history["state"][:, -1, 4 + 2 * c : 6 + 2 * c]


def class_weights(seek: tuple[str, ...] = (), avoid: tuple[str, ...] = ()) -> list[float]:
    """d = Σ w_c log p_c: +1 on sought colours; avoided ones share −1 (the paper's (1, −⅓, −⅓, −⅓) is seek-one-avoid-rest)."""
    w = [0.0] * len(BEHAVIOURS)
    for c in seek:
        w[BEHAVIOURS.index(c)] += 1.0
    for c in avoid:
        w[BEHAVIOURS.index(c)] -= 1.0 / len(avoid) if seek else 1.0
    return w


SIDES = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]], dtype=np.float32)


def scene_goal_images(states: np.ndarray, colour: str, config: TouchCubesConfig | None = None) -> np.ndarray:
    """(B, 12) states -> (B, 4, H, W, 3): each scene with the agent touching ``colour``'s square from each side.

    The CALVIN-like case of fixed objects: goal images that show the *current* layout (privileged
    scene state), unlike held-out demo finals whose squares sit elsewhere.
    """
    from ..envs.touchcubes import render_states

    config = config or TouchCubesConfig()
    c = BEHAVIOURS.index(colour)
    centres = states[:, 4 + 2 * c : 6 + 2 * c]  # (B, 2)
    reach = config.square_half_size + 0.9 * config.agent_radius
    goal = np.repeat(states[:, None], len(SIDES), axis=1).copy()  # (B, 4, 12)
    goal[..., 0:2] = centres[:, None] + reach * SIDES[None]
    goal[..., 2:4] = 0.0
    images = render_states(goal.reshape(-1, states.shape[1]), config)
    return images.reshape(states.shape[0], len(SIDES), *images.shape[1:])


def latent_goal_set(latents: dict[str, torch.Tensor], seek=(), avoid=(), sigma: float = GoalSet.sigma) -> GoalSet:
    pos = torch.cat([latents[c] for c in seek]) if seek else None
    neg = torch.cat([latents[c] for c in avoid]) if avoid else None
    return GoalSet(pos, neg, sigma=sigma)


# ---------------------------------------------------------------- evaluation
TOY_METHODS = ("base", "classifier", "dynaguide", "rank", "itps", "gc", "gc-her", "cfg")


@dataclass
class ToyRun:
    """One evaluated setting: a method, what it seeks/avoids, and the sampler settings.

    method: ``"base"`` (no guidance), ``"classifier"`` (the paper's toy method: d = Σ w_c log p_c),
    ``"dynaguide"`` (latent dynamics model + goal images, Eq. 2), or a baseline of
    ``dynaguide.baselines``: ``"rank"`` (N samples, best by Eq. 2), ``"itps"`` (position guidance
    to the target square's centre), ``"gc"`` / ``"gc-her"`` (goal-conditioned policies), ``"cfg"``.
    ``scale`` is λ for guided methods and w for cfg; ``num_samples`` is N for rank.
    """

    name: str
    method: str
    seek: tuple[str, ...] = ()
    avoid: tuple[str, ...] = ()
    scale: float = 0.0
    repeats: int = 1
    mode: str = "renoise"
    sigma: float = GoalSet.sigma
    goals: str = "heldout"  # goal images: "heldout" demo finals, or "scene" renders of the current layout
    num_samples: int = 4  # rank only

    def __post_init__(self) -> None:
        import math

        self.seek, self.avoid = tuple(self.seek), tuple(self.avoid)
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"ToyRun.name must be a non-empty string, got {self.name!r}.")
        if self.method not in TOY_METHODS:
            raise ValueError(f"ToyRun {self.name!r}: unknown method {self.method!r}; use one of {list(TOY_METHODS)}.")
        from ..baselines import check_run_knobs

        check_run_knobs(f"ToyRun {self.name!r}", self.method, self.seek, self.avoid, self.num_samples)
        unknown = [c for c in self.seek + self.avoid if c not in BEHAVIOURS]
        if unknown:
            raise ValueError(f"ToyRun {self.name!r}: unknown colours {unknown}; choose from {list(BEHAVIOURS)}.")
        if self.method != "base" and not (self.seek or self.avoid):
            raise ValueError(f"ToyRun {self.name!r}: a guided run needs a colour to seek or avoid.")
        for name in ("scale", "sigma"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"ToyRun {self.name!r}: {name} must be a finite number, got {value!r}.")
        if self.sigma <= 0:
            raise ValueError(f"ToyRun {self.name!r}: sigma must be > 0, got {self.sigma!r}.")
        if isinstance(self.repeats, bool) or not isinstance(self.repeats, int) or self.repeats < 1:
            raise ValueError(f"ToyRun {self.name!r}: repeats must be an integer >= 1, got {self.repeats!r}.")
        if self.goals not in ("heldout", "scene"):
            raise ValueError(f"ToyRun {self.name!r}: goals must be 'heldout' or 'scene', got {self.goals!r}.")

    def settings(self) -> dict:
        """The run's fields as recorded in its row's provenance (``baselines.run_settings``)."""
        from ..baselines import run_settings

        return run_settings(self)

    @property
    def target(self) -> str:
        parts = [f"seek {'+'.join(self.seek)}"] if self.seek else []
        parts += [f"avoid {'+'.join(self.avoid)}"] if self.avoid else []
        return self.seek[0] if len(self.seek) == 1 and not self.avoid else (", ".join(parts) or "none")

    @property
    def target_labels(self) -> list[str]:
        if self.seek:
            return list(self.seek)
        return []


def default_runs(classifier_scale: float, latent_scale: float, sigma: float) -> list[ToyRun]:
    runs = [ToyRun("base", "base")]
    for c in BEHAVIOURS:
        runs.append(ToyRun(f"classifier-{c}", "classifier", (c,), scale=classifier_scale, repeats=4))
    runs += [
        ToyRun("classifier-blue-not-red", "classifier", ("blue",), ("red",), classifier_scale, 4),
        ToyRun("classifier-not-red", "classifier", (), ("red",), classifier_scale, 4),
        ToyRun("classifier-blue-repeat", "classifier", ("blue",), scale=classifier_scale, repeats=4, mode="repeat"),
        ToyRun("classifier-blue-m1", "classifier", ("blue",), scale=classifier_scale, repeats=1),
    ]
    for goals, prefix in (("heldout", "dynaguide"), ("scene", "dynaguide-scene")):
        for c in BEHAVIOURS:
            runs.append(
                ToyRun(f"{prefix}-{c}", "dynaguide", (c,), scale=latent_scale, repeats=4, sigma=sigma, goals=goals)
            )
        runs += [
            ToyRun(
                f"{prefix}-blue-not-red", "dynaguide", ("blue",), ("red",), latent_scale, 4, sigma=sigma, goals=goals
            ),
            ToyRun(f"{prefix}-not-red", "dynaguide", (), ("red",), latent_scale, 4, sigma=sigma, goals=goals),
            ToyRun(
                f"{prefix}-blue-repeat",
                "dynaguide",
                ("blue",),
                scale=latent_scale,
                repeats=4,
                mode="repeat",
                sigma=sigma,
                goals=goals,
            ),
        ]
    return runs


def baseline_runs(
    rank_samples: tuple[int, ...] = (4, 16), itps_scale: float = 1.0, cfg_scale: float = 1.0, goals: str = "scene"
) -> list[ToyRun]:
    """The baselines on every colour and on the two multi-objective targets, with the goals DynaGuide's
    ``dynaguide-scene-*`` runs use. ``rank_samples``: N = 4 matches DynaGuide's M = 4 denoiser calls."""
    runs = []
    for c in BEHAVIOURS:
        runs += [ToyRun(f"rank{n}-{c}", "rank", (c,), num_samples=n, goals=goals) for n in rank_samples]
        runs += [
            ToyRun(f"itps-{c}", "itps", (c,), scale=itps_scale, repeats=GUIDED_REPEATS),
            ToyRun(f"gc-{c}", "gc", (c,), goals=goals),
            ToyRun(f"gc-her-{c}", "gc-her", (c,), goals=goals),
            ToyRun(f"cfg-{c}", "cfg", (c,), scale=cfg_scale, goals=goals),
        ]
    for seek, avoid, tag in ((("blue",), ("red",), "blue-not-red"),):
        runs += [ToyRun(f"rank{n}-{tag}", "rank", seek, avoid, num_samples=n, goals=goals) for n in rank_samples]
        runs.append(ToyRun(f"cfg-{tag}", "cfg", seek, avoid, scale=cfg_scale, goals=goals))
    return runs


@dataclass
class ToyModels:
    policy: ReferencePolicy
    classifier: OutcomeClassifier | None = None
    encoder: Any = None
    dynamics: LatentDynamicsModel | None = None
    goals: dict[str, torch.Tensor] | None = None
    gc: ReferencePolicy | None = None  # goal-conditioned baselines (``touchcubes-train --steps gc gc_her``)
    gc_her: ReferencePolicy | None = None

    def fingerprints(self, run: "ToyRun") -> dict[str, str]:
        """Hashes of the weights (and goals) ``run`` uses: a results row is tied to exactly these models."""
        from ..artifact import fingerprint_arrays, fingerprint_state

        parts: dict[str, Any] = {"policy": self.policy}
        if run.method == "classifier":
            parts["classifier"] = self.classifier
        elif run.method in ("dynaguide", "rank"):
            parts.update(encoder=self.encoder, dynamics=self.dynamics)
        elif run.method in GOAL_POLICIES:
            name = GOAL_POLICIES[run.method]
            parts = {name: getattr(self, name), "encoder": self.encoder}
        cache = self.__dict__.setdefault("_fingerprints", {})
        out = {}
        for name, module in parts.items():
            if module is None:
                raise ValueError(f"run {run.name!r} needs the toy's {name}, which was not loaded; train it first.")
            if name not in cache:
                cache[name] = fingerprint_state(module.state_dict())
            out[name] = cache[name]
        if run.method in ("dynaguide", "rank", *GOAL_POLICIES) and run.goals == "heldout":
            if self.goals is None:
                raise ValueError(f"run {run.name!r} needs the held-out goal bank ({GOALS_FILE}); train the toy first.")
            out["goals"] = fingerprint_arrays(*[x for k, v in self.goals.items() for x in (k, v)])
        return out

    @classmethod
    def load(cls, root: str | Path) -> "ToyModels":
        root = Path(root)
        encoder = None
        if (root / "encoder").exists():
            from ..encoders import load_encoder

            encoder = load_encoder(root / "encoder")
        has_goals = (root / GOALS_FILE).exists() or (root / LEGACY_GOALS_FILE).exists()
        goals = load_goal_bank(root / GOALS_FILE) if has_goals else None  # refuses a legacy pickle
        return cls(
            policy=load_policy(root / "policy" / "model"),
            classifier=load_classifier(root / "classifier" / "model")
            if (root / "classifier" / "model").exists()
            else None,
            encoder=encoder,
            dynamics=load_dynamics_model(root / "dynamics" / "model")
            if (root / "dynamics" / "model").exists()
            else None,
            goals=goals,
            **{
                name: load_policy(root / name / "model")
                for name in ("gc", "gc_her")
                if (root / name / "model").exists()
            },
        )


def make_runner(models: ToyModels, run: ToyRun, seed: int = 0):
    """The ChunkPolicy of ``run``: the toy's own methods here, the baselines through ``dynaguide.baselines``."""
    from ..baselines import PositionConfig, build_method

    sampler = SamplerConfig(models.policy.config.num_inference_steps, run.repeats, run.mode)
    knobs = dict(obs_transform=obs_features, to_env_actions=to_env_actions, seed=seed)
    if run.method == "classifier":
        factory = classifier_guide_factory(models.classifier, class_weights(run.seek, run.avoid), run.scale)
        return PolicyRunner(models.policy, factory, sampler, obs_features, to_env_actions, seed=seed)
    if run.method == "base":
        return PolicyRunner(models.policy, None, sampler, obs_features, to_env_actions, seed=seed)
    if run.method == "itps":
        return build_method(
            "itps",
            policy=models.policy,
            start_fn=lambda o: o["agent_pos"][:, -1],
            target_fn=square_centre(run.seek[0]),
            # the executed part of the chunk: its last target is where the agent ends up heading
            position=PositionConfig.touchcubes(RELATIVE_SCALE, steps=models.policy.config.n_action_steps),
            scale=run.scale,
            sampler_config=sampler,
            **knobs,
        )
    if models.encoder is None:
        raise ValueError(
            f"run {run.name!r} needs the toy's encoder (goal images are embedded with it); train it first."
        )
    if run.goals == "heldout":
        if models.goals is None:
            raise ValueError(f"run {run.name!r} needs the held-out goal bank ({GOALS_FILE}); train the toy first.")
        goals = latent_goal_set(models.goals, run.seek, run.avoid, run.sigma)
    else:
        goals = scene_goal_source(models.encoder, run.seek, run.avoid, run.sigma)
    if run.method in GOAL_POLICIES:
        policy = getattr(models, GOAL_POLICIES[run.method])
        if policy is None:
            raise ValueError(
                f"run {run.name!r} needs the goal-conditioned policy {GOAL_POLICIES[run.method]!r}: "
                f"`dynaguide touchcubes-train --steps {GOAL_POLICIES[run.method]}`."
            )
        extra = {"scale": run.scale} if run.method == "cfg" else {}
        return build_method(run.method, policy=policy, goals=goals, sampler_config=sampler, **extra, **knobs)
    model = EncodedDynamics(models.encoder, models.dynamics)
    if run.method == "rank":
        return build_method(
            "rank",
            policy=models.policy,
            dynamics=model,
            goals=goals,
            num_samples=run.num_samples,
            sampler_config=sampler,
            **knobs,
        )
    # dynaguide
    dynaguide = DynaGuide(model, goals, GuidanceConfig(run.scale, run.sigma, repeats=run.repeats, mode=run.mode))
    painter = None
    if hasattr(models.encoder, "decode_uint8"):  # the predicted outcome, decoded, shown beside the rollouts
        painter = lambda obs_history, chunk: models.encoder.decode_uint8(dynaguide.predict_outcome(obs_history, chunk))
    return build_method("dynaguide", policy=models.policy, dynaguide=dynaguide, outcome_image=painter, **knobs)


def evaluate(
    models: ToyModels,
    runs: list[ToyRun],
    out_dir: str | Path,
    n_rollouts: int = 200,
    seed_base: int = 100_000,
    env_config: TouchCubesConfig | None = None,
    num_envs: int = 200,
    video_rollouts: int = 4,
    video_runs: set[str] | None = None,
    command: str = "",
    progress: bool = True,
    recompute: bool = False,
) -> Path:
    """Roll out every run on the same scenes (seeds ``seed_base + i``); resumable per run.

    A row already in ``results.json`` is reused only if its provenance (the run's settings, the
    scenes, the env config and the fingerprints of the models and goals it used) equals this
    request's; otherwise, or with ``recompute``, the run is rolled out again and its row replaced.
    GIFs of the first ``video_rollouts`` rollouts are written for the runs in ``video_runs`` (all if None).
    """
    from ..eval import ResultsFile, bar_plot, make_row, markdown_table, rollout, save_rollout_gif

    for name, value, low in (
        ("n_rollouts", n_rollouts, 1),
        ("num_envs", num_envs, 1),
        ("video_rollouts", video_rollouts, 0),
        ("seed_base", seed_base, 0),
    ):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {value!r}.")
    names = [r.name for r in runs]
    if len(set(names)) != len(names):
        raise ValueError(f"run names must be unique, got {names}.")
    out_dir = Path(out_dir)
    results = ResultsFile(out_dir / "results.json")
    seeds = [seed_base + i for i in range(n_rollouts)]
    env_config = env_config or TouchCubesConfig()
    env = TouchCubesVecEnv(min(num_envs, n_rollouts), env_config)
    for run in runs:
        provenance = {
            "settings": run.settings(),
            "seeds": [seeds[0], seeds[-1]],
            "n_rollouts": n_rollouts,
            "env": env_config.to_dict(),
            "models": models.fingerprints(run),
        }
        if not recompute and results.has(run.name, provenance):
            continue
        runner = make_runner(models, run)
        t0 = time.time()
        videos = video_rollouts if video_runs is None or run.name in video_runs else 0
        res = rollout(env, runner, seeds, record_video=videos, progress=progress)
        row = make_row(
            run.method,
            run.target,
            [res.labels],
            BEHAVIOURS,
            target_labels=run.target_labels,
            provenance=provenance,
            config=dataclasses.asdict(run),
            seeds=[seeds[0], seeds[-1]],
            command=command,
            wall_s=time.time() - t0,
            **{"timings": res.timings()},
        )
        results.put(run.name, row)
        if videos:
            save_rollout_gif(
                res, out_dir / "videos" / f"{run.name}.gif", target=run.target_labels[0] if run.target_labels else None
            )
    rows = results.rows  # this request's rows are fresh now; the file may hold other runs on the same scenes
    own = {name: row for name, row in rows.items() if row["method"] in ("base", "classifier", "dynaguide")}
    bar_plot(own or rows, out_dir / "distribution.png", title="touch-cubes: first square touched")
    (out_dir / "results.md").write_text(markdown_table(rows) + "\n")
    if len({row["method"] for row in rows.values()}) > 3:
        comparison(rows, out_dir)
    return out_dir / "results.json"


def method_column(row: dict) -> str:
    """A results row's column in the comparison: its method, with the knob that tells rows of it apart."""
    c = row.get("config", {})
    if row["method"] == "rank":
        return f"rank N={c.get('num_samples')}"
    if row["method"] in ("dynaguide", "classifier") and c.get("mode") == "repeat":
        return f"{row['method']} (repeat)"
    if row["method"] in ("dynaguide", "classifier") and c.get("repeats") == 1:
        return f"{row['method']} M=1"
    return row["method"]


def comparison(rows: dict, out_dir: Path) -> None:
    """``comparison.md`` / ``comparison.png``: success per target (rows) and method (columns), ± standard error."""
    from ..eval import pivot_plot, pivot_table

    base = next((row for row in rows.values() if row["method"] == "base"), None)
    rows = {name: row for name, row in rows.items() if row.get("target_labels")}  # rows with a success to compare
    if base is not None:  # the base policy's share of each row's target labels, as the first column
        targets = {row["target"]: row["target_labels"] for row in rows.values()}
        rows = {
            **{
                f"base-{t}": {
                    **base,
                    "target": t,
                    "target_labels": labels,
                    "success": sum(base["distribution"][c] for c in labels),
                }
                for t, labels in targets.items()
            },
            **rows,
        }
    (out_dir / "comparison.md").write_text(pivot_table(rows, method_column) + "\n")
    pivot_plot(rows, method_column, out_dir / "comparison.png", title="touch-cubes: success per target and method")


# ---------------------------------------------------------------- commands
def cmd_train(args) -> int:
    """Run the whole toy training pipeline (each step skipped when its artifact exists; all resumable)."""
    unknown = [s for s in args.steps if s not in TRAIN_STEPS]
    if unknown:
        raise ValueError(f"--steps: unknown steps {unknown}; choose from {list(TRAIN_STEPS)}.")
    torch.set_num_threads(args.threads) if args.threads else None
    cfg = ToyConfig(root=args.root)
    if Path(args.root).exists() and not Path(args.root).is_dir():
        raise FileExistsError(f"--root '{args.root}' is a file; pass a directory.")
    # every saved state is checked before any work, so a bad or legacy file fails in a second, not after collecting
    for name in ("policy", "classifier", "dynamics"):
        _done(cfg, name)
    from ..encoders.autoencoder import LEGACY_STATE_FILE as OLD, training_dir

    if (cfg.path("encoder") / OLD).exists():
        check_no_legacy(cfg.path("encoder"))
    if (training_dir(cfg.path("encoder")) / STATE_FILE).exists():
        read_train_info(training_dir(cfg.path("encoder")) / STATE_FILE)
    from accelerate import PartialState

    process = PartialState()  # under `accelerate launch`: one writer for the data, the others wait for it
    with process.main_process_first():
        collect(cfg)
    if "policy" in args.steps and not _done(cfg, "policy"):
        policy = train_toy_policy(cfg)
    else:
        policy = load_policy(cfg.path("policy") / "model")
    if "classifier" in args.steps and not _done(cfg, "classifier"):
        train_classifier(cfg, policy)
    if "encoder" in args.steps and not _encoder_done(cfg):
        train_encoder(cfg)
    if "dynamics" in args.steps:
        encoder = load_toy_encoder(cfg)
        if not _done(cfg, "dynamics"):
            train_toy_dynamics(cfg, policy, encoder)
        if process.is_main_process:
            save_goal_bank(cfg.path(GOALS_FILE), goal_latents(cfg, encoder))
    for step in GOAL_MODES:
        if step in args.steps and not _done(cfg, step):
            train_goal_policy(cfg, load_toy_encoder(cfg), step)
    return 0


def _done(cfg: ToyConfig, name: str) -> bool:
    """Whether step ``name`` finished: read from its training state's JSON header (nothing is unpickled)."""
    check_no_legacy(cfg.path(name))
    state = cfg.path(name) / STATE_FILE
    if not state.exists():
        return False
    return read_train_info(state)["step"] >= (cfg.policy if name in GOAL_MODES else getattr(cfg, name)).steps


TRAIN_STEPS = ("policy", "classifier", "encoder", "dynamics", "gc", "gc_her")
DEFAULT_TRAIN_STEPS = TRAIN_STEPS[:4]  # "gc" / "gc_her": the goal-conditioned baselines, on request


def _encoder_done(cfg: ToyConfig) -> bool:
    from ..encoders.autoencoder import training_dir

    state = training_dir(cfg.path("encoder")) / STATE_FILE
    if state.exists():
        return read_train_info(state)["step"] >= cfg.encoder_steps
    return (cfg.path("encoder") / "config.json").exists()  # trained before the state moved out of the artifact


def cmd_evaluate(args) -> int:
    torch.set_num_threads(args.threads) if args.threads else None
    models = ToyModels.load(args.root)
    from .demo import ASSETS, read_settings

    settings = read_settings(Path(args.settings) if args.settings else ASSETS / "settings.json")
    chosen = {
        k: settings[k] if getattr(args, k) is None else getattr(args, k)
        for k in ("classifier_scale", "latent_scale", "sigma")
    }
    own = default_runs(**chosen)
    runs = own + baseline_runs(tuple(args.rank_samples), args.itps_scale, args.cfg_scale)
    if args.methods:
        runs = [r for r in runs if r.method in args.methods]
    elif not args.runs:
        runs = own
    if args.runs:
        unknown = [name for name in args.runs if name not in {r.name for r in runs}]
        if unknown:
            raise ValueError(f"--runs: unknown run names {unknown}; known: {[r.name for r in runs]}.")
        runs = [r for r in runs if r.name in args.runs]
    path = evaluate(
        models,
        runs,
        args.out,
        args.rollouts,
        args.seed_base,
        num_envs=args.num_envs,
        video_runs=set(args.video_runs),
        command="dynaguide " + " ".join(args.argv),
    )
    print((Path(args.out) / "results.md").read_text())
    print(f"wrote {path}")
    return 0


def add_commands(subparsers) -> None:
    import sys

    from ..argtypes import finite_float, nonneg_int, positive_float, positive_int, threads

    p = subparsers.add_parser("touchcubes-train", help="train the toy's policy, classifier, encoder and dynamics model")
    p.add_argument(
        "--root", default="runs/touchcubes", help="directory for data and artifacts (resumed if it has them)"
    )
    p.add_argument(
        "--steps",
        nargs="+",
        default=list(DEFAULT_TRAIN_STEPS),
        help=f"which of {list(TRAIN_STEPS)} to train (default: {list(DEFAULT_TRAIN_STEPS)})",
    )
    p.add_argument("--threads", type=threads, default=0, help="torch threads (0: torch's default)")
    p.set_defaults(func=cmd_train)
    p = subparsers.add_parser("touchcubes-eval", help="evaluate base / classifier / DynaGuide steering on the toy")
    p.add_argument("--root", default="runs/touchcubes")
    p.add_argument(
        "--out",
        default="results/touchcubes",
        help="results directory; rows whose settings or models differ from this request are recomputed",
    )
    p.add_argument("--rollouts", type=positive_int, default=200)
    p.add_argument("--num-envs", type=positive_int, default=200)
    p.add_argument(
        "--seed-base",
        type=nonneg_int,
        default=100_000,
        help="scene seeds are seed_base + i (validation: use another base)",
    )
    p.add_argument(
        "--settings",
        default=None,
        help="guidance settings JSON (latent_scale, sigma, classifier_scale); default: the shipped models' "
        "settings.json, chosen on validation scenes (scripts/touchcubes/validate.py)",
    )
    p.add_argument("--classifier-scale", type=finite_float, help="overrides --settings")
    p.add_argument("--latent-scale", type=finite_float, help="DynaGuide's s; overrides --settings")
    p.add_argument("--sigma", type=positive_float, help="σ of Eq. 2; overrides --settings")
    p.add_argument(
        "--methods",
        nargs="*",
        choices=TOY_METHODS,
        help="only runs of these methods (default: the toy's own runs — base, classifier, dynaguide — "
        "and, with --runs, any named run)",
    )
    p.add_argument(
        "--rank-samples",
        nargs="+",
        type=positive_int,
        default=[4, 16],
        help="N of the rank baseline (one run per N; 4 = DynaGuide's M = 4 denoiser calls)",
    )
    p.add_argument("--itps-scale", type=finite_float, default=ITPS_SCALE, help="λ of position guidance (validated)")
    p.add_argument(
        "--cfg-scale", type=finite_float, default=CFG_SCALE, help="w of classifier-free guidance (validated)"
    )
    p.add_argument("--runs", nargs="*", help="only these run names")
    p.add_argument(
        "--video-runs",
        nargs="*",
        default=["base", "classifier-blue", "dynaguide-blue", "dynaguide-scene-blue"],
        help="runs that get a GIF of their first rollouts",
    )
    p.add_argument("--threads", type=threads, default=0)
    p.set_defaults(func=cmd_evaluate, argv=sys.argv[1:])
