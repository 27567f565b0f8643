"""Gymnasium ids of the dynaguide environments, registered when ``dynaguide`` is imported.

    gymnasium.make("dynaguide/PlayTable-v0", config=PlayTableConfig(...), render_mode="rgb_array")
    gymnasium.make("dynaguide/TouchCubes-v0", config=TouchCubesConfig(...))

Entry points are strings, so registering imports neither MuJoCo nor the env modules. Both envs end
their rollouts themselves (terminated at the first behaviour, truncated at ``config.max_steps``),
so no TimeLimit wrapper is added.
"""

from __future__ import annotations

import gymnasium

ENV_IDS = {
    "dynaguide/PlayTable-v0": "dynaguide.envs.playtable.env:PlayTableEnv",
    "dynaguide/TouchCubes-v0": "dynaguide.envs.touchcubes:TouchCubesEnv",
}


def register_envs() -> None:
    """Register every id once (importing twice must not warn about overriding)."""
    for env_id, entry_point in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry_point)
