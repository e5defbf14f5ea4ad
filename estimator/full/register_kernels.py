"""Compiled (numba) kernel of `kinetic-full`'s filter on the knot register's periodic model
(`register_pass`, `estimator.full.register`, `delay = "register"`).

It takes named structures (`typing.NamedTuple`, which numba passes as typed tuples): the periodic model
(`RegisterTables`), the filter's state (`RegisterState`) and the accelerometer rows (`AccelerometerRows`).
The states are read by name (`estimator.full.indices`).

`register_pass` is made of parts (`_step`, `_sample`, …) that numba inlines into it (`inline="always"`): a call
between compiled functions costs a reference count for each array it passes, and the covariance's downdate
vectorises without overlap checks only where its work arrays' allocation is in sight. So the compiled pass is
still one function, and each part takes the arrays it reads, grouped (`_StepPass`, `_RowPass`).

Compiled on first use and cached on disk (`cache=True`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from ridelog.estimator.full.indices import CORE, ROAD_FRONT, V
from ridelog.estimator.full.register_tables import (
    AccelerometerRows,
    RegisterState,
    RegisterTables,
    Rows,
    RowTables,
    SpeedDerivative,
    StepTables,
)


class _Span(NamedTuple):
    """Row a's terms start ≤ j < stop at phase p of a block's nonzero terms (`_sparse_rows`, `_chain`)."""

    p: int
    a: int
    start: int
    stop: int


class _Terms(NamedTuple):
    """A block's nonzero terms per phase p and row a (`_sparse_rows`), in the order of the dense sum: term j's
    source src[p, a, j] (c < CORE the core's column c, CORE + t knot t of the phase's list) and coefficient
    coef[p, a, j]; count[p, a] = (the core's terms, all terms)."""

    src: np.ndarray  # int64
    coef: np.ndarray
    count: np.ndarray  # (m, rows, 2) int64


class _StepWork(NamedTuple):
    """A step's work arrays."""

    rows: np.ndarray  # (CORE + max(STEP_KNOTS, ROW_KNOTS), n): the core's rows before the step, then its knots'
    slots: np.ndarray  # (STEP_KNOTS,) int64 its knots' slots
    Pcc: np.ndarray  # (CORE, CORE) the new core block (upper triangle)
    xn: np.ndarray  # (CORE,) the new core mean
    cv: np.ndarray  # (CORE,) the v column


class _RowWork(NamedTuple):
    """An accelerometer row's work arrays."""

    rows: np.ndarray  # the steps' (`_StepWork.rows`): here the row's knots
    slots: np.ndarray  # (ROW_KNOTS,) int64 the row's knots' slots
    ph: np.ndarray  # (2, n) P h_i of each channel
    g: np.ndarray  # (2, n) their gains
    inv: np.ndarray  # (2,) 1 / s_i


class _StepPass(NamedTuple):
    """What a step reads and writes beside the state (`_step`; the kernels pass each part only the arrays it reads:
    an array passed costs a reference count)."""

    F_knots: np.ndarray  # `StepTables`'
    Q_cc: np.ndarray
    shift: np.ndarray
    read: np.ndarray  # (m, STEP_KNOTS) bool: the phase's step reads the knot
    terms: _Terms  # F's
    dF: SpeedDerivative
    work: _StepWork
    knots: int  # K, the ring's slots
    carry: bool  # the v column carried (`RegisterTables.carry`)
    speed: float  # v_model


class _RowPass(NamedTuple):
    """What an accelerometer row reads and writes beside the state (`_sample`)."""

    H: Rows  # `RowTables`'
    H_knots: np.ndarray
    terms: _Terms  # H's
    dH: SpeedDerivative
    work: _RowWork
    knots: int
    carry: bool
    speed: float


@njit(cache=True, inline="always")
def _knot_row(P, s, out, row):
    """out[row] ← the row of knot slot s, P held as in `register_pass` (the core rows whole, the knot block's
    upper triangle): the core part from the core rows' column s, the knot part from column s above the
    diagonal and from row s on it. (The loops count in uint64: an index known ≥ 0 needs no wraparound, so
    they vectorise.)"""
    n, su = np.uint64(P.shape[0]), np.uint64(s)
    for b in range(np.uint64(0), su):
        out[row, b] = P[b, s]
    for b in range(su, n):
        out[row, b] = P[s, b]


@njit(cache=True, inline="always")
def _chain(out, row, S, src, coef, span, first):
    """out[row] (+)= Σ_{start ≤ j < stop} coef[p, a, j] S[src[p, a, j]] (`_Span`), the terms added in turn as one
    pass each would (from 0 if `first`, else onto out[row]); four or two terms a pass over the row."""
    p, a, j, j1 = span.p, span.a, span.start, span.stop
    n = np.uint64(out.shape[1])
    if first:
        if j1 - j >= 4:
            s0, s1, s2, s3 = src[p, a, j], src[p, a, j + 1], src[p, a, j + 2], src[p, a, j + 3]
            c0, c1, c2, c3 = coef[p, a, j], coef[p, a, j + 1], coef[p, a, j + 2], coef[p, a, j + 3]
            for b in range(np.uint64(0), n):
                out[row, b] = (((0.0 + c0 * S[s0, b]) + c1 * S[s1, b]) + c2 * S[s2, b]) + c3 * S[s3, b]
            j += 4
        elif j1 - j >= 1:
            s0, c0 = src[p, a, j], coef[p, a, j]
            for b in range(np.uint64(0), n):
                out[row, b] = 0.0 + c0 * S[s0, b]
            j += 1
        else:
            for b in range(np.uint64(0), n):
                out[row, b] = 0.0
    while j + 4 <= j1:
        s0, s1, s2, s3 = src[p, a, j], src[p, a, j + 1], src[p, a, j + 2], src[p, a, j + 3]
        c0, c1, c2, c3 = coef[p, a, j], coef[p, a, j + 1], coef[p, a, j + 2], coef[p, a, j + 3]
        for b in range(np.uint64(0), n):
            out[row, b] = (((out[row, b] + c0 * S[s0, b]) + c1 * S[s1, b]) + c2 * S[s2, b]) + c3 * S[s3, b]
        j += 4
    if j + 2 <= j1:
        s0, s1, c0, c1 = src[p, a, j], src[p, a, j + 1], coef[p, a, j], coef[p, a, j + 1]
        for b in range(np.uint64(0), n):
            out[row, b] = (out[row, b] + c0 * S[s0, b]) + c1 * S[s1, b]
        j += 2
    if j < j1:
        s0, c0 = src[p, a, j], coef[p, a, j]
        for b in range(np.uint64(0), n):
            out[row, b] = out[row, b] + c0 * S[s0, b]


@njit(cache=True)
def _sparse_rows(A):
    """The `_Terms` of the block A (`Rows`: A_c on the core, A_k on the knots), and whether each phase reads each knot."""
    A_c, A_k = A.core, A.knots
    m, rows, nc = A_c.shape
    nk = A_k.shape[2]
    src = np.zeros((m, rows, nc + nk), dtype=np.int64)
    coef = np.zeros((m, rows, nc + nk))
    count = np.zeros((m, rows, 2), dtype=np.int64)
    read = np.zeros((m, nk), dtype=np.bool_)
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
                    read[p, t] = True
                    cnt += 1
            count[p, a, 1] = cnt
    return _Terms(src, coef, count), read


@njit(cache=True, inline="always")
def _passes(tables, n, knots):
    """(`_StepPass`, `_RowPass`) of the model `tables` (`RegisterTables`) on a state of size n, a ring of `knots`."""
    st, rt = tables.step, tables.rows
    nk, nh = st.F_knots.shape[1], rt.H_knots.shape[1]
    f, f_read = _sparse_rows(st.F)
    h, _ = _sparse_rows(rt.H)
    rows = np.empty((CORE + max(nk, nh), n))
    step_work = _StepWork(rows, np.empty(nk, dtype=np.int64), np.empty((CORE, CORE)), np.empty(CORE), np.zeros(CORE))
    row_work = _RowWork(rows, np.empty(nh, dtype=np.int64), np.empty((2, n)), np.empty((2, n)), np.empty(2))
    step = _StepPass(st.F_knots, st.Q_cc, st.shift, f_read, f, st.dF, step_work, knots, tables.carry, tables.speed)
    row = _RowPass(rt.H, rt.H_knots, h, rt.dH, row_work, knots, tables.carry, tables.speed)
    return step, row


@njit(cache=True, inline="always")
def _slot(col, head, K):
    """The physical column of the logical column col (the core's, or a knot of the ring from its head)."""
    return col if col < CORE else CORE + (head + col - CORE) % K


@njit(cache=True, inline="always")
def _step(x, P, sp, head, p):
    """One step of the model at phase p (`register_pass`, `_StepPass`): Z = F_p P into the core rows (with the v
    column, `_speed_column`), the core block and mean (`_core_block`), the shift. Returns the ring's head."""
    w, f, F_knots, read, K = sp.work, sp.terms, sp.F_knots, sp.read, sp.knots
    rows, slots, count = w.rows, w.slots, f.count
    n, nk = P.shape[0], F_knots.shape[1]
    for t in range(nk):
        slots[t] = CORE + (head + F_knots[p, t]) % K
    for a in range(CORE):
        for b in range(n):
            rows[a, b] = P[a, b]
    for t in range(nk):
        if read[p, t]:
            _knot_row(P, slots[t], rows, CORE + t)
    for a in range(CORE):  # Z = F_p P into the core rows
        _chain(P, a, rows, f.src, f.coef, _Span(p, a, 0, count[p, a, 1]), True)
    if sp.carry:
        _speed_column(x, P, sp.dF, w, head, p, K)
    _core_block(x, P, sp.Q_cc, f, w, p, sp.carry, sp.speed)
    if sp.shift[p]:
        head = (head - 1 + K) % K
        _shift(x, P, CORE + head)
    return head


@njit(cache=True, inline="always")
def _speed_column(x, P, dF, w, head, p, K):
    """The step's v column c = (∂F/∂v) x̂ (into w.cv, `_StepWork`): Z += c P[v, :]."""
    cols, coef, cv, rows = dF.cols, dF.coef, w.cv, w.rows
    n, nd = P.shape[0], cols.shape[1]
    for a in range(CORE):
        acc_c = 0.0
        for t in range(nd):
            acc_c += coef[p, a, t] * x[_slot(cols[p, t], head, K)]
        cv[a] = acc_c
        if acc_c != 0.0:
            for b in range(n):
                P[a, b] += acc_c * rows[V, b]


@njit(cache=True, inline="always")
def _core_block(x, P, Q_cc, f, w, p, carry, v_model):
    """The core block Z F_pᵀ + Q_p and the core's mean, on F's nonzero terms f (with the v column's terms)."""
    src, coef, count = f.src, f.coef, f.count
    Pcc, xn, slots, cv = w.Pcc, w.xn, w.slots, w.cv
    for a in range(CORE):
        for b in range(a, CORE):
            Pcc[a, b] = Q_cc[p, a, b]
    for b in range(CORE):
        acc_x = 0.0
        for jt in range(count[p, b, 1]):
            c, fc = src[p, b, jt], coef[p, b, jt]
            col = c if c < CORE else slots[c - CORE]
            acc_x += fc * x[col]
            for a in range(b + 1):
                Pcc[a, b] += P[a, col] * fc
        xn[b] = acc_x
        if carry and cv[b] != 0.0:  # Z F'ᵀ's v term, the mean's first-order move
            for a in range(b + 1):
                Pcc[a, b] += P[a, V] * cv[b]
            xn[b] += cv[b] * (x[V] - v_model)
    for a in range(CORE):
        x[a] = xn[a]
        for b in range(a, CORE):
            P[a, b] = Pcc[a, b]
            P[b, a] = Pcc[a, b]


@njit(cache=True, inline="always")
def _shift(x, P, s):
    """The shift: the head's new slot s becomes g_0 = x01 (its row and column copied, as P is held)."""
    n = P.shape[0]
    x[s] = x[ROAD_FRONT]
    for b in range(CORE):
        P[b, s] = P[b, ROAD_FRONT]
    for b in range(CORE, s):
        P[b, s] = P[ROAD_FRONT, b]
    P[s, s] = P[ROAD_FRONT, ROAD_FRONT]
    for b in range(s + 1, n):
        P[s, b] = P[ROAD_FRONT, b]


@njit(cache=True, inline="always")
def _sample(x, P, rp, y, white, r, head, p):
    """An accelerometer row y (2,) of variance r at phase p (`_RowPass`): each finite channel in turn as the scalar
    measurement, its whitened innovation ν/√s into white (2,) (NaN where there is none), then P's downdate."""
    w, H, H_knots, carry = rp.work, rp.H, rp.H_knots, rp.carry
    rows, slots, ph, g, inv = w.rows, w.slots, w.ph, w.g, w.inv
    n, nh = P.shape[0], H_knots.shape[1]
    for t in range(nh):
        slots[t] = CORE + (head + H_knots[p, t]) % rp.knots
    used = 0
    for i in range(2):
        yi = y[i]
        white[i] = np.nan
        if not np.isfinite(yi):
            continue
        if used == 0:
            for t in range(nh):
                _knot_row(P, slots[t], rows, CORE + t)
        nu = _innovation(x, H, slots, p, i, yi)
        hv = 0.0  # the row's v entry (∂H_i/∂v) x̂
        if carry:
            hv = _speed_entry(x, rp.dH, head, p, i, rp.knots)
            nu -= hv * (x[V] - rp.speed)
        _gain_row(P, rp.terms, w, p, i, used, hv)
        for u in range(used):  # the earlier channel's update: P h_i − g_u (ph_uᵀ h_i)
            proj = _row_dot(H, ph, slots, p, i, u, 0.0)
            if carry:
                proj += hv * ph[u, V]
            for a in range(n):
                ph[used, a] -= g[u, a] * proj
        s_i = _row_dot(H, ph, slots, p, i, used, r)
        if carry:
            s_i += hv * ph[used, V]
        inv[used] = 1.0 / s_i
        white[i] = nu * np.sqrt(inv[used])
        for a in range(n):
            g[used, a] = ph[used, a] * inv[used]
            x[a] += g[used, a] * nu
        used += 1
    _downdate(P, ph, inv, used)


@njit(cache=True, inline="always")
def _innovation(x, H, slots, p, i, yi):
    """yi − h_i x̂ on the row's core and knot parts (`Rows`; the knots at their slots)."""
    H_c, H_k = H.core, H.knots
    nu = yi
    for c in range(CORE):
        nu -= H_c[p, i, c] * x[c]
    for t in range(H_k.shape[2]):
        nu -= H_k[p, i, t] * x[slots[t]]
    return nu


@njit(cache=True, inline="always")
def _speed_entry(x, dH, head, p, i, K):
    """Row i's v entry (∂H_i/∂v) x̂ (`SpeedDerivative`, on logical columns)."""
    cols, coef = dH.cols, dH.coef
    hv = 0.0
    for t in range(cols.shape[1]):
        hv += coef[p, i, t] * x[_slot(cols[p, t], head, K)]
    return hv


@njit(cache=True, inline="always")
def _gain_row(P, h, w, p, i, used, hv):
    """w.ph[used] ← P h_i (P symmetric: the core's terms from the core rows, the knots' from their rows, `_Terms` h),
    with its v term hv P[v, :]."""
    ph, count = w.ph, h.count
    n = P.shape[0]
    _chain(ph, used, P, h.src, h.coef, _Span(p, i, 0, count[p, i, 0]), True)
    _chain(ph, used, w.rows, h.src, h.coef, _Span(p, i, count[p, i, 0], count[p, i, 1]), False)
    if hv != 0.0:  # the core row v is whole
        for a in range(n):
            ph[used, a] += hv * P[V, a]


@njit(cache=True, inline="always")
def _row_dot(H, ph, slots, p, i, u, start):
    """start + ph_uᵀ h_i on the row's core and knot columns (the v entry is the caller's)."""
    H_c, H_k = H.core, H.knots
    total = start
    for c in range(CORE):
        total += H_c[p, i, c] * ph[u, c]
    for t in range(H_k.shape[2]):
        total += H_k[p, i, t] * ph[u, slots[t]]
    return total


@njit(cache=True, inline="always")
def _downdate(P, ph, inv, used):
    """P −= Σ_u ph_u ph_uᵀ / s_u (u < used) on the core rows and the knot rows from the diagonal ((ph_a ph_b) / s
    is symmetric in a, b bit for bit)."""
    n = P.shape[0]
    nu64 = np.uint64(n)
    if used == 1:
        i0 = inv[0]
        for a in range(n):
            pa = ph[0, a]
            for b in range(np.uint64(a) if a >= CORE else np.uint64(0), nu64):
                P[a, b] -= (pa * ph[0, b]) * i0
    elif used == 2:
        i0, i1 = inv[0], inv[1]
        for a in range(n):
            pa, qa = ph[0, a], ph[1, a]
            for b in range(np.uint64(a) if a >= CORE else np.uint64(0), nu64):
                P[a, b] -= (pa * ph[0, b]) * i0 + (qa * ph[1, b]) * i1


@njit(cache=True)
def _mirror(P):
    """The knot rows' core part and the knot block's lower triangle from their mirror."""
    n = P.shape[0]
    for a in range(CORE, n):
        for b in range(a):
            P[a, b] = P[b, a]


@njit(cache=True)
def register_pass(tables, state, samples, knots):
    """The Kalman filter on the knot register's periodic model (`RegisterTables` of a `register.PhaseSet`)
    from the `RegisterState` through the `AccelerometerRows` y (rows, 2): before row j, steps[j] ≥ 0 steps of
    the model, then each finite y_ji as the scalar accelerometer measurement (variance r), its whitened
    innovation ν/√s written to white[j, i] (NaN where y_ji is not finite). x, P are the physical state: the
    core (CORE = 13), a ring of K = `knots` knot slots, logical knot i in slot CORE + (head + i) mod K, then
    any static states (constant, unmeasured: copies of earlier states, as a smoother by augmentation keeps them).

    A step at phase p (`_step`): the core's rows Z = F_p P (F_p reads the core and at most four knots; each
    row the sum of its nonzero terms only), the core block F_p P F_pᵀ + Q_p, the core-knot block Z's knot
    columns; the knot block does not move. At the shift (phase m − 1) the head moves back one slot, which
    becomes g_0 = x01 (its row and column copied). An accelerometer row reads the core and two knots; a
    sample's channels are one pass over P −= Σ ph phᵀ / s (`_sample`). Within the pass P is held as the core
    rows (whole) and the knot block's upper triangle (the rest is their mirror, written at the end): the knot
    block's downdate takes half the flops and a step writes no column. The results are those of the
    whole-matrix update, bit for bit (each entry's terms in the same order). Returns the `RegisterState` after
    the rows, its x and P the state's, updated in place.

    With `carry` the delay's dependence on v (`PhaseSet.carries_speed`): a step's core rows and each
    accelerometer row have the v column c = (∂F/∂v) x̂ (dF_coef on the logical columns dF_cols; dH likewise),
    at the estimate before the step or the sample, so F' = F + c e_vᵀ in the covariance and the mean is
    F x̂ + c (v̂ − v_model) (the extended Kalman filter's linearisation about v_model)."""
    x, P, head, phase = state.x, state.P, state.head, state.phase
    sp, rp = _passes(tables, P.shape[0], knots)
    m, y, white = sp.shift.size, samples.y, samples.white
    for j in range(y.shape[0]):
        for _ in range(samples.steps[j]):
            head = _step(x, P, sp, head, phase)
            phase = (phase + 1) % m
        _sample(x, P, rp, y[j], white[j], samples.variance, head, phase)  # the rows of the sample the state is at
    _mirror(P)
    return RegisterState(x, P, head, phase)


__all__ = ["AccelerometerRows", "RegisterState", "RegisterTables", "RowTables", "Rows", "SpeedDerivative", "StepTables", "register_pass"]
