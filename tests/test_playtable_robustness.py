"""The play table cannot be broken: joint limits, the validity flag, random and adversarial play."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import pytest

pytest.importorskip("mujoco")

from dynaguide.envs.playtable import PlayTableConfig, PlayTableEnv, PlayTableVecEnv
from dynaguide.envs.playtable import scene
from dynaguide.envs.playtable.stress import FAR_DISTANCE, StressReport, random_episode

RANGES = {
    "switch": (0.0, scene.SWITCH_RANGE),
    "drawer": (0.0, scene.DRAWER_RANGE),
    "door": (0.0, scene.DOOR_RANGE),
    "button": (-scene.BUTTON_TRAVEL, 0.0),
}
STIFF = 0.002  # metres past its stop a part (or one finger) may go: hit at full speed, a stop gives ~1.5 mm
MAX_GAP = 2 * (0.001 + scene.FINGER_OPEN)  # finger gap when fully open; each finger may overshoot by STIFF
MIN_GAP = 0.002  # fingers fully closed
FINGER_SLACK = 0.0015  # per finger, squeezed shut against something under the full hand force


@pytest.fixture(scope="module")
def env():
    e = PlayTableEnv(PlayTableConfig(render=False))
    yield e
    e.close()


def assert_intact(env: PlayTableEnv) -> None:
    assert env.valid and env.check_valid()
    for part, (low, high) in RANGES.items():
        assert low - STIFF <= env.part_value(part) <= high + STIFF, (part, env.part_value(part))
    assert MIN_GAP - 2 * FINGER_SLACK <= env.finger_opening() <= MAX_GAP + 2 * STIFF
    assert env.tilt_degrees() == pytest.approx(0.0, abs=1e-6)


def drive(env: PlayTableEnv, action, steps: int, slam: bool = False) -> None:
    action = np.asarray(action, np.float64)
    for t in range(steps):
        a = action.copy()
        if slam:
            a[3] = 1.0 if t % 2 else -1.0
        env.step_free(a)
        assert_intact(env)


def grasp(env: PlayTableEnv, part: str, value: float) -> None:
    """Put the open fingers around ``part``'s handle (the part at ``value``) and close them."""
    env.reset(seed=0)
    env.set_layout({part: value} if part != "button" else {}, {}, np.array([0.0, -0.15, 0.2]))
    handle = env.handle_position(part)
    env.set_layout({}, {}, handle - np.array([0, 0, 0.005 if part != "button" else 0.0]))
    drive(env, [0, 0, 0, 1], 6)


# ---------------------------------------------------------------- adversarial actions
PULLS = {  # part -> (value to start from, action direction that drives it past that extreme)
    "drawer_open_stop": ("drawer", scene.DRAWER_RANGE, (0, -1, 0)),
    "drawer_closed_stop": ("drawer", 0.0, (0, 1, 0)),
    "door_right_stop": ("door", scene.DOOR_RANGE, (1, 0, 0)),
    "door_left_stop": ("door", 0.0, (-1, 0, 0)),
    "switch_on_stop": ("switch", scene.SWITCH_RANGE, (1, 0, 0)),
    "switch_off_stop": ("switch", 0.0, (-1, 0, 0)),
}


@pytest.mark.parametrize("case", list(PULLS))
def test_pulling_a_part_past_its_stop_is_held_by_the_limit(env, case):
    part, value, direction = PULLS[case]
    grasp(env, part, value)
    drive(env, [*direction, 1], 40)  # the target keeps running 3 cm ahead into the stop
    assert env.part_value(part) == pytest.approx(value, abs=STIFF)
    drive(env, [*direction, 1], 20, slam=True)  # and with the fingers slammed open and shut


@pytest.mark.parametrize("part", ["drawer", "door", "switch", "button"])
def test_pushing_the_hand_into_a_part_breaks_nothing(env, part):
    env.reset(seed=1)
    handle = env.handle_position(part)
    for start, push in (  # from above straight down, from the front straight back, and sideways
        (handle + [0, 0, 0.08], (0, 0, -1)),
        (handle + [0, -0.12, 0.0], (0, 1, 0)),
        (handle + [-0.12, 0, 0.0], (1, 0, 0)),
        (handle + [0.12, 0, 0.0], (-1, 0, 0)),
    ):
        env.set_layout({}, {}, start, gripper_open=True)
        drive(env, [*push, -1], 30)
        drive(env, [*push, 1], 15, slam=True)


def test_button_press_and_pull_are_held_by_its_limits(env):
    grasp(env, "button", 0.0)
    drive(env, [0, 0, -1, 1], 30)
    assert env.part_value("button") == pytest.approx(-scene.BUTTON_TRAVEL, abs=STIFF)
    drive(env, [0, 0, 1, 1], 30)  # pull the gripped cap up against its top stop
    assert env.part_value("button") <= STIFF


def test_pushing_into_cabinet_table_and_workspace_bounds(env):
    env.reset(seed=2)
    for start, push in (
        ((-0.15, 0.05, 0.15), (0, 1, 0)),  # into the cabinet door and front
        ((0.26, 0.0, 0.2), (0, 1, -1)),  # down and back into the drawer housing
        ((0.0, -0.2, 0.1), (0, 0, -1)),  # into the table
        ((0.0, 0.0, 0.2), (1, 1, 1)),  # into the workspace corner
        ((0.0, 0.0, 0.2), (-1, -1, 1)),
    ):
        env.set_layout({}, {}, np.array(start))
        drive(env, [*push, 1], 40, slam=True)
        assert np.all(env.tcp >= np.array(scene.WORKSPACE_LOW) - STIFF)
        assert np.all(env.tcp <= np.array(scene.WORKSPACE_HIGH) + STIFF)


def test_validity_flag_catches_a_broken_state(env):
    env.reset(seed=3)
    assert env.valid
    q = env.data.qpos
    for name, bad in (("drawer", scene.DRAWER_RANGE + 0.01), ("finger_left", scene.FINGER_OPEN + 0.02)):
        saved = env.get_sim_state()
        q[env.model.joint(name).qposadr[0]] = bad
        assert not env.check_valid()
        env.set_sim_state(saved)
        assert env.check_valid()
    env.set_layout({}, {"red": (0.0, 0.4, scene.BLOCK_HALF, 0.0)}, env.tcp)  # a block off the table
    assert not env.valid
    # A rollout that becomes invalid is done and labelled "invalid" (never a success).
    env.reset(seed=3)
    env.set_layout({}, {"red": (0.0, 0.4, scene.BLOCK_HALF, 0.0)}, env.tcp)
    _, reward, terminated, truncated, info = env.step(np.zeros(4))
    assert terminated and not truncated and reward == 0.0
    assert info["behaviour"] == info["first_behaviour"] == env.first_behaviour == "invalid" and not info["valid"]


def test_vec_env_reports_invalid_and_stops_that_env():
    venv = PlayTableVecEnv(2, PlayTableConfig(render=False, max_steps=20))
    venv.reset([0, 1])
    # Break env 0 by hand (the scene itself never does): a block placed below the table.
    venv.envs[0].set_layout({}, {"blue": (0.0, 0.0, -0.2, 0.0)}, venv.envs[0].tcp)
    _, done, behaviours = venv.step(np.zeros((2, 4), np.float32))
    assert done.tolist() == [True, False] and behaviours == ["invalid", None]
    assert venv.first_behaviours == ["invalid", "none"]
    assert venv.valid.tolist() == [False, True]
    venv.close()


# ---------------------------------------------------------------- random play
def run_random_play(num_episodes: int, kinds=("waypoints", "uniform")) -> StressReport:
    env = PlayTableEnv(PlayTableConfig(render=False))
    report = StressReport()
    for i in range(num_episodes):
        kind = kinds[i % len(kinds)]
        random_episode(env, 20_000 + i, kind, report=report, episode=i)
    env.close()
    return report


def check_random_play(report: StressReport) -> None:
    assert report.invalid_episodes == 0, report
    assert report.far_events == [], (
        f"behaviours fired with the hand > {FAR_DISTANCE} m from the part: {report.far_events}"
    )
    assert report.max_values["tilt_deg"] == pytest.approx(0.0, abs=1e-6)
    assert report.max_values["finger_gap"] <= MAX_GAP + 2 * STIFF
    assert report.min_values["finger_gap"] >= MIN_GAP - 2 * FINGER_SLACK
    for part, (low, high) in RANGES.items():
        assert low - STIFF <= report.min_values[part] and report.max_values[part] <= high + STIFF, part
    assert report.min_values["block_z"] >= scene.BLOCK_HALF - 0.002


def test_random_play_never_breaks_the_scene_short():
    """40 episodes (~8 s); the 300-episode version below is marked slow."""
    report = run_random_play(40)
    check_random_play(report)
    assert report.events > 0  # the random play does touch things


@pytest.mark.slow
def test_random_play_never_breaks_the_scene_300_episodes():
    report = run_random_play(300)
    check_random_play(report)
    print(f"\n300 random episodes: {report.events} events, max {report.max_values}, min {report.min_values}")
