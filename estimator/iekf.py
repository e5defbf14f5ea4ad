"""The camera-aided filters: the paper's kinetic IEKF (eqs 21-24, 28) and the kinematic baseline
(eqs 31-32), sharing one iterated update; and open-loop direct integration of (21)."""

from __future__ import annotations

import numpy as np
from scipy.linalg import LinAlgError, cho_factor, cho_solve
from scipy.stats import chi2

from estimator.base import CameraModel, Estimator, FrameReport, LandmarkMap, Observation
from estimator.config import FilterConfig
from estimator.measurement import landmark_measurement
from estimator.plant import LinearPlant
from vehicle.halfcar import HalfCarModel

#: NIS beyond this quantile of χ²(dof) on this many consecutive frames flags divergence.
DIVERGENCE_QUANTILE = 1.0 - 1e-9
DIVERGENCE_FRAMES = 3


def iterated_update(x_prior, P_prior, z, R, h_fn, max_iterations: int, tolerance: float):
    """Iterated EKF measurement update (Gauss-Newton on the MAP cost; Bell & Cathey 1993).

    x_{i+1} = x̄ + K_i (z - h(x_i) - H_i (x̄ - x_i)),  K_i = P̄ H_iᵀ (H_i P̄ H_iᵀ + R)⁻¹,
    until every |x_{i+1} - x_i| < tolerance · σ̄ (σ̄ the prior standard deviations). The covariance
    uses the last linearisation, in Joseph form. With max_iterations = 1 this is the EKF.

    Returns (x, P, iterations, innovation at the prior, its covariance S).
    """
    sigma = np.sqrt(np.diag(P_prior))
    h0, H0 = h_fn(x_prior)
    innovation = z - h0
    S0 = H0 @ P_prior @ H0.T + R
    x_i, h, H, S = x_prior, h0, H0, S0
    iterations = 0
    while True:
        iterations += 1
        K = cho_solve(cho_factor(S), H @ P_prior).T
        x_next = x_prior + K @ (z - h - H @ (x_prior - x_i))
        converged = np.all(np.abs(x_next - x_i) < tolerance * sigma)
        x_i = x_next
        if converged or iterations >= max_iterations:
            break
        h, H = h_fn(x_i)
        S = H @ P_prior @ H.T + R
    I_KH = np.eye(len(x_prior)) - K @ H
    P = I_KH @ P_prior @ I_KH.T + K @ R @ K.T
    return x_i, 0.5 * (P + P.T), iterations, innovation, S0


class CameraFilter(Estimator):
    """A filter on x = (x_c, ẋ_c, θ, θ̇, v) with a linear plant and the camera of eq (28)."""

    def __init__(self, config: FilterConfig) -> None:
        self.config = config
        self.plant = self.make_plant()

    def make_plant(self) -> LinearPlant:
        raise NotImplementedError

    # -- Estimator interface -----------------------------------------------------------------
    def start(self, landmarks: LandmarkMap, camera: CameraModel, t0: float) -> None:
        self.landmarks, self.camera = landmarks, camera
        self._index = landmarks.index()
        self.t = t0
        self.x = np.array(self.config.initial_state, dtype=float)
        self.P = np.diag(np.square(self.config.initial_sigma))
        self.u_prev: np.ndarray | None = None
        px, py = camera.geometry.pixel_pitch
        self._r_xy = np.array([(self.config.pixel_sigma * px) ** 2, (self.config.pixel_sigma * py) ** 2])
        self._over_threshold = 0
        self.diverged = False

    def propagate(self, times: np.ndarray, x_w: np.ndarray) -> None:
        """Through every wheel sample (not only frame times): runs of equal steps in one batch."""
        times = np.asarray(times, dtype=float)
        if times.size == 0:
            return
        if self.u_prev is None:  # first sample: hold it back to the start time
            if times[0] > self.t:
                self.x, self.P = self.plant.propagate_held(self.x, self.P, x_w[0], times[0] - self.t)
                self.t = times[0]
            self.u_prev = x_w[0]
        later = times > self.t + 1e-12
        if not later.all():  # samples at or before the state time only move the input
            if (~later).any():
                self.u_prev = x_w[~later][-1]
            times, x_w = times[later], x_w[later]
        start = 0
        steps = np.diff(np.concatenate(([self.t], times)))
        while start < times.size:
            dt = steps[start]
            end = start + 1
            while end < times.size and abs(steps[end] - dt) < 1e-12:
                end += 1
            self.x, self.P = self.plant.propagate(self.x, self.P, self.u_prev, x_w[start:end], dt)
            self.u_prev = x_w[end - 1]
            self.t = times[end - 1]
            start = end

    def update(self, frame: Observation) -> FrameReport:
        self._predict_to(frame.t)
        keep = [
            k for k, (i, xy) in enumerate(zip(frame.ids.tolist(), frame.xy))
            if i in self._index and np.all(np.isfinite(xy))
        ]
        rejected = len(frame.ids) - len(keep)
        ids = frame.ids[keep]
        report = FrameReport(t=frame.t, x=self.x.copy(), P=self.P.copy(), rejected=rejected, diverged=self.diverged)
        if not self.uses_camera or len(ids) == 0:
            return report
        positions = self.landmarks.positions[[self._index[i] for i in ids.tolist()]]
        z = frame.xy[keep].reshape(-1)
        R = np.diag(np.tile(self._r_xy, len(ids)))
        h_fn = lambda x: landmark_measurement(x, frame.t, positions, self.camera)  # noqa: E731
        try:
            x, P, iterations, innovation, S = iterated_update(
                self.x, self.P, z, R, h_fn, self.config.max_iterations, self.config.tolerance
            )
            nis = float(innovation @ cho_solve(cho_factor(S), innovation))
        except (LinAlgError, ValueError):
            self.diverged = True
            report.diverged = True
            return report
        self.x, self.P = x, self._checked(P)
        dof = z.size
        self._over_threshold = self._over_threshold + 1 if nis > chi2.ppf(DIVERGENCE_QUANTILE, dof) else 0
        if self._over_threshold >= DIVERGENCE_FRAMES:
            self.diverged = True
        report.x, report.P = self.x.copy(), self.P.copy()
        report.innovation, report.nis, report.dof = innovation, nis, dof
        report.iterations, report.landmarks, report.diverged = iterations, len(ids), self.diverged
        report.predicted_xy = h_fn(self.x)[0].reshape(-1, 2)
        return report

    # -- helpers -------------------------------------------------------------------------------
    def _predict_to(self, t: float) -> None:
        if t > self.t + 1e-12:
            u = self.u_prev if self.u_prev is not None else np.zeros(4)
            self.x, self.P = self.plant.propagate_held(self.x, self.P, u, t - self.t)
            self.t = t

    def _checked(self, P: np.ndarray) -> np.ndarray:
        """P if it is finite and positive definite; otherwise flag divergence and repair it."""
        try:
            if not np.all(np.isfinite(P)):
                raise LinAlgError("non-finite covariance")
            cho_factor(P)
            return P
        except LinAlgError:
            self.diverged = True
            w, V = np.linalg.eigh(np.nan_to_num(P))
            return (V * np.maximum(w, 1e-18)) @ V.T


def _process_noise(config: FilterConfig) -> np.ndarray:
    return np.diag(config.process_noise)


class KineticIEKF(CameraFilter):
    """The paper's kinetic IEKF: plant (21) with A, B of (23)-(24) from the filter's own vehicle
    parameters, wheel motion x_w as the control input, camera measurements (28)."""

    name = "kinetic"

    def make_plant(self) -> LinearPlant:
        A, B = HalfCarModel(self.config.vehicle).body_matrices
        return LinearPlant(A, B, _process_noise(self.config))


def kinematic_matrix() -> np.ndarray:
    """Ã of eq (32): Ã12 = Ã34 = 1, all other elements 0 (constant rates, constant v)."""
    A = np.zeros((5, 5))
    A[0, 1] = A[2, 3] = 1.0
    return A


class KinematicIEKF(CameraFilter):
    """The kinematic baseline, eqs (31)-(32): the same filter with a constant-velocity plant."""

    name = "kinematic"
    uses_wheel_motion = False

    def make_plant(self) -> LinearPlant:
        return LinearPlant(kinematic_matrix(), np.zeros((5, 4)), _process_noise(self.config))


class DirectIntegration(CameraFilter):
    """Open-loop integration of (21) with the wheel motion as input and no camera (Figs 4, 9)."""

    name = "direct"
    uses_camera = False

    def make_plant(self) -> LinearPlant:
        A, B = HalfCarModel(self.config.vehicle).body_matrices
        return LinearPlant(A, B, _process_noise(self.config))
