"""The rear road of `kinetic-full` from a register of front-road samples (`delay = "register"`).

The recorder's rear road is the front road's samples delayed (eq 30, `recorder.roads.DelayLine`):
x02[k] = (1 − f) r[k − W] + f r[k − W − 1], r the front road's AR(1) samples of eq (33) every Δt
(ρ = e^(−a v Δt)). The filter keeps a register of knots of that sequence in its state:

    g_i = r[k0 − i m],  i = 0 … K − 1        k0 the last knot sample, m the knot spacing in samples

and reads the rear road at the delay D = L / (v Δt) samples by linear interpolation between the two
knots around it (or between the current sample x01 = r[k] and g_0 when D < k − k0), plus a bridge
residual b, the front road's deviation from that interpolation:

    x02[k] = Σ w_i(p) g_i + b,   p = k − k0 the sample phase,   b AR(1) with rate 3/m a sample

(m = 1: the knots are the samples themselves and x02 is the recorder's exactly, with b = 0.) The
bridge's stationary variance is that of a random walk of step variance q = σ²(1 − ρ²) between knots,
averaged over the phase, q (m² − 1)/(6 m), plus q δ with δ = D σ_v / v the delay's uncertainty in
samples from the speed's σ; both scaled by the settings.

The delay depends on v (eq 30): x02 moves with v as −(D/v) ∂x02/∂D. With `speed_jacobian` = J > 0 the
model carries that dependence once δ < J samples, statistically linearised over the delay's uncertainty:
the slope is the secant of the interpolation over D ± h, h = k δ (k = `secant_width`; within the
register's reach; at a small fraction of a sample the local slope, the extended Kalman filter's). The
step's and the accelerometer rows' v column is −(D/v) (∂F/∂D) x at the knots' estimates, the mean moved
by it times v̂ − v_model: the rear wheel's accelerometer, reading the front road L/v earlier, measures v.
What the secant leaves is the δ term: for the road a random walk of step variance q and the delay error
u ~ N(0, δ²), E[(x02(D + u) − x02(D) − s u)²] = q E[|u| − u²/(2h)] over |u| < h plus q E[u²/(2h)] beyond,
= q δ c(k) (`secant_residual`), taken as q c(k) δ² / max(δ, 1) (the road is linear within a sample).
Above J (the speed known to many samples' delay: a rough road's slope there says nothing of v) the δ
term q δ stands in, as without the option. A wide secant (k = 3) keeps the filter from locking on to a wrong delay when it opens with v̂
a few σ off (docs/kinetic-full.md, "The speed from the delay").

The knots do not move between shifts: at phase m − 1 the step makes the new sample a knot (g_0 ← x01)
and renames the others (g_i ← g_{i−1}). So a step is a map of the dense core (half-car, v, biases,
x01, b) whose half-car rows read at most four knots: the first-order hold of eq (17) on (x01, x02) at
both ends of the step, as the recorder steps the car (`vehicle.discretize.foh_discretize`). The
accelerometer rows (eq 17 plus the biases) read the core and two knots. `RegisterModel.phases` gives
those rows per phase (the periodic Φ_p, Q_p, H_p); `full_kernels.register_pass` runs the filter on
them with the knots in a ring buffer (a shift moves its head).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from ridelog.errors import ConfigError
from ridelog.estimator.core.plant import van_loan_noise
from ridelog.estimator.full.indices import (
    BIAS_FRONT,
    BIAS_REAR,
    BODY,
    BRIDGE,
    CORE,
    HALFCAR,
    ROAD_FRONT,
    VELOCITIES,
    WHEEL_ACCELERATIONS,
    V,
)
from ridelog.vehicle.discretize import foh_discretize
from ridelog.vehicle.halfcar import FULL_STATE, HalfCarModel
from ridelog.vehicle.parameters import VehicleParameters

if TYPE_CHECKING:  # the road prior's module imports the recorder's roads (scipy.signal): not for the settings' check
    from ridelog.estimator.road.prior import RoadPrior

#: The largest register the filter builds (its covariance is (CORE + K)² doubles; CORE = 13, `indices`: the dense
#: core, the half-car's eight states, v, two biases, x01, the bridge b).
MAX_KNOTS = 4096
#: Knots read by a step's half-car rows (two at each end of the step) and by an accelerometer row.
STEP_KNOTS, ROW_KNOTS = 4, 2
#: Columns a row's derivative in v reads (the interpolations at D + h and D − h, at both ends of a step).
SPEED_TERMS = 8
#: The smallest half-width of the secant in D [samples] (the rows are linear in the weights within a segment).
_DELAY_STEP = 1e-4


def knot_count(wheelbase: float, min_speed: float, dt: float, spacing: int) -> int:
    """K: enough knots for the delay L / (v Δt) at every v ≥ min_speed, at any phase, plus the pair
    the interpolation reads."""
    return int(math.ceil((wheelbase / (min_speed * dt) + spacing) / spacing)) + 2


@dataclass(frozen=True)
class RegisterLayout:
    """The state: the core (FULL_STATE, v, biases, x01, b) then the K knots (in the filter, a ring)."""

    knots: int

    halfcar = HALFCAR
    v = V
    bias = slice(BIAS_FRONT, BIAS_REAR + 1)
    road_front = ROAD_FRONT
    bridge = BRIDGE

    @property
    def size(self) -> int:
        return CORE + self.knots

    @cached_property
    def body(self) -> np.ndarray:
        """Indices of (x_c, ẋ_c, θ, θ̇, v)."""
        return np.array(BODY)

    @property
    def names(self) -> tuple[str, ...]:
        return (*FULL_STATE, "v", "bias_front", "bias_rear", "road_front", "road_rear_bridge",
                *(f"knot_{i}" for i in range(self.knots)))


def interpolation(delay: float, phase: int, spacing: int, knots: int) -> tuple[np.ndarray, np.ndarray]:
    """(columns, weights) of the rear road at `delay` samples behind the current sample, by linear
    interpolation on the points x01 (lag 0) and g_i (lag phase + i·spacing); columns in the state."""
    if delay <= phase:  # between the current sample and the last knot
        f = delay / phase if phase > 0 else 0.0
        return np.array([ROAD_FRONT, CORE]), np.array([1.0 - f, f])
    u = (delay - phase) / spacing
    i = min(int(math.floor(u)), knots - 2)
    f = u - i
    return np.array([CORE + i, CORE + i + 1]), np.array([1.0 - f, f])


@dataclass(frozen=True)
class PhaseSet:
    """The periodic model over one knot period at one speed (logical knot columns CORE + i).

    Per phase p (arrays stacked on the first axis): the core rows of the step, F_core x = the core at
    the next sample (F_cc on the core, F_k on the knots `F_knots`), Q_cc the core's noise, the
    accelerometer rows H (H_c on the core, H_k on the knots `H_knots`), `rear` the rear road's row
    (x02 = rear_c · core + rear_k · knots) and whether the step ends with a shift."""

    F_cc: np.ndarray  # (m, CORE, CORE)
    F_k: np.ndarray  # (m, CORE, STEP_KNOTS)
    F_knots: np.ndarray  # (m, STEP_KNOTS) int64 logical knot index (duplicates carry zero weight)
    Q_cc: np.ndarray  # (m, CORE, CORE)
    H_c: np.ndarray  # (m, 2, CORE)
    H_k: np.ndarray  # (m, 2, ROW_KNOTS)
    H_knots: np.ndarray  # (m, ROW_KNOTS) int64
    rear_c: np.ndarray  # (m, CORE)
    rear_k: np.ndarray  # (m, ROW_KNOTS)
    shift: np.ndarray  # (m,) bool: phase m − 1
    bridge_variance: float
    dF_cols: np.ndarray  # (m, SPEED_TERMS) int64 logical columns of the step's derivative in v (`carries_speed`; else zero)
    dF_coef: np.ndarray  # (m, CORE, SPEED_TERMS): ∂F_core/∂v on them
    dH_cols: np.ndarray  # (m, SPEED_TERMS) int64
    dH_coef: np.ndarray  # (m, 2, SPEED_TERMS): ∂H/∂v on them
    speed: float  # the v the phases are evaluated at (v_model)
    carries_speed: bool  # the derivatives in v carried (module docstring, `speed_jacobian`)

    @property
    def spacing(self) -> int:
        return self.shift.size

    def speed_columns(self, p: int, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The v columns at phase p and the logical state x: (∂(F_core x)/∂v (CORE,), ∂(H x)/∂v (2,)), the
        extended Kalman filter's Jacobian columns (zero unless `carries_speed`)."""
        return self.dF_coef[p] @ x[self.dF_cols[p]], self.dH_coef[p] @ x[self.dH_cols[p]]

    def dense(self, p: int, knots: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(Φ_p, Q_p, H_p) on the whole logical state (for tests and the numpy reference filter)."""
        n = CORE + knots
        Phi, Q, H = np.zeros((n, n)), np.zeros((n, n)), np.zeros((2, n))
        Phi[:CORE, :CORE] = self.F_cc[p]
        np.add.at(Phi, (slice(0, CORE), CORE + self.F_knots[p]), self.F_k[p])
        Q[:CORE, :CORE] = self.Q_cc[p]
        if self.shift[p]:  # g_0 ← x01 (after the step), g_i ← g_{i−1}
            Phi[CORE] = Phi[ROAD_FRONT]
            Phi[CORE + 1:, CORE:n - 1] = np.eye(knots - 1)
            Q[CORE, :] = Q[ROAD_FRONT, :]
            Q[:, CORE] = Q[:, ROAD_FRONT]
        else:
            Phi[CORE:, CORE:] = np.eye(knots)
        H[:, :CORE] = self.H_c[p]
        np.add.at(H, (slice(None), CORE + self.H_knots[p]), self.H_k[p])
        return Phi, Q, H


def secant_residual(k: float) -> float:
    """c(k): a random walk's mean-square deviation from its secant over ±k δ at a N(0, δ²) offset, per unit
    step variance and δ: √(2/π) (1 − e^(−k²/2)) + (1 − 2 A)/(2k), A = E[u²; |u| < k δ]/δ² (module docstring)."""
    tail = math.exp(-0.5 * k * k)
    inner = math.erf(k / math.sqrt(2.0)) - k * math.sqrt(2.0 / math.pi) * tail
    return math.sqrt(2.0 / math.pi) * (1.0 - tail) + (1.0 - 2.0 * inner) / (2.0 * k)


@dataclass(frozen=True)
class RegisterModel:
    """The whole model of `kinetic-full` with the rear road from the knot register (module docstring)."""

    vehicle: VehicleParameters
    road: RoadPrior
    noise: object  # full_model.NoiseSettings
    spacing: int  # m, samples between knots
    min_speed: float  # the register covers the delay at every v ≥ this [m/s]
    bridge_scale: float  # on the bridge's phase-averaged variance q (m² − 1)/(6 m)
    speed_scale: float  # on the delay uncertainty's q δ
    bridge_rate: float  # the bridge's decorrelation, per knot interval (ρ_b = e^(−rate/m))
    speed_jacobian: float = 0.0  # carry ∂x02/∂v once δ is below this many samples (0: never)
    secant_width: float = 3.0  # k: the secant's half-width h = k δ

    @cached_property
    def halfcar(self) -> HalfCarModel:
        return HalfCarModel(self.vehicle)

    def knots(self, dt: float) -> int:
        K = knot_count(self.vehicle.wheelbase, self.min_speed, dt, self.spacing)
        if K > MAX_KNOTS:
            raise ConfigError(f"kinetic_full: the register at register_min_speed {self.min_speed} m/s, "
                              f"{self.spacing} samples a knot and {dt:g} s a sample needs {K} knots (at most {MAX_KNOTS})")
        return K

    def layout(self, dt: float) -> RegisterLayout:
        return RegisterLayout(self.knots(dt))

    def delay_samples(self, v: float, dt: float) -> float:
        """D = L / (v Δt), limited to the register's reach."""
        K = self.knots(dt)
        return min(self.vehicle.wheelbase / (v * dt), float((K - 2) * self.spacing))

    def road_sample_law(self, v: float, dt: float) -> tuple[float, float]:
        """(ρ, q) of the front road's samples: r[k+1] = ρ r[k] + e, e ~ N(0, q) (eq 33)."""
        rho = math.exp(-self.road.a * v * dt)
        return rho, self.road.sigma**2 * (1.0 - rho**2)

    def delay_sigma(self, v: float, dt: float, speed_sigma: float) -> float:
        """δ = min(D σ_v / v, D): the delay's uncertainty in samples."""
        D = self.delay_samples(v, dt)
        return min(D * speed_sigma / v, D)

    def carries_speed(self, v: float, dt: float, speed_sigma: float) -> bool:
        """Whether the phases at (v, σ_v) carry ∂x02/∂v: δ below `speed_jacobian`."""
        return self.delay_sigma(v, dt, speed_sigma) < self.speed_jacobian

    def secant_half_width(self, v: float, dt: float, speed_sigma: float) -> float:
        """h of the statistical linearisation's secant over D ± h: k δ, within the register's reach and above zero."""
        D, reach = self.delay_samples(v, dt), float((self.knots(dt) - 2) * self.spacing)
        return max(_DELAY_STEP, min(self.secant_width * self.delay_sigma(v, dt, speed_sigma), D - _DELAY_STEP, reach - D))

    def bridge_variance(self, v: float, dt: float, speed_sigma: float) -> float:
        """Var b = q [bridge_scale (m² − 1)/(6 m) + speed_scale δ] without `speed_jacobian`; with it the δ part
        is what the secant leaves, speed_scale c(k) δ² / max(δ, 1) (`secant_residual`), where the phases carry it."""
        _, q = self.road_sample_law(v, dt)
        m, delta = self.spacing, self.delay_sigma(v, dt, speed_sigma)
        if self.carries_speed(v, dt, speed_sigma):
            delta = secant_residual(self.secant_width) * delta**2 / max(delta, 1.0)
        return q * (self.bridge_scale * (m * m - 1) / (6.0 * m) + self.speed_scale * delta)

    def halfcar_step(self, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(Φ8, Γ0, Γ1, Q8): eq (17)'s FOH step over dt and its process noise, which depend on neither v
        nor σ_v (kept per dt: a filter rebuilds its phases as v̂ and σ_v move)."""
        steps = self.__dict__.setdefault("_halfcar_steps", {})
        hit = steps.get(dt)
        if hit is None:
            A8, B8 = self.halfcar.full_state_space
            q8 = np.zeros(8)
            q8[list(VELOCITIES)] = self.noise.halfcar  # on ẍ1, ẍ2, ẍ_c, θ̈
            Q8 = van_loan_noise(A8, np.diag(q8), dt)
            hit = steps[dt] = (*foh_discretize(A8, B8, dt), Q8)
        return hit

    def phases(self, v: float, dt: float, speed_sigma: float) -> PhaseSet:
        """The periodic model at speed v (module docstring): eq (17) stepped with the first-order hold on
        (x01, x02), x02 from eq (30) on the knots, x01 by eq (33) on the samples; with `carries_speed` the
        rows' derivatives in v through the delay."""
        rows = self._phase_rows(v, dt, speed_sigma)
        m = rows.spacing
        out: dict[str, list[np.ndarray]] = {k: [] for k in _PHASE_ARRAYS}
        for p in range(m):
            for name, array in rows.phase(p).items():
                out[name].append(array)
        arrays = {k: np.ascontiguousarray(np.array(a)) for k, a in out.items()}
        return PhaseSet(**arrays, shift=np.arange(m) == m - 1, bridge_variance=rows.bridge_variance, speed=float(v),
                        carries_speed=rows.carry)

    def _phase_rows(self, v: float, dt: float, speed_sigma: float) -> _PhaseRows:
        """What the phases at (v, Δt, σ_v) are made of (`phases`)."""
        m = self.spacing
        rho, q = self.road_sample_law(v, dt)
        var_b = self.bridge_variance(v, dt, speed_sigma)
        rho_b = math.exp(-self.bridge_rate / m)
        return _PhaseRows(spacing=m, knots=self.knots(dt), delay=self.delay_samples(v, dt),
                          half_width=self.secant_half_width(v, dt, speed_sigma), speed=v,
                          carry=self.carries_speed(v, dt, speed_sigma), rho=rho, q=q, rho_b=rho_b,
                          q_b=var_b * (1.0 - rho_b**2), bridge_variance=var_b, halfcar=self.halfcar.full_state_space,
                          step=self.halfcar_step(dt), process=(self.noise.speed * dt, self.noise.bias * dt))

    def register_covariance(self, v: float, dt: float, speed_sigma: float) -> np.ndarray:
        """The stationary law of the core's roads and the knots at phase 0 (lags 0, m, 2m, …):
        σ² ρ^|lag_i − lag_j| (the recorder's road), the bridge at its variance; the rest zero."""
        K = self.knots(dt)
        rho, _ = self.road_sample_law(v, dt)
        P = np.zeros((CORE + K, CORE + K))
        idx = np.r_[ROAD_FRONT, CORE + np.arange(K)]
        lags = np.r_[0, np.arange(K) * self.spacing].astype(float)
        P[np.ix_(idx, idx)] = self.road.sigma**2 * rho ** np.abs(lags[:, None] - lags[None, :])
        P[BRIDGE, BRIDGE] = self.bridge_variance(v, dt, speed_sigma)
        return P


#: PhaseSet's per-phase arrays, in the order `_PhaseRows.phase` gives them.
_PHASE_ARRAYS = ("F_cc", "F_k", "F_knots", "Q_cc", "H_c", "H_k", "H_knots", "rear_c", "rear_k", "dF_cols", "dF_coef", "dH_cols",
                 "dH_coef")


@dataclass(frozen=True)
class _PhaseRows:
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
        """Phase p's arrays of the PhaseSet (`_PHASE_ARRAYS`)."""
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


__all__ = ["CORE", "MAX_KNOTS", "SPEED_TERMS", "PhaseSet", "RegisterLayout", "RegisterModel", "interpolation", "knot_count"]
