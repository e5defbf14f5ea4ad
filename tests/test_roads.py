"""Roads: bump timing and shape (29)-(30), Markov statistics (33), ISO 8608 PSD via Welch."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.signal import welch

from ridelog.recorder.roads import (
    DelayLine,
    MarkovRoadGenerator,
    bump_profile,
    iso8608_markov_parameters,
    iso8608_psd_level,
    markov_psd,
)
from ridelog.recorder.scenario import load_scenario
from ridelog.recorder.simulation import RoadInputs, simulate


def test_bump_shape_eq_29():
    s = np.array([1.0, 1.345, 1.345 + 0.05, 1.445, 1.545, 1.6])
    np.testing.assert_allclose(
        bump_profile(s, 0.1, 0.2, 1.345), [0.0, 0.0, 0.1 * math.sin(math.pi / 4), 0.1, 0.0, 0.0], atol=1e-15
    )


def test_bump_timing_front_and_rear():
    sc = load_scenario("bump")
    blocks = list(simulate(sc, np.random.default_rng(0), 1000))
    t = np.concatenate([b.t for b in blocks])
    road = np.vstack([b.road for b in blocks])
    v, L = sc.speed, sc.vehicle.wheelbase
    front_on = t[road[:, 0] > 0]
    rear_on = t[road[:, 1] > 0]
    assert front_on[0] == pytest.approx(1.345 / v, abs=1.5 * sc.dt)  # z0 / v = 1.0 s
    assert front_on[-1] == pytest.approx((1.345 + 0.2) / v, abs=1.5 * sc.dt)
    assert rear_on[0] - front_on[0] == pytest.approx(L / v, abs=1.5 * sc.dt)  # eq (30): delay L / v
    assert road[:, 0].max() == pytest.approx(0.1, rel=1e-4)


def test_markov_road_variance_and_correlation():
    sigma, a, ds = 0.012, 0.40, 0.01345  # 13.45 m/s at 1 kHz
    gen = MarkovRoadGenerator(sigma, a, ds, np.random.default_rng(7))
    x = gen.next(2_000_000)  # 26.9 km: ~10 000 correlation lengths
    assert x.std() == pytest.approx(sigma, rel=0.03)
    for lag_m in (0.5, 2.5, 5.0):
        lag = round(lag_m / ds)
        rho = np.corrcoef(x[:-lag], x[lag:])[0, 1]
        assert rho == pytest.approx(math.exp(-a * lag * ds), abs=0.03)


def test_markov_road_does_not_depend_on_block_size():
    whole = MarkovRoadGenerator(0.012, 0.4, 0.01, np.random.default_rng(3)).next(5000)
    gen = MarkovRoadGenerator(0.012, 0.4, 0.01, np.random.default_rng(3))
    pieces = np.concatenate([gen.next(n) for n in (1, 999, 1000, 3000)])
    np.testing.assert_array_equal(whole, pieces)


@pytest.mark.parametrize("road_class", ["A", "C", "E"])
def test_iso8608_psd_matches_target(road_class):
    sigma, a = iso8608_markov_parameters(road_class)
    ds = 0.05
    x = MarkovRoadGenerator(sigma, a, ds, np.random.default_rng(11)).next(2**21)
    n, psd = welch(x, fs=1.0 / ds, nperseg=2**14)  # one-sided, m^3 per cycle/m
    band = (n >= 0.05) & (n <= 2.0)
    target = iso8608_psd_level(road_class) * (n[band] / 0.1) ** -2.0
    ratio = psd[band] / target
    assert np.median(ratio) == pytest.approx(1.0, abs=0.08)
    assert np.all((ratio > 0.6) & (ratio < 1.6))
    # the shaping filter's own PSD is what it should be at every frequency in the band
    np.testing.assert_allclose(markov_psd(n[band], sigma, a), target * (n[band]**2 / (n[band]**2 + (a / 2 / np.pi)**2)), rtol=1e-12)


def test_iso8608_class_levels():
    assert [iso8608_psd_level(c) * 1e6 for c in "ABCDEFGH"] == [16, 64, 256, 1024, 4096, 16384, 65536, 262144]


def test_delay_line_fractional():
    line = DelayLine(2.5)
    line.prime(np.array([0.0, 0.0, 0.0]))
    out = line.process(np.arange(1.0, 11.0))  # front ramp 1..10
    # front[k] = k + 1; rear[k] = front at k - 2.5, interpolated
    np.testing.assert_allclose(out[3:], np.arange(3, 10) + 1.0 - 2.5, atol=1e-12)
    assert out[2] == pytest.approx(0.5)  # halfway between the zero history and the first sample


def test_rear_markov_input_is_front_delayed():
    sc = load_scenario("rough-road")
    road = RoadInputs(sc, -2000, np.random.default_rng(5))
    k = np.arange(-2000, 3000)
    _, u = road.block(k)
    delay = sc.vehicle.wheelbase / (sc.speed * sc.dt)  # 200.0 samples here
    assert delay == pytest.approx(200.0)
    np.testing.assert_allclose(u[200:, 1], u[:-200, 0], atol=1e-15)
