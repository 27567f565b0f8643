"""The touch-cubes demonstrator (constant-speed Bezier paths to a chosen square) and seeded demo collection."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping
from typing import Literal

import numpy as np

from .config import ACTION_DIM, NONE, STATE_DIM, TouchCubesConfig
from .geometry import box_distance
from .vec_env import TouchCubesVecEnv

from .config import BEHAVIOURS


def _bezier(control: np.ndarray, n: int) -> np.ndarray:
    """Points (n, 2) on the Bezier curve with control polygon (K, 2), by de Casteljau."""
    s = np.linspace(0.0, 1.0, n)[:, None, None]  # (n, 1, 1)
    pts = np.broadcast_to(control, (n,) + control.shape).copy()  # (n, K, 2)
    while pts.shape[1] > 1:
        pts = (1 - s) * pts[:, :-1] + s * pts[:, 1:]
    return pts[:, 0]


def resample_arc_length(path: np.ndarray, spacing: float) -> np.ndarray:
    """Points at arc lengths spacing, 2*spacing, ... along a dense polyline, ending at its end.

    Constant spacing = constant target speed along the path, so demos of every colour move alike.
    The start point itself is not included.
    """
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])  # (n,)
    total = arc[-1]
    s = np.arange(spacing, total, spacing)
    if s.size == 0 or total - s[-1] > 1e-9:
        s = np.append(s, total)
    return np.stack([np.interp(s, arc, path[:, 0]), np.interp(s, arc, path[:, 1])], axis=1)


@dataclasses.dataclass(frozen=True)
class ScriptedReacherConfig:
    """Shape of the expert's paths.

    Args:
        spacing: arc length between consecutive targets (units/step); 0.05 = 0.5 units/s.
        max_control_points: paths are Bezier curves with 0..max_control_points random interior
            control points (0 = straight line, 1 = quadratic, 2 = cubic), chosen uniformly.
        normal_offset: interior control points sit at +-U(normal_offset) * L normal to the line
            (L = start-to-square distance). 0.2 is the "moderate curvature" that fit in the toy study.
        along_offset: and +-U(along_offset) * L along it.
        target_noise: std of N(0, s^2) noise on each waypoint coordinate.
        clearance: the noiseless path must keep this much more than the agent radius from every
            other square (covers PD lag when cutting corners plus the noise), and stay this far
            inside the arena; otherwise control points are resampled.
        max_tries: resampling attempts; after every 10 the offsets widen by 50% to route around
            squares blocking the straight line.
    """

    spacing: float = 0.05
    max_control_points: int = 2
    normal_offset: float = 0.2
    along_offset: float = 0.1
    target_noise: float = 0.005
    clearance: float = 0.05
    max_tries: int = 60

    def __post_init__(self):
        if not self.spacing > 0:
            raise ValueError(f"spacing must be > 0, got {self.spacing}")
        if self.max_control_points not in (0, 1, 2):
            raise ValueError(f"max_control_points must be 0, 1 or 2, got {self.max_control_points}")
        if self.normal_offset < 0 or self.along_offset < 0 or self.target_noise < 0 or self.clearance < 0:
            raise ValueError("normal_offset, along_offset, target_noise and clearance must be >= 0")
        if self.max_tries < 1:
            raise ValueError(f"max_tries must be >= 1, got {self.max_tries}")


class ScriptedReacher:
    """Demonstrator: a smooth constant-speed path from the agent to one square, as absolute targets.

    ``plan`` draws a Bezier curve from the agent to the chosen square's centre with 0-2 random
    interior control points, rejects curves that pass near another square or the arena edge,
    resamples it at constant arc length and adds small noise. ``act`` emits the planned targets one
    per step and then keeps targeting the square centre until the episode ends (the touch happens
    ~0.12 units before the centre is reached).
    """

    def __init__(self, env_config: TouchCubesConfig | None = None, config: ScriptedReacherConfig | None = None):
        self.env_config = env_config or TouchCubesConfig()
        self.config = config or ScriptedReacherConfig()

    def _path_is_clear(self, path: np.ndarray, centres: np.ndarray, target: int) -> bool:
        others = np.delete(centres, target, axis=0)  # (3, 2)
        others = np.broadcast_to(others, (path.shape[0],) + others.shape)  # (n, 3, 2)
        dist = box_distance(path, others, self.env_config.square_half_size)
        if (dist <= self.env_config.agent_radius + self.config.clearance).any():
            return False
        return bool((np.abs(path) <= 1.0 - self.env_config.agent_radius - self.config.clearance).all())

    def plan(self, start: np.ndarray, centres: np.ndarray, target: int, rng: np.random.Generator) -> np.ndarray:
        """Waypoints (K, 2) from ``start`` (2,) to ``centres[target]`` ((4, 2) centres)."""
        cfg = self.config
        start = np.asarray(start, dtype=np.float64)
        centres = np.asarray(centres, dtype=np.float64)
        end = centres[target]
        delta = end - start
        L = float(np.linalg.norm(delta))
        along = delta / max(L, 1e-9)
        normal = np.array([-along[1], along[0]])
        path = None
        for attempt in range(cfg.max_tries):
            widen = 1.5 ** (attempt // 10)
            n_ctrl = int(rng.integers(0, cfg.max_control_points + 1))
            if attempt >= 10 and cfg.max_control_points:
                n_ctrl = max(n_ctrl, 1)  # a straight line has already failed often: force a detour
            fractions = (np.arange(1, n_ctrl + 1) / (n_ctrl + 1))[:, None]  # evenly along the line
            normal_off = rng.uniform(-1, 1, size=(n_ctrl, 1)) * cfg.normal_offset * widen * L
            along_off = rng.uniform(-1, 1, size=(n_ctrl, 1)) * cfg.along_offset * L
            interior = start + fractions * delta + normal_off * normal + along_off * along  # (n_ctrl, 2)
            candidate = _bezier(np.concatenate([start[None], interior, end[None]]), 256)
            if self._path_is_clear(candidate, centres, target):
                path = candidate
                break
        if path is None:
            path = candidate  # best effort; collect_demos retries the episode if the touch is wrong
        waypoints = resample_arc_length(path, cfg.spacing)
        waypoints = waypoints + rng.normal(0.0, cfg.target_noise, size=waypoints.shape)
        return waypoints.astype(np.float32)

    @staticmethod
    def act(waypoints: np.ndarray, step: int, centre: np.ndarray) -> np.ndarray:
        """Target at control step ``step``: the next waypoint, then the square centre forever."""
        return waypoints[step] if step < len(waypoints) else np.asarray(centre, dtype=np.float32)


@dataclasses.dataclass
class ExpertDemo:
    """One scripted demonstration, ready for ``EpisodeWriter.add_episode``.

    ``obs``/``states``/``actions`` have the same length T; frame t is observed before action t.
    With ``terminal_frame`` the last frame is the state after the touch (so "last frame of the
    episode" shows the behaviour) and its action repeats the previous one.
    """

    actions: np.ndarray  # (T, 2) float32 absolute targets
    obs: dict[str, np.ndarray]  # image (T, S, S, 3) uint8, agent_pos (T, 2) float32
    states: np.ndarray  # (T, 12) float32
    commanded: str
    detected: str
    index: int
    attempts: int  # scenes tried for this index (1 = first scene succeeded)
    seed: int  # scene seed of the kept attempt


def parse_proportions(spec: str | Mapping[str, float] | None) -> np.ndarray:
    """Target proportions in BEHAVIOURS order from "blue=0.4,red=0.2,..." or a dict (missing = 0)."""
    if spec is None:
        return np.full(len(BEHAVIOURS), 1.0 / len(BEHAVIOURS))
    if isinstance(spec, str):
        items = {}
        for part in filter(None, (p.strip() for p in spec.split(","))):
            name, sep, value = part.partition("=")
            if not sep:
                raise ValueError(f"proportions must look like 'blue=0.25,red=0.25,...', got part {part!r}")
            try:
                items[name.strip()] = float(value)
            except ValueError:
                raise ValueError(f"proportion for {name.strip()!r} is not a number: {value!r}") from None
        spec = items
    unknown = set(spec) - set(BEHAVIOURS)
    if unknown:
        raise ValueError(f"unknown colours {sorted(unknown)} in proportions; valid: {list(BEHAVIOURS)}")
    weights = np.array([float(spec.get(c, 0.0)) for c in BEHAVIOURS])
    if (weights < 0).any() or not np.isfinite(weights).all() or weights.sum() <= 0:
        raise ValueError(f"proportions must be finite, >= 0 and not all zero, got {dict(spec)}")
    return weights / weights.sum()


def demo_targets(n: int, seed: int, proportions: np.ndarray, mode: Literal["balanced", "uniform"]) -> np.ndarray:
    """Commanded square index for demos 0..n-1.

    balanced: demo i gets the colour furthest below its quota p_c * (i+1), so every prefix of the
        dataset matches the proportions to within one demo (and a resumed run gets the same list).
    uniform:  i.i.d. draws with probabilities p from rng(seed, i).
    """
    if mode == "balanced":
        counts = np.zeros(len(proportions))
        out = np.empty(n, dtype=np.int64)
        for i in range(n):
            k = int(np.argmax(proportions * (i + 1) - counts))
            out[i] = k
            counts[k] += 1
        return out
    if mode == "uniform":
        return np.array(
            [np.random.default_rng([seed, i, 7]).choice(len(proportions), p=proportions) for i in range(n)],
            dtype=np.int64,
        )
    raise ValueError(f"targets mode must be 'balanced' or 'uniform', got {mode!r}")


def _attempt_seed(seed: int, index: int, attempt: int) -> int:
    # Independent, reproducible stream per (collection seed, demo index, attempt).
    return int(np.random.SeedSequence([seed, index, attempt]).generate_state(1, dtype=np.uint64)[0] >> 1)


def collect_demos(
    n: int,
    seed: int,
    env_config: TouchCubesConfig | None = None,
    expert_config: ScriptedReacherConfig | None = None,
    proportions: str | Mapping[str, float] | np.ndarray | None = None,
    targets: Literal["balanced", "uniform"] = "balanced",
    start: int = 0,
    batch_size: int = 64,
    only_successes: bool = True,
    terminal_frame: bool = True,
    max_attempts: int = 20,
) -> Iterator[ExpertDemo]:
    """Yield scripted demos ``start .. n-1`` in index order, simulated ``batch_size`` at a time.

    Demo i is a function of (seed, i, configs, proportions, targets) only: its scene and path noise
    come from a stream seeded by (seed, i, attempt), so ``start`` resumes a collection exactly and the
    batch size does not change the data. With ``only_successes`` an attempt whose first touch is
    not the commanded square is discarded and the index retried on a fresh scene (``attempts``
    counts them: success rate = demos / sum(attempts)).
    """
    env_config = env_config or TouchCubesConfig()
    expert = ScriptedReacher(env_config, expert_config)
    if isinstance(proportions, np.ndarray):
        probs = parse_proportions(dict(zip(BEHAVIOURS, proportions.tolist())))
    else:
        probs = parse_proportions(proportions)
    if not 0 <= start <= n:
        raise ValueError(f"start must be in [0, n={n}], got {start}")
    target_of = demo_targets(n, seed, probs, targets)
    T_max = env_config.max_steps + 1
    S = env_config.image_size

    for batch_start in range(start, n, batch_size):
        pending = list(range(batch_start, min(batch_start + batch_size, n)))
        attempts = {i: 0 for i in pending}
        finished: dict[int, ExpertDemo] = {}
        while pending:
            B = len(pending)
            seeds = [_attempt_seed(seed, i, attempts[i]) for i in pending]
            for i in pending:
                attempts[i] += 1
                if attempts[i] > max_attempts:
                    raise RuntimeError(f"demo {i}: expert failed {max_attempts} scenes in a row; check the configs")
            env = TouchCubesVecEnv(B, env_config)
            obs = env.reset(seeds)
            plans = []
            for b, i in enumerate(pending):
                rng = np.random.default_rng([seeds[b], 1])
                plans.append(expert.plan(env._pos[b], env._centres[b], int(target_of[i]), rng))
            images = np.empty((B, T_max, S, S, 3), dtype=np.uint8)
            states = np.empty((B, T_max, STATE_DIM), dtype=np.float32)
            actions = np.empty((B, T_max, ACTION_DIM), dtype=np.float32)
            lengths = np.zeros(B, dtype=np.int64)
            for t in range(env_config.max_steps):
                act = np.stack([expert.act(plans[b], t, env._centres[b, target_of[i]]) for b, i in enumerate(pending)])
                running = ~env.done
                images[running, t] = obs["image"][running]
                states[running, t] = obs["state"][running]
                actions[running, t] = act[running]
                lengths[running] += 1
                obs, done, _ = env.step(act)
                if done.all():
                    break
            if terminal_frame:
                # The state after the last action (the touch), with the last action repeated.
                rows = np.arange(B)
                images[rows, lengths] = obs["image"]
                states[rows, lengths] = obs["state"]
                actions[rows, lengths] = actions[rows, lengths - 1]
                lengths += 1
            retry = []
            for b, i in enumerate(pending):
                commanded, detected = BEHAVIOURS[target_of[i]], env.labels[b] or NONE
                if only_successes and detected != commanded:
                    retry.append(i)
                    continue
                T = lengths[b]
                finished[i] = ExpertDemo(
                    actions=actions[b, :T].copy(),
                    obs={"image": images[b, :T].copy(), "agent_pos": states[b, :T, 0:2].copy()},
                    states=states[b, :T].copy(),
                    commanded=commanded,
                    detected=detected,
                    index=i,
                    attempts=attempts[i],
                    seed=seeds[b],
                )
            pending = retry
        for i in sorted(finished):
            yield finished[i]
