"""Evaluated settings of the toy (ToyRun), the models they use, their ChunkPolicies, and the resumable evaluation."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from ...baselines.gc import GOAL_POLICIES, goal_policy_of  # training steps "gc" / "gc_her"; method -> network
from ...baselines import PositionConfig, build_method, check_run_knobs, run_sampler, run_settings
from ...dynamics.encoded import EncodedDynamics, load_dynamics_model
from ...dynamics.modeling_dynamics import LatentDynamicsModel
from ...baselines.classifier import OutcomeClassifier, load_classifier
from ...envs.touchcubes import (
    BEHAVIOURS,
    TouchCubesConfig,
    TouchCubesVecEnv,
)
from ...guidance import (
    DynaGuide,
    GoalSet,
    GuidanceConfig,
    ObjectiveGuide,
    classifier_objective,
)
from ...guidance.goal_bank import FILE as GOALS_FILE, LEGACY_FILE as LEGACY_GOALS_FILE, load_goal_bank
from ...policy import ReferencePolicy, PolicyRunner, load_policy
from .config import FEATURE_KEY, GUIDED_REPEATS, RELATIVE_SCALE, classifier_features, obs_features, to_env_actions
from .goals import (
    SCENE_TARGETS,
    check_scene_target,
    latent_goal_set,
    observed_goal_source,
    scene_goal_source,
    scene_target_colours,
    scene_target_goals,
)


# ---------------------------------------------------------------- guides
def classifier_guide_factory(classifier: OutcomeClassifier, weights, scale: float) -> Callable:
    weights = torch.as_tensor(weights, dtype=torch.float32)

    def factory(obs_history):
        feats = torch.as_tensor(classifier_features(obs_history["agent_pos"][:, -1], obs_history["state"][:, -1]))
        return ObjectiveGuide(classifier_objective(lambda a: classifier(feats, a), weights), scale)

    return factory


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


# ---------------------------------------------------------------- evaluation
TOY_METHODS = ("base", "classifier", "dynaguide", "rank", "itps", "gc", "gc-her", "cfg")
GOAL_KINDS = ("heldout", "scene", "observed")  # goal images: see goals.py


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
    goals: str = "heldout"  # "heldout" demo finals, "scene" renders of the layout, "observed" from the first frame
    num_samples: int = 4  # rank only
    scene_target: str | None = None  # instead of seek: each scene's own target (SCENE_TARGETS), "scene" goals
    num_inference_steps: int | None = None  # K denoising levels (None: the policy's own)

    def __post_init__(self) -> None:
        import math

        self.seek, self.avoid = tuple(self.seek), tuple(self.avoid)
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"ToyRun.name must be a non-empty string, got {self.name!r}.")
        if self.method not in TOY_METHODS:
            raise ValueError(f"ToyRun {self.name!r}: unknown method {self.method!r}; use one of {list(TOY_METHODS)}.")
        check_run_knobs(f"ToyRun {self.name!r}", self.method, self.seek, self.avoid, self.num_samples)
        unknown = [c for c in self.seek + self.avoid if c not in BEHAVIOURS]
        if unknown:
            raise ValueError(f"ToyRun {self.name!r}: unknown colours {unknown}; choose from {list(BEHAVIOURS)}.")
        if self.scene_target is not None:
            check_scene_target(self.scene_target)
            guided = self.method in ("dynaguide", "rank")
            if not (guided or self.method == "base") or self.seek or self.avoid or (guided and self.goals != "scene"):
                raise ValueError(
                    f"ToyRun {self.name!r}: a scene_target is sought by method 'dynaguide' or 'rank' with "
                    "goals='scene' and no seek / avoid colours (each scene's target replaces them); "
                    "'base' measures how often the unguided policy reaches it."
                )
        elif self.method != "base" and not (self.seek or self.avoid):
            raise ValueError(f"ToyRun {self.name!r}: a guided run needs a colour to seek or avoid.")
        for name in ("scale", "sigma"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ValueError(f"ToyRun {self.name!r}: {name} must be a finite number, got {value!r}.")
        if self.sigma <= 0:
            raise ValueError(f"ToyRun {self.name!r}: sigma must be > 0, got {self.sigma!r}.")
        k = self.num_inference_steps
        if k is not None and (isinstance(k, bool) or not isinstance(k, int) or k < 1):
            raise ValueError(f"ToyRun {self.name!r}: num_inference_steps must be an integer >= 1 or None, got {k!r}.")
        if isinstance(self.repeats, bool) or not isinstance(self.repeats, int) or self.repeats < 1:
            raise ValueError(f"ToyRun {self.name!r}: repeats must be an integer >= 1, got {self.repeats!r}.")
        if self.goals not in GOAL_KINDS:
            raise ValueError(f"ToyRun {self.name!r}: goals must be one of {GOAL_KINDS}, got {self.goals!r}.")

    def settings(self) -> dict:
        """The run's fields as recorded in its row's provenance (``baselines.run_settings``)."""
        return run_settings(self, {"scene_target": None, "num_inference_steps": None})

    @property
    def target(self) -> str:
        if self.scene_target is not None:
            return f"the {self.scene_target} square"
        parts = [f"seek {'+'.join(self.seek)}"] if self.seek else []
        parts += [f"avoid {'+'.join(self.avoid)}"] if self.avoid else []
        return self.seek[0] if len(self.seek) == 1 and not self.avoid else (", ".join(parts) or "none")

    @property
    def target_labels(self) -> list[str]:
        if self.seek:
            return list(self.seek)
        return []


def scene_dynaguide_run(colour: str, settings: dict) -> ToyRun:
    """DynaGuide toward ``colour`` with renders of the current layout as goals, at the validated settings
    (``latent_scale``, ``sigma`` of a settings.json): the demo's run, and the one ``distill`` records."""
    return ToyRun(
        f"dynaguide-scene-{colour}",
        "dynaguide",
        (colour,),
        scale=settings["latent_scale"],
        repeats=GUIDED_REPEATS,
        sigma=settings["sigma"],
        goals="scene",
    )


def default_runs(classifier_scale: float, latent_scale: float, sigma: float) -> list[ToyRun]:
    runs = [ToyRun("base", "base")]
    for c in BEHAVIOURS:
        runs.append(ToyRun(f"classifier-{c}", "classifier", (c,), scale=classifier_scale, repeats=GUIDED_REPEATS))
    runs += [
        ToyRun("classifier-blue-not-red", "classifier", ("blue",), ("red",), classifier_scale, GUIDED_REPEATS),
        ToyRun("classifier-not-red", "classifier", (), ("red",), classifier_scale, GUIDED_REPEATS),
        ToyRun(
            "classifier-blue-repeat",
            "classifier",
            ("blue",),
            scale=classifier_scale,
            repeats=GUIDED_REPEATS,
            mode="repeat",
        ),
        ToyRun("classifier-blue-m1", "classifier", ("blue",), scale=classifier_scale, repeats=1),
    ]
    for goals, prefix in (("heldout", "dynaguide"), ("scene", "dynaguide-scene")):
        for c in BEHAVIOURS:
            runs.append(
                ToyRun(
                    f"{prefix}-{c}",
                    "dynaguide",
                    (c,),
                    scale=latent_scale,
                    repeats=GUIDED_REPEATS,
                    sigma=sigma,
                    goals=goals,
                )
            )
        runs += [
            ToyRun(
                f"{prefix}-blue-not-red",
                "dynaguide",
                ("blue",),
                ("red",),
                latent_scale,
                GUIDED_REPEATS,
                sigma=sigma,
                goals=goals,
            ),
            ToyRun(
                f"{prefix}-not-red", "dynaguide", (), ("red",), latent_scale, GUIDED_REPEATS, sigma=sigma, goals=goals
            ),
            ToyRun(
                f"{prefix}-blue-repeat",
                "dynaguide",
                ("blue",),
                scale=latent_scale,
                repeats=GUIDED_REPEATS,
                mode="repeat",
                sigma=sigma,
                goals=goals,
            ),
        ]
    runs += [  # goals read off the first observed frame (no scene state)
        ToyRun(
            f"dynaguide-observed-{c}",
            "dynaguide",
            (c,),
            scale=latent_scale,
            repeats=GUIDED_REPEATS,
            sigma=sigma,
            goals="observed",
        )
        for c in BEHAVIOURS
    ]
    runs += [ToyRun(f"base-{t}", "base", scene_target=t) for t in SCENE_TARGETS]  # the same rollouts as "base"
    runs += [  # per-scene targets: each scene seeks its own square (goals built once per episode)
        ToyRun(
            f"dynaguide-scene-{t}",
            "dynaguide",
            scale=latent_scale,
            repeats=GUIDED_REPEATS,
            sigma=sigma,
            goals="scene",
            scene_target=t,
        )
        for t in SCENE_TARGETS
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
    for t in SCENE_TARGETS:
        runs += [ToyRun(f"rank{n}-{t}", "rank", num_samples=n, goals="scene", scene_target=t) for n in rank_samples]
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
        from ...artifact import fingerprint_arrays, fingerprint_state

        parts: dict[str, Any] = {"policy": self.policy}
        if FEATURE_KEY in self.policy.config.feature_keys:
            parts["encoder"] = self.encoder  # a pixel-observing policy sees through it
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
            from ...encoders import load_encoder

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


def _goals(models: ToyModels, run: ToyRun):
    """The run's goal set (or per-env goal source) in the latent of the toy's encoder."""
    if models.encoder is None:
        raise ValueError(
            f"run {run.name!r} needs the toy's encoder (goal images are embedded with it); train it first."
        )
    if run.scene_target is not None:
        return scene_target_goals(models.encoder, run.scene_target, run.sigma)
    if run.goals == "heldout":
        if models.goals is None:
            raise ValueError(f"run {run.name!r} needs the held-out goal bank ({GOALS_FILE}); train the toy first.")
        return latent_goal_set(models.goals, run.seek, run.avoid, run.sigma)
    if run.goals == "observed":
        return observed_goal_source(models.encoder, run.seek, run.avoid, run.sigma)
    return scene_goal_source(models.encoder, run.seek, run.avoid, run.sigma)


def _base_arguments(models: ToyModels, run: ToyRun) -> dict:
    return dict(policy=models.policy, sampler_config=run_sampler(run, models.policy))


def _classifier_arguments(models: ToyModels, run: ToyRun) -> dict:
    guide = classifier_guide_factory(models.classifier, class_weights(run.seek, run.avoid), run.scale)
    return dict(policy=models.policy, guide_factory=guide, sampler_config=run_sampler(run, models.policy))


def _itps_arguments(models: ToyModels, run: ToyRun) -> dict:
    return dict(
        policy=models.policy,
        start_fn=lambda o: o["agent_pos"][:, -1],
        target_fn=square_centre(run.seek[0]),
        # the executed part of the chunk: its last target is where the agent ends up heading
        position=PositionConfig.touchcubes(RELATIVE_SCALE, steps=models.policy.config.n_action_steps),
        scale=run.scale,
        sampler_config=run_sampler(run, models.policy),
    )


def _goal_policy_arguments(models: ToyModels, run: ToyRun) -> dict:
    goals = _goals(models, run)
    policy = goal_policy_of(models, run.method, "dynaguide touchcubes-train --steps")
    extra = {"scale": run.scale} if run.method == "cfg" else {}
    return dict(policy=policy, goals=goals, sampler_config=run_sampler(run, models.policy), **extra)


def _rank_arguments(models: ToyModels, run: ToyRun) -> dict:
    goals = _goals(models, run)
    return dict(
        policy=models.policy,
        dynamics=EncodedDynamics(models.encoder, models.dynamics),
        goals=goals,
        num_samples=run.num_samples,
        sampler_config=run_sampler(run, models.policy),
    )


def _dynaguide_arguments(models: ToyModels, run: ToyRun) -> dict:
    goals = _goals(models, run)
    config = GuidanceConfig(
        run.scale, run.sigma, repeats=run.repeats, mode=run.mode, num_inference_steps=run.num_inference_steps
    )
    dynaguide = DynaGuide(EncodedDynamics(models.encoder, models.dynamics), goals, config)  # K, M, mode from it
    painter = None
    if hasattr(models.encoder, "decode_uint8"):  # the predicted outcome, decoded, shown beside the rollouts
        painter = lambda obs_history, chunk: models.encoder.decode_uint8(dynaguide.predict_outcome(obs_history, chunk))
    return dict(policy=models.policy, dynaguide=dynaguide, outcome_image=painter)


# what each method needs, gathered from the trained models (by method name, as ``ToyRun.method``)
METHOD_ARGUMENTS: dict[str, Callable[[ToyModels, ToyRun], dict]] = {
    "base": _base_arguments,
    "classifier": _classifier_arguments,
    "itps": _itps_arguments,
    "gc": _goal_policy_arguments,
    "gc-her": _goal_policy_arguments,
    "cfg": _goal_policy_arguments,
    "rank": _rank_arguments,
    "dynaguide": _dynaguide_arguments,
}
assert set(METHOD_ARGUMENTS) == set(TOY_METHODS)


def policy_view(models: ToyModels) -> Callable[[dict[str, np.ndarray]], dict[str, np.ndarray]]:
    """Raw observation history -> what the base policy observes: the layout, or φ(frame) when it sees pixels."""
    if FEATURE_KEY not in models.policy.config.feature_keys:
        return obs_features
    if models.encoder is None:
        raise ValueError("this toy policy observes pixels through the toy's encoder, which was not loaded.")

    def view(obs_history: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {
            "agent_pos": obs_history["agent_pos"],
            FEATURE_KEY: models.encoder.history_features(obs_history["image"]),
        }

    return view


def make_runner(models: ToyModels, run: ToyRun, seed: int = 0):
    """The ChunkPolicy of ``run``: its method's arguments (:data:`METHOD_ARGUMENTS`), the method built by
    name through ``dynaguide.baselines.build_method`` — the toy's classifier guidance is a PolicyRunner."""
    arguments = METHOD_ARGUMENTS[run.method](models, run)
    knobs = dict(obs_transform=policy_view(models), to_env_actions=to_env_actions, seed=seed)
    if run.method == "classifier":  # the toy's own method: a guide factory under the plain runner
        return PolicyRunner(**arguments, **knobs)
    return build_method(run.method, **arguments, **knobs)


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
    compact: bool = False,
) -> Path:
    """Roll out every run on the same scenes (seeds ``seed_base + i``); resumable per run.

    A row already in ``results.json`` is reused only if its provenance (the run's settings, the
    scenes, the env config and the fingerprints of the models and goals it used) equals this
    request's; otherwise, or with ``recompute``, the run is rolled out again and its row replaced.
    GIFs of the first ``video_rollouts`` rollouts are written for the runs in ``video_runs`` (all if None).
    ``compact``: the policy plans only for the scenes still running (``rollout(compact=True)``), recorded
    in the rows' provenance; a row computed on full batches also serves such a request.
    """
    from ...eval import ResultsFile, bar_plot, markdown_table, rollout, rollout_row, save_rollout_gif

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
        if compact:  # recorded only when on, so full-batch rows keep their provenance (and serve here)
            provenance["compact"] = True
            if not recompute and results.has(run.name, provenance):
                continue
        runner = make_runner(models, run)
        t0 = time.time()
        videos = video_rollouts if video_runs is None or run.name in video_runs else 0
        res = rollout(env, runner, seeds, record_video=videos, progress=progress, compact=compact)
        row = rollout_row(run, res, BEHAVIOURS, provenance, seeds, command, time.time() - t0)
        if run.scene_target is not None:
            row.update(scene_target_success(env, seeds, res.labels, run.scene_target))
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


def scene_target_success(env: TouchCubesVecEnv, seeds: list[int], labels: list[str], target: str) -> dict:
    """A scene-target row's success: the share of rollouts whose first touch is their own scene's target
    colour (read from each scene's reset state, independently of the guide), ± standard error."""
    colours = []
    for first in range(0, len(seeds), env.num_envs):
        batch = seeds[first : first + env.num_envs]
        padded = batch + [batch[-1]] * (env.num_envs - len(batch))
        colours += scene_target_colours(env.reset(padded)["state"], target)[: len(batch)]
    hits = np.array([label == colour for label, colour in zip(labels, colours)], dtype=np.float64)
    p = float(hits.mean())
    return {
        "success": p,
        "success_stderr": float(np.sqrt(p * (1 - p) / len(hits))),
        "scene_targets": colours,
        "scene_target_shares": {c: colours.count(c) / len(colours) for c in BEHAVIOURS},
    }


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
    from ...eval import pivot_plot, pivot_table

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
