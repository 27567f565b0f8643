"""Random and adversarial play that checks the scene cannot be broken.

A policy under guidance can send any action. ``random_episode`` drives the hand like such a policy
would (uniform random actions, or a P-controller to random waypoints, many of them at or inside a
part, with random gripper commands) and records what matters for trusting a rollout's label:

- whether every state was valid (``PlayTableEnv.valid``),
- the largest part values, finger gap and hand tilt it reached,
- every behaviour event that fired while the hand was far from the thing that moved (a finger
  hooked in a part from a distance, a part pushed by a broken hand): ``far_events``.

The tests run a few hundred of these episodes; the figures in docs/playtable.md come from them.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from . import scene
from .config import BLOCK_COLOURS
from .env import PlayTableEnv

# The geoms each behaviour moves (its event is credible only if the hand was close to one of them).
_PART_BODIES = {"button": "button", "switch": "switch", "drawer": "drawer", "door": "door"}
_HAND_GEOMS = ("palm", "wrist", "finger_left", "finger_right")
FAR_DISTANCE = 0.05  # metres between the hand's surface and the moved part's surface


@dataclasses.dataclass
class StressReport:
    episodes: int = 0
    steps: int = 0
    invalid_episodes: int = 0
    far_events: list[tuple[int, int, str, float]] = dataclasses.field(
        default_factory=list
    )  # (episode, t, behaviour, distance)
    events: int = 0
    max_values: dict[str, float] = dataclasses.field(default_factory=dict)
    min_values: dict[str, float] = dataclasses.field(default_factory=dict)

    def note(self, name: str, value: float) -> None:
        self.max_values[name] = max(self.max_values.get(name, -np.inf), value)
        self.min_values[name] = min(self.min_values.get(name, np.inf), value)


def _moved_geoms(env: PlayTableEnv, behaviour: str) -> list[int]:
    m = env.model
    if behaviour.startswith("lift_"):
        return [m.geom(f"block_{behaviour.removeprefix('lift_')}").id]
    body = m.body(_PART_BODIES[behaviour.split("_")[0]]).id
    return [g for g in range(m.ngeom) if m.geom_bodyid[g] == body]


def hand_distance(env: PlayTableEnv, geoms: list[int], distmax: float = 0.3) -> float:
    """Smallest distance between the hand's surface and any of ``geoms`` (capped at ``distmax``)."""
    m, d = env.model, env.data
    hand = [m.geom(name).id for name in _HAND_GEOMS]
    return min(mujoco.mj_geomDistance(m, d, h, g, distmax, None) for h in hand for g in geoms)


def _waypoint(env: PlayTableEnv, rng: np.random.Generator) -> np.ndarray:
    """Half uniform in the workspace, half at or into a part or block (where breaking happens)."""
    low, high = np.array(scene.WORKSPACE_LOW), np.array(scene.WORKSPACE_HIGH)
    if rng.random() < 0.5:
        return rng.uniform(low, high)
    things = ["button", "switch", "drawer", "door", *[f"block_{c}" for c in BLOCK_COLOURS]]
    thing = things[rng.integers(len(things))]
    centre = (
        env.block_position(thing.removeprefix("block_")) if thing.startswith("block_") else env.handle_position(thing)
    )
    return np.clip(centre + rng.normal(0.0, 0.05, 3), low, high)


def random_episode(
    env: PlayTableEnv,
    seed: int,
    kind: str = "waypoints",
    steps: int = 200,
    report: StressReport | None = None,
    episode: int = 0,
) -> StressReport:
    """One random episode from ``env.reset(seed)`` (physics only); results go into ``report``.

    kind: "waypoints" (P-control at full speed to random waypoints, random gripper) or "uniform"
    (i.i.d. actions in [-1, 1]^4).
    """
    if kind not in ("waypoints", "uniform"):
        raise ValueError(f"kind must be 'waypoints' or 'uniform', got {kind!r}")
    report = report if report is not None else StressReport()
    rng = np.random.default_rng([seed, 7])
    env.reset(seed=seed)
    target, gripper, leg = env.tcp, 0.0, 0
    ok = True
    for t in range(steps):
        if kind == "uniform":
            action = rng.uniform(-1.0, 1.0, 4)
        else:
            if leg <= 0 or np.linalg.norm(target - env.tcp) < 0.01:
                target, leg = _waypoint(env, rng), int(rng.integers(8, 40))
                gripper = float(rng.choice([-1.0, 1.0, rng.uniform(-1, 1)]))
            if rng.random() < 0.05:  # slam the fingers now and then
                gripper = -gripper
            action = np.append(np.clip(3.0 * (target - env.tcp) / env.config.action_scale, -1, 1), gripper)
            leg -= 1
        behaviour = env.step_free(action)
        report.steps += 1
        ok &= env.valid
        for name in ("switch", "drawer", "door", "button"):
            report.note(name, env.part_value(name))
        report.note("finger_gap", env.finger_opening())
        report.note("tilt_deg", env.tilt_degrees())
        for c in BLOCK_COLOURS:
            report.note("block_z", float(env.block_position(c)[2]))
        if behaviour is not None:
            report.events += 1
            distance = hand_distance(env, _moved_geoms(env, behaviour))
            if distance > FAR_DISTANCE:
                report.far_events.append((episode, t, behaviour, distance))
    report.episodes += 1
    report.invalid_episodes += int(not ok)
    return report
