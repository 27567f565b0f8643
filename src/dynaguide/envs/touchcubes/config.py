"""Touch-cubes constants and TouchCubesConfig (every constant of the env, documented)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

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
