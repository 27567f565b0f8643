"""Where each behaviour is done: the point a position-guidance baseline (ITPS) steers the gripper to.

    drawer_* / door_* / switch_*   the part's handle (drawer handle, door handle, switch knob) at the
                                   part's current position (it moves with the part)
    button_*                       the button's top centre
    lift_<colour>                  the block's centre

Computed from the privileged scene state ``obs["state"]`` (part positions, block centres) with the
scene's own kinematics, so the point is exactly the env's ``handle_position`` for that state.
"""

from __future__ import annotations

import mujoco
import numpy as np

from . import scene
from .behaviours import PART_OF_BEHAVIOUR, STATE_DIM, field
from .config import BEHAVIOURS, PlayTableConfig

_HANDLES = {"drawer": "drawer_handle", "door": "door_handle", "switch": "switch_knob"}


class InteractionPoints:
    """``points(states, behaviour) -> (B, 3)`` world xyz, for states ``(B, STATE_DIM)``."""

    def __init__(self, config: PlayTableConfig | None = None) -> None:
        from .env import build_model

        self.model = build_model(config or PlayTableConfig())
        self.data = mujoco.MjData(self.model)
        self.qadr = {part: int(self.model.joint(part).qposadr[0]) for part in _HANDLES}
        self.geom = {part: self.model.geom(name).id for part, name in _HANDLES.items()}

    def __call__(self, states: np.ndarray, behaviour: str) -> np.ndarray:
        states = np.asarray(states, dtype=np.float64)
        if states.ndim != 2 or states.shape[1] != STATE_DIM:
            raise ValueError(
                f"states must be (B, {STATE_DIM}) scene states (obs['state'] of the latest frame), got {states.shape}."
            )
        if behaviour not in BEHAVIOURS:
            raise ValueError(f"unknown behaviour {behaviour!r}; expected one of {BEHAVIOURS}.")
        if behaviour.startswith("lift_"):
            return field(states, "block_" + behaviour.split("_", 1)[1]).astype(np.float32)
        part = PART_OF_BEHAVIOUR[behaviour][0]
        if part == "light":  # the button toggles the light: press its top
            out = np.empty((len(states), 3), np.float32)
            out[:, :2] = scene.BUTTON_XY
            out[:, 2] = scene.BUTTON_TOP_Z - field(states, "button")[:, 0]  # the state stores −q of the button joint
            return out
        out = np.empty((len(states), 3), np.float32)
        for i, value in enumerate(field(states, part)[:, 0]):
            self.data.qpos[self.qadr[part]] = value
            mujoco.mj_kinematics(self.model, self.data)
            out[i] = self.data.geom_xpos[self.geom[part]]
        return out
