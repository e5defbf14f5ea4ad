"""How a study's runs execute: the options every run-based study takes (`StudyOptions`), the command's
common options (`ridelog study ... --config --seed --jobs --scheduler --cache --no-progress`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class StudyOptions:
    """The options every run-based study takes.

    settings: an estimator settings file (default: the scenario's, data/estimators/<scenario>.toml);
    seed: the root seed the run seeds are spawned from; jobs: local worker processes, or scheduler: the
    address of a Dask cluster; cache: a directory of finished runs (default: none); progress: a progress
    bar (None: when the output is a terminal).
    """

    settings: str | Path | None = None
    seed: int = 0
    jobs: int = 1
    scheduler: str | None = None
    cache: str | Path | None = None
    progress: bool | None = False

    @property
    def cache_dir(self) -> str | None:
        return None if self.cache is None else str(self.cache)


#: The default options: the scenario's settings, root seed 0, one job inline, no cache, no progress bar.
DEFAULT_OPTIONS = StudyOptions()

__all__ = ["DEFAULT_OPTIONS", "StudyOptions"]
