"""The generating model of an accelerometer-only log, a posterior Cramér-Rao bound (PCRLB).

`AccelerometerModel` is the model the recorder used, read from the scenario every log carries, not an
estimator's tuned model (`generating.py` reports its bound; `accelerometer_parameters.py` adds unknown
vehicle parameters). The recorder's model is linear and Gaussian at its internal rate (1 kHz) except
for the camera:

- the half-car's eight states s = (x1, ẋ1, x2, ẋ2, x_c, ẋ_c, θ, θ̇) of eq (17) with Q = 0, stepped
  as the recorder steps them: s[k+1] = Φ s[k] + Γ0 x0[k] + Γ1 x0[k+1] (first-order hold on the
  road, `TruthSimulator`);
- v, constant. The recorder fixes it; an estimator is told v ~ N(v̂0, σ_v²) (its settings'
  initial σ), so the bound gives v that prior (`v_sigma`, the kinetic filter's initial σ of v);
- the two accelerometer biases, constant, prior N(0, bias_sigma²) (the scenario's fixed bias is
  known and drops out);
- the front road of eq (33), the AR(1) sequence the recorder samples exactly every ds = v·dt
  (ρ = e^(−a ds), innovation variance σ²(1 − ρ²); an ISO 8608 class through the recorder's own
  equivalent (σ, a), `iso8608_markov_parameters`), and the rear road of eq (30) exactly as the
  recorder makes it (`DelayLine`): a register of the last W + 2 front samples, W = ⌊L/ds⌋, the rear
  input (1 − f) r[k−W] + f r[k−W−1] with the recorder's linear fractional interpolation f;
- the accelerometers every sample of their rate: the x1 and x2 rows of eq (17) (ẍ = M x0 − K q̇ − L q)
  plus the bias, white noise of variance (noise_density·√rate)² (`accelerometer_sigma`);
- the camera at each frame, eq (28) linearised at the true state (`camera_information`, the
  landmarks in view), pixel variance tracking σ² + 1/12 px² (quantisation to the pixel as a uniform
  error, independent of the tracking error): the Gaussian-equivalent of the quantised Gaussian
  tracker. (At σ = 0.5 px the exact Fisher information of the quantised Gaussian, averaged over the
  sub-pixel position, is 0.751 of the unquantised one, the Gaussian-equivalent's 0.750.)

The prior at the log start is the model's own covariance after the run-in: the recorder starts the
road register from its stationary law N(0, σ² ρ^|i−j|) and the car at rest on it
(`initial_state`: s = static deflection of x0, velocities zero), so the covariance is propagated from
there through the run-in (`first_step`) with no measurement. For a known road (the bump of eq (29),
a flat road) the model has no road noise: the road is known, the register is absent, and the body
state is known up to its initial condition (zero covariance from equilibrium): a bound of zero on
the body state, honest (the data's model has nothing random in the car's motion) and uninformative.

The recursion is the Kalman-Riccati of this linear model (a linear-Gaussian model is its own
bound: the posterior Cramér-Rao bound of Tichavský, Muravchik & Nehorai 1998 is the Kalman
covariance), with the camera's information E[Hᵀ R⁻¹ H] averaged over the Monte Carlo runs' true
states at each frame (`pcrlb`'s expectation). The shift register makes each step O(n²) with n ≈ W + 13
(`AccelerometerModel.predict`): ~0.3 s for a 2.5 s log after a 2 s run-in at 13.45 m/s.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ridelog.recorder.roads import DelayLine, iso8608_markov_parameters
from ridelog.recorder.scenario import BumpRoad, FlatRoad, Iso8608Road, MarkovRoad, Scenario
from ridelog.recorder.sensors import accelerometer_sigma
from ridelog.recorder.simulation import first_step
from ridelog.studies.bounds.common import information_update, kalman_update
from ridelog.vehicle.discretize import foh_discretize
from ridelog.vehicle.halfcar import HalfCarModel

#: Positions in the accelerometer model's state y of the eight half-car states s (FULL_STATE order):
#: y = (x_c, ẋ_c, θ, θ̇, v | x1, ẋ1, x2, ẋ2 | b1, b2 | road register), the body state first.
S_IN_Y = np.array([5, 6, 7, 8, 0, 1, 2, 3])
V_IN_Y, BIAS_IN_Y, DENSE = 4, (9, 10), 11


def markov_road(scenario: Scenario) -> tuple[float, float] | None:
    """(σ, a) of the scenario's random road (eq 33 or its ISO 8608 equivalent), None if deterministic."""
    road = scenario.road
    if isinstance(road, MarkovRoad):
        return road.sigma, road.a
    if isinstance(road, Iso8608Road):
        return iso8608_markov_parameters(road.iso_class, road.cutoff)
    if isinstance(road, (BumpRoad, FlatRoad)):
        return None
    raise TypeError(road)  # pragma: no cover - the scenario schema admits no other kind


@dataclass(frozen=True)
class RoadRegister:
    """The recorder's road as a linear state: the last W + 2 front samples r[k], …, r[k−W−1].

    AR(1) per sample (`MarkovRoadGenerator`): r[k+1] = ρ r[k] + e, e ~ N(0, q); the rear input of
    eq (30) by the recorder's `DelayLine`: x02[k] = (1 − f) r[k−W] + f r[k−W−1].
    """

    sigma: float
    rho: float
    q: float
    whole: int
    frac: float

    @classmethod
    def of(cls, scenario: Scenario) -> RoadRegister | None:
        law = markov_road(scenario)
        if law is None:
            return None
        sigma, a = law
        ds = scenario.speed * scenario.dt
        rho = float(np.exp(-a * ds))
        delay = DelayLine(scenario.vehicle.wheelbase / ds)
        return cls(sigma=sigma, rho=rho, q=sigma**2 * (1.0 - rho**2), whole=delay.whole, frac=delay.frac)

    @property
    def size(self) -> int:
        return self.whole + 2

    @property
    def inputs(self) -> np.ndarray:
        """C (2, size): x0 = (x01, x02) = C r."""
        C = np.zeros((2, self.size))
        C[0, 0] = 1.0
        C[1, self.whole] += 1.0 - self.frac
        C[1, self.whole + 1] += self.frac
        return C

    @property
    def shift(self) -> np.ndarray:
        """S (size, size): the register's deterministic step, r' = S r + e₀ e."""
        S = np.eye(self.size, k=-1)
        S[0, 0] = self.rho
        return S

    def stationary(self) -> np.ndarray:
        """The register's covariance under its stationary law, σ² ρ^|i−j| (the recorder's start)."""
        i = np.arange(self.size)
        return self.sigma**2 * self.rho ** np.abs(i[:, None] - i[None, :])



class AccelerometerModel:
    """The recorder's model of an accelerometer-only log as a linear-Gaussian state space (module
    docstring): transition, accelerometer rows, the prior at the log start, the Riccati recursion."""

    def __init__(self, scenario: Scenario, v_sigma: float) -> None:
        self.scenario, self.v_sigma = scenario, float(v_sigma)
        self.dt = scenario.dt
        model = HalfCarModel(scenario.vehicle)
        A8, B8 = model.full_state_space
        Phi8, G0, G1 = foh_discretize(A8, B8, self.dt)
        self.road = RoadRegister.of(scenario)
        m = 0 if self.road is None else self.road.size
        self.n = DENSE + m
        Fa = np.eye(DENSE)
        Fa[np.ix_(S_IN_Y, S_IN_Y)] = Phi8
        self.Fa = Fa
        Kd, Ls, Mr, _ = model.eq17_matrices
        H = np.zeros((2, self.n))  # ẍ1, ẍ2 of eq (17) + bias
        H[:, S_IN_Y[0::2]] = -Ls[:2]
        H[:, S_IN_Y[1::2]] = -Kd[:2]
        H[0, BIAS_IN_Y[0]] = H[1, BIAS_IN_Y[1]] = 1.0
        static = np.zeros((8, 2))  # s at rest on a road x0 (`initial_state`)
        static[0::2] = np.linalg.solve(model.stiffness_matrix, model.road_input_matrix)
        self.static = static
        if self.road is not None:
            C, S = self.road.inputs, self.road.shift
            Far = np.zeros((DENSE, m))
            Far[S_IN_Y] = G0 @ C + G1 @ C @ S
            self.ga = np.zeros(DENSE)
            self.ga[S_IN_Y] = G1 @ C[:, 0]  # the new sample's road noise enters s[k+1] through Γ1
            self.J = np.flatnonzero(np.abs(Far).sum(axis=0))  # register samples the car reads
            self.G = np.hstack((Fa, Far[:, self.J]))
            self.dense_rows = np.concatenate((np.arange(DENSE), DENSE + self.J))
            H[:, DENSE:] = Mr[:2] @ C
        self.H = H
        self.H_cols = np.flatnonzero(np.abs(H).sum(axis=0))
        acc = scenario.accelerometer
        self.R = accelerometer_sigma(acc.noise_density, acc.rate_hz) ** 2 * np.eye(2)
        self.accel_every = scenario.internal_rate_hz // acc.rate_hz
        self.frame_every = scenario.internal_rate_hz // scenario.camera.rate_hz

    # -- the linear model, dense (for tests and small cases) -------------------------------
    def dense(self) -> tuple[np.ndarray, np.ndarray]:
        """(F, g): y[k+1] = F y[k] + g e[k], e ~ N(0, q) the road's innovation (g = 0 for a known road)."""
        F = np.zeros((self.n, self.n))
        F[:DENSE, :DENSE] = self.Fa
        g = np.zeros(self.n)
        if self.road is not None:
            F[:DENSE, DENSE + self.J] = self.G[:, DENSE:]
            F[DENSE:, DENSE:] = self.road.shift
            g[:DENSE], g[DENSE] = self.ga, 1.0
        return F, g

    # -- covariance recursion ---------------------------------------------------------------
    def start(self) -> np.ndarray:
        """Covariance at the first simulated step (the run-in's start, or the log's): the register
        stationary, the car at rest on its road (`initial_state`; a given state is known), the
        biases and v with their priors."""
        sc = self.scenario
        P = np.zeros((self.n, self.n))
        P[V_IN_Y, V_IN_Y] = self.v_sigma**2
        for i in BIAS_IN_Y:
            P[i, i] = sc.accelerometer.bias_sigma**2
        if self.road is not None:
            R0 = self.road.stationary()
            P[DENSE:, DENSE:] = R0
            if sc.initial.mode != "state":
                Ms = self.static @ self.road.inputs  # s0 = Ms r
                cross = Ms @ R0
                P[np.ix_(S_IN_Y, np.arange(DENSE, self.n))] = cross
                P[np.ix_(np.arange(DENSE, self.n), S_IN_Y)] = cross.T
                P[np.ix_(S_IN_Y, S_IN_Y)] = cross @ Ms.T
        return P

    def log_start(self) -> np.ndarray:
        """Covariance at the log's first step: `start` propagated through the run-in."""
        P = self.start()
        for _ in range(-first_step(self.scenario)):
            P = self.predict(P)
        return P

    def predict(self, P: np.ndarray) -> np.ndarray:
        """F P Fᵀ + q g gᵀ, exploiting the register's shift: O(n²) (a copy) plus O(n·(11 + |J|))."""
        if self.road is None:
            out = self.Fa @ P @ self.Fa.T
            return 0.5 * (out + out.T)
        d, rho, q = DENSE, self.road.rho, self.road.q
        rows = self.G @ P[self.dense_rows, :]  # the dense rows of F P
        out = np.empty_like(P)
        out[:d, :d] = rows[:, self.dense_rows] @ self.G.T + q * np.outer(self.ga, self.ga)
        out[:d, d] = rho * rows[:, d] + q * self.ga
        out[:d, d + 1 :] = rows[:, d:-1]
        out[d:, :d] = out[:d, d:].T
        out[d + 1 :, d + 1 :] = P[d:-1, d:-1]
        out[d, d + 1 :] = rho * P[d, d:-1]
        out[d + 1 :, d] = out[d, d + 1 :]
        out[d, d] = rho**2 * P[d, d] + q
        out[:d, :d] = 0.5 * (out[:d, :d] + out[:d, :d].T)
        return out

    def accelerometer_update(self, P: np.ndarray) -> np.ndarray:
        """The Kalman update with both accelerometer samples (eq 17 rows + bias, white noise)."""
        return kalman_update(P, self.H[:, self.H_cols], self.H_cols, self.R)

    def riccati(self, steps: int, camera_info: Callable[[int], np.ndarray], P: np.ndarray | None = None) -> np.ndarray:
        """Body-state block (frames, 5, 5) of the bound after each camera frame of a log of `steps`
        internal steps; camera_info(k) = E[Hᵀ R⁻¹ H] (5, 5) at step k, from `log_start` (or P)."""
        P = self.log_start() if P is None else P
        out = []
        for k in range(steps):
            if k:
                P = self.predict(P)
            if k % self.accel_every == 0:
                P = self.accelerometer_update(P)
            if k % self.frame_every == 0:
                P = information_update(P, camera_info(k))
                out.append(P[:5, :5].copy())
        return np.array(out)



__all__ = ["BIAS_IN_Y", "DENSE", "S_IN_Y", "V_IN_Y", "AccelerometerModel", "RoadRegister", "markov_road"]
