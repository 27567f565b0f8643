"""Environments (no torch): the touch-cubes 2-D toy. Commands live in ``touchcubes.commands``."""

from dynaguide.envs.touchcubes import (
    BEHAVIOURS,
    ExpertDemo,
    ScriptedReacher,
    ScriptedReacherConfig,
    TouchCubesConfig,
    TouchCubesEnv,
    TouchCubesVecEnv,
    absolute_to_relative,
    collect_demos,
    relative_to_absolute,
    render_state,
    render_states,
)

__all__ = [
    "BEHAVIOURS",
    "ExpertDemo",
    "ScriptedReacher",
    "ScriptedReacherConfig",
    "TouchCubesConfig",
    "TouchCubesEnv",
    "TouchCubesVecEnv",
    "absolute_to_relative",
    "collect_demos",
    "relative_to_absolute",
    "render_state",
    "render_states",
]
