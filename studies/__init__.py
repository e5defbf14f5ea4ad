"""Studies that compose record + replay over many runs (Sections 4-5 of the paper, and beyond):
Monte Carlo bias/RMSE with consistency and the PCRLB, parameter mismatch, camera latency, sensitivity.

Each study is a function returning its tables, loaded on first use (so that ``import ridelog.studies``
stays light): ``ridelog.studies.montecarlo_study(scenario, runs, ...)``, ``mismatch_study(...)``,
``latency_study(...)``, ``sensitivity_study(...)``; the run-based ones take their execution options as a
`StudyOptions` (settings file, root seed, jobs or Dask scheduler, run cache, progress bar). Each lives
in the module of its name (``ridelog.studies.montecarlo`` with ``format_summary``, ``write_report``, ...);
the bounds in ``ridelog.studies.bounds``.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ridelog.studies.latency import latency_study
    from ridelog.studies.mismatch import mismatch_study
    from ridelog.studies.montecarlo import montecarlo_study
    from ridelog.studies.options import StudyOptions
    from ridelog.studies.sensitivity import sensitivity_study

#: The public names, each loaded on first use from the module it lives in.
_LAZY = {
    "montecarlo_study": "ridelog.studies.montecarlo",
    "mismatch_study": "ridelog.studies.mismatch",
    "latency_study": "ridelog.studies.latency",
    "sensitivity_study": "ridelog.studies.sensitivity",
    "StudyOptions": "ridelog.studies.options",
}

#: The studies, by the name of their function.
STUDIES = ("montecarlo_study", "mismatch_study", "latency_study", "sensitivity_study")

__all__ = ["StudyOptions", "latency_study", "mismatch_study", "montecarlo_study", "sensitivity_study"]


def __getattr__(name: str) -> object:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # later lookups skip __getattr__
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_LAZY})
