"""Play-table runs: the base policy, DynaGuide and the baselines, evaluated on seeded CALVIN-like resets.

A run is a method (``base``, ``dynaguide`` or a baseline of ``dynaguide.baselines``: ``rank``,
``itps``, ``gc``, ``gc-her``, ``cfg``) with what it seeks / avoids and its sampler settings.
Every run of an evaluation uses the same reset seeds; rows resume per run from ``results.json``.

Seed ranges (disjoint by construction): collection episodes 0.. and 1_000_003·seed..; validation
resets ``VALIDATION_SEEDS`` + i (settings are chosen there); evaluation resets ``EVALUATION_SEEDS`` + i.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from ...dynamics.encoded import EncodedDynamics
from ...envs.playtable.behaviours import PART_OF_BEHAVIOUR
from ...envs.playtable.config import BEHAVIOURS
from ...guidance import DynaGuide, EpisodeGoals, GoalSet, GuidanceConfig, latest_context
from ...baselines.gc import goal_policy_of
from ...baselines import PositionConfig, build_method, check_run_knobs, run_sampler, run_settings
from .config import METHODS
from .pipeline import DYNAMICS_VARIANTS, FEATURE_KEY, GOAL_KINDS, SCENE_GOALS, PlayTableModels, env_config

DIRECTIONS = ("both", "to_change")
VALIDATION_SEEDS = 7_000_000
EVALUATION_SEEDS = 9_000_000


@dataclass
class PlayTableRun:
    """One evaluated setting. ``scale`` is s of Eq. 3 (λ for itps, w for cfg), ``sigma`` σ of Eq. 2,
    ``repeats`` M of Algorithm 1, ``num_samples`` N of rank; ``goal_kind`` which goal images
    (``pipeline.GOAL_KINDS``, or ``pipeline.SCENE_GOALS``: rendered per reset, :func:`scene_goals`),
    ``goals_per_behaviour`` how many of each behaviour's (None: all), ``num_inference_steps`` K (None: the
    policy's own); ``dynamics`` the stage whose dynamics model steers (``pipeline.DYNAMICS_VARIANTS``: the
    main one or an ablation's); ``directions``: where both
    directions of a part are sought, ``"both"`` keeps both goal sets, ``"to_change"`` keeps per episode
    the one its first frame does not already show (:func:`to_change_goals`)."""

    name: str
    method: str = "base"
    seek: tuple[str, ...] = ()
    avoid: tuple[str, ...] = ()
    scale: float = 0.0
    sigma: float = GoalSet.sigma
    repeats: int = 1
    mode: str = "renoise"
    reset_target: str | None = None  # CALVIN protocol: this behaviour's part starts where it is possible
    num_samples: int = 4  # rank only
    goal_kind: str = "demo_final"
    goals_per_behaviour: int | None = None
    num_inference_steps: int | None = None
    dynamics: str = "dynamics"
    directions: str = "both"

    def __post_init__(self) -> None:
        self.seek, self.avoid = tuple(self.seek), tuple(self.avoid)
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}.")
        check_run_knobs(f"run {self.name!r}", self.method, self.seek, self.avoid, self.num_samples)
        for b in self.seek + self.avoid:
            if b not in BEHAVIOURS:
                raise ValueError(f"unknown behaviour {b!r} in run {self.name!r}; expected one of {BEHAVIOURS}.")
        if self.method != "base" and not (self.seek or self.avoid):
            raise ValueError(f"run {self.name!r}: {self.method} needs behaviours to seek and/or avoid.")
        if self.dynamics not in DYNAMICS_VARIANTS:
            raise ValueError(
                f"run {self.name!r}: dynamics must be one of {list(DYNAMICS_VARIANTS)}, got {self.dynamics!r}."
            )
        if self.directions not in DIRECTIONS:
            raise ValueError(f"run {self.name!r}: directions must be one of {DIRECTIONS}, got {self.directions!r}.")
        if self.directions != "both" and self.method not in ("dynaguide", "rank"):
            raise ValueError(f"run {self.name!r}: directions={self.directions!r} applies to dynaguide and rank only.")
        if self.goal_kind not in (*GOAL_KINDS, SCENE_GOALS):
            raise ValueError(
                f"run {self.name!r}: goal_kind must be one of {[*GOAL_KINDS, SCENE_GOALS]}, got {self.goal_kind!r}."
            )
        if self.goal_kind == SCENE_GOALS and (self.method not in ("dynaguide", "rank") or self.directions != "both"):
            raise ValueError(
                f"run {self.name!r}: scene goals (rendered per reset) serve dynaguide and rank, with directions='both'."
            )
        for knob in ("goals_per_behaviour", "num_inference_steps"):
            value = getattr(self, knob)
            if value is not None and (int(value) != value or value < 1):
                raise ValueError(f"run {self.name!r}: {knob} must be a positive integer or None, got {value!r}.")
        if self.reset_target is not None and self.reset_target not in BEHAVIOURS:
            raise ValueError(
                f"run {self.name!r}: unknown reset_target {self.reset_target!r}; expected one of {BEHAVIOURS}."
            )

    @classmethod
    def validated(cls, name: str, method: str, behaviour: str, settings: dict) -> "PlayTableRun":
        """``method`` ("dynaguide" or "rank") seeking ``behaviour`` on resets where it is possible, with
        DynaGuide's validated s, σ and M from ``settings`` (a settings.json; rank takes σ only)."""
        knobs = {"sigma": settings["sigma"]}
        if method == "dynaguide":
            knobs.update(scale=settings["scale"], repeats=settings["repeats"])
        return cls(name, method, (behaviour,), reset_target=behaviour, **knobs)

    def settings(self) -> dict:
        """The fields recorded in a row's provenance (``baselines.run_settings``), with CFG's goal cap."""
        d = run_settings(self, _LATER_KNOBS)
        if self.method == "cfg":
            d["goals_per_behaviour"] = CFG_GOALS_PER_BEHAVIOUR
        return d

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
        parts = ([f"seek {'+'.join(self.seek)}"] if self.seek else []) + (
            [f"avoid {'+'.join(self.avoid)}"] if self.avoid else []
        )
        return ", ".join(parts) or "none"


_LATER_KNOBS = {
    "goal_kind": "demo_final",
    "goals_per_behaviour": None,
    "num_inference_steps": None,
    "dynamics": "dynamics",
    "directions": "both",
}


def obs_transform(models: PlayTableModels):
    """Raw observation history -> the policy's features (the map it was trained with)."""

    lowdim = models.policy.config.lowdim_keys  # agent_pos (a diagnostic policy may also read the state)

    def transform(obs_history: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        # φ(frame) flattened, as image_features flattened the cached tokens the policy trained on
        return {
            **{key: obs_history[key] for key in lowdim},
            FEATURE_KEY: models.encoder.history_features(obs_history["image"]),
        }

    return transform


def goal_set(
    models: PlayTableModels,
    seek=(),
    avoid=(),
    sigma: float = GoalSet.sigma,
    per_behaviour: int | None = None,
    kind: str = "demo_final",
) -> GoalSet:
    """Eq. 2 conditions: φ of the goal images of ``kind`` (held-out demo finals by default) of the
    sought / avoided behaviours (the first ``per_behaviour`` of each; None: all)."""
    images = models.goal_images_of(kind)

    def bank(names):
        if not names:
            return None
        missing = [b for b in names if b not in images]
        if missing:
            raise FileNotFoundError(
                f"no {kind} goal images for {missing} under {models.config.root} ({GOAL_KINDS[kind]}): run "
                "`dynaguide playtable-train --stages goals` first."
            )
        return torch.cat([models.encoder(images[b][:per_behaviour]) for b in names])

    with torch.no_grad():
        return GoalSet(bank(seek), bank(avoid), sigma=sigma)


def opposite(behaviour: str) -> str | None:
    """The behaviour that moves the same part the other way (button_on -> button_off); None for lifts."""
    if behaviour not in PART_OF_BEHAVIOUR:
        return None
    part, _, direction = PART_OF_BEHAVIOUR[behaviour]
    return next(b for b, (p, _, d) in PART_OF_BEHAVIOUR.items() if p == part and d == -direction)


def to_change_goals(
    models: PlayTableModels,
    seek=(),
    avoid=(),
    sigma: float = GoalSet.sigma,
    per_behaviour: int | None = None,
    kind: str = "demo_final",
) -> EpisodeGoals:
    """Eq. 2 conditions that seek a change: where both directions of a part are sought, each episode keeps
    the direction its first frame does not already show.

    A part's two directions end in its two states, and one of them is the state the scene starts in: the
    goal frames of that direction look like the current scene, so "do nothing" is near a positive goal
    and Eq. 2's soft-min pulls toward staying put. Which one the frame shows is read from the frame
    alone, by Eq. 2's own measure: the direction whose goal set is nearer (higher soft-min score) to
    φ(first frame) is dropped. Sought behaviours without their opposite, and the avoided ones, stay."""
    if not seek:
        raise ValueError(
            f"a goal set of the change only needs sought behaviours (seek), got none (avoid={tuple(avoid)}); "
            'steer avoid-only targets with directions="both".'
        )
    banks = {b: goal_set(models, (b,), (), sigma, per_behaviour, kind).positives for b in seek}
    if len({len(bank) for bank in banks.values()}) > 1:  # every env's bank must stack to one (B, P, ...) tensor
        raise ValueError("to_change goals need the same number of goal images for every sought behaviour.")
    negatives = goal_set(models, (), avoid, sigma, per_behaviour, kind).negatives if avoid else None
    pairs = [(b, opposite(b)) for b in seek if opposite(b) in seek and seek.index(b) < seek.index(opposite(b))]

    def build(episodes):
        with torch.no_grad():
            z = models.encoder(episodes.obs["image"])
        near = {b: GoalSet(bank, sigma=sigma).score(z) for b, bank in banks.items()}  # (B,) each
        kept = []
        for i in range(len(episodes.seeds)):
            drop = {a if near[a][i] > near[o][i] else o for a, o in pairs}
            kept.append([b for b in seek if b not in drop])
        positives = torch.stack([torch.cat([banks[b] for b in env]) for env in kept])
        per_env = None if negatives is None else negatives.expand(len(kept), *negatives.shape)
        return GoalSet(positives, per_env, sigma=sigma, per_sample=True), kept

    return EpisodeGoals(build)


def scene_goals(
    models: PlayTableModels,
    seek=(),
    avoid=(),
    sigma: float = GoalSet.sigma,
    per_behaviour: int | None = None,
    reset_target: str | None = None,
) -> EpisodeGoals:
    """Eq. 2 conditions from goal images of each episode's own scene: the sought / avoided outcomes
    rendered in the layout its reset drew (``envs.playtable.goals.scene_outcome_frames``;
    ``per_behaviour`` each, None: the pipeline's goals_per_behaviour).

    Demo finals show a block lifted somewhere in another layout, so no goal frame says which colour
    is wanted (goal retrieval is at chance for the lifts); these do — at the price of the
    simulator's state, which a deployed robot's user would replace with a photograph of the outcome in
    their own scene. Each reset is rebuilt from its seed (and ``reset_target``, the run's CALVIN
    protocol) in a local env and checked against the episode's first state."""
    from ...envs.playtable.env import PlayTableEnv
    from ...envs.playtable.goals import scene_outcome_frames

    count = per_behaviour or models.config.goals_per_behaviour
    env: PlayTableEnv | None = None  # one renderer, made when the first episodes start

    def bank(seed: int, names) -> torch.Tensor | None:
        if not names:
            return None
        rng = np.random.default_rng([int(seed), 1])  # the goal poses: a function of the reset alone
        frames = np.concatenate([scene_outcome_frames(env, b, count, rng) for b in names])
        return models.encoder(frames)

    def build(episodes):
        nonlocal env
        env = env or PlayTableEnv(env_config(models.config))
        positives, negatives = [], []
        for i, seed in enumerate(episodes.seeds):
            env.reset(seed=int(seed), options={"target": reset_target})
            if not np.allclose(env.scene_state(), episodes.obs["state"][i], atol=1e-5):
                raise RuntimeError(
                    f"reset {seed} rebuilt for its scene goals differs from the episode's: the evaluation env "
                    "and the stack's env config (image size, max_steps) or the run's reset_target disagree."
                )
            with torch.no_grad():
                positives.append(bank(seed, seek))
                negatives.append(bank(seed, avoid))
        stack = lambda banks: None if banks[0] is None else torch.stack(banks)
        return GoalSet(stack(positives), stack(negatives), sigma=sigma, per_sample=True)

    return EpisodeGoals(build)


# CFG evaluates one UNet branch per goal image: all 20 per behaviour would make a six-behaviour set
# 121 branches per denoiser call. It averages the first few per behaviour instead (equal weights).
CFG_GOALS_PER_BEHAVIOUR = 4


def goal_features(
    models: PlayTableModels, seek=(), avoid=(), per_behaviour: int | None = None, kind: str = "demo_final"
) -> GoalSet:
    """The goal-conditioned policies' view of the same goal images: image_features(φ(frame)) per image."""
    latents = goal_set(models, seek, avoid, per_behaviour=per_behaviour, kind=kind)
    flat = lambda bank: None if bank is None else bank.flatten(1)
    return GoalSet(flat(latents.positives), flat(latents.negatives))


def _dynamics(models: PlayTableModels, run: PlayTableRun) -> EncodedDynamics:
    model = models.dynamics_of(run.dynamics)
    if model is None:
        raise FileNotFoundError(f"{run.method} needs the dynamics model: run `dynaguide playtable-train` first.")
    return EncodedDynamics(models.encoder, model)


def _latent_goals(models: PlayTableModels, run: PlayTableRun) -> GoalSet | EpisodeGoals:
    if run.goal_kind == SCENE_GOALS:
        return scene_goals(models, run.seek, run.avoid, run.sigma, run.goals_per_behaviour, run.reset_target)
    build = to_change_goals if run.directions == "to_change" else goal_set
    return build(models, run.seek, run.avoid, run.sigma, run.goals_per_behaviour, run.goal_kind)


def _base_arguments(models: PlayTableModels, run: PlayTableRun) -> dict:
    return dict(policy=models.policy, sampler_config=run_sampler(run, models.policy))


def _dynaguide_arguments(models: PlayTableModels, run: PlayTableRun) -> dict:
    config = GuidanceConfig(
        run.scale, run.sigma, repeats=run.repeats, mode=run.mode, num_inference_steps=run.num_inference_steps
    )  # K, M and the mode come from it
    return dict(policy=models.policy, dynaguide=DynaGuide(_dynamics(models, run), _latent_goals(models, run), config))


def _rank_arguments(models: PlayTableModels, run: PlayTableRun) -> dict:
    return dict(
        policy=models.policy,
        dynamics=_dynamics(models, run),
        goals=_latent_goals(models, run),
        num_samples=run.num_samples,
        sampler_config=run_sampler(run, models.policy),
    )


def _goal_policy_arguments(models: PlayTableModels, run: PlayTableRun) -> dict:
    policy = goal_policy_of(models, run.method, "dynaguide playtable-train --stages")
    extra = {"scale": run.scale} if run.method == "cfg" else {}
    cap = CFG_GOALS_PER_BEHAVIOUR if run.method == "cfg" else None  # gc draws one goal: no cost to cap
    goals = goal_features(models, run.seek, run.avoid, run.goals_per_behaviour or cap, run.goal_kind)
    return dict(policy=policy, goals=goals, sampler_config=run_sampler(run, models.policy), **extra)


def _itps_arguments(models: PlayTableModels, run: PlayTableRun) -> dict:
    from ...envs.playtable.targets import InteractionPoints

    scene = env_config(models.config)
    points, target = InteractionPoints(scene), run.seek[0]
    return dict(
        policy=models.policy,
        start_fn=lambda o: o["agent_pos"][:, -1, :3],
        target_fn=lambda o: points(o["state"][:, -1], target),
        # the executed part of the chunk: where the hand is when the next chunk is planned
        position=PositionConfig.playtable(scene.action_scale, steps=models.policy.config.n_action_steps),
        scale=run.scale,
        sampler_config=run_sampler(run, models.policy),
    )


# what each method needs, gathered from the trained stack (by method name, as ``PlayTableRun.method``)
METHOD_ARGUMENTS: dict[str, Callable[[PlayTableModels, PlayTableRun], dict]] = {
    "base": _base_arguments,
    "dynaguide": _dynaguide_arguments,
    "rank": _rank_arguments,
    "gc": _goal_policy_arguments,
    "gc-her": _goal_policy_arguments,
    "cfg": _goal_policy_arguments,
    "itps": _itps_arguments,
}
assert set(METHOD_ARGUMENTS) == set(METHODS)


def outcome_painter(models: PlayTableModels, stage: str = "dynamics") -> Callable | None:
    """``(obs_history, chunk) -> uint8 frames``: the outcome the dynamics model of ``stage`` predicts,
    decoded (None without a dynamics model or a decoder: DINOv2 has none)."""
    model = models.dynamics_of(stage)
    if model is None or not hasattr(models.encoder, "decode_uint8"):
        return None
    dynamics = EncodedDynamics(models.encoder, model)

    def painter(obs_history, chunk):
        with torch.no_grad():
            return models.encoder.decode_uint8(dynamics.predict(latest_context(dynamics, obs_history), chunk))

    return painter


def make_runner(models: PlayTableModels, run: PlayTableRun, seed: int = 0, paint_outcome: bool = False):
    """The ChunkPolicy of ``run``: its method's arguments (:data:`METHOD_ARGUMENTS`), the method built by
    name through ``dynaguide.baselines.build_method``; base and DynaGuide rollouts can show the predicted outcome."""
    arguments = METHOD_ARGUMENTS[run.method](models, run)
    if run.method in ("base", "dynaguide"):
        arguments["outcome_image"] = outcome_painter(models, run.dynamics) if paint_outcome else None
    return build_method(run.method, obs_transform=obs_transform(models), seed=seed, **arguments)


def _unnamed(provenance: dict | None) -> str | None:
    """A provenance without the run's name, as canonical JSON (for reusing rows across results files)."""
    if provenance is None:
        return None
    import json

    p = json.loads(json.dumps(provenance, default=list))
    p.get("settings", {}).pop("name", None)
    return json.dumps(p, sort_keys=True)


def evaluate_in_worker(stack: PlayTableModels, run: PlayTableRun, job: dict) -> None:
    """A worker's share of ``evaluate``: one run, no summary (the parent writes it)."""
    evaluate(stack, [run], progress=False, summary=False, **job)


def _video_only(models: PlayTableModels, run: PlayTableRun, seeds: list[int], gif: Path, progress: bool) -> None:
    """The GIF of a run whose row was computed without one: its first resets rolled out again, the row untouched.

    The policy's sampling noise is not tied to the reset, so these rollouts are new draws on the same
    resets: the GIF shows how the run behaves there, not the row's own first rollouts.
    """
    from ...envs.playtable.vec_env import PlayTableVecEnv
    from ...eval import rollout, save_rollout_gif

    env = PlayTableVecEnv(len(seeds), env_config(models.config))
    try:
        env.set_targets(run.reset_target)
        res = rollout(
            env, make_runner(models, run, paint_outcome=True), seeds, record_video=len(seeds), progress=progress
        )
    finally:
        env.close()
    save_rollout_gif(res, gif, target=run.seek[0] if run.seek else None)


def evaluate(
    models: PlayTableModels,
    runs: list[PlayTableRun],
    out_dir: str | Path,
    n_rollouts: int = 200,
    seed_base: int = EVALUATION_SEEDS,
    num_envs: int = 50,
    video_runs: set[str] | None = None,
    video_rollouts: int = 4,
    command: str = "",
    progress: bool = True,
    reuse: list[Path] = (),
    compact: bool = False,
    workers: int = 1,
    summary: bool = True,
) -> Path:
    """Roll out every run on resets ``seed_base + i``; resumable per run; writes table, plot, GIFs.

    Runs of the same name are rolled out once. ``reuse``: results files whose rows are taken as they
    are when their provenance (settings but the run's name, resets, models) equals this request's.
    ``compact``: the policy plans only for the envs still running (``rollout(compact=True)``); the
    rows say so in their provenance, and a row computed on full batches also serves such a request.
    ``workers`` > 1: the runs that need rollouts go to that many one-thread processes
    (``workers.run_in_workers``: each reloads the stack from ``models.config.root`` and refuses other
    weights); their rows land in the one results file under its lock. ``summary``: write the table
    and plot of every row in the results file (``summarise``).
    """
    from ...eval import ResultsFile, rollout, rollout_row, save_rollout_gif

    out_dir = Path(out_dir)
    results = ResultsFile(out_dir / "results.json")
    seeds = [seed_base + i for i in range(n_rollouts)]
    runs = list({r.name: r for r in runs}.values())
    earlier = [row for path in reuse for row in ResultsFile(path).rows.values()]
    plans = {r.name: _plan(models, r, results, earlier, seeds, compact, video_runs, video_rollouts) for r in runs}
    work = [r for r in runs if plans[r.name][0] in ("rollout", "video")]
    if workers > 1 and len(work) > 1:
        from .workers import run_in_workers

        job = dict(
            out_dir=out_dir, n_rollouts=n_rollouts, seed_base=seed_base, num_envs=num_envs,
            video_runs=video_runs, video_rollouts=video_rollouts, command=command, compact=compact,
        )  # fmt: skip
        run_in_workers(models, [(evaluate_in_worker, [r], (r, job)) for r in work], workers, progress)
        results = ResultsFile(out_dir / "results.json")
        plans = {r.name: _plan(models, r, results, earlier, seeds, compact, video_runs, video_rollouts) for r in runs}
    env = None
    try:
        for run in runs:
            action, provenance, videos, same = plans[run.name]
            gif = out_dir / "videos" / f"{run.name}.gif"
            if action == "video":
                _video_only(models, run, seeds[:videos], gif, progress)
            elif action == "reuse":  # the same computation under another name: its numbers, recorded under this one
                results.put(
                    run.name,
                    {
                        **same,
                        "config": dataclasses.asdict(run),
                        "provenance": provenance,
                        "reused_from": same["config"]["name"],
                    },
                )
            elif action == "rollout":
                if env is None:
                    from ...envs.playtable.vec_env import PlayTableVecEnv

                    env = PlayTableVecEnv(min(num_envs, n_rollouts), env_config(models.config))
                runner = make_runner(models, run, paint_outcome=videos > 0)
                env.set_targets(run.reset_target)  # the harness's resets then make this run's target possible
                t0 = time.time()
                res = rollout(env, runner, seeds, record_video=videos, progress=progress, compact=compact)
                row = rollout_row(run, res, BEHAVIOURS, provenance, seeds, command, time.time() - t0)
                results.put(run.name, row)
                if videos:
                    save_rollout_gif(res, gif, target=run.seek[0] if run.seek else None)
    finally:
        if env is not None:
            env.close()
    if summary:
        summarise(out_dir)
    return out_dir / "results.json"


def summarise(out_dir: Path, names: list[str] | None = None, title: str = "play table: first behaviour") -> None:
    """``results.md`` and ``distribution.png`` of every row in ``out_dir/results.json`` (read afresh: other
    processes may have added rows), so a call that adds runs to a directory keeps the others in its summary.
    ``names``: only these rows, in this order."""
    from ...atomic import atomic_write_bytes
    from ...eval import ResultsFile, bar_plot, markdown_table

    out_dir = Path(out_dir)
    rows = ResultsFile(out_dir / "results.json").rows
    if names is not None:
        rows = {name: rows[name] for name in names if name in rows}
    bar_plot(rows, out_dir / "distribution.png", title=title)
    atomic_write_bytes(out_dir / "results.md", (markdown_table(rows) + "\n").encode())


def _plan(models, run, results, earlier, seeds, compact, video_runs, video_rollouts):
    """What ``evaluate`` must do for ``run``: ``(action, provenance, videos, reusable row)``, the action one of
    "done", "video" (a finished row without its GIF), "reuse" (an equal row under another name), "rollout"."""
    provenance = {
        "settings": run.settings(),
        "seeds": [seeds[0], seeds[-1], len(seeds)],
        "max_steps": models.config.max_steps,
        "models": models.fingerprints(run.method, run.goal_kind, run.dynamics),
    }
    videos = video_rollouts if video_runs is None or run.name in video_runs else 0
    done = results.has(run.name, provenance)
    if not done and compact:  # recorded only when on, so full-batch rows keep their provenance (and serve here)
        provenance["compact"] = True
        done = results.has(run.name, provenance)
    if done:
        gif = results.path.parent / "videos" / f"{run.name}.gif"
        return ("video" if videos and not gif.exists() else "done"), provenance, videos, None
    same = [row for row in earlier if _unnamed(row.get("provenance")) == _unnamed(provenance)]
    if same:
        return "reuse", provenance, videos, same[0]
    return "rollout", provenance, videos, None
