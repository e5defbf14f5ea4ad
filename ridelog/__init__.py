"""ridelog: record half-car scenarios as MCAP logs, replay them through estimators.

The API (docs/api.md), loaded on first use so that ``import ridelog`` stays light:

- ``ridelog.record(scenario, output, ...)``: simulate a scenario and write its MCAP log;
- ``ridelog.replay_log(log, estimators, ...)``: replay a log, a `Replay` with the results table, the
  comparison with the truth and the digest;
- ``ridelog.studies.montecarlo_study(...)``, ``mismatch_study``, ``latency_study``, ``sensitivity_study``: the studies;
- ``ridelog.Estimator``, the interface of a plug-in; the built-in classes in ``ridelog.estimator``.

Importing ridelog changes nothing in the process: no environment variables, no garbage collector settings,
no files written.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

__version__ = "0.1.0"

if TYPE_CHECKING:
    from ridelog import data, estimator, logformat, paths, recorder, replay, studies, vehicle, viewer  # noqa: F401
    from ridelog.api import Replay, record, replay_log  # noqa: F401
    from ridelog.errors import ConfigError, LogError, RidelogError, RidelogFailure, UsageError  # noqa: F401
    from ridelog.estimator.base import Estimator  # noqa: F401
    from ridelog.estimator.config import EstimatorSettings, load_settings  # noqa: F401

#: Attributes loaded on first use, and the module each comes from.
_LAZY = {
    "record": "ridelog.api",
    "replay_log": "ridelog.api",
    "Replay": "ridelog.api",
    "Estimator": "ridelog.estimator.base",
    "EstimatorSettings": "ridelog.estimator.config",
    "load_settings": "ridelog.estimator.config",
    "RidelogError": "ridelog.errors",
    "UsageError": "ridelog.errors",
    "ConfigError": "ridelog.errors",
    "RidelogFailure": "ridelog.errors",
    "LogError": "ridelog.errors",
}
#: Sub-packages and modules imported on first use.
_MODULES = ("api", "data", "errors", "estimator", "logformat", "paths", "recorder", "replay", "studies", "vehicle", "viewer")

__all__ = ["__version__", *_LAZY, "studies"]


def __getattr__(name: str) -> object:
    if name in _LAZY:
        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    if name in _MODULES:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY, *_MODULES})
