"""DynaGuide, the method as one object: a dynamics model + a goal set + a GuidanceConfig -> a guide per chunk.

    dynaguide = DynaGuide(dynamics, goals, GuidanceConfig(scale=1.5))
    guide     = dynaguide(obs)                  # once per chunk: φ(o_t) and h's action-free context
    grad      = guide(x_t, t)                   # each guided call: ∇_{x_t} d(h(context, x_t))   (Eq. 2, guide.py)
    chunk     = guided_sample(denoiser, scheduler, noise, cond, guide,
                              dynaguide.sampler_config(K))   # ε̂ = ε − s·sqrt(1−ᾱ_t)·∇d, M repeats (Eq. 3, Alg. 1)

Everything that steers with DynaGuide — the evaluation harness, the adapters (LeRobot, Diffusion
Policy, …), the experiments and the bench — builds this object; the knobs of the method have their
one default here, in :class:`GuidanceConfig`.

The dynamics model is duck-typed (``encode_context(images, proprio)``, ``predict(context, actions)``,
``embed_goals(images)``, as :class:`dynaguide.dynamics.EncodedDynamics` has), so this layer does not
import the models.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import torch

from .episode_goals import keep_envs, start_episodes
from .goals import Distance, GoalSet
from .guide import GradientGuide, ObjectiveGuide, check_scale, dynamics_gradient, dynamics_objective
from .sampler import Mode, SamplerConfig

GoalSource = Callable[[Mapping[str, Any]], GoalSet]  # obs -> GoalSet, e.g. goals rendered for each env's scene


def latest_context(
    dynamics: Any,
    obs: Mapping[str, Any],
    image_key: str = "image",
    proprio_key: str | None = "agent_pos",
    history: bool = True,
) -> Any:
    """``dynamics.encode_context`` of the latest observation of every env: φ(o_t) and the action-free
    part of h, computed once per chunk. ``history``: the arrays carry a time axis ``(B, T, ...)``."""
    for key in (image_key, proprio_key):
        if key is not None and (not isinstance(obs, Mapping) or key not in obs):
            found = sorted(obs) if isinstance(obs, Mapping) else type(obs).__name__
            raise ValueError(
                f"the dynamics context needs the observation's {key!r} (what the dynamics model was trained on), "
                f"got {found}: pass image_key= / proprio_key= naming your keys (proprio_key=None for none), or "
                "hand the guide the raw observation (LeRobot: attach with preprocessor=<the policy's preprocessor>)."
            )
    latest = (lambda v: v[:, -1]) if history else (lambda v: v)
    return dynamics.encode_context(latest(obs[image_key]), None if proprio_key is None else latest(obs[proprio_key]))


@dataclass
class GuidanceConfig:
    """The method's knobs, one default each.

    Args:
        scale: s of Eq. 3 (0 turns guidance off). Its useful range depends on the latent size and σ:
            choose it on validation episodes (``dynaguide playtable-validate``, the toy's validation).
        sigma: σ of Eq. 2, the soft-min temperature; scale it with sqrt(latent dimension). None keeps
            the goal set's own (``GoalSet.sigma``); a number replaces it.
        distance: ``"euclidean"`` (the paper's choice) or ``"squared"``; None keeps the goal set's.
        repeats: M of Algorithm 1, guided steps per denoising level (paper: 4). 2 by default: on the
            toy's validation scenes M = 2 steers as well as M = 4 at half the denoiser calls, and the
            play table's ablation agrees (docs/method.md); every committed experiment sets its own M.
        mode: what happens between repeats: ``"renoise"`` (default), the authors' ``"repeat"``, ``"langevin"``.
        num_inference_steps: K denoising levels; None keeps the policy's own.
        compile: run the dynamics objective through ``torch.compile`` (the same gradients; each guidance
            call several times cheaper at small batches on CPU, ``dynaguide bench``). The first chunk's
            layout (batch and goal-set sizes) gets forward and backward fused in one fixed-shape graph,
            other layouts the compiled objective (static kernels for the first of them, one dynamic-shape
            recompile for the rest). Each compile takes seconds to tens of seconds — worth it for long
            evaluations and deployment, not for a few chunks.
    """

    scale: float = 1.0
    sigma: float | None = None
    distance: Distance | None = None
    repeats: int = 2
    mode: Mode = "renoise"
    num_inference_steps: int | None = None
    compile: bool = False

    def __post_init__(self) -> None:
        self.scale = check_scale(self.scale)
        if not isinstance(self.compile, bool):
            raise TypeError(f"GuidanceConfig.compile must be True or False, got {self.compile!r}.")
        # the sampler and the goal set check the rest; build them once here so bad values fail at construction
        SamplerConfig(self.num_inference_steps or 1, self.repeats, self.mode)
        GoalSet(torch.zeros(1, 1), **self.goal_set_overrides())

    @classmethod
    def from_options(cls, **options) -> "GuidanceConfig":
        """The defaults, with every option that is not None replacing its field (for CLIs)."""
        return cls(**{k: v for k, v in options.items() if v is not None})

    def goal_set_overrides(self) -> dict:
        """The goal-set fields this config sets (σ, distance); the rest stay the goal set's."""
        return {k: v for k, v in (("sigma", self.sigma), ("distance", self.distance)) if v is not None}

    def sampler_config(self, num_inference_steps: int) -> SamplerConfig:
        """The sampler's settings for a policy that denoises in ``num_inference_steps`` levels (unless K is set).

        At scale 0 guidance is off and so are the repeats: the policy's plain sampler, bit for bit."""
        return SamplerConfig(
            self.num_inference_steps or int(num_inference_steps), self.repeats if self.scale else 1, self.mode
        )


class DynaGuide:
    """Steers a diffusion policy towards ``goals`` through the predictions of ``dynamics``.

    Args:
        dynamics: a frozen encoder + latent dynamics model (``EncodedDynamics``).
        goals: a :class:`GoalSet` of latents (``dynamics.embed_goals(images)``), or ``obs -> GoalSet``
            for goals that depend on the observation (e.g. one bank per env of a batch), such as an
            :class:`EpisodeGoals` built once per episode (see :meth:`start_episodes`). ``config``'s
            σ and distance, where set, replace the goal set's.
        config: the method's knobs; ``GuidanceConfig()`` if None.
        image_key / proprio_key: the observation keys of the camera the dynamics model saw and of
            its proprio input (None: the model takes no proprio).
        history: the observation arrays carry a time axis ``(B, T, ...)`` (the evaluation harness's
            ``obs_history``; the latest step is used); False for one-step observations ``(B, ...)``.
        action_transform: optional differentiable map from the sampler's action space to the
            dynamics model's (e.g. the executed window of a LeRobot chunk, un-normalisation).
    """

    def __init__(
        self,
        dynamics: Any,
        goals: GoalSet | GoalSource,
        config: GuidanceConfig | None = None,
        *,
        image_key: str = "image",
        proprio_key: str | None = "agent_pos",
        history: bool = True,
        action_transform: Callable[[torch.Tensor], torch.Tensor] | None = None,
    ) -> None:
        for name in ("encode_context", "predict"):
            if not callable(getattr(dynamics, name, None)):
                raise TypeError(
                    f"dynamics must have {name}() (an EncodedDynamics, e.g. from load_dynamics); "
                    f"got {type(dynamics).__name__}."
                )
        if not (isinstance(goals, GoalSet) or callable(goals)):
            raise TypeError(f"goals must be a GoalSet or a callable obs -> GoalSet, got {type(goals).__name__}.")
        self.dynamics = dynamics
        self.config = config if config is not None else GuidanceConfig()
        if not isinstance(self.config, GuidanceConfig):
            raise TypeError(f"config must be a GuidanceConfig, got {type(self.config).__name__}.")
        self.goals = self._with_config(goals) if isinstance(goals, GoalSet) else goals
        self.image_key, self.proprio_key, self.history = image_key, proprio_key, history
        self.action_transform = action_transform
        self._first_layout: tuple | None = None  # see _fixed_layout

    @classmethod
    def from_images(
        cls,
        dynamics: Any,
        seek_images: Any = None,
        avoid_images: Any = None,
        config: GuidanceConfig | None = None,
        **kwargs: Any,
    ) -> "DynaGuide":
        """Goal images of outcomes to seek / avoid, embedded with the dynamics model's encoder φ."""
        embed = lambda images: None if images is None else dynamics.embed_goals(images)
        return cls(dynamics, GoalSet(embed(seek_images), embed(avoid_images)), config, **kwargs)

    def sampler_config(self, num_inference_steps: int) -> SamplerConfig:
        return self.config.sampler_config(num_inference_steps)

    def start_episodes(self, episodes: Any) -> None:
        """A batch of episodes starts (each env's seed and first observation): per-episode goal sources
        (:class:`EpisodeGoals`) build their banks now. Runners call it from ``reset``."""
        start_episodes(self.goals, episodes)

    def keep_envs(self, rows: Any) -> None:
        """Only the envs ``rows`` of the batch remain (a compacting harness): per-episode goals narrow."""
        keep_envs(self.goals, rows)

    def goal_set(self, obs: Mapping[str, Any]) -> GoalSet:
        """The goal set this chunk is scored against."""
        return self.goals if isinstance(self.goals, GoalSet) else self._with_config(self.goals(obs))

    def context(self, obs: Mapping[str, Any]) -> Any:
        """φ(o_t) and the action-free part of h for the latest observation, computed once per chunk."""
        return latest_context(self.dynamics, obs, self.image_key, self.proprio_key, self.history)

    def __call__(self, obs: Mapping[str, Any]) -> ObjectiveGuide | GradientGuide:
        """The guide for the chunk sampled at ``obs``: ``x_t -> ∇_{x_t} Eq. 2(h(context, x_t))``, scale s."""
        context, goals = self.context(obs), self.goal_set(obs)
        if self.config.compile and self._fixed_layout(obs, goals):
            gradient = dynamics_gradient(self.dynamics, context, goals, self.action_transform)
            return GradientGuide(gradient, self.config.scale)
        objective = dynamics_objective(self.dynamics, context, goals, self.config.compile)
        return ObjectiveGuide(objective, self.config.scale, action_transform=self.action_transform)

    def _fixed_layout(self, obs: Mapping[str, Any], goals: GoalSet) -> bool:
        """Whether this chunk has the first chunk's batch and goal-set sizes. That layout gets the fused
        fixed-shape gradient (``dynamics_gradient``), compiled once; any other (a compacted batch,
        another goal count) the compiled objective, which goes dynamic at its second layout, so a shrinking
        batch costs at most three compiles in all, not one per size."""
        layout = (
            len(obs[self.image_key]),
            *(None if b is None else b.shape for b in (goals.positives, goals.negatives)),
        )
        self._first_layout = self._first_layout or layout
        return layout == self._first_layout

    @torch.no_grad()
    def predict_outcome(self, obs: Mapping[str, Any], chunk: torch.Tensor) -> torch.Tensor:
        """The latent the dynamics model predicts for executing ``chunk`` from ``obs`` (for pictures)."""
        chunk = torch.as_tensor(chunk, dtype=torch.float32)
        return self.dynamics.predict(
            self.context(obs), chunk if self.action_transform is None else self.action_transform(chunk)
        )

    def _with_config(self, goals: GoalSet) -> GoalSet:
        if not isinstance(goals, GoalSet):
            raise TypeError(f"the goal source returned {type(goals).__name__}, expected a GoalSet.")
        changed = {k: v for k, v in self.config.goal_set_overrides().items() if getattr(goals, k) != v}
        return dataclasses.replace(goals, **changed) if changed else goals
