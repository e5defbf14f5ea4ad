"""The rows of the knot register's periodic model at one (v, Δt, σ_v), phase by phase (`RegisterModel.phases`,
`estimator.full.register`): the half-car's step on the knots it reads, the rear road's interpolation rows, the
process noise and the rows' derivatives in v."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ridelog.estimator.full.indices import (
    BIAS_FRONT,
    BIAS_REAR,
    BRIDGE,
    CORE,
    HALFCAR,
    ROAD_FRONT,
    WHEEL_ACCELERATIONS,
    V,
)
from ridelog.estimator.full.register_layout import ROW_KNOTS, SPEED_TERMS, STEP_KNOTS, interpolation

#: PhaseSet's per-phase arrays, in the order `PhaseRows.phase` gives them.
PHASE_ARRAYS = ("F_cc", "F_k", "F_knots", "Q_cc", "H_c", "H_k", "H_knots", "rear_c", "rear_k", "dF_cols", "dF_coef", "dH_cols",
                 "dH_coef")


@dataclass(frozen=True)
class PhaseRows:
    """The rows of the periodic model at one (v, Δt, σ_v), phase by phase (`RegisterModel.phases`)."""

    spacing: int  # m
    knots: int  # K
    delay: float  # D [samples]
    half_width: float  # h of the secant over D ± h
    speed: float  # v
    carry: bool  # the rows' derivatives in v carried
    rho: float  # the front road's samples: r[k+1] = ρ r[k] + e, e ~ N(0, q)
    q: float
    rho_b: float  # the bridge's: b[k+1] = ρ_b b[k] + e_b, e_b ~ N(0, q_b)
    q_b: float
    bridge_variance: float
    halfcar: tuple[np.ndarray, np.ndarray]  # (A8, B8) of eq (17)
    step: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]  # (Φ8, Γ0, Γ1, Q8), `RegisterModel.halfcar_step`
    process: tuple[float, float]  # the noise variances of v and of each bias over the step

    def phase(self, p: int) -> dict[str, np.ndarray]:
        """Phase p's arrays of the PhaseSet (`PHASE_ARRAYS`)."""
        K, shift = self.knots, p == self.spacing - 1
        F, H, now, cols, cols_n, load = self.rows(p, self.delay)
        knots, F_k = _step_knots(F, cols, cols_n - (1 if shift else 0), K)
        h_knots, rear_k = _knot_part(now, K)
        out = {"F_cc": F[:, :CORE], "F_k": F_k, "F_knots": knots, "Q_cc": self.noise(load), "H_c": H[:, :CORE],
               "H_k": H[:, CORE + h_knots] * (rear_k != 0.0),  # the padding reads nothing
               "H_knots": h_knots, "rear_c": now[:CORE], "rear_k": rear_k}
        for name, d in zip(("dF", "dH"), self.speed_derivatives(p)):
            out[f"{name}_cols"], out[f"{name}_coef"] = _sparse_columns(d)
        return out

    def rows(self, p: int, delay: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The step's core rows F (CORE, CORE + K) and the accelerometer rows H (2, CORE + K) at phase p with
        the rear road at `delay` samples, x02[k]'s row, the interpolation columns now and next, and the road
        innovation's loading on x02[k+1]."""
        m, K = self.spacing, self.knots
        shift = p == m - 1
        cols, w = interpolation(delay, p, m, K)
        now = _row(cols, w, K)  # x02[k] on the state at k (logical)
        now[BRIDGE] += 1.0
        cols_n, w_n = interpolation(delay, 0 if shift else p + 1, m, K)
        nxt, load = self.next_rear(cols_n, w_n, shift)
        front, front_n = np.zeros(CORE + K), np.zeros(CORE + K)
        front[ROAD_FRONT] = 1.0
        front_n[ROAD_FRONT] = self.rho
        A8, B8 = self.halfcar
        Phi8, G0, G1, _ = self.step
        F = np.zeros((CORE, CORE + K))
        F[HALFCAR, HALFCAR] = Phi8
        F[HALFCAR] += G0 @ np.vstack((front, now)) + G1 @ np.vstack((front_n, nxt))
        F[V, V] = F[BIAS_FRONT, BIAS_FRONT] = F[BIAS_REAR, BIAS_REAR] = 1.0
        F[ROAD_FRONT, ROAD_FRONT] = self.rho
        F[BRIDGE, BRIDGE] = self.rho_b
        H = np.zeros((2, CORE + K))
        H[:, HALFCAR] = A8[list(WHEEL_ACCELERATIONS)]
        H += B8[list(WHEEL_ACCELERATIONS)] @ np.vstack((front, now))
        H[0, BIAS_FRONT] += 1.0
        H[1, BIAS_REAR] += 1.0
        return F, H, now, cols, cols_n, load

    def next_rear(self, cols_n: np.ndarray, w_n: np.ndarray, shift: bool) -> tuple[np.ndarray, np.ndarray]:
        """x02[k+1]'s row on the state at k (the interpolation cols_n, w_n at the next sample) and its
        innovation loadings (e, e_b)."""
        nxt = np.zeros(CORE + self.knots)
        load = np.array([0.0, 1.0])
        for c, wc in zip(cols_n.tolist(), w_n.tolist()):
            if c == ROAD_FRONT or (shift and c == CORE):  # x01' = g_0' = ρ x01 + e
                nxt[ROAD_FRONT] += wc * self.rho
                load[0] += wc
            elif shift:  # g_i' = g_{i−1}
                nxt[c - 1] += wc
            else:
                nxt[c] += wc
        nxt[BRIDGE] += self.rho_b
        return nxt, load

    def noise(self, load: np.ndarray) -> np.ndarray:
        """The core's process noise Q over the step, the road innovations loaded on x02[k+1] by `load`."""
        _, _, G1, Q8 = self.step
        G = np.zeros((CORE, 2))  # the loadings of (e, e_b)
        G[HALFCAR] = G1 @ np.array([[1.0, 0.0], load])
        G[ROAD_FRONT, 0] = 1.0
        G[BRIDGE, 1] = 1.0
        Q = (G * np.array([self.q, self.q_b])) @ G.T
        Q[HALFCAR, HALFCAR] += Q8
        speed, bias = self.process
        Q[V, V] += speed
        Q[BIAS_FRONT, BIAS_FRONT] += bias
        Q[BIAS_REAR, BIAS_REAR] += bias
        return 0.5 * (Q + Q.T)

    def speed_derivatives(self, p: int) -> tuple[np.ndarray, np.ndarray]:
        """(∂F/∂v, ∂H/∂v) at phase p: −(D/v) ∂/∂D, ∂/∂D the secant over D ± h (the rows are linear in the
        interpolation's weights); zero unless `carry`."""
        K = self.knots
        if not self.carry:
            return np.zeros((CORE, CORE + K)), np.zeros((2, CORE + K))
        D, h = self.delay, self.half_width
        up, down = self.rows(p, D + h), self.rows(p, D - h)
        scale = -D / self.speed / (2.0 * h)
        return (up[0] - down[0]) * scale, (up[1] - down[1]) * scale


def _step_knots(F: np.ndarray, cols: np.ndarray, cols_next: np.ndarray, K: int) -> tuple[np.ndarray, np.ndarray]:
    """(F_knots, F_k): the logical knots a step's rows F read (those of the interpolations now and next, the
    latter's renamed by the shift), padded to STEP_KNOTS with a repeat, and F's columns on them (the repeats zero)."""
    knots = np.unique(np.r_[cols, cols_next])
    knots = knots[(knots >= CORE) & (knots < CORE + K)] - CORE
    knots = np.r_[knots, np.full(STEP_KNOTS - knots.size, knots[0] if knots.size else 0)].astype(np.int64)
    F_k = np.zeros((CORE, STEP_KNOTS))
    seen = set()
    for j, i in enumerate(knots.tolist()):
        if i not in seen:
            F_k[:, j] = F[:, CORE + i]
            seen.add(i)
    if np.abs(np.delete(F[:, CORE:], knots, axis=1)).max(initial=0.0) > 0.0:  # pragma: no cover - by construction
        raise AssertionError("a step reads a knot outside its list")
    return knots, F_k


def _sparse_columns(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(columns (SPEED_TERMS,), coefficients (rows, SPEED_TERMS)) of a derivative's nonzero columns, padded with
    column 0 at zero weight."""
    nz = np.flatnonzero(np.abs(d).sum(axis=0))
    if nz.size > SPEED_TERMS:  # pragma: no cover - two interpolations of two or three points each
        raise AssertionError(f"a delay derivative reads {nz.size} columns")
    cols = np.zeros(SPEED_TERMS, dtype=np.int64)
    coef = np.zeros((d.shape[0], SPEED_TERMS))
    cols[: nz.size], coef[:, : nz.size] = nz, d[:, nz]
    return cols, coef


def _row(cols: np.ndarray, w: np.ndarray, K: int) -> np.ndarray:
    row = np.zeros(CORE + K)
    np.add.at(row, cols, w)
    return row


def _knot_part(row: np.ndarray, K: int) -> tuple[np.ndarray, np.ndarray]:
    """(knot indices, weights) of a row's knot part, padded to ROW_KNOTS with zero weights."""
    nz = np.flatnonzero(row[CORE:])
    idx = np.r_[nz, np.full(ROW_KNOTS - nz.size, nz[0] if nz.size else 0)].astype(np.int64)
    w = np.zeros(ROW_KNOTS)
    w[:nz.size] = row[CORE + nz]
    return idx, w


__all__ = ["PHASE_ARRAYS", "PhaseRows"]
