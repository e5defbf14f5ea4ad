"""Shared fixtures: recorded paper logs (recorded once per test session)."""

from __future__ import annotations

from pathlib import Path

from ridelog.cli.blas import pin_kernels

# The test process is ridelog's own: OpenBLAS's kernels pinned before numpy loads, as the `ridelog` command
# does, so that the golden digests hold on every x86-64 machine (ridelog.cli.blas).
pin_kernels()

import pytest  # noqa: E402

from ridelog.recorder.recorder import record  # noqa: E402
from ridelog.recorder.scenario import load_scenario  # noqa: E402


@pytest.fixture(scope="session")
def log_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("logs")


@pytest.fixture(scope="session")
def bump_log(log_dir) -> Path:
    path = log_dir / "bump.mcap"
    record(load_scenario("bump"), path, progress=False)
    return path


@pytest.fixture(scope="session")
def rough_log(log_dir) -> Path:
    path = log_dir / "rough-road.mcap"
    record(load_scenario("rough-road"), path, progress=False)
    return path
