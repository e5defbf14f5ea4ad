"""The iterated EKF update for any measurement function h (Gauss-Newton on the MAP cost; Bell &
Cathey 1993), in plain numpy.

The camera filters and the calibration runs use the compiled camera update
(`estimator.kernels.camera_iterated_update`, the same algorithm specialised to eq (28) on the
5-state); this generic form is the consider pass's (`estimator/consider.py`: the state augmented
with the parameters, h of the body state only) and the tests' reference for the compiled one.
"""

from __future__ import annotations

import numpy as np


def iterated_update(x_prior, P_prior, z, r_diag, h_fn, max_iterations: int, tolerance: float):
    """Iterated EKF measurement update.

    x_{i+1} = x̄ + K_i (z - h(x_i) - H_i (x̄ - x_i)),  K_i = P̄ H_iᵀ (H_i P̄ H_iᵀ + R)⁻¹,
    until every |x_{i+1} - x_i| < tolerance · σ̄ (σ̄ the prior standard deviations). The covariance
    uses the last linearisation, in Joseph form. With max_iterations = 1 this is the EKF.

    R is diagonal (r_diag), so the gain is computed in information form, which is the same gain:
    K_i = M_i⁻¹ H_iᵀ R⁻¹ with M_i = P̄⁻¹ + H_iᵀ R⁻¹ H_i (n × n, whatever the number of landmarks),
    and NIS = νᵀ S⁻¹ ν by the Woodbury identity, νᵀR⁻¹ν − bᵀ M₀⁻¹ b with b = H₀ᵀ R⁻¹ ν.

    Returns (x, P, iterations, innovation ν = z − h(x̄), NIS, h at the result).
    """
    w = 1.0 / np.sqrt(r_diag)  # whitening: R becomes the identity
    w_col = w[:, None]
    limit = tolerance * np.sqrt(np.diag(P_prior))
    P_inv = np.linalg.inv(P_prior)
    h, H = h_fn(x_prior)
    innovation = z - h
    zs = z * w
    hs, Hs = h * w, H * w_col
    delta = np.zeros_like(x_prior)  # x_i - x̄
    iterations = 0
    while True:
        iterations += 1
        information = Hs.T @ Hs  # Hᵀ R⁻¹ H at this linearisation
        M_inv = np.linalg.inv(P_inv + information)  # the posterior covariance of this linearisation
        if iterations == 1:
            b = Hs.T @ (innovation * w)
            nis = float(innovation @ (innovation / r_diag) - b @ M_inv @ b)
        delta_next = M_inv @ (Hs.T @ (zs - hs + Hs @ delta))
        converged = bool((np.abs(delta_next - delta) < limit).all())
        delta = delta_next
        h_new, H_new = h_fn(x_prior + delta)
        if converged or iterations >= max_iterations:
            break
        hs, Hs = h_new * w, H_new * w_col
    K = M_inv @ (Hs.T * w)  # the gain of the last linearisation, K = M⁻¹ Hᵀ R⁻¹
    I_KH = np.eye(len(x_prior)) - M_inv @ information  # I - K H
    P = I_KH @ P_prior @ I_KH.T + (K * r_diag) @ K.T
    return x_prior + delta, 0.5 * (P + P.T), iterations, innovation, nis, h_new


__all__ = ["iterated_update"]
