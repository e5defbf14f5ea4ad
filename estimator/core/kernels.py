"""Compiled (numba) kernels of the camera filters' frame update: the camera measurement of eq (28)
with its analytic Jacobian, the iterated EKF update on it, and the plant's batched propagation.

These are the per-frame hot path of every replay and study. Written in numpy/numba they do the
same arithmetic as `estimator.core.measurement.measurement_function` and the generic-h iterated update of
`tests/oracles.py` (which the tests compare them with), without numpy's per-call overhead on 5 × 5
matrices: one frame update with 2-3 Gauss-Newton iterations costs a few microseconds instead of ~100.

A state that holds the body (x_c, ẋ_c, θ, θ̇, v) beside other states (the consider pass's parameters,
`kinetic-full`'s wheels and roads) is updated by the same iterated update on its body marginal,
lifted to the whole state by `lift_marginal_update`.

Compiled on first use and cached on disk (`cache=True`, in `__pycache__`), so only the first
process after an install pays the compilation (a few seconds).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit


class CameraArgs(NamedTuple):
    """The camera geometry of eqs (25)-(28) as the kernels take it."""

    focal_length: float  # f
    d0: float
    l: float  # noqa: E741 - the paper's name


class IterationSettings(NamedTuple):
    """The iterated update's stopping rule: at most max_iterations, or every step < tolerance · σ̄."""

    max_iterations: int
    tolerance: float


class IteratedUpdate(NamedTuple):
    """One frame's iterated EKF update."""

    x: np.ndarray  # the posterior mean
    P: np.ndarray  # the posterior covariance (Joseph form, symmetrised)
    iterations: int
    innovation: np.ndarray  # ν = z − h(x̄)
    nis: float  # νᵀ S⁻¹ ν
    h: np.ndarray  # h at the posterior
    positive: bool  # P is finite and positive definite
    information_step: np.ndarray  # P̄⁻¹ (x − x̄): the step in information form (`lift_marginal_update`)
    measured_information: np.ndarray  # Hᵀ S⁻¹ H = (I − K H)ᵀ Hᵀ R⁻¹ H at the last linearisation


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
def camera_iterated_update(x_prior, P_prior, z, r_diag, rows, t, camera, iteration):
    """The iterated EKF update with the camera of eq (28) at time t (`CameraArgs`, `IterationSettings`).

    Gauss-Newton on the MAP cost, x_{i+1} = x̄ + K_i (z − h(x_i) − H_i (x̄ − x_i)), in information
    form with R diagonal: K_i = M_i⁻¹ H_iᵀ R⁻¹, M_i = P̄⁻¹ + H_iᵀ R⁻¹ H_i; stop when every
    |x_{i+1} − x_i| < tolerance · σ̄; NIS = νᵀR⁻¹ν − bᵀ M₀⁻¹ b (Woodbury), b = H₀ᵀ R⁻¹ ν; Joseph-form
    covariance at the last linearisation.

    Returns an `IteratedUpdate`, with what `lift_marginal_update` needs when (x̄, P̄) is the body
    marginal of a larger state.
    """
    f, d0, l_ = camera.focal_length, camera.d0, camera.l
    max_iterations, tolerance = iteration.max_iterations, iteration.tolerance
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
    return IteratedUpdate(x_prior + delta, P, iterations, innovation, nis, h, is_positive_definite(P),
                          P_inv @ delta, I_KH.T @ information)


def lift_marginal_update(x, P, body, update: IteratedUpdate):
    """The whole state's posterior from the iterated update of its body marginal (x[body], P[body, body]),
    for a measurement of the body only (eq 28), h̃(x) = h(x_b), H̃ = [H 0].

    The Gauss-Newton iterates on the whole state keep the rest at its conditional mean given the body,
    so the body part is the marginal's solution and the rest moves by P_rb P̄_bb⁻¹ δ_b; the covariance
    is the standard update at the last linearisation, P − P H̃ᵀ S⁻¹ H̃ P = P − P_·b (Hᵀ S⁻¹ H) P_b·
    (so P_rb becomes P_rb (I − K H)ᵀ), with the body block the marginal's (Joseph form).
    Returns (x, P) of the whole state."""
    return _lift(x, P, body, update.x, update.P, update.information_step, update.measured_information)


@njit(cache=True)
def _lift(x, P, body, x_body, P_body, information_step, measured_information):
    """`lift_marginal_update` on the update's arrays (a named tuple costs more to pass than to lift)."""
    n, k = P.shape[0], body.shape[0]
    P_xb = np.empty((n, k))  # P_·b
    for i in range(n):
        for j in range(k):
            P_xb[i, j] = P[i, body[j]]
    x_new = x + P_xb @ information_step
    P_new = P - P_xb @ measured_information @ P_xb.T
    out = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            out[i, j] = 0.5 * (P_new[i, j] + P_new[j, i])
    for i in range(k):
        x_new[body[i]] = x_body[i]
        for j in range(k):
            out[body[i], body[j]] = P_body[i, j]
    return x_new, out


class FohStep(NamedTuple):
    """One step of a linear plant with a first-order-hold input: x' = Φ x + Γ0 u_prev + Γ1 u."""

    Phi: np.ndarray  # (dim, dim)
    G0: np.ndarray  # (dim, inputs)
    G1: np.ndarray  # (dim, inputs)


class Transition(NamedTuple):
    """n steps of the plant: the state transition Φⁿ and the process noise Σ_{i<n} Φⁱ Q_d Φⁱᵀ (`LinearPlant`'s tables)."""

    Phi_n: np.ndarray  # (dim, dim)
    noise_n: np.ndarray  # (dim, dim)


@njit(cache=True)
def propagate_linear(step, transition, x, P, u_prev, u):
    """Mean and covariance after n = len(u) steps (`FohStep`) of a linear plant with a first-order-hold input.

    x[j+1] = Φ x[j] + Γ0 u[j−1] + Γ1 u[j] step by step (u[−1] = u_prev), and
    P[n] = Φⁿ P Φⁿᵀ + Σ_{i<n} Φⁱ Q_d Φⁱᵀ from the tabulated Φⁿ and noise sum (the `Transition`, `LinearPlant`).
    """
    Phi, G0, G1 = step.Phi, step.G0, step.G1
    Phi_n, noise_n = transition.Phi_n, transition.noise_n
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
def normalized_squared_errors(E, P):
    """`normalized_squared_error` of each row of E (k, n) with its P (k, n, n)."""
    out = np.empty(E.shape[0])
    for i in range(E.shape[0]):
        out[i] = normalized_squared_error(E[i], P[i])
    return out
