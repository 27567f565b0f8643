"""Scripted experts: one waypoint script per behaviour, with per-episode variation and action noise.

Every script is a list of ``Waypoint`` s built from the scene at the moment the expert starts
(handle and block positions), so the same expert also works in the middle of a play stream. A
proportional controller drives the tool centre point to each waypoint in turn:

    a_xyz = clip(gain * (p_waypoint - p_tcp) / action_scale, -1, 1) + noise

and a waypoint is passed when the TCP is within its tolerance (or after ``max_steps`` steps, so a
blocked script keeps moving instead of stalling). Articulated parts use one primitive: hover above
the handle, descend with open fingers, close around it, move it past its other extreme, release and
retreat. The button is pressed with closed fingers; blocks are grasped and lifted.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from . import scene
from .config import BEHAVIOURS, BLOCK_COLOURS
from .env import PlayTableEnv
from .outcome import outcome_step

OPEN, CLOSED = -1.0, 1.0
# Fingers for descending onto a block: gap 8.3 cm (> the 6.6 cm x-extent of a block at 25 deg yaw)
# with the outer faces 5.4 cm from the TCP, so the fingers clear the neighbouring blocks.
PREGRASP = -0.8
# Detour via-points stay in this box (see ``_plan``).
VIA_LOW = (-0.25, -0.25, 0.14)
VIA_HIGH = (0.25, 0.10, 0.28)


@dataclasses.dataclass
class Waypoint:
    position: np.ndarray  # TCP target xyz
    gripper: float  # -1 open .. +1 closed, held while travelling to this waypoint
    tolerance: float = 0.01  # metres; the waypoint is reached inside this radius
    hold: int = 0  # extra steps to stay once reached (grasp settling, button press)
    max_steps: int = 45  # give up on this waypoint after this many steps
    noise: float = 1.0  # multiplier of the expert's action noise on this leg


@dataclasses.dataclass
class ExpertConfig:
    action_noise: float = 0.08
    """Std of the Gaussian noise added to the xyz action on transit legs (fraction of full scale)."""
    gain_range: tuple[float, float] = (0.7, 1.0)
    """Per-episode proportional gain (speed variation between demonstrations)."""
    hover_range: tuple[float, float] = (0.06, 0.11)
    """Height above a handle at which the gripper lines up before descending."""
    via_point_probability: float = 0.5
    """Chance of a random detour waypoint before the approach (trajectory diversity)."""
    retreat_steps: int = 3
    """Idle steps after the script so the final frame shows the settled outcome."""
    lift_decoy_probability: float = 0.0
    """Chance that a lift first lines up over a wrong spot, 3–7 cm beside the block at hover height, and
    then corrects sideways before descending: demonstrations of recovering from a misaligned approach,
    which the plain demos never show (their approach is aligned before the hand comes low; the DART
    argument). 0 (default) draws nothing, so the default demonstrations are unchanged."""


class ScriptedExpert:
    """Waypoint expert for one behaviour. Call ``act(env)`` each step until ``finished``."""

    def __init__(
        self,
        behaviour: str,
        rng: np.random.Generator,
        config: ExpertConfig | None = None,
        place_after_lift: bool = False,
    ):
        if behaviour not in BEHAVIOURS:
            raise ValueError(f"no expert for {behaviour!r}; experts exist for {BEHAVIOURS}")
        self.behaviour = behaviour
        self.place_after_lift = place_after_lift  # play streams put a lifted block back down
        self.rng = rng
        self.config = config or ExpertConfig()
        self.gain = float(rng.uniform(*self.config.gain_range))
        self.waypoints: list[Waypoint] | None = None
        self._index = 0
        self._steps_on_leg = 0
        self._held = 0
        self._idle = 0

    @property
    def finished(self) -> bool:
        return (
            self.waypoints is not None
            and self._index >= len(self.waypoints)
            and self._idle >= self.config.retreat_steps
        )

    # ------------------------------------------------------------------ scripts
    def _plan(self, env: PlayTableEnv) -> list[Waypoint]:
        rng, cfg = self.rng, self.config
        tcp = env.tcp
        legs: list[Waypoint] = []
        if rng.random() < cfg.via_point_probability:
            via = tcp + np.array([rng.uniform(-0.06, 0.06), rng.uniform(-0.05, 0.05), rng.uniform(-0.02, 0.04)])
            # Keep detours in the free space over the front of the table: above every front fixture
            # and the open drawer, and clear of the cabinet door and the drawer housing (y < 0.1).
            via = np.clip(via, VIA_LOW, VIA_HIGH)
            legs.append(Waypoint(via, OPEN, tolerance=0.03))
        b = self.behaviour
        if b.startswith("lift_"):
            return legs + self._lift_plan(env, b.removeprefix("lift_"))
        if b.startswith("button_"):
            return legs + self._button_plan(env)
        part = b.split("_")[0]
        handle = env.handle_position(part)
        # (direction of motion, value of the part's other extreme) per behaviour
        direction, end_value = {
            "switch_on": (np.array([1.0, 0, 0]), scene.SWITCH_RANGE),
            "switch_off": (np.array([-1.0, 0, 0]), 0.0),
            "drawer_open": (np.array([0, -1.0, 0]), scene.DRAWER_RANGE),
            "drawer_close": (np.array([0, 1.0, 0]), 0.0),
            "door_right": (np.array([1.0, 0, 0]), scene.DOOR_RANGE),
            "door_left": (np.array([-1.0, 0, 0]), 0.0),
        }[b]
        # Move the handle exactly to the other extreme: the hand is force-limited, so a target past
        # the stop would only make it push against the stop until the leg times out.
        remaining = abs(end_value - env.part_value(part))
        grasp = handle + np.array([rng.uniform(-0.002, 0.002), rng.uniform(-0.003, 0.003), rng.uniform(-0.008, 0.004)])
        hover = grasp + np.array([0, 0, rng.uniform(*cfg.hover_range)])
        goal = grasp + direction * remaining
        release_up = goal + np.array([0, 0, rng.uniform(*cfg.hover_range)])
        return legs + [
            Waypoint(hover, OPEN, tolerance=0.012),
            Waypoint(grasp, OPEN, tolerance=0.006, noise=0.2),
            Waypoint(grasp, CLOSED, tolerance=0.01, hold=4, noise=0.0),
            Waypoint(goal, CLOSED, tolerance=0.008, max_steps=30, noise=0.2),
            Waypoint(goal, OPEN, tolerance=0.05, hold=2, noise=0.0),
            Waypoint(release_up, OPEN, tolerance=0.02),
        ]

    def _button_plan(self, env: PlayTableEnv) -> list[Waypoint]:
        rng, cfg = self.rng, self.config
        top = env.handle_position("button") + np.array([rng.uniform(-0.008, 0.008), rng.uniform(-0.008, 0.008), 0])
        hover = top + np.array([0, 0, rng.uniform(*cfg.hover_range)])
        press = top - np.array([0, 0, scene.BUTTON_TRAVEL + 0.008])
        return [
            Waypoint(hover, CLOSED, tolerance=0.012),
            Waypoint(press, CLOSED, tolerance=0.004, hold=2, max_steps=12, noise=0.0),
            Waypoint(hover, CLOSED, tolerance=0.02),
        ]

    def _lift_plan(self, env: PlayTableEnv, colour: str) -> list[Waypoint]:
        rng = self.rng
        block = env.block_position(colour)
        grasp = block + np.array(
            [rng.uniform(-0.003, 0.003), rng.uniform(-0.004, 0.004), -0.012 + rng.uniform(-0.003, 0.003)]
        )
        hover = grasp + np.array([0, 0, rng.uniform(0.08, 0.12)])
        lifted = grasp + np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), rng.uniform(0.08, 0.12)])
        legs = []
        p = self.config.lift_decoy_probability
        if p and rng.random() < p:
            angle, offset = rng.uniform(0, 2 * np.pi), rng.uniform(0.03, 0.07)
            decoy = hover + offset * np.array([np.cos(angle), np.sin(angle), 0.0])
            legs.append(Waypoint(decoy, PREGRASP, tolerance=0.012))
        legs += [
            Waypoint(hover, PREGRASP, tolerance=0.012),
            Waypoint(grasp, PREGRASP, tolerance=0.006, noise=0.2),
            Waypoint(grasp, CLOSED, tolerance=0.01, hold=4, noise=0.0),
            Waypoint(lifted, CLOSED, tolerance=0.015, hold=1, noise=0.3),
            # Hold the block still in the air: its outcome frame (outcome.py) needs it settled,
            # also in a play stream, where the block is put down again right after.
            Waypoint(lifted, CLOSED, tolerance=0.003, hold=2, max_steps=8, noise=0.0),
        ]
        if self.place_after_lift:
            spot = free_block_spot(env, colour, rng)
            down = np.array([spot[0], spot[1], grasp[2] + 0.004])
            legs += [
                Waypoint(down + np.array([0, 0, 0.08]), CLOSED, tolerance=0.015, noise=0.3),
                Waypoint(down, CLOSED, tolerance=0.008, noise=0.0),
                Waypoint(down, OPEN, tolerance=0.05, hold=2, noise=0.0),
                Waypoint(down + np.array([0, 0, 0.1]), OPEN, tolerance=0.02),
            ]
        return legs

    # ------------------------------------------------------------------ control
    def act(self, env: PlayTableEnv) -> np.ndarray:
        """Action for the current state of ``env`` (plans on the first call)."""
        if self.waypoints is None:
            self.waypoints = self._plan(env)
        if self._index >= len(self.waypoints):
            self._idle += 1
            last_gripper = self.waypoints[-1].gripper if self.waypoints else OPEN
            return np.array([0.0, 0.0, 0.0, last_gripper], np.float32)
        wp = self.waypoints[self._index]
        error = wp.position - env.tcp
        action = np.empty(4, np.float32)
        action[:3] = np.clip(self.gain * error / env.config.action_scale, -1.0, 1.0)
        action[:3] += self.rng.normal(0.0, self.config.action_noise * wp.noise, 3)
        action[:3] = np.clip(action[:3], -1.0, 1.0)
        action[3] = wp.gripper
        self._steps_on_leg += 1
        reached = np.linalg.norm(error) < wp.tolerance
        if reached or self._steps_on_leg >= wp.max_steps:
            if reached and self._held < wp.hold:
                self._held += 1
            else:
                self._index += 1
                self._steps_on_leg = 0
                self._held = 0
        return action


def free_block_spot(env: PlayTableEnv, colour: str, rng: np.random.Generator) -> np.ndarray:
    """A spot (x, y) in the block region clear of the other blocks, to put ``colour`` down."""
    others = [env.block_position(c)[:2] for c in BLOCK_COLOURS if c != colour]
    for _ in range(200):
        xy = np.array([rng.uniform(*scene.BLOCK_REGION_X), rng.uniform(*scene.BLOCK_REGION_Y)])
        if all(np.linalg.norm(xy - o) >= scene.BLOCK_MIN_DISTANCE for o in others):
            return xy
    return env.block_position(colour)[:2]  # pragma: no cover - the region is far from full


def run_expert(
    env: PlayTableEnv,
    behaviour: str,
    rng: np.random.Generator,
    max_steps: int = 160,
    record: bool = False,
    config: ExpertConfig | None = None,
    place_after_lift: bool = False,
    stop_at_outcome: bool = True,
) -> dict:
    """Run one scripted demonstration from the env's current state (the env is not reset here).

    Detection does not end the script (the demo continues to its outcome) even when the env is
    configured to stop at the first behaviour. With ``stop_at_outcome`` (episodes) the demo ends at
    the outcome frame of its behaviour (``outcome.outcome_step``: settled, hand released and clear),
    which is then its last recorded observation; a demo whose first behaviour is not the commanded
    one runs to the end of its script. Play streams pass False and keep the whole script.

    Returns a dict with ``detected`` (first behaviour or "none"), ``steps`` and ``outcome`` (index
    of the outcome frame, or None) and, with ``record``, ``actions`` (T, 4), ``obs`` (dict of
    (T, ...) arrays: the observation *before* each action), ``states`` (T, S) simulator states
    (float32), ``final_obs`` / ``final_state`` (the last frame: the outcome frame when there is
    one, else the state after the last action; ``final_state`` is the exact float64 sim state).
    """
    expert = ScriptedExpert(behaviour, rng, config, place_after_lift=place_after_lift)
    first: str | None = None
    t_first = 0
    scene_states = [env.scene_state()]  # scene_states[k]: before action k (k = steps: now)
    actions, obs_list, states = [], [], []
    obs = env.observation() if record else None
    steps = 0
    end: int | None = None
    while steps < max_steps:
        if stop_at_outcome and first == behaviour and steps > t_first:
            # Only frames with a recorded action can end the demo (obs[k] is before action k).
            end = outcome_step(np.stack(scene_states), t_first, behaviour, last=steps - 1)
            if end is not None:
                break
        if expert.finished and not (stop_at_outcome and first == behaviour):
            break
        action = expert.act(env)
        if record:
            actions.append(action)
            obs_list.append(obs)
            states.append(env.get_sim_state())
        found = env.step_free(action)
        scene_states.append(env.scene_state())
        if found is not None and first is None:
            first, t_first = found, steps + 1
        if record:
            obs = env.observation()
        steps += 1
    result = {"detected": first or "none", "steps": steps if end is None else end + 1, "outcome": end}
    if record:
        n = result["steps"]
        result["actions"] = np.stack(actions[:n]).astype(np.float32)
        result["obs"] = {k: np.stack([o[k] for o in obs_list[:n]]) for k in obs_list[0]}
        result["states"] = np.stack(states[:n]).astype(np.float32)
        if end is None:
            result["final_obs"], result["final_state"] = obs, env.get_sim_state()
        else:
            result["final_obs"], result["final_state"] = obs_list[end], states[end]
    return result
