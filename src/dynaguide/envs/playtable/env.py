"""One play-table environment (a ``gymnasium.Env``): MuJoCo physics, CALVIN-style resets, behaviour
detection, rendering.

Gymnasium API: ``reset(seed=..., options={"target": behaviour})`` -> ``(obs, info)``;
``step(action)`` -> ``(obs, reward, terminated, truncated, info)``. ``terminated`` is the end of a
rollout under the evaluation protocol (its first behaviour when ``stop_at_first_behaviour``, or an
invalid state); ``truncated`` is the horizon ``max_steps``. ``reward`` is 1.0 at the step of the
rollout's first behaviour when that is the reset's target (or any behaviour when there is no
target), else 0: the env is a behaviour generator, the reward is only a convenience.
``info`` = ``behaviour`` (detected at this step, or None; "invalid" when the state broke),
``first_behaviour`` (the rollout's label so far: a behaviour, "invalid" or "none"), ``valid``.

Action = (dx, dy, dz, gripper) in [-1, 1]^4. The xyz part moves the target of the gripper's
position actuators by ``action_scale`` metres per unit per step; gripper -1 is open and +1 closed
(finger targets in between are linear). Observations: ``image`` (static camera, uint8), optional ``wrist_image``,
``agent_pos`` = (tcp x, y, z, finger opening) float32 and the privileged ``state`` (see
``behaviours.STATE_FIELDS``).

Validity: after every step the env checks that nothing is broken (``valid``): the finger gap, the
hand's tilt, every articulated part within its range, and every block on the table. The scene is
built so that no action can break it; a state that fails the check is a bug in the scene, and an
evaluation labels such a rollout "invalid" rather than trusting its behaviour.
"""

from __future__ import annotations

import os
import weakref
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from . import scene
from .behaviours import STATE_DIM, STATE_SLICES, detect_behaviour
from .config import BEHAVIOURS, BLOCK_COLOURS, INVALID, NONE, PlayTableConfig

ACTION_DIM = 4
OBS_BOUND = 2.0  # bound of agent_pos / state in the observation space (metres)
MAX_TARGET_LEAD = 0.03  # the hand's target never runs further than this ahead of the TCP (no wind-up)

# Validity tolerances: the stiff joint limits hold parts within ~0.1 mm; anything beyond these
# margins means the scene was broken (a part forced past its stop, a finger pulled out).
LIMIT_TOLERANCE = 0.003  # metres beyond any joint range (parts, fingers, hand axes)
MAX_TILT_DEG = 5.0  # hand tilt from vertical (0 by construction: the hand has no rotational joint)
BLOCK_SINK_TOLERANCE = 0.005  # a block centre may sit this far below BLOCK_HALF (contact softness)


def build_model(config: PlayTableConfig) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(scene.build_scene_xml(config))


class SceneRenderer:
    """Renders any ``PlayTableEnv`` that shares its ``MjModel`` (one GL context for a whole batch)."""

    def __init__(self, model: mujoco.MjModel, size: int):
        self.model = model
        self.size = int(size)
        self._renderer = _make_renderer(model, self.size)
        # Close the GL context before interpreter teardown (otherwise EGL prints noisy errors).
        self._finalizer = weakref.finalize(self, self._renderer.close)
        self._light = model.geom("green_light").id
        self._bulb = model.geom("bulb").id

    def render(self, env: "PlayTableEnv", camera: str = "static") -> np.ndarray:
        # Lights are not physical: paint them from the env's state into the shared model before the
        # scene is copied (update_scene reads geom_rgba then).
        self.model.geom_rgba[self._light] = scene.LIGHT_ON_RGBA if env.light_on else scene.LIGHT_OFF_RGBA
        self.model.geom_rgba[self._bulb] = scene.BULB_ON_RGBA if env.bulb_on else scene.BULB_OFF_RGBA
        self._renderer.update_scene(env.data, camera=camera)
        return self._renderer.render().copy()

    def close(self) -> None:
        self._finalizer()


def _make_renderer(model: mujoco.MjModel, size: int) -> mujoco.Renderer:
    """A ``mujoco.Renderer``, or a clear error when mujoco chose a GL backend that cannot work here.

    ``dynaguide/__init__.py`` sets ``MUJOCO_GL=egl`` (headless) before anything imports mujoco, but
    mujoco reads the variable once, when it is first imported: a script that imports mujoco before
    dynaguide gets GLFW, which needs a display."""
    try:
        return mujoco.Renderer(model, height=size, width=size)
    except Exception as exc:
        from mujoco import gl_context

        backend = gl_context.GLContext.__module__.rsplit(".", 1)[-1]
        wanted = os.environ.get("MUJOCO_GL", "")
        hint = (
            f"mujoco was imported before MUJOCO_GL={wanted} was set, so it chose {backend}. "
            if wanted and wanted != backend
            else f"mujoco's GL backend is {backend}. "
        )
        raise RuntimeError(
            f"could not create a MuJoCo renderer ({exc}). {hint}For headless rendering set MUJOCO_GL=egl "
            "in the environment before Python starts (e.g. `MUJOCO_GL=egl python ...`), or import "
            "dynaguide before mujoco."
        ) from exc


def _required_part_value(target: str | None) -> dict[str, float]:
    """Reset value of the part a target behaviour needs (CALVIN: the targeted part starts where its
    behaviour is possible)."""
    return {
        "button_on": {"light": 0.0},
        "button_off": {"light": 1.0},
        "switch_on": {"switch": 0.0},
        "switch_off": {"switch": scene.SWITCH_RANGE},
        "drawer_open": {"drawer": 0.0},
        "drawer_close": {"drawer": scene.DRAWER_RANGE},
        "door_left": {"door": scene.DOOR_RANGE},
        "door_right": {"door": 0.0},
    }.get(target or "", {})


class PlayTableEnv(gym.Env):
    """A single play-table environment (gymnasium API; see the module docstring).

    Args:
        config: the environment configuration (``config.render`` puts ``image`` in observations).
        model: share an already built ``MjModel`` (the vectorised env builds one for all envs).
        renderer: share a ``SceneRenderer`` built for ``model``; by default one is made lazily.
        render_mode: None or "rgb_array" (``render()`` returns the static camera picture either way).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}
    behaviours: tuple[str, ...] = BEHAVIOURS

    def __init__(
        self,
        config: PlayTableConfig | None = None,
        model: mujoco.MjModel | None = None,
        renderer: SceneRenderer | None = None,
        render_mode: str | None = None,
    ):
        if config is not None and not isinstance(config, PlayTableConfig):
            raise TypeError(f"config must be a PlayTableConfig (or None for the defaults), got {type(config).__name__}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.config = config or PlayTableConfig()
        self.render_mode = render_mode
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(ACTION_DIM,), dtype=np.float32)
        self.observation_space = observation_space(self.config)
        self.target: str | None = None
        self.model = model if model is not None else build_model(self.config)
        self.data = mujoco.MjData(self.model)
        self._renderer = renderer
        self._images: dict[str, np.ndarray] | None = None  # the last rendered observation images
        self._owns_renderer = renderer is None
        m = self.model
        self._qadr = {
            name: int(m.joint(name).qposadr[0])
            for name in ("door", "drawer", "button", "switch", "finger_left", "finger_right", "gripper_x")
        }
        self._qadr.update({f"block_{c}": int(m.joint(f"block_{c}").qposadr[0]) for c in BLOCK_COLOURS})
        self._gripper_body = m.body("gripper").id
        self._hand_actuators = [m.actuator(f"gripper_{a}").id for a in "xyz"]
        self._finger_actuators = [m.actuator(f"finger_{s}").id for s in ("left", "right")]
        # Every limited joint, for the validity check: (qpos address, low, high).
        self._limited_joints = [
            (int(m.jnt_qposadr[j]), float(m.jnt_range[j, 0]), float(m.jnt_range[j, 1]))
            for j in range(m.njnt)
            if m.jnt_limited[j]
        ]
        self._block_bodies = [m.body(f"block_{c}").id for c in BLOCK_COLOURS]
        self._block_geoms = [m.geom(f"block_{c}").id for c in BLOCK_COLOURS]
        self._finger_geoms = {m.geom("finger_left").id, m.geom("finger_right").id}
        self._handle_geoms = {
            "drawer": m.geom("drawer_handle").id,
            "door": m.geom("door_handle").id,
            "switch": m.geom("switch_knob").id,
        }
        self._state_size = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_INTEGRATION)
        self.light_on = False
        self._button_latched = False
        self.steps = 0
        self.done = False
        self._terminated = False
        self.first_behaviour: str | None = None
        self._scene_state = np.zeros(STATE_DIM, np.float32)
        self.valid = True

    # ------------------------------------------------------------------ state access
    @property
    def bulb_on(self) -> bool:
        return bool(self.data.qpos[self._qadr["switch"]] > scene.SWITCH_RANGE / 2)

    @property
    def tcp(self) -> np.ndarray:
        return self.data.xpos[self._gripper_body].copy()

    def part_value(self, part: str) -> float:
        if part == "light":
            return float(self.light_on)
        return float(self.data.qpos[self._qadr[part]])

    def handle_position(self, part: str) -> np.ndarray:
        """World xyz of a part's handle (drawer / door / switch) or of the button top centre."""
        if part == "button":
            return np.array([*scene.BUTTON_XY, scene.BUTTON_TOP_Z + self.data.qpos[self._qadr["button"]]])
        return self.data.geom_xpos[self._handle_geoms[part]].copy()

    def block_position(self, colour: str) -> np.ndarray:
        return self.data.xpos[self._block_bodies[BLOCK_COLOURS.index(colour)]].copy()

    def _touches(self) -> np.ndarray:
        touch = np.zeros(3, np.float32)
        d = self.data
        for i in range(d.ncon):
            g1, g2 = int(d.contact.geom1[i]), int(d.contact.geom2[i])
            if g1 in self._finger_geoms or g2 in self._finger_geoms:
                for k, g in enumerate(self._block_geoms):
                    if g in (g1, g2):
                        touch[k] = 1.0
        return touch

    def _compute_scene_state(self) -> np.ndarray:
        q = self.data.qpos
        s = np.zeros(STATE_DIM, np.float32)
        s[STATE_SLICES["tcp"]] = self.data.xpos[self._gripper_body]
        s[STATE_SLICES["opening"]] = self.finger_opening()
        s[STATE_SLICES["button"]] = -q[self._qadr["button"]]
        s[STATE_SLICES["light"]] = float(self.light_on)
        s[STATE_SLICES["switch"]] = q[self._qadr["switch"]]
        s[STATE_SLICES["bulb"]] = float(self.bulb_on)
        s[STATE_SLICES["drawer"]] = q[self._qadr["drawer"]]
        s[STATE_SLICES["door"]] = q[self._qadr["door"]]
        for c, body in zip(BLOCK_COLOURS, self._block_bodies):
            s[STATE_SLICES[f"block_{c}"]] = self.data.xpos[body]
        s[STATE_SLICES["touch"]] = self._touches()
        return s

    def finger_opening(self) -> float:
        q = self.data.qpos
        return float(2 * (0.001 + 0.5 * (q[self._qadr["finger_left"]] + q[self._qadr["finger_right"]])))

    def tilt_degrees(self) -> float:
        """Angle between the hand's vertical axis and the world's (0 unless the scene is broken)."""
        cos_tilt = float(np.clip(self.data.xmat[self._gripper_body][8], -1.0, 1.0))
        return float(np.degrees(np.arccos(cos_tilt)))

    def check_valid(self) -> bool:
        """True when nothing is broken: every joint (parts, fingers, hand) within its range plus
        ``LIMIT_TOLERANCE``, the hand upright (tilt <= ``MAX_TILT_DEG``), every block on the table
        (centre above ``BLOCK_HALF - BLOCK_SINK_TOLERANCE``, inside the table top's x/y bounds)."""
        q = self.data.qpos
        for adr, low, high in self._limited_joints:
            if not low - LIMIT_TOLERANCE <= q[adr] <= high + LIMIT_TOLERANCE:
                return False
        if self.tilt_degrees() > MAX_TILT_DEG:
            return False
        half_x, half_y = scene.TABLE_HALF
        for body in self._block_bodies:
            x, y, z = self.data.xpos[body]
            if z < scene.BLOCK_HALF - BLOCK_SINK_TOLERANCE or abs(x) > half_x or abs(y) > half_y:
                return False
        return True

    def scene_state(self) -> np.ndarray:
        """The privileged scene-state vector of the current state (``obs["state"]``)."""
        return self._scene_state.copy()

    def get_sim_state(self) -> np.ndarray:
        """Full simulator state (MuJoCo integration state + light + button latch), float64."""
        buf = np.empty(self._state_size, np.float64)
        mujoco.mj_getState(self.model, self.data, buf, mujoco.mjtState.mjSTATE_INTEGRATION)
        return np.concatenate([buf, [float(self.light_on), float(self._button_latched)]])

    def set_sim_state(self, sim_state: np.ndarray) -> None:
        sim_state = np.asarray(sim_state, np.float64)
        if sim_state.shape != (self._state_size + 2,):
            raise ValueError(
                f"sim_state must have shape ({self._state_size + 2},) as returned by get_sim_state, got {sim_state.shape}"
            )
        mujoco.mj_setState(self.model, self.data, sim_state[:-2], mujoco.mjtState.mjSTATE_INTEGRATION)
        self.light_on = bool(sim_state[-2] > 0.5)
        self._button_latched = bool(sim_state[-1] > 0.5)
        mujoco.mj_forward(self.model, self.data)
        self._scene_state = self._compute_scene_state()
        self.valid = self.check_valid()

    # ------------------------------------------------------------------ reset
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """CALVIN-style reset: parts at random extremes (the target behaviour's part where that
        behaviour is possible), blocks at random non-overlapping spots, gripper from the start range.

        Args:
            seed: the scene is a function of the seed (None: drawn from the env's generator).
            options: ``{"target": behaviour}`` for the CALVIN protocol target (or None).

        Returns:
            ``(obs, info)`` with info = ``behaviour`` None, ``first_behaviour`` "none", ``valid``.
        """
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"target"}
        if unknown:
            raise ValueError(f"reset options may only hold 'target' (a behaviour or None), got {sorted(unknown)}")
        target = options.get("target")
        if target is not None and target not in BEHAVIOURS:
            raise ValueError(f"unknown target behaviour {target!r}; expected one of {BEHAVIOURS} or None")
        if seed is None:
            seed = int(self.np_random.integers(2**63 - 1))
        rng = np.random.default_rng(seed)
        parts = {
            "light": float(rng.integers(2)),
            "switch": float(rng.integers(2)) * scene.SWITCH_RANGE,
            "drawer": float(rng.integers(2)) * scene.DRAWER_RANGE,
            "door": float(rng.integers(2)) * scene.DOOR_RANGE,
        }
        parts.update(_required_part_value(target))
        blocks = sample_block_layout(rng)
        tcp = np.array(
            [rng.uniform(*self.config.start_x), rng.uniform(*self.config.start_y), rng.uniform(*self.config.start_z)]
        )
        self.set_layout(parts, blocks, tcp, gripper_open=True)
        self.target = target
        return self._observation(), self._info(None)

    def _info(self, behaviour: str | None) -> dict[str, Any]:
        return {"behaviour": behaviour, "first_behaviour": self.first_behaviour or NONE, "valid": self.valid}

    def set_layout(
        self,
        parts: dict[str, float],
        blocks: dict[str, tuple[float, float, float, float]],
        tcp: np.ndarray,
        gripper_open: bool = True,
    ) -> None:
        """Put the scene in a given configuration (used by reset and for rendering goal images).

        Args:
            parts: light (0/1), switch, drawer, door values; missing parts keep their current value.
            blocks: colour -> (x, y, z, yaw) of block centres; missing blocks keep their pose.
            tcp: gripper tool-centre point xyz (clipped to the workspace).
        """
        m, d = self.model, self.data
        if not parts.keys() <= {"light", "switch", "drawer", "door"}:
            raise ValueError(f"parts may only set light/switch/drawer/door, got {sorted(parts)}")
        if not blocks.keys() <= set(BLOCK_COLOURS):
            raise ValueError(f"blocks must be keyed by {BLOCK_COLOURS}, got {sorted(blocks)}")
        keep = {k: self.part_value(k) for k in ("light", "switch", "drawer", "door")}
        keep_blocks = {c: d.qpos[self._qadr[f"block_{c}"] : self._qadr[f"block_{c}"] + 7].copy() for c in BLOCK_COLOURS}
        mujoco.mj_resetData(m, d)
        keep.update(parts)
        self.light_on = bool(keep["light"] > 0.5)
        self._button_latched = False
        for name in ("switch", "drawer", "door"):
            d.qpos[self._qadr[name]] = keep[name]
        for c in BLOCK_COLOURS:
            adr = self._qadr[f"block_{c}"]
            if c in blocks:
                x, y, z, yaw = blocks[c]
                d.qpos[adr : adr + 7] = [x, y, z, np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
            else:
                d.qpos[adr : adr + 7] = keep_blocks[c]
        tcp = np.clip(np.asarray(tcp, np.float64), scene.WORKSPACE_LOW, scene.WORKSPACE_HIGH)
        adr = self._qadr["gripper_x"]
        d.qpos[adr : adr + 3] = tcp
        d.ctrl[self._hand_actuators] = tcp
        finger = scene.FINGER_OPEN if gripper_open else 0.0
        d.qpos[self._qadr["finger_left"]] = finger
        d.qpos[self._qadr["finger_right"]] = finger
        d.ctrl[self._finger_actuators] = finger
        mujoco.mj_forward(m, d)
        self.steps = 0
        self.done = False
        self._terminated = False
        self.first_behaviour = None
        self._scene_state = self._compute_scene_state()
        self.valid = self.check_valid()

    # ------------------------------------------------------------------ step
    def step(self, action: np.ndarray, *, render: bool = True):
        """Apply one action; returns ``(obs, reward, terminated, truncated, info)``.

        A finished rollout (terminated or truncated) ignores further actions until ``reset``.
        ``render=False``: the observation's images are the last rendered ones, not this state's — for a
        caller that will not look at them (rendering is most of a step's cost); the state is current."""
        action = check_action(action)
        if self.done:
            return self._observation(render), 0.0, self._terminated, not self._terminated, self._info(None)
        self.apply_action(action)
        had_label = self.first_behaviour is not None
        behaviour = self._advance()
        first_now = not had_label and behaviour is not None and behaviour != INVALID
        reward = float(first_now and self.target in (None, behaviour))
        if self.done:
            self._terminated = self.first_behaviour == INVALID or (
                self.config.stop_at_first_behaviour and self.first_behaviour is not None
            )
        return (
            self._observation(render),
            reward,
            self.done and self._terminated,
            self.done and not self._terminated,
            self._info(behaviour),
        )

    def apply_action(self, action: np.ndarray) -> None:
        """Physics only (no observation): move the target, set the fingers, run the substeps."""
        d = self.data
        tcp = d.xpos[self._gripper_body]
        target = d.ctrl[self._hand_actuators] + np.clip(action[:3], -1.0, 1.0) * self.config.action_scale
        target = np.clip(target, tcp - MAX_TARGET_LEAD, tcp + MAX_TARGET_LEAD)
        d.ctrl[self._hand_actuators] = np.clip(target, scene.WORKSPACE_LOW, scene.WORKSPACE_HIGH)
        closed = 0.5 * (np.clip(action[3], -1.0, 1.0) + 1.0)  # -1 open .. +1 closed
        d.ctrl[self._finger_actuators] = scene.FINGER_OPEN * (1.0 - closed)
        mujoco.mj_step(self.model, d, nstep=self.config.substeps)
        # mj_step leaves positions/contacts of the last substep's start; recompute them so the scene
        # state is a pure function of the simulator state (get_sim_state / set_sim_state agree).
        mujoco.mj_forward(self.model, d)
        # Push button: a press past BUTTON_PRESS_DEPTH flips the light once, until it is released.
        depression = -d.qpos[self._qadr["button"]]
        if not self._button_latched and depression > scene.BUTTON_PRESS_DEPTH:
            self.light_on = not self.light_on
            self._button_latched = True
        elif self._button_latched and depression < scene.BUTTON_RELEASE_DEPTH:
            self._button_latched = False

    def step_free(self, action: np.ndarray) -> str | None:
        """Step without rollout bookkeeping (no done, no horizon): for scripted demos and streams
        that continue past a behaviour. Returns the first behaviour detected at this step."""
        self.apply_action(check_action(action))
        prev = self._scene_state
        self._scene_state = self._compute_scene_state()
        self.valid = self.check_valid()
        return detect_behaviour(prev, self._scene_state, self.config.lift_height)

    def _advance(self) -> str | None:
        prev = self._scene_state
        self._scene_state = self._compute_scene_state()
        self.valid = self.check_valid()
        behaviour = detect_behaviour(prev, self._scene_state, self.config.lift_height)
        self.steps += 1
        if not self.valid:
            # A broken scene ends the rollout with the label "invalid", whatever happened before:
            # a behaviour seen in (or on the way to) a broken state is not evidence of anything.
            self.first_behaviour = INVALID
            self.done = True
            return INVALID
        if behaviour is not None and self.first_behaviour is None:
            self.first_behaviour = behaviour
        if self.steps >= self.config.max_steps or (self.config.stop_at_first_behaviour and behaviour is not None):
            self.done = True
        return behaviour

    # ------------------------------------------------------------------ observation / rendering
    def _ensure_renderer(self) -> SceneRenderer:
        if self._renderer is None:
            self._renderer = SceneRenderer(self.model, self.config.image_size)
        return self._renderer

    def render(self, camera: str = "static") -> np.ndarray:
        """(H, W, 3) uint8 picture of the current state from ``camera`` ("static" or "wrist"),
        whatever ``render_mode`` (gymnasium's ``render()`` is the static camera)."""
        if camera not in ("static", "wrist"):
            raise ValueError(f"camera must be 'static' or 'wrist', got {camera!r}")
        return self._ensure_renderer().render(self, camera)

    def _observation(self, render: bool = True) -> dict[str, np.ndarray]:
        s = self._scene_state
        obs = {
            "agent_pos": np.concatenate([s[STATE_SLICES["tcp"]], s[STATE_SLICES["opening"]]]).astype(np.float32),
            "state": s.copy(),
        }
        if self.config.render:
            if render or self._images is None:
                self._images = {"image": self.render("static")}
                if self.config.wrist_camera:
                    self._images["wrist_image"] = self.render("wrist")
            obs.update(self._images)
        return obs

    def observation(self) -> dict[str, np.ndarray]:
        return self._observation()

    def close(self) -> None:
        if self._owns_renderer and self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def observation_space(config: PlayTableConfig) -> gym.spaces.Dict:
    """The observation space of an env with ``config`` (image / wrist_image only when rendered)."""
    size = int(config.image_size)
    spaces: dict[str, gym.spaces.Space] = {}
    if config.render:
        spaces["image"] = gym.spaces.Box(0, 255, shape=(size, size, 3), dtype=np.uint8)
        if config.wrist_camera:
            spaces["wrist_image"] = gym.spaces.Box(0, 255, shape=(size, size, 3), dtype=np.uint8)
    # Every entry is a position in metres, a part value or a 0/1 flag; +-2 m holds the whole room
    # (the floor is at z = -0.6) without tying the bounds to scene.py's layout.
    spaces["agent_pos"] = gym.spaces.Box(-OBS_BOUND, OBS_BOUND, shape=(4,), dtype=np.float32)
    spaces["state"] = gym.spaces.Box(-OBS_BOUND, OBS_BOUND, shape=(STATE_DIM,), dtype=np.float32)
    return gym.spaces.Dict(spaces)


def check_action(action: np.ndarray, batch: int | None = None) -> np.ndarray:
    """Validate an env action (or a batch of them) and return it as float64."""
    expected = (ACTION_DIM,) if batch is None else (batch, ACTION_DIM)
    try:
        arr = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"action must be a numeric array of shape {expected}, got {type(action).__name__}") from exc
    if arr.shape != expected:
        raise ValueError(
            f"action must have shape {expected} = (dx, dy, dz, gripper){' per env' if batch else ''}, got {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise ValueError("action contains NaN or inf; actions must be finite values in [-1, 1]")
    return arr


def sample_block_layout(
    rng: np.random.Generator, max_tries: int = 1000
) -> dict[str, tuple[float, float, float, float]]:
    """Random non-overlapping block poses inside the reachable block region (x, y, z, yaw)."""
    placed: list[np.ndarray] = []
    blocks = {}
    for colour in BLOCK_COLOURS:
        for _ in range(max_tries):
            xy = np.array([rng.uniform(*scene.BLOCK_REGION_X), rng.uniform(*scene.BLOCK_REGION_Y)])
            if all(np.linalg.norm(xy - p) >= scene.BLOCK_MIN_DISTANCE for p in placed):
                break
        else:  # pragma: no cover - the region fits three blocks easily
            raise RuntimeError("could not place the blocks without overlap")
        placed.append(xy)
        # Yaw is kept within +-25 degrees: the parallel gripper does not rotate (CALVIN's does).
        blocks[colour] = (float(xy[0]), float(xy[1]), scene.BLOCK_HALF, float(rng.uniform(-0.44, 0.44)))
    return blocks
