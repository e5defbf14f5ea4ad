"""Camera latency: late frames are processed at their exposure time and give the same estimates as
the same frames on time; ignoring the latency costs accuracy; the log keeps both times."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest
from mcap.reader import make_reader

from ridelog.errors import ConfigError
from ridelog.estimator.config import load_settings, settings_path_for
from ridelog.estimator.registry import make_estimator
from ridelog.recorder.recorder import record
from ridelog.recorder.scenario import load_scenario
from ridelog.replay.engine import replay_log
from ridelog.replay.results.table import results_frame

ESTIMATORS = ("kinetic", "kinematic", "direct", "kinetic-smoother")


def _replay(log, frame_time="exposure", config="rough-road"):
    settings = load_settings(settings_path_for(config))
    settings = dataclasses.replace(settings, replay=dataclasses.replace(settings.replay, frame_time=frame_time))
    return results_frame(replay_log(log, [make_estimator(n, settings) for n in ESTIMATORS], settings, progress=False).rows)


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("latency")
    on_time = record(load_scenario("rough-road", seed=8), d / "on-time.mcap", progress=False).path
    late = record(load_scenario("rough-road", ["camera.latency=0.05", "camera.latency_jitter=0.02"], seed=8),
                  d / "late.mcap", progress=False).path
    return on_time, late


def test_log_keeps_exposure_and_arrival_times(logs):
    with open(logs[1], "rb") as f:
        delays = [(m.log_time - m.publish_time) / 1e9 for _, c, m in make_reader(f).iter_messages(topics=["/camera/landmarks"])]
    assert len(delays) == 50 and all(0.05 <= d < 0.07 for d in delays) and len(set(delays)) > 1
    with open(logs[1], "rb") as f:
        others = [m.log_time - m.publish_time for _, c, m in make_reader(f).iter_messages(topics=["/wheel/front/accel", "/truth/state"])]
    assert set(others) == {0}


def test_late_frames_give_the_same_estimates(logs):
    on_time, late = (_replay(log) for log in logs)
    pd.testing.assert_frame_equal(on_time, late, check_exact=True)


@pytest.mark.slow
def test_ignoring_latency_costs(logs):
    handled, ignored = _replay(logs[1]), _replay(logs[1], frame_time="arrival")
    k_h, k_i = (df[(df["estimator"] == "kinetic") & (df["t"] >= 1.25)] for df in (handled, ignored))
    for s in ("theta", "theta_dot"):
        assert np.sqrt(np.mean(k_i[f"err_{s}"] ** 2)) > 3 * np.sqrt(np.mean(k_h[f"err_{s}"] ** 2))


def test_jitter_must_keep_frames_in_order():
    with pytest.raises(ConfigError, match="latency_jitter = 0.06 s must be below one frame interval"):
        load_scenario("rough-road", ["camera.latency_jitter=0.06"])
