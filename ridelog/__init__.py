"""ridelog: record half-car scenarios as MCAP logs, replay them through estimators.

The API (docs/api.md), loaded on first use so that ``import ridelog`` stays light:

- ``ridelog.record(scenario, output, ...)``: simulate a scenario and write its MCAP log;
- ``ridelog.replay(log, estimators, ...)``: replay a log, a `Replay` with the results table, the
  comparison with the truth and the digest (``ridelog.replay`` is also the package of the engine);
- ``ridelog.studies.montecarlo(...)``, ``.mismatch``, ``.latency``, ``.sensitivity``: the studies;
- ``ridelog.Estimator``, the interface of a plug-in; the built-in classes in ``ridelog.estimator``.
"""

from __future__ import annotations

import importlib

from ridelog.blas import pin_kernels

pin_kernels()  # before numpy loads: the same OpenBLAS kernels, so the same results, on every x86-64 machine

from ridelog import replay as _replay_package  # noqa: E402  (the package alone: it imports nothing)
from ridelog.callable_module import make_callable  # noqa: E402

__version__ = "0.1.0"

#: Attributes loaded on first use, and the module each comes from.
_LAZY = {
    "record": "ridelog.api",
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
#: Modules and sub-packages imported on first use.
_MODULES = ("api", "data", "errors", "estimator", "logformat", "paths", "recorder", "studies", "vehicle", "viewer")

make_callable(_replay_package.__name__, "ridelog.api:replay")

__all__ = ["__version__", "replay", *_LAZY, "studies"]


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
