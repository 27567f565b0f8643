"""The rule every command follows for its output directory: never delete or overwrite what it did not write.

An existing, non-empty ``--out`` is refused unless the user says what to do with it: ``--resume``
(keep what is there and continue) or ``--overwrite`` (the command replaces the files it writes
itself; every other file stays).
"""

from __future__ import annotations

import os
from pathlib import Path


def check_out_dir(
    path: str | os.PathLike, resume: bool = False, overwrite: bool = False, option: str = "--out"
) -> Path:
    path = Path(path)
    if resume and overwrite:
        raise ValueError("--resume and --overwrite exclude each other: pass one of them.")
    if path.exists() and not path.is_dir():
        raise FileExistsError(f"{option} '{path}' is a file, not a directory; pass another {option}.")
    if path.is_dir() and any(path.iterdir()) and not (resume or overwrite):
        raise FileExistsError(
            f"{option} '{path}' already exists and is not empty; pass --resume to continue from what is there, "
            f"--overwrite to replace only the files this command writes (nothing else is deleted), or another {option}."
        )
    return path
