"""Compiled (numba) kernels of the camera filters' frame update: the camera measurement of eq (28)
with its analytic Jacobian, and the iterated EKF update on it.

These are the per-frame hot path of every replay and study. Written in numpy/numba they do the
same arithmetic as `estimator.measurement.measurement_function` and `estimator.iekf.iterated_update`
(the plain-Python reference versions, which the tests compare them with), without numpy's
per-call overhead on 5 × 5 matrices: one frame update with 2-3 Gauss-Newton iterations costs a few
microseconds instead of ~100.

Compiled on first use and cached on disk (`cache=True`, in `__pycache__`), so only the first
process after an install pays the compilation (a few seconds).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def camera_measurement(x, t, rows, f, d0, l_, h, H):
    """Fill h (2m,) and H (2m, 5) with eq (28) and ∂h/∂x at the body state x, time t.

    rows (m, 3) are the landmarks with the CG height taken off X: (X0 − h, Y0, Z0). With
    dx = X0 − h − x_c, dz = Z0 − v t, eq (27): N_X = cos θ dx − sin θ dz − d0, N_Y = Y0,
    D = sin θ dx + cos θ dz − l; eq (28): X = f N_X / D, Y = f N_Y / D.
    """
    x_c, theta, vt = x[0], x[2], x[4] * t
    c, s = np.cos(theta), np.sin(theta)
    for k in range(rows.shape[0]):
        dx, Y0, dz = rows[k, 0] - x_c, rows[k, 1], rows[k, 2] - vt
        NX = c * dx - s * dz - d0
        D = s * dx + c * dz - l_
        inv_D = 1.0 / D
        fD2 = f * inv_D * inv_D
        dD_dth = c * dx - s * dz  # ∂D/∂θ; ∂N_X/∂θ = −s dx − c dz; ∂(N_X, D)/∂x_c = (−c, −s)
        fY = fD2 * Y0
        i, j = 2 * k, 2 * k + 1
        h[i] = f * NX * inv_D
        h[j] = f * Y0 * inv_D
        H[i, 0] = fD2 * (NX * s - c * D)
        H[i, 1] = 0.0
        H[i, 2] = fD2 * ((-s * dx - c * dz) * D - NX * dD_dth)
        H[i, 3] = 0.0
        H[i, 4] = fD2 * t * (s * D + c * NX)
        H[j, 0] = fY * s
        H[j, 1] = 0.0
        H[j, 2] = -fY * dD_dth
        H[j, 3] = 0.0
        H[j, 4] = fY * c * t


@njit(cache=True)
def cholesky_into(P, L) -> bool:
    """Fill L with the lower Cholesky factor of the symmetric P; False if P is not finite and
    positive definite (L is then incomplete)."""
    n = P.shape[0]
    L[:, :] = 0.0
    for j in range(n):
        d = P[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not (d > 0.0) or not np.isfinite(d):
            return False
        L[j, j] = np.sqrt(d)
        for i in range(j + 1, n):
            v = P[i, j]
            for k in range(j):
                v -= L[i, k] * L[j, k]
            L[i, j] = v / L[j, j]
    return True


@njit(cache=True)
def is_positive_definite(P) -> bool:
    """Whether the symmetric P is finite and positive definite (a Cholesky factorisation exists)."""
    return cholesky_into(P, np.empty(P.shape))


@njit(cache=True)
def spd_inverse(A):
    """A⁻¹ of a symmetric positive definite A by its Cholesky factor, A⁻¹ = L⁻ᵀ L⁻¹ (no pivoting
    needed, and no LAPACK call, which costs more than the arithmetic at 5 × 5). ValueError if A is
    not positive definite."""
    n = A.shape[0]
    L = np.empty((n, n))
    if not cholesky_into(A, L):
        raise ValueError("matrix is not positive definite")
    L_inv = np.zeros((n, n))  # forward substitution, column by column of the identity
    for j in range(n):
        L_inv[j, j] = 1.0 / L[j, j]
        for i in range(j + 1, n):
            v = 0.0
            for k in range(j, i):
                v -= L[i, k] * L_inv[k, j]
            L_inv[i, j] = v / L[i, i]
    out = np.empty((n, n))
    for i in range(n):
        for j in range(i + 1):
            v = 0.0
            for k in range(i, n):
                v += L_inv[k, i] * L_inv[k, j]
            out[i, j] = v
            out[j, i] = v
    return out


@njit(cache=True)
def camera_iterated_update(x_prior, P_prior, z, r_diag, rows, t, f, d0, l_, max_iterations, tolerance):
    """The iterated EKF update (`estimator.iekf.iterated_update`) with the camera of eq (28).

    Gauss-Newton on the MAP cost, x_{i+1} = x̄ + K_i (z − h(x_i) − H_i (x̄ − x_i)), in information
    form with R diagonal: K_i = M_i⁻¹ H_iᵀ R⁻¹, M_i = P̄⁻¹ + H_iᵀ R⁻¹ H_i; stop when every
    |x_{i+1} − x_i| < tolerance · σ̄; NIS = νᵀR⁻¹ν − bᵀ M₀⁻¹ b (Woodbury), b = H₀ᵀ R⁻¹ ν; Joseph-form
    covariance at the last linearisation.

    Returns (x, P, iterations, innovation ν = z − h(x̄), NIS, h at the result, P positive definite).
    """
    n, m = x_prior.shape[0], z.shape[0]
    w = 1.0 / np.sqrt(r_diag)
    limit = tolerance * np.sqrt(np.diag(P_prior))
    P_inv = spd_inverse(P_prior)
    h = np.empty(m)
    H = np.empty((m, n))
    camera_measurement(x_prior, t, rows, f, d0, l_, h, H)
    innovation = z - h
    Hs = H * w.reshape(-1, 1)
    delta = np.zeros(n)  # x_i − x̄
    residual = np.empty(m)
    nis = 0.0
    iterations = 0
    information = np.empty((n, n))
    M_inv = np.empty((n, n))
    while True:
        iterations += 1
        information = Hs.T @ Hs  # Hᵀ R⁻¹ H at this linearisation
        M_inv = spd_inverse(P_inv + information)
        if iterations == 1:
            b = Hs.T @ (innovation * w)
            nis = np.sum(innovation * innovation / r_diag) - b @ (M_inv @ b)
        residual[:] = (z - h) * w + Hs @ delta  # whitened z − h(x_i) + H_i (x_i − x̄)
        delta_next = M_inv @ (Hs.T @ residual)
        converged = np.all(np.abs(delta_next - delta) < limit)
        delta = delta_next
        camera_measurement(x_prior + delta, t, rows, f, d0, l_, h, H)
        if converged or iterations >= max_iterations:
            break
        Hs = H * w.reshape(-1, 1)
    K = M_inv @ (Hs.T * w)  # the gain of the last linearisation, M⁻¹ Hᵀ R⁻¹
    I_KH = np.eye(n) - M_inv @ information
    P = I_KH @ P_prior @ I_KH.T + (K * r_diag) @ K.T
    P = 0.5 * (P + P.T)
    return x_prior + delta, P, iterations, innovation, nis, h, is_positive_definite(P)


@njit(cache=True)
def propagate_linear(Phi, G0, G1, Phi_n, noise_n, x, P, u_prev, u):
    """Mean and covariance after n = len(u) steps of a linear plant with a first-order-hold input.

    x[j+1] = Φ x[j] + Γ0 u[j−1] + Γ1 u[j] step by step (u[−1] = u_prev), and
    P[n] = Φⁿ P Φⁿᵀ + Σ_{i<n} Φⁱ Q_d Φⁱᵀ from the tabulated Φⁿ and noise sum (`LinearPlant`).
    """
    dim, inputs = Phi.shape[0], G0.shape[1]
    x = x.copy()
    x_next = np.empty(dim)
    previous = u_prev
    for j in range(u.shape[0]):
        current = u[j]
        for a in range(dim):
            acc = 0.0
            for b in range(dim):
                acc += Phi[a, b] * x[b]
            for b in range(inputs):
                acc += G0[a, b] * previous[b] + G1[a, b] * current[b]
            x_next[a] = acc
        x[:] = x_next
        previous = current
    P_n = Phi_n @ P @ Phi_n.T + noise_n
    return x, 0.5 * (P_n + P_n.T)


@njit(cache=True)
def equal_step_runs(t0, times, tolerance):
    """Boundaries [0, ..., n] of the runs of equal steps in t0 < times[0] < times[1] < ...: run k is
    times[b[k]:b[k+1]], every step in it (the first from the time before it) equal to within tolerance."""
    n = times.shape[0]
    bounds = np.empty(n + 1, dtype=np.int64)
    bounds[0] = 0
    runs = 1
    previous_step = times[0] - t0
    for j in range(1, n):
        step = times[j] - times[j - 1]
        if abs(step - previous_step) >= tolerance:
            bounds[runs] = j
            runs += 1
        previous_step = step
    bounds[runs] = n
    return bounds[: runs + 1]


@njit(cache=True)
def normalized_squared_error(e, P) -> float:
    """eᵀ P⁻¹ e (NEES) by a Cholesky factorisation of the symmetric P; NaN if P is not positive definite."""
    n = P.shape[0]
    L = np.empty((n, n))
    if not cholesky_into(P, L):
        return np.nan
    total = 0.0  # |L⁻¹ e|² by forward substitution
    y = np.empty(n)
    for i in range(n):
        v = e[i]
        for k in range(i):
            v -= L[i, k] * y[k]
        y[i] = v / L[i, i]
        total += y[i] * y[i]
    return total


@njit(cache=True)
def track_frames(start, x, P, t, u_prev, dt, Phi, G0, G1, powers, noise_sums, times, u, sample_bounds,
                 frame_t, z, r_diag, rows, measurement_bounds, f, d0, l_, max_iterations, tolerance, use_camera,
                 out_x, out_P, out_iterations, out_nis, out_innovation, out_h, out_positive):
    """Frames start, start+1, ... of a run, each propagated through its wheel samples
    (`propagate_linear`) and updated on its landmarks (`camera_iterated_update`): the camera
    filters' `propagate` + `update`, frame after frame, in one call, with the same arithmetic.

    Frame k's samples are times/u[sample_bounds[k]:sample_bounds[k+1]], its measurements
    z/r_diag[measurement_bounds[k]:measurement_bounds[k+1]] (rows: one per landmark, half as many).
    Stops before a frame the tabulated case does not cover (no new sample, a step other than dt,
    more samples than tabulated, a frame time after its last sample), and after a frame whose
    covariance is not positive definite (out_positive[k] False), for the caller to handle; returns
    (frames done up to, x, P, t, u_prev).
    """
    frames = frame_t.shape[0]
    for k in range(start, frames):
        s0, s1 = sample_bounds[k], sample_bounds[k + 1]
        n = s1 - s0
        if n == 0 or n >= powers.shape[0] or frame_t[k] > times[s1 - 1] + 1e-12:
            return k, x, P, t, u_prev
        previous = t
        for j in range(s0, s1):
            if abs(times[j] - previous - dt) >= 1e-12:
                return k, x, P, t, u_prev
            previous = times[j]
        x, P = propagate_linear(Phi, G0, G1, powers[n], noise_sums[n], x, P, u_prev, u[s0:s1])
        t, u_prev = times[s1 - 1], u[s1 - 1]
        m0, m1 = measurement_bounds[k], measurement_bounds[k + 1]
        out_iterations[k] = 0
        out_nis[k] = np.nan
        out_positive[k] = True
        if use_camera and m1 > m0:
            x, P, iterations, innovation, nis, h, positive = camera_iterated_update(
                x, P, z[m0:m1], r_diag[m0:m1], rows[m0 // 2 : m1 // 2], frame_t[k], f, d0, l_,
                max_iterations, tolerance)
            out_iterations[k], out_nis[k], out_positive[k] = iterations, nis, positive
            out_innovation[m0:m1] = innovation
            out_h[m0:m1] = h
        out_x[k] = x
        out_P[k] = P
        if not out_positive[k]:
            return k + 1, x, P, t, u_prev
    return frames, x, P, t, u_prev


@njit(cache=True)
def normalized_squared_errors(E, P):
    """`normalized_squared_error` of each row of E (k, n) with its P (k, n, n)."""
    out = np.empty(E.shape[0])
    for i in range(E.shape[0]):
        out[i] = normalized_squared_error(E[i], P[i])
    return out
