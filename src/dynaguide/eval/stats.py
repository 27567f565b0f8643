"""Behaviour distributions with standard errors, as the paper reports them (docs/results.md).

For label ``l`` and seed group ``s`` (e.g. one independently trained base policy) with ``n_s``
rollouts, the per-seed fraction is ``p_s(l) = #{rollouts of s labelled l} / n_s``. Then::

    p(l)  = mean_s p_s(l)                                   (reported distribution)
    SE(l) = std_s(p_s(l), ddof=1) / sqrt(S)                 (S >= 2 seeds: standard error over seeds)
    SE(l) = sqrt(p(l) * (1 - p(l)) / n)                     (S == 1: binomial standard error)
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

NO_BEHAVIOUR = "none"
# Label of a rollout whose environment entered a broken state (the play table reports it; the
# touch-cubes toy never does). It is shown as its own label and is never a target success.
INVALID = "invalid"


def binomial_stderr(p: float, n: int) -> float:
    """Standard error of a success rate ``p`` over ``n`` rollouts: sqrt(p (1 - p) / n)."""
    return (p * (1 - p) / max(n, 1)) ** 0.5


def mean_sd(values: Sequence[float]) -> tuple[float, float]:
    """Mean and sample standard deviation (0 for a single value) of one cell over independently trained
    policies: the spread between training runs, not a standard error."""
    mean = sum(values) / len(values)
    sd = (sum((v - mean) ** 2 for v in values) / (len(values) - 1)) ** 0.5 if len(values) > 1 else 0.0
    return mean, sd


def label_order(behaviours: Sequence[str], invalid: bool = False) -> list[str]:
    """The behaviours in the given order, then ``"invalid"`` (when ``invalid``, or when it is among
    ``behaviours``), then ``"none"`` (once, last)."""
    invalid = invalid or INVALID in behaviours
    order = [b for b in behaviours if b not in (NO_BEHAVIOUR, INVALID)]
    return order + ([INVALID] if invalid else []) + [NO_BEHAVIOUR]


def summarize(
    labels_per_seed: Sequence[Sequence[str]], behaviours: Sequence[str]
) -> tuple[dict[str, float], dict[str, float]]:
    """Mean fraction of rollouts per label and its standard error over seeds.

    Args:
        labels_per_seed: one list of rollout labels per seed group, e.g. ``[result.labels for result
            in results]``. Groups may differ in size; each must be non-empty.
        behaviours: every label the environment can emit; ``"none"`` is added, and ``"invalid"``
            when some rollout has that label.

    Returns:
        ``(distribution, stderr)``: dicts ``label -> float`` over ``behaviours + ["none"]``, in that
        order. With one seed group, ``stderr`` is the binomial standard error.
    """
    if isinstance(labels_per_seed, (str, bytes)) or not labels_per_seed:
        raise ValueError("summarize() needs at least one seed group: pass a list of label lists, e.g. [result.labels].")
    if isinstance(behaviours, str):
        raise TypeError(f"behaviours must be a sequence of labels, not the string {behaviours!r}: wrap it in a list.")
    has_invalid = any(not isinstance(labels, str) and INVALID in labels for labels in labels_per_seed)
    keys = label_order(behaviours, invalid=has_invalid)
    per_seed = np.zeros((len(labels_per_seed), len(keys)))  # (S, L) fractions p_s(l)
    for s, labels in enumerate(labels_per_seed):
        if isinstance(labels, str):
            raise TypeError(
                f"seed group {s} is the string {labels!r}, not a list of labels: pass [[...], [...]], one list per seed."
            )
        if len(labels) == 0:
            raise ValueError(f"seed group {s} has no rollouts: every seed group needs at least one label.")
        for label in labels:
            if label not in keys:
                raise ValueError(f"unknown label {label!r} in seed group {s}; known labels are {keys}.")
            per_seed[s, keys.index(label)] += 1
        per_seed[s] /= len(labels)

    mean = per_seed.mean(axis=0)
    if len(labels_per_seed) >= 2:
        se = per_seed.std(axis=0, ddof=1) / math.sqrt(len(labels_per_seed))
    else:
        n = len(labels_per_seed[0])
        se = np.sqrt(mean * (1.0 - mean) / n)
    return (
        {k: float(v) for k, v in zip(keys, mean)},
        {k: float(v) for k, v in zip(keys, se)},
    )
