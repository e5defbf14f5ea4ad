"""The generating model's bound for an accelerometer-only log when vehicle parameters are unknown.

`accelerometer.AccelerometerModel` is the recorder's model of such a log as a linear-Gaussian state
space y = (body 5 | wheels 4 | biases 2 | road register) at the internal rate, the accelerometers every
sample of their rate and the camera at each frame (eq 28 linearised at the truth). Here the log scale
factors p of some vehicle parameters (λ = λ_true e^p, W_B = L − W_A; prior N(0, σ_p²)) join the state,
constant, as in `pcrlb.pcrlb_with_parameters` for the wheel-state logs (`wheel_state.py`):

    y[k+1] = F y[k] + S_k p + g e[k],      acc[k] = H y[k] + H_p,k p + ε[k]

with S_k = ∂s[k+1]/∂p of the half-car's FOH step (eq 17 stepped as the recorder steps it) at the
run's true state s[k] and road x0[k], x0[k+1], and H_p,k = ∂(ẍ1, ẍ2)/∂p of eq (17) at the true s[k],
x0[k]. Both come from the sensitivity system of the eight-state model (ṡ_i = A8 s_i + (∂A8/∂p_i) s +
(∂B8/∂p_i) x0, the derivatives by complex step on the model's own construction, as
`vehicle.derivatives`), discretised with the same first-order hold, so they are the exact derivatives of
the recorder's step. The model is linear in y for given (S_k, H_p,k): its Kalman covariance is the
posterior Cramér-Rao bound of the linearised model, per run, and the runs' covariances are averaged
(as the RMSE averages squared errors).

Two bounds after each frame: causal (the data up to the frame) and whole-log (every sample of the log;
the two-filter form P_s = (P_f⁻¹ + Ỹ)⁻¹, Ỹ the information about y[k] from the measurements after k,
by a backward information recursion that needs neither F⁻¹ nor a stored covariance per sample). The
register's structure keeps each step O(n²) (n ≈ W + 13, W the delay in samples).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ridelog.recorder.roads import DelayLine
from ridelog.recorder.scenario import Scenario
from ridelog.studies.bounds.accelerometer import S_IN_Y, V_IN_Y, AccelerometerModel
from ridelog.studies.bounds.common import CameraInformation, body_states, information_update, kalman_update, recorded_truth
from ridelog.studies.bounds.pcrlb import ParameterBound, average_bounds
from ridelog.vehicle.derivatives import complex_step
from ridelog.vehicle.discretize import foh_discretize
from ridelog.vehicle.halfcar import HalfCarModel
from ridelog.vehicle.parameters import VehicleParameters

#: The accelerometer rows ẍ1, ẍ2 of the eight-state model (FULL_STATE order: x1, ẋ1, x2, ẋ2, …).
_ACCEL_ROWS = (1, 3)


def full_matrix_derivatives(params: VehicleParameters, names: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray]:
    """(∂A8/∂p (m, 8, 8), ∂B8/∂p (m, 8, 2)) of the eight-state model ṡ = A8 s + B8 x0 (eq 17) with
    respect to the log scale factors p of `names` (λ ∂/∂λ; W_B moves with W_A), by complex step."""
    dA, dB = complex_step(params, tuple(names), lambda model: model.full_state_space)
    scale = np.array([getattr(params, name) for name in names], dtype=float).reshape(-1, 1, 1)
    return dA * scale, dB * scale


@dataclasses.dataclass(frozen=True)
class FullSensitivity:
    """The discrete sensitivity of the half-car's FOH step to p: ∂s[k+1]/∂p = Σ_0 s[k] + Γ0 x0[k] + Γ1 x0[k+1]
    (each (m, 8, ·)), and the accelerometer rows' ∂(ẍ1, ẍ2)/∂p = dA s + dB x0 (rows of eq 17)."""

    sigma0: np.ndarray  # (m, 8, 8)
    gamma0: np.ndarray  # (m, 8, 2)
    gamma1: np.ndarray  # (m, 8, 2)
    dA: np.ndarray  # (m, 8, 8)
    dB: np.ndarray  # (m, 8, 2)

    @classmethod
    def of(cls, params: VehicleParameters, names: tuple[str, ...], dt: float) -> FullSensitivity:
        A8, B8 = HalfCarModel(params).full_state_space
        dA, dB = full_matrix_derivatives(params, names)
        m = len(names)
        n = 8 * (m + 1)
        A_aug, B_aug = np.zeros((n, n)), np.zeros((n, 2))
        A_aug[:8, :8], B_aug[:8] = A8, B8
        for i in range(m):
            rows = slice(8 * (i + 1), 8 * (i + 2))
            A_aug[rows, :8], A_aug[rows, rows], B_aug[rows] = dA[i], A8, dB[i]
        Phi, G0, G1 = foh_discretize(A_aug, B_aug, dt)
        part = lambda M, cols: np.stack([M[8 * (i + 1) : 8 * (i + 2), cols] for i in range(m)])  # noqa: E731
        return cls(part(Phi, slice(0, 8)), part(G0, slice(None)), part(G1, slice(None)), dA, dB)

    def transition_columns(self, s: np.ndarray, x0: np.ndarray) -> np.ndarray:
        """∂s[k+1]/∂p (steps − 1, 8, m) along a true trajectory s (steps, 8) on the road x0 (steps, 2)."""
        out = (np.einsum("iab,kb->kai", self.sigma0, s[:-1]) + np.einsum("iab,kb->kai", self.gamma0, x0[:-1])
               + np.einsum("iab,kb->kai", self.gamma1, x0[1:]))
        return out

    def accelerometer_columns(self, s: np.ndarray, x0: np.ndarray) -> np.ndarray:
        """∂(ẍ1, ẍ2)/∂p (steps, 2, m) at the true s (steps, 8), x0 (steps, 2)."""
        rows = list(_ACCEL_ROWS)
        return np.einsum("iab,kb->kai", self.dA[:, rows], s) + np.einsum("iab,kb->kai", self.dB[:, rows], x0)


def rear_road_speed_slope(scenario: Scenario) -> np.ndarray:
    """∂x02/∂v (steps,) along the log: the rear input of eq (30), x02[k] = (1 − f) r[k − W] + f r[k − W − 1]
    with W + f = D = L/(v Δt) (the recorder's `DelayLine`), moves with the speed by
    ∂x02/∂v = −(D/v) (r[k − W − 1] − r[k − W]), r the true front samples (the run-in's included; before the
    first, the first, as `DelayLine` holds it). At a whole D (f = 0: the rough road's 13.45 m/s, L = 2.69 m,
    1 kHz: D = 200) the interpolation has a kink, and the slope is the mean of its two sides."""
    _, _, front = recorded_truth(scenario)
    delay = DelayLine(scenario.vehicle.wheelbase / (scenario.speed * scenario.dt))
    D, W = delay.whole + delay.frac, delay.whole
    start = front.size - scenario.steps  # the log's first step in `front`
    k = start + np.arange(scenario.steps)
    at = lambda lag: front[np.maximum(k - lag, 0)]  # noqa: E731
    per_sample = at(W + 1) - at(W)  # ∂x02/∂D between the two samples
    if delay.frac == 0.0:  # D on a sample: the interpolation's kink, its two sides averaged
        per_sample = 0.5 * (at(W + 1) - at(W - 1))
    return -(D / scenario.speed) * per_sample


class ParameterAccelerometerModel:
    """`AccelerometerModel` with the log scale factors p of `names` in the state (after y, last) and, with
    `speed_in_delay`, the rear road's dependence on the speed (eq 30's delay L/v) linearised at the truth.

    Both enter the same way: a static state (v, constant; p, constant) with a time-varying column on the
    half-car's rows of the transition (∂s[k+1]/∂v through the rear input, ∂s[k+1]/∂p) and on the
    accelerometer rows; `static` lists those states, the columns their order."""

    def __init__(self, scenario: Scenario, v_sigma: float, names: tuple[str, ...], prior_sigma: float,
                 speed_in_delay: bool = False) -> None:
        self.base = AccelerometerModel(scenario, v_sigma)
        self.names, self.m = tuple(names), len(names)
        self.n = self.base.n
        self.N = self.n + self.m
        self.prior_sigma = float(prior_sigma)
        self.sensitivity = FullSensitivity.of(scenario.vehicle, self.names, scenario.dt)
        b = self.base
        self.speed_in_delay = bool(speed_in_delay and b.road is not None)
        self.static = np.r_[[V_IN_Y] if self.speed_in_delay else [], self.n + np.arange(self.m)].astype(int)
        if V_IN_Y in b.H_cols:  # pragma: no cover - eq (17)'s rows do not read v
            raise AssertionError("the accelerometer rows read v")
        self.cols = np.concatenate((b.H_cols, self.static))  # the columns an accelerometer row reads
        self.g = np.zeros(self.N)  # the road innovation's column (zero for a known road)
        if b.road is not None:
            F, g = b.dense()
            self.g[: self.n] = g
        A8, B8 = HalfCarModel(scenario.vehicle).full_state_space
        _, G0, G1 = foh_discretize(A8, B8, scenario.dt)
        self._rear_in = (G0[:, 1], G1[:, 1], B8[list(_ACCEL_ROWS), 1])  # the rear input's columns of the step, rows

    def static_columns(self, scenario: Scenario, s: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The columns of the static states along a run: on the step (steps − 1, 8, len(static)) and on the
        accelerometer rows (steps, 2, len(static))."""
        S, H = self.sensitivity.transition_columns(s, x0), self.sensitivity.accelerometer_columns(s, x0)
        if self.speed_in_delay:
            slope = rear_road_speed_slope(scenario)
            g0, g1, h = self._rear_in
            Sv = (g0[None, :] * slope[:-1, None] + g1[None, :] * slope[1:, None])[:, :, None]
            S, H = np.concatenate((Sv, S), axis=2), np.concatenate(((h[None, :] * slope[:, None])[:, :, None], H), axis=2)
        return S, H

    # -- the structured transition y ↦ F y (the register a shift) -------------------------------
    def apply(self, X: np.ndarray) -> np.ndarray:
        """F X for X (n, c): the dense rows through G, the register shifted."""
        b = self.base
        if b.road is None:
            return b.Fa @ X
        d = b.Fa.shape[0]
        out = np.empty_like(X)
        out[:d] = b.G @ X[b.dense_rows]
        out[d] = b.road.rho * X[d]
        out[d + 1 :] = X[d:-1]
        return out

    def apply_transpose(self, X: np.ndarray) -> np.ndarray:
        """Fᵀ X for X (n, c)."""
        b = self.base
        if b.road is None:
            return b.Fa.T @ X
        d = b.Fa.shape[0]
        out = np.zeros_like(X)
        out[:d] = b.Fa.T @ X[:d]
        out[d:-1] = X[d + 1 :]
        out[d] += b.road.rho * X[d]
        out[d + b.J] += b.G[:, d:].T @ X[:d]
        return out

    # -- the covariance recursion ------------------------------------------------------------------
    def start(self) -> np.ndarray:
        """The covariance at the log's first step: `AccelerometerModel.log_start` and p's prior."""
        P = np.zeros((self.N, self.N))
        P[: self.n, : self.n] = self.base.log_start()
        P[self.n :, self.n :] = np.eye(self.m) * self.prior_sigma**2
        return P

    def predict(self, P: np.ndarray, S: np.ndarray) -> np.ndarray:
        """F' P F'ᵀ + Q, F' = F_aug + D: F_aug the model's step (p constant), D the static states' columns
        S (8, len(static)) on the half-car's rows: F_aug P F_augᵀ + A S̃ᵀ + S̃ Aᵀ + S̃ P_ss S̃ᵀ, A = F_aug P_·s."""
        n, idx = self.n, self.static
        out = np.empty_like(P)
        out[:n, :n] = self.base.predict(P[:n, :n])
        out[:n, n:] = self.apply(P[:n, n:])
        out[n:, :n] = out[:n, n:].T
        out[n:, n:] = P[n:, n:]
        A = np.vstack((self.apply(P[:n, idx]), P[n:, idx]))  # F_aug P[:, static]
        SA = S @ A.T  # (8, N)
        out[S_IN_Y, :] += SA
        out[:, S_IN_Y] += SA.T
        out[np.ix_(S_IN_Y, S_IN_Y)] += S @ P[np.ix_(idx, idx)] @ S.T
        return out

    def measurement_rows(self, Hp: np.ndarray) -> np.ndarray:
        """The accelerometer rows (2, len(cols)) on `cols`: eq (17)'s rows and biases, then the static states'
        columns (Hp (2, len(static)))."""
        b = self.base
        return np.hstack((b.H[:, b.H_cols], Hp))

    def accelerometer_update(self, P: np.ndarray, Hp: np.ndarray) -> np.ndarray:
        """The Kalman update with both accelerometer samples at a step (rows `measurement_rows`)."""
        return kalman_update(P, self.measurement_rows(Hp), self.cols, self.base.R)

    def backward_predict(self, Y: np.ndarray, S: np.ndarray) -> np.ndarray:
        """The information about y[k] from that about y[k+1] (Y): F'ᵀ (Y⁻¹ + Q)⁻¹ F', Q = q g gᵀ the road's
        innovation (Sherman-Morrison: no inverse of Y, which may be singular), F' as in `predict`."""
        n, idx = self.n, self.static
        if self.base.road is not None:
            Yg = Y @ self.g
            Y = Y - np.outer(Yg, Yg) / (1.0 / self.base.road.q + self.g @ Yg)
        MF = np.empty_like(Y)  # M F': the y columns through F, the p columns as they are, plus M_·S S
        MF[:, :n] = self.apply_transpose(Y[:, :n].T).T
        MF[:, n:] = Y[:, n:]
        MF[:, idx] += Y[:, S_IN_Y] @ S
        out = np.empty_like(Y)
        out[:n, :] = self.apply_transpose(MF[:n, :])
        out[n:, :] = MF[n:, :]
        out[idx, :] += S.T @ MF[S_IN_Y, :]
        return 0.5 * (out + out.T)

    def run(self, scenario: Scenario, s: np.ndarray, x0: np.ndarray, frame_info, smoothed: bool = True) -> ParameterBound:
        """The bound of one run (`scenario`, its seed): its true trajectory s (steps, 8) and road x0 (steps, 2);
        frame_info(k) the camera information (5, 5) at step k (a frame every `frame_every` steps). Blocks
        after each frame."""
        b = self.base
        steps = s.shape[0]
        S_all, Hp_all = self.static_columns(scenario, s, x0)
        frames = list(range(0, steps, b.frame_every))
        P = self.start()
        filtered = []
        for k in range(steps):
            if k:
                P = self.predict(P, S_all[k - 1])
            if k % b.accel_every == 0:
                P = self.accelerometer_update(P, Hp_all[k])
            if k % b.frame_every == 0:
                P = information_update(P, frame_info(k))
                filtered.append(P.copy())
        Pf = np.array(filtered)
        n = self.n
        out = dict(x=Pf[:, :5, :5], p=Pf[:, n:, n:], xp=Pf[:, :5, n:])
        if smoothed:
            Ps = np.empty_like(Pf)
            Y = np.zeros((self.N, self.N))
            i = len(frames) - 1
            for k in range(steps - 1, -1, -1):
                if k < steps - 1:  # Y: the information from the measurements after k, about y[k + 1] …
                    Y = self._measurement_information(Y, k + 1, Hp_all[k + 1], frame_info)
                    Y = self.backward_predict(Y, S_all[k])  # … then about y[k]
                if i >= 0 and frames[i] == k:
                    Pk = Pf[i]
                    Ps[i] = np.linalg.solve(np.eye(self.N) + Pk @ Y, Pk)
                    Ps[i] = 0.5 * (Ps[i] + Ps[i].T)
                    i -= 1
            out.update(smoothed_x=Ps[:, :5, :5], smoothed_p=Ps[:, n:, n:])
        return ParameterBound(**out)

    def _measurement_information(self, Y: np.ndarray, k: int, Hp: np.ndarray, frame_info) -> np.ndarray:
        """Y plus the information of the measurements at step k (accelerometers, camera)."""
        b = self.base
        Y = Y.copy()
        if k % b.accel_every == 0:
            H, c = self.measurement_rows(Hp), self.cols
            Y[np.ix_(c, c)] += H.T @ np.linalg.solve(b.R, H)
        if k % b.frame_every == 0:
            Y[:5, :5] += frame_info(k)
        return Y


def accelerometer_parameter_bound(
    scenarios: list[Scenario], frame_steps: np.ndarray, v_sigma: float, names: tuple[str, ...], prior_sigma: float,
    smoothed: bool = True, speed_in_delay: bool = True,
) -> ParameterBound:
    """The bound (causal and whole-log) of each run's log with `names` unknown, averaged over runs: body
    blocks (frames, 5, 5) at the frames `frame_steps` (internal steps, a subset of the camera's frames),
    p's (frames, m, m). One scenario per run (its seed gives its road and truth, the camera linearised
    at the true body state). `speed_in_delay`: eq (30)'s delay L/v depends on v, as in the data (the delay
    between the wheels' roads then measures v to tens of micrometres a second: docs/kinetic-full.md,
    "The bound's delay"); False holds it at the true speed (a reference, not the data's model)."""
    sc = scenarios[0]
    model = ParameterAccelerometerModel(sc, v_sigma, names, prior_sigma, speed_in_delay)
    camera = CameraInformation.of(sc)
    frames = np.asarray(frame_steps, dtype=int) // model.base.frame_every
    parts = []
    for scenario in scenarios:
        s, x0, _ = recorded_truth(scenario)
        body = body_states(s, scenario.speed)  # the truth at every step

        def info(k: int, body=body) -> np.ndarray:
            return camera(body[k][None, :], k * sc.dt)

        parts.append(model.run(scenario, s, x0, info, smoothed).at(frames))
    return average_bounds(parts)


__all__ = ["FullSensitivity", "ParameterAccelerometerModel", "accelerometer_parameter_bound", "full_matrix_derivatives",
           "rear_road_speed_slope"]
