"""What every adapter shares: reversible instance-level patches and a shape-checking guide wrapper.

Patches are set on one object's ``__dict__`` only (never on its class), so other policies in the
process are untouched, and removing them makes attribute lookup fall back to the class again: the
object is bit-for-bit what it was.
"""

from __future__ import annotations

import contextlib
import types
import weakref
from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar, Iterator

import torch

from ..guidance.dynaguide import DynaGuide
from ..guidance.guide import Guide
from ..guidance.sampler import SamplerConfig, Trace
from ..guidance.parameterization import PREDICTION_TYPES
from .errors import (
    ActionShapeMismatchError,
    AlreadySteeredError,
    FlowMatchingPolicyError,
    UnsupportedPredictionTypeError,
)

_MISSING = object()


class InstancePatches:
    """A set of methods bound onto single instances, undone in reverse order by :meth:`restore`."""

    def __init__(self) -> None:
        self._saved: list[tuple[Any, str, Any]] = []

    def bind(self, obj: Any, name: str, function: Callable[..., Any]) -> None:
        """Set ``obj.name = function`` bound to ``obj`` (``types.MethodType``), remembering what was there."""
        self._saved.append((obj, name, obj.__dict__.get(name, _MISSING)))
        # object.__setattr__: nn.Module.__setattr__ would be fine too, but this keeps it a plain attribute
        object.__setattr__(obj, name, types.MethodType(function, obj))

    def restore(self) -> None:
        while self._saved:
            obj, name, previous = self._saved.pop()
            if previous is _MISSING:
                obj.__dict__.pop(name, None)
            else:  # someone else had an instance attribute there before us: put theirs back
                obj.__dict__[name] = previous


@dataclass(eq=False)
class SteeringHandle:
    """What every adapter's ``attach`` returns: what is steered, with what, and what the last chunk did.

    Attributes:
        policy: the steered policy instance.
        guide_factory: called once per chunk with the raw observation; returns a Guide or None
            (None samples that chunk unguided).
        sampler_config: K levels, M repeats and the repeat mode used for every chunk.
        record_trace: keep the per-step :class:`~dynaguide.guidance.Trace` of the last chunk.
        last_guide: the guide the factory returned for the last chunk (None if unguided).
        last_trace: that chunk's trace when ``record_trace``.
        chunks_sampled: how many chunks went through the guided loop since ``attach``.
    """

    # each adapter keeps its own registry of steered instances (weak: a dropped policy is forgotten)
    registry: ClassVar["weakref.WeakKeyDictionary[Any, SteeringHandle]"]

    policy: Any
    guide_factory: Callable[[Any], Any]
    sampler_config: SamplerConfig
    record_trace: bool = False
    last_guide: Guide | None = None
    last_trace: Trace | None = None
    chunks_sampled: int = 0
    _patches: InstancePatches = field(default_factory=InstancePatches, repr=False)

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.registry = weakref.WeakKeyDictionary()

    @property
    def attached(self) -> bool:
        return self.registry.get(self.policy) is self

    @classmethod
    def check_not_steered(cls, policy: Any) -> None:
        if policy in cls.registry:
            raise AlreadySteeredError(
                f"this {type(policy).__name__} is already steered; call detach(handle) before attaching again."
            )

    def register(self) -> None:
        self.registry[self.policy] = self

    def release(self) -> None:
        """Undo every patch and forget the policy: it is bit-for-bit what it was before ``attach``."""
        self._patches.restore()
        if self.registry.get(self.policy) is self:
            del self.registry[self.policy]


def as_guide_factory(guide_factory: Any) -> Callable[[Any], Any]:
    """Accept a factory ``(observation) -> Guide | None`` or one fixed Guide (anything with ``scale``)."""
    if hasattr(guide_factory, "scale") and callable(guide_factory):
        fixed_guide = guide_factory
        return lambda observation: fixed_guide
    if not callable(guide_factory):
        raise TypeError(
            f"guide_factory must be callable (observation -> Guide | None); got {type(guide_factory).__name__}."
        )
    return guide_factory


def default_sampler_config(guide_factory: Any, num_inference_steps: int) -> SamplerConfig:
    """The sampler settings when ``attach`` is given none: a DynaGuide's own (K, M, mode of its
    GuidanceConfig), else the policy's K with one repeat (plain guided DDIM/DDPM)."""
    if isinstance(guide_factory, DynaGuide):
        return guide_factory.sampler_config(num_inference_steps)
    return SamplerConfig(num_inference_steps=int(num_inference_steps))


def recording_method(original: Callable[..., Any], handle: Any, attribute: str) -> Callable[..., Any]:
    """A replacement method that exposes its first argument as ``handle.<attribute>`` during the call."""

    def method(self, first, *args, **kwargs):
        setattr(handle, attribute, first)
        try:
            return original(first, *args, **kwargs)
        finally:
            setattr(handle, attribute, None)

    return method


@contextlib.contextmanager
def attached(attach: Callable[..., Any], detach: Callable[[Any], None], *args: Any, **kwargs: Any) -> Iterator[Any]:
    """``with``-form of an adapter's attach/detach pair: detaches on exit, errors included."""
    handle = attach(*args, **kwargs)
    try:
        yield handle
    finally:
        detach(handle)


def check_diffusion_scheduler(scheduler: Any, owner: str) -> str:
    """The scheduler must be a diffusers DDPM/DDIM one whose output the sampler can convert; returns its prediction type."""
    if scheduler is None or not hasattr(scheduler, "alphas_cumprod"):
        found = "no noise_scheduler" if scheduler is None else f"a {type(scheduler).__name__} without alphas_cumprod"
        raise FlowMatchingPolicyError(
            f"{owner} has {found}: that is a flow-matching (or other non-DDPM) sampler; guidance needs a "
            "diffusers DDPMScheduler/DDIMScheduler."
        )
    return check_scheduler_prediction_type(scheduler, f"{owner}'s {type(scheduler).__name__}")


def check_scheduler_prediction_type(scheduler: Any, where: str) -> str:
    prediction_type = getattr(getattr(scheduler, "config", None), "prediction_type", None)
    if prediction_type not in PREDICTION_TYPES:
        raise UnsupportedPredictionTypeError(
            f"{where} uses prediction_type={prediction_type!r}; guidance converts the model output to ε "
            f"and back, which is defined for {PREDICTION_TYPES} only."
        )
    return prediction_type


class CheckedGuide:
    """Wraps a guide so that a chunk the guide's model cannot take fails with a message naming both shapes.

    If the guide (or its objective) declares ``action_dim`` (and optionally ``horizon``), the chunk that
    reaches it after its ``action_transform`` is checked against them before the first call. Shape
    errors raised inside the objective are re-raised as :class:`ActionShapeMismatchError` too.
    """

    def __init__(self, guide: Guide, chunk_description: str) -> None:
        self.guide = guide
        self.chunk_description = chunk_description
        self._checked = False

    @property
    def scale(self) -> float:
        return self.guide.scale

    def __call__(self, x_t: torch.Tensor, t: int) -> torch.Tensor:
        if not self._checked:
            self._check_declared_shape(x_t)
            self._checked = True
        try:
            return self.guide(x_t, t)
        except (RuntimeError, ValueError) as err:
            text = str(err)
            if isinstance(err, ActionShapeMismatchError) or not any(w in text for w in ("shape", "size", "dim")):
                raise
            raise ActionShapeMismatchError(
                f"the guide failed on a chunk of shape {tuple(x_t.shape)} ({self.chunk_description}); "
                f"after its action_transform the model sees {self._seen_shape(x_t)}. If the dynamics model "
                f"was trained on another action dimension or chunk length, fix action_transform. Cause: {text}"
            ) from err

    def _seen_shape(self, x_t: torch.Tensor) -> tuple[int, ...] | str:
        transform = getattr(self.guide, "action_transform", None)
        if transform is None:
            return tuple(x_t.shape)
        try:
            with torch.no_grad():
                return tuple(transform(x_t).shape)
        except Exception as err:
            return f"<action_transform failed: {err}>"

    def _check_declared_shape(self, x_t: torch.Tensor) -> None:
        holders = (self.guide, getattr(self.guide, "objective", None))
        action_dim = next((h.action_dim for h in holders if getattr(h, "action_dim", None)), None)
        horizon = next((h.horizon for h in holders if getattr(h, "horizon", None)), None)
        if action_dim is None and horizon is None:
            return
        seen = self._seen_shape(x_t)
        if isinstance(seen, str):
            raise ActionShapeMismatchError(f"cannot check the guide's action shape: {seen}")
        if action_dim is not None and seen[-1] != action_dim:
            raise ActionShapeMismatchError(
                f"the guide expects action_dim={action_dim} but receives chunks of shape {seen} "
                f"({self.chunk_description}): the dynamics model was trained on another action space; "
                "map the policy's actions into it with action_transform."
            )
        if horizon is not None and len(seen) >= 3 and seen[-2] != horizon:
            raise ActionShapeMismatchError(
                f"the guide expects chunks of {horizon} steps but receives shape {seen} "
                f"({self.chunk_description}): slice the executed window in action_transform."
            )
