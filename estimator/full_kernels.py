"""Compiled (numba) kernels of the `kinetic-full` filter: the frame interval's pass over the
accelerometer samples and its combination with the prior (`full_tables`), and the sample-by-sample
filter with a variance per sample (the wheel states' c |x|, `sample_pass`), and the filter on the knot
register's periodic model (`register_pass`, `road_register`). The camera update is the
camera filters' (`kernels.camera_iterated_update` on the body marginal, `kernels.lift_marginal_update`).

Compiled on first use and cached on disk (`cache=True`).
"""

from __future__ import annotations

import numpy as np

from ridelog.compiled import njit
from ridelog.estimator.kernels import spd_inverse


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
def sample_pass(Phi, Qd, H, r, y, x, P):
    """The Kalman filter through the samples y (steps, k) dt apart from N(x, P): at each, x ← Φ x,
    P ← Φ P Φᵀ + Q_d, then every finite y_ji in turn as the scalar measurement H_i x with variance r[j, i]
    (R diagonal: the same as the joint update). Returns (x, P)."""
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


@njit(cache=True)
def register_pass(F_cc, F_k, F_knots, Q_cc, H_c, H_k, H_knots, shift, r, steps, y, x, P, head, phase):
    """The Kalman filter on the knot register's periodic model (`road_register.PhaseSet`) through the rows
    y (rows, 2): before row j, steps[j] ≥ 0 steps of the model, then each finite y_ji as the scalar
    accelerometer measurement (variance r). x, P are the physical state: the core (CORE = 13) then a ring
    of K knot slots, logical knot i in slot CORE + (head + i) mod K.

    A step at phase p: the core's rows Z = F_p P (F_p reads the core and at most four knots), the core
    block F_p P F_pᵀ + Q_p, the core-knot block Z's knot columns; the knot block does not move. At the
    shift (phase m − 1) the head moves back one slot, which becomes g_0 = x01 (its row and column copied).
    An accelerometer row reads the core and two knots; a sample's channels are one pass over P.
    Returns (x, P, head, phase), x and P updated in place."""
    n = P.shape[0]
    nc = F_cc.shape[1]
    K = n - nc
    m = shift.size
    nk, nh = F_knots.shape[1], H_knots.shape[1]
    front = 11
    Z = np.empty((nc, n))
    Pcc = np.empty((nc, nc))
    xn = np.empty(nc)
    slots = np.empty(nk, dtype=np.int64)
    hslots = np.empty(nh, dtype=np.int64)
    ph = np.empty((2, n))
    g = np.empty((2, n))
    inv = np.empty(2)
    for j in range(y.shape[0]):
        for _ in range(steps[j]):
            p = phase
            for t in range(nk):
                slots[t] = nc + (head + F_knots[p, t]) % K
            for a in range(nc):
                for b in range(n):
                    Z[a, b] = 0.0
                for c in range(nc):
                    f = F_cc[p, a, c]
                    if f != 0.0:
                        for b in range(n):
                            Z[a, b] += f * P[c, b]
                for t in range(nk):
                    f = F_k[p, a, t]
                    if f != 0.0:
                        s = slots[t]
                        for b in range(n):
                            Z[a, b] += f * P[s, b]
            for a in range(nc):
                acc_x = 0.0
                for c in range(nc):
                    acc_x += F_cc[p, a, c] * x[c]
                for t in range(nk):
                    acc_x += F_k[p, a, t] * x[slots[t]]
                xn[a] = acc_x
                for b in range(a, nc):
                    acc = Q_cc[p, a, b]
                    for c in range(nc):
                        acc += Z[a, c] * F_cc[p, b, c]
                    for t in range(nk):
                        acc += Z[a, slots[t]] * F_k[p, b, t]
                    Pcc[a, b] = acc
            for a in range(nc):
                x[a] = xn[a]
                for b in range(a, nc):
                    P[a, b] = Pcc[a, b]
                    P[b, a] = Pcc[a, b]
                for b in range(nc, n):
                    P[a, b] = Z[a, b]
                    P[b, a] = Z[a, b]
            if shift[p]:
                head = (head - 1 + K) % K
                s = nc + head
                x[s] = x[front]
                for b in range(n):
                    P[s, b] = P[front, b]
                for b in range(n):
                    P[b, s] = P[b, front]
            phase = (p + 1) % m
        p = phase  # the rows of the sample the state is at
        for t in range(nh):
            hslots[t] = nc + (head + H_knots[p, t]) % K
        used = 0
        for i in range(2):
            yi = y[j, i]
            if not np.isfinite(yi):
                continue
            nu = yi
            for c in range(nc):
                nu -= H_c[p, i, c] * x[c]
            for t in range(nh):
                nu -= H_k[p, i, t] * x[hslots[t]]
            for a in range(n):
                acc = 0.0
                for c in range(nc):
                    h = H_c[p, i, c]
                    if h != 0.0:
                        acc += P[a, c] * h
                for t in range(nh):
                    acc += P[a, hslots[t]] * H_k[p, i, t]
                ph[used, a] = acc
            for u in range(used):  # the earlier channel's update: P h_i − g_u (ph_uᵀ h_i)
                proj = 0.0
                for c in range(nc):
                    proj += ph[u, c] * H_c[p, i, c]
                for t in range(nh):
                    proj += ph[u, hslots[t]] * H_k[p, i, t]
                for a in range(n):
                    ph[used, a] -= g[u, a] * proj
            s_i = r
            for c in range(nc):
                s_i += H_c[p, i, c] * ph[used, c]
            for t in range(nh):
                s_i += H_k[p, i, t] * ph[used, hslots[t]]
            inv[used] = 1.0 / s_i
            for a in range(n):
                g[used, a] = ph[used, a] * inv[used]
                x[a] += g[used, a] * nu
            used += 1
        # P −= Σ_u ph_u ph_uᵀ / s_u row by row: (ph_a ph_b) / s is symmetric in a, b bit for bit
        if used == 1:
            i0 = inv[0]
            for a in range(n):
                pa = ph[0, a]
                for b in range(n):
                    P[a, b] -= (pa * ph[0, b]) * i0
        elif used == 2:
            i0, i1 = inv[0], inv[1]
            for a in range(n):
                pa, qa = ph[0, a], ph[1, a]
                for b in range(n):
                    P[a, b] -= (pa * ph[0, b]) * i0 + (qa * ph[1, b]) * i1
    return x, P, head, phase


__all__ = ["combine_interval", "interval_pass", "register_pass", "sample_pass"]
