"""Road profiles: the half-sine bump (29), the first-order Markov road (33) and ISO 8608 classes.

Roads are functions of distance s along the path. The front tyre is at s = v t, as in eq (29);
the rear tyre follows at s - L, which is the delay L / v of eq (30).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import lfilter

#: ISO 8608 class letters; class i (A = 0) has G_d(n0) = 16·4^i × 10⁻⁶ m³ at n0 = 0.1 cycles/m.
ISO8608_CLASSES = "ABCDEFGH"
ISO8608_N0 = 0.1


def bump_profile(s: np.ndarray, height: float, width: float, start: float) -> np.ndarray:
    """Half-sine bump of eq (29) written in distance: b_h sin(π (s - z0) / b_w) on [z0, z0 + b_w]."""
    s = np.asarray(s, dtype=float)
    on_bump = (s >= start) & (s <= start + width)
    return np.where(on_bump, height * np.sin(np.pi * (s - start) / width), 0.0)


def iso8608_psd_level(road_class: str) -> float:
    """G_d(n0) [m³] of an ISO 8608 class (the class's geometric mean)."""
    i = ISO8608_CLASSES.index(road_class.upper())
    return 16.0 * 4.0**i * 1e-6


def iso8608_markov_parameters(road_class: str, cutoff: float = 0.011) -> tuple[float, float]:
    """(σ [m], a [1/m]) of the first-order Markov road (33) equivalent to an ISO 8608 class.

    ISO 8608 with waviness w = 2 gives G_d(n) = G_d(n0) (n/n0)⁻². The first-order filter
    dx/ds = -a x + noise has the one-sided PSD G(n) = G_d(n0) n0² / (n² + n_c²) with a = 2π n_c,
    which equals the ISO law for n ≫ n_c and stays finite below the cut-off n_c [cycles/m]; its
    variance is σ² = π G_d(n0) n0² / (2 n_c). See docs/roads.md.
    """
    g0 = iso8608_psd_level(road_class)
    return math.sqrt(math.pi * g0 * ISO8608_N0**2 / (2.0 * cutoff)), 2.0 * math.pi * cutoff


def markov_psd(n: np.ndarray, sigma: float, a: float) -> np.ndarray:
    """One-sided spatial PSD [m³] of the stationary Markov road (33) at n cycles/m."""
    n_c = a / (2.0 * math.pi)
    return 2.0 * sigma**2 * n_c / (math.pi * (np.asarray(n) ** 2 + n_c**2))


class MarkovRoadGenerator:
    """The first-order Markov road of eq (33), sampled exactly on a grid of spacing ds.

    In time, eq (33) is ẋ01 = -a v x01 + n(t) with E[n n] = 2σ² a v; in distance it is the same
    Ornstein-Uhlenbeck process with rate a per metre. Sampled every ds it is exactly the AR(1)
    process x[k+1] = ρ x[k] + sqrt(σ² (1 - ρ²)) e[k], ρ = exp(-a ds), e ~ N(0, 1): no Euler error.
    The first sample is drawn from the stationary distribution N(0, σ²).
    """

    def __init__(self, sigma: float, a: float, ds: float, rng: np.random.Generator) -> None:
        self.rho = math.exp(-a * ds)
        self.innovation_sigma = sigma * math.sqrt(1.0 - self.rho**2)
        self._rng = rng
        self._last = rng.normal(0.0, sigma)  # a stationary sample just before the first one

    def next(self, n: int) -> np.ndarray:
        """The next n heights (the sequence does not depend on how it is cut into blocks)."""
        e = self.innovation_sigma * self._rng.standard_normal(n)
        heights = lfilter([1.0], [1.0, -self.rho], e, zi=[self.rho * self._last])[0]
        self._last = heights[-1]
        return heights


class DelayLine:
    """Rear-tyre input from the front-tyre samples: x02[k] = x01 at k - delay (eq 30).

    A fractional delay is interpolated linearly between the two neighbouring samples; the
    history before the first front sample is the first sample (the vehicle started on it).
    """

    def __init__(self, delay_samples: float) -> None:
        if delay_samples < 0:
            raise ValueError("delay must be non-negative")
        self.whole = int(math.floor(delay_samples))
        self.frac = delay_samples - self.whole
        self._history: np.ndarray | None = None  # last whole + 1 front samples

    def prime(self, history: np.ndarray) -> None:
        """Give the front samples that precede the first block (at least whole + 1 of them)."""
        self._history = np.asarray(history, dtype=float)[-(self.whole + 1) :]

    def process(self, front: np.ndarray) -> np.ndarray:
        front = np.asarray(front, dtype=float)
        if self._history is None:
            self._history = np.full(self.whole + 1, front[0])
        joined = np.concatenate((self._history, front))
        n, h = front.size, self._history.size
        # sample k of this block is joined[h + k]; delayed by whole and whole+1 samples:
        later = joined[h - self.whole : h - self.whole + n]
        earlier = joined[h - self.whole - 1 : h - self.whole - 1 + n]
        self._history = joined[-(self.whole + 1) :]
        return (1.0 - self.frac) * later + self.frac * earlier
