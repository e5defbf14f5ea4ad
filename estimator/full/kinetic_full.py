"""`kinetic-full`: the kinetic IEKF on the whole model (`estimator.full.model`): the half-car's eight
states, v, the accelerometer biases and the road under each wheel in the state, the wheel
accelerometers as 1 kHz measurements of eq (17) and the camera of eq (28) as the iterated update at
each frame.

Fed the raw accelerometer samples (`wheel_input = "accelerations"`): `propagate(times, accel)` with
accel (n, 2), front and rear [m/s²]. Between frames the model is linear and time-invariant at the
speed v̂ of the last frame (rounded to `speed_step`), so a run of evenly spaced samples is one
precomputed step (`full_tables`, `full_kernels.interval_pass` / `combine_interval`): a few hundred
flops a sample and one small dense combination per frame. Anything else (the first sample, uneven
or missing samples, a frame between samples) goes sample by sample through the same model.

With `delay = "register"` (`road_register`) the rear road is read from a register of front-road knots
in the state: the model is periodic in the sample phase, so the samples go through the compiled
register filter (`full_kernels.register_pass`) on the sample grid (the first sample's spacing from the
start time); a frame steps the state to its nearest sample of the grid, a missing sample is a step
without an update.

With `wheel_state` (the settings), the log's /wheel/state rows too (`Estimator.wheel_states`: the
engine passes (n, 6), the accelerometers then (x1, ẋ1, x2, ẋ2) at the union of the channels' times):
each row a linear measurement of those four states (`FullModel.wheel_state_rows`) in the same sample
update as the accelerometers, with the paper's variance c |x| (Section 4.1) evaluated at the measured
value (`wheel_state_variance`). The variance changes every sample, so those runs go through the compiled
sample-by-sample filter (`full_kernels.sample_pass`), not the interval tables (docs/kinetic-full.md).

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
from ridelog.estimator.full.config import KineticFullConfig
from ridelog.estimator.full.kernels import combine_interval, interval_pass, register_pass, sample_pass
from ridelog.estimator.full.model import FullModel
from ridelog.estimator.full.register import CORE, PhaseSet, RegisterModel
from ridelog.estimator.full.tables import IntervalTable, interval_table

#: The states reported beside the body, by name.
REPORTED = ("x1", "x1_dot", "x2", "x2_dot", "bias_front", "bias_rear", "road_front", "road_rear")
_TIME_EPS = 1e-12
#: Discretisations and interval tables by (model, model speed, dt in ns[, steps]), shared by every
#: filter of the process (a study builds a new filter per run); the oldest dropped beyond the bound.
_DISCRETE: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
_TABLES: dict[tuple, IntervalTable] = {}
_PHASES: dict[tuple, PhaseSet] = {}
_STATIONARY: dict[tuple, np.ndarray] = {}
#: The register's stationary law: its covariance run this long from the road's law with the car at rest [s].
_RUN_IN = 3.0
_CACHE_ENTRIES = 256


def wheel_state_variance(x_w: np.ndarray, ratio: np.ndarray) -> np.ndarray:
    """The variance c |x| of each wheel-state value (Section 4.1), at the measured values x_w (..., 4),
    and at least 3c² (at |x| < 3c the uniform error's half-width √(3c|x|) is beyond |x| itself)."""
    c = np.asarray(ratio, dtype=float)
    return c * np.maximum(np.abs(x_w), 3.0 * c)


def _bound(cache: dict) -> None:
    while len(cache) > _CACHE_ENTRIES:
        cache.pop(next(iter(cache)))


@dataclass
class FullFrameReport(FrameReport):
    """A FrameReport with the wheel, bias and road estimates: name → (value, σ)."""

    states: dict[str, tuple[float, float]] = field(default_factory=dict)


class KineticFull(Estimator):
    """The kinetic IEKF on the whole model, fed by the wheel accelerometers."""

    name = "kinetic-full"
    settings_table = "kinetic_full"
    #: What the engine passes to `propagate`: the raw accelerometer samples (n, 2), not x_w.
    wheel_input = ACCELERATIONS
    reported_states = REPORTED

    def __init__(self, config: KineticFullConfig | None = None) -> None:
        self.config = config if config is not None else KineticFullConfig()
        self.model: FullModel | RegisterModel = self.config.model()
        #: the rear road from the knot register (`road_register`): the sample-grid path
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
        if times.size == 0:
            return
        if times[0] <= self.t + _TIME_EPS:  # samples at the state's time: an update only
            at_state = times <= self.t + _TIME_EPS
            for j in np.flatnonzero(at_state).tolist():
                self._update_sample(accel[j])
            times, accel = times[~at_state], accel[~at_state]
            if times.size == 0:
                return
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
        if frame.t > self.t + _TIME_EPS:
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
        hit = _DISCRETE.get(key)
        if hit is None:
            hit = _DISCRETE[key] = self.model.discretize(key[1], dt)
            _bound(_DISCRETE)
        return hit

    def table(self, dt: float, steps: int) -> IntervalTable:
        """The interval table of `steps` samples dt apart at the model speed (cached, shared)."""
        key = (self.model, self.model_speed(), round(dt * 1e9), steps)
        hit = _TABLES.get(key)
        if hit is None:
            Phi, Qd = self.discrete(dt)
            hit = _TABLES[key] = interval_table(Phi, Qd, self.model.accelerometer_rows,
                                                self.model.accelerometer_variance(dt), steps)
            _bound(_TABLES)
        return hit

    # -- steps ---------------------------------------------------------------------------------------
    def _interval(self, dt: float, accel: np.ndarray) -> None:
        tab = self.table(dt, accel.shape[0])
        b, eta = interval_pass(tab.Phi, tab.H, tab.gains, tab.weights, np.ascontiguousarray(accel))
        self.x, self.P = combine_interval(tab.A, tab.C, tab.J, tab.J_factor, b, eta, self.x, self.P)

    def _samples(self, dt: float, y: np.ndarray) -> None:
        """Evenly spaced samples y (steps, 6) with wheel states: the compiled sample-by-sample filter."""
        Phi, Qd = self.discrete(dt)
        r = np.empty_like(y)
        r[:, :2] = self.model.accelerometer_variance(dt)
        r[:, 2:] = wheel_state_variance(y[:, 2:], self._wheel_ratio)
        self.x, self.P = sample_pass(Phi, Qd, self._rows_with_states, r, np.ascontiguousarray(y), self.x, self.P)

    def _predict(self, dt: float) -> None:
        if dt <= _TIME_EPS:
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
            phases, p = self._register_phases(), self._phase
            rows = np.zeros((len(REPORTED), self.x.size))  # the state and any static states after it
            rows[np.arange(7), (0, 1, 2, 3, 9, 10, 11)] = 1.0
            rows[7, :CORE] = phases.rear_c[p]
            np.add.at(rows[7], self._slots(phases.H_knots[p]), phases.rear_k[p])
            return rows
        if not hasattr(self, "_rows_reported"):
            names, eye = self.layout.names, np.eye(self.layout.size)
            self._rows_reported = np.array([eye[names.index(n)] for n in REPORTED[:7]] + [self.model.road_rows[1]])
        return self._rows_reported


    def _reported_variances(self, rows: np.ndarray) -> np.ndarray:
        """diag(rows P rowsᵀ); the register's rows read a few columns (the core's and two knots): on those alone."""
        if not self.register:
            return np.einsum("ij,jk,ik->i", rows, self.P, rows)
        cols = np.flatnonzero(np.any(rows != 0.0, axis=0))
        R = rows[:, cols]
        return np.einsum("ij,jk,ik->i", R, self.P[np.ix_(cols, cols)], R)

    # -- the knot register (delay = "register") ---------------------------------------------------------
    def _slots(self, knots: np.ndarray) -> np.ndarray:
        """The physical columns of logical knots (the ring buffer from its head)."""
        return CORE + (self._head + np.asarray(knots)) % self.layout.knots

    def logical_order(self) -> np.ndarray:
        """The physical indices of the logical state (core, then knots g_0 … g_K−1)."""
        return np.r_[np.arange(CORE), self._slots(np.arange(self.layout.knots))]

    def _speed_sigma(self) -> float:
        """σ_v rounded to a quarter octave (the phases' key)."""
        sv = self.config.initial_sigma[4] if self.P is None else float(np.sqrt(max(self.P[self.layout.v, self.layout.v], 1e-24)))
        return 2.0 ** (round(np.log2(max(sv, 1e-12)) * 4) / 4)

    def phase_key(self) -> tuple[float, float]:
        """(model speed, σ_v rounded) the register's periodic model is evaluated at now."""
        return self.model_speed(), self._speed_sigma()

    def _register_phases(self) -> PhaseSet:
        """The periodic model at `phase_key` (cached, shared)."""
        v, speed_sigma = self.phase_key()
        key = (self.model, v, round(self._sample_dt * 1e9), speed_sigma)
        hit = _PHASES.get(key)
        if hit is None:
            hit = _PHASES[key] = self.model.phases(key[1], self._sample_dt, key[3])
            _bound(_PHASES)
        return hit

    def _register_stationary(self) -> np.ndarray:
        """The stationary law of the car and the register at phase 0, in logical order (cached): the road's
        law (`RegisterModel.register_covariance`) with the car at rest, run through whole knot periods."""
        dt, v = self._sample_dt, self.model_speed()
        key = (self.model, v, round(dt * 1e9), self._speed_sigma())
        hit = _STATIONARY.get(key)
        if hit is None:
            phases = self._register_phases()
            m = phases.spacing
            steps = int(np.ceil(_RUN_IN / dt / m)) * m
            P = self.model.register_covariance(v, dt, key[3])
            x, P, head, _ = self._run(phases, np.array([steps]), np.full((1, 2), np.nan), np.zeros(P.shape[0]), P, 0, 0)
            K = self.layout.knots
            order = np.r_[np.arange(CORE), CORE + (head + np.arange(K)) % K]
            hit = _STATIONARY[key] = P[np.ix_(order, order)]
            _bound(_STATIONARY)
        return hit

    def _run(self, phases: PhaseSet, steps, y, x, P, head, phase):
        y = np.ascontiguousarray(y, dtype=float)
        white = np.empty_like(y)
        out = register_pass(phases.F_cc, phases.F_k, phases.F_knots, phases.Q_cc, phases.H_c, phases.H_k, phases.H_knots,
                            phases.shift, self.model.noise.accel_density**2 / self._sample_dt, np.asarray(steps, dtype=np.int64),
                            y, np.ascontiguousarray(x), np.ascontiguousarray(P), head, phase, self.layout.knots, white,
                            phases.dF_cols, phases.dF_coef, phases.dH_cols, phases.dH_coef, phases.speed, phases.carries_speed)
        self.accelerometer_innovations(white)
        return out

    def accelerometer_innovations(self, white: np.ndarray) -> None:
        """The register filter's whitened accelerometer innovations ν/√s of its last pass (rows, 2; NaN where
        a channel had no sample): nothing here; a subclass may keep them (kinetic-full-adaptive's cost)."""

    def _register_samples(self, times: np.ndarray, accel: np.ndarray) -> None:
        """The samples (and frames: NaN rows) on the sample grid: each at its nearest grid index, after as many
        steps of the model as the grid has samples since the state's; one at the state's index is an update."""
        if times.size == 0:
            return
        if not self._grid:  # the grid's spacing from the first samples (1 ms until then)
            self._grid = True
            spacing = float(times[0] - self.t) if times[0] > self.t + _TIME_EPS else (
                float(times[1] - times[0]) if times.size > 1 else self._sample_dt)
            if abs(spacing - self._sample_dt) > 1e-9 and spacing > _TIME_EPS:
                self._sample_dt = spacing
                self.layout = self.model.layout(spacing)
                self.x = np.concatenate((self.x[:CORE], np.zeros(self.layout.knots)))
                self.P = None
                self.P = self.initial_covariance()
        k = np.rint((times - self._grid_t0) / self._sample_dt).astype(np.int64)
        k = np.maximum.accumulate(np.maximum(k, self._k))
        steps = np.diff(np.r_[self._k, k])
        self.x, self.P, self._head, self._phase = self._run(self._register_phases(), steps, accel, self.x, self.P,
                                                            self._head, self._phase)
        self._k = int(k[-1])
        self.t = max(self.t, float(times[-1]))


__all__ = ["FullFrameReport", "KineticFull"]
