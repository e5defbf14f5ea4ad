"""The bound of the model that generated a log: what no estimator fed that log's data can beat.

The Monte Carlo study's bound (studies/montecarlo.py) is computed here for the model the recorder
used, read from the scenario every log carries (recorder/scenario.py), not for an estimator's tuned
model. Two set-ups, by the wheel motion the estimators use (`wheel_motion.source`):

**Accelerometers only** (`AccelerometerModel`: a posterior Cramér-Rao bound, PCRLB). The recorder's
model is linear and Gaussian at its internal rate (1 kHz) except for the camera:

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

**Wheel states, the paper's set-up** (`wheel_state_bound`: the best linear estimator). The body of
eq (21) is driven by the true wheel motion with no process noise; an estimator is given
x̃_w = x_w + ε with ε uniform, Var ε_i = c_i |x_w,i| (time-varying, from the truth). A uniform error
has a density with jumps, so its Fisher information is not finite and the Cramér-Rao regularity
conditions fail: no CRB. The bound reported is that of the best LINEAR estimator that takes x̃_w as
the input of eq (21), under the data's true second-order statistics: with the FOH step of eq (21),
x[k+1] = Φ x[k] + Γ0 x̃_w[k] + Γ1 x̃_w[k+1] − Γ0 ε[k] − Γ1 ε[k+1], consecutive steps share ε[k+1],
so the error of the last sample is carried in the state, y = (x, ε[k]), which makes the noise white
and the Riccati recursion exact. It is computed per run (the run's truth gives its c_i |x_w,i| and
its camera linearisation) and the runs' covariances averaged, as the RMSE averages the runs' squared
errors. The prior on the body state at the log start is the generating model's covariance after the
run-in (the accelerometer model's, road included), v with the prior σ_v.

Both are reported as √ of the body-state block (x_c, ẋ_c, θ, θ̇, v) after each frame.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ridelog.estimator.base import CameraModel
from ridelog.recorder.recorder import RandomStreams
from ridelog.recorder.roads import DelayLine, iso8608_markov_parameters
from ridelog.recorder.scenario import BumpRoad, FlatRoad, Iso8608Road, MarkovRoad, Scenario
from ridelog.recorder.sensors import accelerometer_sigma
from ridelog.recorder.simulation import first_step, simulate
from ridelog.studies.pcrlb import ParameterBound, ParameterSensitivity, camera_information, pcrlb_with_parameters
from ridelog.vehicle.discretize import foh_discretize
from ridelog.vehicle.halfcar import HalfCarModel

#: Kinds of generating-model bound.
PCRLB, BEST_LINEAR = "PCRLB", "best linear"

#: Positions in the accelerometer model's state y of the eight half-car states s (FULL_STATE order):
#: y = (x_c, ẋ_c, θ, θ̇, v | x1, ẋ1, x2, ẋ2 | b1, b2 | road register), the body state first.
S_IN_Y = np.array([5, 6, 7, 8, 0, 1, 2, 3])
V_IN_Y, BIAS_IN_Y, DENSE = 4, (9, 10), 11


def camera_variance(scenario: Scenario) -> np.ndarray:
    """(σ_X², σ_Y²) [image units²] of the recorder's camera: tracking σ² + 1/12 px² when quantised."""
    cam = scenario.camera
    px, py = cam.geometry.pixel_pitch
    var_px = cam.tracking_sigma_px**2 + (1.0 / 12.0 if cam.quantize else 0.0)
    return np.array([var_px * px**2, var_px * py**2])


def scenario_landmarks(scenario: Scenario) -> np.ndarray:
    """The true landmark positions (n, 3) of Table 2's kind, as the recorder projects them."""
    return np.array([row[1:] for row in scenario.landmarks.positions], dtype=float)


def scenario_camera(scenario: Scenario) -> CameraModel:
    """The recorder's camera, eqs (25)-(28), with the CG height h of eq (26)."""
    return CameraModel(scenario.camera.geometry, scenario.vehicle.h)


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


def information_update(P: np.ndarray, information: np.ndarray) -> np.ndarray:
    """(P⁻¹ + blockdiag(I, 0))⁻¹ for the information I of the first components (the camera's on
    the body state): I = L Lᵀ as the measurement Lᵀ with unit noise, a low-rank Kalman update,
    O(n² rank) (`pcrlb._information_update` in Joseph form is O(n³))."""
    w, V = np.linalg.eigh(0.5 * (information + information.T))
    keep = w > w.max(initial=0.0) * 1e-15
    if not keep.any():
        return P
    m = information.shape[0]
    Ht = V[:, keep] * np.sqrt(w[keep])  # (m, rank): H = Htᵀ on the first m components
    PHt = P[:, :m] @ Ht
    S = Ht.T @ PHt[:m] + np.eye(Ht.shape[1])
    P = P - PHt @ np.linalg.solve(S, PHt.T)
    return 0.5 * (P + P.T)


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
        K = self.H_cols
        PHt = P[:, K] @ self.H[:, K].T
        S = self.H[:, K] @ PHt[K] + self.R
        (a, b), (c, d) = S
        S_inv = np.array([[d, -b], [-c, a]]) / (a * d - b * c)
        P -= PHt @ (S_inv @ PHt.T)
        return P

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


# -- wheel-state logs: the best linear estimator -------------------------------------------


def body_prior(scenario: Scenario, v_sigma: float) -> np.ndarray:
    """The generating model's covariance of (x_c, ẋ_c, θ, θ̇, v) at the log start (after the run-in), v
    with the estimator's prior σ_v. From an equilibrium start on a known road (the bump) the body
    state is known (zero): the bound has information an estimator told σ0 > 0 lacks, which on the
    bump's x_c is the gap between the two (docs/estimators.md, "What the ratios mean")."""
    return AccelerometerModel(scenario, v_sigma).log_start()[:5, :5]


def wheel_state_bound(
    scenario: Scenario, x_w: np.ndarray, body_truth: np.ndarray, frame_steps: np.ndarray, P0: np.ndarray,
) -> np.ndarray:
    """The best linear estimator's covariance (frames, 5, 5) per run, averaged over runs.

    x_w (runs, steps, 4): true wheel motion at every internal step; body_truth (runs, frames, 5):
    true body state at the frames (the camera's linearisation), frame_steps the frames' steps; P0
    the body prior. State y = (x, ε[k]) (module docstring): y[k+1] = [[Φ, −Γ0], [0, 0]] y[k] +
    [−Γ1; I] ε[k+1], ε[k+1] ~ N(0, diag(c |x_w[k+1]|)), wheel samples every step of the wheel-state
    rate (the body plant discretised at that spacing, as the filters propagate it).
    """
    ws = scenario.wheel_state
    every = scenario.internal_rate_hz // ws.rate_hz
    A, B = HalfCarModel(scenario.vehicle).body_matrices
    Phi, G0, G1 = foh_discretize(A, B, every * scenario.dt)
    F = np.zeros((9, 9))
    F[:5, :5], F[:5, 5:] = Phi, -G0
    Gn = np.vstack((-G1, np.eye(4)))
    c = np.asarray(ws.variance_ratio, dtype=float)
    x_w = np.asarray(x_w, dtype=float)
    runs, steps = x_w.shape[:2]
    landmarks, r_xy, camera = scenario_landmarks(scenario), camera_variance(scenario), scenario_camera(scenario)
    out = np.zeros((len(frame_steps), 5, 5))
    frame_of = {int(k): i for i, k in enumerate(frame_steps)}
    for r in range(runs):
        D = c * np.abs(x_w[r])  # (steps, 4)
        P = np.zeros((9, 9))
        P[:5, :5] = P0
        P[5:, 5:] = np.diag(D[0])
        for k in range(0, steps, every):
            if k:
                P = F @ P @ F.T + (Gn * D[k]) @ Gn.T
                P = 0.5 * (P + P.T)
            i = frame_of.get(k)
            if i is not None:
                info = camera_information(body_truth[r, i][None, :], k * scenario.dt, landmarks, camera, r_xy)
                P = information_update(P, info)
                out[i] += P[:5, :5]
    return out / runs


# -- wheel-state logs, the calibrated parameters unknown --------------------------------------


class _ErrorCarryingTransition:
    """The (x, ε[k]) model of `wheel_state_bound` over n wheel-state steps, as `pcrlb_with_parameters`
    takes a plant: transition(dt, n) = (Fⁿ, 0); its noise, which varies with |x_w|, comes through
    `process_noise`."""

    def __init__(self, F: np.ndarray) -> None:
        self.F = F

    def transition(self, dt: float, n: int) -> tuple[np.ndarray, np.ndarray]:
        return np.linalg.matrix_power(self.F, n), np.zeros_like(self.F)


def wheel_state_parameter_bound(
    scenario: Scenario, x_w: np.ndarray, body_truth: np.ndarray, frame_steps: np.ndarray, P0: np.ndarray,
    names: tuple[str, ...], prior_sigma: float,
) -> ParameterBound:
    """`wheel_state_bound` with the log scale factors p of the vehicle parameters `names` unknown
    (λ = λ_true e^p, prior N(0, prior_sigma²)): `pcrlb_with_parameters` on the state (x, ε[k]) of the
    best linear estimator's model, its noise Σ_j Fⁿ⁻ʲ Gn diag(c|x_w[j]|) Gnᵀ Fⁿ⁻ʲᵀ over each frame
    interval, ∂x/∂p of the interval by eq (38) from the true body state at its start through the true
    wheel motion (`ParameterSensitivity`, the body plant at the wheel-state spacing); ε does not
    depend on p. Per run (its truth, camera linearisation and c|x_w|), the runs' covariances
    averaged; the body blocks (x_c, ẋ_c, θ, θ̇, v) of the causal and the whole-log (smoothed)
    bound, and p's. frame_steps must start at step 0 (the log's first step, where P0 holds)."""
    ws = scenario.wheel_state
    every = scenario.internal_rate_hz // ws.rate_hz
    frame_steps = np.asarray(frame_steps, dtype=int)
    if frame_steps[0] != 0 or np.any(frame_steps % every):
        raise ValueError("the frames must start at the log's first step and fall on wheel-state samples")
    wheel_dt = every * scenario.dt
    A, B = HalfCarModel(scenario.vehicle).body_matrices
    Phi, G0, G1 = foh_discretize(A, B, wheel_dt)
    F = np.zeros((9, 9))
    F[:5, :5], F[:5, 5:] = Phi, -G0
    Gn = np.vstack((-G1, np.eye(4)))
    plant = _ErrorCarryingTransition(F)
    sensitivity = ParameterSensitivity(scenario.vehicle, tuple(names), wheel_dt)
    m = len(names)
    prior = np.eye(m) * prior_sigma**2
    c = np.asarray(ws.variance_ratio, dtype=float)
    landmarks, r_xy, camera = scenario_landmarks(scenario), camera_variance(scenario), scenario_camera(scenario)
    times = frame_steps * scenario.dt
    parts: list[ParameterBound] = []
    for r in range(len(x_w)):
        D = c * np.abs(np.asarray(x_w[r], dtype=float))
        P_start = np.zeros((9, 9))
        P_start[:5, :5], P_start[5:, 5:] = P0, np.diag(D[0])
        info = [camera_information(body_truth[r, i][None, :], times[i], landmarks, camera, r_xy) for i in range(len(times))]

        def noise(k: int, D=D) -> np.ndarray:
            Q = np.zeros((9, 9))
            for j in range(frame_steps[k - 1] + every, frame_steps[k] + 1, every):
                Q = F @ Q @ F.T + (Gn * D[j]) @ Gn.T
            return 0.5 * (Q + Q.T)

        def jacobian(k: int, r=r) -> np.ndarray:
            S = np.zeros((9, m))
            S[:5] = sensitivity.interval(body_truth[r, k - 1], x_w[r][frame_steps[k - 1] : frame_steps[k] + 1 : every])
            return S

        parts.append(pcrlb_with_parameters(times, P_start, plant, wheel_dt, info.__getitem__, jacobian, prior,
                                           smoothed=True, process_noise=noise))
    mean = lambda blocks: np.mean(blocks, axis=0)  # noqa: E731
    return ParameterBound(x=mean([b.x[:, :5, :5] for b in parts]), p=mean([b.p for b in parts]),
                          xp=mean([b.xp[:, :5] for b in parts]), smoothed_x=mean([b.smoothed_x[:, :5, :5] for b in parts]),
                          smoothed_p=mean([b.smoothed_p for b in parts]))


# -- the bound of a study's logs --------------------------------------------------------------


@dataclass(frozen=True)
class GeneratingBound:
    """√ of the body-state block of the generating model's bound after each frame.

    t (frames,), sd (frames, 5); kind: PCRLB (accelerometer logs, a Cramér-Rao bound) or
    "best linear" (wheel-state logs, the best linear estimator's covariance); what: one line on the
    model the bound is for.
    """

    t: np.ndarray
    sd: np.ndarray
    kind: str
    what: str
    causal_sd: np.ndarray | None = None  # a whole-log bound's causal counterpart (the data up to each frame), if computed
    no_bound: dict[str, str] = field(default_factory=dict)  # state → why no Cramér-Rao bound holds for it


def states_without_bound(scenario: Scenario, wheel_source: str, speed_in_delay: bool = True) -> dict[str, str]:
    """The body states for which the data's model admits no Cramér-Rao bound: v when the rear wheel's road
    is the front's a whole number of samples earlier, D = L/(v Δt) ∈ ℕ (the paper's rough road, 2.69 m at
    13.45 m/s, 200 samples). The recorder joins the road's samples linearly, so the rear road then has a kink
    in v at the true speed: the likelihood is not differentiable there, the bound (the kink's two sides
    averaged) is not a bound, and an estimator that times the delay can land on the kink (docs/kinetic-full.md,
    "The bound's delay")."""
    if wheel_source != "accelerometer" or not speed_in_delay or markov_road(scenario) is None:
        return {}
    D = scenario.vehicle.wheelbase / (scenario.speed * scenario.dt)
    if abs(D - round(D)) > 1e-6:
        return {}
    return {"v": f"no bound for v: the delay L/(v Δt) is {round(D)} samples, a whole number, and the rear road has a kink "
                 "in v at the true speed"}


def truth_of(scenario: Scenario) -> np.ndarray:
    """The recorder's true 8-state trajectory over the log (steps, 8): the same road, from the
    scenario's seed (`RandomStreams.road`), as in the recorded log."""
    road = RandomStreams.from_seed(scenario.seed).road
    return np.vstack([b.state for b in simulate(scenario, road, 1000) if b.k[-1] >= 0])[-scenario.steps :]


def generating_bound(
    scenarios: list[Scenario], wheel_source: str, frame_times: np.ndarray, body_truth: np.ndarray, v_sigma: float,
    speed_in_delay: bool = True,
) -> GeneratingBound:
    """The bound of the model that generated the runs' logs (one scenario per run, the same but for
    the seed), for estimators fed `wheel_source` ("accelerometer" or "wheel-state").

    frame_times (frames,) the frames reported; body_truth (runs, frames, 5) the true body state there
    (the camera's linearisation, and its average over runs for the accelerometer PCRLB of a known road).

    On a random road the rear wheel's road is the front's L/v earlier, so the accelerometers time the
    delay and measure v: the bound is then per run, through `accelerometer_parameter_bound` with the
    delay's dependence on v linearised at the truth (`speed_in_delay`; False: the delay held at the true
    speed, a reference for estimators that take v from the camera alone, labelled so).
    """
    sc = scenarios[0]
    dt = sc.dt
    steps = np.round(np.asarray(frame_times) / dt).astype(int)
    landmarks, r_xy, camera = scenario_landmarks(sc), camera_variance(sc), scenario_camera(sc)
    if wheel_source == "accelerometer" and markov_road(sc) is not None:
        bound = generating_bound_with_parameters(scenarios, wheel_source, frame_times, body_truth, v_sigma, ("M_B",), 1e-9,
                                                 speed_in_delay=speed_in_delay, smoothed=False)
        what = bound.what.split(", M_B unknown")[0]
        return GeneratingBound(t=bound.t, sd=bound.causal_sd, kind=bound.kind, what=what, no_bound=bound.no_bound)
    if wheel_source == "wheel-state":
        if not sc.wheel_state.enabled:
            raise ValueError(f"{sc.name}: the estimators use /wheel/state, which the scenario does not write")
        x_w = np.stack([truth_of(s)[:, :4] for s in scenarios])
        cov = wheel_state_bound(sc, x_w, body_truth, steps, body_prior(sc, v_sigma))
        kind, what = BEST_LINEAR, "best linear estimator given the wheel states (uniform errors, Var = c·|x_w|)"
    else:
        model = AccelerometerModel(sc, v_sigma)
        frame_of = {int(k): i for i, k in enumerate(steps)}
        n_steps = int(steps.max()) + 1

        def info(k: int) -> np.ndarray:
            i = frame_of.get(k)
            if i is None:  # a frame the replay did not report: its information is still the data's
                return np.zeros((5, 5))
            return camera_information(body_truth[:, i], k * dt, landmarks, camera, r_xy)

        full = model.riccati(n_steps, info)
        every = model.frame_every
        cov = full[steps // every]
        road = "known road" if model.road is None else f"{type(sc.road).__name__} with its delay register"
        kind, what = PCRLB, f"accelerometers only: half-car, {road}, biases, camera linearised at the truth"
    sd = np.sqrt(np.clip(np.diagonal(cov, axis1=1, axis2=2), 0.0, None))
    return GeneratingBound(t=np.asarray(frame_times, dtype=float), sd=sd, kind=kind, what=what)


def generating_bound_with_parameters(
    scenarios: list[Scenario], wheel_source: str, frame_times: np.ndarray, body_truth: np.ndarray, v_sigma: float,
    names: tuple[str, ...], prior_sigma: float, speed_in_delay: bool = True, smoothed: bool = True,
) -> GeneratingBound:
    """The whole-log bound of the model that generated the runs' logs with the parameters `names`
    unknown (prior N(0, prior_sigma²) on their log scale factors), its smoothed body block: for
    wheel-state logs `generating_bound`'s best linear estimator through `wheel_state_parameter_bound`,
    for accelerometer logs the PCRLB of `AccelerometerModel` with p in the state
    (`accelerometer_parameter_bound`, the camera linearised at each run's truth; on a random road the
    delay L/v depends on v, `speed_in_delay`). `smoothed` False: the causal bound alone (sd = causal_sd)."""
    sc = scenarios[0]
    steps = np.round(np.asarray(frame_times) / sc.dt).astype(int)
    unknown = f"{', '.join(names)} unknown (log scale factors, prior N(0, {prior_sigma:g}²)), whole log"
    if wheel_source == "accelerometer":
        from ridelog.studies.accelerometer_parameter_bound import accelerometer_parameter_bound  # it builds on this module

        bound = accelerometer_parameter_bound(scenarios, steps, v_sigma, names, prior_sigma, smoothed, speed_in_delay)
        causal = np.sqrt(np.clip(np.diagonal(bound.x, axis1=1, axis2=2), 0.0, None))
        sd = np.sqrt(np.clip(np.diagonal(bound.smoothed_x, axis1=1, axis2=2), 0.0, None)) if smoothed else causal
        if markov_road(sc) is None:
            road = "known road"
        elif speed_in_delay:
            road = f"{type(sc.road).__name__} with its delay register (the delay L/v of the estimated speed)"
        else:
            road = f"{type(sc.road).__name__} with its delay register held at the true speed (a reference, not the data's model)"
        what = f"accelerometers only: half-car, {road}, biases, camera linearised at the truth, {unknown}"
        return GeneratingBound(t=np.asarray(frame_times, dtype=float), sd=sd, kind=PCRLB, what=what, causal_sd=causal,
                               no_bound=states_without_bound(sc, wheel_source, speed_in_delay))
    if wheel_source != "wheel-state":
        raise ValueError(f"no bound with unknown parameters for wheel motion from {wheel_source}")
    if not sc.wheel_state.enabled:
        raise ValueError(f"{sc.name}: the estimators use /wheel/state, which the scenario does not write")
    x_w = np.stack([truth_of(s)[:, :4] for s in scenarios])
    bound = wheel_state_parameter_bound(sc, x_w, body_truth, steps, body_prior(sc, v_sigma), names, prior_sigma)
    sd, causal = (np.sqrt(np.clip(np.diagonal(b, axis1=1, axis2=2), 0.0, None)) for b in (bound.smoothed_x, bound.x))
    what = f"best linear estimator given the wheel states (uniform errors, Var = c·|x_w|), {unknown}"
    return GeneratingBound(t=np.asarray(frame_times, dtype=float), sd=sd, kind=BEST_LINEAR, what=what, causal_sd=causal)


def generating_bound_whole_log(
    scenarios: list[Scenario], wheel_source: str, frame_times: np.ndarray, body_truth: np.ndarray, v_sigma: float,
    speed_in_delay: bool = True,
) -> GeneratingBound:
    """`generating_bound`'s counterpart for an estimator that uses the whole log (a smoother): the
    fixed-interval bound of the same model, through `generating_bound_with_parameters` with one parameter
    known to 10⁻⁹ (its prior), which leaves the model as it is."""
    bound = generating_bound_with_parameters(scenarios, wheel_source, frame_times, body_truth, v_sigma, ("M_B",), 1e-9,
                                             speed_in_delay=speed_in_delay)
    what = bound.what.split(", M_B unknown")[0] + ", whole log"
    return GeneratingBound(t=bound.t, sd=bound.sd, kind=bound.kind, what=what, causal_sd=bound.causal_sd, no_bound=bound.no_bound)


def bound_of_log(path, wheel_source: str | None = None, v_sigma: float = 5.0) -> GeneratingBound:
    """The generating model's bound for one recorded log, from the scenario it carries (its
    `scenario.toml` attachment) and its truth (the scenario's seed); the frames are the log's
    camera frames. wheel_source: default /wheel/state if the log has it, else the accelerometers."""
    import tomllib

    from ridelog.logformat import topics as T
    from ridelog.recorder.scenario import scenario_from_dict
    from ridelog.replay.logfile import read_summary

    summary = read_summary(path)
    sc = scenario_from_dict(tomllib.loads(summary.attachments[T.SCENARIO_ATTACHMENT].decode()), str(path))
    if wheel_source is None:
        wheel_source = "wheel-state" if sc.wheel_state.enabled else "accelerometer"
    truth = truth_of(sc)
    every = sc.internal_rate_hz // sc.camera.rate_hz
    steps = np.arange(0, sc.steps, every)
    body = np.column_stack((truth[steps][:, 4:8], np.full(len(steps), sc.speed)))
    return generating_bound([sc], wheel_source, steps * sc.dt, body[None], v_sigma)


__all__ = ["BEST_LINEAR", "PCRLB", "AccelerometerModel", "GeneratingBound", "RoadRegister", "body_prior", "bound_of_log",
           "camera_variance", "generating_bound", "generating_bound_whole_log",
           "generating_bound_with_parameters", "information_update", "scenario_camera",
           "scenario_landmarks", "states_without_bound", "truth_of", "wheel_state_bound", "wheel_state_parameter_bound"]
