"""The posterior Cramér-Rao lower bound (Tichavský, Muravchik & Nehorai 1998) for the kinetic model.

For the linear plant x[k+1] = F x[k] + G u + w (w ~ N(0, Q)) and the nonlinear camera z = h(x) + v
(v ~ N(0, R)), the information J obeys

    J[k+1] = (Q + F J[k]⁻¹ Fᵀ)⁻¹ + E[Hᵀ R⁻¹ H],    J[0] = P0⁻¹

with H = ∂h/∂x at the true state, the expectation taken as the average over the Monte Carlo runs.
F and Q are those of a whole frame interval (the plant's Φⁿ and noise sum). √diag(J⁻¹) bounds the
RMSE of any unbiased estimator; RMSE / √PCRLB near 1 means an efficient filter.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from estimator.plant import LinearPlant


def pcrlb(
    frame_times: np.ndarray, P0: np.ndarray, plant: LinearPlant, wheel_dt: float,
    fisher_information: Callable[[int], np.ndarray], t0: float = 0.0,
) -> np.ndarray:
    """Bound covariance J⁻¹ after each frame (frames, 5, 5); fisher_information(k) = E[Hᵀ R⁻¹ H]."""
    J = np.linalg.inv(P0)
    t_prev = t0
    bounds = []
    for k, t in enumerate(frame_times):
        n = round((t - t_prev) / wheel_dt)
        if n > 0:
            F, Q = plant.transition(wheel_dt, n)
            J = np.linalg.inv(Q + F @ np.linalg.solve(J, F.T))
            J = 0.5 * (J + J.T)
        J = J + fisher_information(k)
        bounds.append(np.linalg.inv(J))
        t_prev = t
    return np.array(bounds)


def camera_information(
    true_states: np.ndarray, t: float, landmarks: np.ndarray, camera, r_xy: np.ndarray
) -> np.ndarray:
    """E[Hᵀ R⁻¹ H] over runs at one frame: true_states (runs, 5), landmarks in view only."""
    from estimator.kernels import camera_measurement
    from vehicle.camera import project_landmarks

    g = camera.geometry
    true_states = np.asarray(true_states, dtype=float)
    X, Y, depth = project_landmarks(landmarks, true_states[:, 0], true_states[:, 2], true_states[:, 4] * t,
                                    g, camera.cg_height)
    visible = g.in_image(X, Y, depth)  # (runs, landmarks)
    rows = np.ascontiguousarray(landmarks - np.array([camera.cg_height, 0.0, 0.0]), dtype=float)
    r_inv = np.tile(1.0 / np.asarray(r_xy, dtype=float), len(landmarks))
    h, H = np.empty(2 * len(landmarks)), np.empty((2 * len(landmarks), 5))
    info = np.zeros((5, 5))
    for x, seen in zip(true_states, visible):
        if seen.any():
            camera_measurement(np.ascontiguousarray(x), t, rows, g.focal_length, g.d0, g.l, h, H)
            weights = r_inv * np.repeat(seen, 2)  # R⁻¹ on the landmarks in view, 0 elsewhere
            info += H.T @ (weights[:, None] * H)
    return info / len(true_states)
