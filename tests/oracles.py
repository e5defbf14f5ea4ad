"""Plain-Python reference versions of compiled estimator code, for the tests to compare with."""

from __future__ import annotations

import math

import numpy as np

from ridelog.estimator.core.schedule import CARRIED, HeldStep, StepRun

EPS = 1e-12


def reference_schedule(t: float, started: bool, times: np.ndarray, bounds: np.ndarray, frame_t: np.ndarray):
    """The propagation schedule (estimator/core/schedule.py) written out sample by sample: per segment its
    steps, then the state times and input rows after each segment."""
    segments, t_after, input_after = [], [], []
    u = CARRIED
    for k in range(len(bounds) - 1):
        steps: list = []
        idx = list(range(int(bounds[k]), int(bounds[k + 1])))
        if idx and not started:  # the first sample is held back to the state time
            if times[idx[0]] > t + EPS:
                steps.append(HeldStep(float(times[idx[0]] - t), idx[0], float(times[idx[0]])))
                t = float(times[idx[0]])
            started = True
        while idx and times[idx[0]] <= t + EPS:  # at the state time: only the input
            u = idx.pop(0)
        run: list[int] = []
        run_step: list[float] = []
        for j in idx + [None]:  # runs of equal steps, a step of ~0 only moving the input
            step = None if j is None else float(times[j] - (times[run[-1]] if run else (times[j - 1] if j > idx[0] else t)))
            if run and (j is None or abs(step - run_step[-1]) >= EPS):
                dt = run_step[0]
                if dt > EPS:
                    steps.append(StepRun(dt, run[0], run[-1] + 1, u, float(times[run[-1]])))
                u, t = run[-1], float(times[run[-1]])
                run, run_step = [], []
            if j is not None:
                run.append(j)
                run_step.append(step)
        if frame_t[k] > t + EPS:  # a frame between samples: hold the input
            steps.append(HeldStep(float(frame_t[k] - t), u, float(frame_t[k])))
            t = float(frame_t[k])
        segments.append(steps)
        t_after.append(t)
        input_after.append(u)
    return segments, t_after, input_after


def iterated_update(x_prior, P_prior, z, r_diag, h_fn, max_iterations: int, tolerance: float):
    """Iterated EKF measurement update for any h (Gauss-Newton on the MAP cost; Bell & Cathey 1993): the
    reference for the compiled `estimator.core.kernels.camera_iterated_update`.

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


def reference_measurement(landmarks: np.ndarray, camera, t: float, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """h(x), H of eq (28) in plain Python floats: the reference for `estimator.core.kernels.camera_measurement`.
    With dx = X0 − x_c − h, dz = Z0 − v t, eq (27): N_X = cos θ dx − sin θ dz − d0, N_Y = Y0,
    D = sin θ dx + cos θ dz − l; eq (28): X = f N_X / D, Y = f N_Y / D."""
    g = camera.geometry
    f, d0, l_ = g.focal_length, g.d0, g.l
    rows = [(float(p[0]) - camera.cg_height, float(p[1]), float(p[2])) for p in landmarks]
    x_c, theta, vt = float(x[0]), float(x[2]), float(x[4]) * t
    c, s = math.cos(theta), math.sin(theta)
    h: list[float] = []
    H: list[tuple[float, ...]] = []
    for X0h, Y0, Z0 in rows:
        dx, dz = X0h - x_c, Z0 - vt
        NX = c * dx - s * dz - d0
        D = s * dx + c * dz - l_
        inv_D = 1.0 / D
        fD2 = f * inv_D * inv_D
        dD_dth = c * dx - s * dz  # ∂D/∂θ; ∂NX/∂θ = -s dx - c dz; ∂(NX, D)/∂x_c = (-c, -s); ∂/∂v = (s t, -c t)
        fY = fD2 * Y0
        h += (f * NX * inv_D, f * Y0 * inv_D)
        H += (
            (fD2 * (NX * s - c * D), 0.0, fD2 * ((-s * dx - c * dz) * D - NX * dD_dth), 0.0, fD2 * t * (s * D + c * NX)),
            (fY * s, 0.0, -fY * dD_dth, 0.0, fY * c * t),
        )
    return np.array(h), np.array(H).reshape(-1, 5)
