"""Batched rollouts of any chunk policy in any vectorised environment, labelled by first behaviour.

The harness talks to environments and policies only through the ``VecEnv`` and ``ChunkPolicy``
protocols of ``docs/interfaces.md``. One rollout follows the CALVIN protocol of the paper
(the paper's protocol, docs/results.md): it runs until the environment reports ``done`` (the first behaviour, in the
environments we ship) or until ``env.max_steps``; its label is the first behaviour the detector
reported, or ``"none"``. An environment may also report ``"invalid"`` (its state broke; the play
table does): that rollout is labelled ``"invalid"`` whatever it did before, and an environment
that can do so says ``reports_invalid = True`` so that its counts always show the label.

Receding-horizon control, with the notation of Diffusion Policy (``To|n_obs_steps``,
``Ta|n_action_steps``, ``T|horizon``)::

    t = 0:   history = [o_0] * To                   (first frame repeated before the episode start)
    every Ta steps:  a_{t:t+T} = policy.predict_chunk(history[t-To+1 : t+1])
                     execute a_t ... a_{t+Ta-1}      (chunk[:, :Ta]; the chunk starts at time t)

``len(seeds)`` rollouts run in batches of ``env.num_envs``. The last batch is filled up with
repeats of its own seeds so that ``env.reset`` gets one seed per env as the protocol demands;
the filler envs are stepped (a vectorised env cannot skip a slot) but their results are dropped
and they never keep the batch running.

With ``compact=True`` the policy batch holds only the envs still running: at a replanning step the
harness first calls ``policy.keep_envs(rows)`` (the rows of the current policy batch that remain, in
order) and then ``predict_chunk`` on those envs' histories alone, so finished envs and the filler envs
of a partial last batch cost no policy time. The vectorised env still steps every slot (finished
envs replay their last chunk; their results are ignored). A policy's chunks for a sub-batch are not
bit-identical to the same rows of the full batch (CPU kernels are chosen by batch size, the sampling
noise is drawn for fewer rows), so a compacted evaluation is the same protocol with different
draws: record it in the results' provenance.

An env whose ``step`` takes ``observe`` (the play table's) is told at every step whether the policy
will see the observation it returns: only the ``To`` frames before each replanning step are ever
read, so with ``Ta = 8, To = 2`` three steps in four skip rendering (most of an env step's cost).
The histories the policy gets are the same, so the rollouts are too.

When a batch starts, a policy whose ``reset`` takes ``episodes`` gets an :class:`EpisodeStart`: each
env's seed and first observation, so that what is fixed for an episode (per-env goal banks, a
per-scene target) is built once and reused at every chunk (``dynaguide.guidance.EpisodeGoals``).
"""

from __future__ import annotations

import inspect
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Mapping, Protocol, Sequence, runtime_checkable

import numpy as np
from tqdm.auto import tqdm

from .stats import INVALID, NO_BEHAVIOUR, label_order


@runtime_checkable
class VecEnv(Protocol):
    """The vectorised environment protocol (docs/interfaces.md), restated for type checkers."""

    num_envs: int
    max_steps: int
    behaviours: tuple[str, ...]

    def reset(self, seeds: Sequence[int]) -> dict[str, np.ndarray]: ...

    def step(self, actions: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray, list[str | None]]: ...

    def render(self) -> np.ndarray: ...


@dataclass(frozen=True)
class EpisodeStart:
    """What the harness tells a policy when a batch of episodes starts.

    Attributes:
        seeds: each env's reset seed (a partial last batch repeats its own seeds in the filler envs).
        obs: the first observation batch, ``env.reset(seeds)``: arrays ``(num_envs, ...)``.
    """

    seeds: tuple[int, ...]
    obs: Mapping[str, np.ndarray]


@runtime_checkable
class ChunkPolicy(Protocol):
    """The chunk policy protocol (docs/interfaces.md). ``last_outcome_image`` is optional, and so is
    ``reset``'s ``episodes`` keyword (a policy that takes it gets an :class:`EpisodeStart`), and so is
    ``keep_envs(rows)`` (needed only by ``rollout(..., compact=True)``; see the module doc)."""

    n_obs_steps: int
    n_action_steps: int

    def reset(self, num_envs: int, episodes: EpisodeStart | None = None) -> None: ...

    def predict_chunk(self, obs_history: dict[str, np.ndarray]) -> np.ndarray: ...


@dataclass
class RolloutVideo:
    """The recorded frames of one rollout.

    Attributes:
        seed: the environment seed of the rollout.
        label: its first behaviour, or ``"none"``.
        frames: ``(steps + 1, H, W, 3)`` uint8, ``env.render()`` at reset and after every step.
        outcome_frames: ``(steps + 1, h, w, 3)`` uint8 or ``None``. Frame ``i`` holds the policy's
            ``last_outcome_image`` of the chunk executed from state ``i`` on (predicted from frame
            ``i`` at a replanning step; the last frame keeps the last chunk's); black where the
            policy gave none for that chunk; ``None`` if it never gave one.
    """

    seed: int
    label: str
    frames: np.ndarray
    outcome_frames: np.ndarray | None = None


@dataclass
class RolloutResult:
    """What :func:`rollout` returns; lists are in the order of the ``seeds`` it was given.

    Attributes:
        seeds: the environment seed of each rollout.
        labels: the first behaviour of each rollout, ``"none"`` if none happened by the end.
        steps: ``(N,)`` int, env steps taken by each rollout (the step that ended it included).
        behaviours: the environment's behaviour labels (without ``"none"``).
        reports_invalid: the environment can report ``"invalid"`` (counts then always show it).
        videos: the recorded rollouts (the first ``record_video`` seeds).
        n_chunks: number of ``predict_chunk`` calls (each one is a batch of ``num_envs`` chunks).
        policy_s / env_s / wall_s: seconds spent in the policy, in the environment, and in total.
    """

    seeds: list[int]
    labels: list[str]
    steps: np.ndarray
    behaviours: tuple[str, ...]
    videos: list[RolloutVideo] = field(default_factory=list)
    reports_invalid: bool = False
    n_chunks: int = 0
    policy_s: float = 0.0
    env_s: float = 0.0
    wall_s: float = 0.0

    def __len__(self) -> int:
        return len(self.labels)

    def counts(self) -> dict[str, int]:
        """Number of rollouts per label, every behaviour and ``"none"`` included (zeros too), and
        ``"invalid"`` when the environment can report it or some rollout has it."""
        keys = label_order(self.behaviours, invalid=self.reports_invalid or INVALID in self.labels)
        return {k: sum(label == k for label in self.labels) for k in keys}

    def fractions(self) -> dict[str, float]:
        """Fraction of rollouts per label."""
        n = max(len(self.labels), 1)
        return {k: c / n for k, c in self.counts().items()}

    def timings(self) -> dict[str, float]:
        """Timings as a JSON-ready dict (for the free-form fields of a results row)."""
        n_steps = int(self.steps.sum())
        return {
            "wall_s": round(self.wall_s, 4),
            "policy_s": round(self.policy_s, 4),
            "env_s": round(self.env_s, 4),
            "n_chunks": self.n_chunks,
            "policy_s_per_chunk_call": round(self.policy_s / max(self.n_chunks, 1), 5),
            "env_steps": n_steps,
        }


def rollout(
    env: VecEnv,
    policy: ChunkPolicy,
    seeds: Sequence[int],
    record_video: int = 0,
    progress: bool = True,
    compact: bool = False,
) -> RolloutResult:
    """Run one rollout per seed, ``env.num_envs`` at a time, and label each by its first behaviour.

    Args:
        env: a ``VecEnv``; ``env.step`` must report ``done`` and the first behaviour per env.
        policy: a ``ChunkPolicy``; ``predict_chunk`` is called once per replanning on the whole batch.
        seeds: one environment seed per rollout (fix these ranges per experiment, e.g. 100000+).
        record_video: record ``env.render()`` frames (and the policy's ``last_outcome_image`` when
            it has one) of the first ``record_video`` rollouts.
        progress: show a tqdm bar over finished rollouts.
        compact: call the policy only on the envs still running (``policy.keep_envs``; see the module doc).

    Returns:
        A :class:`RolloutResult`.
    """
    num_envs, max_steps, behaviours = _check_env(env)
    n_obs_steps, n_action_steps = _check_policy(policy)
    takes_episodes = _reset_takes_episodes(policy)
    step_observes = _takes_keyword(env.step, "observe")
    seeds = [_check_seed(s) for s in seeds]
    if not seeds:
        raise ValueError("rollout() got no seeds: pass at least one environment seed, e.g. range(100000, 100050).")
    if compact and not callable(getattr(policy, "keep_envs", None)):
        raise TypeError(
            f"rollout(compact=True) needs a policy with keep_envs(rows) (docs/interfaces.md); "
            f"{type(policy).__name__} has none: add it, or pass compact=False."
        )
    if not isinstance(record_video, (int, np.integer)) or record_video < 0:
        raise ValueError(f"record_video must be an int >= 0 (number of rollouts to record), got {record_video!r}.")

    n = len(seeds)
    labels: list[str] = [NO_BEHAVIOUR] * n
    steps = np.zeros(n, dtype=np.int64)
    videos: list[RolloutVideo] = []
    timing = {"policy": 0.0, "env": 0.0, "chunks": 0}
    start = time.perf_counter()
    bar = tqdm(total=n, desc="rollouts", unit="ep", disable=not progress, leave=False)
    try:
        for first in range(0, n, num_envs):
            batch = seeds[first : first + num_envs]
            n_real = len(batch)
            # Fill a partial last batch with its own seeds: reset needs one seed per env.
            padded = [batch[i % n_real] for i in range(num_envs)]
            record = [first + i < record_video for i in range(n_real)]
            out = _run_batch(
                env,
                policy,
                padded,
                n_real,
                record,
                max_steps,
                behaviours,
                n_obs_steps,
                n_action_steps,
                timing,
                bar,
                takes_episodes,
                compact,
                step_observes,
            )
            batch_labels, batch_steps, batch_videos = out
            labels[first : first + n_real] = batch_labels
            steps[first : first + n_real] = batch_steps
            videos.extend(batch_videos)
    finally:
        bar.close()
    return RolloutResult(
        seeds=list(seeds),
        labels=labels,
        steps=steps,
        behaviours=behaviours,
        videos=videos,
        reports_invalid=bool(getattr(env, "reports_invalid", False)),
        n_chunks=timing["chunks"],
        policy_s=timing["policy"],
        env_s=timing["env"],
        wall_s=time.perf_counter() - start,
    )


def _run_batch(
    env: VecEnv,
    policy: ChunkPolicy,
    seeds: list[int],
    n_real: int,
    record: list[bool],
    max_steps: int,
    behaviours: tuple[str, ...],
    n_obs_steps: int,
    n_action_steps: int,
    timing: dict[str, Any],
    bar: Any,
    takes_episodes: bool = False,
    compact: bool = False,
    step_observes: bool = False,
) -> tuple[list[str], np.ndarray, list[RolloutVideo]]:
    """Roll out one full batch of ``num_envs`` envs; only the first ``n_real`` are reported."""
    num_envs = len(seeds)
    t0 = time.perf_counter()
    obs = _check_obs(env.reset(seeds), num_envs, "env.reset(seeds)")
    obs = {key: value.copy() for key, value in obs.items()}
    timing["env"] += time.perf_counter() - t0
    if takes_episodes:
        policy.reset(num_envs, episodes=EpisodeStart(tuple(seeds), {key: value.copy() for key, value in obs.items()}))
    else:
        policy.reset(num_envs)

    # Observation history of To frames ending at t; before the start, the first frame is repeated.
    history: deque[dict[str, np.ndarray]] = deque([obs] * n_obs_steps, maxlen=n_obs_steps)
    active = np.zeros(num_envs, dtype=bool)
    active[:n_real] = True  # filler envs of a partial batch never hold the batch open
    labels: list[str | None] = [None] * n_real
    steps = np.zeros(n_real, dtype=np.int64)

    recorded = [i for i in range(n_real) if record[i]]
    frames: dict[int, list[np.ndarray]] = {i: [] for i in recorded}
    outcomes: dict[int, list[np.ndarray | None]] = {i: [] for i in recorded}
    outcome: np.ndarray | None = None

    def record_frames(mask: np.ndarray) -> None:
        """Append the current frame (and the outcome picture of the current chunk) of envs in mask."""
        if not any(mask[i] for i in recorded):
            return
        image = _check_render(env.render(), num_envs)
        for i in recorded:
            if mask[i]:
                frames[i].append(image[i].copy())
                outcomes[i].append(None if outcome is None else outcome[i].copy())

    chunk: np.ndarray | None = None
    action_dim: int | None = None
    rows = np.arange(num_envs)  # the env of each row of the policy batch (compaction narrows it)
    for t in range(max_steps):
        if not active.any():
            break
        k = t % n_action_steps
        if k == 0:
            if compact and not active[rows].all():
                keep = np.flatnonzero(active[rows])
                policy.keep_envs(keep)
                rows = rows[keep]
            # Replan: one batched call on (B, To, ...) histories.
            if len(rows) == num_envs:
                obs_history = {key: np.stack([h[key] for h in history], axis=1) for key in obs}
            else:
                obs_history = {key: np.stack([h[key][rows] for h in history], axis=1) for key in obs}
            t0 = time.perf_counter()
            planned = policy.predict_chunk(obs_history)
            timing["policy"] += time.perf_counter() - t0
            timing["chunks"] += 1
            planned = _check_chunk(planned, len(rows), n_action_steps, action_dim)
            action_dim = planned.shape[2]
            if len(rows) == num_envs:
                chunk = planned
            else:  # envs out of the policy batch replay their last chunk (fillers: a real env's); ignored
                chunk = np.repeat(planned[:1], num_envs, axis=0) if chunk is None else chunk.copy()
                chunk[rows] = planned
            if recorded:
                painted = _check_outcome(getattr(policy, "last_outcome_image", None), len(rows))
                if painted is not None and len(rows) < num_envs:
                    outcome = np.zeros((num_envs, *painted.shape[1:]), painted.dtype)
                    outcome[rows] = painted
                else:
                    outcome = painted
        # Frame t beside the outcome the policy predicts from it (or the chunk still executing).
        record_frames(active)

        was_active = active.copy()
        t0 = time.perf_counter()
        actions = np.ascontiguousarray(chunk[:, k], dtype=np.float32)
        if step_observes:  # o_{t+1} is read only if it falls in the history of a replanning step
            obs, done, found = env.step(actions, observe=_policy_sees(t + 1, n_obs_steps, n_action_steps))
        else:
            obs, done, found = env.step(actions)
        timing["env"] += time.perf_counter() - t0
        obs = _check_obs(obs, num_envs, "env.step(actions)[0]")
        if obs.keys() != history[0].keys():
            raise ValueError(f"env.step returned obs keys {sorted(obs)}, but reset returned {sorted(history[0])}.")
        done = _check_done(done, num_envs)
        found = _check_found(found, num_envs, behaviours)
        # Copy: an env may hand out views of buffers it overwrites on the next step.
        history.append({key: value.copy() for key, value in obs.items()})

        for i in np.flatnonzero(was_active[:n_real]):
            steps[i] += 1
            if labels[i] is None and found[i] is not None or found[i] == INVALID:
                labels[i] = found[i]  # the first behaviour wins; a broken state overrides it
        active &= ~done
        just_done = was_active & ~active
        record_frames(just_done)  # the final frame of rollouts that ended at this step
        bar.update(int(just_done[:n_real].sum()))
    record_frames(active)  # the final frame of rollouts that ran to the horizon
    bar.update(int(active[:n_real].sum()))

    videos = []
    for i in recorded:
        outcome_frames = _stack_outcomes(outcomes[i])
        videos.append(RolloutVideo(seeds[i], labels[i] or NO_BEHAVIOUR, np.stack(frames[i]), outcome_frames))
    return [label or NO_BEHAVIOUR for label in labels], steps, videos


# ----------------------------------------------------------------------------------------------
# Validation: a wrong shape from a policy or an env is reported where it happens, with the fix.


def _check_env(env: Any) -> tuple[int, int, tuple[str, ...]]:
    for name in ("num_envs", "max_steps", "behaviours", "reset", "step", "render"):
        if not hasattr(env, name):
            raise TypeError(f"{type(env).__name__} is not a VecEnv: it has no '{name}' (see docs/interfaces.md).")
    num_envs, max_steps = env.num_envs, env.max_steps
    if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
        raise ValueError(f"env.num_envs must be an int >= 1, got {num_envs!r}.")
    if not isinstance(max_steps, (int, np.integer)) or max_steps < 1:
        raise ValueError(f"env.max_steps must be an int >= 1, got {max_steps!r}.")
    behaviours = tuple(env.behaviours)
    if not all(isinstance(b, str) for b in behaviours) or NO_BEHAVIOUR in behaviours:
        raise ValueError(
            f"env.behaviours must be strings without {NO_BEHAVIOUR!r} (it is added by the harness), got {behaviours!r}."
        )
    return int(num_envs), int(max_steps), behaviours


def _check_policy(policy: Any) -> tuple[int, int]:
    for name in ("n_obs_steps", "n_action_steps", "reset", "predict_chunk"):
        if not hasattr(policy, name):
            raise TypeError(
                f"{type(policy).__name__} is not a ChunkPolicy: it has no '{name}' (see docs/interfaces.md)."
            )
    for name in ("n_obs_steps", "n_action_steps"):
        value = getattr(policy, name)
        if not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"policy.{name} must be an int >= 1, got {value!r}.")
    return int(policy.n_obs_steps), int(policy.n_action_steps)


def _reset_takes_episodes(policy: Any) -> bool:
    """Whether ``policy.reset`` accepts the ``episodes`` keyword (policies written before it existed do not)."""
    return _takes_keyword(policy.reset, "episodes")


def _takes_keyword(fn: Any, name: str) -> bool:
    try:
        params = inspect.signature(fn).parameters
    except (TypeError, ValueError):  # a builtin or C callable: call it the old way
        return False
    return name in params or any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())


def _policy_sees(s: int, n_obs_steps: int, n_action_steps: int) -> bool:
    """Whether observation ``o_s`` is in the history ``o_{t-To+1..t}`` of some replanning step t (t % Ta == 0)."""
    return s % n_action_steps == 0 or s % n_action_steps > n_action_steps - n_obs_steps


def _check_seed(seed: Any) -> int:
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seeds must be ints, got {seed!r} of type {type(seed).__name__}.")
    return int(seed)


def _check_chunk(chunk: Any, num_envs: int, n_action_steps: int, action_dim: int | None) -> np.ndarray:
    if not isinstance(chunk, np.ndarray):
        raise TypeError(
            f"policy.predict_chunk must return a numpy array (B, horizon, action_dim), got {type(chunk).__name__}; "
            "convert tensors with .detach().cpu().numpy()."
        )
    if chunk.ndim != 3 or chunk.shape[0] != num_envs:
        raise ValueError(
            f"policy.predict_chunk returned shape {chunk.shape}, expected (B={num_envs}, horizon, action_dim): "
            "one chunk per env, with the time axis second."
        )
    if chunk.shape[1] < n_action_steps:
        raise ValueError(
            f"policy.predict_chunk returned a horizon of {chunk.shape[1]} actions, fewer than "
            f"policy.n_action_steps={n_action_steps}: lower n_action_steps or predict a longer chunk."
        )
    if action_dim is not None and chunk.shape[2] != action_dim:
        raise ValueError(f"policy.predict_chunk changed action_dim from {action_dim} to {chunk.shape[2]} mid-rollout.")
    if not np.issubdtype(chunk.dtype, np.number) or not np.isfinite(chunk[:, :n_action_steps]).all():
        raise ValueError(
            "policy.predict_chunk returned non-finite actions (NaN/inf) in the executed slice "
            f"chunk[:, :{n_action_steps}]: check the policy's normaliser and guidance scale."
        )
    return chunk


def _check_outcome(image: Any, num_envs: int) -> np.ndarray | None:
    if image is None:
        return None
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 4:
        raise ValueError(
            "policy.last_outcome_image must be None or a uint8 array (B, H, W, 3), got "
            f"{type(image).__name__} {getattr(image, 'dtype', '')} {getattr(image, 'shape', '')}."
        )
    if image.shape[0] != num_envs or image.shape[3] != 3:
        raise ValueError(f"policy.last_outcome_image has shape {image.shape}, expected (B={num_envs}, H, W, 3).")
    return image


def _check_obs(obs: Any, num_envs: int, where: str) -> dict[str, np.ndarray]:
    if not isinstance(obs, dict) or not obs:
        raise TypeError(
            f"{where} must return a non-empty dict of arrays with a leading env axis, got {type(obs).__name__}."
        )
    for key, value in obs.items():
        if not isinstance(value, np.ndarray) or value.ndim < 1 or value.shape[0] != num_envs:
            raise ValueError(
                f"{where}['{key}'] must be a numpy array with leading axis num_envs={num_envs}, "
                f"got {type(value).__name__} {getattr(value, 'shape', '')}."
            )
    return obs


def _check_done(done: Any, num_envs: int) -> np.ndarray:
    done = np.asarray(done)
    if done.shape != (num_envs,) or done.dtype != np.bool_:
        raise ValueError(
            f"env.step(...)[1] (done) must be a bool array of shape ({num_envs},), got {done.dtype} {done.shape}."
        )
    return done


def _check_found(found: Any, num_envs: int, behaviours: tuple[str, ...]) -> list[str | None]:
    found = list(found)
    if len(found) != num_envs:
        raise ValueError(f"env.step(...)[2] must hold one behaviour (or None) per env: {num_envs}, got {len(found)}.")
    for label in found:
        if label is not None and label != INVALID and label not in behaviours:
            raise ValueError(
                f"env.step reported behaviour {label!r}, which is not in env.behaviours={behaviours} (nor {INVALID!r})."
            )
    return found


def _check_render(image: Any, num_envs: int) -> np.ndarray:
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 4 or image.shape[0] != num_envs:
        raise ValueError(
            f"env.render() must return uint8 (num_envs={num_envs}, H, W, 3), got "
            f"{type(image).__name__} {getattr(image, 'dtype', '')} {getattr(image, 'shape', '')}."
        )
    return image


def _stack_outcomes(outcomes: list[np.ndarray | None]) -> np.ndarray | None:
    present = [o for o in outcomes if o is not None]
    if not present:
        return None
    blank = np.zeros_like(present[0])  # black where a chunk came without an outcome picture
    return np.stack([blank if o is None else o for o in outcomes])
