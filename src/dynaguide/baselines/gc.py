"""Goal-conditioned policy (GC) training support: training windows that carry a goal feature.

    π(a_t:t+H | o_t, g)      trained by the same ε-prediction loss, with g appended to the conditioning

    "segment_end":  g(e, t) = φ(o_{e, T_e − 1})                      the segment's final frame (WindowIndex's target)
    "hindsight":    g(e, t) = φ(o_{e, t'}),  t' ~ U{t+1, …, T_e − 1}  any later frame of the same episode
                                                                     (HER-style relabelling; t' = t at the last frame)

φ is whatever frame feature the goal images will be given in at test time (e.g. the frozen
encoder's latent, flattened): the features are computed once per stored frame
(:func:`encode_frame_goals`) and gathered per batch, so training costs no encoder calls.

At test time the goal is a GoalSet of outcome features (``CFGRunner`` with w = 1, or the ``gc``
method). With ``goal_dropout > 0`` the same network also learns the unconditional model, which is
what the CFG baseline needs; GC alone can use ``goal_dropout = 0``.

Resuming: the hindsight draw uses this transform's own generator, which the training state does
not save, so a resumed hindsight run sees other (equally distributed) goals than an uninterrupted one.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable, Literal

import numpy as np
import torch

from ..policy import PolicyConfig

GoalMode = Literal["segment_end", "hindsight"]
# the goal-conditioned networks a harness trains (by their artifact / stage name) and their training goals
GOAL_MODES: dict[str, GoalMode] = {"gc": "segment_end", "gc_her": "hindsight"}
# baseline method -> the goal-conditioned network it samples ("cfg" uses the GC network, trained with dropout)
GOAL_POLICIES = {"gc": "gc", "gc-her": "gc_her", "cfg": "gc"}
WindowTransform = Callable[[dict[str, Any]], dict[str, Any]]


@dataclass
class GoalWindowsConfig:
    """Args:
    goal_key: batch key of the goal (the policy's ``PolicyConfig.goal_key``): ``obs/<goal_key>``.
    mode: ``"segment_end"`` (the final frame) or ``"hindsight"`` (a uniformly drawn later frame).
    seed: seeds the hindsight draw.
    """

    goal_key: str = "goal"
    mode: GoalMode = "segment_end"
    seed: int = 0

    def __post_init__(self) -> None:
        if self.mode not in ("segment_end", "hindsight"):
            raise ValueError(f"GoalWindowsConfig.mode must be 'segment_end' or 'hindsight', got {self.mode!r}.")
        if not isinstance(self.goal_key, str) or not self.goal_key:
            raise ValueError(f"GoalWindowsConfig.goal_key must be a non-empty string, got {self.goal_key!r}.")


class GoalWindows:
    """A window transform (``train_policy(window_transform=...)``) that adds ``obs/<goal_key>`` (N, goal_dim).

    Args:
        windows: the ``WindowIndex`` the batches come from (its episode layout locates the goal frames).
        frame_goals: one goal feature per stored frame, ``(len(windows), goal_dim)``, in the index's flat
            frame order (as ``WindowIndex.attach`` takes them), e.g. from :func:`encode_frame_goals`.
        config: goal key and mode.
        base_transform: applied first (e.g. the toy's ``window_features``).
    """

    def __init__(
        self,
        windows,
        frame_goals: np.ndarray | torch.Tensor,
        config: GoalWindowsConfig | None = None,
        base_transform: WindowTransform | None = None,
    ) -> None:
        frame_goals = np.asarray(frame_goals, dtype=np.float32)
        if frame_goals.ndim != 2 or frame_goals.shape[0] != len(windows):
            raise ValueError(
                f"frame_goals must be (num_frames={len(windows)}, goal_dim), one row per stored frame; "
                f"got {frame_goals.shape}. Build it with encode_frame_goals(windows, encode)."
            )
        if not np.isfinite(frame_goals).all():
            raise ValueError("frame_goals contain NaN or inf: re-encode the frames.")
        self.windows, self.frame_goals = windows, frame_goals
        self.config = config or GoalWindowsConfig()
        self.base_transform = base_transform
        self.rng = np.random.default_rng(self.config.seed)

    @property
    def goal_dim(self) -> int:
        return int(self.frame_goals.shape[1])

    def goal_frames(self, episode: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Flat frame indices of the goals of windows (episode, t)."""
        start = self.windows.starts[episode]
        last = self.windows.lengths[episode] - 1
        if self.config.mode == "segment_end":
            return start + last
        # t' uniform on {t+1, …, T−1}; at the last frame there is no later one, so the goal is the frame itself
        later = last - t
        offset = np.where(later > 0, 1 + np.floor(self.rng.random(len(t)) * np.maximum(later, 1)).astype(np.int64), 0)
        return start + t + offset

    def __call__(self, batch: dict[str, Any]) -> dict[str, Any]:
        out = dict(self.base_transform(batch) if self.base_transform else batch)
        for key in ("episode", "t"):
            if key not in batch:
                raise KeyError(f"GoalWindows needs batch[{key!r}] from WindowIndex.get; got {sorted(batch)}.")
        frames = self.goal_frames(np.asarray(batch["episode"]), np.asarray(batch["t"]))
        out[f"obs/{self.config.goal_key}"] = self.frame_goals[frames]
        return out


def goal_policy_of(models: Any, method: str, train_command: str) -> Any:
    """The goal-conditioned network ``method`` runs on (``GOAL_POLICIES``: ``models.gc`` or ``models.gc_her``);
    ``train_command`` is the benchmark's command that trains it, completed with the stage's name in the error."""
    name = GOAL_POLICIES[method]
    policy = getattr(models, name)
    if policy is None:
        raise FileNotFoundError(f"{method} needs the goal-conditioned policy {name!r}: `{train_command} {name}`.")
    return policy


def encode_frame_goals(
    windows, encode: Callable[[np.ndarray], Any], key: str | None = None, batch_size: int = 512
) -> np.ndarray:
    """``encode`` every stored frame of ``windows`` (obs ``key``, default its target key) -> (num_frames, goal_dim).

    ``encode`` maps a batch of frames (n, H, W, 3) uint8 to features (n, ...) (flattened here), e.g. the
    frozen encoder whose latents the goal images will be embedded with.
    """
    key = key or windows.target_key
    frames = windows.load()[key]
    out = []
    with torch.no_grad():
        for i in range(0, len(frames), batch_size):
            z = encode(frames[i : i + batch_size])
            z = z.detach().cpu().numpy() if isinstance(z, torch.Tensor) else np.asarray(z)
            out.append(z.reshape(z.shape[0], -1).astype(np.float32))
    return np.concatenate(out)


def goal_conditioned_config(
    base: PolicyConfig,
    goal_dim: int,
    goal_key: str = "goal",
    goal_dropout: float = 0.1,
    goal_embed_dim: int | None = None,
) -> PolicyConfig:
    """``base`` with goal conditioning on (everything else unchanged). ``goal_dropout`` 0.1–0.2 for CFG, 0 for GC only."""
    return dataclasses.replace(
        base,
        goal_key=goal_key,
        goal_dim=int(goal_dim),
        goal_dropout=goal_dropout,
        goal_embed_dim=goal_embed_dim or base.goal_embed_dim,
    )


class GCRunner:
    """The GC baseline at test time: one goal per rollout, drawn when the rollout starts (the paper's protocol).

        k_b ~ U{0, …, P − 1} per env b at ``reset``;   a ~ π(· | o_t, g⁺_{k_b})  (w = 1: no ε_∅ branch)

    ``goals`` is a GoalSet of positive goal features (shared ``(P, …)`` or per-sample ``(B, P, …)``)
    or a callable ``goals(obs_history) -> GoalSet`` (e.g. per-scene renders, re-evaluated per chunk:
    the drawn index k_b stays fixed for the whole rollout). The draws come from their own generator
    seeded with ``seed``, so the sampling noise is exactly the conditional policy's.
    """

    def __init__(
        self,
        policy,
        goals,
        sampler_config=None,
        obs_transform=None,
        to_env_actions=None,
        n_action_steps: int | None = None,
        seed: int = 0,
    ) -> None:
        from ..guidance import GoalSet
        from .cfg import CFGConfig, CFGRunner

        if isinstance(goals, GoalSet) and goals.negatives is not None:
            raise ValueError("the GC baseline can only seek goals; to avoid outcomes use method 'cfg' with negatives.")
        self.source = goals
        self.runner = CFGRunner(
            policy, self._chosen, CFGConfig(1.0), sampler_config, obs_transform, to_env_actions, n_action_steps, seed
        )
        self.seed, self.choice = seed, None
        self.draws = torch.Generator().manual_seed(seed + 1)
        self.n_obs_steps, self.n_action_steps = self.runner.n_obs_steps, self.runner.n_action_steps

    def reset(self, num_envs: int, episodes=None) -> None:
        from ..guidance import start_episodes

        self.runner.reset(num_envs)
        if episodes is not None:
            start_episodes(self.source, episodes)  # per-episode goals (EpisodeGoals) are built now
        self.draws = torch.Generator().manual_seed(self.seed + 1)
        self.choice = None  # drawn at the first chunk, once the number of goals is known

    def keep_envs(self, rows) -> None:
        """Only the envs ``rows`` remain (a compacting harness): each keeps the goal it drew."""
        from ..guidance import keep_envs

        self.runner.keep_envs(rows)
        keep_envs(self.source, rows)
        if self.choice is not None:
            self.choice = self.choice[torch.as_tensor(rows, dtype=torch.long)]

    def _chosen(self, obs_history: dict[str, np.ndarray]):
        from ..guidance import GoalSet

        goals = self.source(obs_history) if callable(self.source) else self.source
        if not isinstance(goals, GoalSet) or goals.positives is None:
            raise ValueError("the GC baseline needs positive goals (a GoalSet with positives).")
        if goals.negatives is not None:
            raise ValueError("the GC baseline can only seek goals; to avoid outcomes use method 'cfg' with negatives.")
        bank = goals.positives
        batch = next(iter(obs_history.values())).shape[0]
        bank = bank if goals.per_sample else bank.unsqueeze(0).expand(batch, *bank.shape)
        if self.choice is None or len(self.choice) != batch:
            self.choice = torch.randint(bank.shape[1], (batch,), generator=self.draws)
        picked = bank[torch.arange(batch), self.choice].unsqueeze(1)  # (B, 1, …)
        return GoalSet(picked, None, sigma=goals.sigma, per_sample=True)

    def predict_chunk(self, obs_history: dict[str, np.ndarray]) -> np.ndarray:
        return self.runner.predict_chunk(obs_history)

    def __getattr__(self, name: str):  # the rest of the ChunkPolicy surface (policy, generator, …) is the runner's
        if name == "runner":
            raise AttributeError(name)
        return getattr(self.runner, name)
