"""`kinetic-adaptive`: the kinetic IEKF with the parameters it is most sensitive to calibrated from the log.

Section 5 of the paper finds the filter most sensitive to W_A, M_B and I_yy. Here those parameters
(selectable) are estimated from the same wheel motion and camera frames as the body state, as log
scale factors p (λ = λ_nominal · e^p, W_B = L − W_A, Section 5) with a prior N(0, σ_p²) around the
filter's nominal values.

The replay has the whole log, so the parameters are calibrated offline, by the filter-error method
(maximum a posteriori over p of the kinetic filter's own innovations): for given p the kinetic IEKF
(plant (21) with A(λ), B(λ) of eqs (23)-(24), camera (28)) runs over the log and gives the
innovations ν_k = z_k − h(x̄_k) with S_k = H_k P̄_k H_kᵀ + R. Then

    p̂ = argmin_p  ½ Σ_k ‖L_k⁻¹ ν_k(p)‖² + ½ ‖p / σ_p‖²,   S_k = L_k L_kᵀ,

a nonlinear least-squares problem (trust-region Gauss-Newton from the best points of a coarse grid,
Jacobian by finite differences), whose Gauss-Newton Hessian JᵀJ at p̂ gives Σ_p, the parameters'
covariance. Last, the kinetic IEKF runs once more at λ(p̂) as a consider (Schmidt-Kalman) filter: p
rides along in the state, held at p̂ with covariance Σ_p, its cross-covariance with x carried by the
transition [[Φⁿ, ∂x/∂p], [0, I]] with ∂x/∂p from the sensitivity system of eq (38)
(`vehicle/derivatives.py`), so the state's σ and the camera gain see what is not known about λ. The
states are those of the correctly structured causal filter given the calibrated parameters. By
default (`smoothed_states`) they come from the whole log instead (`smoothed_pass`: p estimated with
its prior, forward and Rauch-Tung-Striebel backward), the noise of its dynamics the `[kinetic]` Q or
the wheel states' own errors (`[calibration] smoother_noise`, `/wheel/state` logs only).

Why not the causal joint filter (the state augmented with p and updated by every frame, with the
same transition)? It linearises the dynamics in p at the current, possibly far-off estimate, and
with the kinetic filter's small process noise the errors made while p converges are locked into the
state and into an overconfident Σ_p: on the tuning seeds it was worse than the plain mismatched
filter (docs/estimators.md). The filter-error objective uses the
exact dynamics at each p, with no linearisation in p at all.

The parameters over time (`calibration_history`): the same calibration repeated on an expanding
window, the frames up to each checkpoint (every `checkpoint_every` frames with landmarks, the spacing
growing by `checkpoint_growth` later on, and the last frame with landmarks), each warm-started from
the previous checkpoint's p̂ (the first from the grid), with its own Gauss-Newton Σ_p. A frame reports
the latest checkpoint at or before it, what the data up to then say (before the first: the prior);
the last checkpoint is the whole-log calibration, which the states use.

The parts, one module each: the buffered log and its propagation schedule (`estimator/calibration/buffered_log.py`),
the calibration (the MAP over p and its repetition on the expanding windows, `estimator/calibration/filter_error.py`),
the calibration plan and its compiled runs (`estimator/calibration/plan.py`,
`estimator/calibration/kernels.py`), the checkpoints (`estimator/calibration/checkpoints.py`), the Python filter
passes, the compiled runs' reference (the same residuals to ~1e-12) and the causal final passes
(`estimator/calibration/consider.py`), the whole-log pass (`estimator/calibration/whole_log.py`); this module
is the estimator that drives them.

The online pass (what `update` reports while the log is read) is the kinetic IEKF at the nominal
parameters; the engine replaces those rows with `finish()`'s (an `offline` estimator).
"""

from __future__ import annotations

import bisect

import numpy as np

from ridelog.errors import ConfigError
from ridelog.estimator.base import CameraModel, FrameReport, LandmarkMap, Observation
from ridelog.estimator.calibration.buffered_log import BufferedFrame, BufferedLog
from ridelog.estimator.calibration.checkpoints import Checkpoint
from ridelog.estimator.calibration.consider import ConsiderParameters, FilterRun, calibration_pass, consider_pass, filter_pass
from ridelog.estimator.calibration.filter_error import FilterErrorCalibration
from ridelog.estimator.calibration.plan import CalibrationPlan, calibration_plan, plan_residuals
from ridelog.estimator.calibration.whole_log import EstimatedParameters, smoothed_pass
from ridelog.estimator.camera.iekf import KineticIEKF
from ridelog.estimator.config import CalibrationSettings, EstimatorSettings, FilterConfig
from ridelog.estimator.core.kernels import IterationSettings
from ridelog.estimator.core.plant import LinearPlant
from ridelog.estimator.full.config import MarkovRoadPrior
from ridelog.estimator.full.model import stationary_body_covariance
from ridelog.estimator.road.prior import RoadPrior
from ridelog.vehicle.derivatives import sensitivity_system
from ridelog.vehicle.halfcar import HalfCarModel
from ridelog.vehicle.parameters import VehicleParameters


class KineticAdaptive(KineticIEKF):
    """Offline self-calibration of W_A, M_B, I_yy (selectable) and the kinetic IEKF at the calibrated values."""

    #: Calibration runs in one compiled call each (`calibration_residuals`; same residuals to ~1e-12);
    #: False: the Python path, `python_residuals`, frame by frame.
    compiled_calibration: bool = True
    #: The states from the whole log (`smoothed_pass`: p estimated with its prior, the model linearised
    #: at p̂, forward and Rauch-Tung-Striebel backward); False: the causal consider filter at p̂.
    smoothed_states: bool = True

    name = "kinetic-adaptive"
    offline = True
    #: The default calibration settings (the settings file's `[calibration]` table replaces them).
    calibration: CalibrationSettings = CalibrationSettings()

    def __init__(self, config: FilterConfig, calibration: CalibrationSettings | None = None,
                 road: RoadPrior | None = None) -> None:
        super().__init__(config)
        self.nominal: VehicleParameters = config.vehicle
        if calibration is not None:
            self.calibration = calibration
        #: the road prior of `initial_law = "stationary"` (the [kinetic_full] table's; by default its default)
        self.road = road if road is not None else MarkovRoadPrior().prior()
        self.parameters: tuple[str, ...] = tuple(self.calibration.parameters)  # the order of p

    @classmethod
    def from_settings(cls, settings: EstimatorSettings) -> KineticAdaptive:
        """The filter of the `[kinetic]` table, calibrating as the `[calibration]` table says."""
        calibration = settings.calibration
        if calibration.smoother_noise == "wheel-states" and settings.wheel_motion.source != "wheel-state":
            raise ConfigError(f'calibration: smoother_noise = "wheel-states" needs wheel_motion.source = "wheel-state" '
                              f'(the wheel motion here comes from the {settings.wheel_motion.source}s)')
        return cls(settings.kinetic, calibration, settings.kinetic_full.road.prior())

    # -- online: the nominal kinetic filter, and the log buffered ------------------------------
    def start(self, landmarks: LandmarkMap, camera: CameraModel, t0: float) -> None:
        super().start(landmarks, camera, t0)
        self._t0 = t0
        self._pending_t: list[np.ndarray] = []
        self._pending_u: list[np.ndarray] = []
        self._frames: list[BufferedFrame] = []
        self._online_speed: list[float] = []  # the online pass's v after each frame (`initial_prior`)
        self.log_scale = np.zeros(len(self.parameters))
        self.log_scale_cov = np.eye(len(self.parameters)) * self.calibration.prior_sigma**2
        self.history: list[Checkpoint] = []

    def propagate(self, times: np.ndarray, x_w: np.ndarray) -> None:
        times = np.asarray(times, dtype=float)
        x_w = np.asarray(x_w, dtype=float).reshape(-1, 4)
        self._pending_t.append(times)
        self._pending_u.append(x_w)
        super().propagate(times, x_w)

    def update(self, frame: Observation) -> FrameReport:
        used = self.usable_observations(frame)
        self._frames.append(BufferedFrame(
            t=frame.t,
            times=np.concatenate(self._pending_t) if self._pending_t else np.empty(0),
            x_w=np.concatenate(self._pending_u) if self._pending_u else np.empty((0, 4)),
            positions=self.landmarks.positions[used.landmarks].reshape(-1, 3),
            z=np.asarray(used.z, dtype=float).reshape(-1),
            r_diag=self.measurement_noise(len(used.landmarks)),
            rejected=int(used.rejected),
        ))
        self._pending_t, self._pending_u = [], []
        report = super().update(frame)
        self._online_speed.append(float(report.x[4]))
        return report

    # -- offline: calibrate, then filter at the calibrated parameters -----------------------------
    def vehicle(self, log_scale: np.ndarray | None = None) -> VehicleParameters:
        """The filter's vehicle at log scale factors p (default: the current estimate)."""
        p = self.log_scale if log_scale is None else log_scale
        return self.nominal.scaled(**dict(zip(self.parameters, np.exp(p).tolist())))

    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        return self.calibration.log_scale_bounds(self.nominal)

    def calibration_plant(self, log_scale: np.ndarray) -> LinearPlant:
        """The plant of the calibration runs and the final pass: eq (21) with A(λ), B(λ) of (23)-(24) at λ(p)."""
        return self._plant(log_scale, self.config.process_noise)

    def smoother_plant(self) -> LinearPlant:
        """The whole-log pass's plant: `calibration_plant` at p̂, with no process noise on v if
        `smoother_constant_speed` and none at all with the wheel-state noise (its noise is the wheel
        states' errors)."""
        q = np.array(self.config.process_noise, dtype=float)
        if self.calibration.smoother_noise == "wheel-states":
            q[:] = 0.0
        elif self.calibration.smoother_constant_speed:
            q[4] = 0.0
        return self._plant(self.log_scale, q)

    def _plant(self, log_scale: np.ndarray, process_noise: np.ndarray | tuple[float, ...]) -> LinearPlant:
        """Eq (21) at λ(p) with the process noise Q = diag(process_noise)."""
        A, B = HalfCarModel(self.vehicle(log_scale)).body_matrices
        return LinearPlant(A, B, np.diag(process_noise))

    def _sensitivity(self, log_scale: np.ndarray) -> LinearPlant:
        """The sensitivity system of eq (38) at λ(p) (in the log scale factors), as a plant without noise."""
        k = len(self.parameters)
        return LinearPlant(*sensitivity_system(self.vehicle(log_scale), self.parameters, relative=True), np.zeros((5 * (k + 1),) * 2))

    def _log(self) -> BufferedLog:
        """The buffered frames with their propagation schedule (kept while no frame is added)."""
        cached = getattr(self, "_cached_log", None)
        if cached is None or len(cached.frames) != len(self._frames):
            cached = self._cached_log = BufferedLog(tuple(self._frames), self._t0)
        return cached

    def _filter_run(self, log_scale: np.ndarray, frames: int, tolerance: float) -> FilterRun:
        """The kinetic IEKF (eqs 21-24, 28) at λ(p) over the first `frames` buffered frames from `initial_prior`."""
        return FilterRun(self._log(), frames, self.calibration_plant(log_scale), self.camera, *self.initial_prior(log_scale, frames),
                         IterationSettings(int(self.config.max_iterations), float(tolerance)))

    def _filter_pass(self) -> list[FrameReport]:
        """The final pass of the plain kinetic IEKF at λ(p̂) over the whole log (`filter_pass`)."""
        return filter_pass(self._filter_run(self.log_scale, len(self._frames), self.config.tolerance))

    def _consider_pass(self) -> list[FrameReport]:
        """The final pass of the kinetic IEKF at λ(p̂) over the whole log as a consider filter over Σ_p (`consider_pass`)."""
        parameters = ConsiderParameters(self.log_scale, self.log_scale_cov, self._sensitivity(self.log_scale))
        return consider_pass(self._filter_run(self.log_scale, len(self._frames), self.config.tolerance), parameters)

    def _smoothed(self) -> list[FrameReport]:
        """The states from the whole log (`smoothed_pass`): p in the state with its prior N(0, σ_p²),
        the dynamics linearised at p̂ (the whole log's calibration), forward and backward; the noise of
        the dynamics the `[kinetic]` table's Q (`smoother_noise = "filter"`) or the wheel states' errors;
        the prior at the log start `smoother_prior`."""
        cal = self.calibration
        k = len(self.parameters)
        ratio = np.array(cal.wheel_state_variance_ratio, dtype=float) if cal.smoother_noise == "wheel-states" else None
        parameters = EstimatedParameters(np.zeros(k), np.eye(k) * cal.prior_sigma**2, self._sensitivity(self.log_scale),
                                         np.asarray(self.log_scale, dtype=float), ratio)
        run = FilterRun(self._log(), len(self._frames), self.smoother_plant(), self.camera, *self.smoother_prior(),
                        IterationSettings(int(self.config.max_iterations), float(self.config.tolerance)))
        return smoothed_pass(run, parameters)

    def initial_prior(self, log_scale: np.ndarray, frames: int) -> tuple[np.ndarray, np.ndarray]:
        """(x0, P0) at the log start of a pass at λ(p) over the first `frames` frames: the `[kinetic]`
        table's initial state and σ; with `initial_law = "stationary"` the body's block is its stationary
        law on the road prior instead (mean zero, `stationary_body_covariance` at λ(p) and at the online
        pass's speed after those frames), v's as the table's."""
        x0 = np.array(self.config.initial_state, dtype=float)
        P0 = np.diag(np.square(self.config.initial_sigma))
        if self.calibration.initial_law == "stationary":
            v = self._online_speed[min(frames, len(self._online_speed)) - 1] if self._online_speed else x0[4]
            x0[:4] = 0.0
            P0[:4, :4] = stationary_body_covariance(self.vehicle(log_scale), self.road, v)
        return x0, P0

    def smoother_prior(self) -> tuple[np.ndarray, np.ndarray]:
        """(x0, P0) of the whole-log pass: `initial_prior` at p̂, or the `[kinetic]` initial state with
        `smoother_initial_sigma` (a log known to start at rest)."""
        cal = self.calibration
        if cal.smoother_initial_sigma is None:
            return self.initial_prior(self.log_scale, len(self._frames))
        return np.array(self.config.initial_state, dtype=float), np.diag(np.square(cal.smoother_initial_sigma))

    # -- the calibration: MAP of the filter's innovations ------------------------------------------
    def _calibration(self) -> FilterErrorCalibration:
        """The filter-error calibration on the buffered log, its filter runs compiled or in Python (`compiled_calibration`)."""
        innovations = self.compiled_residuals if self.compiled_calibration else self.python_residuals
        return FilterErrorCalibration(innovations, self._log(), self.calibration, self._bounds())

    def python_residuals(self, p: np.ndarray, frames: int | None = None) -> np.ndarray:
        """The whitened innovations L_k⁻¹ ν_k of the kinetic IEKF (eqs 21-24, 28) at λ(p) over the frames
        [0, frames) (default: up to the last with landmarks), frame by frame in Python (`calibration_pass`).
        LinAlgError where an update fails (S not positive definite)."""
        return calibration_pass(self._filter_run(p, frames or self._log().window(None), self.calibration.tolerance))

    def compiled_residuals(self, p: np.ndarray, frames: int | None = None) -> np.ndarray:
        """`python_residuals(p, frames)` in one compiled call through the plan (`plan_residuals`; the same
        residuals to ~1e-12). LinAlgError where the Python pass fails."""
        count = frames or self._log().window(None)
        return plan_residuals(self._plan(), self.calibration_plant(p), count, *self.initial_prior(p, count),
                              self._camera_args, IterationSettings(int(self.config.max_iterations), float(self.calibration.tolerance)))

    def _plan(self) -> CalibrationPlan:
        """The plan of the calibration runs over the buffered frames up to the last with landmarks (built
        once; no calibration run goes further)."""
        frames = self._log().window(None)
        cached = getattr(self, "_cached_plan", None)
        if cached is None or len(cached.measurements.frame_t) != frames:
            cached = self._cached_plan = calibration_plan(self._log(), frames, self.camera.cg_height)
        return cached

    def calibration_history(self) -> list[Checkpoint]:
        """The parameters over time (`FilterErrorCalibration.history`): the calibration on the expanding
        windows of `checkpoint_schedule`, each from the previous one, the last the whole-log calibration.
        Sets `log_scale`, `log_scale_cov` to the last checkpoint's and keeps the list in `history`."""
        history = self._calibration().history()
        self.history = history
        if history:
            self.log_scale, self.log_scale_cov = history[-1].log_scale, history[-1].log_scale_cov
        return history

    def parameter_estimates(self, checkpoint: Checkpoint | None) -> dict[str, tuple[float, float]]:
        """{name: (λ̂, σ_λ = λ̂ σ_p)} at a checkpoint (None: the prior, the nominal value and λ σ_p)."""
        if checkpoint is None:
            p, sd = np.zeros(len(self.parameters)), np.full(len(self.parameters), self.calibration.prior_sigma)
        else:
            p, sd = checkpoint.log_scale, np.sqrt(np.diag(checkpoint.log_scale_cov))
        params = self.vehicle(p)
        return {name: (float(getattr(params, name)), float(getattr(params, name) * sd[i]))
                for i, name in enumerate(self.parameters)}

    def finish(self) -> list[FrameReport]:
        """The parameters over time (`calibration_history`), then the kinetic IEKF at λ(p̂) of the whole
        log as a consider filter over its Σ_p; each frame reports the latest checkpoint at or before it."""
        if not self._frames:
            return []
        history = self.calibration_history() if self._log().measurement_count() else []
        if self.smoothed_states and history:
            final = self._smoothed()
        else:
            final = self._consider_pass() if self.calibration.consider else self._filter_pass()
        estimates = [self.parameter_estimates(None), *(self.parameter_estimates(c) for c in history)]
        first_frames = [c.end - 1 for c in history]
        for i, report in enumerate(final):
            report.parameters = estimates[bisect.bisect_right(first_frames, i)]
        self.x, self.P = final[-1].x, final[-1].P
        return final


__all__ = ["KineticAdaptive"]
