"""A LeRobot processor step that hands the raw observation to the steering handle.

Why: LeRobot's preprocessor normalises images and state before the policy sees them, but the
dynamics model was trained on raw frames (uint8 / 255) and raw proprio. The raw observation exists
only inside the preprocessor pipeline, between batching/device placement and normalisation, so
that is where it is captured: :func:`add_observation_capture` inserts a
``CaptureRawObservationStep`` right before the pipeline's first normaliser step, and every
``preprocessor(obs)`` call then passes ``handle.observe(raw_observation)`` on its own. No extra call
is needed around ``select_action``.

``dynaguide.adapters.lerobot.attach(policy, factory, preprocessor=preprocessor)`` does this for you
and takes the step out again on ``detach``. The step is not registered with LeRobot's
``ProcessorStepRegistry``: it holds a live handle and must never be saved with the pipeline (detach
before ``preprocessor.save_pretrained``).
"""

from __future__ import annotations

from typing import Any

NORMALIZER_STEPS = ("NormalizerProcessorStep",)

_step_class: type | None = None


def capture_step_class() -> type:
    """The ``ProcessorStep`` subclass, built on first use so importing this module needs no LeRobot."""
    global _step_class
    if _step_class is None:
        from .lerobot_compat import lerobot_importing

        with lerobot_importing():
            from lerobot.processor.core import TransitionKey
            from lerobot.processor.pipeline import ProcessorStep

        class CaptureRawObservationStep(ProcessorStep):
            """Passes the observation, unchanged, to ``handle.observe`` (a shallow copy: later steps
            replace tensors, they do not modify them in place)."""

            def __init__(self, handle: Any) -> None:
                self.handle = handle

            def __call__(self, transition: Any) -> Any:
                observation = transition.get(TransitionKey.OBSERVATION)
                if isinstance(observation, dict):
                    self.handle.observe(dict(observation))
                return transition

            def transform_features(self, features: Any) -> Any:
                return features

        _step_class = CaptureRawObservationStep
    return _step_class


def add_observation_capture(preprocessor: Any, handle: Any) -> Any:
    """Insert the capture step before the first normaliser of ``preprocessor`` (at the end if it has none)."""
    steps = getattr(preprocessor, "steps", None)
    if not isinstance(steps, list):
        raise TypeError(
            f"preprocessor must be a LeRobot processor pipeline (with a list of steps, as make_pre_post_processors "
            f"returns); got {type(preprocessor).__name__}."
        )
    step = capture_step_class()(handle)
    position = next((i for i, s in enumerate(steps) if type(s).__name__ in NORMALIZER_STEPS), len(steps))
    steps.insert(position, step)
    return step


def remove_observation_capture(preprocessor: Any, step: Any) -> None:
    """Take ``step`` out of the pipeline again (a no-op if it is not there)."""
    steps = getattr(preprocessor, "steps", [])
    for i, s in enumerate(steps):
        if s is step:
            del steps[i]
            return
