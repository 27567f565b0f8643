"""Continuous play streams (several behaviours back to back, no reset) and their segmenter.

``run_stream`` chains scripted behaviours, each drawn among those feasible in the current state
(a part at one extreme can only go to the other; a lifted block is put back down so the next
behaviour starts from a tidy table). ``segment_stream`` then cuts the recorded stream into
single-behaviour segments using the state detectors only, the way CALVIN's play data is labelled
with privileged ``scene_obs``:

- every detected behaviour event at step t_k (a part crossing its midpoint, a block becoming
  lifted) is one segment;
- the segment ends at the behaviour's outcome frame (``outcome.outcome_step``, the same convention
  as an episode's last frame and the demo-final goal images: the outcome has settled and, for a
  part, the hand has released it and retreated). Ends are capped at ``max_tail`` steps after t_k
  and before the next event; a segment that reaches the cap ends there;
- the segment starts right after the previous one ends (the approach belongs to the behaviour);
- what remains after the last segment is a "none" segment when it is at least ``min_none_length``
  steps long, and is dropped otherwise.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .behaviours import PART_OF_BEHAVIOUR, STATE_DIM, behaviour_events
from .config import BEHAVIOURS, NONE
from .env import PlayTableEnv
from .experts import run_expert
from .outcome import OutcomeConfig, outcome_step


@dataclasses.dataclass(frozen=True)
class Segment:
    start: int  # first step (inclusive)
    end: int  # last step (inclusive)
    label: str  # behaviour, or "none"

    def __len__(self) -> int:
        return self.end - self.start + 1


@dataclasses.dataclass
class SegmenterConfig:
    outcome: OutcomeConfig = dataclasses.field(default_factory=OutcomeConfig)
    """When a behaviour's outcome frame is reached (settled, hand clear): see ``outcome.py``."""
    max_tail: int = 40
    """A segment never ends later than this many steps after its event (the release and retreat of
    a part take 10-25 steps)."""
    min_none_length: int = 8
    """A trailing stretch without a behaviour becomes a "none" segment only if at least this long."""
    lift_height: float = 0.04


def segment_stream(states: np.ndarray, config: SegmenterConfig | None = None) -> list[Segment]:
    """Cut a stream of scene states (T, STATE_DIM) — ``obs["state"]`` — into labelled segments."""
    cfg = config or SegmenterConfig()
    states = np.asarray(states, dtype=np.float64)
    if states.ndim != 2 or states.shape[1] != STATE_DIM:
        raise ValueError(f"states must have shape (T, {STATE_DIM}) (obs['state'] over a stream), got {states.shape}")
    T = len(states)
    events = behaviour_events(states, cfg.lift_height)
    segments: list[Segment] = []
    start = 0
    for k, (t_event, behaviour) in enumerate(events):
        if t_event < start:  # two behaviours at the same step (or inside the previous tail): skip the later
            continue
        next_event = events[k + 1][0] if k + 1 < len(events) else T
        cap = min(t_event + cfg.max_tail, max(next_event - 1, t_event), T - 1)
        end = outcome_step(states, t_event, behaviour, last=cap, config=cfg.outcome)
        end = cap if end is None else end
        segments.append(Segment(start, end, behaviour))
        start = end + 1
    if T - start >= cfg.min_none_length:
        segments.append(Segment(start, T - 1, NONE))
    return segments


def feasible_behaviours(env: PlayTableEnv) -> list[str]:
    """Behaviours possible from the current state (the part is on the "before" side of its midpoint)."""
    feasible = []
    for behaviour in BEHAVIOURS:
        if behaviour in PART_OF_BEHAVIOUR:
            part, midpoint, direction = PART_OF_BEHAVIOUR[behaviour]
            if (env.part_value(part) - midpoint) * direction < 0:
                feasible.append(behaviour)
        else:
            feasible.append(behaviour)
    return feasible


def run_stream(
    env: PlayTableEnv, rng: np.random.Generator, num_behaviours: int, max_steps_per_behaviour: int = 200
) -> dict:
    """Record ``num_behaviours`` scripted behaviours back to back from the env's current state.

    Returns ``actions`` (T, 4), ``obs`` (dict of (T, ...)), ``states`` (T, S) and ``commanded``
    (list of (start step, behaviour) of each script).
    """
    if num_behaviours < 1:
        raise ValueError(f"num_behaviours must be >= 1, got {num_behaviours}")
    parts: list[dict] = []
    commanded: list[tuple[int, str]] = []
    t = 0
    previous = None
    for _ in range(num_behaviours):
        choices = [b for b in feasible_behaviours(env) if b != previous]
        behaviour = str(rng.choice(choices))
        result = run_expert(
            env,
            behaviour,
            rng,
            max_steps=max_steps_per_behaviour,
            record=True,
            place_after_lift=True,
            stop_at_outcome=False,
        )
        commanded.append((t, behaviour))
        t += result["steps"]
        parts.append(result)
        previous = behaviour
    return {
        "actions": np.concatenate([p["actions"] for p in parts]),
        "obs": {k: np.concatenate([p["obs"][k] for p in parts]) for k in parts[0]["obs"]},
        "states": np.concatenate([p["states"] for p in parts]),
        "commanded": commanded,
    }
