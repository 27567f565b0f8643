"""The play table as a gymnasium env: spaces, check_env, registered ids, vector envs, MUJOCO_GL."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import dynaguide  # noqa: F401  (first: sets MUJOCO_GL before mujoco is imported, registers the ids)

pytest.importorskip("mujoco")

import gymnasium as gym
from gymnasium.utils.env_checker import check_env

from dynaguide.envs.playtable import STATE_DIM, PlayTableConfig, PlayTableEnv


@pytest.mark.parametrize("render", [False, True])
def test_check_env_passes(render):
    env = PlayTableEnv(PlayTableConfig(image_size=64, render=render, max_steps=30), render_mode="rgb_array")
    check_env(env, skip_render_check=False)
    env.close()


def test_spaces_reset_step_and_info():
    env = PlayTableEnv(PlayTableConfig(image_size=64, wrist_camera=True, max_steps=40))
    assert set(env.observation_space.spaces) == {"image", "wrist_image", "agent_pos", "state"}
    assert env.observation_space["state"].shape == (STATE_DIM,)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
    obs, info = env.reset(seed=0, options={"target": "button_on"})
    assert obs in env.observation_space
    assert info == {"behaviour": None, "first_behaviour": "none", "valid": True}
    assert env.part_value("light") == 0.0  # the target is possible
    # Press the button straight down: reward 1 at the target, terminated (not truncated).
    env.set_layout({}, {}, env.handle_position("button") + np.array([0, 0, 0.03]))
    for _ in range(10):
        obs, reward, terminated, truncated, info = env.step(np.array([0, 0, -1, 1], np.float32))
        if terminated:
            break
    assert terminated and not truncated and reward == 1.0
    assert info["behaviour"] == info["first_behaviour"] == "button_on" and info["valid"]
    # A finished rollout ignores further actions.
    _, reward, terminated, _, info = env.step(np.zeros(4, np.float32))
    assert terminated and reward == 0.0 and info["behaviour"] is None
    # Idling to the horizon is a truncation labelled "none".
    env.reset(seed=1)
    for _ in range(40):
        _, reward, terminated, truncated, info = env.step(np.zeros(4, np.float32))
    assert truncated and not terminated and reward == 0.0 and info["first_behaviour"] == "none"
    with pytest.raises(ValueError, match="options may only hold 'target'"):
        env.reset(seed=0, options={"targets": "button_on"})
    with pytest.raises(ValueError, match="render_mode"):
        PlayTableEnv(render_mode="human")
    with pytest.raises(TypeError, match="PlayTableConfig"):
        PlayTableEnv({"image_size": 64})
    env.close()


def test_sim_state_round_trip_is_exact():
    env = PlayTableEnv(PlayTableConfig(render=False))
    env.reset(seed=3)
    for _ in range(4):
        env.step(np.array([0.5, 0.5, -0.5, 0.3]))
    saved = env.get_sim_state()
    after = [env.step(np.array([0.2, -0.4, -0.3, 1.0]))[0]["state"] for _ in range(3)]
    env.reset(seed=4)
    env.set_sim_state(saved)
    np.testing.assert_array_equal(env.get_sim_state(), saved)
    again = [env.step(np.array([0.2, -0.4, -0.3, 1.0]))[0]["state"] for _ in range(3)]
    np.testing.assert_array_equal(np.stack(after), np.stack(again))
    env.close()


def test_registered_ids_make_and_vectorise():
    env = gym.make("dynaguide/PlayTable-v0", config=PlayTableConfig(image_size=64, max_steps=5))
    obs, _ = env.reset(seed=0)
    assert obs["image"].shape == (64, 64, 3)
    env.close()
    vec = gym.vector.SyncVectorEnv(
        [lambda: gym.make("dynaguide/PlayTable-v0", config=PlayTableConfig(render=False, max_steps=5))] * 2
    )
    obs, _ = vec.reset(seed=[0, 1])
    assert obs["state"].shape == (2, STATE_DIM)
    for _ in range(6):  # past the horizon: the vector env autoresets
        obs, reward, terminated, truncated, info = vec.step(np.zeros((2, 4), np.float32))
    assert obs["agent_pos"].shape == (2, 4) and reward.shape == (2,)
    vec.close()
    from dynaguide.envs.touchcubes import TouchCubesConfig

    cubes = gym.vector.SyncVectorEnv(
        [lambda: gym.make("dynaguide/TouchCubes-v0", config=TouchCubesConfig(image_size=32))] * 2
    )
    obs, _ = cubes.reset(seed=[0, 1])
    obs, *_ = cubes.step(np.zeros((2, 2), np.float32))
    assert obs["image"].shape == (2, 32, 32, 3)
    cubes.close()


def _run(code: str, env_gl: str | None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    if env_gl is not None:
        env["MUJOCO_GL"] = env_gl
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)


RENDER = textwrap.dedent("""
    from dynaguide.envs.playtable import PlayTableConfig, PlayTableEnv
    env = PlayTableEnv(PlayTableConfig(image_size=64))
    obs, _ = env.reset(seed=0)
    print(obs["image"].shape, obs["image"].mean() > 0)
""")


def test_rendering_works_whatever_the_import_order():
    # dynaguide first, MUJOCO_GL unset: the package sets egl before mujoco is imported.
    ok = _run(RENDER, None)
    assert ok.returncode == 0 and "(64, 64, 3) True" in ok.stdout, ok.stderr
    # mujoco first but MUJOCO_GL=egl in the environment: fine.
    ok = _run("import mujoco\n" + RENDER, "egl")
    assert ok.returncode == 0 and "(64, 64, 3) True" in ok.stdout, ok.stderr
    # mujoco first without MUJOCO_GL (it picks GLFW, which needs a display): a clear error.
    bad = _run("import mujoco\n" + RENDER, None)
    if bad.returncode == 0:  # pragma: no cover - a machine with a display renders through GLFW
        pytest.skip("GLFW rendering works here (a display is available)")
    assert "set MUJOCO_GL=egl" in bad.stderr and "imported before MUJOCO_GL" in bad.stderr, bad.stderr
