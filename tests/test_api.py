"""The Python API (ridelog.api, docs/api.md): record and replay give what the CLI gives, the settings
come from the log as the CLI picks them, the public names import, and `import ridelog` stays light."""

from __future__ import annotations

import subprocess
import sys

import pandas as pd
import pytest

import ridelog
from ridelog.errors import ConfigError
from ridelog.estimator.config import load_settings, settings_path_for
from ridelog.paths import ESTIMATOR_DIR


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "ridelog.cli", *args], capture_output=True, text=True, cwd=cwd)


@pytest.mark.slow
def test_record_and_replay_give_the_cli_digest_and_table(tmp_path):
    log = ridelog.record("bump", tmp_path / "bump.mcap", seed=3, duration=2.0, overrides={"camera.rate_hz": 20})
    assert log == tmp_path / "bump.mcap" and log.is_file()
    run = ridelog.replay_log(log)
    assert run.estimators == ("kinetic", "kinematic", "direct") and run.complete
    assert run.summary.channels["/camera/landmarks"].count == 40
    assert run.settings_path == settings_path_for("bump") and run.settings == load_settings(ESTIMATOR_DIR / "bump.toml")
    res = _cli("replay", str(log), "-o", str(tmp_path / "r.parquet"), "--no-progress", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert f"results digest {run.digest}" in res.stdout and f"(settings {run.settings_path}," in res.stdout
    pd.testing.assert_frame_equal(run.results, pd.read_parquet(tmp_path / "r.parquet"))
    assert set(run.comparison.index.get_level_values("estimator")) == set(run.estimators)


def test_settings_from_the_log_or_given(tmp_path, rough_log):
    other = ridelog.record("iso-c", tmp_path / "iso.mcap", duration=1.0)
    assert ridelog.replay_log(other, "kinetic").settings_path == ESTIMATOR_DIR / "default.toml"  # no iso-c.toml
    by_file = ridelog.replay_log(rough_log, ["kinetic"], settings=ESTIMATOR_DIR / "accelerometer.toml")
    assert by_file.settings.wheel_motion.source == "accelerometer"
    settings = load_settings(ESTIMATOR_DIR / "accelerometer.toml")
    by_object = ridelog.replay_log(rough_log, [ridelog.estimator.KineticIEKF], settings=settings)
    assert by_object.settings_path is None and by_object.digest == by_file.digest
    wheel = ridelog.replay_log(rough_log, ["kinetic"], settings=settings, wheel_input="wheel-state")
    assert wheel.settings.wheel_motion.source == "wheel-state" and wheel.digest != by_file.digest


def test_replay_writes_a_rerun_recording(tmp_path, rough_log):
    rrd = tmp_path / "out" / "r.rrd"
    run = ridelog.replay_log(rough_log, "kinetic", rrd=rrd)
    assert run.rrd == rrd and rrd.stat().st_size > 0 and not list(rrd.parent.glob("*.part"))
    with pytest.raises(ridelog.RidelogError, match="must end in .rrd"):
        ridelog.replay_log(rough_log, "kinetic", rrd=tmp_path / "r.txt")


def test_the_interface_and_every_built_in_estimator_import():
    from ridelog.estimator.base import Estimator
    from ridelog.estimator.registry import DEFAULT_ESTIMATORS, ESTIMATORS

    assert ridelog.Estimator is Estimator and ridelog.estimator.Estimator is Estimator
    for name, cls in ESTIMATORS.items():
        assert getattr(ridelog.estimator, cls.__name__) is cls, name
        assert cls.__name__ in ridelog.estimator.__all__
    assert ridelog.api.DEFAULT_ESTIMATORS == DEFAULT_ESTIMATORS


def test_studies_are_functions_with_their_signatures():
    import inspect

    from ridelog.studies.montecarlo import spawn_seeds

    for name in ridelog.studies.STUDIES:
        study = getattr(ridelog.studies, name)
        assert inspect.isfunction(study) and study.__doc__ and name in ridelog.studies.__all__, name
        assert next(iter(inspect.signature(study).parameters)) == "scenario", name
    assert list(inspect.signature(ridelog.studies.montecarlo_study).parameters) == [
        "scenario", "runs", "estimators", "options", "keep_logs", "matched", "overrides"]
    assert spawn_seeds(7, 2) == spawn_seeds(7, 2)
    with pytest.raises(ConfigError, match="runs must be at least 1"):
        ridelog.studies.montecarlo_study("bump", 0)
    with pytest.raises(ConfigError, match="parameter nope: not one of"):
        ridelog.studies.mismatch_study("bump", 1, (("nope", (10.0,)),))
    with pytest.raises(ConfigError, match="latencies must be >= 0"):
        ridelog.studies.latency_study("bump", 1, (-0.1,))
    with pytest.raises(ConfigError, match="unknown estimator 'nope'"):
        ridelog.studies.montecarlo_study("bump", 1, ("nope",))
    with pytest.raises(ConfigError, match="jobs must be at least 1"):
        ridelog.studies.montecarlo_study("bump", 1, options=ridelog.studies.StudyOptions(jobs=0))


def test_the_sensitivity_study_returns_its_rankings():
    from ridelog.studies.sensitivity import PARAMETERS

    result = ridelog.studies.sensitivity_study("rough-road", seed=3)
    assert result.largest_difference < 1e-6
    assert sorted(result.ranks.index) == sorted(PARAMETERS)


def test_import_ridelog_is_light():
    code = ("import sys, ridelog; ridelog.replay; ridelog.studies; ridelog.estimator; ridelog.__version__; "
            "print(sorted(m for m in ('numpy', 'numba', 'pandas', 'rerun', 'scipy', 'pydantic') if m in sys.modules))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert res.returncode == 0 and res.stdout.strip() == "[]", res.stdout + res.stderr
