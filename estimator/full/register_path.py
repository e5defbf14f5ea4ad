"""The sample-grid path of `kinetic-full` with `delay = "register"` (`KineticFull`'s part for it, `RegisterPath`).

The rear road is read from a register of front-road knots in the state (`register`): the model is periodic in
the sample phase, so the samples go through the compiled register filter (`register_kernels.register_pass`) on the
sample grid (the first sample's spacing from the start time); a frame steps the state to its nearest sample of
the grid, a missing sample is a step without an update. The state is physical: the core, the knots in a ring
buffer from its head, then any static states (`logical_order` gives the logical order).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from ridelog.estimator.full import caches
from ridelog.estimator.full.indices import CORE
from ridelog.estimator.full.register_kernels import AccelerometerRows, RegisterState, RegisterTables, register_pass

if TYPE_CHECKING:
    from ridelog.estimator.full.config import KineticFullConfig
    from ridelog.estimator.full.register import PhaseSet, RegisterLayout, RegisterModel

#: Times this close are one instant [s].
TIME_EPS = 1e-12
#: The register's stationary law: its covariance run this long from the road's law with the car at rest [s].
_RUN_IN = 3.0


class RegisterPath:
    """The register's methods of `KineticFull` (module docstring). The grid: index k at t0 + k Δt (`_grid_t0`,
    `_sample_dt`), the state's `_k`, the ring's `_head` and the sample `_phase`."""

    config: KineticFullConfig
    model: RegisterModel
    layout: RegisterLayout
    x: np.ndarray
    P: np.ndarray | None
    t: float
    _sample_dt: float
    _k: int
    _head: int
    _phase: int
    _grid: bool
    _grid_t0: float
    model_speed: Callable[[], float]  # KineticFull's
    initial_covariance: Callable[[], np.ndarray]

    def _slots(self, knots: np.ndarray) -> np.ndarray:
        """The physical columns of logical knots (the ring buffer from its head)."""
        return CORE + (self._head + np.asarray(knots)) % self.layout.knots

    def logical_order(self) -> np.ndarray:
        """The physical indices of the logical state (core, then knots g_0 … g_K−1)."""
        return np.r_[np.arange(CORE), self._slots(np.arange(self.layout.knots))]

    def _register_rear_row(self, row: np.ndarray) -> None:
        """row (physical, zero) ← the rear road's row x02 at the state's phase (the core's part, two knots)."""
        phases, p = self._register_phases(), self._phase
        row[:CORE] = phases.rear_c[p]
        np.add.at(row, self._slots(phases.H_knots[p]), phases.rear_k[p])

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
        return caches.cached(caches.PHASES, key, lambda: self.model.phases(v, self._sample_dt, speed_sigma))

    def _register_stationary(self) -> np.ndarray:
        """The stationary law of the car and the register at phase 0, in logical order (cached): the road's
        law (`RegisterModel.register_covariance`) with the car at rest, run through whole knot periods."""
        dt, v = self._sample_dt, self.model_speed()
        key = (self.model, v, round(dt * 1e9), self._speed_sigma())
        return caches.cached(caches.STATIONARY, key, lambda: self._run_in(v, dt, key[3]))

    def _run_in(self, v: float, dt: float, speed_sigma: float) -> np.ndarray:
        """`_register_stationary`'s law, computed."""
        phases = self._register_phases()
        m = phases.spacing
        steps = int(np.ceil(_RUN_IN / dt / m)) * m
        P = self.model.register_covariance(v, dt, speed_sigma)
        start = RegisterState(np.zeros(P.shape[0]), P, 0, 0)
        _, P, head, _ = self._run(phases, np.array([steps]), np.full((1, 2), np.nan), start)
        K = self.layout.knots
        order = np.r_[np.arange(CORE), CORE + (head + np.arange(K)) % K]
        return P[np.ix_(order, order)]

    def _run(self, phases: PhaseSet, steps: np.ndarray, y: np.ndarray, state: RegisterState) -> RegisterState:
        """The register filter (`register_pass`) from `state` through the rows y, row j after steps[j] steps of the
        model; its whitened innovations to `accelerometer_innovations`. The state's arrays are updated in place."""
        y = np.ascontiguousarray(y, dtype=float)
        rows = AccelerometerRows(np.asarray(steps, dtype=np.int64), y, self.model.noise.accel_density**2 / self._sample_dt,
                                 np.empty_like(y))
        state = RegisterState(np.ascontiguousarray(state.x), np.ascontiguousarray(state.P), state.head, state.phase)
        out = register_pass(RegisterTables.of(phases), state, rows, self.layout.knots)
        self.accelerometer_innovations(rows.white)
        return out

    def accelerometer_innovations(self, white: np.ndarray) -> None:
        """The register filter's whitened accelerometer innovations ν/√s of its last pass (rows, 2; NaN where
        a channel had no sample): nothing here; a subclass may keep them (kinetic-full-adaptive's cost)."""

    def _register_samples(self, times: np.ndarray, accel: np.ndarray) -> None:
        """The samples (and frames: NaN rows) on the sample grid: each at its nearest grid index, after as many
        steps of the model as the grid has samples since the state's; one at the state's index is an update."""
        if times.size == 0:
            return
        if not self._grid:
            self._start_grid(times)
        k = np.rint((times - self._grid_t0) / self._sample_dt).astype(np.int64)
        k = np.maximum.accumulate(np.maximum(k, self._k))
        steps = np.diff(np.r_[self._k, k])
        state = RegisterState(self.x, self.P, self._head, self._phase)
        self.x, self.P, self._head, self._phase = self._run(self._register_phases(), steps, accel, state)
        self._k = int(k[-1])
        self.t = max(self.t, float(times[-1]))

    def _start_grid(self, times: np.ndarray) -> None:
        """The grid's spacing from the first samples (1 ms until then); at another spacing, the register's
        layout at it and the initial law on that layout."""
        self._grid = True
        spacing = float(times[0] - self.t) if times[0] > self.t + TIME_EPS else (
            float(times[1] - times[0]) if times.size > 1 else self._sample_dt)
        if abs(spacing - self._sample_dt) > 1e-9 and spacing > TIME_EPS:
            self._sample_dt = spacing
            self.layout = self.model.layout(spacing)
            self.x = np.concatenate((self.x[:CORE], np.zeros(self.layout.knots)))
            self.P = None
            self.P = self.initial_covariance()


__all__ = ["TIME_EPS", "RegisterPath"]
