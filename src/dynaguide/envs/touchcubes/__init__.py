"""Touch-cubes: a 2-D toy with four coloured squares; the behaviour is which square is touched first.

The arena is [-1, 1]^2 (x right, y up). A disc agent is driven by absolute position targets
through a PD controller (as in Push-T); four axis-aligned squares (blue, red, green, yellow) sit
at random places. An episode ends at the first touch (label = that colour), when the agent's
centre leaves the arena (label "none") or after ``max_steps`` control steps (label "none").

Contents (one file each):
    config.py    TouchCubesConfig: every constant of the env, documented
    geometry.py  render_states (vectorised rasteriser, also for goal images), agent-relative <-> absolute targets
    vec_env.py   TouchCubesVecEnv: many envs stepped together with numpy (the VecEnv protocol)
    env.py       TouchCubesEnv: a gymnasium.Env view of a one-env batch
    experts.py   ScriptedReacher (constant-speed Bezier paths to a chosen square), collect_demos
    commands.py  `dynaguide touchcubes-collect` and friends

Privileged state layout (``obs["state"]``, float32, 12 numbers):
    [agent_x, agent_y, vel_x, vel_y, c0_x, c0_y, c1_x, c1_y, c2_x, c2_y, c3_x, c3_y]
with squares in BEHAVIOURS order.
"""

from .config import (
    BEHAVIOURS,
    NONE,
    SQUARE_COLOURS,
    BACKGROUND_COLOUR,
    AGENT_COLOUR,
    STATE_DIM,
    ACTION_DIM,
    TouchCubesConfig,
)
from .geometry import (
    box_distance,
    relative_to_absolute,
    absolute_to_relative,
    render_states,
    render_state,
    sample_scenes,
)
from .vec_env import TouchCubesVecEnv
from .env import TouchCubesEnv
from .experts import (
    resample_arc_length,
    ScriptedReacherConfig,
    ScriptedReacher,
    ExpertDemo,
    parse_proportions,
    demo_targets,
    collect_demos,
)

__all__ = [
    "BEHAVIOURS",
    "NONE",
    "SQUARE_COLOURS",
    "BACKGROUND_COLOUR",
    "AGENT_COLOUR",
    "STATE_DIM",
    "ACTION_DIM",
    "TouchCubesConfig",
    "box_distance",
    "relative_to_absolute",
    "absolute_to_relative",
    "render_states",
    "render_state",
    "sample_scenes",
    "TouchCubesVecEnv",
    "TouchCubesEnv",
    "resample_arc_length",
    "ScriptedReacherConfig",
    "ScriptedReacher",
    "ExpertDemo",
    "parse_proportions",
    "demo_targets",
    "collect_demos",
]
