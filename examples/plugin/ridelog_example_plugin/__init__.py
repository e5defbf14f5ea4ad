"""An example ridelog estimator plug-in: the kinetic plant with a plain (non-iterated) EKF update.

Install this package (`pip install -e examples/plugin`) and `ridelog replay LOG --estimator kinetic-ekf`
finds it through the `ridelog.estimators` entry point; or name it without installing:
`--estimator ridelog_example_plugin:KineticEKF` with the folder on PYTHONPATH.
"""

import numpy as np

from ridelog.estimator.base import CameraModel, Estimator, FrameReport, LandmarkMap, Observation
from ridelog.estimator.core.measurement import measurement_function
from ridelog.estimator.core.plant import LinearPlant
from ridelog.vehicle import HalfCarModel


class KineticEKF(Estimator):
    """x = (x_c, ẋ_c, θ, θ̇, v): eq (21) propagated through every wheel sample, one EKF update a frame."""

    name = "kinetic-ekf"

    def __init__(self, config):
        self.config = config  # a ridelog.estimator.config.FilterConfig
        A, B = HalfCarModel(config.vehicle).body_matrices
        self.plant = LinearPlant(A, B, np.diag(config.process_noise))

    @classmethod
    def from_settings(cls, settings):
        return cls(settings.kinetic)  # reuse the kinetic filter's tuning

    def start(self, landmarks: LandmarkMap, camera: CameraModel, t0: float) -> None:
        self.landmarks, self.camera, self.t = landmarks, camera, t0
        self.x = np.array(self.config.initial_state, dtype=float)
        self.P = np.diag(np.square(self.config.initial_sigma))
        self.u = None
        self.r = (self.config.pixel_sigma * camera.geometry.pixel_pitch[0]) ** 2

    def propagate(self, times: np.ndarray, x_w: np.ndarray) -> None:
        for t, u in zip(times, x_w):  # simple, not fast: one step per sample
            if self.u is not None and t > self.t:
                self.x, self.P = self.plant.propagate(self.x, self.P, self.u, u[None, :], t - self.t)
            self.u, self.t = u, max(self.t, t)

    def update(self, frame: Observation) -> FrameReport:
        index = self.landmarks.index()
        use = [k for k, i in enumerate(frame.ids.tolist()) if i in index and np.isfinite(frame.xy[k]).all()]
        if not use:
            return FrameReport(t=frame.t, x=self.x, P=self.P, rejected=len(frame.ids))
        positions = self.landmarks.positions[[index[i] for i in frame.ids[use].tolist()]]
        h, H = measurement_function(positions, self.camera, frame.t)(self.x)
        nu = frame.xy[use].reshape(-1) - h
        S = H @ self.P @ H.T + self.r * np.eye(len(nu))
        K = np.linalg.solve(S, H @ self.P).T
        I_KH = np.eye(5) - K @ H
        self.x = self.x + K @ nu
        self.P = I_KH @ self.P @ I_KH.T + self.r * K @ K.T
        return FrameReport(t=frame.t, x=self.x, P=self.P, innovation=nu, nis=float(nu @ np.linalg.solve(S, nu)),
                           dof=len(nu), iterations=1, landmarks=len(use), rejected=len(frame.ids) - len(use))
