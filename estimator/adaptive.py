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
states are those of the correctly structured causal filter given the calibrated parameters.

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

The calibration's filter runs go through a compiled kernel (`compiled_residuals`,
estimator/calibration_kernels.py) on a plan of the log laid out once; `_run` is the Python reference
(the same residuals to ~1e-12) and the final, consider pass.

The online pass (what `update` reports while the log is read) is the kinetic IEKF at the nominal
parameters; the engine replaces those rows with `finish()`'s (an `offline` estimator).
"""

from __future__ import annotations

import bisect
import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_triangular
from scipy.optimize import OptimizeResult, least_squares

from ridelog.estimator.base import CameraModel, FrameReport, LandmarkMap, Observation
from ridelog.estimator.calibration_kernels import CAMERA_UPDATE, FOH_RUN, HELD_STEP, calibration_residuals
from ridelog.estimator.config import CalibrationSettings, EstimatorSettings, FilterConfig
from ridelog.estimator.iekf import KineticIEKF, divergence_threshold, iterated_update
from ridelog.estimator.measurement import measurement_function
from ridelog.estimator.plant import LinearPlant
from ridelog.vehicle.derivatives import sensitivity_system
from ridelog.vehicle.halfcar import HalfCarModel
from ridelog.vehicle.parameters import VehicleParameters

_EPS_T = 1e-12
_DIVERGENCE_FRAMES = 3


@dataclass(frozen=True)
class Checkpoint:
    """The calibration on the frames up to one checkpoint (the expanding window of `calibration_history`)."""

    end: int  # the window is the frames [0, end); frame end − 1 (a frame with landmarks) and later report it
    measured: int  # frames with landmarks in the window
    log_scale: np.ndarray  # p̂
    log_scale_cov: np.ndarray  # Σ_p = (JᵀJ)⁻¹ at p̂ (Gauss-Newton)
    evaluations: int  # filter runs it took


def checkpoint_schedule(measured: int, every: int, growth: float, limit: int) -> list[int]:
    """How many frames with landmarks each checkpoint's window holds: every `every`, the spacing growing
    to (growth − 1) × the window once that is larger (n_{j+1} = max(n_j + every, ⌈growth · n_j⌉)),
    and the last frame with landmarks, all up to `limit` (`calibration_frames`; after it the estimate stays).

    With growing spacing the windows' sizes sum to about growth / (growth − 1) times the last one, so
    the history costs a bounded multiple of one calibration on a long log."""
    last = min(measured, limit)
    out: list[int] = []
    n = every
    while n < last:
        out.append(n)
        n = max(n + every, math.ceil(growth * n))
    if last > 0:
        out.append(last)
    return out


@dataclass(frozen=True)
class _Frame:
    """One camera frame as the calibration runs need it: the wheel samples since the previous frame,
    and the usable measurements."""

    t: float
    times: np.ndarray  # (n,) wheel-sample times since the previous frame
    x_w: np.ndarray  # (n, 4)
    positions: np.ndarray  # (m, 3) landmarks used
    z: np.ndarray  # (2m,) stacked X, Y
    rejected: int


@dataclass(frozen=True)
class _Run:
    """The kinetic IEKF over the buffered log at one parameter vector."""

    residuals: np.ndarray  # whitened innovations L_k⁻¹ ν_k of every frame, stacked
    reports: list[FrameReport]


@dataclass(frozen=True)
class _Plan:
    """The calibration runs' structure over the buffered log, which does not depend on the parameters:
    the operations of `calibration_residuals` (estimator/calibration_kernels.py), the same steps in
    the same order as `_run` takes them."""

    kinds: np.ndarray  # (ops,) FOH_RUN, HELD_STEP, CAMERA_UPDATE
    op_step: np.ndarray  # (ops,) index into step_ns
    op_transition: np.ndarray  # (ops,) index into transitions (FOH runs)
    op_first: np.ndarray  # (ops,) first input row of an FOH run; the frame of an update
    op_last: np.ndarray  # (ops,) past the last input row of an FOH run
    op_input: np.ndarray  # (ops,) the input before an FOH run, or the held input
    inputs: np.ndarray  # (rows, 4) x_w rows the operations refer to
    step_ns: tuple[int, ...]  # the distinct step lengths [ns] (the plant's cache key: `LinearPlant.step`)
    transitions: tuple[tuple[int, int], ...]  # the distinct (step index, steps) of the FOH runs
    frame_t: np.ndarray  # (frames,)
    z: np.ndarray  # (measurements,) every frame's z, stacked
    r_diag: np.ndarray  # (measurements,)
    rows: np.ndarray  # (measurements / 2, 3) the landmarks, (X0 − h, Y0, Z0)
    measurement_bounds: np.ndarray  # (frames + 1,) frame k's measurements are [b[k], b[k + 1])
    op_end: np.ndarray  # (frames + 1,) the operations of the frames [0, k) are [0, op_end[k])


class KineticAdaptive(KineticIEKF):
    """Offline self-calibration of W_A, M_B, I_yy (selectable) and the kinetic IEKF at the calibrated values."""

    #: Calibration runs in one compiled call each (`calibration_residuals`; same residuals to ~1e-12);
    #: False: the Python path, `_run`, frame by frame.
    compiled_calibration: bool = True

    name = "kinetic-adaptive"
    offline = True
    #: The default calibration settings (the settings file's `[calibration]` table replaces them).
    calibration: CalibrationSettings = CalibrationSettings()

    def __init__(self, config: FilterConfig, calibration: CalibrationSettings | None = None) -> None:
        super().__init__(config)
        self.nominal: VehicleParameters = config.vehicle
        if calibration is not None:
            self.calibration = calibration
        self.parameters: tuple[str, ...] = tuple(self.calibration.parameters)  # the order of p

    @classmethod
    def from_settings(cls, settings: EstimatorSettings) -> KineticAdaptive:
        """The filter of the `[kinetic]` table, calibrating as the `[calibration]` table says."""
        return cls(settings.kinetic, settings.calibration)

    # -- online: the nominal kinetic filter, and the log buffered ------------------------------
    def start(self, landmarks: LandmarkMap, camera: CameraModel, t0: float) -> None:
        super().start(landmarks, camera, t0)
        self._t0 = t0
        self._cal_camera = camera
        self._cal_index = landmarks.index()
        self._cal_positions = landmarks.positions
        px, py = camera.geometry.pixel_pitch
        self._r_pair = np.array([(self.config.pixel_sigma * px) ** 2, (self.config.pixel_sigma * py) ** 2])
        self._pending_t: list[np.ndarray] = []
        self._pending_u: list[np.ndarray] = []
        self._frames: list[_Frame] = []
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
        known = np.array([i in self._cal_index for i in frame.ids.tolist()], dtype=bool)
        keep = known & np.isfinite(frame.xy).all(axis=1)
        ids = frame.ids[keep].tolist()
        self._frames.append(_Frame(
            t=frame.t,
            times=np.concatenate(self._pending_t) if self._pending_t else np.empty(0),
            x_w=np.concatenate(self._pending_u) if self._pending_u else np.empty((0, 4)),
            positions=self._cal_positions[[self._cal_index[i] for i in ids]].reshape(-1, 3),
            z=frame.xy[keep].reshape(-1),
            rejected=int((~keep).sum()),
        ))
        self._pending_t, self._pending_u = [], []
        return super().update(frame)

    # -- offline: calibrate, then filter at the calibrated parameters -----------------------------
    def vehicle(self, log_scale: np.ndarray | None = None) -> VehicleParameters:
        """The filter's vehicle at log scale factors p (default: the current estimate)."""
        p = self.log_scale if log_scale is None else log_scale
        return self.nominal.scaled(**dict(zip(self.parameters, np.exp(p).tolist())))

    def _bounds(self) -> tuple[np.ndarray, np.ndarray]:
        b = self.calibration.bound
        lower, upper = np.full(len(self.parameters), -b), np.full(len(self.parameters), b)
        if "W_A" in self.parameters:  # keep W_B = L − W_A ≥ 1 % of L
            i = self.parameters.index("W_A")
            upper[i] = min(b, math.log(0.99 * self.nominal.wheelbase / self.nominal.W_A))
        return lower, upper

    def _run(self, log_scale: np.ndarray, tolerance: float, reports: bool = False,
             consider: np.ndarray | None = None, frames: int | None = None) -> _Run:
        """The kinetic IEKF (eqs 21-24, 28) over the buffered log with λ(p); the whitened innovations.

        With `consider` = Σ_p it is a Schmidt-Kalman (consider) filter: the state is augmented with p,
        held at its value with covariance Σ_p, and the cross-covariance of x and p is carried through
        the transition [[Φⁿ, ∂x/∂p], [0, I]], ∂x/∂p from the sensitivity system of eq (38); the camera
        updates x (its gain sees the parameters' share of the uncertainty) but not p.
        """
        params = self.vehicle(log_scale)
        A, B = HalfCarModel(params).body_matrices
        plant = LinearPlant(A, B, np.diag(self.config.process_noise))
        x = np.array(self.config.initial_state, dtype=float)
        P = np.diag(np.square(self.config.initial_sigma))
        k = len(self.parameters)
        if consider is not None:
            sensitivity = LinearPlant(*sensitivity_system(params, self.parameters, relative=True),
                                      np.zeros((5 * (k + 1),) * 2))
            x = np.concatenate((x, log_scale))
            P = np.block([[P, np.zeros((5, k))], [np.zeros((k, 5)), consider]])

        def advance(x, P, u0, u, dt):  # len(u) equal steps of dt
            if consider is None:
                return plant.propagate(x, P, u0, u, dt)
            z = np.concatenate((x[:5], np.zeros(5 * k)))
            z, _ = sensitivity.propagate(z, np.zeros((z.size, z.size)), u0, u, dt)
            Phi_n, Q_n = plant.transition(dt, len(u))
            F = np.eye(5 + k)
            F[:5, :5], F[:5, 5:] = Phi_n, z[5:].reshape(k, 5).T
            P = F @ P @ F.T
            P[:5, :5] += Q_n
            return np.concatenate((z[:5], x[5:])), 0.5 * (P + P.T)

        def held(x, P, u, dt):  # one step of dt with the input held (its sensitivity to p neglected)
            if consider is None:
                return plant.propagate_held(x, P, u, dt)
            Phi, G0, G1, Qd = plant.step(dt)
            F = np.eye(5 + k)
            F[:5, :5] = Phi
            P = F @ P @ F.T
            P[:5, :5] += Qd
            return np.concatenate((Phi @ x[:5] + (G0 + G1) @ u, x[5:])), 0.5 * (P + P.T)

        t, u_prev = self._t0, None
        residuals: list[np.ndarray] = []
        out: list[FrameReport] = []
        over, diverged = 0, False
        # a calibration run stops at the last frame of its window (`frames`, default: the last frame with
        # measurements): there are no residuals after it
        for fr in (self._frames if reports else self._frames[: frames or self._window(None)]):
            times, u = fr.times, fr.x_w
            if len(times):
                if u_prev is None:  # the first sample is held back to the start time
                    if times[0] > t + _EPS_T:
                        x, P = held(x, P, u[0], times[0] - t)
                        t = float(times[0])
                    u_prev = u[0]
                later = times > t + _EPS_T
                if (~later).any():
                    u_prev = u[~later][-1]
                times, u = times[later], u[later]
                if len(times):
                    steps = np.diff(times, prepend=t)
                    bounds = [0, *(np.flatnonzero(np.abs(np.diff(steps)) >= _EPS_T) + 1).tolist(), len(times)]
                    for a, b in zip(bounds[:-1], bounds[1:]):  # runs of equal steps
                        x, P = advance(x, P, u_prev, u[a:b], float(steps[a]))
                        u_prev = u[b - 1]
                    t = float(times[-1])
            if fr.t > t + _EPS_T:  # a frame between samples: hold the input
                x, P = held(x, P, u_prev if u_prev is not None else np.zeros(4), fr.t - t)
                t = fr.t
            report = FrameReport(t=fr.t, x=x[:5], P=P[:5, :5], rejected=fr.rejected, diverged=diverged)
            if len(fr.z):
                h5 = measurement_function(fr.positions, self._cal_camera, fr.t)
                if consider is None:
                    h_fn = h5
                else:
                    def h_fn(xa, h5=h5):
                        h, H = h5(xa[:5])
                        return h, np.hstack((H, np.zeros((H.shape[0], k))))
                r_diag = np.tile(self._r_pair, len(fr.positions))
                try:
                    h, H = h5(x[:5])
                    L = np.linalg.cholesky(H @ P[:5, :5] @ H.T + np.diag(r_diag))
                    residuals.append(solve_triangular(L, fr.z - h, lower=True))
                    x, P, iterations, innovation, nis, h_post = iterated_update(
                        x, P, fr.z, r_diag, h_fn, self.config.max_iterations, tolerance)
                except (np.linalg.LinAlgError, ValueError, ZeroDivisionError):
                    if not reports:  # a calibration run: the caller treats the model as infeasible
                        raise np.linalg.LinAlgError("the filter failed at this parameter vector") from None
                    diverged = True  # the final pass: flag it and keep the prediction, as the kinetic filter does
                    out.append(FrameReport(t=fr.t, x=x[:5], P=P[:5, :5], rejected=fr.rejected, diverged=True))
                    continue
                if consider is not None:  # consider: p and its covariance stay
                    x = np.concatenate((x[:5], log_scale))
                    P = P.copy()
                    P[5:, 5:] = consider
                if reports:
                    dof = len(fr.z)
                    over = over + 1 if nis > divergence_threshold(dof) else 0
                    diverged = diverged or over >= _DIVERGENCE_FRAMES or not np.isfinite(P).all()
                    report = FrameReport(t=fr.t, x=x[:5], P=P[:5, :5], innovation=innovation, nis=nis, dof=dof,
                                         iterations=iterations, landmarks=len(fr.positions), rejected=fr.rejected,
                                         diverged=diverged, predicted_xy=h_post.reshape(-1, 2))
            out.append(report)
        return _Run(residuals=np.concatenate(residuals) if residuals else np.empty(0), reports=out)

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
        frames [0, frames), default: up to the last with landmarks) in one compiled call: the plant's
        one-step matrices and n-step tables at λ(p) for the plan's step lengths, then
        `calibration_residuals` (estimator/calibration_kernels.py) through the plan. LinAlgError where
        the Python path fails (S not positive definite)."""
        plan = self._plan()
        frames = frames or self._window(None)
        A, B = HalfCarModel(self.vehicle(p)).body_matrices
        plant = LinearPlant(A, B, np.diag(self.config.process_noise))
        steps = [plant.step(ns / 1e9) for ns in plan.step_ns] or [(np.eye(5), np.zeros((5, 4)), np.zeros((5, 4)), np.zeros((5, 5)))]
        Phi, G0, G1, Qd = (np.ascontiguousarray(np.stack(m)) for m in zip(*steps))
        tables = [plant.transition(plan.step_ns[i] / 1e9, n) for i, n in plan.transitions] or [(np.eye(5), np.zeros((5, 5)))]
        Phi_n, Q_n = (np.ascontiguousarray(np.stack(m)) for m in zip(*tables))
        ops = int(plan.op_end[frames])
        out = np.empty(int(plan.measurement_bounds[frames]))
        g = self._cal_camera.geometry
        try:
            ok, _, _ = calibration_residuals(
                np.array(self.config.initial_state, dtype=float), np.diag(np.square(self.config.initial_sigma)),
                plan.kinds[:ops], plan.op_step, plan.op_transition, plan.op_first, plan.op_last, plan.op_input,
                plan.inputs, Phi, G0, G1, Qd, Phi_n, Q_n, plan.frame_t, plan.z, plan.r_diag, plan.rows,
                plan.measurement_bounds, g.focal_length, g.d0, g.l, self.config.max_iterations,
                self.calibration.tolerance, out)
        except (ValueError, ZeroDivisionError):  # a failed update (its matrices not positive definite)
            ok = False
        if not ok:
            raise np.linalg.LinAlgError("the filter failed at this parameter vector")
        return out

    def _plan(self) -> _Plan:
        """The plan of the calibration runs over the buffered frames up to the last with landmarks (built
        once; no calibration run goes further): `_run`'s loop with the steps recorded instead of taken."""
        frames = self._frames[: self._window(None)]
        cached = getattr(self, "_cached_plan", None)
        if cached is not None and len(cached.frame_t) == len(frames):
            return cached
        kinds: list[int] = []
        op_step: list[int] = []
        op_transition: list[int] = []
        op_first: list[int] = []
        op_last: list[int] = []
        op_input: list[int] = []
        inputs: list[np.ndarray] = [np.zeros((1, 4))]  # row 0: the input before any sample, zero
        rows_used = 1
        step_index: dict[int, int] = {}
        transition_index: dict[tuple[int, int], int] = {}

        def add_input(u: np.ndarray) -> int:
            nonlocal rows_used
            inputs.append(np.asarray(u, dtype=float).reshape(-1, 4))
            rows_used += len(inputs[-1])
            return rows_used - len(inputs[-1])

        def step(dt: float) -> int:
            return step_index.setdefault(round(dt * 1e9), len(step_index))

        def op(kind: int, s: int = 0, transition: int = 0, first: int = 0, last: int = 0, before: int = 0) -> None:
            kinds.append(kind)
            op_step.append(s)
            op_transition.append(transition)
            op_first.append(first)
            op_last.append(last)
            op_input.append(before)

        t, u_prev = self._t0, None  # u_prev: the input row
        op_end = [0]
        for k, fr in enumerate(frames):
            times, u = fr.times, fr.x_w
            if len(times):
                if u_prev is None:
                    if times[0] > t + _EPS_T:
                        op(HELD_STEP, step(times[0] - t), before=add_input(u[0]))
                        t = float(times[0])
                    u_prev = add_input(u[0])
                later = times > t + _EPS_T
                if (~later).any():
                    u_prev = add_input(u[~later][-1])
                times, u = times[later], u[later]
                if len(times):
                    steps = np.diff(times, prepend=t)
                    bounds = [0, *(np.flatnonzero(np.abs(np.diff(steps)) >= _EPS_T) + 1).tolist(), len(times)]
                    for a, b in zip(bounds[:-1], bounds[1:]):  # runs of equal steps
                        s = step(float(steps[a]))
                        j = transition_index.setdefault((s, b - a), len(transition_index))
                        first = add_input(u[a:b])
                        op(FOH_RUN, s, j, first, first + (b - a), u_prev)
                        u_prev = first + (b - a) - 1
                    t = float(times[-1])
            if fr.t > t + _EPS_T:  # a frame between samples: hold the input
                op(HELD_STEP, step(fr.t - t), before=u_prev if u_prev is not None else 0)
                t = fr.t
            if len(fr.z):
                op(CAMERA_UPDATE, first=k)
            op_end.append(len(kinds))
        cg = np.array([self._cal_camera.cg_height, 0.0, 0.0])
        as_int = lambda v: np.array(v, dtype=np.int64)  # noqa: E731
        self._cached_plan = _Plan(
            kinds=as_int(kinds), op_step=as_int(op_step), op_transition=as_int(op_transition),
            op_first=as_int(op_first), op_last=as_int(op_last), op_input=as_int(op_input),
            inputs=np.ascontiguousarray(np.concatenate(inputs)),
            step_ns=tuple(step_index), transitions=tuple(transition_index),
            frame_t=np.array([fr.t for fr in frames], dtype=float),
            z=np.concatenate([fr.z for fr in frames]).astype(float),
            r_diag=np.concatenate([np.tile(self._r_pair, len(fr.positions)) for fr in frames]),
            rows=np.ascontiguousarray(np.concatenate([fr.positions.reshape(-1, 3) - cg for fr in frames])),
            measurement_bounds=as_int(np.cumsum([0, *(len(fr.z) for fr in frames)])),
            op_end=as_int(op_end))
        return self._cached_plan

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
        final = self._run(self.log_scale, self.config.tolerance, reports=True,
                          consider=self.log_scale_cov if self.calibration.consider else None).reports
        estimates = [self.parameter_estimates(None), *(self.parameter_estimates(c) for c in history)]
        first_frames = [c.end - 1 for c in history]
        for i, report in enumerate(final):
            report.parameters = estimates[bisect.bisect_right(first_frames, i)]
        self.x, self.P = final[-1].x, final[-1].P
        return final


__all__ = ["CalibrationSettings", "Checkpoint", "KineticAdaptive", "checkpoint_schedule"]
