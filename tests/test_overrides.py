"""An override of a built-in filter's method takes effect whether the frames are batched or not: the
hooks the batch consumes (plant, measurement noise, usable observations) change the batched results
too; a per-step method makes the class frame by frame (its declared `batch_frames`)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from ridelog.estimator.camera.iekf import CameraFilter, KineticIEKF, MeasurementUpdate
from ridelog.estimator.camera.ukf import KineticUKF
from ridelog.estimator.config import load_settings, settings_path_for
from ridelog.estimator.core.observations import UsableObservations
from ridelog.estimator.core.plant import LinearPlant
from ridelog.replay.engine import replay_log
from ridelog.replay.results.table import results_frame
from ridelog.vehicle.halfcar import HalfCarModel


class NoisyCamera(KineticIEKF):
    def measurement_noise(self, landmarks: int) -> np.ndarray:
        return 100.0 * super().measurement_noise(landmarks)


class LargerQ(KineticIEKF):
    def make_plant(self) -> LinearPlant:
        return LinearPlant(*HalfCarModel(self.config.vehicle).body_matrices, 100.0 * np.diag(self.config.process_noise))


class FirstLandmarkDropped(KineticIEKF):
    def usable_observations(self, frame) -> UsableObservations:
        used = super().usable_observations(frame)
        return UsableObservations(used.z[2:], used.landmarks[1:], used.rejected + 1) if len(used.landmarks) > 1 else used


class HalfWheelMotion(KineticIEKF):
    def propagate(self, times, x_w) -> None:
        super().propagate(times, 0.5 * np.asarray(x_w))


class InflatedPrior(KineticIEKF):
    def update(self, frame):
        self.P = 1.5 * self.P
        return super().update(frame)


class DoubledSigmaUpdate(KineticIEKF):
    def measurement_update(self, z, r_diag, rows, t) -> MeasurementUpdate:
        return super().measurement_update(z, 4.0 * r_diag, rows, t)


class InflatedAfterMoving(KineticIEKF):
    def moved(self, dt: float, steps: int) -> None:
        self.P = 1.01 * self.P


class InflatedBeforeFrame(KineticIEKF):
    def predict_to(self, t: float) -> None:
        self.P = 1.01 * self.P
        super().predict_to(t)


class ShiftedUnscentedCamera(KineticUKF):
    def h_fn(self, rows, t):
        h5 = super().h_fn(rows, t)
        return lambda x: (h5(x)[0] + 1e-4, h5(x)[1])


#: (subclass, its parent, the batch still declared)
CASES = {
    "measurement_noise": (NoisyCamera, KineticIEKF, True),
    "make_plant": (LargerQ, KineticIEKF, True),
    "usable_observations": (FirstLandmarkDropped, KineticIEKF, True),
    "propagate": (HalfWheelMotion, KineticIEKF, False),
    "update": (InflatedPrior, KineticIEKF, False),
    "measurement_update": (DoubledSigmaUpdate, KineticIEKF, False),
    "moved": (InflatedAfterMoving, KineticIEKF, False),
    "predict_to": (InflatedBeforeFrame, KineticIEKF, False),
    "h_fn": (ShiftedUnscentedCamera, KineticUKF, False),
}


def _replay(log, cls: type[CameraFilter], batch: bool) -> pd.DataFrame:
    settings = load_settings(settings_path_for("rough-road"))
    estimator = cls(settings.kinetic)
    estimator.name = "filter"
    estimator.batch_frames = batch and cls.batch_frames
    return results_frame(replay_log(log, [estimator], settings, progress=False).rows)


@pytest.fixture(scope="module")
def parents(rough_log) -> dict[type, pd.DataFrame]:
    return {cls: _replay(rough_log, cls, True) for cls in (KineticIEKF, KineticUKF)}


@pytest.mark.parametrize("method", list(CASES))
def test_an_override_takes_effect_batched_and_frame_by_frame(method, rough_log, parents):
    cls, parent, batchable = CASES[method]
    assert method in cls.__dict__ and cls.batch_frames is batchable
    batched, single = _replay(rough_log, cls, True), _replay(rough_log, cls, False)
    pd.testing.assert_frame_equal(batched, single, check_exact=True)
    states = ["x_c", "x_c_dot", "theta", "theta_dot", "v"]
    assert not np.array_equal(batched[states].to_numpy(), parents[parent][states].to_numpy()), method


def test_the_noise_override_changes_the_batched_nis(rough_log, parents):
    """R × 100 divides the NIS by ~100, in the batch as frame by frame."""
    nis = _replay(rough_log, NoisyCamera, True)["nis"].mean()
    assert nis < 0.05 * parents[KineticIEKF]["nis"].mean()


def test_a_subclass_may_declare_its_overrides_batch_equivalent():
    class Declared(KineticIEKF):
        batch_frames = True

        def update(self, frame):
            return super().update(frame)

    class Inherited(Declared):
        pass

    class Overriding(Declared):
        def moved(self, dt, steps):
            pass

    assert Declared.batch_frames and Inherited.batch_frames and not Overriding.batch_frames
