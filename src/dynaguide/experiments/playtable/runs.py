"""Play-table runs: the base policy and DynaGuide steering, evaluated on seeded CALVIN-like resets.

A run is a method (``base`` or ``dynaguide``) with what it seeks / avoids and its sampler settings.
Every run of an evaluation uses the same reset seeds; rows resume per run from ``results.json``.

Seed ranges (disjoint by construction): collection episodes 0.. and 1_000_003·seed..; validation
resets ``VALIDATION_SEEDS`` + i (settings are chosen there); evaluation resets ``EVALUATION_SEEDS`` + i.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ...dynamics.encoded import EncodedDynamics
from ...envs.playtable.config import BEHAVIOURS
from ...guidance import GoalSet, ObjectiveGuide, SamplerConfig, dynamics_objective
from ...policy import PolicyRunner
from .pipeline import FEATURE_KEY, PlayTableModels, env_config, image_features

VALIDATION_SEEDS = 7_000_000
EVALUATION_SEEDS = 9_000_000


@dataclass
class PlayTableRun:
    """One evaluated setting. ``scale`` is s of Eq. 3, ``sigma`` σ of Eq. 2, ``repeats`` M of Algorithm 1."""

    name: str
    method: str = "base"  # "base" | "dynaguide"
    seek: tuple[str, ...] = ()
    avoid: tuple[str, ...] = ()
    scale: float = 0.0
    sigma: float = 1.0
    repeats: int = 1
    mode: str = "renoise"
    reset_target: str | None = None  # CALVIN protocol: this behaviour's part starts where it is possible

    def __post_init__(self) -> None:
        if self.method not in ("base", "dynaguide"):
            raise ValueError(f"method must be 'base' or 'dynaguide', got {self.method!r}.")
        for b in self.seek + self.avoid:
            if b not in BEHAVIOURS:
                raise ValueError(f"unknown behaviour {b!r} in run {self.name!r}; expected one of {BEHAVIOURS}.")
        if self.method == "dynaguide" and not (self.seek or self.avoid):
            raise ValueError(f"run {self.name!r}: DynaGuide needs behaviours to seek and/or avoid.")
        if self.reset_target is not None and self.reset_target not in BEHAVIOURS:
            raise ValueError(f"run {self.name!r}: unknown reset_target {self.reset_target!r}; expected one of {BEHAVIOURS}.")

    @property
    def target_labels(self) -> list[str]:
        """The labels that count as success: what is sought, or for a base run the behaviour its resets make possible."""
        return list(self.seek) or ([self.reset_target] if self.reset_target else [])

    @property
    def target(self) -> str:
        if len(self.seek) == 1 and not self.avoid:
            return self.seek[0]
        if not self.seek and not self.avoid and self.reset_target:
            return self.reset_target
        parts = ([f"seek {'+'.join(self.seek)}"] if self.seek else []) + ([f"avoid {'+'.join(self.avoid)}"] if self.avoid else [])
        return ", ".join(parts) or "none"


def obs_transform(models: PlayTableModels):
    """Raw observation history -> the policy's features (the map it was trained with)."""

    def transform(obs_history: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        images = obs_history["image"]  # (B, n_obs, H, W, 3) uint8
        with torch.no_grad():
            tokens = models.encoder(images.reshape(-1, *images.shape[2:]))
        feats = image_features(tokens.numpy()).reshape(images.shape[0], images.shape[1], -1)
        return {"agent_pos": obs_history["agent_pos"], FEATURE_KEY: feats}

    return transform


def goal_set(models: PlayTableModels, seek=(), avoid=(), sigma: float = 1.0) -> GoalSet:
    """Eq. 2 conditions: φ of the held-out demo finals of the sought / avoided behaviours."""
    def bank(names):
        if not names:
            return None
        missing = [b for b in names if b not in models.goal_images]
        if missing:
            raise FileNotFoundError(f"no goal images for {missing} under {models.config.root} (goals.npz): finish "
                                    "`dynaguide playtable-train` first.")
        return torch.cat([models.encoder(models.goal_images[b]) for b in names])

    with torch.no_grad():
        return GoalSet(bank(seek), bank(avoid), sigma=sigma)


def dynaguide_factory(dynamics: EncodedDynamics, goals: GoalSet, scale: float):
    """Per chunk: the observation context once, then Eq. 2 through h for every guided call."""

    def factory(obs_history):
        ctx = dynamics.encode_context(obs_history["image"][:, -1], obs_history["agent_pos"][:, -1])
        return ObjectiveGuide(dynamics_objective(dynamics, ctx, goals), scale)

    return factory


def make_runner(models: PlayTableModels, run: PlayTableRun, seed: int = 0, paint_outcome: bool = False) -> PolicyRunner:
    factory, painter = None, None
    dynamics = EncodedDynamics(models.encoder, models.dynamics) if models.dynamics is not None else None
    if run.method == "dynaguide":
        if dynamics is None:
            raise FileNotFoundError("DynaGuide needs the dynamics model: run `dynaguide playtable-train` first.")
        factory = dynaguide_factory(dynamics, goal_set(models, run.seek, run.avoid, run.sigma), run.scale)
    if paint_outcome and dynamics is not None:
        def painter(obs_history, chunk):
            with torch.no_grad():
                ctx = dynamics.encode_context(obs_history["image"][:, -1], obs_history["agent_pos"][:, -1])
                return models.encoder.decode_uint8(dynamics.predict(ctx, chunk))
    sampler = SamplerConfig(models.policy.config.num_inference_steps, run.repeats, run.mode)
    return PolicyRunner(models.policy, factory, sampler, obs_transform(models), None, painter, seed=seed)


def evaluate(models: PlayTableModels, runs: list[PlayTableRun], out_dir: str | Path, n_rollouts: int = 200,
             seed_base: int = EVALUATION_SEEDS, num_envs: int = 50, video_runs: set[str] | None = None,
             video_rollouts: int = 4, command: str = "", progress: bool = True) -> Path:
    """Roll out every run on resets ``seed_base + i``; resumable per run; writes table, plot, GIFs."""
    from ...envs.playtable.vec_env import PlayTableVecEnv
    from ...eval import ResultsFile, bar_plot, make_row, markdown_table, rollout, save_rollout_gif

    out_dir = Path(out_dir)
    results = ResultsFile(out_dir / "results.json")
    seeds = [seed_base + i for i in range(n_rollouts)]
    env = PlayTableVecEnv(min(num_envs, n_rollouts), env_config(models.config))
    try:
        for run in runs:
            provenance = {"settings": dataclasses.asdict(run), "seeds": [seeds[0], seeds[-1], len(seeds)],
                          "max_steps": models.config.max_steps, "models": models.fingerprints(run.method == "dynaguide")}
            if results.has(run.name, provenance):
                continue
            videos = video_rollouts if video_runs is None or run.name in video_runs else 0
            runner = make_runner(models, run, paint_outcome=videos > 0)
            env.set_targets(run.reset_target)  # the harness's resets then make this run's target possible
            t0 = time.time()
            res = rollout(env, runner, seeds, record_video=videos, progress=progress)
            row = make_row(run.method, run.target, [res.labels], BEHAVIOURS, target_labels=run.target_labels,
                           config=dataclasses.asdict(run), provenance=provenance,
                           seeds=[seeds[0], seeds[-1]], command=command, wall_s=time.time() - t0,
                           timings=res.timings())
            results.put(run.name, row)
            if videos:
                save_rollout_gif(res, out_dir / "videos" / f"{run.name}.gif",
                                 target=run.seek[0] if run.seek else None)
    finally:
        env.close()
    rows = {r.name: results.get(r.name) for r in runs if results.has(r.name)}
    bar_plot(rows, out_dir / "distribution.png", title="play table: first behaviour")
    from ...atomic import atomic_write_bytes

    atomic_write_bytes(out_dir / "results.md", (markdown_table(rows) + "\n").encode())
    return out_dir / "results.json"
