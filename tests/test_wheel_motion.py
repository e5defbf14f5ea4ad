"""The drift-free integrator of the wheel accelerometers (replay/wheel_motion.py) against closed forms."""

from __future__ import annotations

import numpy as np
import pytest

from ridelog.replay.wheel_motion import DriftFreeIntegrator


@pytest.mark.parametrize("freq_hz", [3.0, 8.0])
def test_a_sine_well_above_the_corner_is_integrated_twice(freq_hz):
    """a = A sin ωt: in steady state x = A |G| sin(ωt + ∠G) with G(s) = s / D(s) (the module's closed form), and
    far above the 0.2 Hz corner that is the double integral −A/ω² sin ωt to within the high-pass's phase lead."""
    dt, w, amplitude, corner = 1e-3, 2 * np.pi * freq_hz, 5.0, 2 * np.pi * 0.2
    t = np.arange(0, 20.0, dt)
    x, v = DriftFreeIntegrator(0.2, dt).process(amplitude * np.sin(w * t))
    s = 1j * w
    D = s**3 + 2 * corner * s**2 + 2 * corner**2 * s + corner**3
    tail = t > 15.0
    for got, G in ((x, s / D), (v, s**2 / D)):
        want = amplitude * np.abs(G) * np.sin(w * t[tail] + np.angle(G))
        np.testing.assert_allclose(got[tail], want, atol=0.005 * amplitude * np.abs(G))
    np.testing.assert_allclose(x[tail], -amplitude / w**2 * np.sin(w * t[tail]), atol=0.2 * amplitude / w**2)


def test_a_constant_bias_decays_instead_of_growing():
    """A double integral of a bias b grows as b t²/2; the high-passed one returns to zero."""
    dt = 1e-3
    x, v = DriftFreeIntegrator(0.5, dt).process(np.full(int(30 / dt), 0.3))
    assert abs(x[-1]) < 1e-4 and abs(v[-1]) < 1e-4
    assert np.abs(x).max() < 0.3  # bounded: b t²/2 would be 135 m at 30 s


def test_batches_give_the_same_samples_bit_for_bit():
    rng = np.random.default_rng(7)
    accel = rng.normal(0.0, 3.0, 5000) + 0.2
    whole = DriftFreeIntegrator(0.5, 2e-3).process(accel)
    batched = DriftFreeIntegrator(0.5, 2e-3)
    parts = [batched.process(part) for part in np.array_split(accel, [1, 17, 1000, 1001, 1001, 4000])]
    for k in range(2):
        assert np.concatenate([p[k] for p in parts]).tobytes() == whole[k].tobytes()


def test_integrator_holds_non_finite_samples():
    integ = DriftFreeIntegrator(0.5, 1e-3)
    x, v = integ.process(np.array([1.0, np.nan, 2.0, np.inf]))
    ref = DriftFreeIntegrator(0.5, 1e-3)
    x_ref, v_ref = ref.process(np.array([1.0, 1.0, 2.0, 2.0]))
    assert integ.rejected == 2
    assert x.tobytes() == x_ref.tobytes() and v.tobytes() == v_ref.tobytes()
