"""Where ridelog's files live: its shipped data, the `ridelog.data` package found through
importlib.resources, and the studies' run cache.

The data (``data/`` in the source tree) is installed with the code, so a wheel works from any directory.
"""

from __future__ import annotations

import os
from importlib.resources import files
from pathlib import Path


def _data_dir() -> Path:
    root = files("ridelog.data")
    # Installed packages (wheel or editable) are directories on disk; a zipped install is not supported.
    return Path(os.fspath(root))  # type: ignore[arg-type]


DATA_DIR = _data_dir()
SCENARIO_DIR = DATA_DIR / "scenarios"
ESTIMATOR_DIR = DATA_DIR / "estimators"
PAPER_DIR = DATA_DIR / "paper"

#: The default directory of the studies' run cache (`RIDELOG_CACHE` if set).
RUN_CACHE_DIR = Path(os.environ.get("RIDELOG_CACHE", str(Path.home() / ".cache" / "ridelog" / "runs")))
