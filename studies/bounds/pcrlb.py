"""The posterior Cramér-Rao lower bound (Tichavský, Muravchik & Nehorai 1998) for the kinetic model.

For the linear plant x[k+1] = F x[k] + G u + w (w ~ N(0, Q)) and the nonlinear camera z = h(x) + v
(v ~ N(0, R)), the information J obeys

    J[k+1] = (Q + F J[k]⁻¹ Fᵀ)⁻¹ + E[Hᵀ R⁻¹ H],    J[0] = P0⁻¹

with H = ∂h/∂x at the true state, the expectation taken as the average over the Monte Carlo runs.
F and Q are those of a whole frame interval (the plant's Φⁿ and noise sum). √diag(J⁻¹) bounds the
RMSE of any unbiased estimator; RMSE / √PCRLB near 1 means an efficient filter.

`pcrlb_with_parameters` is the same bound with the state augmented by constant parameters p, the
log scale factors of vehicle parameters (λ = λ_nominal e^p) with a prior N(0, Σ_p): the cross term
∂x[k+1]/∂p over each frame interval comes from the sensitivity system of eq (38)
(`ParameterSensitivity`), the camera informs x only. Its x block bounds any estimator of x that
does not know p (causal: the frames up to k; smoothed: the whole log), its p block the parameters;
`studies/bounds/wheel_state.py` (`wheel_state_parameter_bound`) runs it on the generating model of
wheel-state logs: the bound kinetic-adaptive is held to (docs/estimators.md, "What the information bound allows").
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ridelog.studies.bounds.common import information_update
from ridelog.vehicle.derivatives import sensitivity_system
from ridelog.vehicle.discretize import foh_discretize
from ridelog.vehicle.parameters import VehicleParameters


class FrameTransition(Protocol):
    """A plant as the bounds step it (`ridelog.estimator.core.plant.LinearPlant`, or the wheel-state bound's
    `ErrorCarryingModel`): transition(dt, n) = (F, Q) over n samples dt apart, Q their noise sum."""

    def transition(self, dt: float, n: int) -> tuple[np.ndarray, np.ndarray]: ...


def _intervals(frame_times: np.ndarray, wheel_dt: float, t0: float) -> Iterator[tuple[int, int]]:
    """(k, n) for each frame k: the number n of wheel samples from the previous frame (or t0) to it."""
    t_prev = t0
    for k, t in enumerate(frame_times):
        yield k, round((t - t_prev) / wheel_dt)
        t_prev = t


def pcrlb(
    frame_times: np.ndarray, P0: np.ndarray, plant: FrameTransition, wheel_dt: float,
    fisher_information: Callable[[int], np.ndarray], t0: float = 0.0,
) -> np.ndarray:
    """Bound covariance J⁻¹ after each frame (frames, 5, 5); fisher_information(k) = E[Hᵀ R⁻¹ H]."""
    J = np.linalg.inv(P0)
    bounds = []
    for k, n in _intervals(frame_times, wheel_dt, t0):
        if n > 0:
            F, Q = plant.transition(wheel_dt, n)
            J = np.linalg.inv(Q + F @ np.linalg.solve(J, F.T))
            J = 0.5 * (J + J.T)
        J = J + fisher_information(k)
        bounds.append(np.linalg.inv(J))
    return np.array(bounds)


# -- the bound when vehicle parameters are unknown ------------------


class ParameterSensitivity:
    """∂x/∂p of the kinetic plant over a frame interval, p the log scale factors of `names`
    (λ = λ_nominal e^p; W_B = L − W_A).

    The sensitivity system of eq (38) beside eq (35) (`vehicle.derivatives.sensitivity_system`,
    relative: ∂/∂log λ = λ ∂/∂λ), z = [x; ∂x/∂p_1; …], discretised exactly with the plant's own
    first-order hold on the wheel samples (`vehicle.discretize.foh_discretize`). Started at
    z = [x_k; 0] at a frame and stepped through the interval's samples, its sensitivity part is the
    Jacobian ∂x_{k+1}/∂p of the plant's frame transition x_{k+1} = Φⁿ(p) x_k + Σ_j Φ^(n−j)(Γ0 u_{j−1} + Γ1 u_j)
    at (x_k, p = 0): the FOH discretisation is the exact solution of eq (35) for the piecewise-linear
    input, so its derivative is the exact solution of eq (38) for the same input (no further
    approximation; a finer discretisation would differentiate a different plant than the filter's).
    """

    def __init__(self, params: VehicleParameters, names: tuple[str, ...], dt: float) -> None:
        self.params, self.names, self.dt = params, tuple(names), float(dt)
        A_aug, B_aug = sensitivity_system(params, self.names, relative=True)
        self.Phi, self.G0, self.G1 = foh_discretize(A_aug, B_aug, self.dt)

    def interval(self, x0: np.ndarray, u: np.ndarray) -> np.ndarray:
        """∂x/∂p (5, len(names)) after len(u) − 1 steps from x0, u the wheel samples x_w (eq 22)
        at the interval's start (u[0], the input the state was propagated to) and at each step."""
        u = np.asarray(u, dtype=float)
        m = len(self.names)
        z = np.zeros(5 * (m + 1))
        z[:5] = x0
        drive = u[:-1] @ self.G0.T + u[1:] @ self.G1.T  # Γ0 u_{j−1} + Γ1 u_j of each step
        for w in drive:
            z = self.Phi @ z + w
        return z[5:].reshape(m, 5).T

    def frames(self, frame_times: np.ndarray, truth: np.ndarray, wheel_t: np.ndarray, x_w: np.ndarray) -> np.ndarray:
        """∂x/∂p over each frame interval (frames, 5, m), the first frame's zero (the bound starts at
        it, t0 = frame_times[0]): each from the true
        state at the interval's start (truth (frames, 5)) through the wheel samples x_w at wheel_t the
        filter propagated through (those after the previous frame up to this one, the previous
        frame's last sample as the input at the start, as `CameraFilter.propagate`)."""
        out = np.zeros((len(frame_times), 5, len(self.names)))
        tol = 1e-6 * self.dt
        for k in range(1, len(frame_times)):
            start = int(np.searchsorted(wheel_t, frame_times[k - 1] + tol, side="right")) - 1
            end = int(np.searchsorted(wheel_t, frame_times[k] + tol, side="right"))
            if start < 0:
                raise ValueError(f"no wheel sample at or before the frame at t = {frame_times[k - 1]:g} s")
            steps = round((frame_times[k] - frame_times[k - 1]) / self.dt)
            if end - start - 1 != steps:
                raise ValueError(f"{end - start - 1} wheel samples between frames at {frame_times[k - 1]:g} s and "
                                 f"{frame_times[k]:g} s, {steps} steps of {self.dt:g} s expected")
            out[k] = self.interval(truth[k - 1], x_w[start:end])
        return out


@dataclass(frozen=True)
class ParameterBound:
    """The bound on the augmented state (x, p) after each frame.

    x (frames, n, n), p (frames, m, m), xp (frames, n, m): blocks of the bound covariance with the
    data up to each frame (causal). smoothed_x, smoothed_p: the same with every frame of the log
    (fixed-interval), when asked for (else None). p is constant, so smoothed_p is the same at every
    frame and equals p[-1].
    """

    x: np.ndarray
    p: np.ndarray
    xp: np.ndarray
    smoothed_x: np.ndarray | None = None
    smoothed_p: np.ndarray | None = None

    def states(self, n: int) -> ParameterBound:
        """The blocks of the first n components of x (p's as they are)."""
        sx = None if self.smoothed_x is None else self.smoothed_x[:, :n, :n]
        return ParameterBound(x=self.x[:, :n, :n], p=self.p, xp=self.xp[:, :n], smoothed_x=sx, smoothed_p=self.smoothed_p)

    def at(self, frames: np.ndarray) -> ParameterBound:
        """The bound after the frames so indexed."""
        return ParameterBound(**{f.name: None if getattr(self, f.name) is None else getattr(self, f.name)[frames]
                                 for f in dataclasses.fields(self)})


def average_bounds(parts: list[ParameterBound]) -> ParameterBound:
    """The runs' bounds averaged, block by block: the bound over Monte Carlo runs, as the RMSE averages
    the runs' squared errors."""
    names = [f.name for f in dataclasses.fields(ParameterBound)]
    return ParameterBound(**{f: None if getattr(parts[0], f) is None else np.mean([getattr(b, f) for b in parts], axis=0)
                             for f in names})


def _solve_scaled(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """A⁺ B for a positive semidefinite A whose diagonal spans many decades (equilibrated): A⁻¹ B when
    A is positive definite; components of zero variance (a state known exactly, e.g. the body on a
    known road before any noise entered) drop out, their rows of the result zero, and a rank-deficient
    rest is solved by its pseudo-inverse (the smoother's gain, whose range condition holds)."""
    diag = np.diag(A)
    keep = diag > diag.max(initial=0.0) * 1e-300
    out = np.zeros((A.shape[0], B.shape[1]))
    if not keep.any():
        return out
    d = 1.0 / np.sqrt(diag[keep])
    scaled = d[:, None] * A[np.ix_(keep, keep)] * d[None, :]
    rhs = d[:, None] * B[keep]
    try:
        np.linalg.cholesky(scaled)
        solved = np.linalg.solve(scaled, rhs)
    except np.linalg.LinAlgError:
        solved = np.linalg.pinv(scaled, rcond=1e-12, hermitian=True) @ rhs
    out[keep] = d[:, None] * solved
    return out


@dataclass(frozen=True)
class ParameterBoundOptions:
    """Options of `pcrlb_with_parameters`: t0 the time the bound starts at (P0's); `smoothed`: also the
    fixed-interval covariances (needs a positive definite prior); `process_noise(k)`, if given, replaces
    the plant's noise sum over the interval ending at frame k (a noise model other than the filter's,
    e.g. that of the data)."""

    t0: float = 0.0
    smoothed: bool = False
    process_noise: Callable[[int], np.ndarray] | None = None


_CAUSAL = ParameterBoundOptions()


def pcrlb_with_parameters(
    frame_times: np.ndarray, P0: np.ndarray, plant: FrameTransition, wheel_dt: float,
    fisher_information: Callable[[int], np.ndarray], parameter_jacobian: Callable[[int], np.ndarray],
    prior: np.ndarray, options: ParameterBoundOptions = _CAUSAL,
) -> ParameterBound:
    """The bound of `pcrlb` with the state augmented by constant parameters p ~ N(p_true, prior).

    The augmented state y = (x, p) moves over each frame interval (n wheel samples) by

        y[k+1] = [[Φⁿ, S_k], [0, I]] y[k] + (w, 0),    w ~ N(0, Σ_{i<n} Φⁱ Q_d Φⁱᵀ)

    (Φⁿ and the noise sum of the plant, as `pcrlb`; S_k = ∂x[k+1]/∂p = parameter_jacobian(k) at the
    true state, eq 38, `ParameterSensitivity`; p has no process noise), and the camera informs the x
    block only: J[k] += blockdiag(E[Hᵀ R⁻¹ H], 0) (fisher_information(k), as `pcrlb`). The recursion
    runs in covariance form (Riccati), P⁻ = F P Fᵀ + Q, P = (P⁻⁻¹ + blockdiag(I, 0))⁻¹ (`information_update`),
    which needs no inverse of the singular Q; it is the information recursion of `pcrlb` for the augmented
    state, and with prior → 0 its x block is `pcrlb`'s (a test). For a linear-Gaussian model with a known
    S_k it is the Kalman filter's covariance, the exact posterior covariance (so attained).

    fisher_information and parameter_jacobian at one run's truth give that run's bound (the
    information of its log); the bound over Monte Carlo runs is then the runs' average covariance,
    as the squared errors are averaged for the RMSE. (An S_k averaged over the runs of a random road
    would be near zero, ∂x/∂p being proportional to the motion: it is not averaged.)

    parameter_jacobian(k) (n, m) is called for each frame k whose interval has at least one step
    (from the previous frame, or t0). With `options.smoothed` the fixed-interval (Rauch-Tung-Striebel)
    covariances too: the bound for an estimator that uses the whole log (`ParameterBoundOptions`).
    """
    n_x, prior = P0.shape[0], np.atleast_2d(np.asarray(prior, dtype=float))
    if options.smoothed and np.linalg.eigvalsh(prior).min() <= 0.0:
        raise ValueError("the smoothed bound needs a positive definite prior on p")
    P = np.zeros((n_x + prior.shape[0],) * 2)
    P[:n_x, :n_x], P[n_x:, n_x:] = P0, prior
    filtered, predicted, transitions = _augmented_filter(frame_times, P, plant, wheel_dt, fisher_information,
                                                         parameter_jacobian, options)
    Y = np.array(filtered)
    smooth_x = smooth_p = None
    if options.smoothed:
        Ps = _rts_smoother(Y, predicted, transitions)
        smooth_x, smooth_p = Ps[:, :n_x, :n_x], Ps[:, n_x:, n_x:]
    return ParameterBound(x=Y[:, :n_x, :n_x], p=Y[:, n_x:, n_x:], xp=Y[:, :n_x, n_x:],
                          smoothed_x=smooth_x, smoothed_p=smooth_p)


def _augmented_filter(
    frame_times: np.ndarray, P: np.ndarray, plant: FrameTransition, wheel_dt: float,
    fisher_information: Callable[[int], np.ndarray], parameter_jacobian: Callable[[int], np.ndarray],
    options: ParameterBoundOptions,
) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """The covariance recursion of `pcrlb_with_parameters` from P (the augmented prior): the filtered and
    predicted covariances and the transition F of each frame."""
    N = P.shape[0]
    filtered, predicted, transitions = [], [], []
    for k, n in _intervals(frame_times, wheel_dt, options.t0):
        F = np.eye(N)
        if n > 0:
            Phi, Q = plant.transition(wheel_dt, n)
            n_x = Phi.shape[0]
            F[:n_x, :n_x] = Phi
            F[:n_x, n_x:] = parameter_jacobian(k)
            P = F @ P @ F.T
            P[:n_x, :n_x] += Q if options.process_noise is None else options.process_noise(k)
            P = 0.5 * (P + P.T)
        predicted.append(P)
        transitions.append(F)
        P = information_update(P, fisher_information(k))
        filtered.append(P)
    return filtered, predicted, transitions


def _rts_smoother(Y: np.ndarray, predicted: list[np.ndarray], transitions: list[np.ndarray]) -> np.ndarray:
    """The fixed-interval (Rauch-Tung-Striebel) covariances (frames, N, N) from the filtered Y, the
    predicted covariances and the transitions of `_augmented_filter`."""
    Ps = [Y[-1]] * len(Y)
    for k in range(len(Y) - 2, -1, -1):
        F, P_next = transitions[k + 1], predicted[k + 1]
        G = _solve_scaled(P_next, F @ Y[k]).T  # P_k Fᵀ (P⁻_{k+1})⁻¹
        Pk = Y[k] + G @ (Ps[k + 1] - P_next) @ G.T
        Ps[k] = 0.5 * (Pk + Pk.T)
    return np.array(Ps)


__all__ = ["FrameTransition", "ParameterBound", "ParameterBoundOptions", "ParameterSensitivity", "average_bounds", "pcrlb",
           "pcrlb_with_parameters"]
