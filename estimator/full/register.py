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
those rows per phase (the periodic Φ_p, Q_p, H_p); `register_kernels.register_pass` runs the filter on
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
    BRIDGE,
    CORE,
    ROAD_FRONT,
    VELOCITIES,
)
from ridelog.estimator.full.phase_rows import PHASE_ARRAYS, PhaseRows
from ridelog.estimator.full.register_layout import MAX_KNOTS, SPEED_TERMS, RegisterLayout, interpolation, knot_count
from ridelog.vehicle.discretize import foh_discretize
from ridelog.vehicle.halfcar import HalfCarModel
from ridelog.vehicle.parameters import VehicleParameters

if TYPE_CHECKING:  # the road prior's module imports the recorder's roads (scipy.signal): not for the settings' check
    from ridelog.estimator.road.prior import RoadPrior

#: The smallest half-width of the secant in D [samples] (the rows are linear in the weights within a segment).
_DELAY_STEP = 1e-4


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
        out: dict[str, list[np.ndarray]] = {k: [] for k in PHASE_ARRAYS}
        for p in range(m):
            for name, array in rows.phase(p).items():
                out[name].append(array)
        arrays = {k: np.ascontiguousarray(np.array(a)) for k, a in out.items()}
        return PhaseSet(**arrays, shift=np.arange(m) == m - 1, bridge_variance=rows.bridge_variance, speed=float(v),
                        carries_speed=rows.carry)

    def _phase_rows(self, v: float, dt: float, speed_sigma: float) -> PhaseRows:
        """What the phases at (v, Δt, σ_v) are made of (`phases`)."""
        m = self.spacing
        rho, q = self.road_sample_law(v, dt)
        var_b = self.bridge_variance(v, dt, speed_sigma)
        rho_b = math.exp(-self.bridge_rate / m)
        return PhaseRows(spacing=m, knots=self.knots(dt), delay=self.delay_samples(v, dt),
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


__all__ = ["CORE", "MAX_KNOTS", "SPEED_TERMS", "PhaseSet", "RegisterLayout", "RegisterModel", "interpolation", "knot_count"]
