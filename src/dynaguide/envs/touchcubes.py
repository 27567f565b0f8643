"""Touch-cubes: a 2-D toy with four coloured squares; the behaviour is which square is touched first.

The arena is [-1, 1]^2 (x right, y up). A disc agent is driven by absolute position targets
through a PD controller (as in Push-T); four axis-aligned squares (blue, red, green, yellow) sit
at random places. An episode ends at the first touch (label = that colour), when the agent's
centre leaves the arena (label "none") or after ``max_steps`` control steps (label "none").

Contents:
    TouchCubesConfig      every constant of the env, documented
    TouchCubesVecEnv      many envs stepped together with numpy (the VecEnv protocol)
    TouchCubesEnv         a gymnasium.Env view of a one-env batch
    render_states         vectorised rasteriser, also for arbitrary states (goal images)
    relative_to_absolute  agent-relative <-> absolute action targets
    ScriptedReacher       the demonstrator: constant-speed Bezier paths to a chosen square
    collect_demos         batched, seeded demo generation (yields ExpertDemo)

Privileged state layout (``obs["state"]``, float32, 12 numbers):
    [agent_x, agent_y, vel_x, vel_y, c0_x, c0_y, c1_x, c1_y, c2_x, c2_y, c3_x, c3_y]
with squares in BEHAVIOURS order.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping, Sequence
from typing import Any, Literal

import gymnasium as gym
import numpy as np

BEHAVIOURS: tuple[str, ...] = ("blue", "red", "green", "yellow")
NONE = "none"

# RGB of each square (BEHAVIOURS order), saturated and far apart so a small CNN separates them.
SQUARE_COLOURS = np.array([[40, 90, 230], [220, 40, 40], [40, 170, 60], [235, 195, 30]], dtype=np.uint8)
BACKGROUND_COLOUR = np.array([255, 255, 255], dtype=np.uint8)
AGENT_COLOUR = np.array([0, 0, 0], dtype=np.uint8)
# Palette index 0 = background, 1..4 = squares, 5 = agent (see render_states).
_PALETTE = np.concatenate([BACKGROUND_COLOUR[None], SQUARE_COLOURS, AGENT_COLOUR[None]], axis=0)

STATE_DIM = 12
ACTION_DIM = 2


@dataclasses.dataclass(frozen=True)
class TouchCubesConfig:
    """Constants of the touch-cubes environment.

    Args:
        image_size: side of the square RGB observation in pixels (16-256; 64-96 intended).
            At 64 px one pixel is 0.031 units: the agent disc covers ~5 px, a square 5x5 px.
        max_steps: control steps per episode before it ends with label "none".
        min_separation: minimum distance between any two of the 5 spawn points (agent + 4 squares).
            0.5 keeps squares apart so that a path to one rarely grazes another.
        spawn_extent: spawn points are uniform in [-spawn_extent, spawn_extent]^2.
        agent_radius: radius of the agent disc (physics and touch detection).
        agent_draw_radius: radius the disc is drawn with. A bit larger than agent_radius because at
            64 px a 0.04 disc is only 2-4 pixels; 0.06 gives ~11 px, easier for an image encoder.
            The drawn disc overlaps the square slightly at a touch, a visible contact cue.
        square_half_size: half the side of each square.
        control_dt: seconds per control step (one action).
        substeps: physics substeps per control step; touches are detected at every substep so a
            fast agent cannot pass through a square's corner between control steps.
        kp: PD stiffness (1/s^2). acc = kp (target - pos) - kd vel.
        kd: PD damping (1/s). kd = 2 sqrt(kp) is critical damping: no overshoot, and the steady lag
            behind a target moving at speed v is kd/kp * v (0.025 units for the expert's 0.5 units/s).
        max_accel: acceleration norm clip (units/s^2), so a far target is approached smoothly.
        max_speed: speed norm clip (units/s); 1.0 = 0.1 units (two expert waypoints) per control step.
    """

    image_size: int = 64
    max_steps: int = 80
    min_separation: float = 0.5
    spawn_extent: float = 0.8
    agent_radius: float = 0.04
    agent_draw_radius: float = 0.06
    square_half_size: float = 0.08
    control_dt: float = 0.1
    substeps: int = 8
    kp: float = 1600.0
    kd: float = 80.0
    max_accel: float = 40.0
    max_speed: float = 1.0

    def __post_init__(self):
        if not isinstance(self.image_size, int) or not 16 <= self.image_size <= 256:
            raise ValueError(f"image_size must be an int in [16, 256] (64-96 intended), got {self.image_size!r}")
        if not isinstance(self.max_steps, int) or self.max_steps < 1:
            raise ValueError(f"max_steps must be an int >= 1, got {self.max_steps!r}")
        if not isinstance(self.substeps, int) or self.substeps < 1:
            raise ValueError(f"substeps must be an int >= 1, got {self.substeps!r}")
        if not 0 < self.spawn_extent < 1:
            raise ValueError(f"spawn_extent must be in (0, 1) so spawns lie inside the arena, got {self.spawn_extent}")
        # Five points at pairwise distance d fit in a square of side s only for d well below s;
        # past ~0.45 s the rejection sampler would practically never finish.
        if not 0 <= self.min_separation <= 0.45 * 2 * self.spawn_extent:
            raise ValueError(
                f"min_separation {self.min_separation} cannot be met by 5 points in "
                f"[-{self.spawn_extent}, {self.spawn_extent}]^2; use <= {0.45 * 2 * self.spawn_extent:.2f}"
            )
        positive = ("agent_radius", "agent_draw_radius", "square_half_size", "control_dt", "kp", "kd")
        for name in positive + ("max_accel", "max_speed"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        dt = self.control_dt / self.substeps
        # Semi-implicit Euler on the PD system is stable for kp dt^2 + 2 kd dt < 4.
        if self.kp * dt**2 + 2 * self.kd * dt >= 4:
            raise ValueError(
                f"PD integration unstable: kp*dt^2 + 2*kd*dt = {self.kp * dt**2 + 2 * self.kd * dt:.2f} >= 4 "
                f"(dt = control_dt/substeps = {dt}); raise substeps or lower the gains"
            )

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "TouchCubesConfig":
        """Inverse of to_dict. Also accepts a demo file's ``env_config`` (it adds a "collection" entry
        describing how the demos were made), so ``from_dict(EpisodeReader(path).env_config)`` rebuilds the env."""
        d = {k: v for k, v in d.items() if k != "collection"}
        unknown = set(d) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"unknown TouchCubesConfig fields {sorted(unknown)}")
        return cls(**d)


# --------------------------------------------------------------------------------------------
# Geometry, actions, rendering
# --------------------------------------------------------------------------------------------


def box_distance(points: np.ndarray, centres: np.ndarray, half_size: float) -> np.ndarray:
    """Euclidean distance from points (B, 2) to axis-aligned squares centred at (B, K, 2) -> (B, K).

    Zero inside a square. A disc of radius r touches a square iff box_distance <= r.
    """
    outside = np.maximum(np.abs(points[:, None, :] - centres) - half_size, 0.0)  # (B, K, 2)
    return np.sqrt((outside**2).sum(-1))


def _check_pos_like(rel: np.ndarray, pos: np.ndarray) -> np.ndarray:
    if rel.shape[-1:] != (2,) or pos.shape[-1:] != (2,):
        raise ValueError(f"actions and positions must end in an xy axis of size 2, got {rel.shape} and {pos.shape}")
    if pos.ndim == rel.ndim - 1:  # (B, 2) positions for (B, horizon, 2) chunks
        pos = pos[..., None, :]
    if pos.ndim != rel.ndim or not all(p in (1, r) for p, r in zip(pos.shape, rel.shape)):
        raise ValueError(f"positions {pos.shape} do not broadcast against actions {rel.shape}")
    return pos


def relative_to_absolute(rel: np.ndarray, pos: np.ndarray, scale: float = 0.85) -> np.ndarray:
    """Absolute targets from agent-relative ones: target = pos + scale * rel.

    ``pos`` is the agent position at chunk start, (..., 2) for (..., 2) actions or (B, 2) for
    (B, horizon, 2) chunks. ``scale`` maps the relative range [-1, 1] to displacements of up to
    0.85 units, enough for a 16-step chunk at the expert's 0.05 units/step with room to spare.
    """
    rel = np.asarray(rel, dtype=np.float32)
    pos = _check_pos_like(rel, np.asarray(pos, dtype=np.float32))
    return (pos + np.float32(scale) * rel).astype(np.float32)


def absolute_to_relative(target: np.ndarray, pos: np.ndarray, scale: float = 0.85) -> np.ndarray:
    """Inverse of relative_to_absolute: rel = (target - pos) / scale."""
    target = np.asarray(target, dtype=np.float32)
    pos = _check_pos_like(target, np.asarray(pos, dtype=np.float32))
    return ((target - pos) / np.float32(scale)).astype(np.float32)


def render_states(states: np.ndarray, config: TouchCubesConfig | None = None) -> np.ndarray:
    """Rasterise states (B, 12) (or one state (12,)) to uint8 images (B, S, S, 3) (or (S, S, 3)).

    Works for any state, e.g. a hand-made "agent touching red" state for a goal image. Pixel
    (row i, col j) samples the point x = -1 + (j + 0.5) 2/S, y = 1 - (i + 0.5) 2/S (row 0 on top).
    Squares and the disc are separable tests, so each object costs two (B, S) tests and one
    (B, S, S) outer AND; colours come from one palette gather.
    """
    cfg = config or TouchCubesConfig()
    states = np.asarray(states, dtype=np.float32)
    single = states.ndim == 1
    if states.shape[-1] != STATE_DIM or states.ndim not in (1, 2):
        raise ValueError(f"states must have shape (12,) or (B, 12) (see module docstring), got {states.shape}")
    states = states[None] if single else states
    S = cfg.image_size
    coords = (np.arange(S, dtype=np.float32) + 0.5) * (2.0 / S) - 1.0  # (S,) pixel-centre x of each column
    xs, ys = coords, -coords  # row i has y = -coords[i]
    pos = states[:, 0:2]
    centres = states[:, 4:12].reshape(-1, 4, 2)
    h = np.float32(cfg.square_half_size)

    index = np.zeros((states.shape[0], S, S), dtype=np.uint8)  # (B, S, S) palette index
    for k in range(4):
        in_cols = np.abs(xs[None, :] - centres[:, k, 0:1]) <= h  # (B, S)
        in_rows = np.abs(ys[None, :] - centres[:, k, 1:2]) <= h  # (B, S)
        mask = in_rows[:, :, None] & in_cols[:, None, :]  # (B, S, S)
        index[mask] = k + 1
    dx2 = (xs[None, :] - pos[:, 0:1]) ** 2  # (B, S)
    dy2 = (ys[None, :] - pos[:, 1:2]) ** 2  # (B, S)
    disc = dy2[:, :, None] + dx2[:, None, :] <= np.float32(cfg.agent_draw_radius) ** 2  # (B, S, S)
    index[disc] = 5  # agent drawn last, on top
    images = np.take(_PALETTE, index, axis=0)  # (B, S, S, 3); take is ~4x faster than _PALETTE[index]
    return images[0] if single else images


def render_state(state: np.ndarray, config: TouchCubesConfig | None = None) -> np.ndarray:
    """One state (12,) -> image (S, S, 3) uint8. See render_states."""
    state = np.asarray(state)
    if state.shape != (STATE_DIM,):
        raise ValueError(f"state must have shape (12,), got {state.shape}; use render_states for batches")
    return render_states(state, config)


def sample_scenes(seeds: Sequence[int], config: TouchCubesConfig) -> tuple[np.ndarray, np.ndarray]:
    """Agent starts (B, 2) and square centres (B, 4, 2), one seeded scene per seed.

    Rejection sampling of all 5 points jointly (uniform over valid scenes): candidate scenes are
    drawn 64 at a time from ``np.random.default_rng(seed)`` and the first valid one is kept, so a
    scene depends only on its seed and the config.
    """
    starts = np.empty((len(seeds), 2), dtype=np.float64)
    centres = np.empty((len(seeds), 4, 2), dtype=np.float64)
    iu = np.triu_indices(5, k=1)
    for b, seed in enumerate(seeds):
        rng = np.random.default_rng(int(seed))
        for _ in range(10_000):
            pts = rng.uniform(-config.spawn_extent, config.spawn_extent, size=(64, 5, 2))
            dist = np.linalg.norm(pts[:, :, None, :] - pts[:, None, :, :], axis=-1)[:, iu[0], iu[1]]  # (64, 10)
            ok = np.flatnonzero((dist >= config.min_separation).all(axis=1))
            if ok.size:
                starts[b], centres[b] = pts[ok[0], 0], pts[ok[0], 1:]
                break
        else:
            raise RuntimeError(f"no scene with min_separation {config.min_separation} found for seed {seed}")
    return starts, centres


def _clip_norm(v: np.ndarray, max_norm: float) -> np.ndarray:
    norm = np.sqrt((v**2).sum(-1, keepdims=True))
    return v * np.minimum(1.0, max_norm / np.maximum(norm, 1e-12))


# --------------------------------------------------------------------------------------------
# Vectorised environment
# --------------------------------------------------------------------------------------------


class TouchCubesVecEnv:
    """``num_envs`` touch-cubes envs stepped together (the VecEnv protocol of docs/interfaces.md).

    Physics, detection and rendering are numpy over the env axis; the only python loop is over the
    ``substeps`` of one control step.

    Attributes:
        num_envs, max_steps, behaviours: as the protocol says.
        done: (num_envs,) bool, episode finished.
        left_arena: (num_envs,) bool, finished by leaving the arena.
        labels: per env the episode's label once done ("none" for timeout / leaving), None while running.
        elapsed_steps: (num_envs,) int, control steps taken.
    """

    def __init__(self, num_envs: int, config: TouchCubesConfig | None = None):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {num_envs!r}")
        self.config = config or TouchCubesConfig()
        self.num_envs = int(num_envs)
        self.max_steps = self.config.max_steps
        self.behaviours = BEHAVIOURS
        self._pos: np.ndarray | None = None

    # -- state ----------------------------------------------------------------------------------

    @property
    def states(self) -> np.ndarray:
        """(num_envs, 12) float32 privileged state (layout in the module docstring)."""
        self._require_reset()
        return np.concatenate([self._pos, self._vel, self._centres.reshape(self.num_envs, 8)], axis=1).astype(
            np.float32
        )

    def _require_reset(self) -> None:
        if self._pos is None:
            raise RuntimeError("call reset(seeds) or reset_to_states(states) before stepping or observing")

    def reset(self, seeds: Sequence[int]) -> dict[str, np.ndarray]:
        """New scenes, one per seed (deterministic in the seed). Returns the first observations."""
        seeds = list(seeds)
        if len(seeds) != self.num_envs:
            raise ValueError(f"reset needs one seed per env: got {len(seeds)} seeds for {self.num_envs} envs")
        starts, centres = sample_scenes(seeds, self.config)
        states = np.concatenate([starts, np.zeros_like(starts), centres.reshape(-1, 8)], axis=1)
        return self.reset_to_states(states)

    def reset_to_states(self, states: np.ndarray) -> dict[str, np.ndarray]:
        """Start episodes from given states (num_envs, 12), e.g. an agent placed next to a square."""
        states = np.asarray(states, dtype=np.float64)
        if states.shape != (self.num_envs, STATE_DIM) or not np.all(np.isfinite(states)):
            raise ValueError(f"states must be finite with shape ({self.num_envs}, {STATE_DIM}), got {states.shape}")
        self._pos = states[:, 0:2].copy()
        self._vel = states[:, 2:4].copy()
        self._centres = states[:, 4:12].reshape(self.num_envs, 4, 2).copy()
        self.done = np.zeros(self.num_envs, dtype=bool)
        self.left_arena = np.zeros(self.num_envs, dtype=bool)
        self.elapsed_steps = np.zeros(self.num_envs, dtype=np.int64)
        self.labels: list[str | None] = [None] * self.num_envs
        return self.observe()

    def observe(self) -> dict[str, np.ndarray]:
        """Observation batch of the current states."""
        states = self.states
        return {"image": render_states(states, self.config), "agent_pos": states[:, 0:2].copy(), "state": states}

    def render(self) -> np.ndarray:
        """(num_envs, S, S, 3) uint8 images of the current states."""
        return render_states(self.states, self.config)

    # -- dynamics -------------------------------------------------------------------------------

    def _check_actions(self, actions: Any) -> np.ndarray:
        actions = np.asarray(actions)
        expected = (self.num_envs, ACTION_DIM)
        if actions.shape != expected:
            raise ValueError(
                f"actions must have shape {expected} (num_envs, xy target in [-1, 1]), got {actions.shape}"
            )
        if not np.issubdtype(actions.dtype, np.number):
            raise ValueError(f"actions must be numeric with shape {expected}, got dtype {actions.dtype}")
        actions = actions.astype(np.float64)
        bad = ~np.isfinite(actions).all(axis=1) & ~self.done  # finished envs may send anything
        if bad.any():
            raise ValueError(
                f"actions for envs {np.flatnonzero(bad).tolist()} contain NaN/inf; expected finite {expected}"
            )
        return actions

    def step(self, actions: np.ndarray) -> tuple[dict[str, np.ndarray], np.ndarray, list[str | None]]:
        """Apply one target per env for one control step.

        Returns obs batch, done (num_envs,) bool, and the behaviour first detected at this step per
        env (None if none). Finished envs ignore their actions and return done=True, None.
        """
        self._require_reset()
        targets = self._check_actions(actions)
        # Targets outside the arena are clipped to its edge (the action space is [-1, 1]^2).
        targets = np.clip(np.nan_to_num(targets), -1.0, 1.0)
        cfg = self.config
        dt = cfg.control_dt / cfg.substeps
        active = ~self.done
        touched = np.full(self.num_envs, -1, dtype=np.int64)
        left_arena = np.zeros(self.num_envs, dtype=bool)
        for _ in range(cfg.substeps):
            live = active & (touched < 0) & ~left_arena  # (B,)
            if not live.any():
                break
            # PD law (Push-T): acc = kp (target - pos) - kd vel, norm-clipped; semi-implicit Euler.
            acc = _clip_norm(cfg.kp * (targets - self._pos) - cfg.kd * self._vel, cfg.max_accel)
            vel = _clip_norm(self._vel + acc * dt, cfg.max_speed)
            pos = self._pos + vel * dt
            self._vel = np.where(live[:, None], vel, self._vel)
            self._pos = np.where(live[:, None], pos, self._pos)
            # First touch: disc overlaps a square (box distance <= radius); nearest square wins a tie.
            dist = box_distance(self._pos, self._centres, cfg.square_half_size)  # (B, 4)
            hit = live[:, None] & (dist <= cfg.agent_radius)
            any_hit = hit.any(axis=1)
            touched = np.where(any_hit, np.argmin(np.where(hit, dist, np.inf), axis=1), touched)
            left_arena |= live & ~any_hit & (np.abs(self._pos) > 1.0).any(axis=1)

        self.elapsed_steps[active] += 1
        timeout = active & (self.elapsed_steps >= self.max_steps)
        finished = active & ((touched >= 0) | left_arena | timeout)
        behaviour: list[str | None] = [None] * self.num_envs
        for b in np.flatnonzero(finished):
            if touched[b] >= 0:
                behaviour[b] = BEHAVIOURS[touched[b]]
            self.labels[b] = behaviour[b] or NONE
        self.done = self.done | finished
        self.left_arena = self.left_arena | left_arena
        return self.observe(), self.done.copy(), behaviour


# --------------------------------------------------------------------------------------------
# gymnasium view
# --------------------------------------------------------------------------------------------


class TouchCubesEnv(gym.Env):
    """Single touch-cubes env with the gymnasium API (a one-env TouchCubesVecEnv underneath).

    ``step`` returns reward 0 (the env is a behaviour generator, not a task), ``terminated`` on a
    touch or on leaving the arena, ``truncated`` at max_steps, and ``info`` with
    ``behaviour`` (colour touched at this step or None) and ``label`` (episode label so far:
    "none" until a touch). ``reset(options={"state": (12,) array})`` starts from a given state.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, config: TouchCubesConfig | None = None, render_mode: str | None = None):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.config = config or TouchCubesConfig()
        self.render_mode = render_mode
        self._vec = TouchCubesVecEnv(1, self.config)
        S = self.config.image_size
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(ACTION_DIM,), dtype=np.float32)
        self.observation_space = gym.spaces.Dict(
            {
                "image": gym.spaces.Box(0, 255, shape=(S, S, 3), dtype=np.uint8),
                "agent_pos": gym.spaces.Box(-2.0, 2.0, shape=(2,), dtype=np.float32),
                "state": gym.spaces.Box(-np.inf, np.inf, shape=(STATE_DIM,), dtype=np.float32),
            }
        )

    @staticmethod
    def _unbatch(obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {k: v[0] for k, v in obs.items()}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options and "state" in options:
            obs = self._vec.reset_to_states(np.asarray(options["state"])[None])
        else:
            # Same seed -> same scene as TouchCubesVecEnv.reset([seed]).
            scene_seed = seed if seed is not None else int(self.np_random.integers(2**63 - 1))
            obs = self._vec.reset([scene_seed])
        return self._unbatch(obs), {"label": NONE}

    def step(self, action):
        action = np.asarray(action)
        if action.shape != (ACTION_DIM,):
            raise ValueError(f"action must have shape ({ACTION_DIM},) (xy target in [-1, 1]), got {action.shape}")
        was_done = bool(self._vec.done[0])
        obs, _, behaviour = self._vec.step(action[None])
        # terminated: the episode reached an end state (touch, left the arena); truncated: time limit.
        terminated = bool(self._vec.done[0]) and (self._vec.labels[0] != NONE or bool(self._vec.left_arena[0]))
        truncated = bool(self._vec.done[0]) and not terminated
        if was_done:
            terminated, truncated = True, False
        info = {"behaviour": behaviour[0], "label": self._vec.labels[0] or NONE}
        return self._unbatch(obs), 0.0, terminated, truncated, info

    def render(self):
        if self.render_mode == "rgb_array":
            return self._vec.render()[0]
        return None


# --------------------------------------------------------------------------------------------
# Scripted expert
# --------------------------------------------------------------------------------------------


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
