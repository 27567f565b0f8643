"""Import LeRobot 0.4.x beside this project's newer torch/transformers, without changing either.

Why: the lean, ``--no-deps`` LeRobot install (requirements-lerobot.txt) meets two import-time
problems that have nothing to do with the diffusion policy or the datasets:

- torchvision: a wheel whose compiled ops do not load beside this torch fails at import;
  :func:`dynaguide.torchvision_compat.ensure_torchvision_importable` fixes that (and does
  nothing when the ops load).
- transformers >= 5 breaks lerobot 0.4's groot config dataclass at import (lerobot 0.4 pins
  transformers < 5). Diffusion policies and datasets never use transformers, so while LeRobot is
  being imported it is told transformers is absent (``lerobot.utils.import_utils._transformers_available``);
  the flag is put back afterwards.

Every dynaguide code path that imports LeRobot (``train-dynamics``, the processor hook, the eval
command, the tests) goes through :func:`import_lerobot`. The steering adapter itself
(:mod:`dynaguide.adapters.lerobot`) imports nothing from LeRobot.
"""

from __future__ import annotations

import contextlib
import importlib
from types import ModuleType
from typing import Iterator

from ..torchvision_compat import ensure_torchvision_importable

INSTALL_HINT = "install it with `pip install --no-deps -r requirements-lerobot.txt` (see docs/lerobot.md)"


@contextlib.contextmanager
def lerobot_importing() -> Iterator[None]:
    """A context in which ``import lerobot...`` works with this project's torch and transformers."""
    ensure_torchvision_importable()
    try:
        import lerobot.utils.import_utils as lerobot_imports
    except ImportError as error:
        raise ImportError(f"this needs LeRobot (lerobot 0.4.x): {INSTALL_HINT}. ({error})") from error
    saved = lerobot_imports._transformers_available
    try:
        import transformers

        if int(transformers.__version__.split(".")[0]) >= 5:
            lerobot_imports._transformers_available = False
    except ImportError:
        pass
    try:
        yield
    finally:
        lerobot_imports._transformers_available = saved


def import_lerobot(name: str) -> ModuleType:
    """``importlib.import_module(name)`` for a ``lerobot.*`` module, inside :func:`lerobot_importing`."""
    with lerobot_importing():
        return importlib.import_module(name)
