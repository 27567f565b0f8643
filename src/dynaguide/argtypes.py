"""argparse value types that check a value at the command line, so a bad number is refused before any work.

Each raises ``argparse.ArgumentTypeError``; argparse then names the option: ``argument --rollouts:
must be an integer >= 1, got '-5'``.
"""

from __future__ import annotations

import argparse
import math


def _int(text: str, low: int, what: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer {what}, got {text!r}") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"must be an integer {what}, got {text!r}")
    return value


def positive_int(text: str) -> int:
    return _int(text, 1, ">= 1")


def nonneg_int(text: str) -> int:
    return _int(text, 0, ">= 0")


def threads(text: str) -> int:
    """torch CPU threads: 0 takes the cores the load average leaves free (``dynaguide.threads``)."""
    return _int(text, 0, ">= 0 (0: the free cores)")


def _float(text: str, ok, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a {what} number, got {text!r}") from None
    if not math.isfinite(value) or not ok(value):
        raise argparse.ArgumentTypeError(f"must be a {what} number, got {text!r}")
    return value


def finite_float(text: str) -> float:
    return _float(text, lambda v: True, "finite")


def nonneg_float(text: str) -> float:
    return _float(text, lambda v: v >= 0, "finite, >= 0")


def positive_float(text: str) -> float:
    return _float(text, lambda v: v > 0, "finite, > 0")
