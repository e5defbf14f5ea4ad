"""`kinetic-ukf`: the kinetic filter with an unscented measurement update.

The plant (21) is linear, so propagation is the same exact Kalman prediction as the IEKF's; only the
camera update differs: instead of linearising eq (28) (once, or iteratively), 2n + 1 sigma points of
the prior are pushed through it (scaled unscented transform, van der Merwe 2004), so users can
compare linearisation against sigma points on the same log.
"""

from __future__ import annotations

import numpy as np

from ridelog.estimator.camera.iekf import KineticIEKF, MeasurementUpdate


def sigma_points(x: np.ndarray, P: np.ndarray, alpha: float, beta: float, kappa: float):
    """Scaled sigma points (2n+1, n) and their mean and covariance weights."""
    n = len(x)
    lam = alpha**2 * (n + kappa) - n
    L = np.linalg.cholesky((n + lam) * P)
    points = np.vstack((x, x + L.T, x - L.T))
    wm = np.full(2 * n + 1, 0.5 / (n + lam))
    wc = wm.copy()
    wm[0] = lam / (n + lam)
    wc[0] = lam / (n + lam) + 1.0 - alpha**2 + beta
    return points, wm, wc


def unscented_update(x_prior, P_prior, z, r_diag, h_fn, alpha=0.5, beta=2.0, kappa=0.0):
    """Unscented measurement update. Returns (x, P, innovation, NIS, h at the result)."""
    points, wm, wc = sigma_points(x_prior, P_prior, alpha, beta, kappa)
    Z = np.array([h_fn(p)[0] for p in points])  # (2n+1, m)
    z_mean = wm @ Z
    dZ = Z - z_mean
    dX = points - x_prior
    S = (dZ.T * wc) @ dZ + np.diag(r_diag)
    Pxz = (dX.T * wc) @ dZ
    K = np.linalg.solve(S, Pxz.T).T
    innovation = z - z_mean
    x = x_prior + K @ innovation
    P = P_prior - K @ S @ K.T
    nis = float(innovation @ np.linalg.solve(S, innovation))
    return x, 0.5 * (P + P.T), innovation, nis, h_fn(x)[0]


class KineticUKF(KineticIEKF):
    """The kinetic plant with an unscented camera update (same Q, R, P0 as `kinetic`)."""

    name = "kinetic-ukf"

    def measurement_update(self, z, r_diag, rows, t) -> MeasurementUpdate:
        x, P, innovation, nis, h_post = unscented_update(self.x, self.P, z, r_diag, self.h_fn(rows, t))
        return MeasurementUpdate(x, self._checked(P), 1, innovation, nis, h_post)
