"""The whole model of the `kinetic-full` filter: the half-car's eight states, v, the accelerometer
biases and the road under each wheel, as one continuous-time linear system at a given speed.

    s = (x1, ẋ1, x2, ẋ2, x_c, ẋ_c, θ, θ̇)       ṡ = A8 s + B8 x0 + w_s       eq (17) (HalfCarModel)
    v̇ = w_v,  ḃ = w_b                           constant speed (20), constant biases
    ẋ01 = −a v x01 + n                          the Markov road (33), or an ISO 8608 class
    x02 = x01(t − L / v)                        eq (30): a Padé approximant z plus a residual r
        ≈ Ĉ z + D̂ x01 + r,  ż = (v / L)(Â z + B̂ x01),  ṙ = −β v r + n_r      (`rational_delay`)

(with delay "none" the rear road is its own Markov process instead). Every v-dependence is linear, so
A(v) = A0 + v A1 and Q_c(v) = Q0 + v Q1, and ∂(A(v) x)/∂v = A1 x.

Measurements: the accelerometers, y = (ẍ1, ẍ2) + b + noise, the ẍ1 and ẍ2 rows of eq (17) on the
state and the road (the recorder's accelerometers: true vertical wheel acceleration, constant bias,
white noise of density N, so one sample has variance N² / Δt, docs/sensors.md); the camera of eq (28)
on the body block (x_c, ẋ_c, θ, θ̇, v), a selection of the state.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.linalg import expm, solve_continuous_lyapunov, solve_discrete_lyapunov

from ridelog.estimator.core.plant import van_loan_noise
from ridelog.estimator.full.indices import BIAS_FRONT, BIAS_REAR, BODY, HALFCAR, ROAD_FRONT, VELOCITIES, WHEEL, WHEEL_ACCELERATIONS, V
from ridelog.estimator.road.delay import PadeDelay
from ridelog.estimator.road.prior import RoadPrior
from ridelog.vehicle.discretize import foh_discretize
from ridelog.vehicle.halfcar import FULL_STATE, HalfCarModel
from ridelog.vehicle.parameters import VehicleParameters

#: The body block reported like every estimator's state, eq (20), by name in the full state.
BODY_NAMES = ("x_c", "x_c_dot", "theta", "theta_dot", "v")


@dataclass(frozen=True)
class StateLayout:
    """Where each block of the state lives. `delay_order` 0: the rear road is its own Markov state."""

    delay_order: int
    #: a low-pass s of the residual in the state (the rear road takes r − s: a high-passed residual)
    residual_lowpass: bool = False

    halfcar = HALFCAR  # FULL_STATE order
    v = V
    bias = slice(BIAS_FRONT, BIAS_REAR + 1)  # front, rear
    road_front = ROAD_FRONT

    @property
    def delay(self) -> slice:
        """The Padé states z (empty without a delay model), after the front road."""
        return slice(ROAD_FRONT + 1, ROAD_FRONT + 1 + self.delay_order)

    @property
    def road_rear(self) -> int:
        """The rear road's own state: the residual r with a delay model, x02 itself without."""
        return ROAD_FRONT + 1 + self.delay_order

    @property
    def residual_low(self) -> int:
        """The residual's low-pass s (with `residual_lowpass`), the last state."""
        return self.road_rear + 1

    @property
    def size(self) -> int:
        return self.road_rear + 1 + int(self.residual_lowpass)

    @cached_property
    def body(self) -> np.ndarray:
        """Indices of (x_c, ẋ_c, θ, θ̇, v)."""
        return np.array(BODY)

    @property
    def names(self) -> tuple[str, ...]:
        return (*FULL_STATE, "v", "bias_front", "bias_rear", "road_front",
                *(f"delay_{i}" for i in range(self.delay_order)),
                "road_rear_residual" if self.delay_order else "road_rear",
                *(("road_rear_residual_lowpass",) if self.residual_lowpass else ()))

    def selection(self, indices: np.ndarray) -> np.ndarray:
        """The matrix picking the given indices out of the state."""
        S = np.zeros((len(indices), self.size))
        S[np.arange(len(indices)), indices] = 1.0
        return S


@dataclass(frozen=True)
class NoiseSettings:
    """White-noise densities of the filter's model (the paper's plant noise w of eq 21 and more)."""

    accel_density: float  # N of the accelerometers [m/s²/√Hz]
    halfcar: tuple[float, float, float, float]  # on ẍ1, ẍ2, ẍ_c, θ̈ [(m/s²)²/Hz, (rad/s²)²/Hz]
    speed: float  # on v̇ [(m/s²)²/Hz]
    bias: float  # bias random walk [(m/s²)²/s]


@dataclass(frozen=True)
class FullModel:
    """The whole system at speed v: continuous (A, Q_c), measurement rows, exact discretisation."""

    vehicle: VehicleParameters
    road: RoadPrior
    noise: NoiseSettings
    delay: PadeDelay | None  # None: independent rear road
    #: the road between the samples: "linear" (the recorder's: its AR(1) samples joined by straight
    #: lines, a first-order hold) or "diffusion" (the continuous Ornstein-Uhlenbeck road of eq 33)
    road_hold: str = "linear"

    @cached_property
    def layout(self) -> StateLayout:
        if self.delay is None:
            return StateLayout(0)
        return StateLayout(self.delay.order, self.delay.residual_highpass > 0.0)

    @cached_property
    def halfcar(self) -> HalfCarModel:
        return HalfCarModel(self.vehicle)

    # -- the road under each wheel as a linear map of the state --------------------------------
    @cached_property
    def road_rows(self) -> np.ndarray:
        """T (2 × n) with x0 = (x01, x02) = T x."""
        lay = self.layout
        T = np.zeros((2, lay.size))
        T[0, lay.road_front] = 1.0
        T[1, lay.road_rear] = 1.0
        if self.delay is not None:
            _, _, C, D = self.delay.unit_realisation
            T[1, lay.delay] = C
            T[1, lay.road_front] = D
            if lay.residual_lowpass:
                T[1, lay.residual_low] = -1.0
        return T

    # -- A(v) = A0 + v A1 ------------------------------------------------------------------------
    @cached_property
    def _affine(self) -> tuple[np.ndarray, np.ndarray]:
        lay, n = self.layout, self.layout.size
        A0, A1 = np.zeros((n, n)), np.zeros((n, n))
        A8, B8 = self.halfcar.full_state_space
        A0[lay.halfcar, lay.halfcar] = A8
        A0[lay.halfcar, :] += B8 @ self.road_rows
        A1[lay.road_front, lay.road_front] = -self.road.a
        if self.delay is not None:
            A_hat, B_hat, _, _ = self.delay.unit_realisation
            L = self.vehicle.wheelbase
            A1[lay.delay, lay.delay] = A_hat / L
            A1[lay.delay, lay.road_front] = B_hat / L
            A1[lay.road_rear, lay.road_rear] = -self.delay.residual_band / L  # β = residual_rate ω_N, ω_N = band_edge v / L
            if lay.residual_lowpass:  # ṡ = γ (r − s), γ = residual_highpass β
                gamma = self.delay.residual_highpass * self.delay.residual_band / L
                A1[lay.residual_low, lay.road_rear] = gamma
                A1[lay.residual_low, lay.residual_low] = -gamma
        else:
            A1[lay.road_rear, lay.road_rear] = -self.road.a
        return A0, A1

    def A(self, v: float) -> np.ndarray:
        A0, A1 = self._affine
        return A0 + v * A1

    def velocity_jacobian(self, x: np.ndarray) -> np.ndarray:
        """∂(A(v) x)/∂v = A1 x: the dynamics' derivative with respect to the speed."""
        return self._affine[1] @ x

    def Qc(self, v: float) -> np.ndarray:
        """Spectral density of the white process noise at speed v."""
        lay = self.layout
        q = np.zeros(lay.size)
        q[list(VELOCITIES)] = self.noise.halfcar
        q[lay.v] = self.noise.speed
        q[lay.bias] = self.noise.bias
        road = self.road.noise_density(v)
        q[lay.road_front] = road
        q[lay.road_rear] = road * (self.delay.residual_factor if self.delay is not None else 1.0)
        return np.diag(q)

    # -- measurements ----------------------------------------------------------------------------
    @cached_property
    def accelerometer_rows(self) -> np.ndarray:
        """H (2 × n): (ẍ1, ẍ2) of eq (17) from the state and the road, plus the biases."""
        rows = self.A(0.0)[list(WHEEL_ACCELERATIONS), :].copy()  # the ẍ1, ẍ2 rows do not depend on v
        rows[0, BIAS_FRONT] += 1.0
        rows[1, BIAS_REAR] += 1.0
        return rows

    def accelerometer_variance(self, dt: float) -> float:
        """Variance of one accelerometer sample taken every dt: N² / dt (docs/sensors.md)."""
        return self.noise.accel_density**2 / dt

    # -- the paper's wheel states (/wheel/state, Section 4.1) --------------------------------------
    @cached_property
    def wheel_state_rows(self) -> np.ndarray:
        """H_w (4 × n) with (x1, ẋ1, x2, ẋ2) = H_w x: the wheel motion x_w of eq (22), a selection of the state."""
        return self.layout.selection(np.array(WHEEL))

    @cached_property
    def body_selection(self) -> np.ndarray:
        """S (5 × n) with (x_c, ẋ_c, θ, θ̇, v) = S x: what the camera of eq (28) sees."""
        return self.layout.selection(self.layout.body)

    # -- discretisation and stationary law ---------------------------------------------------------
    @property
    def road_states(self) -> np.ndarray:
        """The road's own states w = (x01, r): sampled processes under the "linear" hold."""
        return np.array([self.layout.road_front, self.layout.road_rear])

    def road_sample_law(self, v: float) -> tuple[np.ndarray, np.ndarray]:
        """(rate [1/s], stationary variance) of the two road states' Ornstein-Uhlenbeck laws at speed v."""
        w = self.road_states
        rate = -np.diag(self.A(v))[w]
        return rate, np.diag(self.Qc(v))[w] / (2.0 * rate)

    def discretize(self, v: float, dt: float, halfcar_noise: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """(Φ, Q_d) over dt at speed v.

        "diffusion": e^(A dt) and the exact (Van Loan) noise integral of the continuous model.
        "linear": the recorder's road. The road states w = (x01, r) are AR(1) sequences on the
        samples (ρ = e^(−rate dt), the same stationary law) and the rest ξ (half-car, Padé states, v,
        biases) is driven by w joined linearly between the samples (first-order hold, as
        `recorder.simulation` steps the car): ξ[k+1] = Φ_ξ ξ[k] + Γ0 w[k] + Γ1 w[k+1]. The road's
        innovation e enters w[k+1] and, through Γ1, ξ[k+1]: Q_d = G diag(q_e) Gᵀ, G = (Γ1; I), plus
        the Van Loan integral of the half-car's own process noise on ξ.
        """
        A, Qc = self.A(v), self.Qc(v)
        if not halfcar_noise:
            Qc = Qc.copy()
            Qc[list(VELOCITIES), list(VELOCITIES)] = 0.0
        if self.road_hold == "diffusion":
            return expm(A * dt), van_loan_noise(A, Qc, dt)
        n = self.layout.size
        w = self.road_states
        xi = np.setdiff1d(np.arange(n), w)
        Phi_xi, G0, G1 = foh_discretize(A[np.ix_(xi, xi)], A[np.ix_(xi, w)], dt)
        rate, var = self.road_sample_law(v)
        rho = np.exp(-rate * dt)
        q_e = var * (1.0 - rho**2)
        Phi = np.zeros((n, n))
        Phi[np.ix_(xi, xi)] = Phi_xi
        Phi[np.ix_(xi, w)] = G0 + G1 * rho
        Phi[w, w] = rho
        G = np.zeros((n, 2))
        G[xi] = G1
        G[w, [0, 1]] = 1.0
        Qd = (G * q_e) @ G.T
        Qd[np.ix_(xi, xi)] += van_loan_noise(A[np.ix_(xi, xi)], Qc[np.ix_(xi, xi)], dt)
        return Phi, 0.5 * (Qd + Qd.T)

    def stationary_covariance(self, v: float, dt: float = 1e-3) -> np.ndarray:
        """The stationary covariance of the half-car and the road driven by the road alone (the
        discrete model over dt: P = Φ P Φᵀ + Q_d; the continuous A P + P Aᵀ + Q_c = 0 for the
        "diffusion" road); v and biases are not stationary and get zero rows."""
        lay = self.layout
        keep = np.r_[np.arange(HALFCAR.stop), np.arange(lay.road_front, lay.size)]
        if self.road_hold == "diffusion":
            A = self.A(v)[np.ix_(keep, keep)]
            Qc = np.zeros(lay.size)
            Qc[lay.road_front] = self.road.noise_density(v)
            Qc[lay.road_rear] = self.Qc(v)[lay.road_rear, lay.road_rear]
            P = solve_continuous_lyapunov(A, -np.diag(Qc[keep]))
        else:
            Phi, Qd = self.discretize(v, dt, halfcar_noise=False)
            P = solve_discrete_lyapunov(Phi[np.ix_(keep, keep)], Qd[np.ix_(keep, keep)])
        out = np.zeros((lay.size, lay.size))
        out[np.ix_(keep, keep)] = 0.5 * (P + P.T)
        return out


def stationary_body_covariance(vehicle: VehicleParameters, road: RoadPrior, v: float, delay_order: int = 8) -> np.ndarray:
    """The covariance (4 × 4) of the body state (x_c, ẋ_c, θ, θ̇) in its stationary law on the road prior
    at speed v: the half-car of eq (17) driven by the road alone (eq 33, the rear wheel's road the
    front's through a Padé delay of L/v), the state of a car that has long been driving on that road.
    The continuous road ("diffusion": one Lyapunov equation; the recorder's linearly joined samples give
    the same law to 10⁻⁶ at 1 kHz)."""
    model = FullModel(vehicle, road, NoiseSettings(0.0, (0.0, 0.0, 0.0, 0.0), 0.0, 0.0), PadeDelay(delay_order), "diffusion")
    body = model.layout.body[:4]
    return model.stationary_covariance(v)[np.ix_(body, body)]


__all__ = ["BODY_NAMES", "FullModel", "NoiseSettings", "StateLayout", "stationary_body_covariance"]
