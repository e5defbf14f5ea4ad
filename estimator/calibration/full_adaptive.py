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
from ridelog.estimator.config import CalibrationSettings, EstimatorSettings
from ridelog.estimator.core.kernels import camera_measurement
from ridelog.estimator.full.config import KineticFullConfig
from ridelog.estimator.full.kinetic_full import KineticFull
from ridelog.estimator.full.register import CORE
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

    def filter_at(self, theta: np.ndarray, smoothing: bool = False,
                  schedule: list[tuple[float, float]] | None = None) -> _WhitenedRun:
        """`kinetic-full` at θ (`run_config`; p alone is θ without the speed) through the buffered calls, its
        whitened innovations kept; with `smoothing` its body states at the frames carried to the end of the
        log; with `schedule` its register model at those (speed, σ_v) keys (`_WhitenedRun`; not with the
        speed held, whose keys do not flip)."""
        theta = np.asarray(theta, dtype=float)
        if self.speed_from_delay and theta.size == len(self.parameters):
            theta = np.r_[theta, self.theta[-1]]
        run = _WhitenedRun(self.run_config(theta), smoothing, None if self.speed_from_delay else schedule, self.calibration.smoother_lag)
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
        self.calibration_result = best
        return best

    def calibrated_speed(self) -> tuple[float, float] | None:
        """(v̂, σ_v) of the calibration with `speed_from_delay`, else None."""
        if not self.speed_from_delay:
            return None
        return self._v_ref + float(self.theta[-1]), float(np.sqrt(self.theta_cov[-1, -1]))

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
        final = self.filter_at(self.theta, smoothing=self.smoothed_states)
        reports = final.smoothed_reports() if self.smoothed_states else final.reports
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
                run = self.filter_at(self.theta + sign * step, self.smoothed_states, schedule)
                states.append(np.array([r.x for r in (run.smoothed_reports() if self.smoothed_states else run.reports)]))
            J[:, :, i] = (states[0] - states[1]) / (2 * h)
        for k, report in enumerate(reports):
            report.P = report.P + J[k] @ self.theta_cov @ J[k].T


class _WhitenedRun(KineticFull):
    """`kinetic-full` keeping its whitened innovations: the accelerometers' and each frame's L⁻¹ν at the prior.

    With `smoothing`, a smoother by state augmentation: after each frame's update a copy of the body state
    joins the state as a static state (constant, unmeasured: `register_pass` carries it, its
    cross-covariance with the rest updated by every later sample and frame), so at the end of the log
    each copy's mean and covariance are the body state at its frame given the whole log (the fixed-interval
    smoother of the model linearised along the forward pass)."""

    def __init__(self, config: KineticFullConfig, smoothing: bool = False, schedule: list[tuple[float, float]] | None = None,
                 lag: int = 0) -> None:
        super().__init__(config)
        self.smoothing = smoothing
        #: frames a copy is carried (0: to the end): the oldest copy leaves the state when there are more
        self.lag = lag
        #: the (model speed, σ_v) keys of the register's model, one per use, in order: followed if given
        #: (so a run at another p is linearised as the reference run was, its innovations smooth in p), else
        #: recorded from this run's own estimates
        self.schedule: list[tuple[float, float]] = [] if schedule is None else schedule
        self._follow = schedule is not None
        self._uses = 0
        self._at_start = False

    def _register_stationary(self) -> np.ndarray:
        self._at_start = True  # the start's law (cached per model: computed or not) is not in the schedule
        try:
            return super()._register_stationary()
        finally:
            self._at_start = False

    def phase_key(self) -> tuple[float, float]:
        if self._at_start:
            return super().phase_key()
        if self._follow and self._uses < len(self.schedule):
            key = self.schedule[self._uses]
        else:
            key = super().phase_key()
            if not self._follow:
                self.schedule.append(key)
        self._uses += 1
        return key

    def start(self, landmarks: LandmarkMap, camera: CameraModel, t0: float) -> None:
        self._accelerometer_residuals: list[np.ndarray] = []
        super().start(landmarks, camera, t0)
        self._accelerometer_residuals = []  # not the start's run-in (no samples)
        self.reports: list[FrameReport] = []
        self._camera_residuals: list[np.ndarray] = []
        self._copies: list[int] = []  # the frames whose copies are in the state, oldest first
        self._left: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # the copies that left it (`lag`): frame → (x, P)

    def _copy_body(self) -> None:
        """The body state joins the state as a static copy (its row and column of P copied), after the
        static states already there; beyond `lag` copies the oldest leaves, its mean and covariance kept."""
        body, n = self._body, self.x.size
        x = np.concatenate((self.x, self.x[body]))
        P = np.empty((n + body.size, n + body.size))
        P[:n, :n] = self.P
        P[:n, n:] = self.P[:, body]
        P[n:, :n] = self.P[body, :]
        P[n:, n:] = self.P[self._body_block]
        self._copies.append(len(self.reports))  # the frame being updated (its report is appended after)
        if self.lag and len(self._copies) > self.lag:
            first = self._static_start()
            idx = np.arange(first, first + body.size)
            self._left[self._copies.pop(0)] = (x[idx].copy(), P[np.ix_(idx, idx)].copy())
            keep = np.r_[0:first, first + body.size : x.size]
            x, P = x[keep], P[np.ix_(keep, keep)]
        self.x, self.P = x, P

    def _static_start(self) -> int:
        """The index of the first static state (after the core and the knot ring)."""
        return CORE + self.layout.knots

    def smoothed_reports(self) -> list[FrameReport]:
        """The reports with each frame's body state and covariance smoothed (its copy's: over the whole log,
        or over the next `lag` frames)."""
        first, size = self._static_start(), self._body.size
        carried = {frame: first + j * size for j, frame in enumerate(self._copies)}
        for k, report in enumerate(self.reports):
            if k in self._left:
                report.x, report.P = self._left[k]
            elif k in carried:
                idx = np.arange(carried[k], carried[k] + size)
                report.x, report.P = self.x[idx].copy(), self.P[np.ix_(idx, idx)].copy()
        return self.reports

    def accelerometer_innovations(self, white: np.ndarray) -> None:
        self._accelerometer_residuals.append(white.copy())  # (samples, 2), NaN where a channel had none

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
        report = super().update(frame)
        if self.smoothing:
            self._copy_body()
        return report

    def residuals(self) -> np.ndarray:
        """Every whitened innovation of the run, stacked: the accelerometers', then the frames'."""
        accelerometers = [w[np.isfinite(w)] for w in self._accelerometer_residuals]
        return np.concatenate([np.empty(0), *accelerometers, *self._camera_residuals])


__all__ = ["KineticFullAdaptive"]
