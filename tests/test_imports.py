"""Importing ridelog changes nothing in the user's process, and the replay path imports what a command needs
when it needs it (benchmarks/startup.py times it)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

#: Imported on first use only: none of them when the engine module is imported.
LAZY = ("scipy.stats", "scipy.signal", "scipy.optimize", "scipy.linalg", "scipy.special", "pandas", "pyarrow", "tqdm",
        "multiprocessing", "rerun", "ridelog.estimator.calibration.adaptive", "ridelog.estimator.full.kinetic_full")


def _loaded_after(code: str) -> set[str]:
    out = subprocess.run([sys.executable, "-c", f"import sys\n{code}\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))"],
                         capture_output=True, text=True, check=True).stdout
    return set(json.loads(out.splitlines()[-1]))  # the last line: after what the command printed


def test_the_replay_engine_imports_none_of_the_heavy_optional_modules():
    loaded = _loaded_after("import ridelog.cli; import ridelog.replay.engine")
    assert not {m for m in LAZY if m in loaded}


def test_the_estimator_registry_imports_an_estimator_module_when_its_class_is_looked_up():
    loaded = _loaded_after("from ridelog.estimator.registry import resolve; resolve('kinetic')")
    assert "ridelog.estimator.camera.iekf" in loaded
    assert not {"ridelog.estimator.calibration.adaptive", "ridelog.estimator.full.kinetic_full", "scipy.optimize", "scipy.signal"} & loaded


@pytest.mark.parametrize("argv", [["--version"], ["--help"], ["replay", "--bogus"], ["replay", "missing.mcap"]])
def test_the_command_line_answers_before_the_heavy_imports(argv, tmp_path):
    code = ("import sys\nfrom ridelog.cli import main\n"
            f"try:\n    main({argv!r})\nexcept SystemExit:\n    pass\n")
    loaded = _loaded_after(code)
    assert not {"numpy", "numba", "scipy", "pandas"} & loaded


def test_the_comparison_text_is_pandas_to_string_character_for_character():
    """Random figures (NaN, ±inf, -0.0, rows all NaN, long names) printed without pandas and through it."""
    import numpy as np

    from ridelog.replay.results.table import BODY_STATE, ComparisonFigures, format_comparison, format_figures

    rng = np.random.default_rng(7)
    for _ in range(200):
        records = []
        for name in rng.choice(["kinetic", "kinematic", "direct", "kinetic-full", "x"], rng.integers(1, 4), replace=False):
            all_nan = rng.uniform() < 0.2
            for window in ("whole", "steady"):
                for state in BODY_STATE:
                    values = []
                    for _ in range(2):
                        u = rng.uniform()
                        values.append(float("nan") if u < 0.05 or (all_nan and window == "steady") else
                                      float(rng.choice([np.inf, -np.inf])) if u < 0.07 else -0.0 if u < 0.1 else
                                      float(rng.choice([1, -1]) * 10.0 ** rng.uniform(-8, 8)))
                    records.append((str(name), window, state, *values))
        figures = ComparisonFigures(tuple(records))
        assert format_figures(figures) == format_comparison(figures.frame())
    assert format_figures(ComparisonFigures()) == format_comparison(ComparisonFigures().frame())


def test_importing_ridelog_changes_nothing_in_the_process():
    """No environment variable and no collector setting changed (the engine's modules loaded)."""
    code = ("import gc, os, json\nbefore = dict(os.environ)\nimport ridelog, ridelog.api, ridelog.estimator, ridelog.replay.engine\n"
            "print(json.dumps([dict(os.environ) == before, gc.isenabled(), gc.get_freeze_count()]))")
    out = subprocess.run([sys.executable, "-c", f"import sys\n{code}"], capture_output=True, text=True, check=True,
                         env={k: v for k, v in __import__("os").environ.items() if k != "OPENBLAS_CORETYPE"}).stdout
    assert json.loads(out.splitlines()[-1]) == [True, True, 0]


def test_the_command_pins_openblas_before_numpy_loads_and_a_library_import_does_not():
    import os

    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_CORETYPE"}
    lib = subprocess.run([sys.executable, "-c", "import os, ridelog.api; print(os.environ.get('OPENBLAS_CORETYPE'))"],
                         capture_output=True, text=True, check=True, env=env).stdout.strip()
    assert lib == "None"
    from ridelog.cli.blas import cpu_flags

    code = ("import os\nfrom ridelog.cli import main\ntry:\n    main(['--version'])\nexcept SystemExit:\n    pass\n"
            "print(os.environ.get('OPENBLAS_CORETYPE'))")
    cli = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env).stdout.split()[-1]
    import platform

    pinned = platform.machine().lower() in ("x86_64", "amd64") and {"avx2", "fma"} <= cpu_flags()
    assert cli == ("Haswell" if pinned else "None")

