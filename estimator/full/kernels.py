"""Compiled (numba) kernels of the `kinetic-full` filter: the frame interval's pass over the
accelerometer samples and its combination with the prior (`full_tables`), and the sample-by-sample
filter with a variance per sample (the wheel states' c |x|, `sample_pass`), and the filter on the knot
register's periodic model (`register_pass`, `road_register`). The camera update is the
camera filters' (`kernels.camera_iterated_update` on the body marginal, `kernels.lift_marginal_update`).

Compiled on first use and cached on disk (`cache=True`).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from ridelog.estimator.core.kernels import spd_inverse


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
def _knot_row(P, s, nc, out, row):
    """out[row] ← the row of knot slot s, P held as in `register_pass` (the core rows whole, the knot block's
    upper triangle): the core part from the core rows' column s, the knot part from column s above the
    diagonal and from row s on it. (The loops count in uint64: an index known ≥ 0 needs no wraparound, so
    they vectorise.)"""
    n, su = np.uint64(P.shape[0]), np.uint64(s)
    for b in range(np.uint64(0), su):
        out[row, b] = P[b, s]
    for b in range(su, n):
        out[row, b] = P[s, b]


@njit(cache=True)
def _chain(out, row, S, src, coef, p, a, j0, j1, base, first):
    """out[row] (+)= Σ_{j0 ≤ j < j1} coef[p, a, j] S[src[p, a, j] − base], the terms added in turn as one pass each would
    (from 0 if `first`, else onto out[row]); four or two terms a pass over the row."""
    n = np.uint64(out.shape[1])
    j = j0
    if first:
        if j1 - j0 >= 4:
            s0, s1, s2, s3 = src[p, a, j] - base, src[p, a, j + 1] - base, src[p, a, j + 2] - base, src[p, a, j + 3] - base
            c0, c1, c2, c3 = coef[p, a, j], coef[p, a, j + 1], coef[p, a, j + 2], coef[p, a, j + 3]
            for b in range(np.uint64(0), n):
                out[row, b] = (((0.0 + c0 * S[s0, b]) + c1 * S[s1, b]) + c2 * S[s2, b]) + c3 * S[s3, b]
            j += 4
        elif j1 - j0 >= 1:
            s0, c0 = src[p, a, j] - base, coef[p, a, j]
            for b in range(np.uint64(0), n):
                out[row, b] = 0.0 + c0 * S[s0, b]
            j += 1
        else:
            for b in range(np.uint64(0), n):
                out[row, b] = 0.0
    while j + 4 <= j1:
        s0, s1, s2, s3 = src[p, a, j] - base, src[p, a, j + 1] - base, src[p, a, j + 2] - base, src[p, a, j + 3] - base
        c0, c1, c2, c3 = coef[p, a, j], coef[p, a, j + 1], coef[p, a, j + 2], coef[p, a, j + 3]
        for b in range(np.uint64(0), n):
            out[row, b] = (((out[row, b] + c0 * S[s0, b]) + c1 * S[s1, b]) + c2 * S[s2, b]) + c3 * S[s3, b]
        j += 4
    if j + 2 <= j1:
        s0, s1, c0, c1 = src[p, a, j] - base, src[p, a, j + 1] - base, coef[p, a, j], coef[p, a, j + 1]
        for b in range(np.uint64(0), n):
            out[row, b] = (out[row, b] + c0 * S[s0, b]) + c1 * S[s1, b]
        j += 2
    if j < j1:
        s0, c0 = src[p, a, j] - base, coef[p, a, j]
        for b in range(np.uint64(0), n):
            out[row, b] = out[row, b] + c0 * S[s0, b]


@njit(cache=True)
def _sparse_rows(A_c, A_k, src, coef, count):
    """Per phase and row, the nonzero terms of (A_c on the core, A_k on the knots) in the order of the dense
    sum: source c < nc the core's column c, nc + t the knot t; count[p, a] = (core terms, all terms).
    Returns whether each knot is read."""
    m, rows, nc = A_c.shape
    nk = A_k.shape[2]
    used = np.zeros((m, nk), dtype=np.bool_)
    for p in range(m):
        for a in range(rows):
            cnt = 0
            for c in range(nc):
                if A_c[p, a, c] != 0.0:
                    src[p, a, cnt], coef[p, a, cnt] = c, A_c[p, a, c]
                    cnt += 1
            count[p, a, 0] = cnt
            for t in range(nk):
                if A_k[p, a, t] != 0.0:
                    src[p, a, cnt], coef[p, a, cnt] = nc + t, A_k[p, a, t]
                    used[p, t] = True
                    cnt += 1
            count[p, a, 1] = cnt
    return used


@njit(cache=True)
def register_pass(F_cc, F_k, F_knots, Q_cc, H_c, H_k, H_knots, shift, r, steps, y, x, P, head, phase, knots, white,
                  dF_cols, dF_coef, dH_cols, dH_coef, v_model, carry):
    """The Kalman filter on the knot register's periodic model (`road_register.PhaseSet`) through the rows
    y (rows, 2): before row j, steps[j] ≥ 0 steps of the model, then each finite y_ji as the scalar
    accelerometer measurement (variance r), its whitened innovation ν/√s written to white[j, i] (NaN where
    y_ji is not finite). x, P are the physical state: the core (CORE = 13), a ring of K = `knots` knot
    slots, logical knot i in slot CORE + (head + i) mod K, then any static states (constant, unmeasured:
    copies of earlier states, as a smoother by augmentation keeps them).

    A step at phase p: the core's rows Z = F_p P (F_p reads the core and at most four knots; each row the
    sum of its nonzero terms only), the core block F_p P F_pᵀ + Q_p, the core-knot block Z's knot columns;
    the knot block does not move. At the shift (phase m − 1) the head moves back one slot, which becomes
    g_0 = x01 (its row and column copied). An accelerometer row reads the core and two knots; a sample's
    channels are one pass over P −= Σ ph phᵀ / s. Within the pass P is held as the core rows (whole) and the
    knot block's upper triangle (the rest is their mirror, written at the end): the knot block's downdate
    takes half the flops and a step writes no column. The results are those of the whole-matrix update, bit
    for bit (each entry's terms in the same order). Returns (x, P, head, phase), x and P updated in place.

    With `carry` the delay's dependence on v (`PhaseSet.carries_speed`): a step's core rows and each
    accelerometer row have the v column c = (∂F/∂v) x̂ (dF_coef on the logical columns dF_cols; dH likewise),
    at the estimate before the step or the sample, so F' = F + c e_vᵀ in the covariance and the mean is
    F x̂ + c (v̂ − v_model) (the extended Kalman filter's linearisation about v_model)."""
    n = P.shape[0]
    nc = F_cc.shape[1]
    K = knots
    m = shift.size
    nk, nh = F_knots.shape[1], H_knots.shape[1]
    front = 11
    nu64 = np.uint64(n)
    f_src = np.zeros((m, nc, nc + nk), dtype=np.int64)
    f_coef = np.zeros((m, nc, nc + nk))
    f_count = np.zeros((m, nc, 2), dtype=np.int64)
    f_read = _sparse_rows(F_cc, F_k, f_src, f_coef, f_count)
    h_src = np.zeros((m, 2, nc + nh), dtype=np.int64)
    h_coef = np.zeros((m, 2, nc + nh))
    h_count = np.zeros((m, 2, 2), dtype=np.int64)
    _sparse_rows(H_c, H_k, h_src, h_coef, h_count)
    rows = np.empty((nc + max(nk, nh), n))  # the rows a step reads (the core's before it, then its knots'); a sample's knots
    Pcc = np.empty((nc, nc))
    xn = np.empty(nc)
    slots = np.empty(nk, dtype=np.int64)
    hslots = np.empty(nh, dtype=np.int64)
    ph = np.empty((2, n))
    g = np.empty((2, n))
    inv = np.empty(2)
    vi = 8  # v in the core
    cv = np.zeros(nc)  # a step's v column
    nd = dF_cols.shape[1]
    for j in range(y.shape[0]):
        for _ in range(steps[j]):
            p = phase
            for t in range(nk):
                slots[t] = nc + (head + F_knots[p, t]) % K
            for a in range(nc):
                for b in range(n):
                    rows[a, b] = P[a, b]
            for t in range(nk):
                if f_read[p, t]:
                    _knot_row(P, slots[t], nc, rows, nc + t)
            for a in range(nc):  # Z = F_p P into the core rows
                _chain(P, a, rows, f_src, f_coef, p, a, 0, f_count[p, a, 1], 0, True)
            if carry:  # the v column c = (∂F/∂v) x̂: Z += c P[v, :]
                for a in range(nc):
                    acc_c = 0.0
                    for t in range(nd):
                        col = dF_cols[p, t]
                        acc_c += dF_coef[p, a, t] * x[col if col < nc else nc + (head + col - nc) % K]
                    cv[a] = acc_c
                    if acc_c != 0.0:
                        for b in range(n):
                            P[a, b] += acc_c * rows[vi, b]
            for a in range(nc):  # the core block Z F_pᵀ + Q_p and the core's mean, on the nonzero terms
                for b in range(a, nc):
                    Pcc[a, b] = Q_cc[p, a, b]
            for b in range(nc):
                acc_x = 0.0
                for jt in range(f_count[p, b, 1]):
                    c, f = f_src[p, b, jt], f_coef[p, b, jt]
                    col = c if c < nc else slots[c - nc]
                    acc_x += f * x[col]
                    for a in range(b + 1):
                        Pcc[a, b] += P[a, col] * f
                xn[b] = acc_x
                if carry and cv[b] != 0.0:  # Z F'ᵀ's v term, the mean's first-order move
                    for a in range(b + 1):
                        Pcc[a, b] += P[a, vi] * cv[b]
                    xn[b] += cv[b] * (x[vi] - v_model)
            for a in range(nc):
                x[a] = xn[a]
                for b in range(a, nc):
                    P[a, b] = Pcc[a, b]
                    P[b, a] = Pcc[a, b]
            if shift[p]:
                head = (head - 1 + K) % K
                s = nc + head
                x[s] = x[front]
                for b in range(nc):
                    P[b, s] = P[b, front]
                for b in range(nc, s):
                    P[b, s] = P[front, b]
                P[s, s] = P[front, front]
                for b in range(s + 1, n):
                    P[s, b] = P[front, b]
            phase = (p + 1) % m
        p = phase  # the rows of the sample the state is at
        for t in range(nh):
            hslots[t] = nc + (head + H_knots[p, t]) % K
        used = 0
        for i in range(2):
            yi = y[j, i]
            white[j, i] = np.nan
            if not np.isfinite(yi):
                continue
            if used == 0:
                for t in range(nh):
                    _knot_row(P, hslots[t], nc, rows, nc + t)
            nu = yi
            for c in range(nc):
                nu -= H_c[p, i, c] * x[c]
            for t in range(nh):
                nu -= H_k[p, i, t] * x[hslots[t]]
            hv = 0.0  # the row's v entry (∂H_i/∂v) x̂
            if carry:
                for t in range(nd):
                    col = dH_cols[p, t]
                    hv += dH_coef[p, i, t] * x[col if col < nc else nc + (head + col - nc) % K]
                nu -= hv * (x[vi] - v_model)
            _chain(ph, used, P, h_src, h_coef, p, i, 0, h_count[p, i, 0], 0, True)  # P h_i (P symmetric)
            _chain(ph, used, rows, h_src, h_coef, p, i, h_count[p, i, 0], h_count[p, i, 1], 0, False)
            if hv != 0.0:  # P h_i's v term: the core row v is whole
                for a in range(n):
                    ph[used, a] += hv * P[vi, a]
            for u in range(used):  # the earlier channel's update: P h_i − g_u (ph_uᵀ h_i)
                proj = 0.0
                for c in range(nc):
                    proj += ph[u, c] * H_c[p, i, c]
                for t in range(nh):
                    proj += ph[u, hslots[t]] * H_k[p, i, t]
                if carry:
                    proj += ph[u, vi] * hv
                for a in range(n):
                    ph[used, a] -= g[u, a] * proj
            s_i = r
            for c in range(nc):
                s_i += H_c[p, i, c] * ph[used, c]
            for t in range(nh):
                s_i += H_k[p, i, t] * ph[used, hslots[t]]
            if carry:
                s_i += hv * ph[used, vi]
            inv[used] = 1.0 / s_i
            white[j, i] = nu * np.sqrt(inv[used])
            for a in range(n):
                g[used, a] = ph[used, a] * inv[used]
                x[a] += g[used, a] * nu
            used += 1
        # P −= Σ_u ph_u ph_uᵀ / s_u on the core rows and the knot rows from the diagonal ((ph_a ph_b) / s is
        # symmetric in a, b bit for bit)
        if used == 1:
            i0 = inv[0]
            for a in range(n):
                pa = ph[0, a]
                for b in range(np.uint64(a) if a >= nc else np.uint64(0), nu64):
                    P[a, b] -= (pa * ph[0, b]) * i0
        elif used == 2:
            i0, i1 = inv[0], inv[1]
            for a in range(n):
                pa, qa = ph[0, a], ph[1, a]
                for b in range(np.uint64(a) if a >= nc else np.uint64(0), nu64):
                    P[a, b] -= (pa * ph[0, b]) * i0 + (qa * ph[1, b]) * i1
    for a in range(nc, n):  # the mirror: the knot rows' core part and the knot block's lower triangle
        for b in range(a):
            P[a, b] = P[b, a]
    return x, P, head, phase


__all__ = ["combine_interval", "interval_pass", "register_pass", "sample_pass"]
