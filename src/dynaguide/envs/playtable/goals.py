"""Guidance-condition images for the play table.

Two kinds, as in the paper:

- ``demo_final``: the outcome frame (``outcome.py``: settled, hand released and clear) of held-out
  scripted demonstrations of a behaviour (only demos whose detected behaviour is the commanded one)
  - the last frame of a recorded episode and of a stream segment alike. Held-out seeds start at
  ``collect.HELD_OUT_SEED_OFFSET``, so they never coincide with a collection's episodes.
- ``underspecified`` (Exp 3): the target part in its goal state, everything else randomised -
  a fresh reset (random parts and blocks) with the gripper anywhere in the upper workspace, not
  touching anything and always inside the static camera's picture (a goal image without the
  gripper would be out of distribution). For lifts the block is shown held in the air at a random
  spot, the gripper around it.
"""

from __future__ import annotations

import mujoco
import numpy as np

from . import scene
from .collect import HELD_OUT_SEED_OFFSET, record_demo
from .config import BEHAVIOURS, BLOCK_COLOURS, PlayTableConfig
from .env import PlayTableEnv

GOAL_VALUE = {
    "button_on": ("light", 1.0),
    "button_off": ("light", 0.0),
    "switch_on": ("switch", scene.SWITCH_RANGE),
    "switch_off": ("switch", 0.0),
    "drawer_open": ("drawer", scene.DRAWER_RANGE),
    "drawer_close": ("drawer", 0.0),
    "door_left": ("door", 0.0),
    "door_right": ("door", scene.DOOR_RANGE),
}


def demo_final_frames(
    env: PlayTableEnv, behaviour: str, count: int, seed: int = 0, max_tries: int | None = None
) -> np.ndarray:
    """(count, H, W, 3) final frames of successful held-out demos of ``behaviour``."""
    frames = []
    tries = 0
    max_tries = max_tries or 3 * count + 10
    while len(frames) < count:
        if tries >= max_tries:
            raise RuntimeError(f"only {len(frames)} of {count} held-out {behaviour} demos succeeded in {tries} tries")
        demo_seed = HELD_OUT_SEED_OFFSET + int(seed) * 1_000_003 + BEHAVIOURS.index(behaviour) * 10_007 + tries
        tries += 1
        demo = record_demo(env, behaviour, demo_seed)
        if demo["detected"] == behaviour:
            env.set_sim_state(demo["final_state"])  # the outcome frame, as the episode's last frame
            frames.append(env.render())
    return np.stack(frames)


# Corners of the hand's bounding box relative to the TCP (open fingers, palm, wrist top): the points
# that must all project inside the static camera's picture.
HAND_CORNERS = np.array([[sx * 0.06, sy * 0.02, z] for sx in (-1, 1) for sy in (-1, 1) for z in (0.0, 0.164)])
VIEW_MARGIN_PX = 2


def static_camera_pixels(env: PlayTableEnv, points: np.ndarray) -> np.ndarray:
    """(N, 2) pixel coordinates (column, row; origin top left) of world ``points`` in the static
    camera's (H, W) picture; NaN for points behind the camera."""
    m, d = env.model, env.data
    cam = m.camera("static").id
    size = env.config.image_size
    rel = (np.asarray(points, np.float64) - d.cam_xpos[cam]) @ d.cam_xmat[cam].reshape(3, 3)  # camera frame
    focal = 0.5 * size / np.tan(np.radians(m.cam_fovy[cam]) / 2)
    depth = -rel[:, 2]  # MuJoCo cameras look along their -z axis, +y up
    with np.errstate(divide="ignore", invalid="ignore"):
        col = 0.5 * size + focal * rel[:, 0] / depth
        row = 0.5 * size - focal * rel[:, 1] / depth
    pixels = np.stack([col, row], axis=1)
    pixels[depth <= 0] = np.nan
    return pixels


def gripper_in_view(env: PlayTableEnv, margin: float = VIEW_MARGIN_PX) -> bool:
    """Whether the whole hand projects inside the static camera's picture (``margin`` px inside)."""
    pixels = static_camera_pixels(env, env.tcp + HAND_CORNERS)
    size = env.config.image_size
    return bool(np.all(np.isfinite(pixels)) and np.all((pixels >= margin) & (pixels <= size - margin)))


def _hand_touches_something(env: PlayTableEnv) -> bool:
    m, d = env.model, env.data
    hand = {m.geom(n).id for n in ("palm", "wrist", "finger_left", "finger_right")}
    held = {m.geom(f"block_{c}").id for c in BLOCK_COLOURS}
    for i in range(d.ncon):
        pair = {int(d.contact.geom1[i]), int(d.contact.geom2[i])}
        if pair & hand and not pair <= hand and not (pair - hand) <= held:
            return True
    return False


def underspecified_frame(
    env: PlayTableEnv, behaviour: str, rng: np.random.Generator, max_tries: int = 200
) -> np.ndarray:
    """One picture with ``behaviour``'s outcome and everything else random; the gripper touches
    nothing (but a lifted block it holds) and lies wholly inside the picture."""
    env.reset(seed=int(rng.integers(2**62)))
    low, high = np.array(scene.WORKSPACE_LOW), np.array(scene.WORKSPACE_HIGH)
    for _ in range(max_tries):
        if behaviour in GOAL_VALUE:
            part, value = GOAL_VALUE[behaviour]
            tcp = rng.uniform(low + [0.05, 0.05, 0.14], high - [0.05, 0.05, 0.0])  # the upper workspace
            env.set_layout({part: value}, {}, tcp)
        else:
            colour = behaviour.removeprefix("lift_")
            x = rng.uniform(*scene.BLOCK_REGION_X)
            y = rng.uniform(*scene.BLOCK_REGION_Y)
            z = scene.BLOCK_HALF + rng.uniform(0.06, 0.12)
            # Gripper closed around the block (its TCP sits 1.2 cm below the block centre in a grasp).
            env.set_layout({}, {colour: (x, y, z, 0.0)}, np.array([x, y, z - 0.012]), gripper_open=False)
            for name in ("finger_left", "finger_right"):
                env.data.qpos[env.model.joint(name).qposadr[0]] = scene.BLOCK_HALF - 0.001
            mujoco.mj_forward(env.model, env.data)
        if gripper_in_view(env) and not _hand_touches_something(env):
            return env.render()
    raise RuntimeError(f"no gripper pose in view and touching nothing after {max_tries} tries for {behaviour}")


def underspecified_frames(env: PlayTableEnv, behaviour: str, count: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng([HELD_OUT_SEED_OFFSET % (2**32), int(seed), BEHAVIOURS.index(behaviour)])
    return np.stack([underspecified_frame(env, behaviour, rng) for _ in range(count)])


def build_goal_sets(
    per_behaviour: int = 20,
    seed: int = 0,
    config: PlayTableConfig | None = None,
    kinds: tuple[str, ...] = ("demo_final", "underspecified"),
    behaviours: tuple[str, ...] = BEHAVIOURS,
) -> dict[str, np.ndarray]:
    """{"<kind>/<behaviour>": (per_behaviour, H, W, 3) uint8} for every kind and behaviour."""
    unknown = set(kinds) - {"demo_final", "underspecified"}
    if unknown:
        raise ValueError(f"unknown goal kinds {sorted(unknown)}; use demo_final and/or underspecified")
    env = PlayTableEnv(config or PlayTableConfig())
    sets = {}
    for behaviour in behaviours:
        if "demo_final" in kinds:
            sets[f"demo_final/{behaviour}"] = demo_final_frames(env, behaviour, per_behaviour, seed)
        if "underspecified" in kinds:
            sets[f"underspecified/{behaviour}"] = underspecified_frames(env, behaviour, per_behaviour, seed)
    env.close()
    return sets
