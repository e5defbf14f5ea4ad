"""Studies that compose record + replay over many runs (Sections 4-5 of the paper, and beyond):
Monte Carlo bias/RMSE with consistency and the PCRLB, parameter mismatch, camera latency, sensitivity.

Each study is a function returning its tables: ``ridelog.studies.montecarlo(scenario, runs, ...)``,
``.mismatch(...)``, ``.latency(...)``, ``.sensitivity(...)`` (each the module of that name, callable;
loaded on first use).
"""

from __future__ import annotations

import importlib
from types import ModuleType

#: The studies, each a callable module of this package.
STUDIES = ("montecarlo", "mismatch", "latency", "sensitivity")

__all__ = list(STUDIES)


def __getattr__(name: str) -> ModuleType:
    if name in STUDIES:
        return importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *STUDIES})
