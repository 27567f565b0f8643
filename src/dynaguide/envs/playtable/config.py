"""Configuration of the play-table benchmark (a CALVIN-like MuJoCo desk built from primitives)."""

from __future__ import annotations

import dataclasses

# Every behaviour the detector can emit, in a fixed order (the label "none" is not one of them).
BEHAVIOURS: tuple[str, ...] = (
    "button_on",
    "button_off",
    "switch_on",
    "switch_off",
    "drawer_open",
    "drawer_close",
    "door_left",
    "door_right",
    "lift_red",
    "lift_blue",
    "lift_pink",
)
ARTICULATED_BEHAVIOURS: tuple[str, ...] = BEHAVIOURS[:8]
BLOCK_COLOURS: tuple[str, ...] = ("red", "blue", "pink")
NONE = "none"
INVALID = "invalid"  # label of a rollout that entered a broken state (env.valid False); never a success
# The key under which collections and pipeline.json record the behaviour share was "underrepresent" before a
# share could exceed 100 % (the same meaning); files written then still carry it.
BEHAVIOUR_SHARE_KEY = "behaviour_share"
BEHAVIOUR_SHARE_OLD_KEY = "underrepresent"


@dataclasses.dataclass
class PlayTableConfig:
    """Everything that shapes one play-table environment.

    Geometry (metres, table surface at z = 0, x to the right, y away from the camera) is fixed in
    ``scene.py``; the fields here are the knobs an experiment may turn.
    """

    image_size: int = 96
    """Side of the square static-camera RGB observation ``obs["image"]`` (64-128 px)."""
    render: bool = True
    """Put ``obs["image"]`` in every observation. Off for fast scripted tests and state-only work."""
    wrist_camera: bool = False
    """Also render a gripper-mounted camera into ``obs["wrist_image"]`` (same size as ``image``)."""
    control_hz: float = 20.0
    """Control frequency; each env step runs ``round(1 / (control_hz * physics_timestep))`` substeps."""
    physics_timestep: float = 0.002
    """MuJoCo integrator step in seconds."""
    action_scale: float = 0.02
    """Metres the gripper target moves per env step for an action component of 1."""
    max_steps: int = 200
    """Horizon of one rollout in env steps (VecEnv ``max_steps``)."""
    stop_at_first_behaviour: bool = True
    """Evaluation protocol: a rollout is done at its first detected behaviour (or at the horizon)."""
    lift_height: float = 0.04
    """A block counts as lifted when its bottom is this far above the table while a finger touches it."""
    start_x: tuple[float, float] = (-0.12, 0.12)
    """Range of the gripper's start position (tool centre point), uniform per axis."""
    start_y: tuple[float, float] = (-0.22, -0.05)
    start_z: tuple[float, float] = (0.16, 0.24)

    def __post_init__(self) -> None:
        if not 64 <= int(self.image_size) <= 128:
            raise ValueError(f"image_size must be in [64, 128] pixels, got {self.image_size}")
        if self.control_hz <= 0 or self.physics_timestep <= 0:
            raise ValueError("control_hz and physics_timestep must be positive")
        if self.substeps < 1:
            raise ValueError(
                f"control_hz={self.control_hz} is faster than the physics (timestep {self.physics_timestep}); "
                "lower control_hz or physics_timestep"
            )
        if not 0 < self.action_scale <= 0.05:
            raise ValueError(f"action_scale must be in (0, 0.05] metres per step, got {self.action_scale}")
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps}")
        for name in ("start_x", "start_y", "start_z"):
            lo, hi = getattr(self, name)
            if lo > hi:
                raise ValueError(f"{name} must be (low, high) with low <= high, got {(lo, hi)}")
            setattr(self, name, (float(lo), float(hi)))

    @property
    def substeps(self) -> int:
        return int(round(1.0 / (self.control_hz * self.physics_timestep)))
