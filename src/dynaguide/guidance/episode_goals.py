"""Goals fixed for an episode: built once when a batch of episodes starts, reused at every chunk.

    goals = EpisodeGoals(build)          # build(episodes) -> GoalSet, per_sample: one bank per env
    DynaGuide(dynamics, goals, config)   # (or rank / GC / CFG: anything that takes obs -> GoalSet)

When the evaluation harness starts a batch it hands the policy an ``EpisodeStart`` (each env's seed
and first observation); the runner passes it on with :func:`start_episodes` to whatever listens —
its guide factory, its goal source — and an ``EpisodeGoals`` builds its banks from it. Every chunk
of those episodes then reads the same banks (nothing is re-rendered or re-embedded per chunk).

When some episodes of the batch finish early, an evaluation that compacts its batch
(``rollout(..., compact=True)``) tells the policy which envs remain with :func:`keep_envs`; per-env state
— an ``EpisodeGoals``' banks, a GC baseline's drawn goals — is narrowed to those rows until the next
batch starts. A fixed per-sample ``GoalSet`` handed to a method directly cannot follow a shrinking
batch: give per-env goals as an ``EpisodeGoals``.

That is how a per-episode target is one call: ``build`` may pick, for each env, what to seek from
its first observation (e.g. "the square furthest from where the agent starts") and return the
goal images of that choice, embedded.
"""

from __future__ import annotations

from typing import Any, Callable, Mapping

from .goals import GoalSet


def start_episodes(listener: Any, episodes: Any) -> None:
    """Tell ``listener`` (a goal source, a guide factory, a score factory) that a batch of episodes
    starts, if it has a ``start_episodes`` method; anything else ignores episodes."""
    hook = getattr(listener, "start_episodes", None)
    if callable(hook):
        hook(episodes)


def keep_envs(listener: Any, rows: Any) -> None:
    """Tell ``listener`` that from now on the batch holds only the envs at ``rows`` of the current batch
    (in that order), if it has a ``keep_envs`` method; anything without per-env state ignores it."""
    hook = getattr(listener, "keep_envs", None)
    if callable(hook):
        hook(rows)


class EpisodeGoals:
    """A goal source ``obs -> GoalSet`` whose goals are fixed per episode.

    Args:
        build: ``episodes -> GoalSet`` with ``episodes.seeds`` (one per env) and ``episodes.obs``
            (the first observation batch, ``(B, ...)`` arrays). Its banks are usually ``per_sample``
            (``(B, P, *latent)``: env b's goals); a shared GoalSet serves every env.

    ``chosen`` keeps whatever ``build`` returned besides (when it returns ``(GoalSet, info)``), e.g.
    the target each env was given, for the record.
    """

    def __init__(self, build: Callable[[Any], GoalSet | tuple[GoalSet, Any]]) -> None:
        if not callable(build):
            raise TypeError(f"build must be callable episodes -> GoalSet, got {type(build).__name__}.")
        self.build = build
        self.goals: GoalSet | None = None
        self.chosen: Any = None
        self.num_envs: int | None = None

    def start_episodes(self, episodes: Any) -> None:
        out = self.build(episodes)
        goals, chosen = out if isinstance(out, tuple) else (out, None)
        if not isinstance(goals, GoalSet):
            raise TypeError(f"EpisodeGoals' build returned {type(goals).__name__}, expected a GoalSet.")
        self.goals, self.chosen, self.num_envs = goals, chosen, len(episodes.seeds)
        if goals.per_sample and goals.positives is not None and goals.positives.shape[0] != self.num_envs:
            raise ValueError(
                f"EpisodeGoals' build returned banks for {goals.positives.shape[0]} envs, the batch has "
                f"{self.num_envs}: return one bank per env of episodes.seeds."
            )

    def keep_envs(self, rows: Any) -> None:
        """Only the envs ``rows`` of the current batch remain (the harness compacted it): narrow the banks."""
        if self.goals is not None:
            self.goals, self.num_envs = self.goals.select(rows), len(rows)

    def __call__(self, obs: Mapping[str, Any]) -> GoalSet:
        if self.goals is None:
            raise RuntimeError(
                "EpisodeGoals has no goals yet: they are built when episodes start — roll out through "
                "dynaguide.eval.rollout (it calls reset(num_envs, episodes=...)), or call "
                "start_episodes(EpisodeStart(seeds, first_obs)) yourself before the first chunk."
            )
        batch = len(next(iter(obs.values()))) if obs else self.num_envs
        if self.goals.per_sample and batch != self.num_envs:
            raise ValueError(f"these goals were built for {self.num_envs} episodes, the observation batch has {batch}.")
        return self.goals
