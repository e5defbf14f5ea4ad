"""The generating model's bound for a wheel-state log: the best linear estimator.

The body of eq (21) (`ErrorCarryingModel`) is driven by the true wheel motion with no process noise;
an estimator is given x̃_w = x_w + ε with ε uniform, Var ε_i = c_i |x_w,i| (time-varying, from the
truth). A uniform error has a density with jumps, so its Fisher information is not finite and the
Cramér-Rao regularity conditions fail: no CRB. The bound reported (`wheel_state_bound`) is that of the
best LINEAR estimator that takes x̃_w as the input of eq (21), under the data's true second-order
statistics: with the FOH step of eq (21), x[k+1] = Φ x[k] + Γ0 x̃_w[k] + Γ1 x̃_w[k+1] − Γ0 ε[k] − Γ1 ε[k+1],
consecutive steps share ε[k+1], so the error of the last sample is carried in the state, y = (x, ε[k]),
which makes the noise white and the Riccati recursion exact. It is computed per run (the run's truth
gives its c_i |x_w,i| and its camera linearisation) and the runs' covariances averaged, as the RMSE
averages the runs' squared errors. The prior on the body state at the log start is the generating
model's covariance after the run-in (the accelerometer model's, road included, `body_prior`), v with
the prior σ_v.

With the vehicle parameters unknown (`wheel_state_parameter_bound`) the same model runs through
`pcrlb.pcrlb_with_parameters`, ∂x/∂p over each frame interval by eq (38).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ridelog.recorder.scenario import Scenario
from ridelog.studies.bounds.accelerometer import AccelerometerModel
from ridelog.studies.bounds.common import CameraInformation, information_update
from ridelog.studies.bounds.pcrlb import (
    ParameterBound,
    ParameterBoundOptions,
    ParameterSensitivity,
    average_bounds,
    pcrlb_with_parameters,
)
from ridelog.vehicle.discretize import foh_discretize
from ridelog.vehicle.halfcar import HalfCarModel


def body_prior(scenario: Scenario, v_sigma: float) -> np.ndarray:
    """The generating model's covariance of (x_c, ẋ_c, θ, θ̇, v) at the log start (after the run-in), v
    with the estimator's prior σ_v. From an equilibrium start on a known road (the bump) the body
    state is known (zero): the bound has information an estimator told σ0 > 0 lacks, which on the
    bump's x_c is the gap between the two (docs/estimators.md, "What the ratios mean")."""
    return AccelerometerModel(scenario, v_sigma).log_start()[:5, :5]


@dataclass(frozen=True, eq=False)
class ErrorCarryingModel:
    """The best linear estimator's model at the wheel-state spacing (module docstring): y = (x, ε[k]),
    y[j+1] = F y[j] + Gn ε[j+1], F = [[Φ, −Γ0], [0, 0]], Gn = [−Γ1; I], ε[j+1] ~ N(0, diag(D[j+1])) with
    D = c |x_w| (the scenario's variance ratios c); a wheel sample every `every` internal steps, wheel_dt
    apart (the body plant discretised at that spacing, as the filters propagate it)."""

    F: np.ndarray  # (9, 9)
    Gn: np.ndarray  # (9, 4)
    every: int
    wheel_dt: float
    c: np.ndarray  # (4,)

    @classmethod
    def of(cls, scenario: Scenario) -> ErrorCarryingModel:
        ws = scenario.wheel_state
        every = scenario.internal_rate_hz // ws.rate_hz
        wheel_dt = every * scenario.dt
        A, B = HalfCarModel(scenario.vehicle).body_matrices
        Phi, G0, G1 = foh_discretize(A, B, wheel_dt)
        F = np.zeros((9, 9))
        F[:5, :5], F[:5, 5:] = Phi, -G0
        return cls(F, np.vstack((-G1, np.eye(4))), every, wheel_dt, np.asarray(ws.variance_ratio, dtype=float))

    def variances(self, x_w: np.ndarray) -> np.ndarray:
        """D = c |x_w| (steps, 4): the variance of the wheel states' errors along one run's true x_w."""
        return self.c * np.abs(np.asarray(x_w, dtype=float))

    def start(self, P0: np.ndarray, D0: np.ndarray) -> np.ndarray:
        """The covariance (9, 9) at the log start: the body prior P0, the first sample's error variance D0."""
        P = np.zeros((9, 9))
        P[:5, :5], P[5:, 5:] = P0, np.diag(D0)
        return P

    def noise(self, D: np.ndarray) -> np.ndarray:
        """Gn diag(D) Gnᵀ: the noise one step adds."""
        return (self.Gn * D) @ self.Gn.T

    def transition(self, dt: float, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(Fⁿ, 0): n steps as `pcrlb_with_parameters` takes a plant; the noise, which varies with |x_w|,
        comes through its `process_noise`."""
        return np.linalg.matrix_power(self.F, n), np.zeros_like(self.F)


def wheel_state_bound(
    scenario: Scenario, x_w: np.ndarray, body_truth: np.ndarray, frame_steps: np.ndarray, P0: np.ndarray,
) -> np.ndarray:
    """The best linear estimator's covariance (frames, 5, 5) per run, averaged over runs.

    x_w (runs, steps, 4): true wheel motion at every internal step; body_truth (runs, frames, 5):
    true body state at the frames (the camera's linearisation), frame_steps the frames' steps; P0
    the body prior. State y = (x, ε[k]) (`ErrorCarryingModel`): y[k+1] = [[Φ, −Γ0], [0, 0]] y[k] +
    [−Γ1; I] ε[k+1], ε[k+1] ~ N(0, diag(c |x_w[k+1]|)), wheel samples every step of the wheel-state
    rate (the body plant discretised at that spacing, as the filters propagate it).
    """
    model = ErrorCarryingModel.of(scenario)
    runs, steps = np.shape(x_w)[:2]
    camera = CameraInformation.of(scenario)
    out = np.zeros((len(frame_steps), 5, 5))
    frame_of = {int(k): i for i, k in enumerate(frame_steps)}
    for r in range(runs):
        D = model.variances(x_w[r])  # (steps, 4)
        P = model.start(P0, D[0])
        for k in range(0, steps, model.every):
            if k:
                P = model.F @ P @ model.F.T + model.noise(D[k])
                P = 0.5 * (P + P.T)
            i = frame_of.get(k)
            if i is not None:
                P = information_update(P, camera(body_truth[r, i][None, :], k * scenario.dt))
                out[i] += P[:5, :5]
    return out / runs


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
    model = ErrorCarryingModel.of(scenario)
    frame_steps = np.asarray(frame_steps, dtype=int)
    if frame_steps[0] != 0 or np.any(frame_steps % model.every):
        raise ValueError("the frames must start at the log's first step and fall on wheel-state samples")
    sensitivity = ParameterSensitivity(scenario.vehicle, tuple(names), model.wheel_dt)
    prior = np.eye(len(names)) * prior_sigma**2
    camera = CameraInformation.of(scenario)
    times = frame_steps * scenario.dt
    parts: list[ParameterBound] = []
    for r in range(len(x_w)):
        D = model.variances(x_w[r])
        info = [camera(body_truth[r, i][None, :], times[i]) for i in range(len(times))]
        noise = _interval_noise(model, D, frame_steps)

        def jacobian(k: int, r=r) -> np.ndarray:
            S = np.zeros((9, len(names)))
            S[:5] = sensitivity.interval(body_truth[r, k - 1],
                                         x_w[r][frame_steps[k - 1] : frame_steps[k] + 1 : model.every])
            return S

        bound = pcrlb_with_parameters(times, model.start(P0, D[0]), model, model.wheel_dt, info.__getitem__, jacobian,
                                      prior, ParameterBoundOptions(smoothed=True, process_noise=noise))
        parts.append(bound.states(5))
    return average_bounds(parts)


def _interval_noise(model: ErrorCarryingModel, D: np.ndarray, frame_steps: np.ndarray):
    """process_noise(k) of `pcrlb_with_parameters`: the noise the wheel samples of the interval ending at
    frame k add, Σ_j Fⁿ⁻ʲ Gn diag(D[j]) Gnᵀ Fⁿ⁻ʲᵀ."""

    def noise(k: int) -> np.ndarray:
        Q = np.zeros((9, 9))
        for j in range(frame_steps[k - 1] + model.every, frame_steps[k] + 1, model.every):
            Q = model.F @ Q @ model.F.T + model.noise(D[j])
        return 0.5 * (Q + Q.T)

    return noise


__all__ = ["ErrorCarryingModel", "body_prior", "wheel_state_bound", "wheel_state_parameter_bound"]
