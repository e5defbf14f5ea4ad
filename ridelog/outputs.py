"""Output paths, checked before the work starts, and errors of writes after it.

`check_output_file` and `check_output_dir` turn every output option that cannot be written (a wrong suffix,
a directory where a file is wanted, a parent that is a file, no permission) into a one-line `UsageError`
naming the option, before a command records, replays or runs a study. They create nothing.
`check_apart` refuses an output that is one of the inputs (or another output), links included.
`output_folders` then makes the missing folders of output files, still before the work (a folder that
cannot be made is a `UsageError` too), and removes them again, if empty, when the command fails.
`free_space` tells the space free where an output file goes (`record` checks its log's estimated size
against it). `writing` names the user's path (never a temporary ``.part`` file) when a write fails after the work,
as a `RidelogFailure`.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager, suppress
from pathlib import Path

from ridelog.errors import RidelogFailure, UsageError


def check_output_file(path: str | Path, option: str, suffixes: Sequence[str] = ()) -> Path:
    """`path` as a file `option` may write: one of `suffixes` (if any), not a directory, in a directory
    that exists or can be created, and is writable."""
    path = Path(path)
    where = f"{option} {path}" if option else str(path)
    if suffixes and path.suffix not in suffixes:
        raise UsageError(f"{where}: must end in {' or '.join(suffixes)}")
    with _unusable(where):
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
    with _unusable(where):
        if path.exists() and not path.is_dir():
            raise UsageError(f"{where}: exists and is not a directory")
        _check_can_create(path, where)
    return path


@contextmanager
def _unusable(where: str) -> Iterator[None]:
    """An `OSError` looking at a path (a name too long, a loop of links) as a `UsageError` naming the option."""
    try:
        yield
    except OSError as exc:
        raise UsageError(f"{where}: cannot write: {exc.strerror or exc}") from None


def _check_can_create(directory: Path, where: str) -> None:
    """`directory` exists and is writable, or its nearest existing ancestor is a writable directory."""
    existing = directory
    while not existing.exists() and existing != existing.parent:
        if existing.is_symlink():  # a link to nothing: no folder can be made in its place
            raise UsageError(f"{where}: cannot write: {existing} is a broken symbolic link")
        existing = existing.parent
    if not existing.is_dir():
        raise UsageError(f"{where}: cannot write: {existing} is not a directory")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise UsageError(f"{where}: cannot write in {existing}: permission denied")


def free_space(path: str | Path, where: str) -> tuple[Path, int]:
    """The folder file `path` goes in (its nearest existing ancestor if the folder is not made yet) and the
    bytes free there for an unprivileged user (`shutil.disk_usage`)."""
    folder = Path(path).parent
    with _unusable(where):
        while not folder.is_dir() and folder != folder.parent:
            folder = folder.parent
        return folder, shutil.disk_usage(folder).free


def format_bytes(n: float) -> str:
    """A size in decimal units: 950 B, 12.3 kB, 4.6 MB, 28.4 TB."""
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if abs(n) < 999.95 or unit == "TB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000.0
    raise AssertionError("unreachable")


def same_file(a: str | Path, b: str | Path) -> bool:
    """Whether `a` and `b` name one file: the same device and inode where both exist (hard and symbolic
    links included), else the same resolved path (symbolic links in the folders resolved)."""
    try:
        if os.path.exists(a) and os.path.exists(b):
            return os.path.samefile(a, b)
    except OSError:
        pass
    return os.path.realpath(a) == os.path.realpath(b)


Named = tuple[str | Path | None, str]  # a path (None: not given) and how to name it in a message


def check_apart(outputs: Iterable[Named], inputs: Iterable[Named]) -> None:
    """No output is one of the inputs, nor is its temporary ``NAME.part`` one, and no two outputs are one
    file: a `UsageError` naming both, before the work (an input is never overwritten by an output).

    `outputs`: (path, option) pairs, the option as `check_output_file` takes it ("" for none);
    `inputs`: (path, what) pairs, `what` naming the input in the message, e.g. "the log"."""
    outs = [(Path(path), f"{option} {path}" if option else str(path)) for path, option in outputs if path is not None]
    ins = [(Path(path), f"{what} {path}") for path, what in inputs if path is not None]
    for k, (out, where) in enumerate(outs):
        partial = out.with_name(out.name + ".part")
        for path, named in ins:
            if same_file(out, path):
                raise UsageError(f"{where}: is the same file as {named} (an output must not be an input)")
            if same_file(partial, path):
                raise UsageError(f"{where}: cannot write: {partial} is in the way: it is {named}")
        for other, other_where in outs[:k]:
            if same_file(out, other):
                raise UsageError(f"{where}: is the same file as {other_where} (two outputs must not be one file)")


@contextmanager
def output_folders(outputs: Iterable[Named]) -> Iterator[None]:
    """Make the missing folders of output files (`outputs`: (path, option) pairs, None for one not given)
    before the work that runs in the block; a folder that cannot be made is a `UsageError` naming the
    option. If the block raises, the folders made are removed again, if they are still empty."""
    made: list[Path] = []
    try:
        for path, option in outputs:
            if path is not None:
                made += _make_folders(Path(path), f"{option} {path}" if option else str(path))
        yield
    except BaseException:
        for folder in reversed(made):
            with suppress(OSError):  # only an empty folder: whatever was written into it stays
                folder.rmdir()
        raise


def _make_folders(path: Path, where: str) -> list[Path]:
    """The missing folders above `path`, made (outermost first); a `UsageError` if one cannot be."""
    missing = []
    folder = path.parent
    while not folder.is_dir() and folder != folder.parent:
        missing.append(folder)
        folder = folder.parent
    made: list[Path] = []
    for folder in reversed(missing):
        try:
            folder.mkdir()
        except OSError as exc:
            if isinstance(exc, FileExistsError) and folder.is_dir():
                continue  # made meanwhile by another process: not ours to remove
            for done in reversed(made):
                with suppress(OSError):
                    done.rmdir()
            raise UsageError(f"{where}: cannot create the folder {folder}: {exc.strerror or exc}") from None
        made.append(folder)
    return made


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
