"""Progress bars: tqdm when one is shown, a stand-in otherwise (importing tqdm and making a bar, even a
disabled one, imports multiprocessing for its lock: a noticeable part of the start-up of a short run)."""

from __future__ import annotations

import sys
from typing import Any


class _NoBar:
    """What a disabled bar does: nothing."""

    def __enter__(self) -> _NoBar:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def update(self, n: float = 1) -> None:
        return None


def progress_bar(progress: bool | None, **options: Any) -> Any:
    """A tqdm bar with these options, shown if `progress` is True, or None and stderr is a terminal
    (tqdm's ``disable=None``); else a stand-in with the same `update` and context manager."""
    if progress is False or (progress is None and not _is_terminal(options.get("file", sys.stderr))):
        return _NoBar()
    from tqdm import tqdm

    return tqdm(**options)


def _is_terminal(stream: object) -> bool:
    isatty = getattr(stream, "isatty", None)
    return isatty is None or bool(isatty())  # as tqdm decides
