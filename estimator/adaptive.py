"""`kinetic-adaptive`: the kinetic IEKF with the parameters it is most sensitive to in its state.

Section 5 of the paper finds the filter most sensitive to W_A, M_B and I_yy. Here those parameters
(selectable) join the state as log scale factors p (λ = λ_nominal · e^p, W_B = L − W_A), with a prior
N(0, σ_p²) around the nominal values and a slow random walk, and are estimated jointly with
x = (x_c, ẋ_c, θ, θ̇, v) from the same wheel motion and camera frames.

Between frames the plant (21) is propagated with the current parameter estimate through every wheel
sample; its sensitivity to the parameters over the interval, ∂x/∂s, comes from the same augmented
system as the sensitivity study (eq 38: ∂A/∂λ, ∂B/∂λ by complex step, vehicle/derivatives.py), so
the augmented transition is F = [[Φⁿ, ∂x/∂p], [0, I]]. The camera update is the IEKF's. The log scale
keeps the parameters positive and makes 1/M_B, 1/I_yy in A less nonlinear in the estimated quantity.
"""

from __future__ import annotations

import numpy as np

from estimator.base import CameraModel, FrameReport, LandmarkMap, Observation
from estimator.config import FilterConfig
from estimator.iekf import KineticIEKF, divergence_threshold, iterated_update
from estimator.measurement import measurement_function
from estimator.plant import LinearPlant
from vehicle.derivatives import sensitivity_system
from vehicle.halfcar import HalfCarModel


class KineticAdaptive(KineticIEKF):
    """Joint estimation of the body state and parameter scale factors (default W_A, M_B, I_yy)."""

    name = "kinetic-adaptive"
    parameters: tuple[str, ...] = ("W_A", "M_B", "I_yy")
    prior_sigma = 0.5  # σ of each log scale factor's prior N(0, σ²)
    drift = 1e-4  # random-walk density of the log scale factors [1/s]

    def __init__(self, config: FilterConfig) -> None:
        super().__init__(config)
        self.nominal = config.vehicle

    def start(self, landmarks: LandmarkMap, camera: CameraModel, t0: float) -> None:
        super().start(landmarks, camera, t0)
        p = len(self.parameters)
        self.log_scale = np.zeros(p)
        P = np.zeros((5 + p, 5 + p))
        P[:5, :5] = self.P
        P[5:, 5:] = np.eye(p) * self.prior_sigma**2
        self.P_aug = P
        self._buffer_t: list[float] = []
        self._buffer_u: list[np.ndarray] = []

    # the plant changes with the parameter estimate: propagate at the frame, through the buffered samples
    def propagate(self, times: np.ndarray, x_w: np.ndarray) -> None:
        self._buffer_t.extend(np.asarray(times, dtype=float).tolist())
        self._buffer_u.extend(np.asarray(x_w, dtype=float))

    def vehicle(self):
        return self.nominal.scaled(**dict(zip(self.parameters, np.exp(self.log_scale).tolist())))

    def _advance(self, t_frame: float) -> None:
        times = np.array(self._buffer_t)
        u = np.array(self._buffer_u).reshape(-1, 4)
        self._buffer_t, self._buffer_u = [], []
        if self.u_prev is None and len(times):
            self.u_prev = u[0]
        later = times > self.t + 1e-12
        if (~later).any():
            self.u_prev = u[~later][-1]
        times, u = times[later], u[later]
        params = self.vehicle()
        A, B = HalfCarModel(params).body_matrices
        plant = LinearPlant(A, B, np.diag(self.config.process_noise))
        p = len(self.parameters)
        F_aug = np.eye(5 + p)
        Q_aug = np.zeros((5 + p, 5 + p))
        if len(times):
            dt = float(np.median(np.diff(np.concatenate(([self.t], times)))))
            n = len(times)
            sensitivity = LinearPlant(*sensitivity_system(params, self.parameters, relative=True), np.zeros((5 * (p + 1),) * 2))
            z = np.zeros(5 * (p + 1))
            z[:5] = self.x
            z, _ = sensitivity.propagate(z, np.zeros((z.size, z.size)), self.u_prev, u, dt)
            Phi_n, Q_n = plant.transition(dt, n)
            self.x = z[:5]
            F_aug[:5, :5] = Phi_n
            F_aug[:5, 5:] = z[5:].reshape(p, 5).T
            Q_aug[:5, :5] = Q_n
            Q_aug[5:, 5:] = np.eye(p) * self.drift * n * dt
            self.u_prev = u[-1]
            self.t = times[-1]
        if t_frame > self.t + 1e-12:  # a frame between samples: hold the input
            self.x, _ = plant.propagate_held(self.x, np.eye(5), self.u_prev if self.u_prev is not None else np.zeros(4), t_frame - self.t)
            self.t = t_frame
        self.P_aug = F_aug @ self.P_aug @ F_aug.T + Q_aug

    def update(self, frame: Observation) -> FrameReport:
        self._advance(frame.t)
        p = len(self.parameters)
        index = self._index
        keep = np.array([i in index for i in frame.ids.tolist()], dtype=bool) & np.isfinite(frame.xy).all(axis=1)
        ids = frame.ids[keep]
        x_aug = np.concatenate((self.x, self.log_scale))
        report = FrameReport(t=frame.t, x=self.x, P=self.P_aug[:5, :5], rejected=int((~keep).sum()), diverged=self.diverged)
        if len(ids):
            positions = self.landmarks.positions[[index[i] for i in ids.tolist()]]
            h5 = measurement_function(positions, self.camera, frame.t)

            def h_fn(xa):
                h, H = h5(xa[:5])
                return h, np.hstack((H, np.zeros((H.shape[0], p))))

            x_aug, P, iterations, innovation, nis, h_post = iterated_update(
                x_aug, self.P_aug, frame.xy[keep].reshape(-1), self._r_diag(len(ids)), h_fn,
                self.config.max_iterations, self.config.tolerance,
            )
            self.P_aug = P
            self.x, self.log_scale = x_aug[:5], np.clip(x_aug[5:], -3.0, 3.0)
            dof = 2 * len(ids)
            self._over_threshold = self._over_threshold + 1 if nis > divergence_threshold(dof) else 0
            self.diverged = self.diverged or self._over_threshold >= 3
            report = FrameReport(t=frame.t, x=self.x, P=self.P_aug[:5, :5], innovation=innovation, nis=nis, dof=dof,
                                 iterations=iterations, landmarks=len(ids), rejected=int((~keep).sum()),
                                 diverged=self.diverged, predicted_xy=h_post.reshape(-1, 2))
        self.P = self.P_aug[:5, :5]
        params = self.vehicle()
        report.parameters = {  # value and its σ (first order: σ_λ = λ σ_p)
            name: (float(getattr(params, name)), float(getattr(params, name) * np.sqrt(self.P_aug[5 + i, 5 + i])))
            for i, name in enumerate(self.parameters)
        }
        return report


__all__ = ["KineticAdaptive"]
