"""`kinetic-adaptive`'s filter pass in Python: the kinetic IEKF (eqs 21-24, 28) over the buffered log
at λ(p), optionally as a consider (Schmidt-Kalman) filter over the parameters' covariance Σ_p.

As a consider filter the state is augmented with p, held at its value with covariance Σ_p, and the
cross-covariance of x and p is carried through the transition [[Φⁿ, ∂x/∂p], [0, I]], ∂x/∂p from the
sensitivity system of eq (38) (`vehicle/derivatives.py`); the camera updates x (its gain sees the
parameters' share of the uncertainty) but not p: the iterated update of eq (28) on the body marginal
(`camera_iterated_update`, its stopping rule on the body's steps), lifted to [x; p] through the
cross-covariance (`lift_marginal_update`), then p and P_pp reset to (p, Σ_p). The pass also gives
the whitened innovations, the reference for the compiled calibration runs
(`estimator/calibration/plan.py`).

`smoothed_pass`: the states from the whole log. The model linearised in p at p̂ (x[k+1] = Φⁿ x[k] +
Γ u + ∂x/∂p (p − p̂), the same transition), p estimated with its prior N(p_prior, Σ_prior) instead
of held: the augmented kinetic IEKF forward (the camera updates p through the cross-covariance),
then the Rauch-Tung-Striebel pass backward over the frames, so each frame's x and p use every frame
of the log: the estimator of `studies/pcrlb.py`'s whole-log bound with p unknown (that bound is the
covariance of this linear-Gaussian model's smoother). The forward pass starts p at p̂, so that the
camera is linearised near the answer (from the prior's mean, −50 % off, the early frames' x is
extrapolated far along ∂x/∂p); the smoothed mean, linear in the prior's mean, is then moved to the
prior's (P^s_·p Σ_prior⁻¹ (p_prior − p̂)).

The noise of its dynamics: the plant's process noise, or (`EstimatedParameters.wheel_state_ratio`)
the data's own, the errors of the wheel states x̃_w = x_w + ε, Var ε_i = c_i |x̃_w,i| (Section 4.1),
propagated through the plant's first-order hold with the last sample's error carried in the state,
(x, p, ε), so that the noise is white (`_wheel_state_noise`): the model of the wheel-state bound
(`studies/generating_bound.py`), whose smoother this pass then is, up to the linearisation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.linalg import solve_triangular

from ridelog.estimator.base import CameraModel, FrameReport
from ridelog.estimator.calibration.buffered_log import BufferedLog
from ridelog.estimator.core.divergence import NisWatch
from ridelog.estimator.core.kernels import CameraArgs, IterationSettings, camera_iterated_update, lift_marginal_update
from ridelog.estimator.core.measurement import measurement_function
from ridelog.estimator.core.plant import LinearPlant
from ridelog.estimator.core.schedule import CARRIED, HeldStep, segment_steps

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
                consider: ConsiderParameters | None = None, estimate: ConsiderParameters | None = None,
                trace: list | None = None) -> FilterPass:
    """The first `frames` frames of the log through the filter of `plant` from (x0, P0). `reports`: the
    final pass (a failed update flags divergence; the reports carry the updates); otherwise a
    calibration run (a failed update raises LinAlgError, the caller's infeasible parameters).

    `estimate` (instead of `consider`): p in the state, estimated, the dynamics linearised in p at
    `linearised_at`, its prior N(linearised_at, covariance) (`smoothed_pass` moves the result to the
    prior's mean `log_scale`); `trace`, if
    given, gets per frame (augmented prior mean, prior covariance, transition from the previous frame,
    posterior mean, posterior covariance) for a smoother."""
    augmented = consider if estimate is None else estimate
    p_hat, ratio = None, None
    if estimate is not None:
        consider, p_hat, ratio = estimate, estimate.linearised_at, estimate.wheel_state_ratio
    k = 0 if consider is None else len(consider.log_scale)
    e = 0 if ratio is None else 4  # the carried wheel-state error ε of the last sample
    n = 5 + k + e
    ps, es = slice(5, 5 + k), slice(5 + k, n)
    inputs = log.inputs
    body = np.arange(5)
    g = camera.geometry
    camera_args = CameraArgs(float(g.focal_length), float(g.d0), float(g.l))
    cg = np.array([camera.cg_height, 0.0, 0.0])
    x, P = x0, P0
    if augmented is not None:  # p estimated: started at the point the dynamics are linearised at
        x = np.concatenate((x, augmented.log_scale if p_hat is None else p_hat, np.zeros(e)))
        P = np.zeros((n, n))
        P[:5, :5], P[ps, ps] = P0, augmented.covariance
        if e and len(inputs):  # the error of the log's first sample
            P[es, es] = np.diag(ratio * np.abs(inputs[0]))
    moved = np.eye(n)  # the transition since the previous frame (for `trace`)

    def advance(x, P, u0, u, dt):  # len(u) equal steps of dt
        nonlocal moved
        if consider is None:
            return plant.propagate(x, P, u0, u, dt)
        z = np.concatenate((x[:5], np.zeros(5 * k)))
        z, _ = consider.sensitivity.propagate(z, np.zeros((z.size, z.size)), u0, u, dt)
        Phi_n, Q_n = plant.transition(dt, len(u))
        F = np.eye(n)
        F[:5, :5], F[:5, ps] = Phi_n, z[5:].reshape(k, 5).T
        x_next = z[:5] if p_hat is None else z[:5] + F[:5, ps] @ (x[ps] - p_hat)
        if e:  # the errors of the run's samples instead of the plant's process noise
            F[:5, es], Q = _wheel_state_noise(plant, dt, ratio * np.abs(u), n, es)
            F[es, es] = 0.0
            x_next = x_next + F[:5, es] @ x[es]
        else:
            Q = np.zeros((n, n))
            Q[:5, :5] = Q_n
        moved = F @ moved
        P = F @ P @ F.T + Q
        x = np.concatenate((x_next, x[ps], np.zeros(e)))
        return x, 0.5 * (P + P.T)

    def held(x, P, r, dt):  # one step of dt with the input row r held (its sensitivity to p neglected)
        nonlocal moved
        u = row(r)
        if consider is None:
            return plant.propagate_held(x, P, u, dt)
        Phi, G0, G1, Qd = plant.step(dt)
        F = np.eye(n)
        F[:5, :5] = Phi
        x_next = Phi @ x[:5] + (G0 + G1) @ u
        if e and r != CARRIED:  # the held sample's error, carried on
            F[:5, es] = -(G0 + G1)
            x_next = x_next + F[:5, es] @ x[es]
        moved = F @ moved
        P = F @ P @ F.T
        if not e:
            P[:5, :5] += Qd
        return np.concatenate((x_next, x[5:])), 0.5 * (P + P.T)

    row = lambda r: _ZERO_INPUT if r == CARRIED else inputs[r]  # noqa: E731
    residuals: list[np.ndarray] = []
    out: list[FrameReport] = []
    watch, diverged = NisWatch(), False
    for i, fr in enumerate(log.frames[:frames]):
        moved = np.eye(n)
        for step in segment_steps(log.schedule, i):
            if isinstance(step, HeldStep):
                x, P = held(x, P, step.input, step.dt)
            else:
                x, P = advance(x, P, row(step.before), inputs[step.first:step.last], step.dt)
        report = FrameReport(t=fr.t, x=x[:5], P=P[:5, :5], rejected=fr.rejected, diverged=diverged)
        prior = (x, P, moved)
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
                if trace is not None:
                    trace.append((*prior, x, P))
                continue
            if consider is None:
                x, P = update.x, update.P
            elif estimate is not None:  # p estimated: the update lifted to [x; p]
                x, P = lift_marginal_update(x, P, body, update)
            else:  # consider: the update lifted to [x; p], then p and its covariance stay
                x, P = lift_marginal_update(x, P, body, update)
                x[ps] = consider.log_scale
                P[ps, ps] = consider.covariance
            if reports:
                dof = len(fr.z)
                nis = float(update.nis)
                exceeded = watch.exceeded(nis, dof)
                diverged = diverged or exceeded or not update.positive or not np.isfinite(P).all()
                report = FrameReport(t=fr.t, x=x[:5], P=P[:5, :5], innovation=update.innovation, nis=nis, dof=dof,
                                     iterations=int(update.iterations), landmarks=len(fr.positions), rejected=fr.rejected,
                                     diverged=diverged, predicted_xy=update.h.reshape(-1, 2))
        out.append(report)
        if trace is not None:
            trace.append((*prior, x, P))
    return FilterPass(residuals=np.concatenate(residuals) if residuals else np.empty(0), reports=out)


class EstimatedParameters(NamedTuple):
    """The parameters a smoothed pass estimates: their prior (mean, covariance), the point p̂ the
    dynamics are linearised at, and the sensitivity system of eq (38) at λ(p̂)."""

    log_scale: np.ndarray
    covariance: np.ndarray
    sensitivity: LinearPlant
    linearised_at: np.ndarray
    #: c of the wheel-state errors, Var ε_i = c_i |x̃_w,i| (Section 4.1): the noise of the dynamics
    #: instead of the plant's process noise (`_wheel_state_noise`); None: the plant's.
    wheel_state_ratio: np.ndarray | None = None


def _wheel_state_noise(plant: LinearPlant, dt: float, D: np.ndarray, n: int, es: slice) -> tuple[np.ndarray, np.ndarray]:
    """A first-order-hold run of N = len(D) steps of eq (21) driven by x̃_w = x_w + ε, ε[j] white with
    Var diag(D[j]) (the run's samples 1 … N): x[j+1] = Φ x[j] + Γ0 x̃_w[j] + Γ1 x̃_w[j+1] − Γ0 ε[j] −
    Γ1 ε[j+1], consecutive steps sharing ε[j+1], so the last sample's error is carried in the state
    (the model of `studies/generating_bound.py`'s wheel-state bound). Returns the run's x ← ε[0] block
    −Φᴺ⁻¹ Γ0 and its noise Q (n, n) on (x, p, ε), ε at `es`: Q_xx = Σ_{j<N} M_{N−j} D_j M_{N−j}ᵀ +
    Γ1 D_N Γ1ᵀ, M_m = Φᵐ Γ1 + Φᵐ⁻¹ Γ0; Q_xε = −Γ1 D_N; Q_εε = D_N (ε ← ε[0] is 0: a new sample's)."""
    N = len(D)
    _, G0, G1, _ = plant.step(dt)
    powers = plant.stacked_tables(dt, N)[0]
    M = powers[1:N] @ G1 + powers[: N - 1] @ G0  # (N − 1, 5, 4): M_1 … M_{N−1}
    D_last = np.diag(D[-1])
    Q = np.zeros((n, n))
    Q[:5, :5] = np.einsum("mij,mj,mkj->ik", M, D[-2::-1], M) + G1 @ D_last @ G1.T
    Q[:5, es] = -G1 @ D_last
    Q[es, :5] = Q[:5, es].T
    Q[es, es] = D_last
    return -powers[N - 1] @ G0, Q


def _gain(P: np.ndarray, F: np.ndarray, P_next: np.ndarray) -> np.ndarray:
    """The RTS gain P Fᵀ P̄⁻¹, P̄ equilibrated (its diagonal spans many decades); components P̄ knows
    exactly (a zero variance: a wheel-state error of a sample at x̃_w = 0) get no gain (P̄'s
    pseudo-inverse)."""
    var = np.diag(P_next)
    keep = var > 0.0
    if keep.all():
        d = 1.0 / np.sqrt(var)
        return (d[:, None] * np.linalg.solve(d[:, None] * P_next * d[None, :], d[:, None] * (F @ P))).T
    G = np.zeros_like(P)
    d = 1.0 / np.sqrt(var[keep])
    sub = P_next[np.ix_(keep, keep)]
    G[:, keep] = (d[:, None] * np.linalg.solve(d[:, None] * sub * d[None, :], d[:, None] * (F @ P)[keep])).T
    return G


def smoothed_pass(log: BufferedLog, frames: int, plant: LinearPlant, camera: CameraModel, x0: np.ndarray,
                  P0: np.ndarray, iteration: IterationSettings, parameters: EstimatedParameters) -> FilterPass:
    """The states from the whole log (module docstring): `filter_pass` with p estimated, then the
    Rauch-Tung-Striebel pass x^s_k = x_k + G_k (x^s_{k+1} − x̄_{k+1}), P^s_k = P_k + G_k (P^s_{k+1} −
    P̄_{k+1}) G_kᵀ, G_k = P_k F_{k+1}ᵀ P̄_{k+1}⁻¹ over the augmented state; each report carries the
    forward pass's update (innovation, NIS) and the smoothed x and P."""
    trace: list = []
    forward = filter_pass(log, frames, plant, camera, x0, P0, iteration, True, estimate=parameters, trace=trace)
    x_s, P_s = trace[-1][3], trace[-1][4]
    smoothed = [(x_s, P_s)]
    for i in range(len(trace) - 2, -1, -1):
        _, _, _, x, P = trace[i]
        x_prior, P_prior, F, _, _ = trace[i + 1]
        G = _gain(P, F, P_prior)
        x_s = x + G @ (x_s - x_prior)
        P_s = P + G @ (P_s - P_prior) @ G.T
        P_s = 0.5 * (P_s + P_s.T)
        smoothed.append((x_s, P_s))
    smoothed.reverse()
    # the forward pass started p at p̂ (its camera linearised along a trajectory near the answer); the
    # smoothed mean is linear in the prior's mean, ∂ŷ/∂m = P^s_·p Σ⁻¹, so this moves it to the prior's
    shift = np.linalg.solve(parameters.covariance, parameters.log_scale - parameters.linearised_at)
    ps = slice(5, 5 + len(shift))
    for report, (x, P) in zip(forward.reports, smoothed):
        report.x, report.P = x[:5] + P[:5, ps] @ shift, P[:5, :5]
    return forward


__all__ = ["ConsiderParameters", "EstimatedParameters", "FilterPass", "filter_pass", "smoothed_pass"]
