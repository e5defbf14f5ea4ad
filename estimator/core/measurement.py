"""The camera measurement of eq (28) as a function of the body state, with its analytic Jacobian
(the compiled `estimator.core.kernels.camera_measurement`, for estimators written in Python)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ridelog.estimator.base import CameraModel
from ridelog.estimator.core.kernels import camera_measurement


def measurement_function(
    landmarks: np.ndarray, camera: CameraModel, t: float
) -> Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]:
    """x ↦ (h(x), H = ∂h/∂x) for landmarks (m, 3) at time t, stacked (X1, Y1, X2, Y2, ...): eqs (26)-(28)
    with the state x = (x_c, ẋ_c, θ, θ̇, v) (`camera_measurement`). The landmark rows relative to the CG
    height (X0 − h, Y0, Z0) are prepared once, since the IEKF evaluates h several times per frame."""
    g = camera.geometry
    f, d0, l_ = float(g.focal_length), float(g.d0), float(g.l)
    rows = np.ascontiguousarray(np.asarray(landmarks, dtype=float).reshape(-1, 3) - np.array([camera.cg_height, 0.0, 0.0]))
    t = float(t)

    def h_and_jacobian(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        h, H = np.empty(2 * rows.shape[0]), np.empty((2 * rows.shape[0], 5))
        camera_measurement(np.asarray(x, dtype=float), t, rows, f, d0, l_, h, H)
        return h, H

    return h_and_jacobian


def landmark_measurement(
    x: np.ndarray, t: float, landmarks: np.ndarray, camera: CameraModel
) -> tuple[np.ndarray, np.ndarray]:
    """h(x) and H = ∂h/∂x of eq (28) for landmarks (m, 3) at time t (see measurement_function)."""
    return measurement_function(landmarks, camera, t)(x)
