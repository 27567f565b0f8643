"""The paper's baselines behind the ChunkPolicy protocol the evaluation harness calls, and a registry by name.

    base       the frozen policy, unguided                                    needs: policy
    rank       sample N, keep argmax Eq. 2 (GPC-style, "DynaGuide-Sampling")  needs: policy, dynamics, goals
    itps       guidance by −‖p(a) − p*‖ on the end-effector end point         needs: policy, start_fn, target_fn, position
    cfg        ε_∅ + w (ε_g − ε_∅) on a goal-conditioned policy               needs: policy (goal-conditioned, goal dropout), goals
    gc         the goal-conditioned policy, one goal per rollout (final frames) needs: policy (goal-conditioned), goals (positives)
    gc-her     the same, the policy trained on hindsight goals                needs: policy (trained with mode="hindsight"), goals
    dynaguide  the method: Eq. 3 guidance by ∇ Eq. 2 through the dynamics     needs: policy, dynaguide (a DynaGuide)

Every builder also takes the PolicyRunner knobs ``sampler_config``, ``obs_transform``,
``to_env_actions``, ``n_action_steps`` and ``seed``. ``goals`` is a GoalSet (or
``goals(obs_history) -> GoalSet``): latents of the dynamics model's encoder for rank, the goal
features the policy was trained on for cfg / gc; DynaGuide takes its ``DynaGuide`` object (which
owns the dynamics model, the goal set and the GuidanceConfig). ``build_method("rank", policy=...,
dynamics=..., goals=..., num_samples=8)`` returns the ChunkPolicy; ``METHODS[name].needs`` lists
what a method requires. See docs/baselines.md.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from typing import Any, Callable

from ..guidance import DynaGuide, SamplerConfig
from ..policy import PolicyRunner
from .cfg import CFGConfig, CFGDenoiser, CFGRunner, branch_weights, stack_branches
from .gc import (
    GOAL_MODES,
    GOAL_POLICIES,
    GCRunner,
    GoalWindows,
    GoalWindowsConfig,
    encode_frame_goals,
    goal_conditioned_config,
)
from .position import PositionConfig, end_position, position_guide_factory, position_objective
from .ranking import (
    ComputeCost,
    RankingConfig,
    RankingRunner,
    compute_cost,
    dynamics_score_factory,
    matched_num_samples,
)


# ---------------------------------------------------------------- builders
def build_base(
    policy,
    sampler_config: SamplerConfig | None = None,
    obs_transform=None,
    to_env_actions=None,
    outcome_image=None,
    n_action_steps: int | None = None,
    seed: int = 0,
) -> PolicyRunner:
    return PolicyRunner(
        policy, None, sampler_config, obs_transform, to_env_actions, outcome_image, n_action_steps, seed
    )


def build_rank(
    policy,
    dynamics,
    goals,
    num_samples: int = 4,
    image_key: str = "image",
    proprio_key: str | None = "agent_pos",
    sampler_config: SamplerConfig | None = None,
    obs_transform=None,
    to_env_actions=None,
    n_action_steps: int | None = None,
    seed: int = 0,
) -> RankingRunner:
    return RankingRunner(
        policy,
        dynamics_score_factory(dynamics, goals, image_key, proprio_key),
        RankingConfig(num_samples),
        sampler_config,
        obs_transform,
        to_env_actions,
        n_action_steps,
        seed,
    )


def build_itps(
    policy,
    start_fn,
    target_fn,
    position: PositionConfig,
    scale: float = 1.0,
    sampler_config: SamplerConfig | None = None,
    obs_transform=None,
    to_env_actions=None,
    n_action_steps: int | None = None,
    seed: int = 0,
) -> PolicyRunner:
    if not isinstance(position, PositionConfig):
        raise TypeError(
            f"position must be a PositionConfig (e.g. PositionConfig.playtable(action_scale)), "
            f"got {type(position).__name__}."
        )
    factory = position_guide_factory(policy, start_fn, target_fn, position, scale)
    return PolicyRunner(policy, factory, sampler_config, obs_transform, to_env_actions, None, n_action_steps, seed)


def build_cfg(
    policy,
    goals,
    scale: float = 1.0,
    negative_scale: float | None = None,
    sampler_config: SamplerConfig | None = None,
    obs_transform=None,
    to_env_actions=None,
    n_action_steps: int | None = None,
    seed: int = 0,
) -> CFGRunner:
    return CFGRunner(
        policy,
        goals,
        CFGConfig(scale, negative_scale),
        sampler_config,
        obs_transform,
        to_env_actions,
        n_action_steps,
        seed,
    )


def build_gc(
    policy,
    goals,
    sampler_config: SamplerConfig | None = None,
    obs_transform=None,
    to_env_actions=None,
    n_action_steps: int | None = None,
    seed: int = 0,
) -> GCRunner:
    """The conditional policy (w = 1, no ε_∅ branch) on one goal per rollout, drawn at its start."""
    return GCRunner(policy, goals, sampler_config, obs_transform, to_env_actions, n_action_steps, seed)


def build_dynaguide(
    policy,
    dynaguide: DynaGuide,
    sampler_config: SamplerConfig | None = None,
    obs_transform=None,
    to_env_actions=None,
    outcome_image=None,
    n_action_steps: int | None = None,
    seed: int = 0,
) -> PolicyRunner:
    """The policy steered by ``dynaguide`` (K, M and the mode from its config unless ``sampler_config``)."""
    if not isinstance(dynaguide, DynaGuide):
        raise TypeError(
            f"dynaguide must be a DynaGuide (dynaguide.guidance.DynaGuide(dynamics, goals, config)), "
            f"got {type(dynaguide).__name__}."
        )
    sampler_config = sampler_config or dynaguide.sampler_config(policy.config.num_inference_steps)
    return PolicyRunner(
        policy, dynaguide, sampler_config, obs_transform, to_env_actions, outcome_image, n_action_steps, seed
    )


@dataclass(frozen=True)
class Method:
    """A baseline by name: what it is, the keyword arguments it requires, and its builder."""

    name: str
    summary: str
    needs: tuple[str, ...]
    build: Callable[..., Any]


METHODS: dict[str, Method] = {
    m.name: m
    for m in (
        Method("base", "the frozen base policy, unguided", ("policy",), build_base),
        Method(
            "rank",
            "N unguided samples per env, the best by Eq. 2 through the dynamics model",
            ("policy", "dynamics", "goals"),
            build_rank,
        ),
        Method(
            "itps",
            "guidance towards a target end-effector position (no learned model)",
            ("policy", "start_fn", "target_fn", "position"),
            build_itps,
        ),
        Method(
            "cfg",
            "classifier-free guidance on a goal-conditioned policy trained with goal dropout",
            ("policy", "goals"),
            build_cfg,
        ),
        Method("gc", "the goal-conditioned policy (goal = segment's final frame)", ("policy", "goals"), build_gc),
        Method(
            "gc-her",
            "the goal-conditioned policy trained on hindsight goals (a later frame)",
            ("policy", "goals"),
            build_gc,
        ),
        Method(
            "dynaguide",
            "DynaGuide: Eq. 3 guidance by the gradient of Eq. 2 through the dynamics model",
            ("policy", "dynaguide"),
            build_dynaguide,
        ),
    )
}


SINGLE_TARGET = ("itps", "gc", "gc-her")  # methods that seek one outcome and cannot avoid


def check_run_knobs(label: str, method: str, seek: tuple, avoid: tuple, num_samples: int) -> None:
    """The checks every harness's run record shares: single-target methods, and rank's N."""
    if method in SINGLE_TARGET and (len(seek) != 1 or avoid):
        raise ValueError(f"{label}: method {method!r} seeks exactly one target and avoids none.")
    if isinstance(num_samples, bool) or not isinstance(num_samples, int) or num_samples < 1:
        raise ValueError(f"{label}: num_samples must be an integer >= 1, got {num_samples!r}.")


def run_settings(run: Any, later_knobs: dict[str, Any] | None = None) -> dict:
    """A run record's fields as a results row's provenance records them: ``num_samples`` only where
    it is used (rank), and each of ``later_knobs`` (field -> default: knobs added after rows were
    recorded) only off its default, so earlier rows stay valid across those knobs' addition."""
    import dataclasses

    d = dataclasses.asdict(run)
    if run.method != "rank":
        d.pop("num_samples")
    for knob, default in (later_knobs or {}).items():
        if d[knob] == default:
            d.pop(knob)
    return d


def run_sampler(run: Any, policy: Any) -> SamplerConfig:
    """A run record's sampler settings (K, M, mode) for ``policy``: K is the policy's own unless the run sets it."""
    return SamplerConfig(run.num_inference_steps or policy.config.num_inference_steps, run.repeats, run.mode)


def build_method(name: str, **kwargs: Any):
    """The ChunkPolicy of method ``name`` (see ``METHODS``); errors name what is missing or unknown."""
    if name not in METHODS:
        raise ValueError(f"unknown method {name!r}; choose one of {list(METHODS)}.")
    method = METHODS[name]
    missing = [k for k in method.needs if kwargs.get(k) is None]
    if missing:
        raise ValueError(f"method {name!r} needs {missing} (it needs {list(method.needs)}); pass them as keywords.")
    accepted = set(inspect.signature(method.build).parameters)
    unknown = sorted(set(kwargs) - accepted)
    if unknown:
        raise TypeError(f"method {name!r} does not take {unknown}; it accepts {sorted(accepted)}.")
    if name in GOAL_POLICIES and getattr(kwargs["policy"].config, "goal_key", None) is None:
        raise ValueError(
            f"method {name!r} needs a goal-conditioned policy (PolicyConfig.goal_key set); train one on "
            "GoalWindows (dynaguide.baselines.gc)."
        )
    return method.build(**kwargs)


__all__ = [
    "METHODS",
    "Method",
    "build_method",
    "run_sampler",
    "SINGLE_TARGET",
    "check_run_knobs",
    "run_settings",
    "build_base",
    "build_rank",
    "build_itps",
    "build_cfg",
    "build_gc",
    "build_dynaguide",
    "RankingConfig",
    "RankingRunner",
    "dynamics_score_factory",
    "matched_num_samples",
    "compute_cost",
    "ComputeCost",
    "PositionConfig",
    "end_position",
    "position_objective",
    "position_guide_factory",
    "CFGConfig",
    "CFGDenoiser",
    "CFGRunner",
    "branch_weights",
    "stack_branches",
    "GOAL_MODES",
    "GOAL_POLICIES",
    "GCRunner",
    "GoalWindows",
    "GoalWindowsConfig",
    "encode_frame_goals",
    "goal_conditioned_config",
]
