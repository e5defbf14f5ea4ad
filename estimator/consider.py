"""`kinetic-adaptive`'s filter pass in Python: the kinetic IEKF (eqs 21-24, 28) over the buffered log
at λ(p), optionally as a consider (Schmidt-Kalman) filter over the parameters' covariance Σ_p.

As a consider filter the state is augmented with p, held at its value with covariance Σ_p, and the
cross-covariance of x and p is carried through the transition [[Φⁿ, ∂x/∂p], [0, I]], ∂x/∂p from the
sensitivity system of eq (38) (`vehicle/derivatives.py`); the camera updates x (its gain sees the
parameters' share of the uncertainty) but not p: the iterated update of eq (28) on the body marginal
(`camera_iterated_update`, its stopping rule on the body's steps), lifted to [x; p] through the
cross-covariance (`lift_marginal_update`), then p and P_pp reset to (p, Σ_p). The pass also gives
the whitened innovations, the reference for the compiled calibration runs
(`estimator/calibration_plan.py`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.linalg import solve_triangular

from ridelog.estimator.base import CameraModel, FrameReport
from ridelog.estimator.buffered_log import BufferedLog
from ridelog.estimator.divergence import NisWatch
from ridelog.estimator.kernels import CameraArgs, IterationSettings, camera_iterated_update, lift_marginal_update
from ridelog.estimator.measurement import measurement_function
from ridelog.estimator.plant import LinearPlant
from ridelog.estimator.schedule import CARRIED, HeldStep, segment_steps

_ZERO_INPUT = np.zeros(4)


class ConsiderParameters(NamedTuple):
    """The parameters a consider pass carries: p, Σ_p, and the sensitivity system of eq (38) at λ(p)."""

    log_scale: np.ndarray
    covariance: np.ndarray
    sensitivity: LinearPlant


@dataclass(frozen=True)
class FilterPass:
    """The kinetic IEKF over the buffered log at one parameter vector."""

    residuals: np.ndarray  # whitened innovations L_k⁻¹ ν_k of every frame, stacked
    reports: list[FrameReport]


def filter_pass(log: BufferedLog, frames: int, plant: LinearPlant, camera: CameraModel, x0: np.ndarray,
                P0: np.ndarray, iteration: IterationSettings, reports: bool,
                consider: ConsiderParameters | None = None) -> FilterPass:
    """The first `frames` frames of the log through the filter of `plant` from (x0, P0). `reports`: the
    final pass (a failed update flags divergence; the reports carry the updates); otherwise a
    calibration run (a failed update raises LinAlgError, the caller's infeasible parameters)."""
    k = 0 if consider is None else len(consider.log_scale)
    body = np.arange(5)
    g = camera.geometry
    camera_args = CameraArgs(float(g.focal_length), float(g.d0), float(g.l))
    cg = np.array([camera.cg_height, 0.0, 0.0])
    x, P = x0, P0
    if consider is not None:
        x = np.concatenate((x, consider.log_scale))
        P = np.block([[P, np.zeros((5, k))], [np.zeros((k, 5)), consider.covariance]])

    def advance(x, P, u0, u, dt):  # len(u) equal steps of dt
        if consider is None:
            return plant.propagate(x, P, u0, u, dt)
        z = np.concatenate((x[:5], np.zeros(5 * k)))
        z, _ = consider.sensitivity.propagate(z, np.zeros((z.size, z.size)), u0, u, dt)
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

    inputs = log.inputs
    row = lambda r: _ZERO_INPUT if r == CARRIED else inputs[r]  # noqa: E731
    residuals: list[np.ndarray] = []
    out: list[FrameReport] = []
    watch, diverged = NisWatch(), False
    for i, fr in enumerate(log.frames[:frames]):
        for step in segment_steps(log.schedule, i):
            if isinstance(step, HeldStep):
                x, P = held(x, P, row(step.input), step.dt)
            else:
                x, P = advance(x, P, row(step.before), inputs[step.first:step.last], step.dt)
        report = FrameReport(t=fr.t, x=x[:5], P=P[:5, :5], rejected=fr.rejected, diverged=diverged)
        if len(fr.z):
            try:
                h, H = measurement_function(fr.positions, camera, fr.t)(x[:5])
                L = np.linalg.cholesky(H @ P[:5, :5] @ H.T + np.diag(fr.r_diag))
                residuals.append(solve_triangular(L, fr.z - h, lower=True))
                update = camera_iterated_update(x[:5].copy(), np.ascontiguousarray(P[:5, :5]), fr.z, fr.r_diag,
                                                np.ascontiguousarray(fr.positions - cg), fr.t, camera_args, iteration)
            except (np.linalg.LinAlgError, ValueError, ZeroDivisionError):
                if not reports:  # a calibration run: the caller treats the model as infeasible
                    raise np.linalg.LinAlgError("the filter failed at this parameter vector") from None
                diverged = True  # the final pass: flag it and keep the prediction, as the kinetic filter does
                out.append(FrameReport(t=fr.t, x=x[:5], P=P[:5, :5], rejected=fr.rejected, diverged=True))
                continue
            if consider is None:
                x, P = update.x, update.P
            else:  # consider: the update lifted to [x; p], then p and its covariance stay
                x, P = lift_marginal_update(x, P, body, update)
                x[5:] = consider.log_scale
                P[5:, 5:] = consider.covariance
            if reports:
                dof = len(fr.z)
                nis = float(update.nis)
                exceeded = watch.exceeded(nis, dof)
                diverged = diverged or exceeded or not update.positive or not np.isfinite(P).all()
                report = FrameReport(t=fr.t, x=x[:5], P=P[:5, :5], innovation=update.innovation, nis=nis, dof=dof,
                                     iterations=int(update.iterations), landmarks=len(fr.positions), rejected=fr.rejected,
                                     diverged=diverged, predicted_xy=update.h.reshape(-1, 2))
        out.append(report)
    return FilterPass(residuals=np.concatenate(residuals) if residuals else np.empty(0), reports=out)


__all__ = ["ConsiderParameters", "FilterPass", "filter_pass"]
