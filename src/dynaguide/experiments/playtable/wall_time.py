"""The wall time of an experiment's commands, kept beside its results in ``<out>/wall_time.json``.

An experiment is often run in several invocations (a resume after an interrupt, ``--columns`` one at a
time). Each invocation appends one entry: its command, its host (``dynaguide.host``), when it started and
ended, the seconds of each phase, how many cells it wrote (rolled out, or reused from another results file),
and whether it was interrupted. What an experiment cost on this
machine is then read off its directory (``total_line``), not reconstructed from logs.
"""

from __future__ import annotations

import contextlib
import json
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Callable, Iterator

FILE = "wall_time.json"


def _now() -> str:
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


@contextlib.contextmanager
def recorded(out: Path, command: str, count_cells: Callable[[], int], **facts) -> Iterator[Callable]:
    """Time one invocation writing ``out``: yields ``phase``, and ``with phase("evaluation"):`` times a
    phase. ``count_cells()``: the cells finished under ``out``, counted before and after. The entry is
    appended on every exit, an interrupt included (then ``"interrupted": true``)."""
    from ...atomic import atomic_write_json
    from ...host import host

    entry = {"command": command, "started": _now(), "host": host(), **facts, "seconds": {}}
    t0, cells_before = time.time(), count_cells()

    @contextlib.contextmanager
    def phase(name: str):
        start = time.time()
        try:
            yield
        finally:
            entry["seconds"][name] = entry["seconds"].get(name, 0.0) + time.time() - start

    interrupted = True
    try:
        yield phase
        interrupted = False
    finally:
        cells = count_cells() - cells_before
        entry.update(finished=_now(), total_s=time.time() - t0, cells_written=cells, interrupted=interrupted)
        path = Path(out) / FILE
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(path, [*entries(out), entry])


def entries(out: Path) -> list[dict]:
    path = Path(out) / FILE
    return json.loads(path.read_text()) if path.exists() else []


def _duration(seconds: float) -> str:
    minutes = round(seconds / 60)
    return f"{minutes // 60} h {minutes % 60} min" if minutes >= 60 else f"{seconds / 60:.1f} min"


def total_line(out: Path) -> str | None:
    """One markdown line: the wall time summed over the invocations recorded under ``out``, by phase."""
    found = entries(out)
    if not found:
        return None
    phases: dict[str, float] = {}
    for e in found:
        for k, v in e["seconds"].items():
            phases[k] = phases.get(k, 0.0) + v
    workers = sorted({e.get("workers", 1) for e in found})
    return (
        f"Wall time on this machine: {_duration(sum(e['total_s'] for e in found))} over {len(found)} "
        f"invocation{'s' * (len(found) > 1)} ("
        + ", ".join(f"{k} {_duration(v)}" for k, v in phases.items())
        + f"; {sum(e['cells_written'] for e in found)} cells written; workers {', '.join(map(str, workers))}"
        + f"; each invocation: {FILE})."
    )
