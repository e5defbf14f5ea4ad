"""Wheel motion x_w = (x1, ẋ1, x2, ẋ2) of eq (22) from the wheel accelerometers (Section 3.1).

Integrating an accelerometer twice drifts: a constant bias b grows as b t²/2, and the unknown
initial wheel velocity as v0 t. We integrate through a third-order high-pass (drift-free)
integrator instead of a pure double integral:

    x̂(s) / a(s) = s / D(s),   v̂(s) / a(s) = s² / D(s),   D(s) = s³ + 2ω s² + 2ω² s + ω³

i.e. x̂ = HP(s)·a/s² with HP a third-order Butterworth high-pass at ω = 2π·corner_hz: constant
bias, initial-velocity and initial-position errors all decay instead of growing, at the cost of
attenuating and phase-shifting wheel motion well below the corner (docs/wheel-motion.md). The
filters are discretised with the bilinear (trapezoid) rule (``scipy.signal.cont2discrete``) and run
as IIR filters (``scipy.signal.lfilter``) on batches with their state carried, so the result does not
depend on how the samples are batched.
"""

from __future__ import annotations

import math

import numpy as np


def _digital(num: list[float], den: list[float], dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(b, a) of the bilinear discretisation of num(s)/den(s)."""
    from scipy.signal import cont2discrete

    b, a, _ = cont2discrete((num, den), dt, method="bilinear")
    return np.ravel(b), np.ravel(a)


def _lfilter(ba: tuple[np.ndarray, np.ndarray], x: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(y, final state) of x through the filter b/a from the state z (kept as it is by an empty batch:
    lfilter does not return it then)."""
    if x.size == 0:
        return np.empty(0), z
    from scipy.signal import lfilter

    return lfilter(ba[0], ba[1], x, zi=z)


class DriftFreeIntegrator:
    """One wheel: accelerometer samples in, (displacement, velocity) out."""

    def __init__(self, corner_hz: float, dt: float) -> None:
        w = 2.0 * math.pi * corner_hz
        den = [1.0, 2.0 * w, 2.0 * w**2, w**3]
        self._x = _digital([1.0, 0.0], den, dt)
        self._v = _digital([1.0, 0.0, 0.0], den, dt)
        self._zx = np.zeros(len(self._x[1]) - 1)
        self._zv = np.zeros(len(self._v[1]) - 1)
        self._last = 0.0
        self.rejected = 0

    def process(self, accel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Displacement and velocity at each sample; a non-finite sample repeats the last good one."""
        accel = np.array(accel, dtype=float)
        bad = ~np.isfinite(accel)
        if bad.any():
            self.rejected += int(bad.sum())
            for i in np.flatnonzero(bad):
                accel[i] = accel[i - 1] if i > 0 else self._last
        if accel.size:
            self._last = accel[-1]
        x, self._zx = _lfilter(self._x, accel, self._zx)
        v, self._zv = _lfilter(self._v, accel, self._zv)
        return x, v


class AccelerometerWheelMotion:
    """x_w from the front and rear accelerometer streams (paired by time)."""

    def __init__(self, corner_hz: float, dt: float) -> None:
        self.front = DriftFreeIntegrator(corner_hz, dt)
        self.rear = DriftFreeIntegrator(corner_hz, dt)

    @property
    def rejected(self) -> int:
        return self.front.rejected + self.rear.rejected

    def process(self, front: np.ndarray, rear: np.ndarray) -> np.ndarray:
        x1, v1 = self.front.process(front)
        x2, v2 = self.rear.process(rear)
        return np.column_stack((x1, v1, x2, v2))


class WheelStateMotion:
    """x_w taken from the paper's noisy wheel-state channel (Section 4.1), NaN rows held."""

    def __init__(self) -> None:
        self._last = np.zeros(4)
        self.rejected = 0

    def process(self, states: np.ndarray) -> np.ndarray:
        """The rows (n, 4), a row with a non-finite value replaced by the last good one before it."""
        states = np.array(states, dtype=float).reshape(-1, 4)
        good = np.isfinite(states).all(axis=1)
        if not good.all():
            self.rejected += int(np.count_nonzero(~good))
            last_good = np.maximum.accumulate(np.where(good, np.arange(good.size), -1))
            held = np.vstack((self._last, states))[last_good + 1]  # index 0: the last row before this batch
            states = np.where(good[:, None], states, held)
        if states.shape[0]:
            self._last = states[-1].copy()
        return states


__all__ = ["AccelerometerWheelMotion", "DriftFreeIntegrator", "WheelStateMotion"]
