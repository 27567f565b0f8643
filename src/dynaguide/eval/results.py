"""``results.json``: one row per evaluation run, written atomically after every run so that an
interrupted evaluation resumes where it stopped.

File layout::

    {"format": "dynaguide-results/1",
     "runs": {"<run name>": {"method": ..., "target": ..., "n_rollouts": ..., "distribution": {...},
                             "stderr": {...}, "provenance": {...},
                             ...free-form fields (config, command, timings)...}}}

``provenance`` is what the row was computed from: the run's settings, the scenes, and fingerprints
of the models and data it used. A resumed evaluation reuses a row only when the provenance it
would record now is equal (``results.has(run, provenance)``); any other row is recomputed, so a
stale row from a run with other settings or other models is never reported as this one.

Typical loop::

    results = ResultsFile(out_dir / "results.json")
    for run, (method, target) in runs.items():
        provenance = {"settings": ..., "seeds": ..., "models": {"policy": fingerprint_state(policy.state_dict())}}
        if results.has(run, provenance):
            continue                      # done before the interruption, from the same settings and models
        per_seed = [rollout(env, policy_for(method, target, s), seeds).labels for s in policy_seeds]
        results.put(run, make_row(method, target, per_seed, env.behaviours, provenance=provenance,
                                  command=" ".join(sys.argv)))
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

from dynaguide.atomic import atomic_write_json, remove_stale_temps

from .stats import summarize

try:
    import fcntl
except ImportError:  # Windows: no flock (see _directory_lock)
    fcntl = None

FORMAT = "dynaguide-results/1"
REQUIRED = ("method", "target", "n_rollouts", "distribution", "stderr")


def make_row(
    method: str,
    target: str,
    labels_per_seed: Sequence[Sequence[str]],
    behaviours: Sequence[str],
    target_labels: Sequence[str] | None = None,
    provenance: Mapping[str, Any] | None = None,
    **fields: Any,
) -> dict[str, Any]:
    """A results row from the labels of one run (see :func:`dynaguide.eval.stats.summarize`).

    Args:
        method: name of the steering method ("base", "dynaguide", "gpc", ...).
        target: the target behaviour, or a description of the goal ("button or switch", "no door").
        labels_per_seed: rollout labels, one list per seed group.
        behaviours: every behaviour label of the environment.
        target_labels: the labels that count as success (drawn highlighted in tables and plots);
            defaults to ``[target]`` when ``target`` is a label, else none.
        provenance: JSON-ready description of what produced the row (settings, scenes, model and
            data fingerprints); :meth:`ResultsFile.has` compares it on resume.
        **fields: free-form JSON-ready fields stored with the row (config, command, timings, ...).
    """
    distribution, stderr = summarize(labels_per_seed, behaviours)
    if target_labels is None:
        target_labels = [target] if target in distribution else []
    unknown = [t for t in target_labels if t not in distribution]
    if unknown:
        raise ValueError(f"target_labels {unknown} are not labels of this run; known: {list(distribution)}.")
    row: dict[str, Any] = {
        "method": method,
        "target": target,
        "target_labels": list(target_labels),
        "n_rollouts": sum(len(labels) for labels in labels_per_seed),
        "n_seeds": len(labels_per_seed),
        "distribution": distribution,
        "stderr": stderr,
        "success": sum(distribution[t] for t in target_labels) if target_labels else None,
        "labels_per_seed": [list(labels) for labels in labels_per_seed],
        "provenance": _jsonable(dict(provenance)) if provenance is not None else None,
    }
    for key in fields:
        if key in row:
            raise ValueError(f"free-form field {key!r} would overwrite a computed field: rename it.")
    row.update(fields)
    return row


def rollout_row(
    run, result, behaviours: Sequence[str], provenance: Mapping[str, Any], seeds, command: str, wall_s: float
):
    """The row of one harness run (a dataclass with ``method``, ``target``, ``target_labels``) rolled out once
    on ``seeds``: its labels, settings, provenance, resets, command, wall time and per-stage timings."""
    return make_row(
        run.method,
        run.target,
        [result.labels],
        behaviours,
        target_labels=run.target_labels,
        provenance=provenance,
        config=dataclasses.asdict(run),
        seeds=[seeds[0], seeds[-1]],
        command=command,
        wall_s=wall_s,
        timings=result.timings(),
    )


class ResultsFile:
    """A ``results.json`` of named runs. Every :meth:`put` rewrites the file atomically.

    Args:
        path: the JSON file; read if it exists (the resume case), created on the first ``put``.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._runs: dict[str, dict[str, Any]] = self._read()

    def _read(self) -> dict[str, dict[str, Any]]:
        if not self.path.exists():
            return {}
        try:
            data = json.loads(self.path.read_bytes())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise ValueError(
                f"'{self.path}' is not valid JSON ({e}); move it away to start a fresh results file."
            ) from e
        if not isinstance(data, dict) or data.get("format") != FORMAT or not isinstance(data.get("runs"), dict):
            raise ValueError(
                f"'{self.path}' is not a dynaguide results file (expected {{'format': '{FORMAT}', 'runs': {{...}}}}); "
                "pass another path or move the file away."
            )
        for name, row in data["runs"].items():
            if not isinstance(row, dict):
                raise ValueError(f"'{self.path}': run {name!r} is not an object; move the file away or fix the row.")
            try:
                validate_row(row, name)
            except (ValueError, TypeError) as e:
                raise ValueError(f"'{self.path}': {e} Move the file away or fix the row.") from e
        return data["runs"]

    def has(self, run: str, provenance: Mapping[str, Any] | None = None) -> bool:
        """Whether ``run`` is in the file; with ``provenance``, only if its row was computed from exactly that.

        Resume with ``has(run, provenance)``: a row from other settings or other models (or an old
        row without provenance) then counts as missing and is recomputed.
        """
        if run not in self._runs:
            return False
        return provenance is None or self._runs[run].get("provenance") == _jsonable(dict(provenance))

    def __contains__(self, run: str) -> bool:
        return self.has(run)

    def get(self, run: str) -> dict[str, Any]:
        if run not in self._runs:
            raise KeyError(f"no run {run!r} in '{self.path}'; runs there: {list(self._runs)}.")
        return self._runs[run]

    def put(self, run: str, row: Mapping[str, Any]) -> None:
        """Add or replace the row of ``run`` and write the file (atomically, via a temp file)."""
        if not isinstance(run, str) or not run:
            raise ValueError(f"run names must be non-empty strings, got {run!r}.")
        row = _jsonable(dict(row))
        validate_row(row, run)
        with _directory_lock(self.path.parent):  # another process's put cannot land between read and write
            runs = self._read()  # re-read, so rows that another process added meanwhile are kept
            remove_stale_temps(self.path.parent, [self.path.name])  # a killed writer's half-written copy
            runs[run] = row
            atomic_write_json(self.path, {"format": FORMAT, "runs": runs})
        self._runs = runs

    @property
    def rows(self) -> dict[str, dict[str, Any]]:
        """``run name -> row``, in insertion order."""
        return dict(self._runs)

    def __len__(self) -> int:
        return len(self._runs)

    def __iter__(self) -> Iterator[str]:
        return iter(list(self._runs))


@contextlib.contextmanager
def _directory_lock(directory: Path) -> Iterator[None]:
    """An exclusive advisory lock on ``directory`` itself (POSIX flock; no lock file is left behind).
    Where flock is missing (Windows) or refused (some network file systems) it locks nothing: one
    writer per results file there."""
    directory.mkdir(parents=True, exist_ok=True)
    if fcntl is None:
        yield
        return
    fd = os.open(directory, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError:
            pass
        yield
    finally:
        os.close(fd)  # closing releases the lock


def validate_row(row: Mapping[str, Any], run: str = "?") -> None:
    """Raise if ``row`` lacks a required field or its distribution and stderr disagree."""
    missing = [k for k in REQUIRED if k not in row]
    if missing:
        raise ValueError(f"results row {run!r} lacks {missing}; build rows with dynaguide.eval.make_row(...).")
    dist, se = row["distribution"], row["stderr"]
    if not isinstance(dist, Mapping) or not isinstance(se, Mapping) or set(dist) != set(se):
        raise ValueError(f"results row {run!r}: distribution and stderr must be dicts over the same labels.")
    for label, p in dist.items():
        s = se[label]
        if (
            not isinstance(p, (int, float))
            or not 0.0 <= p <= 1.0
            or not isinstance(s, (int, float))
            or not math.isfinite(s)
        ):
            raise ValueError(
                f"results row {run!r}: fraction of {label!r} must be in [0, 1] with a finite stderr, got {p}."
            )
    if row.get("provenance") is not None and not isinstance(row["provenance"], Mapping):
        raise ValueError(f"results row {run!r}: provenance must be an object (or null), got {row['provenance']!r:.60}.")
    if isinstance(row["n_rollouts"], bool) or not isinstance(row["n_rollouts"], int) or row["n_rollouts"] < 1:
        raise ValueError(f"results row {run!r}: n_rollouts must be an int >= 1, got {row['n_rollouts']!r}.")


def _jsonable(value: Any) -> Any:
    """numpy scalars/arrays and tuples to plain JSON types; anything else unknown is an error."""
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    if value is None or isinstance(value, (str, int, float, bool)):
        return value
    raise TypeError(
        f"results rows must be JSON-ready, got {type(value).__name__} ({value!r:.60}); "
        "store dataclasses as dataclasses.asdict(cfg) and other objects as strings."
    )
