"""The drift-free integrator's discretisation and filter are scipy.signal's, bit for bit, without scipy.signal."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import cont2discrete, lfilter

from ridelog.replay.wheel_motion import DriftFreeIntegrator, _digital, _lfilter


def _den(corner_hz: float) -> list[float]:
    w = 2.0 * math.pi * corner_hz
    return [1.0, 2.0 * w, 2.0 * w**2, w**3]


@pytest.mark.parametrize("corner_hz", [0.05, 0.2, 0.5, 1.0, 3.7, 20.0])
@pytest.mark.parametrize("dt", [1e-4, 1e-3, 2.5e-3, 0.01])
@pytest.mark.parametrize("num", [[1.0, 0.0], [1.0, 0.0, 0.0]])
def test_bilinear_coefficients_are_cont2discrete_bit_for_bit(corner_hz, dt, num):
    b, a, _ = cont2discrete((num, _den(corner_hz)), dt, method="bilinear")
    ours = _digital(num, _den(corner_hz), dt)
    assert ours[0].tobytes() == np.ravel(b).tobytes()
    assert ours[1].tobytes() == np.ravel(a).tobytes()


@pytest.mark.parametrize("corner_hz, dt", [(0.2, 1e-3), (0.5, 2e-3), (5.0, 1e-4)])
def test_filter_is_lfilter_bit_for_bit_across_batches(corner_hz, dt):
    rng = np.random.default_rng(7)
    x = rng.normal(0.0, 3.0, 5000) + 0.2
    for num in ([1.0, 0.0], [1.0, 0.0, 0.0]):
        ba = _digital(num, _den(corner_hz), dt)
        z_ref = z_ours = np.zeros(3)
        for part in np.array_split(x, [1, 17, 1000, 1001, 4000]):
            y_ref, z_ref = lfilter(*ba, part, zi=z_ref)
            y_ours, z_ours = _lfilter(ba, part, z_ours)
            assert y_ours.tobytes() == y_ref.tobytes()
            assert z_ours.tobytes() == z_ref.tobytes()


def test_empty_batch_keeps_the_state():
    ba = _digital([1.0, 0.0], _den(0.5), 1e-3)
    _, z = _lfilter(ba, np.array([0.3, -1.0]), np.zeros(3))
    y, z_after = _lfilter(ba, np.empty(0), z)
    assert y.size == 0 and z_after.tobytes() == z.tobytes()


def test_integrator_holds_non_finite_samples():
    integ = DriftFreeIntegrator(0.5, 1e-3)
    x, v = integ.process(np.array([1.0, np.nan, 2.0, np.inf]))
    ref = DriftFreeIntegrator(0.5, 1e-3)
    x_ref, v_ref = ref.process(np.array([1.0, 1.0, 2.0, 2.0]))
    assert integ.rejected == 2
    assert x.tobytes() == x_ref.tobytes() and v.tobytes() == v_ref.tobytes()
