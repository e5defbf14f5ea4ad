"""Shared fixtures: recorded paper logs (recorded once per test session)."""

from __future__ import annotations

from pathlib import Path

import pytest

from ridelog.recorder.recorder import record
from ridelog.recorder.scenario import load_scenario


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
