"""Play-table work in one-thread worker processes: cells of an experiment, or Exp 5's levels.

On a 2-core CPU two one-thread processes do about twice the work of one process with two threads
(torch's intra-op threads gain little on these small batches and collapse when the cores are shared).
Each worker loads the trained stack from its root once and checks that it holds the weights the
parent is evaluating, so a row computed in a worker is the computation the parent asked for.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Iterable

_STACK = None  # the worker's PlayTableModels, loaded once by _load_stack


def stack_fingerprints(models, runs: Iterable) -> dict[str, Any]:
    """What a worker's reloaded stack must match: its settings and the weights every run uses."""
    kinds = sorted({(r.method, r.goal_kind, r.dynamics) for r in runs})
    return {
        "config": {k: v for k, v in models.config.to_dict().items() if k != "root"},
        "weights": {"/".join(k): models.fingerprints(*k) for k in kinds},
    }


def _load_stack(root: str) -> None:
    global _STACK
    from ...threads import set_threads
    from .pipeline import PlayTableModels

    set_threads(1)
    _STACK = PlayTableModels.load(root)


def _call(fn: Callable, expected: dict, runs: list, *args) -> Any:
    """In the worker: check the stack, then ``fn(stack, *args)``."""
    found = stack_fingerprints(_STACK, runs)
    if found != expected:
        raise ValueError(
            f"the stack at {_STACK.config.root} is not the one being evaluated (other settings or weights); "
            "evaluate it in one process (workers=1)."
        )
    return fn(_STACK, *args)


def run_in_workers(
    models, tasks: list[tuple[Callable, list, tuple]], workers: int, progress: bool = True, desc: str = "cells"
) -> None:
    """Run each ``(fn, runs, args)`` as ``fn(stack, *args)`` in ``workers`` spawned processes (MuJoCo and
    torch are not fork-safe). The first failure cancels what has not started and is raised here; so is
    Ctrl-C, after the workers are stopped."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from tqdm.auto import tqdm

    if not tasks:
        return
    root = str(Path(models.config.root))
    pool = ProcessPoolExecutor(
        min(workers, len(tasks)),
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_load_stack,
        initargs=(root,),
    )
    try:
        futures = [pool.submit(_call, fn, stack_fingerprints(models, runs), runs, *args) for fn, runs, args in tasks]
        for future in tqdm(as_completed(futures), total=len(futures), desc=desc, disable=not progress):
            future.result()
    except BaseException:
        running = list((getattr(pool, "_processes", None) or {}).values())  # before shutdown forgets them
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in running:  # a task already running would otherwise go on to its end
            proc.terminate()
        raise
    pool.shutdown(wait=True)
