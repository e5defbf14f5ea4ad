"""`kinetic-adaptive`'s whole-log pass (`smoothed_pass`): the states from the whole log.

The model linearised in p at p̂ (x[k+1] = Φⁿ x[k] + Γ u + ∂x/∂p (p − p̂), the consider pass's
transition, `estimator/calibration/consider.py`), p estimated with its prior N(p_prior, Σ_prior)
instead of held: the augmented kinetic IEKF forward (the camera updates p through the
cross-covariance), then the Rauch-Tung-Striebel pass backward over the frames, so each frame's x and
p use every frame of the log: the estimator of `studies/pcrlb.py`'s whole-log bound with p unknown
(that bound is the covariance of this linear-Gaussian model's smoother). The forward pass starts p at
p̂, so that the camera is linearised near the answer (from the prior's mean, −50 % off, the early
frames' x is extrapolated far along ∂x/∂p); the smoothed mean, linear in the prior's mean, is then
moved to the prior's (P^s_·p Σ_prior⁻¹ (p_prior − p̂)).

The noise of its dynamics: the plant's process noise, or (`EstimatedParameters.wheel_state_ratio`)
the data's own, the errors of the wheel states x̃_w = x_w + ε, Var ε_i = c_i |x̃_w,i| (Section 4.1),
propagated through the plant's first-order hold with the last sample's error carried in the state,
(x, p, ε), so that the noise is white (`_wheel_state_noise`): the model of the wheel-state bound
(`studies/generating_bound.py`), whose smoother this pass then is, up to the linearisation.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar, NamedTuple

import numpy as np

from ridelog.estimator.base import FrameReport
from ridelog.estimator.calibration.consider import BODY, AugmentedDynamics, FilterRun, final_pass, plant_noise
from ridelog.estimator.core.kernels import lift_marginal_update
from ridelog.estimator.core.plant import LinearPlant
from ridelog.estimator.core.schedule import CARRIED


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


@dataclass(frozen=True)
class _EstimatedDynamics(AugmentedDynamics):
    """p estimated: the dynamics linearised in p at p̂, the plant's process noise, the update lifted to
    [x; p]; each frame's transition from the previous frame kept (`transitions`) for the smoother."""

    transitions: list[np.ndarray] = field(default_factory=list)

    def predict(self, frame, x, P):
        self.transitions.append(np.eye(self.n))
        return super().predict(frame, x, P)

    def _moved(self, F: np.ndarray) -> None:
        self.transitions[-1] = F @ self.transitions[-1]

    def _linearised(self, x_next: np.ndarray, x: np.ndarray, F: np.ndarray) -> np.ndarray:
        """A run's body mean at p̂ moved to the state's p: + ∂x/∂p (p − p̂)."""
        return x_next + F[:5, self.ps] @ (x[self.ps] - self.parameters.linearised_at)

    def run(self, x, P, u0, u, dt):
        x_next, F, Q_n = self.run_transition(x, u0, u, dt)
        x_next = self._linearised(x_next, x, F)
        self._moved(F)
        P = F @ P @ F.T + plant_noise(Q_n, self.n)
        return np.concatenate((x_next, x[self.ps])), 0.5 * (P + P.T)

    def held(self, x, P, r, dt):
        x_next, F, _, Qd = self.held_transition(x, r, dt)
        self._moved(F)
        P = F @ P @ F.T
        P[:5, :5] += Qd
        return np.concatenate((x_next, x[5:])), 0.5 * (P + P.T)

    def lift(self, x, P, update):
        return lift_marginal_update(x, P, BODY, update)


@dataclass(frozen=True)
class _WheelStateDynamics(_EstimatedDynamics):
    """`_EstimatedDynamics` with the wheel states' errors as the noise of the dynamics: the state
    (x, p, ε), ε the error of the last sample (`_wheel_state_noise`)."""

    extra: ClassVar[int] = 4

    @property
    def es(self) -> slice:
        """ε's indices in the state."""
        return slice(5 + self.k, self.n)

    def augmented_prior(self, x0, P0, p):
        x, P = super().augmented_prior(x0, P0, p)
        inputs = self.log.inputs
        if len(inputs):  # the error of the log's first sample
            P[self.es, self.es] = np.diag(self.parameters.wheel_state_ratio * np.abs(inputs[0]))
        return x, P

    def run(self, x, P, u0, u, dt):
        es = self.es
        x_next, F, _ = self.run_transition(x, u0, u, dt)
        x_next = self._linearised(x_next, x, F)
        F[:5, es], Q = _wheel_state_noise(self.plant, dt, self.parameters.wheel_state_ratio * np.abs(u), self.n, es)
        F[es, es] = 0.0
        x_next = x_next + F[:5, es] @ x[es]
        self._moved(F)
        P = F @ P @ F.T + Q
        return np.concatenate((x_next, x[self.ps], np.zeros(self.extra))), 0.5 * (P + P.T)

    def held(self, x, P, r, dt):
        x_next, F, G, _ = self.held_transition(x, r, dt)
        if r != CARRIED:  # the held sample's error, carried on
            F[:5, self.es] = -G
            x_next = x_next + F[:5, self.es] @ x[self.es]
        self._moved(F)
        P = F @ P @ F.T
        return np.concatenate((x_next, x[5:])), 0.5 * (P + P.T)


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


def _rts(moments: list[tuple], transitions: list[np.ndarray]) -> list[tuple[np.ndarray, np.ndarray]]:
    """The Rauch-Tung-Striebel pass backward over the forward pass's frames (its per-frame prior and
    posterior, and transition from the previous frame): x^s_k = x_k + G_k (x^s_{k+1} − x̄_{k+1}),
    P^s_k = P_k + G_k (P^s_{k+1} − P̄_{k+1}) G_kᵀ, G_k = P_k F_{k+1}ᵀ P̄_{k+1}⁻¹; each frame's (x^s, P^s)."""
    x_s, P_s = moments[-1][2], moments[-1][3]
    smoothed = [(x_s, P_s)]
    for i in range(len(moments) - 2, -1, -1):
        _, _, x, P = moments[i]
        x_prior, P_prior, _, _ = moments[i + 1]
        G = _gain(P, transitions[i + 1], P_prior)
        x_s = x + G @ (x_s - x_prior)
        P_s = P + G @ (P_s - P_prior) @ G.T
        P_s = 0.5 * (P_s + P_s.T)
        smoothed.append((x_s, P_s))
    smoothed.reverse()
    return smoothed


def smoothed_pass(run: FilterRun, parameters: EstimatedParameters) -> list[FrameReport]:
    """The states from the whole log (module docstring): the final pass with p estimated, then the
    Rauch-Tung-Striebel pass over the augmented state; each report carries the forward pass's update
    (innovation, NIS) and the smoothed x and P."""
    dynamics_type = _EstimatedDynamics if parameters.wheel_state_ratio is None else _WheelStateDynamics
    dynamics = dynamics_type(run.log, run.plant, parameters)
    reports, moments = final_pass(run, dynamics, *dynamics.augmented_prior(run.x0, run.P0, parameters.linearised_at))
    smoothed = _rts(moments, dynamics.transitions)
    # the forward pass started p at p̂ (its camera linearised along a trajectory near the answer); the
    # smoothed mean is linear in the prior's mean, ∂ŷ/∂m = P^s_·p Σ⁻¹, so this moves it to the prior's
    shift = np.linalg.solve(parameters.covariance, parameters.log_scale - parameters.linearised_at)
    ps = slice(5, 5 + len(shift))
    for report, (x, P) in zip(reports, smoothed):
        report.x, report.P = x[:5] + P[:5, ps] @ shift, P[:5, :5]
    return reports


__all__ = ["EstimatedParameters", "smoothed_pass"]
