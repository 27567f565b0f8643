"""How many torch CPU threads a command uses: ``--threads N``, or 0 for "the cores nobody else is using".

torch's intra-op threads spin against each other when another job shares the cores: measured on this
project's 2-core machine with four other jobs running, a batch-100 toy policy chunk took 1.46 s on one
thread and 4.67 s on two (`results/bench/threads_busy.txt`), and the demo once took 27 min instead of
about one. So the default (0) takes the cores that the 1-minute load average leaves free, at least one:
on an idle machine that is every core (torch's own default), on a busy one it backs off.
"""

from __future__ import annotations

import os


def free_cores() -> int:
    """``cpu_count`` minus the 1-minute load average, rounded, at least 1."""
    cores = os.cpu_count() or 1
    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):  # no load average on this platform: take every core
        return cores
    return max(1, min(cores, round(cores - load)))


def set_threads(threads: int = 0) -> int:
    """Set torch's intra-op threads: ``threads`` if > 0, else :func:`free_cores`. Returns the number set."""
    import torch

    n = threads if threads and threads > 0 else free_cores()
    torch.set_num_threads(n)
    return n
