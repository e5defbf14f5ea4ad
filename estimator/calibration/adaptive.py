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
the calibration plan and its compiled runs (`estimator/calibration/plan.py`,
`estimator/calibration/kernels.py`), the checkpoints (`estimator/calibration/checkpoints.py`), the Python filter
pass, the final consider pass and the compiled runs' reference (the same residuals to ~1e-12;
`estimator/calibration/consider.py`); this module is the estimator that drives them.

The online pass (what `update` reports while the log is read) is the kinetic IEKF at the nominal
parameters; the engine replaces those rows with `finish()`'s (an `offline` estimator).
"""

from __future__ import annotations

import bisect
import itertools

import numpy as np
from scipy.optimize import OptimizeResult, least_squares

from ridelog.errors import ConfigError
from ridelog.estimator.base import CameraModel, FrameReport, LandmarkMap, Observation
from ridelog.estimator.calibration.buffered_log import BufferedFrame, BufferedLog
from ridelog.estimator.calibration.checkpoints import Checkpoint, checkpoint_schedule
from ridelog.estimator.calibration.consider import ConsiderParameters, EstimatedParameters, FilterPass, filter_pass, smoothed_pass
from ridelog.estimator.calibration.plan import CalibrationPlan, calibration_plan, plan_residuals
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
    #: False: the Python path, `_run`, frame by frame.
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
        self._evaluations = 0  # filter runs of the calibration under way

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
        A, B = HalfCarModel(self.vehicle(log_scale)).body_matrices
        return LinearPlant(A, B, np.diag(self.config.process_noise))

    def _log(self) -> BufferedLog:
        """The buffered frames with their propagation schedule (kept while no frame is added)."""
        cached = getattr(self, "_cached_log", None)
        if cached is None or len(cached.frames) != len(self._frames):
            cached = self._cached_log = BufferedLog(tuple(self._frames), self._t0)
        return cached

    def _run(self, log_scale: np.ndarray, tolerance: float, reports: bool = False,
             consider: np.ndarray | None = None, frames: int | None = None) -> FilterPass:
        """The kinetic IEKF (eqs 21-24, 28) over the buffered log with λ(p) (`filter_pass`); with
        `consider` = Σ_p a consider filter over it. A calibration run (not `reports`) stops at the last
        frame of its window (`frames`, default: the last frame with measurements): there are no
        residuals after it."""
        terms = None
        if consider is not None:
            sensitivity = LinearPlant(*sensitivity_system(self.vehicle(log_scale), self.parameters, relative=True),
                                      np.zeros((5 * (len(self.parameters) + 1),) * 2))
            terms = ConsiderParameters(log_scale, consider, sensitivity)
        count = len(self._frames) if reports else (frames or self._window(None))
        return filter_pass(self._log(), count, self.calibration_plant(log_scale), self.camera, *self.initial_prior(log_scale, count),
                           IterationSettings(int(self.config.max_iterations), float(tolerance)), reports, terms)

    def smoother_plant(self) -> LinearPlant:
        """The whole-log pass's plant: `calibration_plant` at p̂, with no process noise on v if
        `smoother_constant_speed` and none at all with the wheel-state noise (its noise is the wheel
        states' errors)."""
        A, B = HalfCarModel(self.vehicle(self.log_scale)).body_matrices
        q = np.array(self.config.process_noise, dtype=float)
        if self.calibration.smoother_noise == "wheel-states":
            q[:] = 0.0
        elif self.calibration.smoother_constant_speed:
            q[4] = 0.0
        return LinearPlant(A, B, np.diag(q))

    def _smoothed(self) -> FilterPass:
        """The states from the whole log (`smoothed_pass`): p in the state with its prior N(0, σ_p²),
        the dynamics linearised at p̂ (the whole log's calibration), forward and backward; the noise of
        the dynamics the `[kinetic]` table's Q (`smoother_noise = "filter"`) or the wheel states' errors;
        the prior at the log start `smoother_prior`."""
        cal = self.calibration
        k = len(self.parameters)
        sensitivity = LinearPlant(*sensitivity_system(self.vehicle(self.log_scale), self.parameters, relative=True),
                                  np.zeros((5 * (k + 1),) * 2))
        ratio = np.array(cal.wheel_state_variance_ratio, dtype=float) if cal.smoother_noise == "wheel-states" else None
        parameters = EstimatedParameters(np.zeros(k), np.eye(k) * cal.prior_sigma**2, sensitivity,
                                         np.asarray(self.log_scale, dtype=float), ratio)
        plant = self.smoother_plant() if ratio is not None or cal.smoother_constant_speed else self.calibration_plant(self.log_scale)
        x0, P0 = self.smoother_prior()
        return smoothed_pass(self._log(), len(self._frames), plant, self.camera, x0, P0,
                             IterationSettings(int(self.config.max_iterations), float(self.config.tolerance)), parameters)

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
    def _residuals(self, p: np.ndarray, frames: int) -> np.ndarray:
        """L_k⁻¹ ν_k(p) of the frames [0, frames), stacked, and the prior's p / σ_p (the MAP cost's residuals)."""
        cal = self.calibration
        self._evaluations += 1
        try:
            if self.compiled_calibration:
                r = self.compiled_residuals(p, frames)
            else:
                r = self._run(p, cal.tolerance, frames=frames).residuals
        except np.linalg.LinAlgError:  # a model so wrong that S is not positive definite
            r = np.full(self._measurement_count(frames), 1e3)
        return np.concatenate((r, p / cal.prior_sigma))

    def compiled_residuals(self, p: np.ndarray, frames: int | None = None) -> np.ndarray:
        """`_run(p, tolerance, frames=frames).residuals` (the kinetic IEKF of eqs 21-24, 28 at λ(p) over the
        frames [0, frames), default: up to the last with landmarks) in one compiled call through the plan
        (`plan_residuals`). LinAlgError where the Python pass fails (S not positive definite)."""
        count = frames or self._window(None)
        return plan_residuals(self._plan(), self.calibration_plant(p), count, *self.initial_prior(p, count),
                              self._camera_args, IterationSettings(int(self.config.max_iterations), float(self.calibration.tolerance)))

    def _plan(self) -> CalibrationPlan:
        """The plan of the calibration runs over the buffered frames up to the last with landmarks (built
        once; no calibration run goes further)."""
        frames = self._window(None)
        cached = getattr(self, "_cached_plan", None)
        if cached is None or len(cached.measurements.frame_t) != frames:
            cached = self._cached_plan = calibration_plan(self._log(), frames, self.camera.cg_height)
        return cached

    def _optimise(self, start: np.ndarray, frames: int) -> OptimizeResult:
        """Trust-region Gauss-Newton (scipy's `least_squares`, Jacobian by differences) from `start` on
        the frames [0, frames)."""
        cal = self.calibration
        lower, upper = self._bounds()
        return least_squares(self._residuals, np.clip(start, lower, upper), args=(frames,), bounds=(lower, upper),
                             method="trf", diff_step=cal.diff_step, x_scale=cal.prior_sigma,
                             max_nfev=cal.max_evaluations, xtol=cal.step_tolerance, ftol=cal.cost_tolerance)

    def _from_grid(self, measured: int) -> list[OptimizeResult]:
        """The calibration on the first `measured` frames with landmarks from the start grid: the best
        solutions, best first.

        The cost has local minima (a wrong W_A traded against M_B, I_yy): the grid p_i ∈ {−σ_p, 0, σ_p}
        on the first min(measured, `grid_frames`) frames with landmarks, `starts` optimisations from its
        best points there, and, if the window is longer, one more optimisation on it from the best."""
        cal = self.calibration
        k = len(self.parameters)
        lower, upper = self._bounds()
        coarse, window = self._window(min(measured, cal.grid_frames)), self._window(measured)
        grid = np.clip(np.array(list(itertools.product((-1.0, 0.0, 1.0), repeat=k))) * cal.prior_sigma, lower, upper)
        costs = [float(np.sum(self._residuals(g, coarse) ** 2)) for g in grid]
        solutions = sorted((self._optimise(start, coarse) for start in grid[np.argsort(costs)[: cal.starts]]),
                           key=lambda r: r.cost)
        if window > coarse:
            solutions = [self._optimise(solutions[0].x, window)]
        return solutions

    def _checkpoint(self, solutions: list[OptimizeResult], measured: int, evaluations: int) -> Checkpoint:
        best = solutions[0]
        return Checkpoint(end=self._window(measured), measured=measured, log_scale=best.x,
                          log_scale_cov=np.linalg.pinv(best.jac.T @ best.jac), evaluations=evaluations)

    def calibrate(self, measured: int | None = None) -> Checkpoint:
        """p̂ and Σ_p on the first `measured` frames with landmarks (default: all, up to `calibration_frames`)
        from the grid, directly: MAP of the filter's innovations (the filter-error method) with the
        prior N(0, σ_p²); Σ_p = (JᵀJ)⁻¹ at p̂. Sets `log_scale`, `log_scale_cov` and returns them.

        A long log costs a bounded number of frames per filter run (`grid_frames`, `calibration_frames`);
        the paper's logs (50-60 frames) are used whole. `finish` uses `calibration_history` instead,
        whose last checkpoint is this calibration reached through the earlier ones."""
        cal = self.calibration
        measured = min(self._measured_frames() if measured is None else measured, cal.calibration_frames)
        self._evaluations = 0
        solutions = self._from_grid(measured)
        checkpoint = self._checkpoint(solutions, measured, self._evaluations)
        self.log_scale, self.log_scale_cov = checkpoint.log_scale, checkpoint.log_scale_cov
        self.calibration_result = solutions[0]
        return checkpoint

    def calibration_history(self) -> list[Checkpoint]:
        """The calibration repeated on an expanding window: the first n frames with landmarks for each n
        of `checkpoint_schedule` (the last: all of them, up to `calibration_frames`).

        The first checkpoint is calibrated from the grid (`_from_grid`), each later one warm-started
        from the previous solutions: while the window holds at most `grid_frames` frames with
        landmarks, the `starts` solutions of the grid are each followed (the basins they are in may
        swap as data come in; solutions that met are merged), after it the best alone. Each
        checkpoint's Σ_p is the Gauss-Newton (JᵀJ)⁻¹ at its p̂. The last checkpoint (the whole-log
        calibration) is the better, by cost, of that warm start and `calibrate`'s direct grid
        calibration. Sets `log_scale`, `log_scale_cov` to the last checkpoint's and keeps the list in
        `history`."""
        cal = self.calibration
        schedule = checkpoint_schedule(self._measured_frames(), cal.checkpoint_every, cal.checkpoint_growth,
                                       cal.calibration_frames)
        history: list[Checkpoint] = []
        solutions: list[OptimizeResult] = []
        for n, measured in enumerate(schedule):
            self._evaluations = 0
            if not solutions:
                solutions = self._from_grid(measured)
            else:
                end = self._window(measured)
                follow = solutions[: cal.starts if measured <= cal.grid_frames else 1]
                solutions = sorted((self._optimise(s.x, end) for s in follow), key=lambda r: r.cost)
                if n == len(schedule) - 1:
                    # the last checkpoint is the whole-log calibration the states use: also calibrate
                    # directly from the grid and keep the better, so the states never depend on the
                    # basin the early, poorly determined checkpoints led into
                    solutions = sorted(solutions + self._from_grid(measured), key=lambda r: r.cost)
            checkpoint = self._checkpoint(solutions, measured, self._evaluations)
            sd = np.sqrt(np.diag(checkpoint.log_scale_cov))
            solutions = solutions[:1] + [r for r in solutions[1:]  # merge solutions that met (within σ/10)
                                         if not (np.abs(r.x - solutions[0].x) <= 0.1 * sd).all()]
            history.append(checkpoint)
        self.history = history
        if history:
            self.log_scale, self.log_scale_cov = history[-1].log_scale, history[-1].log_scale_cov
            self.calibration_result = solutions[0]
        return history

    def _measured_frames(self) -> int:
        """Frames with landmarks in the buffered log."""
        return len(self._index_of_frames()[0])

    def _index_of_frames(self) -> tuple[np.ndarray, np.ndarray]:
        """(indices of the frames with landmarks, measurements in the frames [0, k) for each k), kept
        while no frame is added (a long log's calibration asks for windows hundreds of times)."""
        cached = getattr(self, "_cached_index", None)
        if cached is None or cached[0] != len(self._frames):
            sizes = np.array([len(fr.z) for fr in self._frames], dtype=np.int64)
            cached = self._cached_index = (len(self._frames), np.flatnonzero(sizes), np.concatenate(([0], np.cumsum(sizes))))
        return cached[1], cached[2]

    def _window(self, measured: int | None) -> int:
        """Frames up to and including the `measured`-th frame with landmarks (None: the last one)."""
        measured_frames = self._index_of_frames()[0]
        if not len(measured_frames):
            return 0
        if measured is None or measured > len(measured_frames):
            measured = len(measured_frames)
        return int(measured_frames[max(measured, 1) - 1]) + 1

    def _measurement_count(self, frames: int | None = None) -> int:
        """Measurements in the frames [0, frames) (default: up to the last with landmarks)."""
        return int(self._index_of_frames()[1][frames or self._window(None)])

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
        history = self.calibration_history() if self._measurement_count() else []
        if self.smoothed_states and history:
            final = self._smoothed().reports
        else:
            final = self._run(self.log_scale, self.config.tolerance, reports=True,
                              consider=self.log_scale_cov if self.calibration.consider else None).reports
        estimates = [self.parameter_estimates(None), *(self.parameter_estimates(c) for c in history)]
        first_frames = [c.end - 1 for c in history]
        for i, report in enumerate(final):
            report.parameters = estimates[bisect.bisect_right(first_frames, i)]
        self.x, self.P = final[-1].x, final[-1].P
        return final


__all__ = ["CalibrationSettings", "Checkpoint", "KineticAdaptive", "checkpoint_schedule"]
