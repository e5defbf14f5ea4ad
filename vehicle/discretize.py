"""Exact discretisation of linear time-invariant systems ẋ = A x + B u (matrix exponential)."""

from __future__ import annotations

import numpy as np


def foh_discretize(
    A: np.ndarray, B: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(Φ, Γ0, Γ1) with x[k+1] = Φ x[k] + Γ0 u[k] + Γ1 u[k+1], u linear between samples.

    Exact for piecewise-linear inputs (first-order hold), from the exponential of the
    augmented matrix [[A, B, 0], [0, 0, I], [0, 0, 0]]·dt (Van Loan).
    """
    from scipy.linalg import expm

    n, m = B.shape
    block = np.zeros((n + 2 * m, n + 2 * m))
    block[:n, :n] = A
    block[:n, n : n + m] = B
    block[n : n + m, n + m :] = np.eye(m)
    E = expm(block * dt)
    Phi = E[:n, :n]
    gamma_level = E[:n, n : n + m]  # ∫ e^{Aσ} dσ B
    gamma_ramp = E[:n, n + m :] / dt  # response to a unit-slope ramp, per unit of u[k+1]-u[k]
    return Phi, gamma_level - gamma_ramp, gamma_ramp
