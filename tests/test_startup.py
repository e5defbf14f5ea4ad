"""The replay path imports what a command needs when it needs it (benchmarks/startup.py times it)."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

#: Imported on first use only: none of them when the engine module is imported.
LAZY = ("scipy.stats", "scipy.signal", "scipy.optimize", "scipy.linalg", "scipy.special", "pandas", "pyarrow", "tqdm",
        "multiprocessing", "rerun", "ridelog.estimator.adaptive", "ridelog.estimator.kinetic_full")


def _loaded_after(code: str) -> set[str]:
    out = subprocess.run([sys.executable, "-c", f"{code}\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))"],
                         capture_output=True, text=True, check=True).stdout
    return set(json.loads(out.splitlines()[-1]))  # the last line: after what the command printed


def test_the_replay_engine_imports_none_of_the_heavy_optional_modules():
    loaded = _loaded_after("import ridelog.cli; import ridelog.replay.engine")
    assert not {m for m in LAZY if m in loaded}


def test_the_estimator_registry_imports_an_estimator_module_when_its_class_is_looked_up():
    loaded = _loaded_after("from ridelog.estimator.registry import resolve; resolve('kinetic')")
    assert "ridelog.estimator.iekf" in loaded
    assert not {"ridelog.estimator.adaptive", "ridelog.estimator.kinetic_full", "scipy.optimize", "scipy.signal"} & loaded


@pytest.mark.parametrize("argv", [["--version"], ["--help"], ["replay", "--bogus"], ["replay", "missing.mcap"]])
def test_the_command_line_answers_before_the_heavy_imports(argv, tmp_path):
    code = ("import sys\nfrom ridelog.cli import main\n"
            f"try:\n    main({argv!r})\nexcept SystemExit:\n    pass\n")
    loaded = _loaded_after(code)
    assert not {"numpy", "numba", "scipy", "pandas"} & loaded


def test_the_collector_is_paused_only_by_the_command_line(tmp_path):
    import gc

    from ridelog import startup

    assert gc.isenabled()
    startup.resume()  # nothing paused: nothing to do
    assert gc.isenabled()
    startup.pause()
    assert not gc.isenabled()
    startup.resume()
    assert gc.isenabled()
    gc.unfreeze()
