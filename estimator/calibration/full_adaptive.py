"""`kinetic-full-adaptive`: `kinetic-full` with W_A, M_B, I_yy (selectable) calibrated from an
accelerometer-only log.

The parameters are log scale factors p (λ = λ_nominal e^p, W_B = L − W_A, Section 5) with the prior
N(0, σ_p²) of the `[calibration]` table, calibrated offline by the filter-error method, as
`kinetic-adaptive` calibrates them on the paper's wheel-state logs: for given p, `kinetic-full` (the
whole half-car of eq 17 with its road, fed by the 1 kHz accelerometers, eq 28 at the frames) runs over
the buffered log at λ(p) and gives its innovations, each whitened by its predicted variance: every
accelerometer sample's ν/√s (the register filter's scalar updates, eq 17's wheel rows, which carry W_A
directly and M_B, I_yy through the body's response) and every frame's L⁻¹ν with ν = z − h(x̄),
S = H P̄ Hᵀ + R = L Lᵀ at the prior (the iterated update's first linearisation). Then

    p̂ = argmin_p  ½ Σ ‖whitened innovations(p)‖² + ½ ‖p / σ_p‖²,

trust-region Gauss-Newton from the best points of the grid p_i ∈ {−σ_p, 0, σ_p} (`starts` of them),
and Σ_p = (JᵀJ)⁻¹ at p̂. The states are those of `kinetic-full` at λ(p̂) over the whole log (a smoother by
state augmentation), each frame reporting p̂ and its σ.

With `[calibration] speed_from_delay` the constant speed v (eq 20) is calibrated with p: each run holds v
fixed at its candidate (no uncertainty, the register's model at that v exactly, no δ term), so the rear
wheel's accelerometer, which reads the front road L/v earlier through the register, measures the delay
and with it v; the prior on v is the `[kinetic_full]` table's initial (v, σ_v).

`delay = "register"` only (the accelerometer innovations come from the register filter).
docs/kinetic-full.md, "Self-calibration on accelerometer logs", has the figures.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import OptimizeResult, least_squares

from ridelog.errors import ConfigError
from ridelog.estimator.base import CameraModel, FrameReport, LandmarkMap, Observation
from ridelog.estimator.calibration.whitened_run import SmoothedRun, WhitenedRun
from ridelog.estimator.config import CalibrationSettings, EstimatorSettings
from ridelog.estimator.full.config import KineticFullConfig
from ridelog.estimator.full.kinetic_full import KineticFull
from ridelog.vehicle.parameters import VehicleParameters

#: The whitened residual of a run that fails (a model so wrong that S is not positive definite).
_FAILED = 1e3
#: With `speed_from_delay`, a run's speed is held at its candidate: σ_v at the start, and the model speed's step [m/s].
_HELD_SPEED_SIGMA = 1e-9
_HELD_SPEED_STEP = 1e-9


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
    #: The states from the whole log (the final pass a smoother by state augmentation); False: the forward pass.
    smoothed_states: bool = True
    #: The default calibration settings (the settings file's `[calibration]` table replaces them).
    calibration: CalibrationSettings = CalibrationSettings()

    def __init__(self, config: KineticFullConfig | None = None, calibration: CalibrationSettings | None = None) -> None:
        super().__init__(config)
        if not self.register:
            raise ConfigError(f'kinetic-full-adaptive: [kinetic_full] delay = "{self.config.delay}"; the calibration '
                              'needs delay = "register" (its filter gives the accelerometer innovations)')
        self.nominal: VehicleParameters = self.config.vehicle
        if calibration is not None:
            self.calibration = calibration
        self.parameters: tuple[str, ...] = tuple(self.calibration.parameters)
        #: v calibrated with p (the last entry of θ = (p, v − v_ref)), from the delay between the wheels' roads
        self.speed_from_delay: bool = self.calibration.speed_from_delay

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
        self._v_ref = float(self.config.initial_state[4])  # θ's speed origin: the forward pass's v̂ (`calibrate`)
        self.theta = self._theta(self.log_scale, self._v_ref)
        self.theta_cov = np.diag(self._prior_sigmas() ** 2)
        self.evaluations = 0
        self._schedule: list[tuple[float, float]] | None = None
        self._count = None

    def propagate(self, times: np.ndarray, accel: np.ndarray) -> None:
        self._calls.append(BufferedCall(times=np.array(times, dtype=float), accel=np.array(accel, dtype=float)))
        super().propagate(times, accel)

    def update(self, frame: Observation) -> FrameReport:
        self._calls.append(BufferedCall(frame=frame))
        return super().update(frame)

    # -- the calibrated vector θ: p, then (with `speed_from_delay`) v − v_ref ------------------------
    def _theta(self, log_scale: np.ndarray, speed: float) -> np.ndarray:
        return np.r_[log_scale, [speed - self._v_ref] if self.speed_from_delay else []]

    def _prior_sigmas(self) -> np.ndarray:
        """θ's prior σ: σ_p for each p, the `[kinetic_full]` table's initial σ_v for v."""
        sd = [self.calibration.prior_sigma] * len(self.parameters)
        return np.array(sd + ([self.config.initial_sigma[4]] if self.speed_from_delay else []))

    def _prior_residuals(self, theta: np.ndarray) -> np.ndarray:
        """(θ − prior mean) / prior σ: p / σ_p, and (v − v_0) / σ_v0 with v_0, σ_v0 the filter's initial speed."""
        mean = np.r_[np.zeros(len(self.parameters)), [self.config.initial_state[4] - self._v_ref] if self.speed_from_delay else []]
        return (theta - mean) / self._prior_sigmas()

    # -- a run of kinetic-full over the buffered log ------------------------------------------------
    def vehicle(self, log_scale: np.ndarray | None = None) -> VehicleParameters:
        """The filter's vehicle at log scale factors p (default: the current estimate; θ's p part if longer)."""
        p = self.log_scale if log_scale is None else np.asarray(log_scale)[: len(self.parameters)]
        return self.nominal.scaled(**dict(zip(self.parameters, np.exp(p).tolist())))

    def run_config(self, theta: np.ndarray) -> KineticFullConfig:
        """`kinetic-full`'s settings for a run at θ: the vehicle at λ(p), the calibration's knot spacing, and with
        `speed_from_delay` v held at v_ref + θ_v (σ_v ~ 0, no process noise on v, the model at that v exactly, its
        dependence on v not carried: the calibration's own derivative in θ_v measures it)."""
        cal, config = self.calibration, replace(self.config, vehicle=self.vehicle(theta))
        if cal.register_knot_samples is not None:
            config = replace(config, register_knot_samples=cal.register_knot_samples)
        if self.speed_from_delay:
            v = self._v_ref + float(theta[len(self.parameters)])
            config = replace(config, initial_state=(*config.initial_state[:4], v),
                             initial_sigma=(*config.initial_sigma[:4], _HELD_SPEED_SIGMA),
                             speed_noise=0.0, speed_step=_HELD_SPEED_STEP, register_speed_scale=0.0,
                             register_speed_jacobian=0.0)
        return config

    def filter_at(self, theta: np.ndarray, schedule: list[tuple[float, float]] | None = None) -> WhitenedRun:
        """`kinetic-full` at θ (`run_config`; p alone is θ without the speed) through the buffered calls, its
        whitened innovations kept; with `schedule` its register model at those (speed, σ_v) keys
        (`WhitenedRun`; not with the speed held, whose keys do not flip)."""
        return self._replay(WhitenedRun(self.run_config(self._full_theta(theta)), self._followed(schedule)))

    def smoother_at(self, theta: np.ndarray, schedule: list[tuple[float, float]] | None = None) -> SmoothedRun:
        """`filter_at` with the body states at the frames carried to the end of the log (or `smoother_lag`
        frames on): its `states` smoothed (`SmoothedRun`)."""
        run = SmoothedRun(self.run_config(self._full_theta(theta)), self._followed(schedule), self.calibration.smoother_lag)
        return self._replay(run)

    def _final_run(self, theta: np.ndarray, schedule: list[tuple[float, float]] | None = None) -> WhitenedRun:
        """The final pass at θ: the smoother (`smoothed_states`) or the forward pass."""
        return self.smoother_at(theta, schedule) if self.smoothed_states else self.filter_at(theta, schedule)

    def _full_theta(self, theta: np.ndarray) -> np.ndarray:
        """θ, p alone completed with the calibrated speed (`speed_from_delay`)."""
        theta = np.asarray(theta, dtype=float)
        if self.speed_from_delay and theta.size == len(self.parameters):
            theta = np.r_[theta, self.theta[-1]]
        return theta

    def _followed(self, schedule: list[tuple[float, float]] | None) -> list[tuple[float, float]] | None:
        return None if self.speed_from_delay else schedule

    def _replay(self, run: WhitenedRun) -> WhitenedRun:
        """The run through the buffered calls."""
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
            run = self.filter_at(p, schedule=self._schedule)
            r = run.residuals()
        except np.linalg.LinAlgError:
            r = None
        if r is None or not np.isfinite(r).all():  # (a run the NIS watch flags keeps its innovations: large, not failed)
            r = np.full(self._residual_count(), _FAILED)
        return np.concatenate((r, self._prior_residuals(p)))

    def _residual_count(self) -> int:
        count = getattr(self, "_count", None)
        if count is None:
            count = self._count = self.filter_at(self._theta(np.zeros(len(self.parameters)), self._v_ref),
                                                 schedule=self._schedule).residuals().size
        return count

    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        lower, upper = self.calibration.log_scale_bounds(self.nominal)
        if self.speed_from_delay:
            b = self.calibration.speed_bound
            lower, upper = np.r_[lower, -b], np.r_[upper, b]
        return lower, upper

    def _steps(self) -> np.ndarray:
        """θ's finite-difference steps: `diff_step` in p, `speed_diff_step` in v."""
        cal = self.calibration
        return np.r_[np.full(len(self.parameters), cal.diff_step), [cal.speed_diff_step] if self.speed_from_delay else []]

    def calibrate(self) -> OptimizeResult:
        """p̂ and Σ_p from the whole log: the grid's best points, then trust-region Gauss-Newton (Jacobian by
        differences); Σ_p = (JᵀJ)⁻¹ at p̂. Sets `log_scale`, `log_scale_cov`.

        The register's model is evaluated at the speed and σ_v the filter has estimated, rounded
        (`speed_step`, quarter octaves), so a run's innovations jump where a rounding flips. The calibration
        runs therefore follow one run's schedule of those keys (the nominal run's for the grid and the first
        optimisation, then p̂'s for a last one from p̂): smooth in p, as Gauss-Newton's differences need.

        With `speed_from_delay` θ = (p, v − v_ref), v_ref the forward pass's v̂; the grid is over p at v_ref.
        Sets `theta`, `theta_cov` too."""
        cal = self.calibration
        k = len(self.parameters)
        if self.speed_from_delay:
            self._v_ref = float(self.x[self.layout.v])
        lower, upper = self._bounds()
        origin = self._theta(np.zeros(k), self._v_ref)
        self._schedule = self.filter_at(origin).schedule
        grid = np.array(list(itertools.product((-1.0, 0.0, 1.0), repeat=k))) * cal.prior_sigma
        grid = np.clip(np.hstack((grid, np.zeros((len(grid), origin.size - k)))), lower, upper)
        costs = [float(np.sum(self._residuals(g) ** 2)) for g in grid]
        best = min((self._optimise(start) for start in grid[np.argsort(costs)[: cal.starts]]), key=lambda r: r.cost)
        self._schedule = self.filter_at(best.x).schedule  # linearised at p̂
        best = self._optimise(best.x)
        self.theta, self.theta_cov = best.x, np.linalg.pinv(best.jac.T @ best.jac)
        self.log_scale, self.log_scale_cov = self.theta[:k], self.theta_cov[:k, :k]
        return best

    def _optimise(self, start: np.ndarray) -> OptimizeResult:
        """Trust-region Gauss-Newton (scipy's `least_squares`, Jacobian by differences) from `start`."""
        cal = self.calibration
        lower, upper = self._bounds()
        scale = np.r_[np.full(len(self.parameters), cal.prior_sigma), [cal.speed_diff_step * 10] if self.speed_from_delay else []]
        return least_squares(self._residuals, np.clip(start, lower, upper), bounds=(lower, upper), method="trf",
                             diff_step=self._steps(), x_scale=scale, max_nfev=cal.max_evaluations,
                             xtol=cal.step_tolerance, ftol=cal.cost_tolerance)

    def parameter_estimates(self) -> dict[str, tuple[float, float]]:
        """{name: (λ̂, σ_λ = λ̂ σ_p)} at the calibration."""
        params, sd = self.vehicle(), np.sqrt(np.diag(self.log_scale_cov))
        return {name: (float(getattr(params, name)), float(getattr(params, name) * sd[i])) for i, name in enumerate(self.parameters)}

    def finish(self) -> list[FrameReport]:
        """The calibration, then `kinetic-full` at λ(p̂) over the whole log; every frame reports p̂."""
        if not any(call.frame is not None for call in self._calls):
            return []
        self.calibrate()
        final = self._final_run(self.theta)
        reports = final.states()
        if self.calibration.consider:
            self._add_parameter_share(reports, final.schedule)
        estimates = self.parameter_estimates()
        for report in reports:
            report.parameters = estimates
        self.diverged = final.diverged
        self.x, self.P = reports[-1].x, reports[-1].P
        return reports

    def _add_parameter_share(self, reports: list[FrameReport], schedule: list[tuple[float, float]]) -> None:
        """Each frame's covariance plus what θ̂'s uncertainty adds: P_k += J_k Σ_θ J_kᵀ, J_k = ∂x̂_k/∂θ by
        central differences of the final pass (on its schedule of the register's keys, so smooth in p)."""
        steps = self._steps()
        J = np.zeros((len(reports), 5, steps.size))
        for i, h in enumerate(steps):
            step = h * np.eye(steps.size)[i]
            states = []
            for sign in (1.0, -1.0):
                states.append(np.array([r.x for r in self._final_run(self.theta + sign * step, schedule).states()]))
            J[:, :, i] = (states[0] - states[1]) / (2 * h)
        for k, report in enumerate(reports):
            report.P = report.P + J[k] @ self.theta_cov @ J[k].T


__all__ = ["KineticFullAdaptive"]
