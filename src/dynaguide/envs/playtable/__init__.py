"""Play table: a CALVIN-like MuJoCo desk (button + light, switch + bulb, drawer, sliding door,
red/blue/pink blocks) with eleven detected behaviours, scripted experts and play data.

Importing this package never imports torch. Rendering is headless: ``dynaguide/__init__.py`` sets
``MUJOCO_GL=egl`` (unless already set) before anything imports mujoco.
"""

from .behaviours import STATE_DIM, STATE_FIELDS, behaviour_events, detect_behaviour, detect_behaviours
from .collect import behaviour_schedule, collect_episodes, collect_streams, parse_behaviour_share
from .config import ARTICULATED_BEHAVIOURS, BEHAVIOURS, BLOCK_COLOURS, NONE, PlayTableConfig
from .env import ACTION_DIM, PlayTableEnv
from .experts import ExpertConfig, ScriptedExpert, run_expert
from .streams import Segment, SegmenterConfig, run_stream, segment_stream
from .vec_env import PlayTableVecEnv

__all__ = [
    "ACTION_DIM",
    "ARTICULATED_BEHAVIOURS",
    "BEHAVIOURS",
    "BLOCK_COLOURS",
    "NONE",
    "STATE_DIM",
    "STATE_FIELDS",
    "ExpertConfig",
    "PlayTableConfig",
    "PlayTableEnv",
    "PlayTableVecEnv",
    "ScriptedExpert",
    "Segment",
    "SegmenterConfig",
    "behaviour_events",
    "behaviour_schedule",
    "collect_episodes",
    "collect_streams",
    "detect_behaviour",
    "detect_behaviours",
    "parse_behaviour_share",
    "run_expert",
    "run_stream",
    "segment_stream",
]
