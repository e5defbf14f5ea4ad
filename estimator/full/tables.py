"""A frame interval of accelerometer updates as one precomputed step (the `kinetic-full` fast path).

Between two camera frames the whole model is linear and time-invariant, and the accelerometers are
linear measurements at every sample: the Kalman filter over the interval's n samples is then the
composition of n linear-Gaussian steps, which is itself one step (Särkkä & García-Fernández 2021,
the associative filtering element):

    x_n | x_0, y  ~  N(A x_0 + b, C),       p(y | x_0) ∝ exp(−½ x_0ᵀ J x_0 + x_0ᵀ η)

A, C and J depend on the model only (Φ, Q_d, H, R, n), so they are tabulated once: they come from the
Riccati recursion started from P = 0 (x_0 known), whose gains K_j are then fixed. b and η are linear in
the samples: b is the mean of that fixed-gain filter started at x_0 = 0, and η = Σ_j Ψ_jᵀ S_j⁻¹ ν_j
with ν_j its innovations and Ψ_j = ∂ν_j/∂x_0 (`kernels.interval_pass`, a few hundred flops a
sample). With the prior N(x, P) at the interval's start the filter's result is exact:

    Σ_0 = (P⁻¹ + J)⁻¹ = P − P Bᵀ (I + B P Bᵀ)⁻¹ B P    (J = Bᵀ B),    x̂_0 = x + Σ_0 (η − J x)
    x_n = A x̂_0 + b,    P_n = A Σ_0 Aᵀ + C

(`kernels.combine_interval`). A test checks it against the sample-by-sample filter.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


class IntervalTable(NamedTuple):
    """The tabulated part of an interval of `steps` samples dt apart (model at speed v); the compiled
    kernels take it whole (`kernels.interval_pass`, `combine_interval`)."""

    Phi: np.ndarray  # (n, n) one step
    H: np.ndarray  # (2, n) accelerometer rows
    gains: np.ndarray  # (steps, n, 2) K_j of the filter started from P = 0
    weights: np.ndarray  # (steps, n, 2) Ψ_jᵀ S_j⁻¹
    A: np.ndarray  # (n, n)
    C: np.ndarray  # (n, n)
    J: np.ndarray  # (n, n)
    J_factor: np.ndarray  # (n, n) B with J = Bᵀ B


def interval_table(Phi: np.ndarray, Qd: np.ndarray, H: np.ndarray, r: float, steps: int) -> IntervalTable:
    """Tabulate `steps` predict + accelerometer-update steps (Φ, Q_d, rows H, variance r per sample)."""
    n = Phi.shape[0]
    eye = np.eye(n)
    R = r * np.eye(H.shape[0])
    P = np.zeros((n, n))
    Lam = eye.copy()  # ∂m_j/∂x_0
    gains = np.empty((steps, n, H.shape[0]))
    weights = np.empty_like(gains)
    whitened = []
    for j in range(steps):
        P_bar = Phi @ P @ Phi.T + Qd
        S = H @ P_bar @ H.T + R
        S_inv = np.linalg.inv(S)
        K = P_bar @ H.T @ S_inv
        I_KH = eye - K @ H
        P = I_KH @ P_bar @ I_KH.T + K @ R @ K.T
        P = 0.5 * (P + P.T)
        Psi = H @ Phi @ Lam
        gains[j] = K
        weights[j] = Psi.T @ S_inv
        whitened.append(np.linalg.solve(np.linalg.cholesky(S), Psi))
        Lam = I_KH @ Phi @ Lam
    stacked = np.vstack(whitened)
    J_factor = np.linalg.qr(stacked, mode="r")
    J = stacked.T @ stacked
    return IntervalTable(Phi, H, gains, weights, Lam, P, 0.5 * (J + J.T), np.ascontiguousarray(J_factor))


__all__ = ["IntervalTable", "interval_table"]
