"""Atomic file writes (no torch): readers see either the old file or the new one, never half of one."""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any, Iterable

TEMP_SUFFIX = ".tmp"


def _temp_prefix(name: str) -> str:
    return f".{name}."


def _writer_pid(tmp: Path, name: str) -> int | None:
    """The pid in a temporary's name (``.<name>.<pid>.<random>.tmp``), or None for another naming."""
    middle = tmp.name[len(_temp_prefix(name)) :].split(".", 1)[0]
    return int(middle) if middle.isdigit() else None


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # someone else's live process
    return True


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` so that readers see either the old file or the new one.

    The temporary sibling is removed on every exit path an exception can take; only a killed
    process leaves one behind (see :func:`remove_stale_temps`).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # the pid in the name lets a later writer tell a dead writer's leftover from a file still being written
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f"{_temp_prefix(path.name)}{os.getpid()}.", suffix=TEMP_SUFFIX)
    try:
        os.fchmod(fd, 0o666 & ~_umask())  # mkstemp makes 0600; give the file the permissions open() would
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode())


def remove_stale_temps(directory: str | os.PathLike, names: Iterable[str], older_than_s: float = 3600.0) -> list[Path]:
    """Delete temporaries of :func:`atomic_write_bytes` for ``names`` in ``directory`` that a killed writer left.

    Only files of this module's own naming (``.<name>.<pid>.<random>.tmp``) are considered: those
    whose writer process no longer exists on this machine, and any untouched for ``older_than_s``
    seconds (a writer on another machine sharing the directory), so a running writer keeps its file.
    """
    directory = Path(directory)
    removed = []
    if not directory.is_dir():
        return removed
    now = time.time()
    for name in names:
        for tmp in directory.glob(f"{_temp_prefix(name)}*{TEMP_SUFFIX}"):
            pid = _writer_pid(tmp, name)
            try:
                dead = pid is not None and pid != os.getpid() and not _alive(pid)
                if dead or now - tmp.stat().st_mtime >= older_than_s:
                    tmp.unlink()
                    removed.append(tmp)
            except FileNotFoundError:
                pass  # another process cleaned it up first
    return removed


def _fsync_dir(directory: Path) -> None:
    """Make the rename itself durable (POSIX); a no-op where directories cannot be opened."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
