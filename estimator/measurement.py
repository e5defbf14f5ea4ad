"""The camera measurement of eq (28) as a function of the body state, with its analytic Jacobian."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from ridelog.estimator.base import CameraModel


def measurement_function(
    landmarks: np.ndarray, camera: CameraModel, t: float
) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """x ↦ (h(x), H = ∂h/∂x) for landmarks (m, 3) at time t, stacked (X1, Y1, X2, Y2, ...).

    State x = (x_c, ẋ_c, θ, θ̇, v); the CG is at Z = v t (eq 26). With dx = X0 - x_c - h and
    dz = Z0 - v t, eq (27) gives N_X = cos θ dx - sin θ dz - d0, N_Y = Y0, D = sin θ dx + cos θ dz - l
    and eq (28) X = f N_X / D, Y = f N_Y / D. The landmark columns are prepared once, since the
    IEKF evaluates h several times per frame.
    """
    g = camera.geometry
    f, d0, l_ = g.focal_length, g.d0, g.l
    rows = [(float(p[0]) - camera.cg_height, float(p[1]), float(p[2])) for p in landmarks]

    # Plain floats, not numpy: with the few landmarks of a frame this is ~4x faster than array
    # arithmetic on 4-element arrays, and it is the IEKF's inner loop.
    def h_and_jacobian(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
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

    return h_and_jacobian


def landmark_measurement(
    x: np.ndarray, t: float, landmarks: np.ndarray, camera: CameraModel
) -> tuple[np.ndarray, np.ndarray]:
    """h(x) and H = ∂h/∂x of eq (28) for landmarks (m, 3) at time t (see measurement_function)."""
    return measurement_function(landmarks, camera, t)(x)
