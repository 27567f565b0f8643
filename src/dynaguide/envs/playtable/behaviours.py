"""State detectors of the play-table behaviours.

Everything is computed from the privileged scene-state vector ``obs["state"]`` (layout below), so
the same detector labels live rollouts, stored episodes and continuous play streams.

Rules (CALVIN's, made crisp):
- An articulated part's behaviour happens when its value crosses the midpoint of its range, from
  the other side, between two consecutive states: light 0 -> 1 is ``button_on`` (the light only
  flips when the button is pressed), switch rising through 0.04 is ``switch_on``, and so on.
- ``lift_<colour>`` happens when the block becomes "lifted": its bottom is more than
  ``lift_height`` above the table while a finger touches it (both in the same state).
"""

from __future__ import annotations

import numpy as np

from .config import BEHAVIOURS, BLOCK_COLOURS
from .scene import BLOCK_HALF, DOOR_RANGE, DRAWER_RANGE, SWITCH_RANGE

# Layout of the scene-state vector obs["state"] (float32).
STATE_FIELDS: tuple[tuple[str, int], ...] = (
    ("tcp", 3),  # gripper tool-centre point xyz
    ("opening", 1),  # gap between the finger inner faces, metres
    ("button", 1),  # button depression, metres (0 = up)
    ("light", 1),  # green light, 0 or 1
    ("switch", 1),  # slider position, 0..0.08
    ("bulb", 1),  # light bulb, 0 or 1 (on iff switch past its midpoint)
    ("drawer", 1),  # 0 closed .. 0.15 open
    ("door", 1),  # 0 left .. 0.2 right
    ("block_red", 3),  # block centre xyz
    ("block_blue", 3),
    ("block_pink", 3),
    ("touch", 3),  # 1 if a finger touches the red / blue / pink block
)
STATE_SLICES: dict[str, slice] = {}
_offset = 0
for _name, _width in STATE_FIELDS:
    STATE_SLICES[_name] = slice(_offset, _offset + _width)
    _offset += _width
STATE_DIM = _offset

# Which state value each articulated behaviour watches, its midpoint, and the crossing direction.
PART_OF_BEHAVIOUR: dict[str, tuple[str, float, int]] = {
    "button_on": ("light", 0.5, +1),
    "button_off": ("light", 0.5, -1),
    "switch_on": ("switch", SWITCH_RANGE / 2, +1),
    "switch_off": ("switch", SWITCH_RANGE / 2, -1),
    "drawer_open": ("drawer", DRAWER_RANGE / 2, +1),
    "drawer_close": ("drawer", DRAWER_RANGE / 2, -1),
    "door_right": ("door", DOOR_RANGE / 2, +1),
    "door_left": ("door", DOOR_RANGE / 2, -1),
}


def field(state: np.ndarray, name: str) -> np.ndarray:
    """``state[..., slice of name]`` (a scalar field keeps its trailing axis of 1)."""
    return np.asarray(state)[..., STATE_SLICES[name]]


def blocks_lifted(state: np.ndarray, lift_height: float = 0.04) -> np.ndarray:
    """(..., 3) bool: block bottom above ``lift_height`` while a finger touches it."""
    state = np.asarray(state)
    heights = np.stack([field(state, f"block_{c}")[..., 2] - BLOCK_HALF for c in BLOCK_COLOURS], axis=-1)
    return (heights > lift_height) & (field(state, "touch") > 0.5)


def detect_behaviours(prev_state: np.ndarray, state: np.ndarray, lift_height: float = 0.04) -> list[str]:
    """Every behaviour that happened between two consecutive scene states, in ``BEHAVIOURS`` order."""
    prev_state, state = np.asarray(prev_state), np.asarray(state)
    if prev_state.shape != (STATE_DIM,) or state.shape != (STATE_DIM,):
        raise ValueError(
            f"scene states must have shape ({STATE_DIM},) (obs['state'] of one env), "
            f"got {prev_state.shape} and {state.shape}"
        )
    happened = set()
    for behaviour, (part, midpoint, direction) in PART_OF_BEHAVIOUR.items():
        before = float(field(prev_state, part)[0]) - midpoint
        after = float(field(state, part)[0]) - midpoint
        # Crossing "from the other side": strictly below (above) before, at/above (below) after.
        if direction > 0 and before < 0 <= after or direction < 0 and before > 0 >= after:
            happened.add(behaviour)
    lifted_before = blocks_lifted(prev_state, lift_height)
    lifted_now = blocks_lifted(state, lift_height)
    for i, colour in enumerate(BLOCK_COLOURS):
        if lifted_now[i] and not lifted_before[i]:
            happened.add(f"lift_{colour}")
    return [b for b in BEHAVIOURS if b in happened]


def detect_behaviour(prev_state: np.ndarray, state: np.ndarray, lift_height: float = 0.04) -> str | None:
    """The first behaviour (in ``BEHAVIOURS`` order) between two states, or None."""
    found = detect_behaviours(prev_state, state, lift_height)
    return found[0] if found else None


def behaviour_events(states: np.ndarray, lift_height: float = 0.04) -> list[tuple[int, str]]:
    """(t, behaviour) for every behaviour detected between states[t-1] and states[t] of a stream."""
    states = np.asarray(states)
    if states.ndim != 2 or states.shape[1] != STATE_DIM:
        raise ValueError(f"states must have shape (T, {STATE_DIM}) (a stream of obs['state']), got {states.shape}")
    events = []
    for t in range(1, len(states)):
        for behaviour in detect_behaviours(states[t - 1], states[t], lift_height):
            events.append((t, behaviour))
    return events
