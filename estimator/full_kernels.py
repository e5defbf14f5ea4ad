"""Compiled (numba) kernels of the `kinetic-full` filter: the frame interval's pass over the
accelerometer samples, its combination with the prior (`full_tables`), and the iterated camera update
of eq (28) on the body block of the whole state.

Compiled on first use and cached on disk (`cache=True`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ridelog.estimator.kernels import camera_measurement, cholesky_into, spd_inverse


@njit(cache=True)
def interval_pass(Phi, H, gains, weights, y):
    """(b, η) of an interval (`full_tables`): the fixed-gain filter from x_0 = 0 through the samples
    y (steps, 2), m ← Φ m, ν = y_j − H m, m ← m + K_j ν, η ← η + Ψ_jᵀ S_j⁻¹ ν."""
    n, k = Phi.shape[0], H.shape[0]
    m = np.zeros(n)
    m_next = np.empty(n)
    eta = np.zeros(n)
    nu = np.empty(k)
    for j in range(y.shape[0]):
        for a in range(n):
            acc = 0.0
            for c in range(n):
                acc += Phi[a, c] * m[c]
            m_next[a] = acc
        for i in range(k):
            acc = y[j, i]
            for c in range(n):
                acc -= H[i, c] * m_next[c]
            nu[i] = acc
        for a in range(n):
            acc_m = m_next[a]
            acc_e = eta[a]
            for i in range(k):
                acc_m += gains[j, a, i] * nu[i]
                acc_e += weights[j, a, i] * nu[i]
            m[a] = acc_m
            eta[a] = acc_e
    return m, eta


@njit(cache=True)
def combine_interval(A, C, J, B, b, eta, x, P):
    """The filter's (x_n, P_n) after the interval from the prior N(x, P) at its start (`full_tables`)."""
    n = P.shape[0]
    BP = B @ P
    M = np.eye(B.shape[0]) + BP @ B.T
    M_inv = spd_inverse(0.5 * (M + M.T))
    Sigma = P - BP.T @ M_inv @ BP
    x0 = x + Sigma @ (eta - J @ x)
    x_n = A @ x0 + b
    P_n = A @ Sigma @ A.T + C
    out = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            out[i, j] = 0.5 * (P_n[i, j] + P_n[j, i])
    return x_n, out


@njit(cache=True)
def body_iterated_update(x_prior, P_prior, z, r_diag, rows, t, f, d0, l_, max_iterations, tolerance):
    """The iterated EKF update with the camera of eq (28) on the body marginal (x_c, ẋ_c, θ, θ̇, v):
    the same arithmetic as the camera filters' update (Gauss-Newton on the MAP cost in information
    form, R diagonal; stop when every |Δx_i| < tolerance · σ̄_i; NIS by Woodbury; Joseph form).

    Returns (x, P, iterations, innovation, NIS, h at the result, P positive definite)."""
    n, m = x_prior.shape[0], z.shape[0]
    w = 1.0 / np.sqrt(r_diag)
    limit = tolerance * np.sqrt(np.diag(P_prior))
    P_inv = spd_inverse(P_prior)
    h = np.empty(m)
    H = np.empty((m, n))
    camera_measurement(x_prior, t, rows, f, d0, l_, h, H)
    innovation = z - h
    Hs = H * w.reshape(-1, 1)
    delta = np.zeros(n)
    residual = np.empty(m)
    nis = 0.0
    iterations = 0
    information = np.empty((n, n))
    M_inv = np.empty((n, n))
    while True:
        iterations += 1
        information = Hs.T @ Hs
        M_inv = spd_inverse(P_inv + information)
        if iterations == 1:
            bvec = Hs.T @ (innovation * w)
            nis = np.sum(innovation * innovation / r_diag) - bvec @ (M_inv @ bvec)
        residual[:] = (z - h) * w + Hs @ delta
        delta_next = M_inv @ (Hs.T @ residual)
        converged = np.all(np.abs(delta_next - delta) < limit)
        delta = delta_next
        camera_measurement(x_prior + delta, t, rows, f, d0, l_, h, H)
        if converged or iterations >= max_iterations:
            break
        Hs = H * w.reshape(-1, 1)
    K = M_inv @ (Hs.T * w)
    I_KH = np.eye(n) - M_inv @ information
    P = I_KH @ P_prior @ I_KH.T + (K * r_diag) @ K.T
    P = 0.5 * (P + P.T)
    positive = cholesky_into(P, np.empty((n, n)))
    return x_prior + delta, P, iterations, innovation, nis, h, positive


@njit(cache=True)
def lift_body_update(x, P, body, x_body, P_body):
    """The whole state's posterior from the body marginal's (the camera sees the body only):
    x_r += G (x_b⁺ − x_b), P ← P − G' (P_bb − P_bb⁺) G'ᵀ with G' = P_·b P_bb⁻¹, exact for a
    measurement of the body block (the Kalman update with H = [H_b 0] at the same linearisation)."""
    n, k = P.shape[0], body.shape[0]
    P_xb = np.empty((n, k))
    P_bb = np.empty((k, k))
    for i in range(n):
        for j in range(k):
            P_xb[i, j] = P[i, body[j]]
    for i in range(k):
        for j in range(k):
            P_bb[i, j] = P[body[i], body[j]]
    G = P_xb @ spd_inverse(P_bb)
    dx = np.empty(k)
    for i in range(k):
        dx[i] = x_body[i] - x[body[i]]
    x_new = x + G @ dx
    P_new = P - G @ (P_bb - P_body) @ G.T
    out = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            out[i, j] = 0.5 * (P_new[i, j] + P_new[j, i])
    for i in range(k):
        x_new[body[i]] = x_body[i]
        for j in range(k):
            out[body[i], body[j]] = P_body[i, j]
    return x_new, out


__all__ = ["body_iterated_update", "combine_interval", "interval_pass", "lift_body_update"]
