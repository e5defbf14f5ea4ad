"""kinetic-full through the replay engine, the CLI and `ridelog.replay`: fed the accelerometer samples
(`wheel_input = "accelerations"`) beside estimators fed x_w, its wheel, bias and road estimates as
results columns with their truth, and the same numbers as the filter driven by hand."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

import ridelog
from ridelog.estimator.base import ACCELERATIONS, WHEEL_MOTION
from ridelog.estimator.config import load_settings
from ridelog.estimator.full.kinetic_full import REPORTED, KineticFull
from ridelog.estimator.registry import ESTIMATORS, make_estimator
from ridelog.logformat import topics as T
from ridelog.paths import ESTIMATOR_DIR
from ridelog.replay.channels import required_topics
from ridelog.replay.engine import replay_log
from ridelog.replay.logfile import read_summary
from ridelog.replay.results.table import digest, results_frame

ACCEL_SETTINGS = ESTIMATOR_DIR / "accelerometer.toml"
STATE_COLUMNS = [c for name in REPORTED for c in (name, f"sd_{name}", f"true_{name}", f"err_{name}")]


@pytest.fixture(scope="module")
def short_log(tmp_path_factory):
    from ridelog.recorder.recorder import record
    from ridelog.recorder.scenario import load_scenario

    path = tmp_path_factory.mktemp("kfr") / "rough.mcap"
    record(load_scenario("rough-road", overrides=["duration=1.0"], seed=21), path, progress=False)
    return path


def test_registered_and_declares_its_input():
    import ridelog.estimator

    assert ESTIMATORS["kinetic-full"] is KineticFull and ridelog.estimator.KineticFull is KineticFull
    assert KineticFull.wheel_input == ACCELERATIONS and ESTIMATORS["kinetic"].wheel_input == WHEEL_MOTION
    settings = load_settings(ACCEL_SETTINGS)
    assert make_estimator("kinetic-full", settings).config == settings.kinetic_full


def test_required_topics_ask_for_the_accelerometers():
    """With wheel-state settings the accelerometers are still needed for kinetic-full, and only for it."""
    settings = load_settings(ESTIMATOR_DIR / "rough-road.toml")
    assert settings.wheel_motion.source == "wheel-state"
    accelerometers = {T.WHEEL_FRONT_ACCEL.topic, T.WHEEL_REAR_ACCEL.topic}
    kinetic, full = make_estimator("kinetic", settings), make_estimator("kinetic-full", settings)
    only_full = {s.topic for s in required_topics([full], settings)}
    assert accelerometers <= only_full and T.WHEEL_STATE.topic not in only_full
    both = {s.topic for s in required_topics([kinetic, full], settings)}
    assert accelerometers | {T.WHEEL_STATE.topic} <= both
    assert not accelerometers & {s.topic for s in required_topics([kinetic], settings)}


def test_engine_feeds_the_accelerations_and_reports_the_states(short_log):
    """Beside the kinetic filter (fed x_w, its rows unchanged), kinetic-full gets the accelerometer
    samples and its states become columns, with truth (wheels, roads, biases) and error."""
    settings = load_settings(ACCEL_SETTINGS)
    alone = results_frame(replay_log(short_log, [make_estimator("kinetic", settings)], settings, progress=False).rows)
    both = results_frame(replay_log(short_log, [make_estimator(n, settings) for n in ("kinetic", "kinetic-full")],
                                    settings, progress=False).rows)
    kinetic = both[both["estimator"] == "kinetic"]
    assert kinetic[STATE_COLUMNS].isna().all().all()  # only kinetic-full's rows carry them
    assert digest(kinetic.dropna(axis=1, how="all").reset_index(drop=True)) == digest(alone)
    full = both[both["estimator"] == "kinetic-full"]
    assert len(full) == len(alone) and full[STATE_COLUMNS].notna().all().all()
    for name in REPORTED:
        np.testing.assert_array_equal(full[f"err_{name}"], full[name] - full[f"true_{name}"])
        assert (full[f"sd_{name}"] > 0).all()
    run = read_summary(short_log).metadata[T.RUN_METADATA]
    assert (full["true_bias_front"] == float(run["truth.accel_bias_front"])).all()
    assert (full["true_bias_rear"] == float(run["truth.accel_bias_rear"])).all()
    # the estimates are good: the wheels and roads well inside their 3σ on most frames
    steady = full.iloc[len(full) // 2:]
    for name in ("x1", "x2", "road_front", "bias_front", "bias_rear"):
        assert np.mean(np.abs(steady[f"err_{name}"]) < 3 * steady[f"sd_{name}"]) > 0.8, name


def test_engine_equals_the_filter_driven_by_hand(short_log):
    """The engine's kinetic-full rows are the filter's reports with the log's samples up to each frame
    (the driver's times are ns × 1e-9, the engine's ns / 1e9: equal to rounding)."""
    sys.path.insert(0, str(ESTIMATOR_DIR.parents[1] / "scripts"))
    from kinetic_full_replay import read_log, run_kinetic_full

    settings = load_settings(ACCEL_SETTINGS)
    rows = results_frame(replay_log(short_log, [make_estimator("kinetic-full", settings)], settings, progress=False).rows)
    _, reports = run_kinetic_full(read_log(short_log), settings.kinetic_full)
    np.testing.assert_allclose(rows[["x_c", "x_c_dot", "theta", "theta_dot", "v"]].to_numpy(), [r.x for r in reports],
                               rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(rows["road_front"], [r.states["road_front"][0] for r in reports], rtol=1e-6, atol=1e-9)


def test_cli_replay(short_log, tmp_path):
    out = tmp_path / "kf.csv"
    proc = subprocess.run([sys.executable, "-m", "ridelog.cli", "replay", str(short_log), "--estimator", "kinetic-full",
                           "--config", str(ACCEL_SETTINGS), "-o", str(out), "--no-progress"],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "kinetic-full" in proc.stdout and "digest" in proc.stdout
    df = pd.read_csv(out)
    assert set(df["estimator"]) == {"kinetic-full"}
    assert set(STATE_COLUMNS) <= set(df.columns)


def test_api_replay(short_log):
    result = ridelog.replay_log(short_log, ["kinetic-full", "kinematic"], settings=ACCEL_SETTINGS)
    assert result.estimators == ("kinetic-full", "kinematic")
    assert ("kinetic-full", "steady") in result.comparison.index
    df = result.results
    assert df.loc[df["estimator"] == "kinetic-full", "err_road_rear"].notna().all()
    assert df.loc[df["estimator"] == "kinematic", "road_rear"].isna().all()


@pytest.mark.slow
def test_register_on_a_recorded_bump_log(tmp_path):
    """The bump file's kinetic-full (the rear road from the knot register) through the engine on a recorded bump
    log: the filter driven by hand gives the same rows, the rear road follows /truth/road within its σ once the
    front wheel has crossed the bump, and the body beats the independent rear road's (delay = "none") after it."""
    from ridelog.recorder.recorder import record
    from ridelog.recorder.scenario import load_scenario

    path = tmp_path / "bump.mcap"
    record(load_scenario("bump", seed=7), path, progress=False)
    settings = load_settings(ESTIMATOR_DIR / "bump-accelerometer.toml")
    assert settings.kinetic_full.delay == "register"
    rows = results_frame(replay_log(path, [make_estimator("kinetic-full", settings)], settings, progress=False).rows)
    sys.path.insert(0, str(ESTIMATOR_DIR.parents[1] / "scripts"))
    from kinetic_full_replay import read_log, run_kinetic_full

    _, reports = run_kinetic_full(read_log(path), settings.kinetic_full)
    np.testing.assert_allclose(rows[["x_c", "x_c_dot", "theta", "theta_dot", "v"]].to_numpy(), [r.x for r in reports],
                               rtol=1e-6, atol=1e-9)
    late = rows[rows["t"] >= 3.0]
    z = late["err_road_rear"] / late["sd_road_rear"]
    assert np.sqrt(np.mean(z**2)) < 3.0
    none = dataclasses.replace(settings, kinetic_full=dataclasses.replace(settings.kinetic_full, delay="none"))
    other = results_frame(replay_log(path, [make_estimator("kinetic-full", none)], none, progress=False).rows)
    other = other[other["t"] >= 3.0]
    for state in ("x_c", "x_c_dot"):
        assert np.sqrt(np.mean(late[f"err_{state}"] ** 2)) < np.sqrt(np.mean(other[f"err_{state}"] ** 2))


# -- the wheel states (/wheel/state) beside the accelerometers ------------------------------------

WHEEL_STATE_SETTINGS = ESTIMATOR_DIR / "kinetic-full-wheel-state.toml"
WHEELS = ("x1", "x1_dot", "x2", "x2_dot")


def test_joined_samples_on_the_union_of_times():
    from ridelog.replay.buffers import Samples
    from ridelog.replay.wheel_feed import joined_samples

    accel = Samples(np.array([1, 2, 4]), np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]]))
    states = Samples(np.array([2, 3, 4]), np.arange(12.0).reshape(3, 4))
    joined = joined_samples(accel, states)
    np.testing.assert_array_equal(joined.times, [1, 2, 3, 4])
    expected = np.full((4, 6), np.nan)
    expected[[0, 1, 3], :2] = accel.values
    expected[1:, 2:] = states.values
    np.testing.assert_array_equal(joined.values, expected)
    same = joined_samples(accel, Samples(accel.times, states.values))  # shared timestamps: side by side
    np.testing.assert_array_equal(same.values, np.hstack((accel.values, states.values)))


def test_required_topics_with_wheel_states():
    settings = load_settings(ACCEL_SETTINGS)
    on = KineticFull(dataclasses.replace(settings.kinetic_full, delay="pade", wheel_state=True))
    assert T.WHEEL_STATE.topic in {s.topic for s in required_topics([on], settings)}
    assert T.WHEEL_STATE.topic not in {s.topic for s in required_topics([make_estimator("kinetic-full", settings)], settings)}


@pytest.mark.slow
def test_wheel_states_on_a_recorded_log(short_log):
    """The paper's set-up (kinetic-full-wheel-state.toml) against the same filter without the wheel
    states, on a recorded log: the wheel states' steady RMSE far lower, the body's NEES sane, and
    the kinetic filter beside it unchanged."""
    settings = load_settings(WHEEL_STATE_SETTINGS)
    off = dataclasses.replace(settings.kinetic_full, wheel_state=False)
    estimators = [KineticFull(off), make_estimator("kinetic-full", settings), make_estimator("kinetic", settings)]
    rows = results_frame(replay_log(short_log, estimators, settings, progress=False).rows)
    kinetic_alone = results_frame(replay_log(short_log, [make_estimator("kinetic", settings)], settings, progress=False).rows)
    runs = [rows.iloc[i::3].reset_index(drop=True) for i in range(3)]
    assert digest(runs[2].dropna(axis=1, how="all")) == digest(kinetic_alone)
    steady = [run.iloc[len(run) // 2:] for run in runs[:2]]
    rmse = [np.sqrt(np.mean(s[[f"err_{n}" for n in WHEELS]].to_numpy() ** 2, axis=0)) for s in steady]
    assert np.all(rmse[1] < 0.2 * rmse[0]), rmse
    for name in WHEELS:  # consistent: the errors within their 3σ on most frames
        assert np.mean(np.abs(steady[1][f"err_{name}"]) < 3 * steady[1][f"sd_{name}"]) > 0.8, name
    nees = steady[1]["nees"].mean()
    assert 5 / 3 < nees < 3 * 5, nees
    assert not steady[1]["diverged"].any()


def test_wheel_states_without_the_channel(tmp_path):
    """The option on and a log without /wheel/state: a one-line LogError naming the channel (exit 1 from the CLI)."""
    from ridelog.errors import LogError
    from ridelog.recorder.recorder import record
    from ridelog.recorder.scenario import load_scenario

    path = tmp_path / "no-states.mcap"
    record(load_scenario("rough-road", overrides=["duration=0.2", "wheel_state.enabled=false"], seed=22), path, progress=False)
    assert T.WHEEL_STATE.topic not in read_summary(path).channels
    settings = load_settings(ACCEL_SETTINGS)
    on = KineticFull(dataclasses.replace(settings.kinetic_full, delay="pade", wheel_state=True))
    with pytest.raises(LogError) as info:
        replay_log(path, [on], settings, progress=False)
    message = str(info.value)
    assert f"missing channel {T.WHEEL_STATE.topic}" in message and "\n" not in message
    rows = replay_log(path, [make_estimator("kinetic-full", settings)], settings, progress=False).rows  # off: fine
    assert rows
