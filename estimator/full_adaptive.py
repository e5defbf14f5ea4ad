"""`kinetic-full-adaptive`: `kinetic-full` with W_A, M_B, I_yy (selectable) calibrated from an
accelerometer-only log.

The parameters are log scale factors p (λ = λ_nominal e^p, W_B = L − W_A, Section 5) with the prior
N(0, σ_p²) of the `[calibration]` table, calibrated offline by the filter-error method, as
`kinetic-adaptive` calibrates them on the paper's wheel-state logs: for given p, `kinetic-full` (the
whole half-car of eq 17 with its road, fed by the 1 kHz accelerometers, eq 28 at the frames) runs over
the buffered log at λ(p), and each frame's camera innovation is whitened by its predicted covariance,
L⁻¹ν with ν = z − h(x̄), S = H P̄ Hᵀ + R = L Lᵀ at the prior (the iterated update's first
linearisation). Then

    p̂ = argmin_p  ½ Σ_k ‖L_k⁻¹ ν_k(p)‖² + ½ ‖p / σ_p‖²,

trust-region Gauss-Newton from the best points of the grid p_i ∈ {−σ_p, 0, σ_p} (`starts` of them),
and Σ_p = (JᵀJ)⁻¹ at p̂. The states are those of `kinetic-full` at λ(p̂) over the whole log (a forward
pass), each frame reporting p̂ and its σ.

The accelerometer samples enter the cost through the state they leave at each frame; their own
innovations (the wheel rows of eq 17 carry W_A directly) are not in it: the compiled register filter
does not return them. docs/kinetic-full.md, "Self-calibration", has the figures and what is left.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import OptimizeResult, least_squares

from ridelog.estimator.base import CameraModel, FrameReport, LandmarkMap, Observation
from ridelog.estimator.config import CalibrationSettings, EstimatorSettings
from ridelog.estimator.full_config import KineticFullConfig
from ridelog.estimator.kernels import camera_measurement
from ridelog.estimator.kinetic_full import KineticFull
from ridelog.vehicle.parameters import VehicleParameters

#: The whitened residual of a run that fails (a model so wrong that S is not positive definite).
_FAILED = 1e3


@dataclass(frozen=True)
class BufferedCall:
    """One call the engine made: samples (times, accel) or a frame."""

    times: np.ndarray | None = None
    accel: np.ndarray | None = None
    frame: Observation | None = None


class KineticFullAdaptive(KineticFull):
    """Offline self-calibration of W_A, M_B, I_yy (selectable) on `kinetic-full`, then `kinetic-full` at them."""

    name = "kinetic-full-adaptive"
    offline = True
    #: The default calibration settings (the settings file's `[calibration]` table replaces them).
    calibration: CalibrationSettings = CalibrationSettings()

    def __init__(self, config: KineticFullConfig | None = None, calibration: CalibrationSettings | None = None) -> None:
        super().__init__(config)
        self.nominal: VehicleParameters = self.config.vehicle
        if calibration is not None:
            self.calibration = calibration
        self.parameters: tuple[str, ...] = tuple(self.calibration.parameters)

    @classmethod
    def from_settings(cls, settings: EstimatorSettings) -> KineticFullAdaptive:
        """The filter of the `[kinetic_full]` table, calibrating as the `[calibration]` table says."""
        return cls(settings.kinetic_full, settings.calibration)

    # -- online: the nominal filter, and the log buffered ------------------------------------------
    def start(self, landmarks: LandmarkMap, camera: CameraModel, t0: float) -> None:
        super().start(landmarks, camera, t0)
        self._t0 = t0
        self._calls: list[BufferedCall] = []
        self.log_scale = np.zeros(len(self.parameters))
        self.log_scale_cov = np.eye(len(self.parameters)) * self.calibration.prior_sigma**2
        self.evaluations = 0

    def propagate(self, times: np.ndarray, accel: np.ndarray) -> None:
        self._calls.append(BufferedCall(times=np.array(times, dtype=float), accel=np.array(accel, dtype=float)))
        super().propagate(times, accel)

    def update(self, frame: Observation) -> FrameReport:
        self._calls.append(BufferedCall(frame=frame))
        return super().update(frame)

    # -- a run of kinetic-full over the buffered log ------------------------------------------------
    def vehicle(self, log_scale: np.ndarray | None = None) -> VehicleParameters:
        """The filter's vehicle at log scale factors p (default: the current estimate)."""
        p = self.log_scale if log_scale is None else log_scale
        return self.nominal.scaled(**dict(zip(self.parameters, np.exp(p).tolist())))

    def filter_at(self, log_scale: np.ndarray) -> _WhitenedRun:
        """`kinetic-full` at λ(p) through the buffered calls, its whitened innovations kept."""
        run = _WhitenedRun(replace(self.config, vehicle=self.vehicle(log_scale)))
        run.start(self.landmarks, self.camera, self._t0)
        for call in self._calls:
            if call.frame is None:
                run.propagate(call.times, call.accel)
            else:
                run.reports.append(run.update(call.frame))
        return run

    def _residuals(self, p: np.ndarray) -> np.ndarray:
        """The whitened innovations of the run at λ(p), and the prior's p / σ_p (the MAP cost's residuals)."""
        self.evaluations += 1
        try:
            run = self.filter_at(p)
            r = run.residuals()
        except np.linalg.LinAlgError:
            r = None
        if r is None or not np.isfinite(r).all() or run.diverged:
            r = np.full(self._residual_count(), _FAILED)
        return np.concatenate((r, p / self.calibration.prior_sigma))

    def _residual_count(self) -> int:
        count = getattr(self, "_count", None)
        if count is None:
            count = self._count = self.filter_at(np.zeros(len(self.parameters))).residuals().size
        return count

    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        b = self.calibration.bound
        lower, upper = np.full(len(self.parameters), -b), np.full(len(self.parameters), b)
        if "W_A" in self.parameters:  # keep W_B = L − W_A ≥ 1 % of L
            i = self.parameters.index("W_A")
            upper[i] = min(b, math.log(0.99 * self.nominal.wheelbase / self.nominal.W_A))
        return lower, upper

    def calibrate(self) -> OptimizeResult:
        """p̂ and Σ_p from the whole log: the grid's best point, then trust-region Gauss-Newton (Jacobian by
        differences); Σ_p = (JᵀJ)⁻¹ at p̂. Sets `log_scale`, `log_scale_cov`."""
        cal = self.calibration
        k = len(self.parameters)
        lower, upper = self._bounds()
        grid = np.clip(np.array(list(itertools.product((-1.0, 0.0, 1.0), repeat=k))) * cal.prior_sigma, lower, upper)
        costs = [float(np.sum(self._residuals(g) ** 2)) for g in grid]
        best = None
        for start in grid[np.argsort(costs)[: cal.starts]]:
            result = least_squares(self._residuals, start, bounds=(lower, upper), method="trf", diff_step=cal.diff_step,
                                   x_scale=cal.prior_sigma, max_nfev=cal.max_evaluations, xtol=cal.step_tolerance,
                                   ftol=cal.cost_tolerance)
            if best is None or result.cost < best.cost:
                best = result
        self.log_scale, self.log_scale_cov = best.x, np.linalg.pinv(best.jac.T @ best.jac)
        self.calibration_result = best
        return best

    def parameter_estimates(self) -> dict[str, tuple[float, float]]:
        """{name: (λ̂, σ_λ = λ̂ σ_p)} at the calibration."""
        params, sd = self.vehicle(), np.sqrt(np.diag(self.log_scale_cov))
        return {name: (float(getattr(params, name)), float(getattr(params, name) * sd[i])) for i, name in enumerate(self.parameters)}

    def finish(self) -> list[FrameReport]:
        """The calibration, then `kinetic-full` at λ(p̂) over the whole log; every frame reports p̂."""
        if not any(call.frame is not None for call in self._calls):
            return []
        self.calibrate()
        final = self.filter_at(self.log_scale)
        estimates = self.parameter_estimates()
        for report in final.reports:
            report.parameters = estimates
        self.x, self.P, self.diverged = final.x, final.P, final.diverged
        return final.reports


class _WhitenedRun(KineticFull):
    """`kinetic-full` keeping each frame's whitened innovation L⁻¹ν at the prior."""

    def start(self, landmarks: LandmarkMap, camera: CameraModel, t0: float) -> None:
        super().start(landmarks, camera, t0)
        self.reports: list[FrameReport] = []
        self._camera_residuals: list[np.ndarray] = []

    def update(self, frame: Observation) -> FrameReport:
        if frame.t > self.t + 1e-12:
            self._predict(frame.t - self.t)
            self.t = float(frame.t)
        used = self._selector.usable(frame)
        if used.z.size:
            x, P = self.x[self._body], self.P[self._body_block]
            h, H = np.empty(used.z.size), np.empty((used.z.size, 5))
            g = self._camera_args
            camera_measurement(np.ascontiguousarray(x), float(frame.t), self._rows[used.landmarks], g.focal_length, g.d0, g.l, h, H)
            S = H @ P @ H.T + np.diag(np.tile(self._r_xy, used.z.size // 2))
            self._camera_residuals.append(np.linalg.solve(np.linalg.cholesky(S), used.z - h))
        return super().update(frame)

    def residuals(self) -> np.ndarray:
        """The frames' whitened innovations, stacked."""
        return np.concatenate(self._camera_residuals) if self._camera_residuals else np.empty(0)


__all__ = ["KineticFullAdaptive"]
