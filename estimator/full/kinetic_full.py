"""`kinetic-full`: the kinetic IEKF on the whole model (`estimator.full.model`): the half-car's eight
states, v, the accelerometer biases and the road under each wheel in the state, the wheel
accelerometers as 1 kHz measurements of eq (17) and the camera of eq (28) as the iterated update at
each frame.

Fed the raw accelerometer samples (`wheel_input = "accelerations"`): `propagate(times, accel)` with
accel (n, 2), front and rear [m/s²]. Between frames the model is linear and time-invariant at the
speed v̂ of the last frame (rounded to `speed_step`), so a run of evenly spaced samples is one
precomputed step (`tables`, `kernels.interval_pass` / `combine_interval`): a few hundred
flops a sample and one small dense combination per frame. Anything else (the first sample, uneven
or missing samples, a frame between samples) goes sample by sample through the same model.

With `delay = "register"` (`register`) the rear road is read from a register of front-road knots
in the state: the model is periodic in the sample phase, so the samples go through the compiled
register filter (`register_kernels.register_pass`) on the sample grid (the first sample's spacing from the
start time); a frame steps the state to its nearest sample of the grid, a missing sample is a step
without an update (`register_path.RegisterPath`, this filter's methods for it).

With `wheel_state` (the settings), the log's /wheel/state rows too (`Estimator.wheel_states`: the
engine passes (n, 6), the accelerometers then (x1, ẋ1, x2, ẋ2) at the union of the channels' times):
each row a linear measurement of those four states (`FullModel.wheel_state_rows`) in the same sample
update as the accelerometers, with the paper's variance c |x| (Section 4.1) evaluated at the measured
value (`wheel_state_variance`). The variance changes every sample, so those runs go through the compiled
sample-by-sample filter (`kernels.sample_pass`), not the interval tables (docs/kinetic-full.md).

Reports the body block like every estimator (x, P of (x_c, ẋ_c, θ, θ̇, v)) and, in
`FullFrameReport.states`, the wheels, biases and roads with their σ.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ridelog.estimator.base import ACCELERATIONS, CameraModel, Estimator, FrameReport, LandmarkMap, Observation
from ridelog.estimator.core.divergence import NisWatch
from ridelog.estimator.core.kernels import CameraArgs, IterationSettings, camera_iterated_update, lift_marginal_update
from ridelog.estimator.core.observations import LandmarkSelector
from ridelog.estimator.full import caches
from ridelog.estimator.full import kernels as full_kernels
from ridelog.estimator.full.config import KineticFullConfig
from ridelog.estimator.full.indices import BIAS_FRONT, BIAS_REAR, ROAD_FRONT, WHEEL
from ridelog.estimator.full.model import FullModel
from ridelog.estimator.full.register import RegisterModel
from ridelog.estimator.full.register_path import TIME_EPS, RegisterPath
from ridelog.estimator.full.tables import IntervalTable, interval_table

#: The states reported beside the body, by name: the first seven are states of either layout (`_REPORTED_STATES`),
#: the rear road a row through the delay model.
REPORTED = ("x1", "x1_dot", "x2", "x2_dot", "bias_front", "bias_rear", "road_front", "road_rear")
_REPORTED_STATES = (*WHEEL, BIAS_FRONT, BIAS_REAR, ROAD_FRONT)


def wheel_state_variance(x_w: np.ndarray, ratio: np.ndarray) -> np.ndarray:
    """The variance c |x| of each wheel-state value (Section 4.1), at the measured values x_w (..., 4),
    and at least 3c² (at |x| < 3c the uniform error's half-width √(3c|x|) is beyond |x| itself)."""
    c = np.asarray(ratio, dtype=float)
    return c * np.maximum(np.abs(x_w), 3.0 * c)


@dataclass
class FullFrameReport(FrameReport):
    """A FrameReport with the wheel, bias and road estimates: name → (value, σ)."""

    states: dict[str, tuple[float, float]] = field(default_factory=dict)


class KineticFull(RegisterPath, Estimator):
    """The kinetic IEKF on the whole model, fed by the wheel accelerometers."""

    name = "kinetic-full"
    settings_table = "kinetic_full"
    #: What the engine passes to `propagate`: the raw accelerometer samples (n, 2), not x_w.
    wheel_input = ACCELERATIONS
    reported_states = REPORTED

    def __init__(self, config: KineticFullConfig | None = None) -> None:
        self.config = config if config is not None else KineticFullConfig()
        self.model: FullModel | RegisterModel = self.config.model()
        #: the rear road from the knot register (`register`): the sample-grid path (`register_path`)
        self.register = isinstance(self.model, RegisterModel)
        self.layout = self.model.layout(1e-3) if self.register else self.model.layout
        #: the /wheel/state rows as measurements too (`Estimator.wheel_states`): propagate takes (n, 6)
        self.wheel_states = bool(self.config.wheel_state)
        self._wheel_ratio = np.asarray(self.config.wheel_state_variance_ratio, dtype=float)
        if not self.register:
            self._rows_with_states = np.vstack((self.model.accelerometer_rows, self.model.wheel_state_rows))

    @classmethod
    def from_settings(cls, settings) -> KineticFull:
        """From the settings' `kinetic_full` table (the defaults if the settings have none)."""
        return cls(getattr(settings, cls.settings_table, None))

    # -- Estimator interface -----------------------------------------------------------------
    def start(self, landmarks: LandmarkMap, camera: CameraModel, t0: float) -> None:
        cfg, lay = self.config, self.layout
        self.landmarks, self.camera = landmarks, camera
        self._selector = LandmarkSelector(landmarks)
        self._rows = np.ascontiguousarray(landmarks.positions - np.array([camera.cg_height, 0.0, 0.0]), dtype=float)
        px, py = camera.geometry.pixel_pitch
        self._r_xy = np.array([(cfg.pixel_sigma * px) ** 2, (cfg.pixel_sigma * py) ** 2])
        g = camera.geometry
        self._camera_args = CameraArgs(float(g.focal_length), float(g.d0), float(g.l))
        self._iteration = IterationSettings(int(cfg.max_iterations), float(cfg.tolerance))
        self.t = float(t0)
        self.x = np.zeros(lay.size)
        self.x[lay.body] = cfg.initial_state
        self._v_model: float | None = None
        self._body = np.asarray(lay.body, dtype=np.int64)
        self._body_block = np.ix_(lay.body, lay.body)
        self._sample_dt = 1e-3  # the accelerometers' sample interval, from the samples' spacing
        if self.register:  # the sample grid: index k at t0 + k Δt, the ring's head and the sample phase
            self._k, self._head, self._phase, self._grid, self._grid_t0 = 0, 0, 0, False, self.t
            self.P = None
        self.P = self.initial_covariance()
        self.diverged = False
        self._nis = NisWatch()

    def initial_covariance(self) -> np.ndarray:
        """The wheels and roads at their stationary law under the road prior (at the initial speed);
        the body and v from the settings, the biases from `bias_sigma`; independent blocks."""
        cfg, lay = self.config, self.layout
        if self.register:
            P = self._register_stationary().copy()
        else:
            P = self.model.stationary_covariance(self.model_speed(), self._sample_dt)
        body = lay.body
        P[body, :] = 0.0
        P[:, body] = 0.0
        P[body, body] = np.square(cfg.initial_sigma)
        P[lay.bias, lay.bias] = np.eye(2) * cfg.bias_sigma**2
        return P

    def propagate(self, times: np.ndarray, accel: np.ndarray) -> None:
        """Through the accelerometer samples accel (n, 2) at increasing times (n,), in time order; with
        `wheel_states`, (n, 6): the accelerometers then the wheel states (x1, ẋ1, x2, ẋ2), NaN where missing."""
        times = np.asarray(times, dtype=float)
        accel = np.asarray(accel, dtype=float)
        accel = accel.reshape(times.size, -1) if accel.size else accel.reshape(0, 2)
        if self.register:
            self._register_samples(times, accel[:, :2])
            return
        if not self.wheel_states or accel.shape[1] != 6:
            accel = accel[:, :2].reshape(-1, 2)
        times, accel = self._update_at_state(times, accel)
        if times.size:
            self._propagate_samples(times, accel)

    def _update_at_state(self, times: np.ndarray, accel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The samples at the state's time, an update only; returns the others."""
        if times.size == 0 or times[0] > self.t + TIME_EPS:
            return times, accel
        at_state = times <= self.t + TIME_EPS
        for j in np.flatnonzero(at_state).tolist():
            self._update_sample(accel[j])
        return times[~at_state], accel[~at_state]

    def _propagate_samples(self, times: np.ndarray, accel: np.ndarray) -> None:
        """Samples after the state's time: an evenly spaced run through a compiled pass (with wheel states the
        sample-by-sample filter, else the interval table), anything else sample by sample."""
        dt = float(times[0] - self.t)
        self._sample_dt = dt
        steps = np.diff(np.concatenate(([self.t], times)))
        even = bool(np.all(np.abs(steps - dt) < 1e-9))
        if even and accel.shape[1] == 6 and np.isfinite(accel[:, 2:]).any():
            self._samples(dt, accel)
            self.t = float(times[-1])
            return
        if accel.shape[1] == 6 and not np.isfinite(accel[:, 2:]).any():
            accel = accel[:, :2]  # no wheel state in the run: the accelerometers alone
        if even and accel.shape[1] == 2 and np.isfinite(accel).all():
            self._interval(dt, accel)
            self.t = float(times[-1])
            return
        for t, y in zip(times.tolist(), accel):
            self._predict(t - self.t)
            self.t = t
            self._update_sample(y)

    def update(self, frame: Observation) -> FrameReport:
        if frame.t > self.t + TIME_EPS:
            self._predict(frame.t - self.t)
            self.t = float(frame.t)
        used = self._selector.usable(frame)
        z, rejected = used.z, used.rejected
        if z.size == 0:
            return self._report(frame.t, rejected)
        try:  # the iterated update of eq (28) on the body marginal, lifted to the whole state
            update = camera_iterated_update(self.x[self._body], self.P[self._body_block], z, np.tile(self._r_xy, z.size // 2),
                                            self._rows[used.landmarks], float(frame.t), self._camera_args, self._iteration)
        except (ValueError, ZeroDivisionError):
            self.diverged = True
            return self._report(frame.t, rejected)
        if not update.positive:
            self.diverged = True
            return self._report(frame.t, rejected)
        self.x, self.P = lift_marginal_update(self.x, self.P, self._body, update)
        dof = z.size
        if self._nis.exceeded(float(update.nis), dof):
            self.diverged = True
        report = self._report(frame.t, rejected)
        report.innovation, report.nis, report.dof = update.innovation, float(update.nis), dof
        report.iterations, report.landmarks = int(update.iterations), dof // 2
        report.predicted_xy = update.h.reshape(-1, 2)
        return report

    # -- the model at the current speed ------------------------------------------------------------
    def _model_speed(self, v: float) -> float:
        """v̂ rounded to `speed_step` (and at least one step): the grid the model is evaluated on."""
        step = self.config.speed_step
        return max(step, round(float(v) / step) * step)

    def model_speed(self) -> float:
        """The speed the model is evaluated at: kept while the estimate stays within one `speed_step`
        of it, else moved to the estimate's grid point (so the tables are rebuilt only when v̂ moves)."""
        v = float(self.x[self.layout.v])
        if self._v_model is None or abs(v - self._v_model) > self.config.speed_step:
            self._v_model = self._model_speed(v)
        return self._v_model

    def discrete(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(Φ, Q_d) over dt at the model speed (cached, shared by filters with the same model)."""
        key = (self.model, self.model_speed(), round(dt * 1e9))
        return caches.cached(caches.DISCRETE, key, lambda: self.model.discretize(key[1], dt))

    def table(self, dt: float, steps: int) -> IntervalTable:
        """The interval table of `steps` samples dt apart at the model speed (cached, shared)."""
        key = (self.model, self.model_speed(), round(dt * 1e9), steps)
        return caches.cached(caches.TABLES, key, lambda: interval_table(*self.discrete(dt), self.model.accelerometer_rows,
                                                                       self.model.accelerometer_variance(dt), steps))

    # -- steps ---------------------------------------------------------------------------------------
    def _interval(self, dt: float, accel: np.ndarray) -> None:
        tab = self.table(dt, accel.shape[0])
        b, eta = full_kernels.interval_pass(tab, np.ascontiguousarray(accel))
        self.x, self.P = full_kernels.combine_interval(tab, b, eta, self.x, self.P)

    def _samples(self, dt: float, y: np.ndarray) -> None:
        """Evenly spaced samples y (steps, 6) with wheel states: the compiled sample-by-sample filter."""
        Phi, Qd = self.discrete(dt)
        r = np.empty_like(y)
        r[:, :2] = self.model.accelerometer_variance(dt)
        r[:, 2:] = wheel_state_variance(y[:, 2:], self._wheel_ratio)
        model, samples = full_kernels.SampleModel(Phi, Qd, self._rows_with_states), full_kernels.Samples(np.ascontiguousarray(y), r)
        self.x, self.P = full_kernels.sample_pass(model, samples, self.x, self.P)

    def _predict(self, dt: float) -> None:
        if dt <= TIME_EPS:
            return
        if self.register:
            self._register_samples(np.array([self.t + dt]), np.full((1, 2), np.nan))
            return
        Phi, Qd = self.discrete(dt)
        P = Phi @ self.P @ Phi.T + Qd
        self.x, self.P = Phi @ self.x, 0.5 * (P + P.T)

    def _update_sample(self, y: np.ndarray) -> None:
        """One accelerometer sample (either channel may be missing: NaN); its variance N² / Δt with Δt
        the samples' spacing (1 ms before the first regular run). With 6 values, the wheel states
        (x1, ẋ1, x2, ẋ2) after them, each of variance c |x| (`wheel_state_variance`)."""
        ok = np.isfinite(y)
        if not ok.any():
            return
        dt = self._sample_dt
        r = np.full(y.shape, self.model.accelerometer_variance(dt))
        if y.size == 6:
            H = self._rows_with_states[ok]
            r[2:] = wheel_state_variance(y[2:], self._wheel_ratio)
        else:
            H = self.model.accelerometer_rows[ok]
        R = np.diag(r[ok])
        S = H @ self.P @ H.T + R
        K = np.linalg.solve(S, H @ self.P).T
        I_KH = np.eye(self.layout.size) - K @ H
        P = I_KH @ self.P @ I_KH.T + K @ R @ K.T
        self.x = self.x + K @ (y[ok] - H @ self.x)
        self.P = 0.5 * (P + P.T)

    # -- reports ---------------------------------------------------------------------------------------
    def _report(self, t: float, rejected: int) -> FullFrameReport:
        body = self.layout.body
        report = FullFrameReport(t=t, x=self.x[body], P=self.P[self._body_block], rejected=rejected,
                                 diverged=self.diverged)
        rows = self._reported_rows()
        values, variances = rows @ self.x, self._reported_variances(rows)
        for name, value, var in zip(REPORTED, values.tolist(), variances.tolist()):
            report.states[name] = (value, float(np.sqrt(max(var, 0.0))))
        return report

    def _reported_rows(self) -> np.ndarray:
        """The rows giving the REPORTED states from the state (the rear road through the delay model)."""
        if self.register:
            rows = np.zeros((len(REPORTED), self.x.size))  # the state and any static states after it
            rows[np.arange(7), _REPORTED_STATES] = 1.0
            self._register_rear_row(rows[7])
            return rows
        if not hasattr(self, "_rows_reported"):
            self._rows_reported = np.vstack((np.eye(self.layout.size)[list(_REPORTED_STATES)], self.model.road_rows[1]))
        return self._rows_reported

    def _reported_variances(self, rows: np.ndarray) -> np.ndarray:
        """diag(rows P rowsᵀ); the register's rows read a few columns (the core's and two knots): on those alone."""
        if not self.register:
            return np.einsum("ij,jk,ik->i", rows, self.P, rows)
        cols = np.flatnonzero(np.any(rows != 0.0, axis=0))
        R = rows[:, cols]
        return np.einsum("ij,jk,ik->i", R, self.P[np.ix_(cols, cols)], R)


__all__ = ["FullFrameReport", "KineticFull"]
