"""The camera filters' batched `track` (one compiled call for a run of frames) gives exactly the
results of the frame-by-frame path (`Estimator.track`: propagate, then update, per frame)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest

from ridelog.estimator.base import CameraModel, LandmarkMap, Observation
from ridelog.estimator.camera.iekf import CameraFilter
from ridelog.estimator.config import load_settings, settings_path_for
from ridelog.estimator.registry import make_estimator
from ridelog.recorder.recorder import record
from ridelog.recorder.scenario import load_scenario
from ridelog.replay.engine import replay_log
from ridelog.replay.results.table import results_frame
from ridelog.vehicle.camera import CameraGeometry

NAMES = ("kinetic", "kinematic", "direct")


def _replay(log, config: str, batch: bool, frame_time: str = "exposure") -> pd.DataFrame:
    settings = load_settings(settings_path_for(config))
    settings = dataclasses.replace(settings, replay=dataclasses.replace(settings.replay, frame_time=frame_time))
    estimators = [make_estimator(n, settings) for n in NAMES]
    for e in estimators:
        assert isinstance(e, CameraFilter)
        e.batch_frames = batch
    return results_frame(replay_log(log, estimators, settings, progress=False).rows)


@pytest.fixture(scope="module")
def odd_logs(tmp_path_factory):
    """Logs the batch cannot take whole: late, jittered frames; NaN and unknown landmarks."""
    d = tmp_path_factory.mktemp("batched")
    late = record(load_scenario("rough-road", ["camera.latency=0.05", "camera.latency_jitter=0.02"], seed=21),
                  d / "late.mcap", progress=False).path
    return {"late": late}


@pytest.mark.parametrize("config", ["rough-road", "accelerometer"])
def test_batched_equals_frame_by_frame_on_the_rough_road(rough_log, config):
    batched, single = _replay(rough_log, config, True), _replay(rough_log, config, False)
    pd.testing.assert_frame_equal(batched, single, check_exact=True)
    assert (batched["iterations"] > 1).any()  # the iterated update ran


def test_batched_equals_frame_by_frame_on_the_bump(bump_log):
    pd.testing.assert_frame_equal(_replay(bump_log, "bump", True), _replay(bump_log, "bump", False), check_exact=True)


@pytest.mark.parametrize("frame_time", ["exposure", "arrival"])
def test_batched_equals_frame_by_frame_with_late_frames(odd_logs, frame_time):
    log = odd_logs["late"]
    pd.testing.assert_frame_equal(_replay(log, "rough-road", True, frame_time),
                                  _replay(log, "rough-road", False, frame_time), check_exact=True)


def _tracked_both_ways(name: str, steps: list) -> tuple[list, list]:
    """`track(steps)` of one estimator batched and frame by frame, on the Table 2 map (rough-road
    settings): the reports of each."""
    settings = load_settings(settings_path_for("rough-road"))
    table2 = np.loadtxt("data/paper/table2_landmarks.csv", delimiter=",", skiprows=1)
    landmarks = LandmarkMap(ids=tuple(int(i) for i in table2[:, 0]), positions=table2[:, 1:].copy())
    camera = CameraModel(CameraGeometry(focal_length=0.18), cg_height=2.0)
    batched, single = make_estimator(name, settings), make_estimator(name, settings)
    single.batch_frames = False
    for f in (batched, single):
        f.start(landmarks, camera, 0.0)
    return batched.track(steps), single.track(steps)


def test_batched_track_handles_rejected_and_empty_frames():
    """Frames with unknown ids, NaN coordinates and no landmarks at all, fed to `track` directly."""
    rng = np.random.default_rng(4)
    steps = []
    t_prev = 0.0
    for k in range(1, 13):
        t = 0.05 * k
        times = np.arange(round(t_prev * 1000) + 1, round(t * 1000) + 1) / 1000.0
        x_w = 0.01 * rng.normal(size=(times.size, 4))
        ids = np.array([5, 6, 7, 8, 99][: (0 if k == 4 else 5)], dtype=np.int64)  # 99 is not in the map
        xy = 0.01 * rng.normal(size=(ids.size, 2))
        if k == 7:
            xy[1, 0] = np.nan
        steps.append((times, x_w, Observation(t=t, ids=ids, xy=xy)))
        t_prev = t
    for name in NAMES:
        ra, rb = _tracked_both_ways(name, steps)
        for x, y in zip(ra, rb):
            assert np.array_equal(x.x, y.x) and np.array_equal(x.P, y.P)
            assert (x.rejected, x.landmarks, x.iterations, x.dof, x.diverged) == (y.rejected, y.landmarks, y.iterations, y.dof, y.diverged)
            assert np.array_equal(x.innovation, y.innovation) and np.array_equal(x.predicted_xy, y.predicted_xy)
            assert (np.isnan(x.nis) and np.isnan(y.nis)) or x.nis == y.nis
        assert [r.rejected for r in ra][3:7] == [0, 1, 1, 2]  # frame 4 is empty; frame 7 has a NaN too


def test_the_batch_takes_most_frames_of_a_paper_log(rough_log, monkeypatch):
    """Not a vacuous equality: the compiled batch really processes the frames."""
    done = {"frames": 0}
    original = CameraFilter._track_batch

    def counting(self, batch, start, reports):
        end = original(self, batch, start, reports)
        done["frames"] += end - start
        return end

    monkeypatch.setattr(CameraFilter, "_track_batch", counting)
    df = _replay(rough_log, "rough-road", True)
    assert done["frames"] >= 0.9 * len(df)


def test_batched_track_with_a_sample_at_the_state_time_and_duplicate_times():
    """Samples at the time the state is already at, and two samples with one time stamp (which only
    move the input), are the frame-by-frame path's business; the batch hands them over and the
    results stay equal and finite."""
    rng = np.random.default_rng(9)
    steps = []
    for k in range(1, 9):
        times = (np.arange(50 * (k - 1) + 1, 50 * k + 1) / 1000.0).tolist()
        if k == 3:
            times = [times[0] - 0.001, *times]  # the previous frame's last sample time again
        if k == 5:
            times[10] = times[9]  # two samples at one time
        times = np.array(times)
        steps.append((times, 0.01 * rng.normal(size=(times.size, 4)),
                      Observation(t=0.05 * k, ids=np.array([5, 6, 7, 8]), xy=0.01 * rng.normal(size=(4, 2)))))
    for name in NAMES:
        for x, y in zip(*_tracked_both_ways(name, steps)):
            assert np.isfinite(x.x).all() and np.isfinite(x.P).all()  # a zero step is not a NaN discretisation
            assert np.array_equal(x.x, y.x) and np.array_equal(x.P, y.P) and x.iterations == y.iterations
