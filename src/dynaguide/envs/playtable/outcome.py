"""The outcome frame of a behaviour: one convention for episodes, stream segments and goal images.

A behaviour's outcome frame is the first state, at or after its event, in which the outcome has
settled and the hand has let go of it:

- a part (button/light, switch, drawer, door): its value (for the button: the light and the cap's
  depression) has moved less than ``settle_eps`` for ``settle_steps`` consecutive steps, and the
  hand is away from it. "Away" means the TCP is at least ``clear_distance`` from the handle (the
  button's top) with the fingers open (the button is pressed with closed fingers, so for it only
  the distance counts). That is after the release and the retreat.
- a lift: the block is still lifted (held in the air) and has moved less than ``settle_eps`` for
  ``settle_steps`` steps. The hand holds it, because the outcome is "block in the air".

Everything is read from scene states (``obs["state"]``), so the same function cuts a recorded
episode (``experts.run_expert``), a play-stream segment (``streams.segment_stream``) and picks the
demo-final goal image (``goals.demo_final_frames``). Demo-final goals therefore show what an
episode's last frame shows, wherever the demo came from.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from . import scene
from .behaviours import PART_OF_BEHAVIOUR, STATE_DIM, blocks_lifted, field
from .config import BEHAVIOURS, BLOCK_COLOURS


@dataclasses.dataclass(frozen=True)
class OutcomeConfig:
    settle_eps: float = 1e-3
    """The outcome has settled when its value (metres, or light 0/1) moves less than this per step."""
    settle_steps: int = 2
    """... for this many consecutive steps."""
    clear_distance: float = 0.04
    """For parts: the TCP is at least this far from the handle (metres) ..."""
    open_gap: float = 0.06
    """... with the finger gap at least this wide (metres; fully open is 0.092)."""
    lift_height: float = 0.04


def handle_point(state: np.ndarray, part: str) -> np.ndarray:
    """World xyz of ``part``'s handle (the button's top centre) computed from a scene state alone;
    the same points as ``PlayTableEnv.handle_position`` for a resting part."""
    if part in ("button", "light"):
        return np.array([*scene.BUTTON_XY, scene.BUTTON_TOP_Z])
    value = float(field(state, part)[0])
    if part == "drawer":
        return np.array([scene.DRAWER_HANDLE_X, scene.DRAWER_HANDLE_Y0 - value, scene.DRAWER_HANDLE_Z])
    if part == "door":
        return np.array([scene.DOOR_HANDLE_X0 + value, scene.DOOR_HANDLE_Y, scene.DOOR_HANDLE_Z])
    if part == "switch":
        return np.array([scene.SWITCH_X0 + value, scene.SWITCH_Y, scene.SWITCH_Z])
    raise ValueError(f"part must be one of button, light, switch, drawer, door; got {part!r}")


def _watched_values(states: np.ndarray, behaviour: str) -> np.ndarray:
    """(T, k) the values whose settling the outcome of ``behaviour`` waits for."""
    if behaviour.startswith("button_"):
        return np.concatenate([field(states, "light"), field(states, "button")], axis=-1)
    if behaviour in PART_OF_BEHAVIOUR:
        return field(states, PART_OF_BEHAVIOUR[behaviour][0])
    return field(states, f"block_{behaviour.removeprefix('lift_')}")


def is_clear(state: np.ndarray, behaviour: str, config: OutcomeConfig | None = None) -> bool:
    """Whether the hand has let go of ``behaviour``'s object in ``state`` (always True for a lift,
    whose outcome is the block held in the air, as long as the block is still lifted)."""
    cfg = config or OutcomeConfig()
    if behaviour.startswith("lift_"):
        return bool(blocks_lifted(state, cfg.lift_height)[BLOCK_COLOURS.index(behaviour.removeprefix("lift_"))])
    part = PART_OF_BEHAVIOUR[behaviour][0]
    away = np.linalg.norm(field(state, "tcp") - handle_point(state, part)) >= cfg.clear_distance
    released = part == "light" or float(field(state, "opening")[0]) >= cfg.open_gap
    return bool(away and released)


def outcome_step(
    states: np.ndarray,
    t_event: int,
    behaviour: str,
    last: int | None = None,
    config: OutcomeConfig | None = None,
) -> int | None:
    """Index of ``behaviour``'s outcome frame in ``states`` (T, STATE_DIM): the first t in
    [t_event, last] where the outcome has settled and the hand is clear (see the module docstring).
    None when no such state exists up to ``last`` (default: the end of ``states``)."""
    cfg = config or OutcomeConfig()
    states = np.asarray(states, dtype=np.float64)
    if states.ndim != 2 or states.shape[1] != STATE_DIM:
        raise ValueError(f"states must have shape (T, {STATE_DIM}) (a sequence of obs['state']), got {states.shape}")
    if behaviour not in BEHAVIOURS:
        raise ValueError(f"unknown behaviour {behaviour!r}; expected one of {BEHAVIOURS}")
    last = len(states) - 1 if last is None else min(int(last), len(states) - 1)
    values = _watched_values(states, behaviour)
    quiet = 0
    for t in range(max(int(t_event), 0), last + 1):
        moved = np.abs(values[t] - values[t - 1]).max() if t > 0 else np.inf
        quiet = quiet + 1 if moved < cfg.settle_eps else 0
        if quiet >= cfg.settle_steps and is_clear(states[t], behaviour, cfg):
            return t
    return None
