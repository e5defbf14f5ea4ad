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

The online pass (what `update` reports while the log is read) is the kinetic IEKF at the nominal
parameters; the engine replaces those rows with `finish()`'s (an `offline` estimator).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solve_triangular
from scipy.optimize import least_squares

from estimator.base import CameraModel, FrameReport, LandmarkMap, Observation
from estimator.config import FilterConfig
from estimator.iekf import KineticIEKF, divergence_threshold, iterated_update
from estimator.measurement import measurement_function
from estimator.plant import LinearPlant
from vehicle.derivatives import sensitivity_system
from vehicle.halfcar import HalfCarModel
from vehicle.parameters import VehicleParameters

_EPS_T = 1e-12
_DIVERGENCE_FRAMES = 3


@dataclass(frozen=True)
class CalibrationSettings:
    """How the parameters are calibrated (docs/estimators.md, "Self-calibration")."""

    prior_sigma: float = 0.5  # σ_p of each log scale factor's prior N(0, σ_p²): λ within ×/÷ e^(2σ_p) ≈ 2.7 at 2σ
    bound: float = 3.0  # |p| ≤ bound (λ within ×/÷ 20)
    diff_step: float = 1e-3  # finite-difference step of the Jacobian, in p
    tolerance: float = 1e-8  # iterated-update tolerance of the calibration runs (smooth residuals)
    max_evaluations: int = 200  # filter runs of each optimisation, at most
    step_tolerance: float = 1e-4  # stop when p moves by less (relative; σ_p̂ is 10⁻² or more)
    cost_tolerance: float = 1e-6  # or when the cost falls by less (relative)
    starts: int = 2  # optimisations, from the best points of the start grid
    grid_frames: int = 100  # the grid and those optimisations use the first frames with landmarks, so many
    calibration_frames: int = 400  # the final optimisation uses the first frames with landmarks, so many
    consider: bool = True  # the final pass a consider filter over Σ_p (else the plain filter at p̂)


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


class KineticAdaptive(KineticIEKF):
    """Offline self-calibration of W_A, M_B, I_yy (selectable) and the kinetic IEKF at the calibrated values."""

    name = "kinetic-adaptive"
    offline = True
    parameters: tuple[str, ...] = ("W_A", "M_B", "I_yy")
    calibration = CalibrationSettings()

    def __init__(self, config: FilterConfig) -> None:
        super().__init__(config)
        self.nominal: VehicleParameters = config.vehicle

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

    def calibrate(self) -> None:
        """p̂ and Σ_p: MAP of the filter's innovations (the filter-error method) with the prior N(0, σ_p²).

        The grid and its optimisations run on the first `grid_frames` frames with landmarks, the last
        optimisation (from their best solution) on the first `calibration_frames`: a long log costs a
        bounded number of frames per filter run, and the paper's logs (50-60 frames) are used whole."""
        cal = self.calibration
        k = len(self.parameters)
        lower, upper = self._bounds()

        def residuals(p: np.ndarray, frames: int) -> np.ndarray:
            try:
                r = self._run(p, cal.tolerance, frames=frames).residuals
            except np.linalg.LinAlgError:  # a model so wrong that S is not positive definite
                r = np.full(self._measurement_count(frames), 1e3)
            return np.concatenate((r, p / cal.prior_sigma))

        def optimise(start: np.ndarray, frames: int):
            return least_squares(residuals, start, args=(frames,), bounds=(lower, upper), method="trf",
                                 diff_step=cal.diff_step, x_scale=cal.prior_sigma, max_nfev=cal.max_evaluations,
                                 xtol=cal.step_tolerance, ftol=cal.cost_tolerance)

        # the cost has local minima (a wrong W_A traded against M_B, I_yy): start from the best points of a
        # coarse grid, p_i ∈ {−σ_p, 0, σ_p}, and keep the best solution
        coarse, window = self._window(cal.grid_frames), self._window(cal.calibration_frames)
        grid = np.clip(np.array(list(itertools.product((-1.0, 0.0, 1.0), repeat=k))) * cal.prior_sigma, lower, upper)
        costs = [float(np.sum(residuals(g, coarse) ** 2)) for g in grid]
        solution = None
        for start in grid[np.argsort(costs)[: cal.starts]]:
            candidate = optimise(start, coarse)
            if solution is None or candidate.cost < solution.cost:
                solution = candidate
        if window > coarse:
            solution = optimise(solution.x, window)
        J = solution.jac
        self.log_scale = solution.x
        self.log_scale_cov = np.linalg.pinv(J.T @ J)
        self.calibration_result = solution

    def _window(self, measured: int | None) -> int:
        """Frames up to and including the `measured`-th frame with landmarks (None: the last one)."""
        seen = 0
        end = 0
        for i, fr in enumerate(self._frames):
            if len(fr.z):
                seen += 1
                end = i + 1
                if measured is not None and seen >= measured:
                    break
        return end

    def _measurement_count(self, frames: int | None = None) -> int:
        return int(sum(len(fr.z) for fr in self._frames[: frames or self._window(None)]))

    def finish(self) -> list[FrameReport]:
        """Calibrate, then the kinetic IEKF at λ(p̂) as a consider filter over Σ_p."""
        if not self._frames:
            return []
        if self._measurement_count():
            self.calibrate()
        final = self._run(self.log_scale, self.config.tolerance, reports=True,
                          consider=self.log_scale_cov if self.calibration.consider else None).reports
        params = self.vehicle()
        sd = np.sqrt(np.diag(self.log_scale_cov))
        parameters = {name: (float(getattr(params, name)), float(getattr(params, name) * sd[i]))  # σ_λ = λ σ_p
                      for i, name in enumerate(self.parameters)}
        for report in final:
            report.parameters = parameters
        self.x, self.P = final[-1].x, final[-1].P
        return final


__all__ = ["CalibrationSettings", "KineticAdaptive"]
