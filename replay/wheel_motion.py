"""Wheel motion x_w = (x1, ẋ1, x2, ẋ2) of eq (22) from the wheel accelerometers (Section 3.1).

Integrating an accelerometer twice drifts: a constant bias b grows as b t²/2, and the unknown
initial wheel velocity as v0 t. We integrate through a third-order high-pass (drift-free)
integrator instead of a pure double integral:

    x̂(s) / a(s) = s / D(s),   v̂(s) / a(s) = s² / D(s),   D(s) = s³ + 2ω s² + 2ω² s + ω³

i.e. x̂ = HP(s)·a/s² with HP a third-order Butterworth high-pass at ω = 2π·corner_hz: constant
bias, initial-velocity and initial-position errors all decay instead of growing, at the cost of
attenuating and phase-shifting wheel motion well below the corner (docs/wheel-motion.md). The
filters are discretised with the bilinear (trapezoid) rule and run as direct-form II transposed
IIR filters on batches with their state carried, so the result does not depend on how the samples
are batched. Both steps do, operation for operation, what ``scipy.signal.cont2discrete(...,
method="bilinear")`` and ``scipy.signal.lfilter`` do, so the values are bit-identical to theirs
(tests/test_wheel_motion.py) without importing scipy.signal (it costs more than the whole replay
of a short log).
"""

from __future__ import annotations

import math

import numpy as np

from ridelog.compiled import njit


def _digital(num: list[float], den: list[float], dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(b, a) of the bilinear discretisation of num(s)/den(s) (den monic, len(num) < len(den)), as
    ``scipy.signal.cont2discrete((num, den), dt, method="bilinear")`` computes them: the controllable
    canonical state space (tf2ss), the generalized bilinear transform with alpha = 1/2 (gbt), and
    back to a transfer function through the characteristic polynomials (ss2tf)."""
    from scipy.linalg import solve  # scipy.linalg, not scipy.signal: the estimators import it anyway

    den_c = np.asarray(den, dtype=float)
    if den_c[0] != 1.0 or len(num) >= len(den_c):
        raise ValueError("expected a monic denominator of higher order than the numerator")
    k = len(den_c)
    num_c = np.concatenate((np.zeros(k - len(num)), np.asarray(num, dtype=float)))[np.newaxis, :]
    A = np.r_[-np.array([den_c[1:]]), np.eye(k - 2, k - 1)]
    B = np.eye(k - 1, 1)
    C = num_c[:, 1:] - np.outer(num_c[:, 0], den_c[1:])
    D = num_c[:, :1]
    alpha, n = 0.5, k - 1
    ima = np.eye(n) - alpha * dt * A
    ad = solve(ima, np.eye(n) + (1.0 - alpha) * dt * A)
    bd = solve(ima, dt * B)
    cd = solve(ima.transpose(), C.transpose()).transpose()
    dd = D + alpha * np.dot(C, bd)
    a = np.poly(ad)
    b = np.poly(ad - np.dot(bd, cd)) + (dd[0] - 1) * a
    b, a = np.ravel(b), np.ravel(a)
    return np.ascontiguousarray(b / a[0]), np.ascontiguousarray(a / a[0])  # normalized as lfilter does (a[0] is 1)


@njit(cache=True)
def _iir(b: np.ndarray, a: np.ndarray, x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """y for x through b/a (a[0] == 1, len(a) == len(b) > 1) in direct form II transposed, the state z
    (len(b) - 1) carried in place: scipy.signal.lfilter's recurrence, in its order of operations."""
    n = b.size
    y = np.empty(x.size)
    for k in range(x.size):
        xn = x[k]
        yn = z[0] + b[0] * xn
        for j in range(1, n - 1):
            z[j - 1] = z[j] + xn * b[j] - yn * a[j]
        z[n - 2] = xn * b[n - 1] - yn * a[n - 1]
        y[k] = yn
    return y


def _lfilter(ba: tuple[np.ndarray, np.ndarray], x: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(y, final state) as ``scipy.signal.lfilter(b, a, x, zi=z)`` for a filter `_digital` made."""
    z = np.array(z, dtype=float)
    return _iir(ba[0], ba[1], x, z), z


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
