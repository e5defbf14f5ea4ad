"""Output paths, checked before the work starts, and errors of writes after it.

`check_output_file` and `check_output_dir` turn every output option that cannot be written (a wrong suffix,
a directory where a file is wanted, a parent that is a file, no permission) into a one-line `UsageError`
naming the option, before a command records, replays or runs a study. They create nothing: a command
that stops on a later error leaves no empty directory behind. `writing` names the user's path (never a
temporary ``.part`` file) when a write fails after the work, as a `RidelogFailure`.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

from ridelog.errors import RidelogFailure, UsageError


def check_output_file(path: str | Path, option: str, suffixes: Sequence[str] = ()) -> Path:
    """`path` as a file `option` may write: one of `suffixes` (if any), not a directory, in a directory
    that exists or can be created, and is writable."""
    path = Path(path)
    where = f"{option} {path}" if option else str(path)
    if suffixes and path.suffix not in suffixes:
        raise UsageError(f"{where}: must end in {' or '.join(suffixes)}")
    if path.is_dir():
        raise UsageError(f"{where}: is a directory")
    partial = path.with_name(path.name + ".part")  # written first, then renamed to `path`
    if partial.is_dir():
        raise UsageError(f"{where}: cannot write: {partial} is a directory in the way")
    _check_can_create(path.parent, where)
    return path


def check_output_dir(path: str | Path, option: str) -> Path:
    """`path` as a directory `option` may write files in: a directory, or one that can be created."""
    path = Path(path)
    where = f"{option} {path}" if option else str(path)
    if path.exists() and not path.is_dir():
        raise UsageError(f"{where}: exists and is not a directory")
    _check_can_create(path, where)
    return path


def _check_can_create(directory: Path, where: str) -> None:
    """`directory` exists and is writable, or its nearest existing ancestor is a writable directory."""
    existing = directory
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        raise UsageError(f"{where}: cannot write: {existing} is not a directory")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise UsageError(f"{where}: cannot write in {existing}: permission denied")


@contextmanager
def writing(path: str | Path) -> Iterator[None]:
    """An `OSError` while writing `path` (after the work) as one line naming `path`, exit status 1."""
    try:
        yield
    except OSError as exc:
        raise RidelogFailure(f"{path}: cannot write: {exc.strerror or exc}") from None


def write_reason(exc: BaseException, internal: Path, shown: Path) -> str:
    """Why a write failed, in words naming `shown` (the user's path), never `internal` (a temporary file)."""
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return text.replace(str(internal), str(shown)).replace(internal.name, shown.name)
