"""The camera measurement of eq (28) as a function of the body state, with its analytic Jacobian."""

from __future__ import annotations

import numpy as np

from estimator.base import CameraModel


def landmark_measurement(
    x: np.ndarray, t: float, landmarks: np.ndarray, camera: CameraModel
) -> tuple[np.ndarray, np.ndarray]:
    """h(x) and H = ∂h/∂x for landmarks (m, 3) at time t, stacked (X1, Y1, X2, Y2, ...).

    State x = (x_c, ẋ_c, θ, θ̇, v); the CG is at Z = v t (eq 26). With dx = X0 - x_c - h and
    dz = Z0 - v t, eq (27) gives N_X = cos θ dx - sin θ dz - d0, N_Y = Y0, D = sin θ dx + cos θ dz - l
    and eq (28) X = f N_X / D, Y = f N_Y / D.
    """
    g = camera.geometry
    f = g.focal_length
    x_c, theta, v = x[0], x[2], x[4]
    c, s = np.cos(theta), np.sin(theta)
    dx = landmarks[:, 0] - x_c - camera.cg_height
    dz = landmarks[:, 2] - v * t
    Y0 = landmarks[:, 1]
    NX = c * dx - s * dz - g.d0
    D = s * dx + c * dz - g.l
    X, Y = f * NX / D, f * Y0 / D

    # partial derivatives of NX and D with respect to x_c, θ, v
    dNX = np.stack((-c * np.ones_like(dx), -s * dx - c * dz, s * t * np.ones_like(dx)), axis=1)
    dD = np.stack((-s * np.ones_like(dx), c * dx - s * dz, -c * t * np.ones_like(dx)), axis=1)
    dX = f * (dNX * D[:, None] - NX[:, None] * dD) / D[:, None] ** 2
    dY = -f * Y0[:, None] * dD / D[:, None] ** 2

    m = landmarks.shape[0]
    h = np.empty(2 * m)
    h[0::2], h[1::2] = X, Y
    H = np.zeros((2 * m, 5))
    H[0::2][:, [0, 2, 4]] = dX
    H[1::2][:, [0, 2, 4]] = dY
    return h, H
