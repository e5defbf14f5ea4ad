"""The command line as a user types it: exit codes, one-line errors, no tracebacks."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RIDELOG = [sys.executable, "-m", "ridelog.cli"]


def run(*args, cwd=None):
    return subprocess.run([*RIDELOG, *args], capture_output=True, text=True, cwd=cwd or ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})


@pytest.mark.slow
def test_record_and_info(tmp_path):
    out = tmp_path / "b.mcap"
    res = run("record", "bump", "-o", str(out), "--duration", "2", "--seed", "4", "--set", "camera.rate_hz=20", "--no-progress")
    assert res.returncode == 0, res.stderr
    assert f"wrote {out}" in res.stdout
    res = run("info", str(out))
    assert res.returncode == 0, res.stderr
    for text in ("complete", "scenario:  bump (seed 4)", "/camera/landmarks", "40", "/truth/state", "2000",
                 "bounce", "pitch", "front wheel hop", "rear wheel hop", "scenario.toml"):
        assert text in res.stdout, text


def test_info_of_a_scenario():
    res = run("info", "rough-road")
    assert res.returncode == 0 and "bounce" in res.stdout and "13.45 m/s" in res.stdout


def test_info_of_a_truncated_log(tmp_path, rough_log):
    data = rough_log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    res = run("info", str(cut))
    assert res.returncode == 0
    assert "INCOMPLETE" in res.stdout and "cut short" in res.stdout


@pytest.mark.parametrize(
    "args,expected",
    [
        (["record", "nope"], "unknown scenario 'nope'"),
        (["record", "bump", "--set", "road.hieght=1"], "road.hieght: unknown key"),
        (["record", "bump", "--set", "camera.focal_length=-1"], "camera.focal_length"),
        (["record", "missing.toml"], "missing.toml: scenario file not found"),
        (["info", "missing.mcap"], "missing.mcap: no such file"),
    ],
)
@pytest.mark.slow
def test_user_errors_are_one_line(args, expected, tmp_path):
    res = run(*args, cwd=tmp_path)
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ridelog: error: ") and expected in lines[0], res.stderr


def test_info_of_a_non_mcap_file(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"hello, not an mcap file")
    res = run("info", str(junk))
    assert res.returncode == 1 and "not an MCAP file" in res.stderr and "Traceback" not in res.stderr  # a failure, not a usage error


def test_unwritable_output_keeps_existing_data(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("precious")
    res = run("record", "bump", "-o", str(blocker / "x.mcap"), "--duration", "1")
    assert res.returncode == 2 and "cannot write" in res.stderr and "Traceback" not in res.stderr
    assert blocker.read_text() == "precious"


def test_replay_help_names_every_built_in_estimator():
    from ridelog.estimator.registry import ESTIMATORS

    out = subprocess.run([*RIDELOG, "replay", "--help"], capture_output=True, text=True, check=True).stdout
    text = " ".join(out.split()).replace("- ", "-")  # argparse wraps at hyphens
    missing = [name for name in ESTIMATORS if f"{name}," not in text and f"{name} " not in text]
    assert not missing, f"ridelog replay --help does not name {missing}"
