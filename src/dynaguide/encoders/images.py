"""Image layout conversion between the environment/store boundary and the model boundary.

Two layouts exist in this library (docs/interfaces.md):

* store / environment: ``uint8`` ``(B, H, W, 3)`` (numpy or torch), values 0..255;
* model: ``float32`` ``(B, 3, H, W)`` torch tensor, values in ``[0, 1]``.

:func:`to_model_images` is the single door between the two. It refuses anything it would have to
guess about (a uint8 array in CHW order, a float array in HWC order, floats in 0..255, a single
unbatched frame) instead of silently transposing or rescaling, because a silently wrong layout
trains a model on garbage without any error. The float path keeps autograd intact, so gradients
can flow back to an input image.

:func:`resize_images` is a torch-only bilinear resize (torchvision is not usable here).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

# Float images may be a hair outside [0, 1] after arithmetic (e.g. a normalise/denormalise round
# trip); anything beyond this is a real range error (most often 0..255 floats).
RANGE_TOLERANCE = 1e-4


def _describe(x: Any) -> str:
    kind = "numpy array" if isinstance(x, np.ndarray) else "torch tensor"
    return f"{kind} of dtype {x.dtype} and shape {tuple(x.shape)}"


def to_accelerator(x: Any, device: torch.device | str | None) -> Any:
    """Raw env frames moved, as they are, to an accelerator ``device`` before any conversion (uint8 frames
    stay uint8: a quarter of float32's bytes to copy); to a GPU through pinned host memory, an asynchronous
    copy. For the CPU (or None: a weight-free model) ``x`` is returned untouched, so the conversion that
    follows sees, and validates, exactly what the caller gave."""
    device = None if device is None else torch.device(device)
    if device is None or device.type == "cpu" or not isinstance(x, (np.ndarray, torch.Tensor)):
        return x
    t = torch.as_tensor(x)
    if device.type == "cuda" and t.device.type == "cpu":
        return t.pin_memory().to(device, non_blocking=True)
    return t.to(device)


def to_model_images(x: np.ndarray | torch.Tensor) -> torch.Tensor:
    """Convert a batch of images to the model layout: ``float32 (B, 3, H, W)`` in ``[0, 1]``.

    Accepted inputs:

    * ``uint8 (B, H, W, 3)`` numpy array or torch tensor -> divided by 255 and permuted to CHW;
    * floating ``(B, 3, H, W)`` numpy array or torch tensor with values in ``[0, 1]`` -> cast to
      float32 (a float32 tensor is returned as is, so autograd through it keeps working).

    Torch tensors stay on their device. Everything else raises ``ValueError`` (``TypeError`` for
    objects that are not arrays) naming what was found and how to fix it.
    """
    if isinstance(x, np.ndarray):
        is_numpy = True
    elif isinstance(x, torch.Tensor):
        is_numpy = False
    else:
        raise TypeError(
            f"images must be a numpy array or torch tensor, got {type(x).__name__}; "
            "stack frames with np.stack(frames) into a uint8 (B, H, W, 3) array first."
        )
    what = _describe(x)
    if x.ndim != 4:
        hint = (
            " A single frame needs a batch axis: pass x[None]."
            if x.ndim == 3
            else " Expected uint8 (B, H, W, 3) or float (B, 3, H, W)."
        )
        raise ValueError(f"images must be 4-D (a batch), got a {x.ndim}-D {what}.{hint}")

    is_uint8 = x.dtype == np.uint8 if is_numpy else x.dtype == torch.uint8
    is_float = np.issubdtype(x.dtype, np.floating) if is_numpy else x.is_floating_point()

    if is_uint8:
        if x.shape[-1] != 3:
            if x.shape[1] == 3:
                raise ValueError(
                    f"uint8 images must be channel-last (B, H, W, 3), got {what}, which looks like "
                    "(B, 3, H, W). Either permute to (B, H, W, 3) (x.permute(0, 2, 3, 1) / "
                    "x.transpose(0, 2, 3, 1)) or pass float32 (B, 3, H, W) in [0, 1] (x / 255)."
                )
            raise ValueError(f"uint8 images must be (B, H, W, 3) RGB, got {what}: the last axis must have 3 channels.")
        t = torch.from_numpy(np.ascontiguousarray(x)) if is_numpy else x
        # uint8 0..255 HWC -> float32 0..1 CHW
        return t.permute(0, 3, 1, 2).to(torch.float32).div(255.0).contiguous()

    if is_float:
        if x.shape[1] != 3:
            if x.shape[-1] == 3:
                raise ValueError(
                    f"float images must be channel-first (B, 3, H, W), got {what}, which looks like "
                    "(B, H, W, 3). Permute with x.permute(0, 3, 1, 2) (torch) / x.transpose(0, 3, 1, 2) "
                    "(numpy), or pass the uint8 (B, H, W, 3) frames directly."
                )
            raise ValueError(f"float images must be (B, 3, H, W) RGB, got {what}: axis 1 must have 3 channels.")
        t = torch.from_numpy(np.ascontiguousarray(x)) if is_numpy else x
        t = t.to(torch.float32)
        with torch.no_grad():
            if not bool(torch.isfinite(t).all()):
                raise ValueError(f"images contain NaN or inf ({what}); fix the producer of these images.")
            if t.numel() > 0:
                lo, hi = float(t.min()), float(t.max())
                if lo < -RANGE_TOLERANCE or hi > 1.0 + RANGE_TOLERANCE:
                    hint = " They look like 0..255 values: divide by 255." if hi > 1.5 and lo >= 0 else ""
                    raise ValueError(
                        f"float images must lie in [0, 1], got values in [{lo:.4g}, {hi:.4g}] ({what}).{hint} "
                        "If they are normalised (e.g. ImageNet mean/std), undo the normalisation first."
                    )
        return t

    raise ValueError(
        f"images must be uint8 (B, H, W, 3) or float (B, 3, H, W) in [0, 1], got {what}; "
        "convert with x.astype(np.uint8) for 0..255 data or x.astype(np.float32) / 255 for floats."
    )


def resize_images(images: torch.Tensor, size: int | tuple[int, int], antialias: bool = True) -> torch.Tensor:
    """Bilinear resize of model-layout images ``(B, C, H, W)`` to ``size`` (int = square, or (h, w)).

    ``antialias=True`` low-pass filters when shrinking (what PIL / torchvision do), which matters for
    the pixel-art toy renders; it is differentiable. Returns the input unchanged if already sized.
    """
    if not isinstance(images, torch.Tensor) or images.ndim != 4:
        raise ValueError(
            f"resize_images expects a (B, C, H, W) tensor, got {type(images).__name__} "
            f"with shape {tuple(getattr(images, 'shape', ()))}; convert with to_model_images first."
        )
    h, w = (size, size) if isinstance(size, int) else tuple(size)
    if h <= 0 or w <= 0:
        raise ValueError(f"resize size must be positive, got {size}.")
    if images.shape[-2:] == (h, w):
        return images
    # align_corners=False is the pixel-centre convention used by PIL and torchvision.
    return F.interpolate(images, size=(h, w), mode="bilinear", align_corners=False, antialias=antialias)


def to_uint8_images(images: torch.Tensor) -> np.ndarray:
    """Inverse of :func:`to_model_images`: float ``(B, 3, H, W)`` in [0, 1] -> uint8 ``(B, H, W, 3)`` numpy."""
    if not isinstance(images, torch.Tensor) or images.ndim != 4 or images.shape[1] != 3:
        raise ValueError(
            f"to_uint8_images expects a float (B, 3, H, W) tensor, got shape {tuple(getattr(images, 'shape', ()))}."
        )
    x = images.detach().float().clamp(0.0, 1.0).mul(255.0).round().to(torch.uint8)
    return x.permute(0, 2, 3, 1).cpu().numpy()
