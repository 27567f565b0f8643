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

Beside them, ``scene_outcome_frames``: the outcome rendered in a given reset's own layout (privileged:
the simulator's state), built per episode rather than stored.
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


def _pose_outcome(env: PlayTableEnv, behaviour: str, rng: np.random.Generator, block: tuple | None = None) -> None:
    """Put ``behaviour``'s outcome into the current scene, the rest kept: an articulated part at its goal
    value with the gripper somewhere in the upper workspace, or a block held in the air, the gripper
    closed around it — above ``block`` = (x, y, yaw) where given, else at a random spot."""
    if behaviour in GOAL_VALUE:
        part, value = GOAL_VALUE[behaviour]
        low, high = np.array(scene.WORKSPACE_LOW), np.array(scene.WORKSPACE_HIGH)
        tcp = rng.uniform(low + [0.05, 0.05, 0.14], high - [0.05, 0.05, 0.0])  # the upper workspace
        env.set_layout({part: value}, {}, tcp)
        return
    colour = behaviour.removeprefix("lift_")
    x, y, yaw = (
        block if block is not None else (rng.uniform(*scene.BLOCK_REGION_X), rng.uniform(*scene.BLOCK_REGION_Y), 0.0)
    )
    z = scene.BLOCK_HALF + rng.uniform(0.06, 0.12)
    # Gripper closed around the block (its TCP sits 1.2 cm below the block centre in a grasp).
    env.set_layout({}, {colour: (x, y, z, yaw)}, np.array([x, y, z - 0.012]), gripper_open=False)
    for name in ("finger_left", "finger_right"):
        env.data.qpos[env.model.joint(name).qposadr[0]] = scene.BLOCK_HALF - 0.001
    mujoco.mj_forward(env.model, env.data)


def _outcome_frame(
    env: PlayTableEnv, behaviour: str, rng: np.random.Generator, max_tries: int, block: tuple | None = None
) -> np.ndarray:
    """One picture of ``behaviour``'s outcome posed into the current scene (``_pose_outcome``), drawn
    again from that scene until the gripper touches nothing (but a block it holds) and lies wholly inside
    the picture. ``env`` is left posed."""
    start = env.get_sim_state()
    for _ in range(max_tries):
        env.set_sim_state(start)
        _pose_outcome(env, behaviour, rng, block)
        if gripper_in_view(env) and not _hand_touches_something(env):
            return env.render()
    raise RuntimeError(f"no gripper pose in view and touching nothing after {max_tries} tries for {behaviour}")


def underspecified_frame(
    env: PlayTableEnv, behaviour: str, rng: np.random.Generator, max_tries: int = 200
) -> np.ndarray:
    """One picture with ``behaviour``'s outcome and everything else random; the gripper touches
    nothing (but a lifted block it holds) and lies wholly inside the picture."""
    env.reset(seed=int(rng.integers(2**62)))
    return _outcome_frame(env, behaviour, rng, max_tries)


def scene_outcome_frames(
    env: PlayTableEnv, behaviour: str, count: int, rng: np.random.Generator, max_tries: int = 200
) -> np.ndarray:
    """(count, H, W, 3): ``behaviour``'s outcome in the scene ``env`` is in now — its parts, its blocks
    where they stand; only the outcome and the gripper's pose differ (a block is lifted straight up from
    its own spot). Goal images of the reset itself, as a user would photograph the wanted outcome in
    their own scene; rendering them needs the simulator's state (privileged). ``env`` is left as it was."""
    start = env.get_sim_state()
    block = None
    if behaviour not in GOAL_VALUE:
        adr = env.model.joint(f"block_{behaviour.removeprefix('lift_')}").qposadr[0]
        x, y, _, qw, _, _, qz = env.data.qpos[adr : adr + 7]
        block = (float(x), float(y), float(2 * np.arctan2(qz, qw)))  # the block's yaw about z
    frames = []
    for _ in range(count):
        env.set_sim_state(start)
        frames.append(_outcome_frame(env, behaviour, rng, max_tries, block))
    env.set_sim_state(start)
    return np.stack(frames)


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
