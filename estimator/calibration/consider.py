"""`kinetic-adaptive`'s filter passes in Python: the kinetic IEKF (eqs 21-24, 28) over the buffered log
at λ(p). A calibration run (`calibration_pass`) gives the whitened innovations, the reference for the
compiled calibration runs (`estimator/calibration/plan.py`); a final pass gives the reports, of the
plain filter (`filter_pass`) or of a consider (Schmidt-Kalman) filter over the parameters' covariance
Σ_p (`consider_pass`).

As a consider filter the state is augmented with p, held at its value with covariance Σ_p, and the
cross-covariance of x and p is carried through the transition [[Φⁿ, ∂x/∂p], [0, I]], ∂x/∂p from the
sensitivity system of eq (38) (`vehicle/derivatives.py`; `AugmentedDynamics`); the camera updates x
(its gain sees the parameters' share of the uncertainty) but not p: the iterated update of eq (28) on
the body marginal (`camera_iterated_update`, its stopping rule on the body's steps), lifted to [x; p]
through the cross-covariance (`lift_marginal_update`), then p and P_pp reset to (p, Σ_p).

The passes share their parts: the propagation through the log's schedule (`Dynamics.predict`, each
pass's `run` and `held` steps), a frame's camera update (`camera_update`) and the final passes' frame
loop (`final_pass`), which the whole-log pass with p estimated (`estimator/calibration/whole_log.py`)
runs too.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import numpy as np
from scipy.linalg import solve_triangular

from ridelog.estimator.base import CameraModel, FrameReport
from ridelog.estimator.calibration.buffered_log import BufferedFrame, BufferedLog
from ridelog.estimator.core.divergence import NisWatch
from ridelog.estimator.core.kernels import CameraArgs, IteratedUpdate, IterationSettings, camera_iterated_update, lift_marginal_update
from ridelog.estimator.core.measurement import measurement_function
from ridelog.estimator.core.plant import LinearPlant
from ridelog.estimator.core.schedule import CARRIED, HeldStep, segment_steps

_ZERO_INPUT = np.zeros(4)
#: The body's indices in an augmented state.
BODY = np.arange(5)
#: What a failed camera update raises (its matrices not positive definite).
UPDATE_FAILURES = (np.linalg.LinAlgError, ValueError, ZeroDivisionError)


class FilterRun(NamedTuple):
    """One run of the kinetic IEKF over the buffered log: its first `frames` frames through the plant
    (eq 21 at λ(p)) and the camera (eq 28) from (x0, P0) at the log start, the iterated update stopping
    as `iteration` says."""

    log: BufferedLog
    frames: int
    plant: LinearPlant
    camera: CameraModel
    x0: np.ndarray
    P0: np.ndarray
    iteration: IterationSettings


class ConsiderParameters(NamedTuple):
    """The parameters a consider pass carries: p, Σ_p, and the sensitivity system of eq (38) at λ(p)."""

    log_scale: np.ndarray
    covariance: np.ndarray
    sensitivity: LinearPlant


# -- the passes' parts -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Dynamics:
    """How a pass moves its state through the log's schedule and takes a frame's update: the plain
    kinetic filter's (the plant's own propagation; the update's x and P)."""

    log: BufferedLog
    plant: LinearPlant

    def row(self, r: int) -> np.ndarray:
        """The log's input row r (CARRIED: the zero input before any sample)."""
        return _ZERO_INPUT if r == CARRIED else self.log.inputs[r]

    def predict(self, frame: int, x: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x, P) moved through the schedule's steps to the frame's time (`segment_steps`)."""
        inputs = self.log.inputs
        for step in segment_steps(self.log.schedule, frame):
            if isinstance(step, HeldStep):
                x, P = self.held(x, P, step.input, step.dt)
            else:
                x, P = self.run(x, P, self.row(step.before), inputs[step.first:step.last], step.dt)
        return x, P

    def run(self, x: np.ndarray, P: np.ndarray, u0: np.ndarray, u: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """len(u) equal steps of dt, the input a first-order hold from u0 through u."""
        return self.plant.propagate(x, P, u0, u, dt)

    def held(self, x: np.ndarray, P: np.ndarray, r: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """One step of dt with the input row r held."""
        return self.plant.propagate_held(x, P, self.row(r), dt)

    def lift(self, x: np.ndarray, P: np.ndarray, update: IteratedUpdate) -> tuple[np.ndarray, np.ndarray]:
        """The state's posterior from the iterated update of its body."""
        return update.x, update.P


@dataclass(frozen=True)
class AugmentedDynamics(Dynamics):
    """The transition of the state augmented with p (and `extra` more states after it): [[Φⁿ, ∂x/∂p],
    [0, I]] over a run of the plant, ∂x/∂p from the sensitivity system at λ(p) (the input's
    sensitivity to p neglected in a held step); the parts of the augmented passes' steps."""

    parameters: ConsiderParameters  # or `EstimatedParameters`: p's mean, covariance and sensitivity system
    extra: ClassVar[int] = 0

    @property
    def k(self) -> int:
        return len(self.parameters.log_scale)

    @property
    def n(self) -> int:
        return 5 + self.k + self.extra

    @property
    def ps(self) -> slice:
        """p's indices in the state."""
        return slice(5, 5 + self.k)

    def augmented_prior(self, x0: np.ndarray, P0: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """[x; p; 0] with the covariance blocks P0 and the parameters' covariance, the rest zero."""
        n, ps = self.n, self.ps
        x = np.concatenate((x0, p, np.zeros(self.extra)))
        P = np.zeros((n, n))
        P[:5, :5], P[ps, ps] = P0, self.parameters.covariance
        return x, P

    def run_transition(self, x: np.ndarray, u0: np.ndarray, u: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Over a run: the body's mean at p (the sensitivity system's), the transition F (identity but for
        the body's rows Φⁿ and ∂x/∂p) and the plant's process noise over the run."""
        k = self.k
        z = np.concatenate((x[:5], np.zeros(5 * k)))
        z, _ = self.parameters.sensitivity.propagate(z, np.zeros((z.size, z.size)), u0, u, dt)
        Phi_n, Q_n = self.plant.transition(dt, len(u))
        F = np.eye(self.n)
        F[:5, :5], F[:5, self.ps] = Phi_n, z[5:].reshape(k, 5).T
        return z[:5], F, Q_n

    def held_transition(self, x: np.ndarray, r: int, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Over a held step of input row r: the body's mean, the transition F (Φ in the body's block),
        the input's matrix Γ0 + Γ1 and the plant's process noise Q_d."""
        u = self.row(r)
        Phi, G0, G1, Qd = self.plant.step(dt)
        F = np.eye(self.n)
        F[:5, :5] = Phi
        return Phi @ x[:5] + (G0 + G1) @ u, F, G0 + G1, Qd


def plant_noise(Q_n: np.ndarray, n: int) -> np.ndarray:
    """The plant's process noise of a run on the body's block of an n-state."""
    Q = np.zeros((n, n))
    Q[:5, :5] = Q_n
    return Q


@dataclass(frozen=True)
class _ConsiderDynamics(AugmentedDynamics):
    """The consider filter's: p held at its value, the update lifted to [x; p], then p and P_pp reset."""

    def run(self, x, P, u0, u, dt):
        x_next, F, Q_n = self.run_transition(x, u0, u, dt)
        P = F @ P @ F.T + plant_noise(Q_n, self.n)
        return np.concatenate((x_next, x[self.ps])), 0.5 * (P + P.T)

    def held(self, x, P, r, dt):
        x_next, F, _, Qd = self.held_transition(x, r, dt)
        P = F @ P @ F.T
        P[:5, :5] += Qd
        return np.concatenate((x_next, x[5:])), 0.5 * (P + P.T)

    def lift(self, x, P, update):
        x, P = lift_marginal_update(x, P, BODY, update)
        x[self.ps] = self.parameters.log_scale
        P[self.ps, self.ps] = self.parameters.covariance
        return x, P


class _FrameCamera(NamedTuple):
    """The camera as a frame's update takes it: the model, its geometry as the kernels take it, the c.g."""

    model: CameraModel
    args: CameraArgs
    cg: np.ndarray

    @classmethod
    def of(cls, camera: CameraModel) -> _FrameCamera:
        g = camera.geometry
        return cls(camera, CameraArgs(float(g.focal_length), float(g.d0), float(g.l)), np.array([camera.cg_height, 0.0, 0.0]))


def camera_update(fr: BufferedFrame, x: np.ndarray, P: np.ndarray, camera: _FrameCamera,
                  iteration: IterationSettings) -> tuple[np.ndarray, IteratedUpdate]:
    """The frame's whitened innovation L⁻¹ ν at the prior (ν = z − h(x̄), S = H P̄ Hᵀ + R = L Lᵀ) and
    the iterated update of eq (28) on the body marginal. Raises one of `UPDATE_FAILURES` where S or the
    update's matrices are not positive definite."""
    h, H = measurement_function(fr.positions, camera.model, fr.t)(x[:5])
    L = np.linalg.cholesky(H @ P[:5, :5] @ H.T + np.diag(fr.r_diag))
    residual = solve_triangular(L, fr.z - h, lower=True)
    update = camera_iterated_update(x[:5].copy(), np.ascontiguousarray(P[:5, :5]), fr.z, fr.r_diag,
                                    np.ascontiguousarray(fr.positions - camera.cg), fr.t, camera.args, iteration)
    return residual, update


class _Reports:
    """A final pass's reports, with the divergence flag carried from frame to frame (a failed update, the
    NIS watch, a posterior covariance not positive or not finite)."""

    def __init__(self) -> None:
        self.out: list[FrameReport] = []
        self.diverged = False
        self._watch = NisWatch()

    def predicted(self, fr: BufferedFrame, x: np.ndarray, P: np.ndarray) -> None:
        """A frame without an update: the prediction."""
        self.out.append(FrameReport(t=fr.t, x=x[:5], P=P[:5, :5], rejected=fr.rejected, diverged=self.diverged))

    def failed(self, fr: BufferedFrame, x: np.ndarray, P: np.ndarray) -> None:
        """A frame whose update failed: divergence flagged, the prediction kept (as the kinetic filter does)."""
        self.diverged = True
        self.predicted(fr, x, P)

    def updated(self, fr: BufferedFrame, x: np.ndarray, P: np.ndarray, update: IteratedUpdate) -> None:
        """A frame's posterior (x, P) after its update."""
        dof = len(fr.z)
        nis = float(update.nis)
        exceeded = self._watch.exceeded(nis, dof)
        self.diverged = self.diverged or exceeded or not update.positive or not np.isfinite(P).all()
        self.out.append(FrameReport(t=fr.t, x=x[:5], P=P[:5, :5], innovation=update.innovation, nis=nis, dof=dof,
                                    iterations=int(update.iterations), landmarks=len(fr.positions), rejected=fr.rejected,
                                    diverged=self.diverged, predicted_xy=update.h.reshape(-1, 2)))


# -- the passes ------------------------------------------------------------------------------------------
def calibration_pass(run: FilterRun) -> np.ndarray:
    """The whitened innovations L_k⁻¹ ν_k of the run's frames, stacked: a calibration run of the plain
    filter. LinAlgError where an update fails (the caller treats the model as infeasible)."""
    dynamics, camera = Dynamics(run.log, run.plant), _FrameCamera.of(run.camera)
    x, P = run.x0, run.P0
    residuals: list[np.ndarray] = []
    for i, fr in enumerate(run.log.frames[:run.frames]):
        x, P = dynamics.predict(i, x, P)
        if len(fr.z):
            try:
                residual, update = camera_update(fr, x, P, camera, run.iteration)
            except UPDATE_FAILURES:
                raise np.linalg.LinAlgError("the filter failed at this parameter vector") from None
            residuals.append(residual)
            x, P = update.x, update.P
    return np.concatenate(residuals) if residuals else np.empty(0)


def final_pass(run: FilterRun, dynamics: Dynamics, x: np.ndarray, P: np.ndarray) -> tuple[list[FrameReport], list[tuple]]:
    """The run's frames through `dynamics` from (x, P) (the run's prior, augmented as the dynamics' state
    is): each frame's report (a failed update flags divergence and keeps the prediction), and each
    frame's (prior mean, prior covariance, posterior mean, posterior covariance)."""
    camera, reports = _FrameCamera.of(run.camera), _Reports()
    moments: list[tuple] = []
    for i, fr in enumerate(run.log.frames[:run.frames]):
        x, P = dynamics.predict(i, x, P)
        prior = (x, P)
        if not len(fr.z):
            reports.predicted(fr, x, P)
        else:
            try:
                _, update = camera_update(fr, x, P, camera, run.iteration)
            except UPDATE_FAILURES:
                reports.failed(fr, x, P)
            else:
                x, P = dynamics.lift(x, P, update)
                reports.updated(fr, x, P, update)
        moments.append((*prior, x, P))
    return reports.out, moments


def filter_pass(run: FilterRun) -> list[FrameReport]:
    """The final pass of the plain kinetic filter: each frame's report."""
    return final_pass(run, Dynamics(run.log, run.plant), run.x0, run.P0)[0]


def consider_pass(run: FilterRun, parameters: ConsiderParameters) -> list[FrameReport]:
    """The final pass of the consider filter over p ~ (parameters.log_scale, parameters.covariance), the
    run's plant at that p (module docstring): each frame's report."""
    dynamics = _ConsiderDynamics(run.log, run.plant, parameters)
    return final_pass(run, dynamics, *dynamics.augmented_prior(run.x0, run.P0, parameters.log_scale))[0]


__all__ = ["AugmentedDynamics", "ConsiderParameters", "Dynamics", "FilterRun", "calibration_pass", "consider_pass",
           "filter_pass", "final_pass", "plant_noise"]
