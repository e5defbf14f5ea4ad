"""The model's products every `kinetic-full` filter of the process shares (a study builds a new filter per
run): discretisations and interval tables by (model, model speed, dt in ns[, steps]), the register's phases
and stationary laws by (model, model speed, dt in ns, σ_v rounded); the oldest dropped beyond the bound."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, TypeVar

import numpy as np

if TYPE_CHECKING:
    from ridelog.estimator.full.register import PhaseSet
    from ridelog.estimator.full.tables import IntervalTable

DISCRETE: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
TABLES: dict[tuple, IntervalTable] = {}
PHASES: dict[tuple, PhaseSet] = {}
STATIONARY: dict[tuple, np.ndarray] = {}
CACHE_ENTRIES = 256

_T = TypeVar("_T")


def cached(cache: dict[tuple, _T], key: tuple, build: Callable[[], _T]) -> _T:
    """cache[key], built on a miss; the oldest entries dropped beyond `CACHE_ENTRIES`."""
    hit = cache.get(key)
    if hit is None:
        hit = cache[key] = build()
        while len(cache) > CACHE_ENTRIES:
            cache.pop(next(iter(cache)))
    return hit


__all__ = ["CACHE_ENTRIES", "DISCRETE", "PHASES", "STATIONARY", "TABLES", "cached"]
