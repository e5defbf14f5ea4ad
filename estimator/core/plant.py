"""Linear plants ẋ = A x + B u + w (eq 21, or eq 31 with B = 0), discretised exactly, propagated
over many input samples in one batched step.

Between two wheel-motion samples the input is taken as linear (first-order hold), for which
x[j+1] = Φ x[j] + Γ0 u[j] + Γ1 u[j+1] is exact, and the process noise w (white, spectral density
Q_c) adds Q_d = ∫ e^{Aσ} Q_c e^{Aᵀσ} dσ (Van Loan). Over n equal steps

    x[n] = Φⁿ x[0] + Σ_j Φ^(n-j) (Γ0 u[j-1] + Γ1 u[j]),    P[n] = Φⁿ P[0] Φⁿᵀ + Σ_i Φⁱ Q_d Φⁱᵀ

with the powers of Φ and the noise sums cached: the mean is stepped through every sample and the
covariance jumps over the whole frame interval in one compiled call (estimator/core/kernels.py).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from ridelog.estimator.core.kernels import FohStep, Transition, propagate_linear


def van_loan_noise(A: np.ndarray, Qc: np.ndarray, dt: float) -> np.ndarray:
    """Q_d of white noise with spectral density Qc over one step dt."""
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = Qc
    M[n:, n:] = A.T
    from scipy.linalg import expm

    E = expm(M * dt)
    Phi_T = E[n:, n:]
    Qd = Phi_T.T @ E[:n, n:]
    return 0.5 * (Qd + Qd.T)


@lru_cache(maxsize=64)
def _discretized(A: bytes, B: bytes, Qc: bytes, a_shape, b_shape, dt_ns: int):
    """Discretisation shared by every plant with the same matrices (a study replays many logs
    through the same models: the matrix exponentials are computed once per process)."""
    from ridelog.vehicle.discretize import foh_discretize

    A_, B_ = np.frombuffer(A).reshape(a_shape), np.frombuffer(B).reshape(b_shape)
    Qc_ = np.frombuffer(Qc).reshape(a_shape)
    dt = dt_ns / 1e9
    Phi, G0, G1 = foh_discretize(A_, B_, dt)
    return tuple(np.ascontiguousarray(v) for v in (Phi, G0, G1, van_loan_noise(A_, Qc_, dt)))


#: (A, B, Q_c, dt in ns) -> stacked powers of Φ and noise sums (LinearPlant.stacked_tables)
_STACKED: dict[tuple[bytes, bytes, bytes, int], tuple[np.ndarray, np.ndarray]] = {}


class LinearPlant:
    """Exact, batched propagation of a linear plant with a sampled input."""

    def __init__(self, A: np.ndarray, B: np.ndarray, Qc: np.ndarray) -> None:
        self.A, self.B, self.Qc = np.asarray(A, float), np.asarray(B, float), np.asarray(Qc, float)
        self._steps: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}
        self._powers: dict[int, list[np.ndarray]] = {}  # Φ⁰, Φ¹, ... per step length
        self._noise_sums: dict[int, list[np.ndarray]] = {}  # Σ_{i<n} Φⁱ Q_d Φⁱᵀ per step length

    def step(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(Φ, Γ0, Γ1, Q_d) for one step of dt seconds (cached by dt in nanoseconds)."""
        key = round(dt * 1e9)
        if key not in self._steps:
            self._steps[key] = _discretized(self.A.tobytes(), self.B.tobytes(), self.Qc.tobytes(), self.A.shape, self.B.shape, key)
        return self._steps[key]

    def _tables(self, dt: float, n: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
        key = round(dt * 1e9)
        powers, sums = self._powers.get(key), self._noise_sums.get(key)
        if powers is not None and len(powers) > n:
            return powers, sums
        Phi, _, _, Qd = self.step(dt)
        if powers is None:
            powers = self._powers[key] = [np.eye(self.A.shape[0])]
            sums = self._noise_sums[key] = [np.zeros_like(Qd)]
        while len(powers) <= n:
            sums.append(sums[-1] + powers[-1] @ Qd @ powers[-1].T)
            powers.append(Phi @ powers[-1])
        return powers, sums

    def stacked_tables(self, dt: float, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(Φ⁰ … Φᵐ, their noise sums) as (m+1, dim, dim) arrays, m ≥ n; shared by every plant with
        the same matrices (a study builds new filters for every run)."""
        key = (self.A.tobytes(), self.B.tobytes(), self.Qc.tobytes(), round(dt * 1e9))
        hit = _STACKED.get(key)
        if hit is None or hit[0].shape[0] <= n:
            powers, sums = self._tables(dt, max(n, 2 * (hit[0].shape[0] if hit else 0), 64))
            hit = _STACKED[key] = (np.stack(powers), np.stack(sums))
            if len(_STACKED) > 64:
                _STACKED.pop(next(iter(_STACKED)))
        return hit

    def transition(self, dt: float, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(Φⁿ, Σ_{i<n} Φⁱ Q_d Φⁱᵀ): the state transition and process noise over n steps of dt."""
        powers, sums = self._tables(dt, n)
        return powers[n], sums[n]

    def propagate(
        self, x: np.ndarray, P: np.ndarray, u_prev: np.ndarray, u: np.ndarray, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Mean and covariance after len(u) equal steps of dt; u_prev is the input at the start."""
        n = len(u)
        if n == 0:
            return x, P
        key = round(dt * 1e9)
        powers = self._powers.get(key)
        if powers is None or len(powers) <= n:
            powers = self._tables(dt, n)[0]
        Phi, G0, G1, _ = self._steps[key]
        return propagate_linear(FohStep(Phi, G0, G1), Transition(powers[n], self._noise_sums[key][n]), np.asarray(x, float),
                                np.asarray(P, float), np.asarray(u_prev, float), np.ascontiguousarray(u, dtype=float))

    def propagate_held(self, x: np.ndarray, P: np.ndarray, u: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """One step of dt with the input held at u (for a time between two samples)."""
        Phi, G0, G1, Qd = self.step(dt)
        P_n = Phi @ P @ Phi.T + Qd
        return Phi @ x + (G0 + G1) @ u, 0.5 * (P_n + P_n.T)
