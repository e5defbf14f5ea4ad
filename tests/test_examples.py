"""Every example script in examples/ runs to the end from an empty directory, writing what it says."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = sorted((Path(__file__).resolve().parents[1] / "examples").glob("*.py"))
#: The files each example writes to its --out directory.
OUTPUTS = {"replay_two_estimators.py": ("bump.mcap", "errors.png", "replay.rrd")}


@pytest.mark.parametrize("script", EXAMPLES, ids=lambda p: p.name)
@pytest.mark.slow
def test_example_runs(script, tmp_path):
    out = tmp_path / "out"
    res = subprocess.run([sys.executable, str(script), "--out", str(out)], capture_output=True, text=True, cwd=tmp_path,
                         timeout=300)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip(), "an example says what it did"
    for name in OUTPUTS.get(script.name, ()):
        assert (out / name).stat().st_size > 0, name

