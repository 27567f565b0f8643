"""Make the pure-Python part of torchvision importable when its compiled ops cannot load.

Why: LeRobot imports torchvision at module level (ResNet backbones, image transforms, dataset
utilities). A torchvision wheel built for another torch variant (e.g. PyPI's CUDA build of 0.28.0
beside torch 2.13.0+cpu) fails at ``import torchvision`` with ``operator torchvision::nms does not
exist``: its ``_C`` extension does not load, which torchvision tolerates everywhere except in
``_meta_registrations``, where it registers fake (meta) kernels for ``torchvision::nms`` and
``torchvision::qnms`` *unconditionally*. Registering a fake kernel needs the operator's schema, and
only the missing ``_C`` would have defined it.

:func:`ensure_torchvision_importable` defines exactly those two schemas (as torchvision's C++ code
declares them) and nothing else, and only after loading ``_C`` the way torchvision does has failed.
Everything that does not need compiled kernels then works: ``torchvision.models.resnet18``,
``torchvision.transforms`` (v1 and v2). The compiled ops stay unavailable and say so:
``torchvision.ops.nms`` raises torchvision's own "Couldn't load custom C++ ops" error. With a
torchvision whose ``_C`` loads (the normal case) this module does nothing.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import sys
from pathlib import Path

import torch

# the schemas torchvision/csrc/ops/nms.cpp and quantized/cpu/qnms_kernel.cpp declare
SCHEMAS = {
    "nms": "nms(Tensor dets, Tensor scores, float iou_threshold) -> Tensor",
    "qnms": "qnms(Tensor dets, Tensor scores, float iou_threshold) -> Tensor",
}

_library: torch.library.Library | None = None  # kept alive: a Library's definitions vanish with it


def compiled_ops_load() -> bool | None:
    """Whether torchvision's ``_C`` extension loads (None when torchvision is not installed)."""
    spec = importlib.util.find_spec("torchvision")
    if spec is None or not spec.submodule_search_locations:
        return None
    if _has_op("nms"):
        return True
    for folder in spec.submodule_search_locations:
        for suffix in importlib.machinery.EXTENSION_SUFFIXES:
            candidate = Path(folder) / f"_C{suffix}"
            if candidate.is_file():
                try:
                    torch.ops.load_library(str(candidate))  # what torchvision.extension does
                except (ImportError, OSError):
                    return False
                return _has_op("nms")
    return False


def ensure_torchvision_importable() -> bool:
    """Import torchvision, defining the nms/qnms schemas first if (and only if) its compiled ops cannot load.

    Returns True when torchvision is importable afterwards, False when it is not installed. Errors
    other than the missing-operator one propagate unchanged.
    """
    global _library
    if "torchvision" in sys.modules:
        return True
    loads = compiled_ops_load()
    if loads is None:
        return False
    if not loads:
        missing = [name for name in SCHEMAS if not _has_op(name)]
        if missing:
            _library = torch.library.Library("torchvision", "FRAGMENT")
            for name in missing:
                _library.define(SCHEMAS[name])
    import torchvision  # noqa: F401

    return True


def _has_op(name: str) -> bool:
    try:
        torch._C._dispatch_find_schema_or_throw(f"torchvision::{name}", "")
    except RuntimeError:
        return False
    return True
