"""Compiled (numba) kernels of the `kinetic-full` filter: the frame interval's pass over the
accelerometer samples and its combination with the prior (`tables`), and the sample-by-sample
filter with a variance per sample (the wheel states' c |x|, `sample_pass`). The filter on the knot
register's periodic model is `register_kernels.register_pass`. The camera update is the camera
filters' (`core.kernels.camera_iterated_update` on the body marginal, `core.kernels.lift_marginal_update`).

The kernels take named structures (`typing.NamedTuple`, which numba passes as typed tuples): the interval's
table (`tables.IntervalTable`), the model and the samples of `sample_pass`. Compiled on first use and cached
on disk (`cache=True`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from ridelog.estimator.core.kernels import spd_inverse


class SampleModel(NamedTuple):
    """One step of the linear model dt long and the measurement rows (`sample_pass`)."""

    Phi: np.ndarray  # (n, n)
    Qd: np.ndarray  # (n, n)
    H: np.ndarray  # (k, n)


class Samples(NamedTuple):
    """Measurements dt apart: the values (NaN where missing) and each one's variance."""

    y: np.ndarray  # (steps, k)
    r: np.ndarray  # (steps, k)


@njit(cache=True)
def interval_pass(table, y):
    """(b, η) of an interval (`full_tables`, its `IntervalTable`): the fixed-gain filter from x_0 = 0 through
    the samples y (steps, 2), m ← Φ m, ν = y_j − H m, m ← m + K_j ν, η ← η + Ψ_jᵀ S_j⁻¹ ν."""
    Phi, H, gains, weights = table.Phi, table.H, table.gains, table.weights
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
def combine_interval(table, b, eta, x, P):
    """The filter's (x_n, P_n) after the interval (`full_tables`, its `IntervalTable`: A, C, J = Bᵀ B, B) from
    the prior N(x, P) at its start and the pass's (b, η)."""
    A, C, J, B = table.A, table.C, table.J, table.J_factor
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
def sample_pass(model, samples, x, P):
    """The Kalman filter through the samples (`Samples`: y (steps, k), variances r) dt apart from N(x, P), on
    the `SampleModel`: at each, x ← Φ x, P ← Φ P Φᵀ + Q_d, then every finite y_ji in turn as the scalar
    measurement H_i x with variance r[j, i] (R diagonal: the same as the joint update). Returns (x, P)."""
    Phi, Qd, H = model.Phi, model.Qd, model.H
    y, r = samples.y, samples.r
    n, k = Phi.shape[0], H.shape[0]
    x = x.copy()
    P = P.copy()
    ph = np.empty(n)
    for j in range(y.shape[0]):
        x = Phi @ x
        P = Phi @ P @ Phi.T + Qd
        for i in range(k):
            yi = y[j, i]
            if not np.isfinite(yi):
                continue
            s = r[j, i]
            nu = yi
            for a in range(n):
                acc = 0.0
                for c in range(n):
                    acc += P[a, c] * H[i, c]
                ph[a] = acc
                s += H[i, a] * acc
                nu -= H[i, a] * x[a]
            for a in range(n):
                g = ph[a] / s
                x[a] += g * nu
                for c in range(n):
                    P[a, c] -= g * ph[c]
        for a in range(n):
            for c in range(a + 1, n):
                m = 0.5 * (P[a, c] + P[c, a])
                P[a, c] = m
                P[c, a] = m
    return x, P


# -- the knot register's filter ---------------------------------------------------------------------------


__all__ = ["SampleModel", "Samples", "combine_interval", "interval_pass", "sample_pass"]
